r"""Robot: a MuJoCo model of a serial arm with a tool site and primitive collision geoms.

Kinematics in the project's conventions (docs/conventions.md):

* ``fk(q)`` is the 4×4 pose of the site ``tool`` in the world frame;
* ``spatial_jacobian(q)`` is :math:`J_s` with rows :math:`[v_s; \omega_s]`, where
  :math:`v_s = \dot p + p \times \omega_s` (Murray–Li–Sastry spatial velocity). It is built from
  MuJoCo's site Jacobian :math:`(J_p, J_r)` as :math:`J_s = [J_p + \hat p J_r;\; J_r]`;
* ``point_jacobian(q, body, point)`` is the translational Jacobian of a world point fixed to a body.

An MJCF file is accepted when every joint is a limited hinge, it has a site named ``tool``,
a custom numeric ``velocity_limit`` with one positive entry per joint, and collision geoms in
geom group 3 (spheres, capsules and boxes). An optional custom numeric ``acceleration_limit``
(rad/s², one per joint) gives the retiming's default limits (:func:`qpmp.retime`), an optional
``effort_limit`` (N m) the joint torques of the physics execution (:func:`qpmp.execute`).

MuJoCo's model may be shared between threads, its data may not. A robot keeps one ``MjData`` per
thread (:attr:`Robot.data`), so that plans, IK and kinematics of one robot in several threads at
once (tasks share their robot: :func:`qpmp.random_tasks.random_tasks`) each see their own
configuration.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from qpmp._options import is_number
from qpmp._paths import robots_dir
from qpmp._typing import Array
from qpmp.dualquat import quat_tuple_from_matrix, skew
from qpmp.errors import InputError, JointError, ModelError, OptionError, RobotNotFoundError

SHIPPED_ROBOTS = ("elbow6", "baxter_left")
COLLISION_GROUP = 3
TOOL_SITE = "tool"

_SHAPES = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}


@dataclass(frozen=True)
class CollisionGeom:
    """A primitive collision geom of the robot.

    ``size`` is MuJoCo's: sphere ``(r,)``, capsule ``(r, half_length)`` along the local z axis,
    box half extents ``(hx, hy, hz)``. ``static`` geoms (base column, torso,
    pedestal) are welded to the world and do not move with the joints.
    """

    geom_id: int
    name: str
    body_id: int
    link: str
    shape: str
    size: tuple[float, ...]
    static: bool

    @property
    def bounding_radius(self) -> float:
        """Radius of a sphere about the geom's centre that contains the geom."""
        if self.shape == "sphere":
            return self.size[0]
        if self.shape == "capsule":
            return self.size[0] + self.size[1]
        return float(np.linalg.norm(self.size))


class _Kinematics:
    """One thread's MuJoCo data of a robot, the configuration it holds and scratch buffers."""

    def __init__(self, model: mujoco.MjModel, tool_site: int) -> None:
        self.data = mujoco.MjData(model)
        self.q = b""  # bytes of the configuration ``data`` holds (none yet)
        self.jacp = np.zeros((3, model.nv))
        self.jacr = np.zeros((3, model.nv))
        self.tool_xmat = self.data.site_xmat[tool_site]  # views into data: kept up to date
        self.tool_xpos = self.data.site_xpos[tool_site]


class Robot:
    """A serial arm loaded from MJCF: joint names and limits, tool kinematics, collision geoms."""

    def __init__(
        self, model: mujoco.MjModel, name: str, path: Path | None = None, xml: str | None = None
    ) -> None:
        self.model = model
        self._threads = threading.local()  # each thread's _Kinematics
        self.name = name
        # absolute: a task saved later refers to the file from wherever the task file is written
        self.path = Path(path).resolve() if path is not None else None
        self.xml = xml  # the MJCF text of a model built in memory (:meth:`from_xml`), for scene models
        self._validate()
        self.n = int(model.nq)
        self.joint_names = tuple(model.joint(j).name for j in range(model.njnt))
        self.lower = np.array(model.jnt_range[:, 0], dtype=float)
        self.upper = np.array(model.jnt_range[:, 1], dtype=float)
        self.velocity_limit = np.array(model.numeric("velocity_limit").data, dtype=float)
        self.acceleration_limit = _optional_numeric(model, "acceleration_limit")
        self.effort_limit = _optional_numeric(model, "effort_limit")
        self.tool_site = model.site(TOOL_SITE).id
        self.collision_geoms = tuple(self._collision_geoms())
        self._identity = np.eye(4)  # copied and filled by site_pose
        self._identity.setflags(write=False)
        for arr in (self.lower, self.upper, self.velocity_limit, self.acceleration_limit, self.effort_limit):
            if arr is not None:
                arr.setflags(write=False)
        self.fingerprint = _fingerprint(model)

    @property
    def data(self) -> mujoco.MjData:
        """This thread's ``MjData`` of the model (one per thread, made on first use), at the
        configuration of the thread's last :meth:`forward`."""
        return self._kinematics().data

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the threads' data (a copy in another process makes its own)."""
        state = dict(self.__dict__)
        del state["_threads"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._threads = threading.local()

    def _kinematics(self) -> _Kinematics:
        try:
            return self._threads.state
        except AttributeError:
            state = self._threads.state = _Kinematics(self.model, self.tool_site)
            return state

    # ------------------------------------------------------------------ loading

    @classmethod
    def load(cls, robot: str | Path) -> Robot:
        """Load a shipped robot by name (``"elbow6"``, ``"baxter_left"``) or an MJCF file by path."""
        if not isinstance(robot, (str, Path)):
            raise RobotNotFoundError(
                "robot", robot, f"expected one of {SHIPPED_ROBOTS} or a path to an MJCF file"
            )
        if isinstance(robot, str) and robot in SHIPPED_ROBOTS:
            path = robots_dir() / f"{robot}.xml"
        else:
            path = Path(robot).expanduser()
            if path.suffix.lower() != ".xml" or not path.is_file():
                raise RobotNotFoundError(
                    "robot",
                    robot,
                    f"not one of {SHIPPED_ROBOTS} and not an existing .xml MJCF file",
                )
        return cls(_compile(path, str(path)), name=path.stem, path=path)

    @classmethod
    def from_xml(cls, xml: str, name: str | None = None) -> Robot:
        """A robot from MJCF text (no file; ``name`` defaults to the model's). It plans, and it can
        be evaluated, rendered and executed (the scene models are built from the text), but a task
        of it cannot be saved: a task file refers to its robot's file."""
        if not isinstance(xml, str):
            raise ModelError("xml", type(xml).__name__, "expected MJCF text (a string)")
        model = _compile(xml, name or "xml")
        model_name = model.names.split(b"\0", 1)[0].decode()  # (the names start with the model's)
        return cls(model, name=name or model_name or "robot", xml=xml)

    @property
    def shipped(self) -> bool:
        """Whether this is one of the shipped models (:data:`SHIPPED_ROBOTS`) loaded from the
        package's own file, not a file of the same name elsewhere (a user's modified copy)."""
        return (
            self.name in SHIPPED_ROBOTS
            and self.path is not None
            and self.path == (robots_dir() / f"{self.name}.xml").resolve()
        )

    def _validate(self) -> None:
        m = self.model
        where = str(self.path) if self.path else self.name
        if m.njnt == 0:
            raise ModelError("robot", where, "the model has no joints")
        if np.any(m.jnt_type != mujoco.mjtJoint.mjJNT_HINGE) or m.nq != m.njnt or m.nv != m.njnt:
            raise ModelError("robot", where, "every joint must be a hinge (revolute) joint")
        if not np.all(m.jnt_limited):
            raise ModelError("robot", where, "every joint needs a range (position limits)")
        for j in range(m.njnt):
            low, high = (float(v) for v in m.jnt_range[j])
            if not (np.isfinite(low) and np.isfinite(high) and low < high):
                raise ModelError(
                    "robot",
                    where,
                    f"joint {m.joint(j).name!r}: range [{low}, {high}] needs finite ends, lower < upper",
                )
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, TOOL_SITE) < 0:
            raise ModelError("robot", where, f"no site named {TOOL_SITE!r} (the tool frame)")
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, "velocity_limit") < 0:
            raise ModelError(
                "robot",
                where,
                'no joint velocity limits: add <custom><numeric name="velocity_limit" '
                f'data="..."/></custom> with {m.njnt} values in rad/s, one per joint',
            )
        for name in ("velocity_limit", "acceleration_limit", "effort_limit"):
            if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name) < 0:
                continue
            values = np.asarray(m.numeric(name).data)
            if values.shape != (m.njnt,) or not np.all((values > 0) & np.isfinite(values)):
                raise ModelError(
                    "robot", where, f"{name} needs {m.njnt} positive finite values, got {values.tolist()}"
                )
        if not np.any(m.geom_group == COLLISION_GROUP):
            raise ModelError(
                "robot",
                where,
                f"no collision geoms: qpmp checks the geoms in group {COLLISION_GROUP} "
                "(spheres, capsules, boxes)",
            )

    def _collision_geoms(self) -> list[CollisionGeom]:
        m = self.model
        out = []
        for g in range(m.ngeom):
            if m.geom_group[g] != COLLISION_GROUP:
                continue
            shape = _SHAPES.get(int(m.geom_type[g]))
            if shape is None:
                raise ModelError("robot", self.name, f"collision geom {g} must be a sphere, capsule or box")
            body = int(m.geom_bodyid[g])
            nsize = {"sphere": 1, "capsule": 2, "box": 3}[shape]
            out.append(
                CollisionGeom(
                    geom_id=g,
                    name=m.geom(g).name or f"geom{g}",
                    body_id=body,
                    link=m.body(body).name or "world",
                    shape=shape,
                    size=tuple(float(s) for s in m.geom_size[g][:nsize]),
                    static=int(m.body_weldid[body]) == 0,
                )
            )
        return out

    # --------------------------------------------------------------- kinematics

    def check_joints(self, q: ArrayLike, field: str = "q") -> Array:
        """``q`` as a float array of length ``n`` with finite values, or a :class:`JointError`."""
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise JointError(field, q, "not a numeric vector") from exc
        if arr.shape != (self.n,):
            raise JointError(field, q, f"expected {self.n} joint values for {self.name}")
        if not np.all(np.isfinite(arr)):
            raise JointError(field, q, "joint values must be finite")
        return arr

    def within_limits(self, q: ArrayLike, tol: float = 0.0) -> bool:
        """True when every joint is within its position limits (widened by ``tol``)."""
        arr = self.check_joints(q)
        if not is_number(tol) or not np.isfinite(tol):
            raise OptionError("tol", tol, "expected a finite widening of the limits in rad")
        return bool(np.all(arr >= self.lower - tol) and np.all(arr <= self.upper + tol))

    def forward(self, q: ArrayLike) -> None:
        """Update ``data`` (frames and the quantities Jacobians need) to configuration ``q``
        (a :class:`JointError` for a ``q`` that is not ``n`` numbers)."""
        self._at(q)

    def _at(self, q: ArrayLike) -> _Kinematics:
        """:meth:`forward`, returning this thread's kinematics it updated."""
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            arr = self.check_joints(q)  # raises: not numeric
        key = arr.tobytes()
        state = self._kinematics()
        if key == state.q:
            return state
        if arr.shape != (self.n,):
            self.check_joints(q)  # raises: the wrong length (the finite check is left to callers)
        data = state.data
        data.qpos[:] = arr
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)
        state.q = key
        return state

    def rigid_with_tool(self, body_id: int | np.integer) -> bool:
        """Whether body ``body_id`` is welded to the tool's body (it moves rigidly with the tool)."""
        weld = self.model.body_weldid
        return bool(weld[self._body_id(body_id)] == weld[self.model.site_bodyid[self.tool_site]])

    def fk(self, q: ArrayLike) -> Array:
        """4×4 pose of the tool frame at ``q``."""
        return self._site_pose(self._at(q).data, self.tool_site)

    def tool_frame(
        self, q: ArrayLike
    ) -> tuple[Array, tuple[float, float, float, float], tuple[float, float, float]]:
        """The tool's 4×4 pose at ``q`` (as :meth:`fk`), with its unit quaternion ``(w, x, y, z)``,
        ``w >= 0``, and its position as Python floats, read from MuJoCo's frame rather than from
        the pose (:func:`qpmp.dualquat.quat_tuple_from_matrix` of the same matrix): for the loop's
        scalar code (:meth:`qpmp.planners.target.ScrewTarget.see`)."""
        state = self._at(q)
        T = self._site_pose(state.data, self.tool_site)
        x, y, z = state.tool_xpos.tolist()
        return T, quat_tuple_from_matrix(state.tool_xmat), (x, y, z)

    def site_pose(self, q: ArrayLike, site: str | int) -> Array:
        """4×4 pose of a site (by name or id) at ``q``."""
        data = self._at(q).data
        return self._site_pose(data, self._element_id("site", site))

    def _site_pose(self, data: mujoco.MjData, site: int) -> Array:
        T = self._identity.copy()
        T[:3, :3] = data.site_xmat[site].reshape(3, 3)
        T[:3, 3] = data.site_xpos[site]
        return T

    def spatial_jacobian(self, q: ArrayLike) -> Array:
        r""":math:`J_s(q)` (6×n), rows :math:`[v_s; \omega_s]`, :math:`v_s = \dot p + p\times\omega_s`."""
        jacp, jacr = self.tool_jacobian(q)
        p = self.data.site_xpos[self.tool_site]
        return np.vstack([jacp + skew(p) @ jacr, jacr])

    def tool_jacobian(self, q: ArrayLike, out: tuple[Array, Array] | None = None) -> tuple[Array, Array]:
        r"""MuJoCo's site Jacobian of the tool, :math:`(J_p, J_r)` (3×n each): :math:`\dot p = J_p\dot q`
        (the tool point's velocity) and :math:`\omega_s = J_r\dot q`.

        Written into ``out`` (two C-contiguous 3×n arrays) if given, else into buffers that the next
        call overwrites; copy them to keep them.
        """
        state = self._at(q)
        jacp, jacr = out if out is not None else (state.jacp, state.jacr)
        mujoco.mj_jacSite(self.model, state.data, jacp, jacr, self.tool_site)
        return jacp, jacr

    def point_jacobian(self, q: ArrayLike, body: int | str, point: ArrayLike) -> Array:
        """3×n Jacobian of the world-frame velocity of ``point`` (world coordinates) fixed to ``body``
        (a name or an id)."""
        data = self._at(q).data
        body_id = self._body_id(body)
        p = np.asarray(point, dtype=float)
        if p.shape != (3,):
            raise InputError("point", point, "expected a point [x, y, z] in world coordinates")
        jacp = np.zeros((3, self.n))
        mujoco.mj_jac(self.model, data, jacp, None, p, body_id)
        return jacp

    def point_jacobians(self, q: ArrayLike, body: int | str | ArrayLike, points: Array) -> Array:
        """:meth:`point_jacobian` of each of ``points`` (k, 3), fixed to ``body`` (one body, or one
        body id per point): (k, 3, n)."""
        data = self._at(q).data
        try:
            points = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            points = np.zeros(0)  # not numbers: the error below names them
        if points.shape[-1:] != (3,):
            raise InputError("points", points, "expected points (k, 3) in world coordinates")
        points = points.reshape(-1, 3)
        if isinstance(body, (int, str, np.integer)):
            bodies = [self._body_id(body)] * len(points)
        else:
            try:
                bodies = np.asarray(body, dtype=np.intp).reshape(-1).tolist()
            except (TypeError, ValueError):
                bodies = []  # not ids: the error below names them
            if len(bodies) != len(points) or not all(0 <= b < self.model.nbody for b in bodies):
                raise InputError(
                    "body", body, f"expected one body id in [0, {self.model.nbody}) per point ({len(points)})"
                )
        jacp = np.zeros((len(points), 3, self.n))
        for k, (b, point) in enumerate(zip(bodies, points, strict=True)):
            mujoco.mj_jac(self.model, data, jacp[k], None, point, b)
        return jacp

    def _body_id(self, body: int | str | np.integer) -> int:
        """The id of ``body`` (an id or a name), or an :class:`InputError`."""
        return self._element_id("body", body)

    def _element_id(self, kind: Literal["body", "site"], element: int | str | np.integer) -> int:
        """The id of the model's ``kind`` element ``element`` (an id or a name), or an
        :class:`InputError` listing the names and the range of ids."""
        count = self.model.nbody if kind == "body" else self.model.nsite
        named = self.model.body if kind == "body" else self.model.site
        if isinstance(element, (int, np.integer)) and not isinstance(element, bool) and 0 <= element < count:
            return int(element)
        if isinstance(element, str):
            try:
                return int(named(element).id)
            except KeyError:
                pass
        names = [named(k).name for k in range(count)]
        raise InputError(
            kind, element, f"not a {kind} of {self.name}: one of {names} or an id in [0, {count})"
        )

    def geom_poses(self, q: ArrayLike) -> tuple[Array, Array]:
        """World positions ``(k, 3)`` and rotation matrices ``(k, 3, 3)`` of the collision geoms."""
        data = self._at(q).data
        ids = [g.geom_id for g in self.collision_geoms]
        return data.geom_xpos[ids].copy(), data.geom_xmat[ids].reshape(-1, 3, 3).copy()

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, n={self.n})"


def robot_source(robot: str, base: str | Path | None = None) -> str:
    """What :meth:`Robot.load` reads for ``robot`` as a file (a task, a sweep spec) names it: a
    shipped name as it is, an MJCF path relative to ``base`` (that file's folder) unless it is
    absolute or starts at the user's home (``~``)."""
    if base is None or robot in SHIPPED_ROBOTS or Path(robot).expanduser().is_absolute():
        return robot
    return str(Path(base) / robot)


# what a plan reads of a model: the kinematic tree, joints and limits, the tool site, the collision
# geoms and the allowed-collision list, the custom limits
_PLANNED_FIELDS = (
    "body_parentid", "body_pos", "body_quat", "jnt_type", "jnt_bodyid", "jnt_pos", "jnt_axis",
    "jnt_range", "site_bodyid", "site_pos", "site_quat", "geom_type", "geom_bodyid", "geom_group",
    "geom_size", "geom_pos", "geom_quat", "exclude_signature", "numeric_adr", "numeric_data",
)  # fmt: skip


def check_robot(robot: object) -> None:
    """An :class:`OptionError` unless ``robot`` is a :class:`Robot`."""
    if not isinstance(robot, Robot):
        raise OptionError("robot", robot, "expected a qpmp.Robot")


def _compile(source: str | Path, where: str) -> mujoco.MjModel:
    """MuJoCo's model of MJCF text (a string) or of an MJCF file (a path), or a :class:`ModelError`
    naming ``where`` with MuJoCo's reason."""
    try:
        if isinstance(source, Path):
            return mujoco.MjModel.from_xml_path(str(source))
        return mujoco.MjModel.from_xml_string(source)
    except ValueError as exc:
        raise ModelError("robot", where, f"MuJoCo could not load the model: {exc}") from exc


def _fingerprint(model: mujoco.MjModel) -> str:
    """A digest of what a plan reads of ``model`` (:data:`_PLANNED_FIELDS`): two models with the
    same fingerprint give the same plans, whatever their files or names."""
    digest = hashlib.blake2b(digest_size=16)
    for field in _PLANNED_FIELDS:
        digest.update(np.ascontiguousarray(getattr(model, field)).tobytes())
    return digest.hexdigest()


def _optional_numeric(model: mujoco.MjModel, name: str) -> Array | None:
    """The model's custom numeric ``name`` (one value per joint), or None if it has none."""
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, name) < 0:
        return None
    return np.array(model.numeric(name).data, dtype=float)

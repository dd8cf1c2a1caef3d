"""Task: a robot, a start configuration, waypoints visited in order and box obstacles; TOML in and out.

A task file (see experiments/tasks/report_elbow.toml)::

    name = "report_elbow"
    robot = "elbow6"              # a shipped robot, or a path to an MJCF file (relative to the file)
    start_deg = [3, 3, 3, 3, 3, 3]    # or start = [...] in radians
    workbench = [0.0, 0.5, 0.0]   # optional: the report's three blocks, base centred here

    [[obstacles]]                 # optional, any number
    center = [0.5, 0.0, 0.2]
    size = [0.1, 0.1, 0.4]        # full extents

    [[waypoints]]                 # one or more, visited in order
    name = "pick"                 # optional
    position = [0.7, 0.5, 0.2]
    rotation = "start"            # the tool rotation at the start configuration (the report's R_rand)
    tolerance = 0.002             # optional: m, reached this close (default: the plan's tol_d)

    [product]                     # optional: a box carried from the "pick" to the "place" waypoint
    size = 0.06                   # a cube's edge, or [x, y, z] full extents
    pick = "pick"                 # waypoint names (these are the defaults)
    place = "place"

A waypoint's ``rotation`` is ``"start"``, a product of elementary rotations in degrees such as
``"Ry(45) Rz(45)"`` (the report's R_Y(π/4)R_Z(π/4)), or a 3×3 matrix; ``quat = [w, x, y, z]``
may stand instead. :meth:`Task.save` writes explicit matrices and radians, so a saved task
loads back bit for bit.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
from numpy.typing import ArrayLike

from qpmp._options import is_count, is_number
from qpmp._paths import as_path, tasks_dir
from qpmp._typing import Array
from qpmp.dualquat import UNIT_TOL, check_pose, quat_to_matrix, rotation
from qpmp.errors import JointError, ObstacleError, OptionError, PoseError, TaskFileError
from qpmp.robot import Robot, robot_source
from qpmp.scene import Box, Product, check_boxes, obstacle_names, workbench

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


DUPLICATE_TOL = 1e-9  # consecutive waypoints closer than this (every matrix entry) are refused
_ELEMENTARY = re.compile(r"\s*R([xyz])\(\s*([-+0-9.eE]+)\s*\)\s*")
_TOP_KEYS = {"name", "robot", "start", "start_deg", "workbench", "obstacles", "waypoints", "product"}
_WAYPOINT_KEYS = {"name", "position", "rotation", "quat", "tolerance"}
_OBSTACLE_KEYS = {"name", "center", "size"}
_PRODUCT_KEYS = {"size", "pick", "place"}


class Task:
    """A pick-and-place task: robot, start joints, waypoints (4×4 poses, visited in order), obstacles."""

    def __init__(
        self,
        robot: str | Path | Robot,
        start: ArrayLike,
        waypoints: Sequence[ArrayLike],
        obstacles: Sequence[Box] = (),
        name: str = "task",
        waypoint_names: Sequence[str] | None = None,
        product: Product | None = None,
        tolerances: Sequence[float | None] | None = None,
    ) -> None:
        self.robot = robot if isinstance(robot, Robot) else Robot.load(robot)
        self.start = self.robot.check_joints(start, "start")
        self._check_start_limits()
        if isinstance(waypoints, np.ndarray) and waypoints.ndim == 2:
            raise PoseError("waypoints", waypoints, "expected a sequence of 4x4 poses, not one matrix")
        if not isinstance(waypoints, (Sequence, np.ndarray)) or isinstance(waypoints, str):
            raise PoseError("waypoints", waypoints, "expected a sequence of 4x4 poses")
        if len(waypoints) == 0:
            raise PoseError("waypoints", list(waypoints), "a task needs at least one waypoint")
        self.waypoints = [check_pose(T, f"waypoints[{k}]") for k, T in enumerate(waypoints)]
        for k in range(1, len(self.waypoints)):
            if np.abs(self.waypoints[k] - self.waypoints[k - 1]).max() < DUPLICATE_TOL:
                raise PoseError(
                    f"waypoints[{k}]", self.waypoints[k].tolist(), f"the same pose as waypoints[{k - 1}]"
                )
        self.obstacles = check_boxes(obstacles)
        self.obstacle_names = obstacle_names(self.obstacles)
        if not isinstance(name, str):
            raise TaskFileError("name", name, "expected a string")
        self.name = name
        if waypoint_names is not None and (
            not isinstance(waypoint_names, Sequence)
            or isinstance(waypoint_names, str)
            or not all(isinstance(w, str) for w in waypoint_names)
        ):
            raise TaskFileError("waypoint_names", waypoint_names, "expected a list of names (strings)")
        names = list(waypoint_names) if waypoint_names is not None else []
        if waypoint_names is not None and len(names) != len(self.waypoints):
            raise TaskFileError("waypoint_names", names, f"expected {len(self.waypoints)} names")
        if len(set(names)) != len(names):
            raise TaskFileError("waypoint_names", names, "names must be distinct (a product refers to them)")
        self.waypoint_names = names or [f"waypoint{k}" for k in range(len(self.waypoints))]
        if product is not None and not isinstance(product, Product):
            raise TaskFileError("product", product, "expected a qpmp.Product")
        if product is not None and product.place >= len(self.waypoints):
            raise TaskFileError("product.place", product.place, f"only {len(self.waypoints)} waypoints")
        self.product = product
        self.tolerances = _tolerances(tolerances, len(self.waypoints))
        for T in self.waypoints:
            T.setflags(write=False)
        self.start.setflags(write=False)

    def _check_start_limits(self) -> None:
        _check_within_limits(self.robot, self.start, "start")

    # -------------------------------------------------------------------- TOML

    @classmethod
    def load(cls, path: str | Path) -> Task:
        """Read a task file; a bare name such as ``"report_elbow"`` finds a shipped task. A file
        without a ``name`` names its task after itself (``my_task.toml``: ``"my_task"``)."""
        p = as_path(path)
        if not p.is_file() and not p.suffix and (tasks_dir() / f"{p.name}.toml").is_file():
            p = tasks_dir() / f"{p.name}.toml"
        if not p.is_file():
            raise TaskFileError("path", str(path), "no such task file")
        try:
            data = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise TaskFileError("path", str(p), f"not valid TOML: {exc}") from exc
        return cls.from_dict({"name": p.stem, **data}, base=p.parent)  # unnamed: the file's name

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: Path | None = None) -> Task:
        """Build a task from the parsed contents of a task file (paths relative to ``base``)."""
        _no_unknown(data, _TOP_KEYS, "task")
        robot_spec = _require(data, "robot", "task")
        if not isinstance(robot_spec, str):
            raise TaskFileError("robot", robot_spec, "expected a robot name or an MJCF path")
        robot = Robot.load(robot_source(robot_spec, base))

        if ("start" in data) == ("start_deg" in data):
            raise TaskFileError("start", data.get("start"), "give exactly one of start or start_deg")
        if "start_deg" in data:
            start = np.radians(_start_degrees(robot, _numbers(data["start_deg"], "start_deg")))
        else:
            start = robot.check_joints(_numbers(data["start"], "start"), "start")
        start_rotation = robot.fk(start)[:3, :3]

        obstacles: list[Box] = []
        if "workbench" in data:
            obstacles += workbench(_numbers(data["workbench"], "workbench"))
        for k, entry in enumerate(_tables(data.get("obstacles", []), "obstacles")):
            _no_unknown(entry, _OBSTACLE_KEYS, f"obstacles[{k}]")
            field = f"obstacles[{k}]"
            center = _numbers(_require(entry, "center", field), f"{field}.center")
            size = _numbers(_require(entry, "size", field), f"{field}.size")
            try:
                obstacles.append(Box(center=center, size=size, name=str(entry.get("name", ""))))
            except ObstacleError as exc:
                key = exc.field.rsplit(".", 1)[-1]
                raise ObstacleError(f"{field}.{key}", exc.value, exc.problem) from exc

        waypoints, names, tolerances = [], [], []
        for k, entry in enumerate(_tables(_require(data, "waypoints", "task"), "waypoints")):
            field = f"waypoints[{k}]"
            _no_unknown(entry, _WAYPOINT_KEYS, field)
            T = np.eye(4)
            T[:3, 3] = _numbers(_require(entry, "position", field), f"{field}.position", length=3)
            T[:3, :3] = _waypoint_rotation(entry, field, start_rotation)
            waypoints.append(T)
            names.append(str(entry.get("name", f"waypoint{k}")))
            tolerances.append(entry.get("tolerance"))
        return cls(
            robot=robot,
            start=start,
            waypoints=waypoints,
            obstacles=obstacles,
            name=str(data.get("name", "task")),
            waypoint_names=names,
            product=_product(data["product"], names) if "product" in data else None,
            tolerances=tolerances,
        )

    def to_dict(self, base: str | Path | None = None) -> dict[str, Any]:
        """The task as task-file contents: radians, explicit rotation matrices, explicit boxes. A
        shipped robot is named; another is its MJCF file's path, relative to ``base`` (the folder
        of the task file, as :meth:`from_dict` reads it) if given, else absolute."""
        out: dict[str, Any] = {
            "name": self.name,
            "robot": self._robot_ref(base),
            "start": self.start.tolist(),
            "obstacles": [
                {"name": b.name, "center": b.center.tolist(), "size": b.size.tolist()} for b in self.obstacles
            ],
            "waypoints": [
                {"name": n, "position": T[:3, 3].tolist(), "rotation": T[:3, :3].tolist()}
                | ({"tolerance": tol} if tol is not None else {})
                for n, T, tol in zip(self.waypoint_names, self.waypoints, self.tolerances, strict=True)
            ],
        }
        if self.product is not None:
            out["product"] = {
                "size": list(self.product.size),
                "pick": self.waypoint_names[self.product.pick],
                "place": self.waypoint_names[self.product.place],
            }
        return out

    def _robot_ref(self, base: str | Path | None) -> str:
        """The task file's ``robot``: the shipped robot's name, or its MJCF path (from ``base``)."""
        robot = self.robot
        if robot.shipped:
            return robot.name
        if robot.path is None:
            raise TaskFileError(
                "robot",
                robot.name,
                "a robot built in memory has no MJCF file to refer to: write its MJCF to a file "
                "and load that (Robot.load)",
            )
        if base is None:
            return str(robot.path)
        try:
            return os.path.relpath(robot.path, Path(base).resolve())
        except ValueError:  # no relative path (another drive)
            return str(robot.path)

    def save(self, path: str | Path) -> Path:
        """Write the task as TOML (round trip: ``Task.load(path)`` gives the same task; a robot's
        MJCF path is written relative to the file's folder)."""
        p = as_path(path)
        p.write_text(tomli_w.dumps(self.to_dict(base=p.parent)))
        return p

    def with_obstacles(self, obstacles: Sequence[Box], name: str | None = None) -> Task:
        """The same task among other ``obstacles`` (robot, start, waypoints, product and tolerances
        kept; ``name``, default this task's)."""
        return Task(
            self.robot,
            self.start,
            self.waypoints,
            obstacles,
            self.name if name is None else name,
            self.waypoint_names,
            self.product,
            self.tolerances,
        )

    def position_tolerance(self, k: int, default: float) -> float:
        """Waypoint ``k``'s own position tolerance, else ``default`` (the plan's ``tol_d``)."""
        if not is_count(k, 0) or k >= len(self.waypoints):
            raise OptionError("k", k, f"expected a waypoint index in [0, {len(self.waypoints)})")
        if not is_number(default) or not 0.0 < default < np.inf:
            raise OptionError("default", default, "must be a positive number of metres")
        own = self.tolerances[int(k)]
        return default if own is None else own

    @property
    def stops(self) -> tuple[int, ...]:
        """Waypoints where the robot comes to rest: the product's pick and place (none without one)."""
        return (self.product.pick, self.product.place) if self.product is not None else ()

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Task):
            return NotImplemented
        return (
            self.robot.name == other.robot.name
            and self.robot.fingerprint == other.robot.fingerprint  # the same model, wherever its file
            and np.array_equal(self.start, other.start)
            and len(self.waypoints) == len(other.waypoints)
            and all(np.array_equal(a, b) for a, b in zip(self.waypoints, other.waypoints, strict=True))
            and self.obstacles == other.obstacles
            and self.name == other.name
            and self.waypoint_names == other.waypoint_names
            and self.product == other.product
            and self.tolerances == other.tolerances
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"Task({self.name!r}, robot={self.robot.name!r}, {len(self.waypoints)} waypoints, "
            f"{len(self.obstacles)} obstacles)"
        )


def check_task(task: Any) -> Task:
    """``task`` if it is a :class:`Task`, else an :class:`OptionError` (for a name or a path, saying
    that :meth:`Task.load` reads it)."""
    if isinstance(task, Task):
        return task
    hint = (
        f"; qpmp.Task.load({str(task)!r}) reads a task file or a shipped task"
        if isinstance(task, (str, os.PathLike))
        else ""
    )
    raise OptionError("task", task, f"expected a qpmp.Task{hint}")


def _require(table: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in table:
        raise TaskFileError(f"{where}.{key}" if where != "task" else key, None, "missing key")
    return table[key]


def _no_unknown(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    if not isinstance(table, Mapping):
        raise TaskFileError(where, table, "expected a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise TaskFileError(
            f"{where}.{unknown[0]}", table[unknown[0]], f"unknown key; allowed: {sorted(allowed)}"
        )


def _tables(value: Any, field: str) -> list[Mapping[str, Any]]:
    if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
        raise TaskFileError(field, value, "expected an array of tables ([[...]])")
    return value


def _start_degrees(robot: Robot, degrees: Array) -> Array:
    """A task file's ``start_deg``, checked as written: its errors name ``start_deg`` and give
    degrees (the limits too), not the radians it becomes."""
    degrees = robot.check_joints(degrees, "start_deg")
    _check_within_limits(robot, degrees, "start_deg", in_degrees=True)
    return degrees


def _check_within_limits(robot: Robot, values: Array, field: str, in_degrees: bool = False) -> None:
    """A :class:`JointError` naming ``field[i]`` for the first of ``values`` outside its joint's
    limits (radians, or degrees with ``in_degrees``, the limits then given in degrees too)."""
    lower, upper = (
        (np.degrees(robot.lower), np.degrees(robot.upper)) if in_degrees else (robot.lower, robot.upper)
    )
    unit = " degrees" if in_degrees else ""
    for i, (v, lo, hi) in enumerate(zip(values, lower, upper, strict=True)):
        if not lo <= v <= hi:
            raise JointError(
                f"{field}[{i}]",
                float(v),
                f"outside the limits [{lo:.6g}, {hi:.6g}]{unit} of joint {robot.joint_names[i]!r}",
            )


def _numbers(value: Any, field: str, length: int | None = None) -> Array:
    if not isinstance(value, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        raise TaskFileError(field, value, "expected an array of numbers")
    if length is not None and len(value) != length:
        raise TaskFileError(field, value, f"expected {length} numbers")
    return np.array(value, dtype=float)


def _tolerances(values: Sequence[Any] | None, count: int) -> list[float | None]:
    """Per-waypoint position tolerances (None: the plan's ``tol_d``), checked."""
    if values is None:
        return [None] * count
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or len(values) != count:
        raise TaskFileError("tolerances", values, f"expected {count} values (one per waypoint, or None)")
    out: list[float | None] = []
    for k, v in enumerate(values):
        if v is not None and (not is_number(v) or not 0.0 < v < np.inf):
            raise TaskFileError(f"waypoints[{k}].tolerance", v, "must be a positive number of metres")
        out.append(None if v is None else float(v))
    return out


def _product(entry: Any, names: list[str]) -> Product:
    _no_unknown(entry, _PRODUCT_KEYS, "product")
    size = entry.get("size", 0.06)
    extents = [size] * 3 if isinstance(size, (int, float)) and not isinstance(size, bool) else size
    index = {}
    for key in ("pick", "place"):
        label = entry.get(key, key)
        if label not in names:
            raise TaskFileError(f"product.{key}", label, f"no waypoint of that name; waypoints: {names}")
        index[key] = names.index(label)
    if index["pick"] >= index["place"]:
        raise TaskFileError("product.place", entry.get("place", "place"), "must come after the pick waypoint")
    return Product(pick=index["pick"], place=index["place"], size=tuple(_numbers(extents, "product.size")))


def _waypoint_rotation(entry: Mapping[str, Any], field: str, start_rotation: Array) -> Array:
    if ("rotation" in entry) == ("quat" in entry):
        raise TaskFileError(
            f"{field}.rotation", entry.get("rotation"), "give exactly one of rotation or quat"
        )
    if "quat" in entry:
        q = _numbers(entry["quat"], f"{field}.quat")
        norm = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
        if q.shape != (4,) or abs(norm - 1.0) > UNIT_TOL:
            raise PoseError(f"{field}.quat", entry["quat"], "expected a unit quaternion [w, x, y, z]")
        return quat_to_matrix(q)
    spec = entry["rotation"]
    if isinstance(spec, str):
        return parse_rotation(spec, f"{field}.rotation", start_rotation)
    if isinstance(spec, list) and len(spec) == 3:
        R = np.array([_numbers(row, f"{field}.rotation") for row in spec])
        if R.shape == (3, 3):
            return R
    raise TaskFileError(
        f"{field}.rotation",
        spec,
        'expected "start", a product like "Ry(45) Rz(45)" or a 3x3 matrix',
    )


def parse_rotation(text: str, field: str = "rotation", start_rotation: Array | None = None) -> Array:
    """Rotation matrix of ``"start"``, ``"identity"`` or a product such as ``"Ry(45) Rz(45)"`` (degrees)."""
    if text.strip() == "start":
        if start_rotation is None:
            raise TaskFileError(field, text, '"start" needs the start configuration')
        return np.array(start_rotation, dtype=float)
    if text.strip() == "identity":
        return np.eye(3)
    R = np.eye(3)
    pos = 0
    for match in _ELEMENTARY.finditer(text):
        if match.start() != pos:
            break
        R = R @ rotation(match.group(1), np.radians(float(match.group(2))))
        pos = match.end()
    if pos != len(text) or pos == 0:
        raise TaskFileError(field, text, 'expected "start", "identity" or a product like "Ry(45) Rz(45)"')
    return R

r"""Physics execution of a retimed plan in MuJoCo: the arm under torque control carries the product
from the pick production line to the place line.

The scene (:func:`execution_spec`) is the robot's MJCF with gravity, the task's obstacles (the
workbench) as colliding boxes, the product as a free box (mass ``PRODUCT_MASS``, friction
``FRICTION``) resting on a horizontal **pick line** under its pick pose, and a **place line** under
its place pose, whose surface is the product face that rested on the pick line, turned to the place
orientation (horizontal on the elbow's report task; 81° on the report's Baxter task, whose pick
orientation is the start's, see docs/method.md). Each arm joint gets a motor limited to its
``effort_limit``.

The controller is computed torque on the retimed reference (cubic Hermite through ``q``, ``qd``):
:math:`\tau = M(q)\,(\ddot q_r + K_p e + K_d \dot e) + b(q, \dot q)`, clipped to the efforts
(:math:`b`: MuJoCo's Coriolis, gravity and joint damping). The gripper is a weld equality between
the tool's body and the product, switched on at the pick waypoint's time only if the product then
lies within ``GRIP_TOLERANCE`` of where the tool holds it, and off at the place waypoint's time.
After the trajectory the simulation runs on until the product is at rest, then one more second to
see that it stays there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicHermiteSpline

from qpmp import dualquat as dq
from qpmp._options import is_number
from qpmp._typing import Array
from qpmp.errors import ModelError, OptionError
from qpmp.planners.loop import Status
from qpmp.scene import obstacle_names, scene_spec
from qpmp.task import Task
from qpmp.trajectory import Trajectory, check_pair

PRODUCT_MASS = 0.2  # kg
FRICTION = 1.2  # sliding friction of the product and the lines (above tan 45°)
LINE_MARGIN = 0.01  # m: a line slab spans the product's footprint and this much more on every side
LINE_DEPTH = 0.02  # m, thickness of a line slab
LINE_GAP = 0.001  # m between a line's surface and the product resting above it at the start
GRIP_TOLERANCE = (0.015, np.radians(5.0))  # m, rad: the product must be this close to be gripped
PLACE_TOLERANCE = (0.01, np.radians(3.0))  # m, rad: placed within this of the place pose
GAIN = 60.0  # rad/s: natural frequency of the computed-torque loop (critically damped)
TIMESTEP = 0.001  # s
# Contacts: elliptic friction cones, impratio 10 and MuJoCo's no-slip solver. With the default
# pyramidal cones the product, set down exactly on the 45° line, crept down it at 2-3 cm/s and off
# it within 1.3 s, though its friction (1.2) is above tan 45°; with these it settles within 2.4 mm.
IMPRATIO = 10.0
NOSLIP_ITERATIONS = 10
SETTLE_TIME = 5.0  # s at most after the trajectory, waiting for the product to come to rest
REST_SPEED = 1e-3  # m/s (and 10x in rad/s): the product is at rest below this
HOLD_TIME = 1.0  # s the product must then stay put
FRAME_STEP = 0.02  # s between the recorded scene states (for pictures)
ARM_GROUP, SCENE_BITS, ARM_BITS = 3, 1, 2


@dataclass
class Execution:
    """What happened when a retimed plan ran in MuJoCo physics."""

    task: str
    method: str
    t: Array  # s, every control step
    q: Array  # executed joints
    q_ref: Array  # the reference at those times
    tracking_error_max: float  # m, tool position against the reference's
    tracking_error_rms: float
    torque_ratio_max: float  # peak |commanded torque| / effort limit, before clipping
    clipped_steps: int  # control steps where some joint's torque was clipped
    contacts: dict[str, float] = field(default_factory=dict)  # "arm geom / scene geom" -> first time
    reference_beyond_limits: dict[str, float] = field(default_factory=dict)  # joint -> rad past its range
    frames_t: Array = field(default_factory=lambda: np.zeros(0))  # s, every FRAME_STEP (to the end)
    frames_qpos: Array = field(default_factory=lambda: np.zeros((0, 0)))  # the scene's qpos then
    picked: bool = False
    pick_error: tuple[float, float] = (np.inf, np.inf)  # m, rad: product against the tool at pick
    product_position_error: float = np.inf  # m, final product centre against the place pose
    product_angle_error: float = np.inf  # rad
    product_drift: float = np.inf  # m the product moved in the last HOLD_TIME
    on_place_line: bool = False
    line_incline: float = 0.0  # rad, the place line against horizontal
    placed: bool = False
    message: str = ""

    def as_dict(self) -> dict[str, object]:
        """The measured figures (not the sampled paths) as JSON-ready values (None for an
        infinite one: a quantity that was never measured)."""
        return {
            k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in self._fields().items()
        }

    def _fields(self) -> dict[str, object]:
        return {
            "task": self.task,
            "method": self.method,
            "duration": float(self.t[-1]) if len(self.t) else 0.0,
            "tracking_error_max": self.tracking_error_max,
            "tracking_error_rms": self.tracking_error_rms,
            "torque_ratio_max": self.torque_ratio_max,
            "clipped_steps": self.clipped_steps,
            "contacts": dict(self.contacts),
            "reference_beyond_limits": dict(self.reference_beyond_limits),
            "picked": self.picked,
            "pick_error": [float(v) if np.isfinite(v) else None for v in self.pick_error],
            "product_position_error": self.product_position_error,
            "product_angle_error": self.product_angle_error,
            "product_drift": self.product_drift,
            "on_place_line": self.on_place_line,
            "line_incline": self.line_incline,
            "placed": self.placed,
            "message": self.message,
        }


def _product_pose(task: Task, k: int) -> tuple[Array, Array]:
    """Centre and rotation of the held product with the tool at waypoint ``k``."""
    assert task.product is not None
    W = task.waypoints[k]
    return W[:3, 3] + W[:3, :3] @ task.product.offset, W[:3, :3].copy()


def execution_spec(task: Task) -> tuple[mujoco.MjSpec, float]:
    """The physics scene of ``task`` (see the module docstring) and the place line's incline."""
    robot, product = task.robot, task.product
    if product is None:
        raise OptionError("task.product", None, "execution carries a product: the task has none")
    if robot.effort_limit is None:
        raise ModelError(
            "robot",
            robot.name,
            'no joint torque limits: add <custom><numeric name="effort_limit" data="..."/></custom> '
            "to the model, one value per joint in N m",
        )
    spec, obstacles = scene_spec(robot, task.obstacles)
    for name, label in zip(obstacles, obstacle_names(task.obstacles), strict=True):
        geom = spec.geom(name)  # the workbench, named as in the task, collides with arm and product
        geom.name, geom.contype, geom.conaffinity = label, SCENE_BITS, SCENE_BITS | ARM_BITS
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = IMPRATIO
    spec.option.noslip_iterations = NOSLIP_ITERATIONS
    moving = {robot.model.body(b).name for b in range(robot.model.nbody) if robot.model.body_weldid[b] != 0}
    for geom in spec.geoms:
        if geom.group == ARM_GROUP and geom.parent.name in moving:
            geom.contype, geom.conaffinity = ARM_BITS, SCENE_BITS
    half = np.array(product.size) / 2.0
    axes = product_frame(task)  # the physical box's axes in the tool frame
    incline = 0.0
    for name, k in (("pick_line", product.pick), ("place_line", product.place)):
        centre, R_tool = _product_pose(task, k)
        R = R_tool @ axes
        normal = R[:, 2]  # the line's surface normal, out of the line: the box's up axis
        surface = centre - (half[2] + LINE_GAP) * normal  # under the box's bottom face
        spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(surface - normal * LINE_DEPTH / 2.0).tolist(),
            quat=dq.quat_from_matrix(R).tolist(),
            size=[half[0] + LINE_MARGIN, half[1] + LINE_MARGIN, LINE_DEPTH / 2.0],
            contype=SCENE_BITS,
            conaffinity=SCENE_BITS | ARM_BITS,
            friction=[FRICTION, 0.005, 0.0001],
            rgba=[0.3, 0.3, 0.3, 1.0],
        )
        if name == "place_line":
            incline = float(np.arccos(np.clip(normal[2], -1.0, 1.0)))
    centre, R_tool = _product_pose(task, product.pick)
    body = spec.worldbody.add_body(
        name="product", pos=centre.tolist(), quat=dq.quat_from_matrix(R_tool @ axes).tolist()
    )
    body.add_freejoint(name="product")
    body.add_geom(
        name="product",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=half.tolist(),
        mass=PRODUCT_MASS,
        contype=SCENE_BITS,
        conaffinity=SCENE_BITS | ARM_BITS,
        friction=[FRICTION, 0.005, 0.0001],
        rgba=[0.2, 0.5, 0.9, 1.0],
    )
    hand = robot.model.body(int(robot.model.site_bodyid[robot.tool_site])).name
    spec.add_equality(
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=hand,
        name2="product",
        active=False,
    )
    parent = hand
    for _ in range(3):  # the gripper: the hand and the links next to it may touch what they hold
        spec.add_exclude(bodyname1=parent, bodyname2="product")
        owner = spec.body(parent).parent
        if owner is None or owner.name in ("", "world"):
            break
        parent = owner.name
    for j, limit in zip(robot.joint_names, robot.effort_limit, strict=True):
        spec.add_actuator(
            name=j,
            target=j,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=True,
            ctrlrange=[-float(limit), float(limit)],
        )
    return spec, incline


def product_frame(task: Task) -> Array:
    """The physical product box's axes in the tool frame: z along the product's up axis
    (:meth:`qpmp.Product.up_axis`, world z at the pick waypoint, so that it rests flat on the
    horizontal pick line), x the tool's x made perpendicular to it. It is the tool frame itself
    when the tool's z is vertical at the pick waypoint."""
    assert task.product is not None
    up = task.product.up_axis(task.waypoints)
    x = np.array([1.0, 0.0, 0.0]) - up[0] * up
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - up[1] * up
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(up, x), up])


def _check(traj: Trajectory, task: Task, gain: float) -> None:
    check_pair(traj, task)
    if not is_number(gain) or not (0.0 < gain < np.inf):
        raise OptionError("gain", gain, "expected a positive finite natural frequency (rad/s)")
    if gain * TIMESTEP > 1.0:  # the loop is designed in continuous time: ω_n Δt well below 1
        raise OptionError(
            "gain", gain, f"must be at most {1.0 / TIMESTEP:g} rad/s, the rate of the physics steps"
        )
    if task.product is None:
        raise OptionError("task.product", None, "execution carries a product: the task has none")
    if len(traj.t) < 2 or not np.all(np.diff(traj.t) > 0.0):
        raise OptionError("traj.t", "non-increasing", "the times must increase strictly")
    if traj.qd is None:
        raise OptionError("traj", "a plan at fixed dt", "execute a retimed trajectory (qpmp.retime)")
    ends = traj.segment_ends()
    if len(ends) < len(task.waypoints) or traj.status is not Status.SUCCESS:
        raise OptionError("traj", traj.status.name, "the plan does not reach every waypoint")


def execute(traj: Trajectory, task: Task, gain: float = GAIN) -> Execution:
    """Run the retimed ``traj`` of ``task`` in MuJoCo physics (see the module docstring); ``gain`` is
    the computed-torque loop's natural frequency (rad/s, critically damped)."""
    _check(traj, task, gain)
    assert task.product is not None and traj.qd is not None
    robot, product = task.robot, task.product
    spec, incline = execution_spec(task)
    box = product_frame(task)
    model = spec.compile()
    data = mujoco.MjData(model)
    n = robot.n
    effort = np.asarray(robot.effort_limit)
    reference = CubicHermiteSpline(traj.t - traj.t[0], traj.q, traj.qd)
    ends = traj.segment_ends()
    t_pick, t_place = traj.t[ends[product.pick]] - traj.t[0], traj.t[ends[product.place]] - traj.t[0]
    duration = traj.t[-1] - traj.t[0]
    tool = robot.model.site("tool").id
    hand = int(model.site_bodyid[tool])
    product_body = model.body("product").id
    weld = 0
    watched, contact_name = _contact_table(model)
    product_geom = model.geom("product").id
    data.qpos[:n] = traj.q[0]
    mujoco.mj_forward(model, data)
    kp, kd = gain * gain, 2.0 * gain
    M = np.zeros((model.nv, model.nv))
    ts, qs, refs, errors = [], [], [], []
    frame_t: list[float] = []
    frame_qpos: list[Array] = []
    ratio, clipped = 0.0, 0
    run = Execution(task.name, traj.method, np.zeros(0), np.zeros((0, n)), np.zeros((0, n)), 0.0, 0.0, 0.0, 0)
    run.line_incline = incline
    picked = released = False
    at_rest_since, rest_start = None, None
    steps = int(np.ceil((duration + SETTLE_TIME + HOLD_TIME) / TIMESTEP))
    # the clock as the loop advances it (t += TIMESTEP, summed in order) and the reference on it,
    # evaluated at once for the times before the trajectory's end (and once at the end itself)
    clock = np.add.accumulate(np.append(0.0, np.full(steps, TIMESTEP)))
    moving = int(np.searchsorted(clock, duration))  # clock[:moving] < duration
    q_ref_at = reference(np.append(clock[:moving], duration))
    qd_ref_at, qdd_ref_at = reference.derivative(1)(clock[:moving]), reference.derivative(2)(clock[:moving])
    at_rest = np.zeros(n)
    times = clock.tolist()
    for k in range(steps):
        t = times[k]
        q_ref = q_ref_at[min(k, moving)]
        qd_ref, qdd_ref = (qd_ref_at[k], qdd_ref_at[k]) if k < moving else (at_rest, at_rest)
        mujoco.mj_fullM(model, data, M)
        e, ed = q_ref - data.qpos[:n], qd_ref - data.qvel[:n]
        torque = (
            M[:n, :n] @ (qdd_ref + kp * e + kd * ed)
            + data.qfrc_bias[:n]
            + model.dof_damping[:n] * data.qvel[:n]
        )
        magnitude = np.abs(torque)
        ratio = max(ratio, float(np.max(magnitude / effort)))
        clipped += int(np.any(magnitude > effort))
        data.ctrl[:n] = np.clip(torque, -effort, effort)
        if not picked and t >= t_pick:
            picked = True
            run.pick_error = _grip_error(data, tool, product_body, product.offset, box)
            if run.pick_error[0] <= GRIP_TOLERANCE[0] and run.pick_error[1] <= GRIP_TOLERANCE[1]:
                _weld_seat(model, data, weld, hand, tool, product.offset, box)
                run.picked = True
        if run.picked and not released and t >= t_place:
            released = True
            data.eq_active[weld] = 0
        mujoco.mj_step(model, data)
        t = times[k + 1]
        if len(frame_t) * FRAME_STEP <= t:
            frame_t.append(t)
            frame_qpos.append(data.qpos.copy())
        if data.ncon:
            pairs = data.contact.geom
            for g1, g2 in pairs[watched[pairs[:, 0], pairs[:, 1]]].tolist():
                run.contacts.setdefault(contact_name[g1, g2], round(t, 4))
        if t <= duration + TIMESTEP / 2:
            ts.append(t)
            qs.append(data.qpos[:n].copy())
            refs.append(q_ref_at[min(k + 1, moving)])
            errors.append(float(np.linalg.norm(data.site_xpos[tool] - robot.fk(refs[-1])[:3, 3])))
        elif released or not run.picked:
            speed = np.linalg.norm(data.qvel[n : n + 3]) + 0.1 * np.linalg.norm(data.qvel[n + 3 : n + 6])
            if at_rest_since is None and speed < REST_SPEED:
                at_rest_since, rest_start = t, data.xpos[product_body].copy()
            elif at_rest_since is not None and speed >= REST_SPEED * 10:
                at_rest_since = None
            if at_rest_since is not None and t - at_rest_since >= HOLD_TIME:
                break
    run.t, run.q, run.q_ref = np.array(ts), np.array(qs), np.array(refs)
    run.frames_t, run.frames_qpos = np.array(frame_t), np.array(frame_qpos)
    beyond = np.maximum(robot.lower - run.q_ref, 0.0) + np.maximum(run.q_ref - robot.upper, 0.0)
    run.reference_beyond_limits = {
        name: float(beyond[:, j].max())
        for j, name in enumerate(robot.joint_names)
        if beyond[:, j].max() > 0.0
    }
    run.tracking_error_max = float(max(errors)) if errors else 0.0
    run.tracking_error_rms = float(np.sqrt(np.mean(np.square(errors)))) if errors else 0.0
    run.torque_ratio_max, run.clipped_steps = ratio, clipped
    centre, R_tool = _product_pose(task, product.place)
    run.product_position_error = float(np.linalg.norm(data.xpos[product_body] - centre))
    run.product_angle_error = dq.rotation_angle(R_tool @ box, data.xmat[product_body].reshape(3, 3))
    run.product_drift = (
        float(np.linalg.norm(data.xpos[product_body] - rest_start)) if rest_start is not None else np.inf
    )
    place_line = model.geom("place_line").id
    run.on_place_line = any(
        {int(c.geom1), int(c.geom2)} == {product_geom, place_line} for c in data.contact[: data.ncon]
    )
    run.placed = bool(
        run.picked
        and run.on_place_line
        and run.product_position_error <= PLACE_TOLERANCE[0]
        and run.product_angle_error <= PLACE_TOLERANCE[1]
        and run.product_drift <= 1e-3
    )
    run.message = _message(run)
    return run


def _contact_table(model: mujoco.MjModel) -> tuple[NDArray[np.bool_], dict[tuple[int, int], str]]:
    """Which geom pairs' contacts an execution reports, as a (ngeom, ngeom) table, and their names:
    an arm geom touching anything but another arm geom or the product ("left_hand / table"), and
    the product touching anything but the arm and the two lines ("product / table")."""
    arm = {g for g in range(model.ngeom) if model.geom_contype[g] == ARM_BITS}
    names = [model.geom(g).name or f"geom{g}" for g in range(model.ngeom)]
    product = model.geom("product").id
    lines = {model.geom("pick_line").id, model.geom("place_line").id}
    watched = np.zeros((model.ngeom, model.ngeom), dtype=bool)
    named: dict[tuple[int, int], str] = {}
    for a in range(model.ngeom):
        for b in range(model.ngeom):
            if a == b:
                continue
            pair = {a, b}
            on_arm, other = pair & arm, pair - arm
            if on_arm and other and not other <= {product}:
                named[a, b] = f"{names[next(iter(on_arm))]} / {names[next(iter(other))]}"
            elif product in pair and not (pair - {product}) <= lines and not on_arm:
                named[a, b] = f"product / {names[next(iter(pair - {product}))]}"
            else:
                continue
            watched[a, b] = True
    return watched, named


def _grip_error(
    data: mujoco.MjData, tool: int, product: int, offset: Array, box: Array
) -> tuple[float, float]:
    """Distance and angle of the product from where the tool would hold it."""
    R_tool = data.site_xmat[tool].reshape(3, 3)
    held = data.site_xpos[tool] + R_tool @ offset
    return float(np.linalg.norm(data.xpos[product] - held)), dq.rotation_angle(
        R_tool @ box, data.xmat[product].reshape(3, 3)
    )


def _weld_seat(
    model: mujoco.MjModel, data: mujoco.MjData, weld: int, hand: int, tool: int, offset: Array, box: Array
) -> None:
    """Switch the gripper's weld on with the product in its seat: the held pose (centre at the
    tool's ``offset``, axes ``box`` in the tool frame), as a gripper centres what it closes on."""
    R_hand = data.xmat[hand].reshape(3, 3)
    R_tool = data.site_xmat[tool].reshape(3, 3)
    seat_pos = data.site_xpos[tool] + R_tool @ offset
    model.eq_data[weld, 0:3] = 0.0
    model.eq_data[weld, 3:6] = R_hand.T @ (seat_pos - data.xpos[hand])
    model.eq_data[weld, 6:10] = dq.quat_from_matrix(R_hand.T @ R_tool @ box)
    data.eq_active[weld] = 1


def _message(run: Execution) -> str:
    parts = [
        f"tracking max {run.tracking_error_max * 1000:.1f} mm (RMS {run.tracking_error_rms * 1000:.1f})",
        f"peak torque {run.torque_ratio_max:.2f} of the limit"
        + (f", clipped on {run.clipped_steps} steps" if run.clipped_steps else ""),
    ]
    if not run.picked:
        error, angle = run.pick_error
        parts.append(
            f"not picked: the product was {error * 1000:.1f} mm, {np.degrees(angle):.1f}° off the tool"
        )
    else:
        parts.append(
            f"product {run.product_position_error * 1000:.1f} mm, "
            f"{np.degrees(run.product_angle_error):.2f}° from the place pose"
            + ("" if run.on_place_line else ", not on the place line")
        )
    if run.reference_beyond_limits:
        parts.append(
            "the plan leaves the joint ranges, which the physics holds: "
            + ", ".join(f"{k} by {v:.2f} rad" for k, v in run.reference_beyond_limits.items())
        )
    if run.contacts:
        parts.append("contacts: " + ", ".join(f"{k} at {v:.2f} s" for k, v in run.contacts.items()))
    return ("placed: " if run.placed else "not placed: ") + "; ".join(parts)

"""Evaluation of a trajectory, measured independently of the planners' constraint code.

Everything here is recomputed from the joint path ``traj.q`` with MuJoCo directly: the tool pose
from a fresh ``MjData`` of the robot-plus-scene model, clearances from MuJoCo's own
``mj_geomDistance`` (not ``qpmp.collision`` or ``qpmp.self_collision``), limits from the compiled
model's ``jnt_range`` and ``velocity_limit``. Own-body and self clearance use the pairs of the
model's allowed-collision list, read here from the compiled model's ``<exclude>`` entries and body
tree. Nothing calls into the planners.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from qpmp import dualquat as dq
from qpmp._typing import Array
from qpmp.scene import PRODUCT_GEOM, scene_model
from qpmp.task import Task
from qpmp.trajectory import Trajectory

DIST_MAX = 10.0  # metres: clearances beyond this are reported as this
OWN_DIST_MAX = 1.0  # metres: own-body and self clearances beyond this are reported as this
LIMIT_TOL = 1e-9  # rad: a joint further than this outside its range is a violation
SPEED_RTOL = 1e-6  # a speed above (1 + this) x its limit is a violation
HOLD_TOL = 1e-9  # waypoint rotations this close to R_0 count as "holding the orientation"


@dataclass(frozen=True)
class WaypointResult:
    """How close the trajectory came to one waypoint, at the row that ends its segment."""

    name: str
    row: int
    position_error: float  # m (Eq. 3.7)
    phi: float  # quaternion distance (Eq. 3.8)
    angle_error: float  # rad
    reached: bool  # position_error < tol_d and phi < tol_phi


@dataclass(frozen=True)
class SwitchJump:
    """The joint step at a waypoint switch (the report's micro-flaw, Section 4.3)."""

    row: int  # first row of the new segment
    step_before: float  # |Δθ| of the last step into the reached waypoint, rad
    step_after: float  # |Δθ| of the first step towards the next waypoint, rad
    ratio_to_median: float  # step_after / median step inside segments


@dataclass
class Report:
    """Measured quality of one trajectory on one task."""

    task: str
    method: str
    status: str
    steps: int
    compute_time: float
    waypoints: list[WaypointResult]
    all_reached: bool
    orientation_drift: float | None  # max angle from R_0 (rad) when the task holds R_0, else None
    obstacle_centre: list[float] | None  # statement (3)'s P_obstacle: centre of the obstacles' bounds
    ee_obstacle_distance: float | None  # statement (3): min |P_i - P_obstacle|
    clearance: float  # min signed distance, any robot geom or the carried product to any obstacle (MuJoCo)
    clearance_row: int
    clearance_pair: tuple[str, str]
    clearance_per_link: dict[str, float]
    penetrating_rows: int  # rows with negative clearance
    joint_limit_violations: int  # (row, joint) entries outside the range
    joint_limit_worst: float  # largest excess beyond a limit, rad
    joint_limit_worst_joint: str
    joint_limit_excess: dict[str, float]
    peak_speed: dict[str, float]  # max |Δθ|/dt per joint, rad/s
    speed_ratio: float  # max over joints of peak speed / velocity limit
    velocity_violations: int  # (step, joint) entries above the limit
    dt: float
    median_step: float  # median |Δθ| inside segments, rad
    self_clearance: float  # min signed distance between two moving geoms (and the carried product), m
    self_clearance_pair: tuple[str, str]
    body_clearance: float  # min signed distance, a moving geom or the product to a static robot geom, m
    body_clearance_pair: tuple[str, str]
    own_penetrating_rows: int  # rows with a negative self or own-body clearance
    product_tilt_max: float | None  # rad: max angle of the held product's up axis from world z
    product_tilt_beyond_ends: float | None  # rad: max over carried segments of tilt beyond its two ends
    escapes: int  # escapes the plan took
    valid: bool  # SUCCESS and no penetration of any kind, no joint-limit or velocity violation
    switch_jumps: list[SwitchJump] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        out = asdict(self)
        for key in ("clearance_pair", "self_clearance_pair", "body_clearance_pair"):
            out[key] = list(getattr(self, key))
        return out


def _phi(Ra: Array, Rb: Array) -> float:
    qa, qb = np.zeros(4), np.zeros(4)
    mujoco.mju_mat2Quat(qa, Ra.reshape(-1))
    mujoco.mju_mat2Quat(qb, Rb.reshape(-1))
    return float(min(np.linalg.norm(qa - qb), np.linalg.norm(qa + qb)))


@dataclass(frozen=True)
class Measurements:
    """Per-row quantities measured with MuJoCo: tool poses and every geom–obstacle distance.

    ``clearance[i, a, b]`` is the signed distance at row ``i`` from ``geom_names[a]`` (robot
    collision geoms, then the product) to obstacle ``b``; ``DIST_MAX`` where farther, and on
    the product's rows while it is not carried. ``own_clearance[i, k]`` is the same for the robot's
    own pair ``own_pairs[k]`` (self, or own-body where ``own_static[k]``).
    """

    positions: Array
    rotations: Array
    clearance: Array
    geom_names: list[str]
    carrying: NDArray[np.bool_]
    own_clearance: Array  # (rows, pairs): signed distance of each own pair, OWN_DIST_MAX where farther
    own_pairs: list[tuple[str, str]]
    own_static: NDArray[np.bool_]  # per own pair: is its second geom static (an own-body pair)?


def carried_rows(traj: Trajectory, task: Task) -> NDArray[np.bool_]:
    """For every row of ``traj``: is the task's product held at the tool?"""
    if task.product is None:
        return np.zeros(len(traj.q), dtype=bool)
    return task.product.carried(traj.segment)


def measure(traj: Trajectory, task: Task) -> Measurements:
    """Tool poses and clearances of every row of ``traj``, from a fresh MuJoCo model of the scene."""
    robot = task.robot
    model, obstacle_ids = scene_model(robot, task.obstacles, task.product)
    data = mujoco.MjData(model)
    tool = model.site("tool").id
    q = np.asarray(traj.q, dtype=float)
    rows = len(q)
    geom_names = [g.name for g in robot.collision_geoms]
    if task.product is not None:
        geom_names.append(PRODUCT_GEOM)
    carrying = carried_rows(traj, task)
    robot_geoms = [model.geom(name).id for name in geom_names]

    own_a, own_b, static = own_pairs(model, robot_geoms)
    product_pair = np.array([model.geom(g).name == PRODUCT_GEOM for g in own_a], dtype=bool)
    own_a_arr, own_b_arr = np.array(own_a, dtype=np.intp), np.array(own_b, dtype=np.intp)
    reach = model.geom_rbound[own_a_arr] + model.geom_rbound[own_b_arr]
    positions = np.empty((rows, 3))
    rotations = np.empty((rows, 3, 3))
    clearance = np.full((rows, len(robot_geoms), len(obstacle_ids)), DIST_MAX)
    own = np.full((rows, len(own_a)), OWN_DIST_MAX)
    for i in range(rows):
        data.qpos[:] = q[i]
        mujoco.mj_kinematics(model, data)
        positions[i] = data.site_xpos[tool]
        rotations[i] = data.site_xmat[tool].reshape(3, 3)
        for a, g in enumerate(robot_geoms):
            if geom_names[a] == PRODUCT_GEOM and not carrying[i]:
                continue
            for b, o in enumerate(obstacle_ids):
                clearance[i, a, b] = mujoco.mj_geomDistance(model, data, g, o, DIST_MAX, None)
        # MuJoCo's bounding spheres: pairs that cannot come within OWN_DIST_MAX are not queried
        gap = np.linalg.norm(data.geom_xpos[own_a_arr] - data.geom_xpos[own_b_arr], axis=1) - reach
        for k in np.flatnonzero(gap < OWN_DIST_MAX).tolist():
            if product_pair[k] and not carrying[i]:
                continue
            own[i, k] = mujoco.mj_geomDistance(model, data, own_a[k], own_b[k], OWN_DIST_MAX, None)
    names = [(model.geom(a).name, model.geom(b).name) for a, b in zip(own_a, own_b, strict=True)]
    return Measurements(positions, rotations, clearance, geom_names, carrying, own, names, static)


def own_pairs(model: mujoco.MjModel, geoms: list[int]) -> tuple[list[int], list[int], NDArray[np.bool_]]:
    """The pairs of the robot's collision geoms (and the product, if among ``geoms``) that count:
    on different bodies, not both static, not an ``<exclude>`` entry of the model, and for the
    product not its own link, that link's parent across a joint or a child of it. Returns the
    first geoms, the second geoms (the static one second), and which pairs are own-body pairs."""
    excluded = set()
    for signature in model.exclude_signature:
        b1, b2 = int(signature) >> 16, int(signature) & 0xFFFF
        excluded |= {(b1, b2), (b2, b1)}
    weld = model.body_weldid
    first, second, static = [], [], []
    for i, ga in enumerate(geoms):
        for gb in geoms[i + 1 :]:
            ba, bb = int(model.geom_bodyid[ga]), int(model.geom_bodyid[gb])
            fixed_a, fixed_b = weld[ba] == 0, weld[bb] == 0
            if ba == bb or (fixed_a and fixed_b) or (ba, bb) in excluded:
                continue
            if PRODUCT_GEOM in (model.geom(ga).name, model.geom(gb).name):
                hand, other = (ba, bb) if model.geom(ga).name == PRODUCT_GEOM else (bb, ba)
                hand_group, other_group = weld[hand], weld[other]
                if other_group in (hand_group, weld[model.body_parentid[hand_group]]) or (
                    weld[model.body_parentid[other_group]] == hand_group
                ):
                    continue
            a, b = (gb, ga) if fixed_a else (ga, gb)
            first.append(a)
            second.append(b)
            static.append(bool(fixed_a or fixed_b))
    return first, second, np.array(static, dtype=bool)


def evaluate(traj: Trajectory, task: Task) -> Report:
    """Measure ``traj`` on ``task``: waypoint errors, orientation, clearance, limits, speeds, jumps."""
    robot = task.robot
    model = robot.model
    q = np.asarray(traj.q, dtype=float)
    rows = len(q)
    m = measure(traj, task)
    positions, rotations, clearance, geom_names = m.positions, m.rotations, m.clearance, m.geom_names

    tol_d = float(traj.options.get("tol_d", 0.01))
    tol_phi = float(traj.options.get("tol_phi", 0.01))
    waypoints = []
    for k, row in enumerate(traj.segment_ends()):
        W = task.waypoints[k]
        err = float(np.linalg.norm(positions[row] - W[:3, 3]))
        phi = _phi(rotations[row], W[:3, :3])
        waypoints.append(
            WaypointResult(
                task.waypoint_names[k],
                row,
                err,
                phi,
                dq.rotation_angle(rotations[row], W[:3, :3]),
                err < task.position_tolerance(k, tol_d) and phi < tol_phi,
            )
        )

    R0 = rotations[0]
    holds = all(np.abs(W[:3, :3] - R0).max() < HOLD_TOL for W in task.waypoints)
    drift = max(dq.rotation_angle(R0, R) for R in rotations) if holds else None

    if task.obstacles:
        lo = np.min([b.lower for b in task.obstacles], axis=0)
        hi = np.max([b.upper for b in task.obstacles], axis=0)
        centre = (lo + hi) / 2
        ee_obstacle: float | None = float(np.linalg.norm(positions - centre, axis=1).min())
        centre_list: list[float] | None = centre.tolist()
    else:
        ee_obstacle, centre_list = None, None

    if clearance.size:
        worst_row, a, b = (int(x) for x in np.unravel_index(int(np.argmin(clearance)), clearance.shape))
        min_clear = float(clearance[worst_row, a, b])
        pair = (geom_names[a], task.obstacle_names[b])
        per_link = {name: float(clearance[:, k].min()) for k, name in enumerate(geom_names)}
        penetrating = int(np.sum(clearance.min(axis=(1, 2)) < 0.0))
    else:
        worst_row, min_clear, pair, per_link, penetrating = 0, DIST_MAX, ("", ""), {}, 0

    lower, upper = model.jnt_range[: robot.n, 0], model.jnt_range[: robot.n, 1]
    excess = np.maximum(lower - q, 0.0) + np.maximum(q - upper, 0.0)
    worst_joint = int(np.argmax(excess.max(axis=0)))
    joint_names = [model.joint(j).name for j in range(robot.n)]

    vmax = np.asarray(model.numeric("velocity_limit").data)
    steps = np.diff(q, axis=0)
    speed = np.abs(steps) / np.diff(traj.t)[:, None] if len(steps) else np.zeros((0, robot.n))
    peak = speed.max(axis=0) if len(speed) else np.zeros(robot.n)

    norms = np.linalg.norm(steps, axis=1)
    switch_rows = [r for r in traj.segment_ends()[:-1] if 0 < r < rows - 1]
    inside = np.setdiff1d(np.arange(len(norms)), np.array(switch_rows, dtype=int))
    median = float(np.median(norms[inside])) if inside.size else 0.0
    jumps = [
        SwitchJump(r, float(norms[r - 1]), float(norms[r]), float(norms[r] / median) if median else 0.0)
        for r in switch_rows
    ]

    own, own_names, own_static = m.own_clearance, m.own_pairs, m.own_static

    def worst_pair(mask: NDArray[np.bool_]) -> tuple[float, tuple[str, str]]:
        if not mask.any() or not own.size:
            return OWN_DIST_MAX, ("", "")
        sub = own[:, mask]
        k = int(np.argmin(sub.min(axis=0)))
        return float(sub[:, k].min()), own_names[int(np.flatnonzero(mask)[k])]

    self_clear, self_pair = worst_pair(~own_static)
    body_clear, body_pair = worst_pair(own_static)
    own_penetrating = int(np.sum(own.min(axis=1) < 0.0)) if own.size else 0

    tilt_max: float | None = None
    beyond: float | None = None
    if task.product is not None and m.carrying.any():
        # the product rests on a horizontal line at pick: its up axis is world z there
        up = task.waypoints[task.product.pick][:3, :3].T @ np.array([0.0, 0.0, 1.0])
        tilt = np.arccos(np.clip(rotations[:, 2, :] @ up, -1.0, 1.0))
        tilt_max = float(tilt[m.carrying].max())
        ends = traj.segment_ends()
        beyond = max(
            float(
                tilt[traj.segment == k].max() - max(tilt[np.flatnonzero(traj.segment == k)[0]], tilt[ends[k]])
            )
            for k in np.unique(traj.segment[m.carrying])
        )

    status_ok = traj.status.name == "SUCCESS" and len(waypoints) == len(task.waypoints)
    valid = bool(
        status_ok
        and all(w.reached for w in waypoints)
        and penetrating == 0
        and own_penetrating == 0
        and not np.any(excess > LIMIT_TOL)
        and not np.any(speed > vmax * (1.0 + SPEED_RTOL))
    )

    return Report(
        task=task.name,
        method=traj.method,
        status=traj.status.name,
        steps=traj.steps,
        compute_time=traj.compute_time,
        waypoints=waypoints,
        all_reached=len(waypoints) == len(task.waypoints) and all(w.reached for w in waypoints),
        orientation_drift=drift,
        obstacle_centre=centre_list,
        ee_obstacle_distance=ee_obstacle,
        clearance=min_clear,
        clearance_row=worst_row,
        clearance_pair=pair,
        clearance_per_link=per_link,
        penetrating_rows=penetrating,
        joint_limit_violations=int(np.sum(excess > LIMIT_TOL)),
        joint_limit_worst=float(excess.max()) if excess.size else 0.0,
        joint_limit_worst_joint=joint_names[worst_joint],
        joint_limit_excess={n: float(excess[:, j].max()) for j, n in enumerate(joint_names)},
        peak_speed={n: float(peak[j]) for j, n in enumerate(joint_names)},
        speed_ratio=float(np.max(peak / vmax)),
        velocity_violations=int(np.sum(speed > vmax * (1.0 + SPEED_RTOL))),
        dt=traj.dt,
        median_step=median,
        self_clearance=self_clear,
        self_clearance_pair=self_pair,
        body_clearance=body_clear,
        body_clearance_pair=body_pair,
        own_penetrating_rows=own_penetrating,
        product_tilt_max=tilt_max,
        product_tilt_beyond_ends=beyond,
        escapes=len(traj.escapes),
        valid=valid,
        switch_jumps=jumps,
    )

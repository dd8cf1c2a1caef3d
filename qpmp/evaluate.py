"""Evaluation of a trajectory, measured independently of the planners' constraint code.

Everything here is recomputed from the joint path ``traj.q`` with MuJoCo directly: the tool pose
from a fresh ``MjData`` of the robot-plus-scene model, clearances from MuJoCo's own
``mj_geomDistance`` (not ``qpmp.collision`` or ``qpmp.self_collision``), limits from the compiled
model's ``jnt_range`` and ``velocity_limit``. Own-body and self clearance use the pairs of the
model's allowed-collision list, read here from the compiled model's ``<exclude>`` entries and body
tree. Nothing calls into the planners.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from qpmp import dualquat as dq
from qpmp._typing import Array
from qpmp.scene import PRODUCT_GEOM, scene_model
from qpmp.task import Task
from qpmp.trajectory import Trajectory, check_pair

DIST_MAX = 10.0  # metres: clearances beyond this are reported as this
OWN_DIST_MAX = 1.0  # metres: own-body and self clearances beyond this are reported as this
LIMIT_TOL = 1e-9  # rad: a joint further than this outside its range is a violation
SPEED_RTOL = 1e-6  # a speed above (1 + this) x its limit is a violation
HOLD_TOL = 1e-9  # waypoint rotations this close to R_0 count as "holding the orientation"
SKIP_MARGIN = 1e-3  # m: a pair is queried unless a lower bound on its distance exceeds the nearest by this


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
    """Per-row quantities measured with MuJoCo: tool poses, each geom's nearest obstacle and the
    nearest own pairs.

    ``clearance[i, a]`` is the signed distance at row ``i`` from ``geom_names[a]`` (robot collision
    geoms, then the product) to its nearest obstacle, ``obstacle[i, a]`` (the first of equals);
    ``DIST_MAX`` where farther, and on the product's rows while it is not carried (no columns
    without obstacles). ``self_clearance[i]`` is the signed distance of the nearest self pair (two
    moving geoms) at row ``i``, ``self_pair[i]`` its index into ``own_pairs`` (the first of
    equals); ``body_clearance`` and ``body_pair`` the same for the own-body pairs (a moving geom
    and a static one); ``OWN_DIST_MAX`` where farther (and the category's first pair, or -1
    without one). Each is the minimum of MuJoCo's ``mj_geomDistance`` over every candidate; a
    candidate is not queried only where a lower bound on its distance (:func:`_box_bounds`,
    :func:`_sphere_bounds`) exceeds the nearest found by more than ``SKIP_MARGIN``.
    """

    positions: Array
    rotations: Array
    clearance: Array  # (rows, geoms) or (rows, 0) without obstacles
    obstacle: NDArray[np.intp]
    geom_names: list[str]
    carrying: NDArray[np.bool_]
    self_clearance: Array  # (rows,)
    self_pair: NDArray[np.intp]
    body_clearance: Array  # (rows,)
    body_pair: NDArray[np.intp]
    own_pairs: list[tuple[str, str]]
    own_static: NDArray[np.bool_]  # per own pair: is its second geom static (an own-body pair)?


def carried_rows(traj: Trajectory, task: Task) -> NDArray[np.bool_]:
    """For every row of ``traj``: is the task's product held at the tool?"""
    if task.product is None:
        return np.zeros(len(traj.q), dtype=bool)
    return task.product.carried(traj.segment)


def _sphere_bounds(data: mujoco.MjData, a: NDArray[np.intp], b: NDArray[np.intp], reach: Array) -> Array:
    """``‖c_a - c_b‖ - (ρ_a + ρ_b)`` per pair (``reach`` the sums of MuJoCo's ``geom_rbound``,
    about ``geom_xpos``): the signed distance of the geoms' bounding spheres, no more than the
    geoms' (penetration included: shapes inside the spheres are no deeper in each other)."""
    return np.linalg.norm(data.geom_xpos[a] - data.geom_xpos[b], axis=1) - reach


def _box_bounds(
    data: mujoco.MjData, rbound: Array, geoms: NDArray[np.intp], boxes: NDArray[np.intp], half: Array
) -> Array:
    """(geoms, boxes): the signed distance of each geom's bounding sphere to each box (half extents
    ``half``, any orientation), no more than the geom's: outside the box ``‖max(|l| - h, 0)‖ - ρ``,
    inside it ``max(|l| - h) - ρ``, for ``l`` the sphere's centre in the box's frame."""
    rel = data.geom_xpos[geoms][:, None, :] - data.geom_xpos[boxes][None, :, :]
    local = np.abs(np.einsum("bji,gbj->gbi", data.geom_xmat[boxes].reshape(-1, 3, 3), rel)) - half
    worst = local.max(axis=2)  # > 0 where the centre lies outside the box
    outside = np.maximum(local, 0.0)
    depth = np.where(worst > 0.0, np.sqrt(np.einsum("gbi,gbi->gb", outside, outside)), worst)
    return depth - rbound[geoms][:, None]


def _nearest(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    pairs: Sequence[tuple[int, int]],
    bound: Sequence[float],
    order: Sequence[int],
    first: int,
    far: float,
) -> tuple[float, int]:
    """The smallest ``mj_geomDistance`` of ``pairs[k]`` (up to ``far``) over the candidates
    ``order`` (ascending in their lower bounds ``bound[k]``) and its ``k``, the least of equals;
    ``(far, first)`` if none is nearer than ``far``. The search stops at a bound above the nearest
    plus ``SKIP_MARGIN``: no candidate after it can be nearer."""
    best, best_k = far, first
    for k in order:
        if bound[k] > best + SKIP_MARGIN:
            break
        d = mujoco.mj_geomDistance(model, data, *pairs[k], far, None)
        if d < best or (d == best and k < best_k):
            best, best_k = d, k
    return best, best_k


def measure(traj: Trajectory, task: Task) -> Measurements:
    """Tool poses, each geom's nearest obstacle and the nearest own pairs of every row of
    ``traj``, from a fresh MuJoCo model of the scene."""
    check_pair(traj, task)
    robot = task.robot
    model, obstacle_ids = scene_model(robot, task.obstacles, task.product)
    data = mujoco.MjData(model)
    tool = model.site("tool").id
    q = np.asarray(traj.q, dtype=float)
    rows = len(q)
    geom_names = [g.name for g in robot.collision_geoms]
    if task.product is not None:
        geom_names.append(PRODUCT_GEOM)
    carrying = carried_rows(traj, task).tolist()
    robot_geoms = np.array([model.geom(name).id for name in geom_names], dtype=np.intp)
    is_product = [name == PRODUCT_GEOM for name in geom_names]
    boxes = np.array(obstacle_ids, dtype=np.intp)
    assert np.all(model.geom_type[boxes] == mujoco.mjtGeom.mjGEOM_BOX)  # (scene_model's obstacles)
    half = model.geom_size[boxes]
    to_boxes = [[(g, o) for o in obstacle_ids] for g in robot_geoms.tolist()]
    # a geom welded to the world keeps its distances on every row: measured on the first only
    moving = model.body_weldid[model.geom_bodyid[robot_geoms]] != 0
    searched = np.flatnonzero(moving)

    own_a, own_b, static = own_pairs(model, robot_geoms.tolist())
    own = list(zip(own_a, own_b, strict=True))
    product_pair = np.array(
        [PRODUCT_GEOM in (model.geom(a).name, model.geom(b).name) for a, b in own], dtype=bool
    )  # (the product is either geom of a pair: own_pairs puts a static geom second, not the product)
    own_a_arr, own_b_arr = np.array(own_a, dtype=np.intp), np.array(own_b, dtype=np.intp)
    categories = [np.flatnonzero(~static), np.flatnonzero(static)]  # self pairs, own-body pairs
    rbound = model.geom_rbound
    reach = rbound[own_a_arr] + rbound[own_b_arr]
    positions = np.empty((rows, 3))
    rotations = np.empty((rows, 3, 3))
    clearance = np.full((rows, len(robot_geoms) if len(boxes) else 0), DIST_MAX)
    obstacle = np.zeros(clearance.shape, dtype=np.intp)
    nearest_own = np.full((2, rows), OWN_DIST_MAX)
    nearest_pair = np.array([[c[0] if c.size else -1] * rows for c in categories], dtype=np.intp)
    for i in range(rows):
        data.qpos[:] = q[i]
        mujoco.mj_kinematics(model, data)
        positions[i] = data.site_xpos[tool]
        rotations[i] = data.site_xmat[tool].reshape(3, 3)
        if len(boxes):
            geoms = searched if i else np.arange(len(robot_geoms))
            bounds = _box_bounds(data, rbound, robot_geoms[geoms], boxes, half)
            orders = np.argsort(bounds, axis=1, kind="stable").tolist()
            for a, bound, order in zip(geoms.tolist(), bounds.tolist(), orders, strict=True):
                if not is_product[a] or carrying[i]:  # (the product's rows read DIST_MAX unless carried)
                    clearance[i, a], obstacle[i, a] = _nearest(
                        model, data, to_boxes[a], bound, order, 0, DIST_MAX
                    )
        if not own:
            continue
        bound = _sphere_bounds(data, own_a_arr, own_b_arr, reach)
        counted = bound < OWN_DIST_MAX  # (pairs that cannot come within OWN_DIST_MAX read it)
        if not carrying[i]:
            counted &= ~product_pair
        listed = bound.tolist()
        for c, members in enumerate(categories):
            if members.size:
                candidates = members[counted[members]]
                order = candidates[np.argsort(bound[candidates], kind="stable")].tolist()
                nearest_own[c, i], nearest_pair[c, i] = _nearest(
                    model, data, own, listed, order, int(members[0]), OWN_DIST_MAX
                )
    if len(boxes) and rows:
        clearance[1:, ~moving], obstacle[1:, ~moving] = clearance[0, ~moving], obstacle[0, ~moving]
    names = [(model.geom(a).name, model.geom(b).name) for a, b in own]
    return Measurements(
        positions,
        rotations,
        clearance,
        obstacle,
        geom_names,
        np.array(carrying, dtype=bool),
        nearest_own[0],
        nearest_pair[0],
        nearest_own[1],
        nearest_pair[1],
        names,
        static,
    )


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
    m = measure(traj, task)  # (first: it refuses a trajectory that does not belong to the task)
    robot = task.robot
    model = robot.model
    q = np.asarray(traj.q, dtype=float)
    rows = len(q)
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
        worst_row, a = (int(x) for x in np.unravel_index(int(np.argmin(clearance)), clearance.shape))
        min_clear = float(clearance[worst_row, a])
        pair = (geom_names[a], task.obstacle_names[int(m.obstacle[worst_row, a])])
        per_link = {name: float(clearance[:, k].min()) for k, name in enumerate(geom_names)}
        penetrating = int(np.sum(clearance.min(axis=1) < 0.0))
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

    def worst_pair(nearest: Array, pair: NDArray[np.intp]) -> tuple[float, tuple[str, str]]:
        """The least distance over the rows and its pair (the first of the pairs that reach it)."""
        if not len(nearest) or pair[0] < 0:  # (no rows, or no pair of the kind)
            return OWN_DIST_MAX, ("", "")
        least = float(nearest.min())
        return least, m.own_pairs[int(pair[nearest == least].min())]

    self_clear, self_pair = worst_pair(m.self_clearance, m.self_pair)
    body_clear, body_pair = worst_pair(m.body_clearance, m.body_pair)
    own_penetrating = int(np.sum(np.minimum(m.self_clearance, m.body_clearance) < 0.0))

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

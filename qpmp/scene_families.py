r"""Scene families for stress runs and sweeps: open space, a shelf, a wall with a window, a table,
clutter; and labelled tasks whose waypoints have no collision-free IK.

Every task is built around **witness configurations**: a target pose is the tool pose of a random
configuration within the limits, and the structure is placed around that pose so that the witness
stays valid (clear of every box by ``d_s`` + 1 cm, of the robot's own body by ``d_self`` + 1 cm,
within the limits less the margin). So every waypoint of a feasible task has a collision-free IK
solution by construction; and a structured or clutter task is kept only if RRT-Connect joins each
witness to the next at the planners' safety distances within ``WITNESS_CHECKS`` state tests (a work
budget, so the task set is the same on every machine), so a feasible task has a collision-free
path through every waypoint too. (A waypoint can have valid IK solutions all cut off from the start:
before this check, 3 of 18 feasible elbow table tasks of the stress run had no path found in 60 s.)
The ``open`` family keeps its tasks as they were. The structures are axis-aligned boxes, built
along the horizontal world axis :math:`e` nearest the target's approach axis (tool y; within 30°):

* ``open``: :func:`qpmp.random_tasks.random_task` (1–5 boxes near the straight tool path);
* ``shelf``: a 2 × 2 shelf unit (7 boards) with the first waypoint inside a cell, 8–16 cm deep;
* ``window``: a 1.6 m wall 15–30 cm before the first waypoint, with a 30–45 cm opening to reach
  through (4 boxes);
* ``table``: the first waypoint 8–20 cm under a 0.8 × 0.9 m table top, 15–30 cm in from its edge,
  with four legs down to the floor;
* ``clutter``: 10–30 boxes of 5–20 cm in the arm's workspace, 1–3 waypoints.

The structured families go start → target in the structure → a pose in the open. A share of
tasks (``infeasible_share``) get a small box on the link rigidly holding the tool at one waypoint's
witness: every IK solution of that pose puts the link in the box, so the task is labelled
infeasible (a planner must say so, not stall).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from qpmp._options import check_share, is_switch
from qpmp._typing import Array
from qpmp.collision import CollisionChecker
from qpmp.errors import OptionError, QpmpError
from qpmp.planners.escape import StateValidity, path_exists
from qpmp.random_tasks import check_generator, check_robot_names, check_seeded_count, random_task
from qpmp.robot import Robot, check_robot
from qpmp.scene import Box
from qpmp.self_collision import SelfCollisionChecker
from qpmp.task import Task

FAMILIES = ("open", "shelf", "window", "table", "clutter")
MARGIN = 0.01  # m: witnesses keep this much more than the planners' safety distances
D_SAFE, D_SELF, LIMIT_MARGIN = 0.02, 0.01, 0.02  # the QP's defaults
APPROACH_COS = float(np.cos(np.radians(30.0)))
BOARD = 0.02  # m: shelf board thickness
TRIES = 400
WITNESS_CHECKS = 20_000  # state tests allowed to join two witnesses (a work budget, not time)


@dataclass(frozen=True)
class GeneratedTask:
    """A generated task, its family, and whether it is feasible: every waypoint has a collision-free
    IK solution, joined to the start by a witnessed path except in the ``open`` family
    (``False``: labelled infeasible, a waypoint is blocked for every IK solution)."""

    task: Task
    family: str
    feasible: bool


class _Builder:
    """Shared sampling for one robot."""

    def __init__(self, robot: Robot, rng: np.random.Generator) -> None:
        self.robot = robot
        self.rng = rng
        self.lower, self.upper = robot.lower + 0.1, robot.upper - 0.1
        self.own = SelfCollisionChecker(robot)  # (every state test of the task shares it)
        self.free = self.validity([], D_SAFE + MARGIN, D_SELF + MARGIN)
        statics = [g for g in robot.collision_geoms if g.static]
        robot.forward(np.zeros(robot.n))
        bottoms = [robot.data.geom_xpos[g.geom_id][2] - g.bounding_radius for g in statics]
        self.floor = min([0.0, *bottoms])

    def clear_of_base(self, box: Box, clearance: float = 0.05) -> bool:
        """Whether ``box`` keeps ``clearance`` from every static geom of the robot."""
        d = CollisionChecker(self.robot, [box]).distances(np.zeros(self.robot.n), max_distance=clearance)
        static = [k for k, g in enumerate(self.robot.collision_geoms) if g.static]
        return bool(np.all(d.distance[static] >= clearance))

    def validity(self, boxes: Sequence[Box], d_safe: float, d_self: float) -> StateValidity:
        """The state test among ``boxes`` at these safety distances (the limit margin's)."""
        return StateValidity(self.robot, boxes, None, d_safe, d_self, LIMIT_MARGIN, own=self.own)

    def config(self, boxes: Sequence[Box] = ()) -> Array:
        """A random configuration valid among ``boxes`` (and against the robot itself)."""
        check = self.validity(boxes, D_SAFE + MARGIN, D_SELF + MARGIN)
        for _ in range(TRIES):
            q = self.rng.uniform(self.lower, self.upper)
            if check.valid(q, False):
                return q
        raise QpmpError(f"no valid configuration of {self.robot.name} among {len(boxes)} boxes")

    def valid(self, q: Array, boxes: Sequence[Box]) -> bool:
        """Whether ``q`` is a valid witness among ``boxes``."""
        return self.validity(boxes, D_SAFE + MARGIN, D_SELF + MARGIN).valid(q, False)

    def target(self) -> tuple[Array, Array, Array]:
        """A witness configuration whose approach axis is near a horizontal world axis: (q, pose, e)."""
        axes = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
        for _ in range(TRIES):
            q = self.config()
            T = self.robot.fk(q)
            cosines = axes @ T[:3, 1]
            k = int(np.argmax(cosines))
            if cosines[k] >= APPROACH_COS:
                return q, T, axes[k]
        raise QpmpError(f"no horizontal approach for {self.robot.name}")


def _box(centre: Array, e: Array, along_e: float, lateral: float, vertical: float, name: str) -> Box:
    """An axis-aligned box with extents ``along_e`` along the horizontal axis ``e``, ``lateral``
    across it (horizontally) and ``vertical``."""
    size = np.abs(e) * along_e + np.abs(np.cross([0.0, 0.0, 1.0], e)) * lateral + np.array([0, 0, vertical])
    return Box(centre, size, name=name)


def _grid_start(centre: float, index: int, inner: float) -> float:
    """Coordinate of the outer face of a grid of cells of ``inner`` size and BOARD boards whose
    cell ``index`` is centred at ``centre``."""
    return centre - (index + 0.5) * (inner + BOARD) - BOARD / 2


def _shelf(p: Array, e: Array, rng: np.random.Generator) -> list[Box]:
    w, h, depth = 0.32, 0.26, 0.32
    d_in = rng.uniform(0.08, 0.16)
    lateral = np.cross([0.0, 0.0, 1.0], e)
    col, row = int(rng.integers(0, 2)), int(rng.integers(0, 2))
    cell = (
        p
        + (depth / 2 - d_in) * e
        + rng.uniform(-0.04, 0.04) * lateral
        + np.array([0, 0, rng.uniform(-0.03, 0.03)])
    )
    l0 = _grid_start(float(cell @ lateral), col, w)
    z0 = _grid_start(float(cell[2]), row, h)
    width, height = 2 * (w + BOARD) + BOARD, 2 * (h + BOARD) + BOARD
    depth_centre = float(cell @ e)
    mid_l, mid_z = l0 + width / 2, z0 + height / 2

    def at(along: float, across: float, up: float) -> Array:
        return along * e + across * lateral + np.array([0.0, 0.0, up])

    boxes = [
        _box(at(depth_centre + depth / 2 + BOARD / 2, mid_l, mid_z), e, BOARD, width, height, "shelf_back")
    ]
    for m in range(3):
        boxes.append(
            _box(
                at(depth_centre, l0 + m * (w + BOARD) + BOARD / 2, mid_z),
                e,
                depth,
                BOARD,
                height,
                f"shelf_side{m}",
            )
        )
        boxes.append(
            _box(
                at(depth_centre, mid_l, z0 + m * (h + BOARD) + BOARD / 2),
                e,
                depth,
                width,
                BOARD,
                f"shelf_board{m}",
            )
        )
    return boxes


def _window(p: Array, e: Array, rng: np.random.Generator) -> list[Box]:
    lateral = np.cross([0.0, 0.0, 1.0], e)
    s, ow, oh, t, size = rng.uniform(0.15, 0.3), rng.uniform(0.3, 0.45), rng.uniform(0.3, 0.45), 0.03, 1.6
    centre = p - s * e + rng.uniform(-0.05, 0.05) * lateral + np.array([0, 0, rng.uniform(-0.05, 0.05)])
    side = (size - ow) / 2
    vertical = (size - oh) / 2
    return [
        _box(centre - (ow / 2 + side / 2) * lateral, e, t, side, size, "wall_left"),
        _box(centre + (ow / 2 + side / 2) * lateral, e, t, side, size, "wall_right"),
        _box(centre + np.array([0, 0, oh / 2 + vertical / 2]), e, t, ow, vertical, "wall_top"),
        _box(centre - np.array([0, 0, oh / 2 + vertical / 2]), e, t, ow, vertical, "wall_bottom"),
    ]


def _table(p: Array, e: Array, rng: np.random.Generator, floor: float) -> list[Box]:
    lateral = np.cross([0.0, 0.0, 1.0], e)
    gap, d_in, t, length, width, leg = rng.uniform(0.08, 0.2), rng.uniform(0.15, 0.3), 0.04, 0.8, 0.9, 0.05
    underside = p[2] + gap
    centre = p + (length / 2 - d_in) * e + rng.uniform(-0.1, 0.1) * lateral
    centre[2] = underside + t / 2
    boxes = [_box(centre, e, length, width, t, "table_top")]
    height = underside - floor
    if height > 0.05:
        for k, (a, b) in enumerate(itertools.product((-1, 1), (-1, 1))):
            foot = centre + a * (length / 2 - leg) * e + b * (width / 2 - leg) * lateral
            foot[2] = floor + height / 2
            boxes.append(_box(foot, e, leg, leg, height, f"table_leg{k}"))
    return boxes


def _clutter(builder: _Builder) -> list[Box]:
    """10–30 boxes near tool points of random configurations, none within 5 cm of the robot's static
    geoms (a box there would only wall in the base)."""
    boxes: list[Box] = []
    for k in range(int(builder.rng.integers(10, 31))):
        point = builder.robot.fk(builder.rng.uniform(builder.lower, builder.upper))[:3, 3]
        centre = point + builder.rng.normal(scale=0.1, size=3)
        box = Box(centre, builder.rng.uniform(0.05, 0.2, size=3), name=f"clutter{k}")
        if builder.clear_of_base(box):
            boxes.append(box)
    return boxes


def _far_apart(poses: Sequence[Array]) -> bool:
    points = [T[:3, 3] for T in poses]
    return all(np.linalg.norm(b - a) >= 0.2 for a, b in itertools.pairwise(points))


def family_task(
    robot: Robot, family: str, rng: np.random.Generator, name: str, infeasible: bool = False
) -> GeneratedTask:
    """One task of ``family`` for ``robot`` (labelled infeasible with a blocked waypoint if asked)."""
    check_robot(robot)
    _check_families([family])
    check_generator(rng)
    if not isinstance(name, str):
        raise OptionError("name", name, "expected a string")
    if not is_switch(infeasible):
        raise OptionError("infeasible", infeasible, "expected true or false")
    builder = _Builder(robot, rng)
    for _ in range(TRIES):
        if family == "open":
            task = random_task(robot, rng, boxes=(1, 5), waypoints=(1, 3), name=name)
            boxes, witnesses = list(task.obstacles), None
            start, poses = task.start, task.waypoints
        elif family == "clutter":
            boxes = _clutter(builder)
            try:
                configs = [builder.config(boxes) for _ in range(int(rng.integers(1, 4)) + 1)]
            except QpmpError:
                continue
            start, witnesses = configs[0], configs[1:]
            poses = [robot.fk(q) for q in witnesses]
        else:
            q_target, T, e = builder.target()
            p = T[:3, 3]
            if family == "shelf":
                boxes = _shelf(p, e, rng)
            elif family == "window":
                boxes = _window(p, e, rng)
            else:
                boxes = _table(p, e, rng, builder.floor)
            if not builder.valid(q_target, boxes):
                continue
            try:
                start, q_out = builder.config(boxes), builder.config(boxes)
            except QpmpError:
                continue
            witnesses = [q_target, q_out]
            poses = [T, robot.fk(q_out)]
        if not _far_apart([robot.fk(start), *poses]) or not all(builder.clear_of_base(b) for b in boxes):
            continue
        if any(box.contains(W[:3, 3], margin=0.01) for box in boxes for W in poses):
            continue
        if witnesses is not None and not _witnessed_path(builder, boxes, [start, *witnesses], rng):
            continue
        feasible = True
        if infeasible:
            blocked = _blocker(builder, rng, start, poses, witnesses, boxes)
            if blocked is None:
                continue
            boxes, feasible = blocked, False
        names = [f"goal{k}" for k in range(len(poses))]
        return GeneratedTask(
            Task(robot, start, poses, boxes, name=name, waypoint_names=names), family, feasible
        )
    raise QpmpError(f"no {family} task for {robot.name} in {TRIES} tries")


def _witnessed_path(
    builder: _Builder, boxes: Sequence[Box], witnesses: Sequence[Array], rng: np.random.Generator
) -> bool:
    """Whether RRT-Connect joins each witness to the next through configurations valid at the
    planners' safety distances and limit margin (within WITNESS_CHECKS state tests each)."""
    validity = builder.validity(boxes, D_SAFE, D_SELF)
    return all(
        path_exists(validity, a, b, int(rng.integers(2**31)), WITNESS_CHECKS)
        for a, b in itertools.pairwise(witnesses)
    )


def _blocker(
    builder: _Builder,
    rng: np.random.Generator,
    start: Array,
    poses: Sequence[Array],
    witnesses: Sequence[Array] | None,
    boxes: list[Box],
) -> list[Box] | None:
    """``boxes`` plus a 2 cm box on the centre of a collision geom rigid with the tool at one
    waypoint (so every IK solution of that pose penetrates it); None if it would touch the start."""
    robot = builder.robot
    rigid = [g for g in robot.collision_geoms if robot.rigid_with_tool(g.body_id)]
    k = int(rng.integers(0, len(poses)))
    q = witnesses[k] if witnesses is not None else None
    if q is None or not rigid:
        return None
    robot.forward(q)
    geom = rigid[int(np.argmax([g.bounding_radius for g in rigid]))]
    centre = robot.data.geom_xpos[geom.geom_id].copy()
    blocker = Box(centre, (0.02, 0.02, 0.02), name="blocker")
    if blocker.contains(poses[k][:3, 3], margin=0.005):
        return None
    check = builder.validity([blocker], D_SAFE + MARGIN, -np.inf)
    if not check.valid(start, False):
        return None
    return [*boxes, blocker]


def family_tasks(
    robot_names: Sequence[str],
    families: Sequence[str],
    count: int,
    seed: int = 0,
    infeasible_share: float = 0.0,
) -> Iterator[GeneratedTask]:
    """``count`` tasks cycling through robots and families, reproducible from ``seed``; each is
    labelled infeasible with probability ``infeasible_share``. The arguments are checked here,
    before the first task is drawn."""
    robots = [Robot.load(name) for name in check_robot_names(robot_names)]
    _check_families(families)
    check_seeded_count(count, seed)
    check_share(infeasible_share, "infeasible_share")
    return _family_tasks(robots, families, count, seed, infeasible_share)


def _family_tasks(
    robots: list[Robot], families: Sequence[str], count: int, seed: int, infeasible_share: float
) -> Iterator[GeneratedTask]:
    """The tasks of :func:`family_tasks`, drawn one by one."""
    rng = np.random.default_rng(seed)
    pairs = list(itertools.product(robots, families))
    for k in range(count):
        robot, family = pairs[k % len(pairs)]
        infeasible = bool(rng.random() < infeasible_share) and family != "open"
        yield family_task(robot, family, rng, f"{family}{k:04d}_{robot.name}", infeasible)


def _check_families(families: Any) -> None:
    """An :class:`OptionError` unless ``families`` is a non-empty sequence of :data:`FAMILIES`."""
    if isinstance(families, (str, bytes)) or not isinstance(families, Sequence) or not families:
        raise OptionError("families", families, f"expected a non-empty sequence of {FAMILIES}")
    for family in families:
        if not isinstance(family, str) or family not in FAMILIES:
            raise OptionError("family", family, f"choose one of {FAMILIES}")

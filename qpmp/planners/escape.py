r"""A global escape for the local QP: a collision-free joint-space path with OMPL.

When algorithm M would end a segment STALLED or STEP_BUDGET (the QP caught in a joint-limit or
obstacle local minimum), or a QP step fails (INFEASIBLE: no step keeps every pair at its safety
distance), :class:`OmplEscape` plans a joint-space path from the last configuration
of the segment that is valid at the safety distance to a goal set of IK solutions of the
waypoint, and hands it to the loop, which resumes the QP on the same segment:

1. **Goals**: IK solutions of the waypoint that are within the limits less the limit margin and
   valid: all of them for the elbow arm (closed form, :mod:`qpmp.planners.analytic_ik`), else from
   mink's IK (:class:`qpmp.planners.ik.IkSolver`) over the configured number of seeds and the arm's
   configuration. With the closed form the loop asks for every waypoint's goal set before the
   first step (:meth:`OmplEscape.check_waypoints`): a waypoint without one ends the plan
   INFEASIBLE at once, naming it and its closest pair; otherwise that happens at the first
   escape of its segment.
2. **Validity** of a state is the whole collision model at the safety distance :math:`d_s`:
   obstacles (:mod:`qpmp.collision`), own body and self (:mod:`qpmp.self_collision`), the carried
   product; the tilt bound while carrying; and every user block's optional ``valid(q)``.
   Motions are checked every ``escape_resolution`` radians (OMPL's resolution is a fraction of
   the space's extent, about 12 rad here).
3. **Tilt bound**: while the product is carried, no state may tilt it (angle between its up axis,
   :meth:`qpmp.Product.up_axis`, and world z) by more than
   :math:`\max(\text{tilt at the segment's start}, \text{tilt at the waypoint}) + ` ``carry_tilt``.
4. The planner (RRT-Connect by default) solves within ``escape_checks`` state tests (a budget in
   work, so that a search ends the same way on every machine and under any load; ``escape_time``
   caps its wall time), and if it finds no path the fallback planner (LBKPIECE1 by default) gets
   as much again; the path is simplified
   (OMPL's vertex reduction, rope shortcutting and collapsing, all bounded by iteration counts, not
   time, so the result does not depend on the machine's speed), then sampled at ``dt`` with every
   joint within its velocity limit, and every sample is checked again (densely) before it is used;
   a path that fails is planned again with motions checked four times as densely (and the plan
   ends ESCAPE_TIMEOUT if that one fails too).
5. **Hand-over**: the first escape of a segment plans to pre-approach configurations (the
   waypoint moved back by ``near_distance`` along the tool's approach axis, IK seeded at each
   goal), or, where none is valid, to the goals with the sampled path cut where the tool first
   comes within ``near_distance`` of the waypoint; so the final approach is the ScLERP/QP path,
   straight along the approach axis. The nearest goal becomes the segment's posture target. A
   second escape on the same segment goes all the way to the goal.

OMPL's RNG is seeded before every escape (``escape_seed`` and the segment), so plans are bitwise
repeatable. The generator is one for the process: escapes (and :func:`path_exists`) hold
OMPL_LOCK from the seed to their path, so that plans made in several threads at once are the ones
each makes alone.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from qpmp import dualquat as dq
from qpmp._typing import Array
from qpmp.collision import CollisionChecker, Distances
from qpmp.errors import InputError, OptionError
from qpmp.motion_bound import joint_reach, pair_reach, revolution_joints
from qpmp.planners.analytic_ik import closed_form_ik
from qpmp.planners.blocks import RowBlock
from qpmp.planners.ik import IkSolver
from qpmp.planners.limits import GUARD_TOL
from qpmp.planners.loop import Status, StepFailed
from qpmp.robot import Robot
from qpmp.scene import Box, Product, obstacle_names
from qpmp.self_collision import PairDistances, SelfCollisionChecker

ou.setLogLevel(ou.LOG_WARN)

# PRM is left out: with a goal set its solve() did not return at its time limit (measured: > 120 s)
PLANNERS = ("RRTConnect", "RRT", "BKPIECE1", "KPIECE1", "LBKPIECE1")
GOALS = 8  # distinct IK goals kept per waypoint
SPEED_FRACTION = 0.95  # sampled escape steps use at most this share of each velocity limit
SAMPLE_TRIES = 20  # random configurations tried per IK seed for a valid one
RETRACE_STARTS = 8  # earlier rows of the plan offered to the planner as start states
RESOLUTION = 0.02  # rad between motion checks (the escape's default)
MAX_ESCAPE_ROWS = 100_000  # steps of one escape's sampled path (1000 s at dt = 0.01 s)
MIN_RESOLUTION = 1e-4  # rad: finer, one motion across a joint space of 10 rad makes 1e5 state tests,
# five default search budgets, between two of OMPL's looks at its termination condition
RECHECK_REFINE = 4  # a path failing the dense re-check is planned again this much finer
RETRACE_BAND = 2.5 * GUARD_TOL  # m: the plan's own rows may be retraced down to this below d_s
RETRACE_LIMIT_TOL = 1e-6  # rad: ... and this far past the limits less the margin
VALID, RETRACEABLE = 2, 1  # StateValidity.retrace_grade
RETRACE_CERTIFY = 0.03  # m: the retrace measures distances this far beyond each threshold (retrace_grades)
CERTIFY_SLACK = 1e-9  # m: what a certified distance must clear its threshold by (rounding in the bounds)
OMPL_LOCK = threading.RLock()  # held from seeding OMPL's one generator to the path it gives
STATE_MEMO = 8192  # configurations whose smallest distances a StateValidity remembers (each test)


def tilt(rotation: Array, up: Array) -> float:
    """Angle (rad) between the carried product's up axis ``up`` (tool frame) and world z, for the
    tool rotation ``rotation``."""
    return float(np.arccos(np.clip(rotation[2] @ up, -1.0, 1.0)))


@dataclass(frozen=True)
class EscapeSettings:
    """What the escape needs of the QP options (see :class:`qpmp.planners.qp.QpOptions`)."""

    planner: str = "RRTConnect"
    fallback: str | None = "LBKPIECE1"
    time_limit: float = 30.0
    max_checks: int = 20_000
    seed: int = 0
    resolution: float = RESOLUTION
    carry_tilt: float = float(np.radians(10.0))
    ik_seeds: int = 48
    limit_margin: float = 0.02
    near_distance: float = 0.1
    max_escapes: int = 2
    tol_d: float = 0.01  # the loop's waypoint tolerances (Table 3.1)
    tol_phi: float = 0.01


class StateValidity:
    """Whether a configuration is valid for the escape: within the limits less the margin, clear of
    obstacles by ``d_safe`` and of the robot's own body and itself by ``d_self`` (the carried
    product included), and accepted by every user block that offers ``valid(q)``. ``own``: the
    own-body checker of the robot and product to use (it does not depend on the obstacles, so
    state tests of one robot among different boxes can share one; a new one if None)."""

    def __init__(
        self,
        robot: Robot,
        obstacles: Sequence[Box],
        product: Product | None,
        d_safe: float,
        d_self: float,
        limit_margin: float,
        blocks: Sequence[RowBlock] = (),
        own: SelfCollisionChecker | None = None,
    ) -> None:
        if own is not None and (own.robot is not robot or own.product != product):
            raise InputError("own", type(own).__name__, "must be a checker of the same robot and product")
        self.robot = robot
        self.d_safe, self.d_self = d_safe, d_self
        self.lower, self.upper = robot.lower + limit_margin, robot.upper - limit_margin
        self.obstacles = CollisionChecker(robot, obstacles, product, moving_only=True)
        self.own = own if own is not None else SelfCollisionChecker(robot, product)
        self.blocks = [b for b in blocks if callable(getattr(b, "valid", None))]
        self.obstacle_names = obstacle_names(obstacles)
        self.up = np.array([0.0, 0.0, 1.0])  # the product's up axis in the tool frame (set per task)
        self._obstacle_memo = _remembered(self.obstacles, d_safe + 1e-3)
        self._own_memo = _remembered(self.own, d_self + 1e-3)

    def _obstacle_distances(self, q: Array, carrying: bool) -> Distances:
        """Obstacle pairs, refined up to ``d_safe`` plus 1 mm."""
        return self.obstacles.measure(q, max_distance=self.d_safe + 1e-3, carrying=carrying)

    def _own_distances(self, q: Array, carrying: bool) -> PairDistances:
        """Own-body and self pairs, refined up to ``d_self`` plus 1 mm."""
        return self.own.measure(q, max_distance=self.d_self + 1e-3, carrying=carrying)

    def _smallest_obstacle(self, q: Array, carrying: bool) -> float:
        """The smallest obstacle distance where below ``d_safe`` plus 1 mm (at least that
        otherwise): every pair below it reads what :meth:`_obstacle_distances` reads for it
        (:meth:`CollisionChecker.smallest_distance`: the broad phase, then the pairs it keeps).
        Remembered for the last STATE_MEMO configurations tested (the escape tests a quarter of its
        states again: OMPL's checks of a re-planned path, the retrace of the rows before a second
        escape, the goals' samples)."""
        return self._obstacle_memo(np.asarray(q, dtype=float).tobytes(), carrying)

    def _smallest_own(self, q: Array, carrying: bool) -> float:
        """:meth:`_smallest_obstacle` for the own-body and self pairs and ``d_self``."""
        return self._own_memo(np.asarray(q, dtype=float).tobytes(), carrying)

    def slack(self, q: Array, carrying: bool) -> tuple[float, str, float]:
        """The smallest ``d - d_safe`` (obstacle pairs) or ``d - d_self`` (own pairs), the pair's
        name and its distance; pairs farther than their threshold plus 1 mm are not refined."""
        best, name, distance = np.inf, "", np.inf
        obs = self._obstacle_distances(q, carrying)
        if obs.distance.size:
            k = int(np.argmin(obs.distance))
            g = self.obstacles.geoms[obs.geom[k]].name
            distance = float(obs.distance[k])
            best, name = distance - self.d_safe, f"({g}, {self.obstacle_names[obs.obstacle[k]]})"
        own = self._own_distances(q, carrying)
        if own.distance.size and own.distance.min() - self.d_self < best:
            k = int(np.argmin(own.distance))
            distance = float(own.distance[k])
            best, name = distance - self.d_self, f"{self.own.kind[k]} {self.own.pair_names[k]}"
        return best, name, distance

    def clear(self, q: Array, carrying: bool) -> bool:
        """Whether ``q`` keeps ``d_safe`` from the obstacles and ``d_self`` from the robot's own body
        and itself: ``slack(q, carrying)[0] >= 0``, from the remembered smallest distances (the
        pairs farther than their threshold are not measured, and no array of every pair is built)."""
        return all(smallest(q, carrying) >= threshold for smallest, threshold in self._distance_tests())

    def _distance_tests(self) -> tuple[tuple[Callable[[Array, bool], float], float], ...]:
        """(smallest distance, its threshold) of the obstacles, then of the own body: the cheapest
        test first."""
        return ((self._smallest_obstacle, self.d_safe), (self._smallest_own, self.d_self))

    def valid(self, q: Array, carrying: bool, tilt_bound: float = np.inf) -> bool:
        """The full state test (``tilt_bound`` on the product's tilt while carrying)."""
        return self._grade(q, carrying, tilt_bound, 0.0, 0.0) == VALID

    def retrace_grade(self, q: Array, carrying: bool, tilt_bound: float = np.inf) -> int:
        """:data:`VALID`; :data:`RETRACEABLE`, a row of the plan the escape may move back through
        but not start from: valid but for the QP's own tolerances, its guard band below both safety
        distances (a row sliding along an obstacle ends up to 2 ``GUARD_TOL`` below ``d_s``) and
        its solver's at the limits; or 0."""
        return self._grade(q, carrying, tilt_bound, RETRACE_BAND, RETRACE_LIMIT_TOL)

    def retrace_grades(self, rows: Array, carrying: bool, tilt_bound: float = np.inf) -> Iterator[int]:
        r""":meth:`retrace_grade` of ``rows[-1]``, ``rows[-2]``, ... (a plan's rows, walked back), up to
        and including the first 0, sparing the distance tests that a row before settles.

        Each test measures its row to RETRACE_CERTIFY beyond its threshold; its smallest distance
        ``d`` there then bounds the next rows': between consecutive rows no pair's distance falls by
        more than :math:`\sum_j \rho_j \lvert\Delta q_j\rvert` (:attr:`closing_rates`), so while
        ``d`` less those falls still clears the threshold, the test reads VALID without a query, as
        the query would. The grades are :meth:`retrace_grade`'s, bit for bit (the rows so settled
        are not remembered for later tests)."""
        tests: tuple[tuple[CollisionChecker | SelfCollisionChecker, float], ...] = (
            (self.obstacles, self.d_safe),
            (self.own, self.d_self),
        )
        certified = [-np.inf] * len(tests)  # per test: a lower bound on the smallest distance here
        previous: Array | None = None
        for q in rows[::-1]:
            if previous is not None:
                step = np.abs(q - previous)
                certified = [
                    c - float(rate @ step) for c, rate in zip(certified, self.closing_rates, strict=True)
                ]
            previous = q
            grade = self._pose_grade(q, carrying, tilt_bound, RETRACE_LIMIT_TOL)
            for k, (checker, threshold) in enumerate(tests):
                if not grade:
                    break
                if certified[k] >= threshold + CERTIFY_SLACK:
                    continue
                reach = threshold + RETRACE_CERTIFY
                distance = checker.smallest_distance(q, reach, carrying)
                certified[k] = min(distance, reach)
                grade = min(grade, _distance_grade(distance, threshold, RETRACE_BAND))
            if grade and not self._blocks_valid(q):
                grade = 0
            yield grade
            if not grade:
                return

    @functools.cached_property
    def closing_rates(self) -> tuple[Array, Array]:
        """Per joint, how fast any obstacle pair's and any own-body or self pair's distance can fall
        (m/rad, the largest over the pairs: :func:`qpmp.motion_bound.pair_reach`)."""
        robot, product, own = self.robot, self.obstacles.product, self.own
        obstacles = joint_reach(robot, self.obstacles.geoms, product)
        pairs = pair_reach(
            joint_reach(robot, own.geoms, product), own.a, own.b, revolution_joints(robot, own.geoms)
        )
        return (
            obstacles.max(axis=0, initial=0.0),
            pairs.max(axis=0, initial=0.0),
        )

    def _grade(self, q: Array, carrying: bool, tilt_bound: float, band: float, limit_tol: float) -> int:
        grade = self._pose_grade(q, carrying, tilt_bound, limit_tol)
        for smallest, threshold in self._distance_tests():
            if not grade:
                return 0
            grade = min(grade, _distance_grade(smallest(q, carrying), threshold, band))
        return grade if grade and self._blocks_valid(q) else 0

    def _pose_grade(self, q: Array, carrying: bool, tilt_bound: float, limit_tol: float) -> int:
        """The grade of ``q``'s limits (RETRACEABLE within ``limit_tol`` beyond them) and tilt."""
        grade = VALID
        if (q < self.lower).any() or (q > self.upper).any():
            if (q < self.lower - limit_tol).any() or (q > self.upper + limit_tol).any():
                return 0
            grade = RETRACEABLE
        if carrying and tilt_bound < np.pi and tilt(self.robot.fk(q)[:3, :3], self.up) > tilt_bound:
            return 0
        return grade

    def _blocks_valid(self, q: Array) -> bool:
        """Whether every user block with a state test accepts ``q``."""
        return all(block.valid(q) for block in self.blocks)  # type: ignore[attr-defined]


def _distance_grade(distance: float, threshold: float, band: float) -> int:
    """VALID at ``threshold`` or more, RETRACEABLE within ``band`` below it, else 0."""
    if distance < threshold - band:
        return 0
    return RETRACEABLE if distance < threshold else VALID


def _remembered(
    checker: CollisionChecker | SelfCollisionChecker, below: float
) -> functools._lru_cache_wrapper[float]:
    """``checker.smallest_distance(q, below, carrying)`` by q's bytes, remembered for the last
    STATE_MEMO configurations (the cache holds the checker, not the state test: no cycle keeps a
    state test alive)."""

    @functools.lru_cache(maxsize=STATE_MEMO)
    def smallest(q: bytes, carrying: bool) -> float:
        return checker.smallest_distance(np.frombuffer(q), below, carrying)

    return smallest


@dataclass(frozen=True)
class _Query:
    """What an escape's search joins: any of ``starts`` to any of ``goals``, on ``segment``."""

    starts: list[Array]
    goals: list[Array]
    segment: int
    carrying: bool
    resolution: float  # rad between motion checks


@dataclass(frozen=True)
class EscapePath:
    """An escape for the loop: keep the segment's rows up to ``keep`` (exclusive of later ones),
    then append ``q`` (k, n), sampled at ``dt``."""

    keep: int
    q: Array
    goal: Array
    planning_time: float


class OmplEscape:
    """Plans escapes for one task (see the module docstring); the loop calls :meth:`escape`."""

    def __init__(
        self,
        robot: Robot,
        waypoints: Sequence[Array],
        validity: StateValidity,
        settings: EscapeSettings,
        product: Product | None = None,
        posture: list[Array | None] | None = None,
        blocks_without_test: Sequence[str] = (),
    ) -> None:
        extent = float(np.linalg.norm(validity.upper - validity.lower))  # OMPL's maximum extent
        if not settings.resolution < extent:
            raise OptionError(
                "escape_resolution",
                settings.resolution,
                f"must be below the joint space's extent, {extent:.4g} rad (OMPL checks motions "
                "at a fraction of it)",
            )
        self.robot = robot
        self.waypoints = list(waypoints)
        self.validity = validity
        self.settings = settings
        self.product = product
        self.posture = posture
        self.blocks_without_test = list(blocks_without_test)
        if product is not None:
            validity.up = product.up_axis(waypoints)
        self._goals: dict[tuple[int, float], list[Array]] = {}
        self._ik = IkSolver(robot, settings.limit_margin)
        self.used: dict[int, int] = {}

    def carrying(self, segment: int) -> bool:
        """Whether the product is held on ``segment``."""
        return self.product is not None and self.product.carried_on(segment)

    def tilt_bound(self, segment: int, q_start: Array) -> float:
        """The tilt bound of a carried segment (``inf`` when nothing is carried)."""
        if not self.carrying(segment):
            return np.inf
        up = self.validity.up
        start = tilt(self.robot.fk(q_start)[:3, :3], up)
        goal = tilt(self.waypoints[segment][:3, :3], up)
        return max(start, goal) + self.settings.carry_tilt

    def goals(self, segment: int, seeds: Sequence[Array], tilt_bound: float) -> list[Array]:
        """Valid IK solutions of waypoint ``segment`` (cached); raises INFEASIBLE if there are none."""
        key = (segment, tilt_bound)
        if key in self._goals:
            return self._goals[key]
        s, robot = self.settings, self.robot
        rng = np.random.default_rng([s.seed, segment])
        lower, upper = robot.lower + s.limit_margin, robot.upper - s.limit_margin
        carrying = self.carrying(segment)
        W = self.waypoints[segment]
        found: list[Array] = []
        reached: list[Array] = []

        def consider(q: Array | None) -> None:
            if q is None or not robot.within_limits(q, tol=-s.limit_margin + 1e-9):
                return
            if any(np.abs(q - other).max() < 1e-3 for other in reached):
                return
            reached.append(q)
            if self.validity.valid(q, carrying, tilt_bound):
                found.append(q)

        closed_form = closed_form_ik(robot)
        if closed_form is not None:  # every solution: the goal set is complete
            for q in closed_form(robot, W):
                consider(q)
            searched = "its closed-form solutions"
        else:
            candidates = [
                *seeds,
                *(self._valid_sample(rng, lower, upper, carrying) for _ in range(s.ik_seeds)),
            ]
            for seed in candidates:
                consider(self._ik.solve(W, seed))
                if len(found) >= GOALS:
                    break
            searched = f"{len(candidates)} IK seeds"
        if not found:
            raise StepFailed(Status.INFEASIBLE, self._no_goal_message(segment, reached, carrying, searched))
        self._goals[key] = found
        return found

    def check_waypoints(self) -> None:
        """Goal sets of every waypoint before the first step, where the IK is complete (closed
        form): a waypoint without a valid solution ends the plan INFEASIBLE at once (raises
        :class:`StepFailed`), naming it and its closest pair. The sets are cached for the escapes.
        A seeded numerical IK proves nothing by missing a solution (on Baxter's shelf tasks 48 random
        seeds found 16 solutions of a witnessed-feasible pose, none valid), so there the goal set
        is searched at the first escape, seeded from the arm's configuration too.

        First, for every robot, the geoms rigid with the tool (and the product it carries there)
        are placed at each waypoint pose, which fixes them whatever the IK solution
        (:meth:`qpmp.collision.CollisionChecker.distances_at_tool_pose`): where one is closer to an
        obstacle than the safety distance less what the waypoint's tolerance lets it move (``tol_d``
        plus the tolerated rotation times its reach), no plan of the QP can reach the waypoint."""
        self._check_tool_poses()
        self._check_later_waypoints(-1)

    def _check_tool_poses(self) -> None:
        checker = self.validity.obstacles
        if not checker.n_pairs:
            return
        reach = checker.tool_rigid_reach()
        angle = 4.0 * np.arcsin(min(1.0, self.settings.tol_phi / 2.0))  # φ = 2 sin(θ/4)
        threshold = self.validity.d_safe - self.settings.tol_d - angle * reach
        for k, W in enumerate(self.waypoints):
            found = checker.distances_at_tool_pose(
                W, max_distance=max(threshold, 0.0), carrying=self.carrying(k)
            )
            pair = int(np.argmin(found.distance))
            if found.distance[pair] < threshold:
                geom = checker.geoms[found.geom[pair]].name
                obstacle = self.validity.obstacle_names[found.obstacle[pair]]
                raise StepFailed(
                    Status.INFEASIBLE,
                    f"waypoint {k} is blocked for every IK solution: {geom}, rigid with the tool, is "
                    f"{found.distance[pair]:.4f} m from {obstacle} at the waypoint pose (below the safety "
                    f"distance {self.validity.d_safe} m by more than the waypoint's tolerance allows)",
                )

    def _check_later_waypoints(self, segment: int) -> None:
        """Goal sets of the waypoints after ``segment`` (cached; closed-form IK only), so that a
        blocked one ends the plan INFEASIBLE now, not after more stalls; a carried segment's tilt
        bound uses the previous waypoint's tilt for its (not yet known) start."""
        if closed_form_ik(self.robot) is None:
            return
        up = self.validity.up
        for k in range(segment + 1, len(self.waypoints)):
            bound = np.inf
            if self.carrying(k):
                ends = (self.waypoints[k - 1][:3, :3], self.waypoints[k][:3, :3])
                bound = max(tilt(R, up) for R in ends) + self.settings.carry_tilt
            target = self.posture[k] if self.posture else None
            self.goals(k, [target] if target is not None else [], bound)

    def _valid_sample(self, rng: np.random.Generator, lower: Array, upper: Array, carrying: bool) -> Array:
        """A uniform sample within the limits, the first valid one of SAMPLE_TRIES (else the last)."""
        q = rng.uniform(lower, upper)
        for _ in range(SAMPLE_TRIES - 1):
            if self.validity.valid(q, carrying):
                break
            q = rng.uniform(lower, upper)
        return q

    def _no_goal_message(self, segment: int, reached: list[Array], carrying: bool, searched: str) -> str:
        if not reached:
            return f"waypoint {segment} is out of reach: no IK solution within the limits among {searched}"
        slack, name, d = max(self.validity.slack(q, carrying) for q in reached)
        return (
            f"waypoint {segment} has no collision-free IK solution: {len(reached)} solutions within the "
            f"limits among {searched}; in the best, pair {name} is {d:.4f} m apart, {-slack:.4f} m "
            "short of its safety distance"
        )

    def escape(
        self, rows: Array, segment: int, dt: float, reason: StepFailed, history: Array | None = None
    ) -> EscapePath:
        """An escape from the end of ``rows`` (this segment's configurations so far) towards waypoint
        ``segment``, whose QP loop would end with ``reason``; raises :class:`StepFailed` when there
        is none (``reason`` itself once the segment has used its escapes).

        The planner starts from the last valid row and from up to ``RETRACE_STARTS`` valid rows
        before it on the plan so far (``history``, the rows of earlier segments, then ``rows``): the
        QP slides along its constraints at the safety distance, and the narrow passage it came
        through is often the way out. The way back may pass rows the QP left in its guard band,
        just below the safety distance (:meth:`StateValidity.retrace_grade`): without that, a
        segment that slid along a wall could not retrace past it (the structured stress
        families' 5 Baxter ESCAPE_TIMEOUTs and 1 of the elbow's 4). A path from an earlier row is
        preceded by the plan's own rows back to it, in reverse (within the velocity limits)."""
        if self.used.get(segment, 0) >= self.settings.max_escapes:
            raise StepFailed(reason.status, f"{reason} (after {self.used[segment]} escapes)")
        if self.blocks_without_test:
            raise StepFailed(
                reason.status,
                f"{reason}; no escape: constraint block(s) {', '.join(self.blocks_without_test)} "
                "offer no valid(q) state test",
            )
        carrying = self.carrying(segment)
        bound = self.tilt_bound(segment, rows[0])
        keep = len(rows)
        while keep > 0 and not self.validity.valid(rows[keep - 1], carrying, bound):
            keep -= 1
        if keep == 0:
            raise StepFailed(
                Status.INFEASIBLE, f"segment {segment}: no configuration of it is valid to escape from"
            )
        start = rows[keep - 1]
        trail = rows[:keep] if history is None or not len(history) else np.vstack([history, rows[:keep]])
        starts = self._retrace_starts(trail, carrying, bound)
        target = self.posture[segment] if self.posture else None
        goals = self.goals(segment, [start] + ([target] if target is not None else []), bound)
        self._check_later_waypoints(segment)
        attempt = self.used.get(segment, 0)
        self.used[segment] = attempt + 1
        # First escape: to pre-approach configurations, the waypoint backed off along the tool's
        # approach axis, so the QP makes the last straight approach; later ones: to the goals.
        targets = (self._pre_approach(segment, goals, carrying, bound) if attempt == 0 else []) or goals
        # A path can pass OMPL's motion checks yet have a sample, between two checked states,
        # that is not valid: plan again with motions checked RECHECK_REFINE times as densely.
        for resolution in (self.settings.resolution, self.settings.resolution / RECHECK_REFINE):
            path, elapsed = self._plan(
                [trail[k] for k in starts], targets, segment, carrying, bound, resolution
            )
            sampled = self._sample(path, dt)
            if all(self.validity.valid(q, carrying, bound) for q in sampled):
                break
        else:
            raise StepFailed(
                Status.ESCAPE_TIMEOUT,
                f"segment {segment}: the escape paths fail their dense re-check (motions checked every "
                f"{self.settings.resolution} and {self.settings.resolution / RECHECK_REFINE} rad)",
            )
        origin = min(starts, key=lambda k: float(np.abs(trail[k] - path[0]).max()))
        end = path[-1]
        goal = min(goals, key=lambda g: float(np.abs(g - end).max()))
        if attempt == 0 and targets is goals:
            sampled = self._hand_over(sampled, segment)
        sampled = np.vstack([trail[origin : len(trail) - 1][::-1], sampled])
        if self.posture is not None:
            self.posture[segment] = goal
        return EscapePath(keep, sampled, goal, elapsed)

    def _retrace_starts(self, trail: Array, carrying: bool, bound: float) -> list[int]:
        """Indices into ``trail`` of the escape's start states: its last row (valid), then up to
        ``RETRACE_STARTS`` valid rows about evenly spaced before it, latest first, within the run of
        rows before it that may all be retraced (:meth:`StateValidity.retrace_grades`; the retrace
        moves back through every one of them). Each row is tested once."""
        last = first = len(trail) - 1
        valid = [last]  # the valid rows of the run, latest first
        for grade in self.validity.retrace_grades(trail[:-1], carrying, bound):
            if not grade:
                break
            first -= 1
            if grade == VALID:
                valid.append(first)
        spaced = np.unique(np.linspace(first, last, RETRACE_STARTS + 1, endpoint=False).astype(int))
        rows = np.array(valid[::-1])  # ascending
        at_or_before = np.searchsorted(rows, spaced, side="right") - 1  # the valid row nearest each
        earlier = [int(rows[i]) for i in at_or_before[::-1] if i >= 0]
        return [last] + [k for k in dict.fromkeys(earlier) if k < last]

    def _pre_approach(self, segment: int, goals: list[Array], carrying: bool, bound: float) -> list[Array]:
        """For each goal, the valid IK solution (seeded at the goal) of the waypoint moved back by
        ``near_distance`` along the tool's approach axis (y)."""
        W = self.waypoints[segment].copy()
        W[:3, 3] -= self.settings.near_distance * W[:3, 1]
        out = []
        for g in goals:
            q = self._ik.solve(W, g)
            if q is not None and self.validity.valid(q, carrying, bound):
                out.append(q)
        return out

    def _plan(
        self,
        starts: list[Array],
        goals: list[Array],
        segment: int,
        carrying: bool,
        bound: float,
        resolution: float,
    ) -> tuple[list[Array], float]:
        """The simplified path of the first planner (then the fallback) that finds one, and the
        time they took. When neither does while the product is carried, one more search without
        the tilt bound tells the message whether that bound is what blocks the way."""
        s = self.settings
        planners = (s.planner, *([s.fallback] if s.fallback and s.fallback != s.planner else []))
        query = _Query(starts, goals, segment, carrying, resolution)
        with OMPL_LOCK:  # from the seed to the simplified path, OMPL's generator is this plan's
            path, elapsed, tried = self._search(query, bound, planners)
            if path is not None:
                return path, elapsed
            note = ""
            if carrying and bound < np.pi:
                free, _, _ = self._search(query, np.inf, planners[:1])
                note = (
                    f"; without its tilt bound ({np.degrees(bound):.0f}°: the larger of the carried "
                    f"product's tilts at the segment's ends plus carry_tilt = "
                    f"{np.degrees(s.carry_tilt):.0f}°) "
                    + (
                        f"{planners[0]} finds one: a larger carry_tilt lets the product through"
                        if free is not None
                        else f"{planners[0]} finds none either"
                    )
                )
            raise StepFailed(
                Status.ESCAPE_TIMEOUT,
                f"the escape found no path within {s.max_checks} state tests (or {s.time_limit} s) each "
                f"with {' and '.join(tried)}{note}",
            )

    def _search(
        self, query: _Query, bound: float, planners: Sequence[str]
    ) -> tuple[list[Array] | None, float, list[str]]:
        """One search (under OMPL_LOCK) with ``planners`` in turn, each within the budget, states
        within the tilt ``bound``: the simplified path (None if none found one), the planning time,
        and each planner's status."""
        s, carrying = self.settings, query.carrying
        _seed_rng(int(s.seed) * 1000 + query.segment + 1)
        budget = _Budget(s.max_checks, s.time_limit)
        setup = _setup(
            self.validity, budget.counted(lambda q: self.validity.valid(q, carrying, bound)), query.resolution
        )
        space, info = setup.getStateSpace(), setup.getSpaceInformation()
        for start in query.starts:
            setup.addStartState(_state(space, start))
        goal_set = ob.GoalStates(info)
        for g in query.goals:
            goal_set.addState(_state(space, g))
        setup.setGoal(goal_set)
        elapsed, tried = 0.0, []
        for planner in planners:
            setup.clear()
            setup.setPlanner(getattr(og, planner)(info))
            status = setup.solve(budget.condition())
            elapsed += float(setup.getLastPlanComputationTime())
            tried.append(f"{planner} ({status})")
            if setup.haveExactSolutionPath():
                break
        else:
            return None, elapsed, tried
        path = setup.getSolutionPath()
        simplifier = og.PathSimplifier(info)  # iteration-bounded steps only: no timing in the result
        simplifier.reduceVertices(path)
        simplifier.ropeShortcutPath(path)
        simplifier.collapseCloseVertices(path)
        states = path.getStates()
        return [np.array([st[i] for i in range(self.robot.n)]) for st in states], elapsed, tried

    def _sample(self, path: list[Array], dt: float) -> Array:
        """The path at ``dt``: each edge in equal steps, every joint within its velocity limit; a
        :class:`StepFailed` (STEP_BUDGET) where that takes more than MAX_ESCAPE_ROWS steps."""
        step = SPEED_FRACTION * self.robot.velocity_limit * dt
        edges = list(pairwise(path))
        counts = [max(1, int(np.ceil(np.max(np.abs(b - a) / step)))) for a, b in edges]
        if sum(counts) > MAX_ESCAPE_ROWS:
            raise StepFailed(
                Status.STEP_BUDGET,
                f"the escape's path takes {sum(counts)} steps of {dt:g} s within the joint velocity "
                f"limits, more than {MAX_ESCAPE_ROWS}",
            )
        out = []
        for (a, b), k in zip(edges, counts, strict=True):
            out += [a + (b - a) * (i / k) for i in range(1, k + 1)]
        return np.array(out).reshape(-1, self.robot.n)

    def _hand_over(self, sampled: Array, segment: int) -> Array:
        """``sampled`` up to where the tool first comes within ``near_distance`` of the waypoint."""
        W = self.waypoints[segment]
        for k, q in enumerate(sampled):
            d, _ = dq.pose_distance(self.robot.fk(q), W)
            if d < self.settings.near_distance:
                return sampled[: max(k, 1)]
        return sampled


def path_exists(validity: StateValidity, a: Array, b: Array, seed: int, max_checks: int) -> bool:
    """Whether RRT-Connect joins ``a`` and ``b`` through states valid under ``validity`` (not
    carrying) within ``max_checks`` state tests: a budget in work, not time, so the answer is the
    same on every machine."""
    budget = _Budget(max_checks)
    with OMPL_LOCK:
        _seed_rng(seed)
        setup = _setup(validity, budget.counted(lambda q: validity.valid(q, False)), RESOLUTION)
        space = setup.getStateSpace()
        setup.setStartAndGoalStates(_state(space, a), _state(space, b))
        setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
        setup.solve(budget.condition())
        return bool(setup.haveExactSolutionPath())


class _Budget:
    """A planner's budget: ``max_checks`` state tests (work, the same on every machine), and a
    wall-clock cap ``time_limit`` (inf: none). :meth:`condition` starts a new count."""

    def __init__(self, max_checks: int, time_limit: float = np.inf) -> None:
        self.max_checks, self.time_limit = max_checks, time_limit
        self.checks = 0

    def counted(self, is_valid: Callable[[Array], bool]) -> Callable[[Array], bool]:
        """``is_valid``, counting its calls."""

        def count(q: Array) -> bool:
            self.checks += 1
            return is_valid(q)

        return count

    def condition(self) -> ob.PlannerTerminationCondition:
        """OMPL's termination condition for one solve."""
        self.checks = 0
        spent = ob.PlannerTerminationCondition(lambda: self.checks >= self.max_checks)
        if not np.isfinite(self.time_limit):
            return spent
        return ob.plannerOrTerminationCondition(spent, ob.timedPlannerTerminationCondition(self.time_limit))


def _seed_rng(seed: int) -> None:
    """Seed OMPL's generator. OMPL re-seeds it even after sampling has started (it logs an error
    saying it may not be deterministic; measured: the same seed gives the same path, in one process
    or two), so the log is silenced around the call."""
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(seed)
    ou.setLogLevel(ou.LOG_WARN)


def _setup(validity: StateValidity, is_valid: Callable[[Array], bool], resolution: float) -> og.SimpleSetup:
    """OMPL's set-up for the arm's joint space within ``validity``'s limits, states tested by
    ``is_valid`` and motions every ``resolution`` radians."""
    n = validity.robot.n
    space = ob.RealVectorStateSpace(n)
    limits = ob.RealVectorBounds(n)
    for i in range(n):
        limits.setLow(i, float(validity.lower[i]))
        limits.setHigh(i, float(validity.upper[i]))
    space.setBounds(limits)
    setup = og.SimpleSetup(space)
    buffer = np.zeros(n)

    def check(state: ob.State) -> bool:
        for i in range(n):
            buffer[i] = state[i]
        return is_valid(buffer)

    setup.setStateValidityChecker(check)
    setup.getSpaceInformation().setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    return setup


def _state(space: ob.RealVectorStateSpace, values: Array) -> ob.State:
    state = space.allocState()
    for i, x in enumerate(values):
        state[i] = float(x)
    return state

r"""The QP step's constraint rows, as plain arrays and as mink ``Limit`` classes.

All rows bound the joint displacement :math:`\Delta\theta` of one step (mink's :math:`\Delta q`):

* joint position with a margin :math:`m`: :math:`l + m \le \theta + \Delta\theta \le u - m`
  (a joint already inside the margin band may stay there but not go deeper);
* joint velocity: :math:`|\Delta\theta_i| \le v_{max,i}\,dt`;
* collision, for every (robot geom, obstacle) pair closer than the influence distance
  :math:`d_i`: :math:`\hat n^\top J_p \Delta\theta \ge -\xi\,(d - d_s)` with :math:`\hat n` the unit
  normal from the obstacle's witness point to the robot's and :math:`J_p` the translational
  Jacobian of the robot's witness point. Both sides are displacements, so the bound means the
  same at every dt; it lets a pair approach by the fraction :math:`\xi` of its distance beyond
  the safety distance :math:`d_s` per step, and pushes out when :math:`d < d_s`.

:class:`JointRows` and :class:`CollisionRows` compute the arrays. As constraint blocks
(:mod:`qpmp.planners.blocks`) they are :class:`JointPositionBlock`, :class:`JointVelocityBlock`
and :class:`CollisionBlock` (whose ``accept`` is the FCL guard), which the QP step stacks into one
persistent OSQP workspace. :class:`JointPositionLimit`, :class:`JointVelocityLimit`,
:class:`FclCollisionLimit` wrap the same code as mink limits, so they also work in
``mink.solve_ik``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import mink
import numpy as np
from numpy.typing import NDArray

from qpmp._typing import Array
from qpmp.collision import AXIS_SAMPLES, CollisionChecker, Distances
from qpmp.errors import OptionError
from qpmp.motion_bound import PairMotion, joint_reach, pair_reach, revolution_joints
from qpmp.planners.blocks import BoundBlock, RowBlock
from qpmp.planners.loop import Status, StepFailed, StepRequest
from qpmp.robot import Robot
from qpmp.scene import Box, Product, obstacle_names
from qpmp.self_collision import PairDistances, SelfCollisionChecker

GUARD_TOL = 1e-4  # m: how far below d_s a pair may end a step (see CollisionBlock.accept)
GUARD_CREEP = 1e-6  # m: how far a pair in the band below d_s - GUARD_TOL may creep per step
GUARD_HALVINGS = 6

# Capsule pairs closer than d_s + this get the axis-sphere rows (CollisionChecker.axis_distances):
# a step closes a pair by at most ξ (d - d_s) to first order, so beyond the band the witness row
# alone cannot bind, and the rows' ambiguity near parallel contact (millimetres) cannot matter.
AXIS_ROW_BAND = 0.03
D = TypeVar("D", Distances, PairDistances)
# Obstacle pair counts from which the distance cache measures only the pairs that may be near:
# below, a lazy full query (about 22 µs for Baxter's 33 obstacle pairs: a pose update and the
# pre-filter) costs no more than the motion bounds that would spare it. The own-body cache always
# culls: its full query (the closed form of every capsule pair, FCL for the box pairs) costs
# about 60 µs even for the elbow's 22 pairs.
CULL_PAIRS = 100
OWN_ROW_SLOTS = 48  # rows of the own-body and self block (the nearest active pairs fill them)


@dataclass(frozen=True)
class CollisionSettings:
    """Safety distance d_s, influence distance d_i (m) and approach gain ξ of the collision rows."""

    d_safe: float = 0.02
    d_influence: float = 0.10
    gain: float = 0.3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.d_safe) and self.d_safe >= 0.0):
            raise OptionError("d_safe", self.d_safe, "must be >= 0")
        if not (np.isfinite(self.d_influence) and self.d_influence > self.d_safe):
            raise OptionError("d_influence", self.d_influence, f"must exceed d_safe = {self.d_safe}")
        if not (np.isfinite(self.gain) and 0.0 < self.gain <= 1.0):
            raise OptionError("gain", self.gain, "must be in (0, 1]")


class JointRows:
    """Box bounds on Δθ from the joint position limits (with a margin) and velocity limits."""

    def __init__(self, robot: Robot, margin: float = 0.0) -> None:
        if not (np.isfinite(margin) and margin >= 0.0 and np.all(robot.upper - robot.lower > 2 * margin)):
            raise OptionError("limit_margin", margin, "must be >= 0 and leave every joint a range")
        self.robot = robot
        self.lower = robot.lower + margin
        self.upper = robot.upper - margin
        self.velocity = np.asarray(robot.velocity_limit)

    def position_bounds(self, q: Array) -> tuple[Array, Array]:
        """(lb, ub) on Δθ from the position limits; never forcing a move out of the margin band."""
        return np.minimum(self.lower - q, 0.0), np.maximum(self.upper - q, 0.0)

    def velocity_bounds(self, dt: float) -> tuple[Array, Array]:
        """(lb, ub) on Δθ from the velocity limits over one step of ``dt`` seconds."""
        return -self.velocity * dt, self.velocity * dt


class PairDistanceCache(Generic[D]):
    r"""A checker's ``distances(q, max_distance, carrying, pairs)``, measuring only the pairs asked for
    or that may have come within the distance asked for.

    Each pair keeps a lower bound on its distance: what it read when last measured (its distance,
    or the checker's own lower bound), less how far it may have closed since, summed query by
    query (:class:`qpmp.motion_bound.PairMotion`). A query ``below`` a distance (at most
    ``max_distance``, the influence distance, which is also the checker's pre-filter cutoff)
    measures the pairs whose bound is less, and a query of ``pairs`` those; every other pair reads
    its bound (``exact`` False), as pairs the checker's own pre-filter skips do. So every pair asked
    for reads exactly what a full query would. A change of ``carrying`` measures every pair.
    Unless told to ``cull``, checkers with fewer than CULL_PAIRS pairs measure every pair at every
    new configuration (their full query costs about what the bounds would; ``cull`` False): the
    bounds' use there is :func:`uncertain_pairs`, with every distance exact. With ``lazy`` such a
    full query is exact only below the distance asked for (the guard's: the safety distance), and
    every other pair reads the checker's pre-filter bound until a query asks for it: FCL is called
    for the pairs the step's rows need, not for every pair within the influence distance. After a
    configuration whose rows were asked for (every pair's, or some pairs' by :meth:`rows_asked`:
    steps that bind come in runs) the first query of the next one is exact to the influence
    distance at once, in either mode.
    Queries at one configuration measure each pair once: the guard's check of the next
    configuration is the start of the next step's rows. :meth:`tighten` raises bounds from the
    checker's cheap pre-filter (``lower``) without measuring.
    """

    def __init__(
        self,
        measure: Callable[..., D],
        poses: Callable[[Array], tuple[Array, Array]],
        motion: PairMotion,
        max_distance: float,
        lower: Callable[[Array, bool, NDArray[np.intp]], Array] | None = None,
        lazy: bool = False,
        cull: bool | None = None,
    ) -> None:
        self.measure: Callable[..., D] = measure
        self.poses = poses
        self.lower = lower  # the checker's cheap lower bounds of some pairs (for :meth:`tighten`)
        self.motion = motion
        self.max_distance = max_distance
        self.cull = len(motion.a) >= CULL_PAIRS if cull is None else cull
        self.lazy = lazy and not self.cull
        self._bound = np.full(len(motion.a), -np.inf)  # nothing measured yet
        self._carrying: bool | None = None
        self._key = b""
        self._last: D | None = None  # the distances at ``_key``
        self._measured = np.zeros(len(motion.a), dtype=bool)  # the pairs measured at ``_key``
        self._answered = -np.inf  # every pair below this is measured at ``_key``
        self._wide = (False, False)  # whether the configuration before ``_key``, and ``_key``, were
        # asked for every pair within the influence distance (a step's rows)

    def bounds(self, q: Array, carrying: bool) -> Array:
        """Every pair's lower bound at ``q`` (what it read where measured there); a buffer, do not keep."""
        q = np.asarray(q, dtype=float)
        key = q.tobytes()
        if key != self._key:
            if self.cull:
                self._bound -= self.motion.fall(q, *self.poses(q))
            else:
                self._bound.fill(-np.inf)
            self._key, self._last, self._answered = key, None, -np.inf
            self._measured.fill(False)
            self._wide = (self._wide[1], False)
        if carrying != self._carrying:
            self._bound.fill(-np.inf)
            self._carrying, self._last, self._answered = carrying, None, -np.inf
            self._measured.fill(False)
        return self._bound

    def unmeasured(self, pairs: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Those of ``pairs`` (a mask) not measured at the configuration of the last query."""
        return pairs & ~self._measured

    def rows_asked(self) -> None:
        """Some pairs' rows were asked for at the configuration of the last query (a step that binds
        near them): as after a query of every pair within the influence distance, the first query
        at the next configuration is exact to it at once."""
        self._wide = (self._wide[0], True)

    def tighten(self, q: Array, carrying: bool, pairs: NDArray[np.intp]) -> bool:
        """Raise the bounds of those of ``pairs`` not measured at ``q`` to the checker's cheap lower
        bound (``lower``; its pre-filter, no exact distance) where that is higher; whether any rose.

        A pair whose bound has fallen below the influence distance over many steps is mostly still
        far: the pre-filter settles it for a fraction of a measurement's cost."""
        bound = self.bounds(q, carrying)
        if self.lower is None or self.lazy:  # a lazy cache's bounds are the pre-filter's already
            return False
        pairs = pairs[~self._measured[pairs]]
        if not pairs.size:
            return False
        fresh = self.lower(q, carrying, pairs)
        rose = (fresh > bound[pairs]) & (fresh > 0.0)  # a negative pre-filter value bounds nothing
        if not rose.any():
            return False
        risen = pairs[rose]
        bound[risen] = fresh[rose]
        if self._last is not None:  # the distances at ``q`` (as returned) read the raised bounds
            self._last.distance[risen] = fresh[rose]
        return True

    def __call__(
        self, q: Array, carrying: bool, below: float | None = None, pairs: NDArray[np.intp] | None = None
    ) -> D:
        """Distances at ``q``: exact for ``pairs`` (if given; else every pair below ``below``, default
        ``max_distance``)."""
        dist = self._query(q, carrying, below, pairs)
        if dist is None:  # nothing measured here: every pair reads its bound
            dist = self.measure(q, max_distance=self.max_distance, carrying=carrying, pairs=_NO_PAIRS)
            dist.distance[:] = self._bound
            self._last = dist
        return dist

    def distance_bounds(self, q: Array, carrying: bool, below: float) -> Array:
        """Every pair's distance at ``q`` where below ``below``, a lower bound (at least ``below``)
        elsewhere: the ``distance`` of :meth:`__call__`, without building the rest of a result
        where nothing is measured (a buffer that a query at another configuration overwrites)."""
        self._query(q, carrying, below, None)
        return self._bound

    def _query(
        self, q: Array, carrying: bool, below: float | None, pairs: NDArray[np.intp] | None
    ) -> D | None:
        """Measures what :meth:`__call__` asks for; the distances at ``q`` (None while no pair is
        measured there: every pair reads ``bounds``)."""
        bound = self.bounds(q, carrying)
        last = self._last
        if pairs is None:
            below = self.max_distance if below is None else min(below, self.max_distance)
            if below == self.max_distance:
                self._wide = (self._wide[0], True)
            if last is not None and below <= self._answered:  # asked here already (the guard's
                return last  # check of the configuration it accepted, a step's rows after it)
            if last is None and self._wide[0]:  # the configuration before needed every near pair's
                below = self.max_distance  # row: steps that bind come in runs, the next one will too
            wanted = bound < below
        else:
            wanted = np.zeros(len(bound), dtype=bool)
            wanted[pairs] = True
        if not self.cull and last is None:  # a new configuration: one query of every pair
            cutoff = below if self.lazy and below is not None else self.max_distance
            dist = self.measure(q, max_distance=cutoff, carrying=carrying, pairs=None)
            np.copyto(bound, dist.distance)
            # exact, or beyond the influence distance: what a query of the pair would read
            np.logical_or(dist.exact, dist.distance >= self.max_distance, out=self._measured)
            self._last, self._answered = dist, cutoff
            if pairs is None or self._measured[pairs].all():
                return dist
            last = dist  # the pairs asked for that it left to the pre-filter are measured below
        wanted &= ~self._measured
        if pairs is None and below is not None:  # (``below`` is set when ``pairs`` is not)
            self._answered = max(self._answered, below)
        if not wanted.any():
            return last
        near = np.flatnonzero(wanted)
        every = near.size == len(bound)
        dist = self.measure(
            q, max_distance=self.max_distance, carrying=carrying, pairs=None if every else near
        )
        if last is not None:  # the pairs measured here before keep what they read
            done = self._measured
            for name in ("exact", *_WITNESS_FIELDS):
                if hasattr(dist, name):
                    getattr(dist, name)[done] = getattr(last, name)[done]
        measured = dist.distance[near]
        dist.distance[:] = bound  # the pairs not measured here read their bound
        dist.distance[near] = bound[near] = measured
        self._measured[near] = True
        self._last = dist
        return dist


_NO_PAIRS = np.zeros(0, dtype=np.intp)
_NO_PAIRS.flags.writeable = False
_SAMPLE_ROWS = np.arange(1, AXIS_SAMPLES + 1)  # a capsule pair's axis rows, after its witness row
_WITNESS_FIELDS = ("point_robot", "point_obstacle", "point_a", "point_b", "normal")


CHECKED_PAIRS = 8  # pairs whose rows PairRows.holds computes before it leaves the check to a full fill


class PairRows(Generic[D]):
    """What the obstacle rows and the own-body rows share: a distance cache over their pairs
    (``cache``, with ``settings``), and the check that a step keeps every row without computing
    them all."""

    cache: PairDistanceCache[D]
    settings: CollisionSettings

    def distances(self, q: Array, carrying: bool = False, below: float | None = None) -> D:
        """Distances at ``q``, exact below ``below`` (default: the influence distance); the others
        read a lower bound (:class:`PairDistanceCache`)."""
        return self.cache(q, carrying, below)

    def rows(
        self,
        q: Array,
        carrying: bool = False,
        out: tuple[Array, Array] | None = None,
        pairs: NDArray[np.intp] | None = None,
    ) -> tuple[Array, Array, NDArray[np.intp]]:
        """(C, lo, active) at ``q``; with ``pairs``, the rows of those pairs only."""
        raise NotImplementedError

    def holds(self, q: Array, carrying: bool, dtheta: Array, tol: float) -> bool:
        """Whether every row at ``q`` holds for ``dtheta`` to ``tol``: the pairs whose lower bound
        settles it (:func:`uncertain_pairs`) are not measured; when some are uncertain, the bounds
        of every pair below the influence distance are first tightened by the checker's pre-filter
        (:meth:`PairDistanceCache.tighten`), and the rows of up to CHECKED_PAIRS pairs still
        uncertain are computed and checked.

        The bounds fall a little with every step, so pairs turn uncertain one or two at a time; a
        pre-filter of forty pairs costs about what one of two does, and tightening every near pair
        at once settles those that would turn uncertain over the next steps (report_baxter's plan:
        78 tightenings instead of 676)."""
        pairs = uncertain_pairs(self.cache, self.settings, q, carrying, dtheta)
        if not pairs.size:
            return True
        near = np.flatnonzero(self.cache.bounds(q, carrying) < self.settings.d_influence)
        if self.cache.tighten(q, carrying, near):
            pairs = uncertain_pairs(self.cache, self.settings, q, carrying, dtheta, pairs)
            if not pairs.size:
                return True
        if pairs.size > CHECKED_PAIRS:
            return False
        C, lo, active = self.rows(q, carrying, pairs=pairs)
        return bool(np.all(C[active] @ dtheta >= lo[active] - tol))


def uncertain_pairs(
    cache: PairDistanceCache[Any],
    settings: CollisionSettings,
    q: Array,
    carrying: bool,
    dtheta: Array,
    pairs: NDArray[np.intp] | None = None,
) -> NDArray[np.intp]:
    r"""The pairs whose collision rows at ``q`` might not hold for ``dtheta``, judged from the pairs'
    lower bounds :math:`\ell` alone (no distance query).

    A row :math:`\hat n^\top J \Delta\theta \ge -\xi (d - d_s)` (witness or axis point, with its
    :math:`d \ge \ell`) holds when :math:`\sum_j R_j \lvert\Delta\theta_j\rvert \le \xi(\ell - d_s)`
    with :math:`\ell > d_s`: column :math:`j` of a point's Jacobian is :math:`\omega_j \times (p - a_j)`,
    no longer than the point's distance from the axis, at most :math:`R_j`; for two moving geoms a
    joint that moves both gives :math:`\hat n^\top(\omega_j \times (p_a - p_b)) = 0`, the witness
    points lying along :math:`\hat n` (``PairMotion.reach``). A pair with :math:`\ell \ge d_i` has
    no row. With ``pairs``, only those are judged (and returned).
    """
    s = settings
    bound, reach = cache.bounds(q, carrying), cache.motion.reach
    if pairs is not None:
        bound, reach = bound[pairs], reach[pairs]
    closing = reach @ np.abs(dtheta)
    slack = bound - s.d_safe
    slack *= s.gain
    sure = (bound >= s.d_influence) | ((bound > s.d_safe) & (closing <= slack))
    if sure.all():  # (most steps: cheaper than looking for the uncertain ones)
        return _NO_PAIRS
    uncertain = np.flatnonzero(~sure)
    return uncertain if pairs is None else pairs[uncertain]


class CollisionRows(PairRows[Distances]):
    """Rows ``C[k] Δθ ≥ lo[k]`` for every (moving geom, obstacle) pair: one for the FCL witness
    point, and for capsules AXIS_SAMPLES more; rows of far pairs get ``lo = -inf``."""

    def __init__(
        self,
        robot: Robot,
        obstacles: Sequence[Box],
        settings: CollisionSettings | None = None,
        product: Product | None = None,
    ) -> None:
        self.robot = robot
        self.settings = settings or CollisionSettings()
        self.checker = CollisionChecker(robot, obstacles, product, moving_only=True)
        geom_names = [g.name for g in self.checker.geoms]
        names = obstacle_names(obstacles)
        # Rows: one per pair (the FCL witness), and for capsules AXIS_SAMPLES more (spheres along
        # the axis, see CollisionChecker.axis_distances).
        witness_row: list[int] = []
        self.names: list[str] = []
        self.pair_names: list[str] = []
        for g, o in zip(self.checker.geom_index, self.checker.obstacle_index, strict=True):
            label = f"({geom_names[g]}, {names[o]})"
            self.pair_names.append(label)
            witness_row.append(len(self.names))
            self.names.append(label)
            if self.checker.geoms[g].shape == "capsule":
                self.names += [f"{label} axis point {end}" for end in range(1, AXIS_SAMPLES + 1)]
        self._witness_row = witness_row  # (lists: the rows' loop reads them entry by entry)
        c = self.checker
        self._pair_body = [c.geoms[g].body_id for g in c.geom_index.tolist()]
        self._capsule_pair = [c.geoms[g].shape == "capsule" for g in c.geom_index.tolist()]
        motion = PairMotion(
            joint_reach(robot, c.geoms, product)[c.geom_index],
            np.array([g.bounding_radius for g in c.geoms]),
            c.geom_index,
            np.full(c.n_pairs, -1, dtype=np.intp),
        )
        self.cache = PairDistanceCache(
            c.measure, c.geom_poses, motion, self.settings.d_influence, c.pair_bounds, lazy=True
        )

    @property
    def n_rows(self) -> int:
        """Number of rows (fixed for the lifetime of the object)."""
        return len(self.names)

    def rows(
        self,
        q: Array,
        carrying: bool = False,
        out: tuple[Array, Array] | None = None,
        pairs: NDArray[np.intp] | None = None,
    ) -> tuple[Array, Array, NDArray[np.intp]]:
        """(C, lo, active) at ``q``: ``C`` (n_rows, n), ``lo`` (n_rows,) with ``-inf`` on inactive
        rows, and the active rows' numbers; with ``pairs``, only those pairs' rows.

        With ``out`` (buffers whose inactive rows already read ``C = 0``, ``lo = -inf``), only the
        active rows are written: no pass over the far pairs. The caller clears them afterwards.
        """
        s = self.settings
        if out is None:
            C, lo = np.zeros((self.n_rows, self.robot.n)), np.full(self.n_rows, -np.inf)
        else:
            C, lo = out
        active: list[int] = []
        sampled: list[int] = []  # capsule pairs near enough that the witness row's slack does not
        # cover its ambiguity: they get the axis rows too
        dist = self.cache(q, carrying, pairs=pairs)
        near = _near(dist.exact, dist.distance, s.d_influence, pairs)
        for pair in near.tolist():
            k, d, body = self._witness_row[pair], float(dist.distance[pair]), self._pair_body[pair]
            C[k] = dist.normal[pair] @ self.robot.point_jacobian(q, body, dist.point_robot[pair])
            lo[k] = -s.gain * (d - s.d_safe)
            active.append(k)
            if d < s.d_safe + AXIS_ROW_BAND and self._capsule_pair[pair]:
                sampled.append(pair)
        if not sampled:
            return C, lo, np.array(active, dtype=np.intp)
        d_ends, points, normals = self.checker.measure_axis_samples(q, np.array(sampled, dtype=np.intp))
        bodies = np.repeat([self._pair_body[pair] for pair in sampled], AXIS_SAMPLES)
        jacobians = self.robot.point_jacobians(q, bodies, points.reshape(-1, 3))
        first = np.array([self._witness_row[pair] for pair in sampled])
        axis_rows = (first[:, None] + _SAMPLE_ROWS).reshape(-1)
        # (row by row, the bits of n @ J)
        C[axis_rows] = np.matmul(normals.reshape(-1, 1, 3), jacobians)[:, 0]
        lo[axis_rows] = -s.gain * (d_ends.reshape(-1) - s.d_safe)
        return C, lo, np.sort(np.concatenate([active, axis_rows]))


def _near(
    exact: NDArray[np.bool_], distance: Array, d_influence: float, pairs: NDArray[np.intp] | None
) -> NDArray[np.intp]:
    """The pairs (of ``pairs``, or all) measured exactly closer than ``d_influence``: those with rows."""
    near = exact & (distance < d_influence)
    return np.flatnonzero(near) if pairs is None else pairs[near[pairs]]


class JointPositionBlock(BoundBlock):
    """Joint position limits with a margin as bounds on Δθ (:meth:`JointRows.position_bounds`)."""

    def __init__(self, robot: Robot, margin: float = 0.0) -> None:
        self.joints = JointRows(robot, margin)
        self.names = [f"joint {name} position" for name in robot.joint_names]
        self._lower, self._upper = np.zeros(robot.n), np.zeros(robot.n)

    def bounds(self, request: StepRequest) -> tuple[Array, Array]:
        """(lb, ub), views of buffers that the next call overwrites."""
        j = self.joints
        np.subtract(j.lower, request.q, out=self._lower)
        np.minimum(self._lower, 0.0, out=self._lower)
        np.subtract(j.upper, request.q, out=self._upper)
        np.maximum(self._upper, 0.0, out=self._upper)
        return self._lower, self._upper


class JointVelocityBlock(BoundBlock):
    """Joint velocity limits over one step as bounds on Δθ: ``|Δθ_i| <= v_max,i dt``."""

    def __init__(self, robot: Robot) -> None:
        self.joints = JointRows(robot)
        self.names = [f"joint {name} velocity" for name in robot.joint_names]
        self._dt = np.nan
        self._bounds = (np.zeros(robot.n), np.zeros(robot.n))

    def bounds(self, request: StepRequest) -> tuple[Array, Array]:
        if request.dt != self._dt:
            self._dt = request.dt
            self._bounds = self.joints.velocity_bounds(request.dt)
        return self._bounds


class PairBlock(RowBlock):
    """What the obstacle and the own-body blocks share: rows of pairs (``collisions``, with
    ``cache``, ``settings`` and ``pair_names``) that count the product while it is carried,
    screened at binding steps (:meth:`fill_screened`, :meth:`widen`), and the guard of
    :func:`guard_step` on every pair as the post-step check."""

    collisions: CollisionRows | SelfCollisionRows
    product: Product | None
    _screened: NDArray[np.intp] | None = None  # the pairs whose rows a screened fill wrote
    _screen_step: Array  # |Δθ| of the step it screened for

    def carrying(self, request: StepRequest) -> bool:
        """Whether the product is held on this step's segment."""
        return self.product is not None and self.product.carried_on(request.segment)

    def holds(self, request: StepRequest, dtheta: Array, tol: float) -> bool:
        """Whether every row holds for ``dtheta`` to ``tol`` (:meth:`PairRows.holds`: the far pairs'
        bounds, and the rows of the few others)."""
        if not self.collisions.pair_names:  # (a task without obstacles: nothing to query)
            return True
        return self.collisions.holds(request.q, self.carrying(request), dtheta, tol)

    def fill_screened(
        self, request: StepRequest, dtheta: Array, A: Array, lower: Array, upper: Array
    ) -> NDArray[np.intp]:
        """:meth:`fill` with the rows of the pairs that might not hold for ``dtheta`` only
        (:func:`uncertain_pairs`): the other pairs are not measured. (Their bounds are not first
        tightened, as :meth:`PairRows.holds` does: after a binding step the pairs near enough to
        be uncertain are mostly near.) It is :meth:`fill` when it would leave out no pair below the
        influence distance, or when some pair is uncertain and every one it would leave out is
        measured here already (the guard's query after a binding step measures them all): leaving
        them out would save no query, only a few rows, and cost a check of the solution."""
        rows, carrying = self.collisions, self.carrying(request)
        cache = rows.cache
        left_out = cache.bounds(request.q, carrying) < rows.settings.d_influence
        if not left_out.any():
            return self.fill(request, A, lower, upper)  # no pair near: no row
        uncertain = uncertain_pairs(cache, rows.settings, request.q, carrying, dtheta)
        left_out[uncertain] = False
        if not left_out.any() or (uncertain.size and not cache.unmeasured(left_out).any()):
            return self.fill(request, A, lower, upper)  # nothing left out, or nothing to save
        if uncertain.size:
            cache.rows_asked()
        self._screened, self._screen_step = uncertain, np.abs(dtheta)
        return self._fill_pairs(request, A, lower, upper, uncertain)

    def widen(
        self, request: StepRequest, dtheta: Array, A: Array, lower: Array, upper: Array
    ) -> NDArray[np.intp] | None:
        """After :meth:`fill_screened`: adds the rows of the pairs left out that might not hold for
        ``dtheta`` and returns the rows that can bind; None when every pair left out holds."""
        if self._screened is None or (np.abs(dtheta) <= self._screen_step).all():
            return None  # every pair left out is sure for a step as large in every joint
        rows = self.collisions
        more = uncertain_pairs(rows.cache, rows.settings, request.q, self.carrying(request), dtheta)
        if not more.size:
            return None
        screened = np.zeros(len(rows.pair_names), dtype=bool)  # (one name per pair)
        screened[self._screened] = True
        if screened[more].all():
            return None
        screened[more] = True
        self._screened = np.flatnonzero(screened)
        rows.cache.rows_asked()
        return self._fill_pairs(request, A, lower, upper, self._screened)

    def fill(self, request: StepRequest, A: Array, lower: Array, upper: Array) -> NDArray[np.intp]:
        self._screened = None
        if not self.collisions.pair_names:
            return _NO_PAIRS
        return self._fill_pairs(request, A, lower, upper, None)

    def _fill_pairs(
        self, request: StepRequest, A: Array, lower: Array, upper: Array, pairs: NDArray[np.intp] | None
    ) -> NDArray[np.intp]:
        """The rows of ``pairs`` (every near pair if None) into the views; the rows that can bind."""
        raise NotImplementedError

    def accept(self, request: StepRequest, dtheta: Array) -> Array:
        """The guard (:func:`guard_step`) on every pair of the block."""
        carrying, rows = self.carrying(request), self.collisions
        if not rows.pair_names:
            return dtheta
        return guard_step(
            request,
            dtheta,
            lambda q, below: rows.cache.distance_bounds(q, carrying, below),
            rows.settings.d_safe,
            rows.pair_names,
        )


class CollisionBlock(PairBlock):
    """The FCL collision rows of :class:`CollisionRows` (the carried product's while it is carried),
    with the guard of :meth:`PairBlock.accept`."""

    def __init__(
        self,
        robot: Robot,
        obstacles: Sequence[Box],
        settings: CollisionSettings | None = None,
        product: Product | None = None,
    ) -> None:
        self.collisions = CollisionRows(robot, obstacles, settings, product)
        self.product = product
        self.names = [f"pair {name}" for name in self.collisions.names]
        self._filled = np.zeros(0, dtype=np.intp)  # rows written into the fill buffers last time

    def rows(self, request: StepRequest) -> tuple[Array, Array, Array]:
        C, lo, _ = self.collisions.rows(request.q, self.carrying(request))
        return C, lo, np.full(len(lo), np.inf)

    def _fill_pairs(
        self, request: StepRequest, A: Array, lower: Array, upper: Array, pairs: NDArray[np.intp] | None
    ) -> NDArray[np.intp]:
        """In place: clears the rows it wrote last time and writes the near pairs' (of ``pairs``;
        ``upper`` stays ``+inf``, as the stack initialised it)."""
        if self._filled.size:
            A[self._filled] = 0.0
            lower[self._filled] = -np.inf
        if pairs is not None and not pairs.size:
            self._filled = pairs
        else:
            _, _, self._filled = self.collisions.rows(
                request.q, self.carrying(request), out=(A, lower), pairs=pairs
            )
        return self._filled


class SelfCollisionRows(PairRows[PairDistances]):
    """Rows ``C[k] Δθ ≥ lo[k]`` for the robot's own pairs (:mod:`qpmp.self_collision`): both witness
    points may move, so ``C[k] = n̂ᵀ (J_a(p_a) - J_b(p_b))``; rows of far pairs get ``lo = -inf``."""

    def __init__(
        self,
        robot: Robot,
        settings: CollisionSettings | None = None,
        product: Product | None = None,
        checker: SelfCollisionChecker | None = None,
    ) -> None:
        self.robot = robot
        self.settings = settings or CollisionSettings()
        if checker is not None and (checker.robot is not robot or checker.product != product):
            raise OptionError("checker", repr(checker.robot), "must be built for this robot and product")
        self.checker = checker if checker is not None else SelfCollisionChecker(robot, product)
        c = self.checker
        self.pair_names = [f"{kind} {name}" for kind, name in zip(c.kind, c.pair_names, strict=True)]
        # per pair, read entry by entry in the rows' loop
        self._body_a = [c.geoms[a].body_id for a in c.a.tolist()]
        self._body_b = [c.geoms[b].body_id for b in c.b.tolist()]
        self._static_b = [c.geoms[b].static for b in c.b.tolist()]
        motion = PairMotion(
            pair_reach(joint_reach(robot, c.geoms, product), c.a, c.b, revolution_joints(robot, c.geoms)),
            np.array([g.bounding_radius for g in c.geoms]),
            c.a,
            c.b,
        )
        self.cache = PairDistanceCache(
            c.measure, c.geom_poses, motion, self.settings.d_influence, c.pair_bounds, cull=True
        )

    @property
    def n_rows(self) -> int:
        """Number of rows: one per counted pair."""
        return self.checker.n_pairs

    def rows(
        self,
        q: Array,
        carrying: bool = False,
        out: tuple[Array, Array] | None = None,
        pairs: NDArray[np.intp] | None = None,
    ) -> tuple[Array, Array, NDArray[np.intp]]:
        """(C, lo, active) at ``q``, as :meth:`CollisionRows.rows`."""
        s = self.settings
        if out is None:
            C, lo = np.zeros((self.n_rows, self.robot.n)), np.full(self.n_rows, -np.inf)
        else:
            C, lo = out
        dist = self.cache(q, carrying, pairs=pairs)
        active = _near(dist.exact, dist.distance, s.d_influence, pairs)
        for k in active.tolist():
            jac = self.robot.point_jacobian(q, self._body_a[k], dist.point_a[k])
            if not self._static_b[k]:
                jac -= self.robot.point_jacobian(q, self._body_b[k], dist.point_b[k])
            C[k] = dist.normal[k] @ jac
            lo[k] = -s.gain * (dist.distance[k] - s.d_safe)
        return C, lo, active


class SelfCollisionBlock(PairBlock):
    """Own-body and self rows (:class:`SelfCollisionRows`; the product's while it is carried), with
    the guard of :func:`guard_step`.

    The block has ``slots`` rows, not one per pair (Baxter has about 470 pairs, and OSQP's cost
    grows with every row it holds): each step the nearest active pairs fill the slots,
    named after their pair (``"self (a, b)"``, ``"body (a, b)"``; :meth:`row_names`). Pairs beyond
    the slots are still held by the guard, which checks every pair.
    """

    def __init__(
        self,
        robot: Robot,
        settings: CollisionSettings | None = None,
        product: Product | None = None,
        slots: int = OWN_ROW_SLOTS,
        checker: SelfCollisionChecker | None = None,
    ) -> None:
        self.collisions = SelfCollisionRows(robot, settings, product, checker)
        self.product = product
        self.slots = min(slots, self.collisions.n_rows)
        self.names = [f"own-body/self slot {k}" for k in range(self.slots)]
        self._current = list(self.names)
        self._filled = 0
        n_pairs = self.collisions.n_rows
        self._buffers = (np.zeros((n_pairs, robot.n)), np.full(n_pairs, -np.inf))

    def _slot_rows(
        self, request: StepRequest, pairs: NDArray[np.intp] | None = None
    ) -> tuple[Array, Array, NDArray[np.intp]]:
        """(C, lo, pairs) of the nearest active pairs (of ``pairs``), at most ``slots`` of them."""
        rows, carrying = self.collisions, self.carrying(request)
        C, lo = self._buffers
        if pairs is not None and not pairs.size:
            return C[:0], lo[:0], pairs
        _, _, active = rows.rows(request.q, carrying, out=(C, lo), pairs=pairs)
        written = active
        if active.size > self.slots:  # (every active pair is measured: its bound is its distance)
            d = rows.cache.bounds(request.q, carrying)[active]
            active = np.sort(active[np.argsort(d, kind="stable")[: self.slots]])
        out = C[active], lo[active], active  # copies (fancy indexing)
        C[written], lo[written] = 0.0, -np.inf  # the buffers stay clear for the next step
        return out

    def rows(self, request: StepRequest) -> tuple[Array, Array, Array]:
        C, lo, pairs = self._slot_rows(request)
        A = np.zeros((self.slots, len(request.q)))
        lower = np.full(self.slots, -np.inf)
        A[: len(pairs)], lower[: len(pairs)] = C, lo
        self._name(pairs)
        return A, lower, np.full(self.slots, np.inf)

    def _fill_pairs(
        self, request: StepRequest, A: Array, lower: Array, upper: Array, pairs: NDArray[np.intp] | None
    ) -> NDArray[np.intp]:
        """In place: the slots in use, cleared beyond them (``upper`` stays ``+inf``)."""
        C, lo, pairs = self._slot_rows(request, pairs)
        m = len(pairs)
        A[:m], lower[:m] = C, lo
        if self._filled > m:
            A[m : self._filled] = 0.0
            lower[m : self._filled] = -np.inf
        self._filled = m
        self._name(pairs)
        return np.arange(m, dtype=np.intp)

    def _name(self, pairs: NDArray[np.intp]) -> None:
        names = self.collisions.pair_names
        self._current = [names[k] for k in pairs.tolist()] + self.names[len(pairs) :]

    def row_names(self) -> list[str]:
        """The slots' names at the last step: the pair each one holds."""
        return self._current


def guard_step(
    request: StepRequest,
    dtheta: Array,
    distances: Callable[[Array, float], Array],
    d_safe: float,
    pair_names: Sequence[str],
) -> Array:
    """Halve the step while a pair would end below its floor.

    The rows are first-order; on curved paths the true distance after a long step can fall a
    little short of the linear prediction. Checking the next configuration (``distances(q, below)``,
    the pairs' distances, exact below ``below`` and at least ``below`` otherwise; cached for the
    next step's rows) and shortening the step keeps the safety
    distance to 0.1–0.2 mm. A pair at d >= d_s - GUARD_TOL may not go below that; a pair in the band
    down to d_s - 2 GUARD_TOL (sliding along an obstacle at the safety distance) may creep by 1 µm
    a step but not leave the band; a pair below the band (a start closer than d_s) may not get
    closer. Shortening keeps every joint row and every row of a pair at d >= d_s satisfied.
    """
    top, bottom = d_safe - GUARD_TOL, d_safe - 2 * GUARD_TOL
    before = distances(request.q, top)  # only pairs below ``top`` get a floor of their own
    floor: Array | float = top
    if before.size and before.min() < top:  # only then does the floor differ between pairs
        floor = np.where(
            before >= top,
            top,
            np.where(before >= bottom, np.maximum(before - GUARD_CREEP, bottom), before - GUARD_CREEP),
        )
    x = dtheta
    for _ in range(GUARD_HALVINGS):
        after = distances(request.q + x, top)  # every floor is at most ``top``
        if not (after < floor).any():
            return x
        x = 0.5 * x
    k = int(np.argmax(floor - after))
    raise StepFailed(
        Status.INFEASIBLE,
        f"pair {pair_names[k]} would close to {after[k]:.4f} m even after "
        f"{GUARD_HALVINGS} halvings of the step",
    )


class JointPositionLimit(mink.Limit):
    """qpmp's joint position rows as a mink limit: ``l + m ≤ q + Δq ≤ u - m``."""

    def __init__(self, robot: Robot, margin: float = 0.0) -> None:
        self.joints = JointRows(robot, margin)

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        lb, ub = self.joints.position_bounds(configuration.q)
        return _box_constraint(lb, ub)


class JointVelocityLimit(mink.Limit):
    """qpmp's joint velocity rows as a mink limit: ``|Δq_i| ≤ v_max,i dt``."""

    def __init__(self, robot: Robot) -> None:
        self.joints = JointRows(robot)

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        lb, ub = self.joints.velocity_bounds(dt)
        return _box_constraint(lb, ub)


class FclCollisionLimit(mink.Limit):
    """qpmp's FCL collision rows as a mink limit: ``-n̂ᵀ J_p Δq ≤ ξ (d - d_s)`` for near pairs."""

    def __init__(
        self,
        robot: Robot,
        obstacles: Sequence[Box],
        settings: CollisionSettings | None = None,
        product: Product | None = None,
        carrying: bool = False,
    ) -> None:
        self.rows = CollisionRows(robot, obstacles, settings, product)
        self.carrying = carrying

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        C, lo, active = self.rows.rows(configuration.q, self.carrying)
        if not active.size:
            return mink.Constraint()
        return mink.Constraint(G=-C[active], h=-lo[active])


def _box_constraint(lb: Array, ub: Array) -> mink.Constraint:
    """``[I; -I] Δq ≤ [ub; -lb]`` (the IK's posture solves build one every iteration: ``G`` is kept)."""
    return mink.Constraint(G=box_rows(len(lb)), h=box_sides(lb, ub))


@functools.cache
def box_rows(n: int) -> Array:
    """``[I; -I]`` (2n, n) of the box rows ``lb ≤ Δq ≤ ub``, read-only (mink stacks the limits' rows
    into a new array)."""
    rows = np.vstack([np.eye(n), -np.eye(n)])
    rows.flags.writeable = False
    return rows


def box_sides(lb: Array, ub: Array) -> Array:
    """``[ub; -lb]``, the sides of the box rows ``[I; -I] Δq ≤ [ub; -lb]``."""
    return np.concatenate([ub, -lb])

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

:class:`JointRows` and :class:`CollisionRows` compute the arrays; the QP step stacks them into
one persistent OSQP workspace. :class:`JointPositionLimit`, :class:`JointVelocityLimit` and
:class:`FclCollisionLimit` wrap the same code as mink limits, so they also work in ``mink.solve_ik``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mink
import numpy as np
from numpy.typing import NDArray

from qpmp.collision import AXIS_SAMPLES, CollisionChecker, Distances
from qpmp.errors import OptionError
from qpmp.robot import Robot
from qpmp.scene import Box, Product

Array = NDArray[np.float64]

# Capsule pairs closer than d_s + this get the axis-sphere rows (CollisionChecker.axis_distances):
# a step closes a pair by at most ξ (d - d_s) to first order, so beyond the band the witness row
# alone cannot bind, and the rows' ambiguity near parallel contact (millimetres) cannot matter.
AXIS_ROW_BAND = 0.03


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

    def bounds(self, q: Array, dt: float) -> tuple[Array, Array]:
        """Both bounds intersected."""
        pl, pu = self.position_bounds(q)
        vl, vu = self.velocity_bounds(dt)
        return np.maximum(pl, vl), np.minimum(pu, vu)


class CollisionRows:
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
        self.checker = CollisionChecker(robot, obstacles, product)
        moving = np.array([not g.static for g in self.checker.geoms], dtype=bool)
        self.pairs = (
            np.flatnonzero(moving[self.checker.geom_index]) if self.checker.n_pairs else np.zeros(0, int)
        )
        geom_names = [g.name for g in self.checker.geoms]
        obstacle_names = [b.name or f"obstacle{k}" for k, b in enumerate(obstacles)]
        # Rows: one per pair (the FCL witness), and for capsules AXIS_SAMPLES more (spheres along
        # the axis, see CollisionChecker.axis_distances).
        row_pair, row_end, self.names, self.pair_names = [], [], [], []
        for p in self.pairs:
            g, o = self.checker.geom_index[p], self.checker.obstacle_index[p]
            label = f"({geom_names[g]}, {obstacle_names[o]})"
            self.pair_names.append(label)
            ends = AXIS_SAMPLES if self.checker.geoms[g].shape == "capsule" else 0
            for end in range(ends + 1):
                row_pair.append(p)
                row_end.append(end)
                self.names.append(label if end == 0 else f"{label} axis point {end}")
        self._row_pair = np.array(row_pair, dtype=np.intp)
        self._row_end = np.array(row_end, dtype=np.intp)
        self._cache: tuple[bytes, bool, Distances] | None = None
        self._active = np.zeros(0, dtype=np.intp)  # rows filled by the last call of rows()

    @property
    def n_rows(self) -> int:
        """Number of rows (fixed for the lifetime of the object)."""
        return len(self._row_pair)

    def distances(self, q: Array, carrying: bool = False) -> Distances:
        """FCL distances at ``q`` (pairs beyond the influence distance not refined); the last is cached."""
        key = np.asarray(q, dtype=float).tobytes()
        if self._cache is not None and self._cache[0] == key and self._cache[1] == carrying:
            return self._cache[2]
        dist = self.checker.distances(q, max_distance=self.settings.d_influence, carrying=carrying)
        self._cache = (key, carrying, dist)
        return dist

    def rows(
        self, q: Array, carrying: bool = False, out: tuple[Array, Array] | None = None
    ) -> tuple[Array, Array]:
        """(C, lo) at ``q``: ``C`` (n_rows, n), ``lo`` (n_rows,) with ``-inf`` on inactive rows.

        With ``out`` (buffers from the previous call, as the QP step passes them), only the rows
        that were active last time are cleared: no pass over the far pairs.
        """
        s = self.settings
        if out is None:
            C, lo = np.zeros((self.n_rows, self.robot.n)), np.full(self.n_rows, -np.inf)
        else:
            C, lo = out
            C[self._active] = 0.0
            lo[self._active] = -np.inf
        active: list[int] = []
        dist = self.distances(q, carrying)
        d = dist.distance[self._row_pair]
        for k in np.flatnonzero(dist.exact[self._row_pair] & (d < s.d_influence) & (self._row_end == 0)):
            pair = self._row_pair[k]
            body = self.checker.geoms[dist.geom[pair]].body_id
            C[k] = dist.normal[pair] @ self.robot.point_jacobian(q, body, dist.point_robot[pair])
            lo[k] = -s.gain * (d[k] - s.d_safe)
            active.append(int(k))
            if d[k] >= s.d_safe + AXIS_ROW_BAND:
                continue  # far enough that the witness row's slack covers its ambiguity
            samples = self.checker.axis_distances(q, int(pair))
            for e, (d_end, point, normal) in enumerate(samples, start=1):
                C[k + e] = normal @ self.robot.point_jacobian(q, body, point)
                lo[k + e] = -s.gain * (d_end - s.d_safe)
                active.append(int(k + e))
        self._active = np.array(active, dtype=np.intp)
        return C, lo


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
        C, lo = self.rows.rows(configuration.q, self.carrying)
        active = np.isfinite(lo)
        if not np.any(active):
            return mink.Constraint()
        return mink.Constraint(G=-C[active], h=-lo[active])


def _box_constraint(lb: Array, ub: Array) -> mink.Constraint:
    n = len(lb)
    return mink.Constraint(G=np.vstack([np.eye(n), -np.eye(n)]), h=np.concatenate([ub, -lb]))

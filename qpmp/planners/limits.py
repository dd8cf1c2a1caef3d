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
        self._limits = np.stack([self.lower, self.upper])
        self._bounds = np.zeros((2, robot.n))
        self._step: tuple[float, Array] = (0.0, np.zeros(robot.n))  # dt and v_max dt

    def position_bounds(self, q: Array) -> tuple[Array, Array]:
        """(lb, ub) on Δθ from the position limits; never forcing a move out of the margin band."""
        return np.minimum(self.lower - q, 0.0), np.maximum(self.upper - q, 0.0)

    def velocity_bounds(self, dt: float) -> tuple[Array, Array]:
        """(lb, ub) on Δθ from the velocity limits over one step of ``dt`` seconds."""
        return -self.velocity * dt, self.velocity * dt

    def bounds(self, q: Array, dt: float) -> tuple[Array, Array]:
        """Both bounds intersected (views of one buffer that the next call overwrites)."""
        if self._step[0] != dt:
            self._step = (dt, self.velocity * dt)
        reach = self._step[1]
        out = self._bounds
        np.subtract(self._limits, q, out=out)
        lb, ub = out
        np.minimum(lb, 0.0, out=lb)
        np.maximum(lb, -reach, out=lb)
        np.maximum(ub, 0.0, out=ub)
        np.minimum(ub, reach, out=ub)
        return lb, ub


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
        self.checker = CollisionChecker(robot, obstacles, product, moving_only=True)
        geom_names = [g.name for g in self.checker.geoms]
        obstacle_names = [b.name or f"obstacle{k}" for k, b in enumerate(obstacles)]
        # Rows: one per pair (the FCL witness), and for capsules AXIS_SAMPLES more (spheres along
        # the axis, see CollisionChecker.axis_distances).
        witness_row: list[int] = []
        self.names: list[str] = []
        self.pair_names: list[str] = []
        for g, o in zip(self.checker.geom_index, self.checker.obstacle_index, strict=True):
            label = f"({geom_names[g]}, {obstacle_names[o]})"
            self.pair_names.append(label)
            witness_row.append(len(self.names))
            self.names.append(label)
            if self.checker.geoms[g].shape == "capsule":
                self.names += [f"{label} axis point {end}" for end in range(1, AXIS_SAMPLES + 1)]
        self._witness_row = np.array(witness_row, dtype=np.intp)
        self._body = np.array([g.body_id for g in self.checker.geoms], dtype=np.intp)
        self._cache: tuple[bytes, bool, Distances] | None = None
        self._active = np.zeros(0, dtype=np.intp)  # rows filled by the last call of rows()

    @property
    def active(self) -> NDArray[np.intp]:
        """Row numbers filled by the last call of :meth:`rows` (every other row reads ``-inf``)."""
        return self._active

    @property
    def n_rows(self) -> int:
        """Number of rows (fixed for the lifetime of the object)."""
        return len(self.names)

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
            if self._active.size:
                C[self._active] = 0.0
                lo[self._active] = -np.inf
        active: list[int] = []
        dist = self.distances(q, carrying)
        near = (dist.exact & (dist.distance < s.d_influence)).nonzero()[0] if dist.exact.any() else ()
        for pair in near:
            k, d = int(self._witness_row[pair]), float(dist.distance[pair])
            body = int(self._body[dist.geom[pair]])
            C[k] = dist.normal[pair] @ self.robot.point_jacobian(q, body, dist.point_robot[pair])
            lo[k] = -s.gain * (d - s.d_safe)
            active.append(k)
            if d >= s.d_safe + AXIS_ROW_BAND:
                continue  # far enough that the witness row's slack covers its ambiguity
            samples = self.checker.axis_distances(q, int(pair))
            for e, (d_end, point, normal) in enumerate(samples, start=1):
                C[k + e] = normal @ self.robot.point_jacobian(q, body, point)
                lo[k + e] = -s.gain * (d_end - s.d_safe)
                active.append(k + e)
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

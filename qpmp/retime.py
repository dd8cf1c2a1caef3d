r"""Time-optimal retiming of a planned joint path under velocity and acceleration limits (toppra).

A plan is a list of configurations at a fixed ``dt``; :func:`retime` gives the same configurations
new times: the fastest motion along the planned path that keeps every joint within its velocity
limit :math:`\dot q_{max}` and acceleration limit :math:`\ddot q_{max}`, at rest at the start,
the pick and place waypoints and the end, and passing the other waypoints without stopping.

1. **Path.** The configurations, less repeated ones, parametrised by joint-space arc length
   :math:`s`; between stops, toppra's cubic spline through every configuration. Where the path
   has a corner (consecutive steps more than 30° apart: a switch at the pick or place waypoint, a
   vertex of an escape, an escape retracing the plan) the robot stops too: a corner needs it, and
   a spline through a corner would leave the planned path. So does a step longer than
   ``LONG_STEP`` (B-matrix plans jump), run alone along its straight line from rest to rest.
   A path that does not move (a plan of no step) is its one configuration, at rest at time 0.
2. **Time law.** toppra (TOPP-RA) on each piece with every configuration a grid point: the
   largest :math:`\dot s^2` at each grid point such that
   :math:`|q'(s)\,\dot s| \le \dot q_{max}` and :math:`|q'(s)\,\ddot s + q''(s)\,\dot s^2| \le
   \ddot q_{max}`, with :math:`\ddot s` constant between grid points. The time between grid points
   follows as :math:`h_i = 2\,\Delta s_i / (\dot s_i + \dot s_{i+1})`.
3. **Check on the samples.** The limits are then checked the way a controller sees the
   trajectory, by finite differences of the saved samples: :math:`v_i = (q_{i+1} - q_i)/h_i` and
   :math:`a_i = (v_i - v_{i-1}) / \tfrac12 (h_{i-1} + h_i)`. Where the spline bends between grid
   points (a waypoint switch, a constraint starting to bind) they can exceed the limits that hold
   at the grid points; there the limits given to toppra are lowered locally and the piece solved
   again, up to ``MAX_PASSES`` times. A trajectory that still fails raises :class:`RetimeError`.

The configurations of the result are the planned ones (no new geometry: clearance and joint
limits hold as planned); the result carries ``t`` (non-uniform), ``qd`` and ``qdd``.
"""

from __future__ import annotations

import dataclasses
from itertools import pairwise

import numpy as np
import toppra
from numpy.typing import ArrayLike, NDArray
from toppra import algorithm
from toppra.constraint import DiscretizationType, JointVelocityConstraintVarying, LinearConstraint
from toppra.constraint.linear_constraint import canlinear_colloc_to_interpolate
from toppra.interpolator import AbstractGeometricPath

from qpmp._typing import Array
from qpmp.errors import OptionError, QpmpError
from qpmp.task import Task
from qpmp.trajectory import Trajectory, check_pair

MAX_PASSES = 25  # local slow-downs before giving up
SLOWDOWN = 0.9  # extra factor on the local limit scale, beyond the measured excess
REPEAT_TOL = 1e-9  # rad: a configuration this close to the previous one is a repeat
CORNER = np.radians(30.0)  # consecutive steps turning by more than this make the robot stop
LONG_STEP = 0.1  # rad (largest joint): a longer step is run alone, from rest to rest
PARALLEL_TOL = 1e-6  # acceleration rows this close to parallel to a tighter one are left out


class RetimeError(QpmpError):
    """The path could not be retimed within the limits."""


def finite_difference_rates(t: ArrayLike, q: ArrayLike) -> tuple[Array, Array]:
    """Velocities (m, n) between samples and accelerations (m - 1, n) at the inner samples, by
    finite differences of samples ``q`` (m + 1, n) at times ``t``."""
    t, q = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    h = np.diff(t)
    v = np.diff(q, axis=0) / h[:, None]
    a = np.diff(v, axis=0) / (0.5 * (h[1:] + h[:-1]))[:, None]
    return v, a


class _ScaledAcceleration(LinearConstraint):
    """toppra's joint acceleration constraint with its limits scaled at every grid point."""

    def __init__(self, limit: Array, scale: Array) -> None:
        super().__init__()
        self.limit, self.scale, self.dof = limit, scale, len(limit)
        self.set_discretization_type(DiscretizationType.Interpolation)

    def compute_constraint_params(
        self, path: AbstractGeometricPath, gridpoints: Array, *args: object, **kwargs: object
    ) -> tuple[Array | None, ...]:
        ps = np.asarray(path(gridpoints, order=1)).reshape(-1, self.dof)
        pss = np.asarray(path(gridpoints, order=2)).reshape(-1, self.dof)
        F = np.repeat(np.vstack([np.eye(self.dof), -np.eye(self.dof)])[None], len(gridpoints), axis=0)
        g = np.hstack([self.limit, self.limit])[None, :] * self.scale[:, None]
        params = canlinear_colloc_to_interpolate(
            ps, pss, np.zeros_like(ps), F, g, None, None, gridpoints, identical=False
        )
        _drop_parallel_rows(*params[:5])
        return params


def _drop_parallel_rows(a: Array, b: Array, c: Array, F: Array, g: Array) -> None:
    r"""In place: at each grid point, every row of :math:`F(a u + b x + c) \le g` that points the
    way a tighter row does, to PARALLEL_TOL, becomes :math:`0 \le 1`.

    Joints whose path derivatives :math:`q'_j, q''_j` coincide (they move in step) give rows whose
    lines in the :math:`(u, x)` plane are parallel but for rounding, and toppra's 2-D LP (seidel)
    then finds a stage infeasible that :math:`u = x = 0` satisfies: "Instance is not controllable".
    Written as :math:`r \cdot (u, x) \le 1` with :math:`r = (F a, F b) / (g - F c)`, a row within
    PARALLEL_TOL of a longer :math:`r` (the tighter limit) is implied by it to that fraction of its
    limit, and the samples' check (:func:`retime`) holds every limit exactly in the end."""
    A, B = np.einsum("imk,ik->im", F, a), np.einsum("imk,ik->im", F, b)
    r = np.stack([A, B], axis=-1) / (g - np.einsum("imk,ik->im", F, c))[..., None]
    norm = np.linalg.norm(r, axis=-1)
    near = np.linalg.norm(r[:, :, None] - r[:, None, :], axis=-1) <= PARALLEL_TOL * norm[:, None, :]
    m = norm.shape[1]
    longer = (norm[:, None, :] > norm[:, :, None]) | (
        (norm[:, None, :] == norm[:, :, None]) & (np.arange(m)[None, :] < np.arange(m)[:, None])
    )  # [i, k, j]: row j is kept over row k
    implied = (near & longer).any(axis=-1)
    F[implied] = 0.0
    g[implied] = 1.0


@dataclasses.dataclass
class _Piece:
    """One stretch of the path between stops: knot rows, arc length, spline and limit scales."""

    rows: NDArray[np.intp]
    s: Array
    path: toppra.SplineInterpolator
    accel_scale: Array
    speed_scale: Array
    x: Array | None = None  # path speed squared at the knots
    duration: float = 0.0  # of a one-step piece
    accel: float = 0.0  # path acceleration of a one-step piece

    def solve(self, vmax: Array, amax: Array) -> None:
        if len(self.rows) == 2:  # one straight step from rest to rest: no grid to solve on
            self._straight(vmax * self.speed_scale.min(), amax * self.accel_scale.min())
            return
        grid = self.s
        speed = self.speed_scale

        def vlim(s: float) -> Array:
            k = min(int(np.searchsorted(grid, s)), len(grid) - 1)
            return np.c_[-vmax * speed[k], vmax * speed[k]]

        constraints = [JointVelocityConstraintVarying(vlim), _ScaledAcceleration(amax, self.accel_scale)]
        instance = algorithm.TOPPRA(
            constraints, self.path, gridpoints=grid, parametrizer="ParametrizeConstAccel"
        )
        instance.compute_parameterization(0.0, 0.0)
        x = instance.problem_data.sd_vec
        if x is None or not np.all(np.isfinite(x)):
            code = instance.problem_data.return_code
            raise RetimeError(
                f"toppra found no time law for rows {int(self.rows[0])}-{int(self.rows[-1])} "
                f"(toppra: {getattr(code, 'value', code)}; its retries are logged to the 'toppra' logger)"
            )
        self.x = np.maximum(np.asarray(x, dtype=float) ** 2, 0.0)

    def _straight(self, vmax: Array, amax: Array) -> None:
        """Rest to rest along one straight step: accelerate at the path's limit, cruise at most at
        its speed limit, decelerate (toppra needs more than one interval)."""
        length = float(self.s[-1])
        direction = np.abs(self.path(self.s[:1], order=1)[0])
        with np.errstate(divide="ignore"):
            u = float(np.min(amax / direction))
            w = float(np.min(vmax / direction))
        self.accel = u
        self.duration = 2.0 * np.sqrt(length / u) if length <= w * w / u else length / w + w / u
        self.x = np.zeros(2)

    def times(self) -> Array:
        """Times of the knots from the piece's start."""
        assert self.x is not None
        if len(self.rows) == 2:
            return np.array([0.0, self.duration])
        sd = np.sqrt(self.x)
        pace = sd[1:] + sd[:-1]
        if np.any(pace <= 0.0):
            raise RetimeError(f"the time law stops inside rows {int(self.rows[0])}-{int(self.rows[-1])}")
        return np.r_[0.0, np.cumsum(2.0 * np.diff(self.s) / pace)]

    def rates(self) -> tuple[Array, Array]:
        """Joint velocities and accelerations at the knots, from the spline and the time law."""
        assert self.x is not None
        if len(self.rows) == 2:
            ps = self.path(self.s[:1], order=1)[0]
            return np.zeros((2, len(ps))), np.array([self.accel * ps, -self.accel * ps])
        ps, pss = self.path(self.s, order=1), self.path(self.s, order=2)
        u = np.diff(self.x) / (2.0 * np.diff(self.s))
        u = np.r_[u, u[-1]]
        return ps * np.sqrt(self.x)[:, None], pss * self.x[:, None] + ps * u[:, None]


def _limit(value: ArrayLike | None, default: Array | None, n: int, name: str) -> Array:
    if value is None and default is None:
        raise OptionError(
            name,
            value,
            f'the robot model has none: pass {name}=, or add <custom><numeric name="{name}" '
            'data="..."/></custom> to the model, one value per joint',
        )
    expected = f"expected {n} positive finite limits (one per joint) or one for every joint"
    try:
        limit = np.asarray(default if value is None else value, dtype=float)
    except (TypeError, ValueError):
        raise OptionError(name, value, expected) from None
    if np.ndim(limit) == 0:
        limit = np.full(n, float(limit))
    if limit.shape != (n,) or not np.all(np.isfinite(limit)) or np.any(limit <= 0.0):
        raise OptionError(name, value, expected)
    return np.array(limit, dtype=float)


def stop_rows(traj: Trajectory, task: Task) -> list[int]:
    """Rows where the retimed robot is at rest: the first and last, and the rows reaching the pick
    and place waypoints of the task's product."""
    ends = traj.segment_ends()
    return sorted({0, len(traj.q) - 1} | {ends[k] for k in task.stops if k < len(ends)})


def retime(
    traj: Trajectory,
    task: Task,
    velocity_limit: ArrayLike | None = None,
    acceleration_limit: ArrayLike | None = None,
) -> Trajectory:
    """The planned path of ``traj`` at the fastest times within the joint velocity and
    acceleration limits (the robot model's by default; one per joint, or one number for every
    joint), at rest at its ends and at the task's pick and place waypoints. See the module
    docstring for the method. toppra's own messages (its numerical retries) go to the ``toppra``
    logger, shown only where the application configures logging; a failure is a
    :class:`RetimeError`."""
    check_pair(traj, task)
    robot = task.robot
    if traj.q.ndim != 2 or traj.q.shape[1] != robot.n or len(traj.q) < 1:
        raise OptionError("traj", traj.q.shape, f"needs configurations of {robot.n} joints")
    vmax = _limit(velocity_limit, robot.velocity_limit, robot.n, "velocity_limit")
    amax = _limit(acceleration_limit, robot.acceleration_limit, robot.n, "acceleration_limit")

    keep = _distinct_rows(traj.q)
    q = traj.q[keep]
    position = np.searchsorted(keep, np.arange(len(traj.q)), side="right") - 1  # row -> kept row
    if len(q) == 1:  # the path does not move: the robot rests where it starts, and no time passes
        stops, t, qd, qdd = [0], np.zeros(1), np.zeros((1, robot.n)), np.zeros((1, robot.n))
    else:
        stops = sorted({int(position[r]) for r in stop_rows(traj, task)} | set(_path_stops(q)))
        t, qd, qdd = _time_law(q, stops, vmax, amax)
    escapes = [(int(position[a]), int(position[b])) for a, b in traj.escapes]
    return dataclasses.replace(
        traj,
        q=q,
        poses=traj.poses[keep],
        t=t,
        segment=traj.segment[keep],
        d=traj.d[keep],
        phi=traj.phi[keep],
        tau=traj.tau[keep],
        beta=traj.beta[keep],
        escapes=escapes,
        qd=qd,
        qdd=qdd,
        options={
            **traj.options,
            "retimed": {
                "velocity_limit": vmax.tolist(),
                "acceleration_limit": amax.tolist(),
                "planned_duration": traj.duration,
                "stops": [int(k) for k in stops],
            },
        },
    )


def _distinct_rows(q: Array) -> NDArray[np.intp]:
    """Rows that move from the last kept one by more than REPEAT_TOL (the first always)."""
    keep = [0]
    for i in range(1, len(q)):
        if np.abs(q[i] - q[keep[-1]]).max() > REPEAT_TOL:
            keep.append(i)
    return np.array(keep, dtype=np.intp)


def _path_stops(q: Array) -> list[int]:
    """Rows where the path itself makes the robot stop: its corners (:func:`_corners`) and both ends
    of every step longer than LONG_STEP (run alone, from rest to rest)."""
    long_steps = np.flatnonzero(np.abs(np.diff(q, axis=0)).max(axis=1) > LONG_STEP)
    return sorted(set(_corners(q)) | {int(k) for k in long_steps} | {int(k) + 1 for k in long_steps})


def _time_law(q: Array, stops: list[int], vmax: Array, amax: Array) -> tuple[Array, Array, Array]:
    """Times, velocities and accelerations of the configurations ``q`` (at least two, no repeats),
    at rest at ``stops`` (which include the first and last row): toppra on each piece between stops,
    slowed down locally until the samples' finite differences keep every limit (module docstring)."""
    pieces = [_piece(q, np.arange(a, b + 1)) for a, b in pairwise(stops) if b > a]
    for piece in pieces:
        piece.solve(vmax, amax)
    n = q.shape[1]
    for _ in range(MAX_PASSES):
        t, qd, qdd = _assemble(pieces, len(q), n)
        v, a = finite_difference_rates(t, q)
        step_speed = (np.abs(v) / vmax).max(axis=1)  # each step's, against both its ends
        speed_excess = np.zeros(len(q))
        np.maximum.at(speed_excess, np.arange(len(v)), step_speed)
        np.maximum.at(speed_excess, np.arange(1, len(v) + 1), step_speed)
        accel_excess = np.r_[0.0, (np.abs(a) / amax).max(axis=1), 0.0]
        if speed_excess.max() <= 1.0 and accel_excess.max() <= 1.0:
            return t, qd, qdd
        for piece in pieces:
            over_speed = speed_excess[piece.rows] > 1.0
            over_accel = _widen(accel_excess[piece.rows] > 1.0)
            if not (over_speed.any() or over_accel.any()):
                continue
            piece.speed_scale[over_speed] *= SLOWDOWN / speed_excess[piece.rows][over_speed]
            factor = SLOWDOWN / np.maximum(accel_excess[piece.rows], 1.0)
            piece.accel_scale[over_accel] *= np.minimum(factor[over_accel], SLOWDOWN)
            piece.solve(vmax, amax)
    raise RetimeError(
        f"the retimed samples still exceed the limits after {MAX_PASSES} local slow-downs "
        f"(velocity {speed_excess.max():.3f}, acceleration {accel_excess.max():.3f} of the limit)"
    )


def _corners(q: Array) -> list[int]:
    """Rows where the path turns by more than CORNER from one step to the next."""
    steps = np.diff(q, axis=0)
    unit = steps / np.linalg.norm(steps, axis=1)[:, None]
    turn = np.vecdot(unit[1:], unit[:-1])
    return [int(i) + 1 for i in np.flatnonzero(turn < np.cos(CORNER))]


def _piece(q: Array, rows: NDArray[np.intp]) -> _Piece:
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(q[rows], axis=0), axis=1))]
    return _Piece(rows, s, toppra.SplineInterpolator(s, q[rows]), np.ones(len(rows)), np.ones(len(rows)))


def _widen(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``mask`` and its neighbours (an acceleration sample depends on the knots either side)."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    return out


def _assemble(pieces: list[_Piece], rows: int, n: int) -> tuple[Array, Array, Array]:
    """Times, velocities and accelerations of every kept row from the pieces' time laws."""
    t, qd, qdd = np.zeros(rows), np.zeros((rows, n)), np.zeros((rows, n))
    start = 0.0
    for piece in pieces:
        local = piece.times()
        t[piece.rows] = start + local
        v, a = piece.rates()
        qd[piece.rows], qdd[piece.rows[:-1]] = v, a[:-1]
        if piece.rows[-1] == rows - 1:
            qdd[-1] = a[-1]
        start += local[-1]
    return t, qd, qdd

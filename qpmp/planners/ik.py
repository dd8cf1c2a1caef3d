"""Inverse kinematics with mink, for the QP step's posture targets.

For each waypoint, mink's differential IK (a ``FrameTask`` on the tool site, qpmp's joint limits
with a margin) is run from several seeds; among the solutions that reach the pose, respect the
limits and keep the safety distance from every obstacle, the one nearest (in joint space) to the
previous waypoint's target is kept, so consecutive targets lie on one IK branch.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable, Sequence

import daqp
import mink
import numpy as np

from qpmp._typing import Array
from qpmp.planners.limits import JointRows, box_rows, box_sides
from qpmp.robot import Robot

_C_INT = np.dtype(ctypes.c_int)  # DAQP's row kinds (numpy's conversion of the ctypes type costs 2 µs a call)


class IkSolver:
    """Pose → joints with mink, within the joint limits less ``margin`` and any further mink
    ``limits`` (collision rows make it a collision-aware IK from a collision-free seed)."""

    def __init__(
        self,
        robot: Robot,
        margin: float = 0.0,
        tol: float = 1e-9,
        max_iter: int = 100,
        limits: Sequence[mink.Limit] = (),
    ) -> None:
        self.robot = robot
        self.margin = margin
        self.tol = tol
        self.max_iter = max_iter
        self.damping = 1e-9  # mink's global Levenberg-Marquardt damping λ
        self._config = mink.Configuration(robot.model)
        self._task = mink.FrameTask("tool", "site", position_cost=1.0, orientation_cost=1.0, lm_damping=1e-6)
        self._joints, self._further = JointRows(robot, margin), list(limits)
        self._box = np.array(box_rows(robot.n))  # the joint rows' G, writable as DAQP takes it (unchanged)

    def solve(self, target: Array, seed: Array) -> Array | None:
        """Joints reaching ``target`` (4×4) from ``seed``, or None if this seed gets stuck."""
        self._task.set_target(mink.SE3.from_matrix(np.asarray(target, dtype=float)))
        self._config.update(q=np.asarray(seed, dtype=float))
        best, since = np.inf, 0
        for _ in range(self.max_iter):
            jacobian, error, mu = self._task.compute_qp_residual(self._config)
            # the weighted error is -e (unit costs and gain), so its norm is the task error's, bit for bit
            err = math.sqrt(error.dot(error))  # (np.linalg.norm's own formula, without its dispatch)
            if err < self.tol:
                return np.array(self._config.q)
            best, since = (err, 0) if err < 0.9 * best else (best, since + 1)
            if since > 10:
                return None
            dq = self._step(jacobian, error, mu)
            if dq is None:  # rows that cannot all hold (a seed in collision)
                return None
            self._config.integrate_inplace(dq, 1.0)
        return None

    def _step(self, jacobian: Array, error: Array, mu: float) -> Array | None:
        r"""One IK step Δq (dt = 1) from the task's weighted residual ``(W, e, μ)``
        (``FrameTask.compute_qp_residual``): mink's problem as ``mink.build_ik`` assembles it,

        .. math:: \min_{Δq} \tfrac12 Δq^T (W^T W + (λ + μ) I) Δq - e^T W Δq
                  \quad \text{s.t.} \quad G Δq \le h \text{ (the limits' rows, stacked)},

        solved by DAQP as ``mink.solve_ik(..., solver="daqp")`` solves it: the same operations on the
        same arrays, so the same bits, without the second residual, qpsolvers' problem checks and
        dispatch, and the limit warning (half an iteration's cost). None where DAQP finds no solution.
        """
        H = jacobian.T @ jacobian
        H.flat[:: H.shape[0] + 1] += self.damping + mu
        c = -(error @ jacobian)
        G, h = self._box, box_sides(*self._joints.position_bounds(self._config.q))
        Gs, hs = [G], [h]
        for rows in (limit.compute_qp_inequalities(self._config, 1.0) for limit in self._further):
            if not rows.inactive:
                assert rows.G is not None and rows.h is not None
                Gs.append(rows.G)
                hs.append(rows.h)
        if len(Gs) > 1:
            G, h = np.vstack(Gs), np.hstack(hs)
        # DAQP's lower bounds on G's rows (none) and its row kinds (all inequalities), fresh each
        # call as qpsolvers passes them: DAQP keeps its working set in ``sense``
        lower, sense = np.full(len(h), -1e30), np.zeros(len(h), dtype=_C_INT)
        x, _, exitflag, _ = daqp.solve(H, c, G, h, lower, sense)
        return np.asarray(x) if exitflag > 0 else None


def posture_targets(
    robot: Robot,
    start: Array,
    waypoints: Sequence[Array],
    clear: Callable[[Array, bool], bool],
    carrying: Sequence[bool],
    margin: float,
    attempts: int = 24,
    rng_seed: int = 0,
) -> list[Array | None]:
    """One IK target per waypoint (None where no valid solution was found).

    Candidates per waypoint come from IK seeded with the previous waypoint's candidates and random
    joints; a candidate must respect the limits less ``margin`` and be ``clear(q, carrying)`` (far
    enough from the obstacles and the robot's own body).
    Among all chains of candidates, the one with the least total motion time from ``start`` (sum
    over segments of max_i |Δθ_i| / v_max,i) is chosen, by dynamic programming.
    """
    ik = IkSolver(robot, margin)
    rng = np.random.default_rng(rng_seed)
    lower, upper = robot.lower + margin, robot.upper - margin
    vmax = np.asarray(robot.velocity_limit)
    layers: list[list[Array]] = []
    previous: list[Array] = [np.asarray(start, dtype=float)]
    for W, carry in zip(waypoints, carrying, strict=True):
        seeds = [*previous[:8], *(rng.uniform(lower, upper) for _ in range(attempts))]
        found: list[Array] = []
        for seed in seeds:
            q = ik.solve(W, seed)
            if q is None or not robot.within_limits(q, tol=-margin + 1e-9):
                continue
            if any(np.abs(q - other).max() < 1e-3 for other in found):
                continue
            if not clear(q, carry):
                continue
            found.append(q)
        layers.append(found)
        if found:
            previous = found
    return _cheapest_chain(np.asarray(start, dtype=float), layers, vmax)


def _cheapest_chain(start: Array, layers: list[list[Array]], vmax: Array) -> list[Array | None]:
    """Least-time chain through the candidate layers (empty layers are skipped and give None)."""
    cost = [0.0]
    nodes = [start]
    back: list[list[int]] = []
    kept: list[list[Array]] = []
    for layer in layers:
        if not layer:
            back.append([])
            kept.append([])
            continue
        step = np.array([[np.max(np.abs(q - p) / vmax) for p in nodes] for q in layer])
        total = step + np.asarray(cost)[None, :]
        back.append([int(i) for i in np.argmin(total, axis=1)])
        cost = list(total.min(axis=1))
        nodes = layer
        kept.append(layer)
    out: list[Array | None] = [None] * len(layers)
    index = int(np.argmin(cost)) if kept and any(kept) else 0
    for k in range(len(layers) - 1, -1, -1):
        if not kept[k]:
            continue
        out[k] = kept[k][index]
        index = back[k][index]
    return out

r"""Step rule 2: a quadratic program with joint limits and whole-arm collision rows.

The joint step :math:`\Delta\theta` solves

.. math::

    \min_{\Delta\theta}\; \lVert W E (J_s\Delta\theta - \Delta\xi)\rVert^2 + \lambda\lVert\Delta\theta\rVert^2
        + \mu\,\lVert \Delta\theta - \Delta\theta_p\rVert^2

subject to the rows of :mod:`qpmp.planners.limits` (joint position with a margin, joint velocity,
FCL collision rows for every moving geom and the carried product). Here
:math:`\Delta\xi = \beta J_2 \Delta\gamma` is exactly the spatial displacement the report's update
asks for, :math:`E = [[I, -\hat p], [0, I]]` turns spatial twists into tool-point velocity and
angular velocity (so ``W = diag(w_pos, w_rot)`` weighs metres against radians at the tool), and
the optional posture term pulls towards a within-limits, collision-free IK solution
:math:`\theta^*` of the current waypoint at the rate :math:`\tau`:
:math:`\Delta\theta_p = \tau(\theta^* - \theta)` (:mod:`qpmp.planners.ik`). Its weight
:math:`\mu` is small against the task's, so while the task can be met it moves the arm mostly in
the task's null space; it is deliberately not projected onto that null space: Baxter's 6-D task
leaves a 1-D null space, too little to carry the elbow off its limit onto the IK branch that
reaches the pick pose (with the projection the plan stalls 0.31 m short, ``left_e1`` pinned).
With no row active, no posture and :math:`\lambda \to 0` the step is the B-matrix step.

``E J_s`` is MuJoCo's site Jacobian of the tool, and the objective is kept as its normal equations
(MuJoCo's Cholesky). Their unconstrained minimiser is the step whenever it satisfies every row;
otherwise one OSQP workspace per plan (fixed sparsity: every row present, inactive collision rows with
infinite bounds) is updated in place and warm-started, never rebuilt. Every returned step is checked
against every row to ``residual_tol``; a failed or inaccurate solve ends the plan INFEASIBLE,
naming what binds. Other solvers run through qpsolvers for comparison (``solver="daqp"``, …).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import osqp
import qpsolvers
import scipy.sparse as sp
from numpy.typing import NDArray

from qpmp import dualquat as dq
from qpmp.errors import OptionError
from qpmp.planners.limits import CollisionRows, CollisionSettings, JointRows
from qpmp.planners.loop import Status, StepFailed, StepRequest
from qpmp.robot import Robot
from qpmp.scene import Box, Product

Array = NDArray[np.float64]

PERSISTENT = "osqp"
SPARSE_SOLVERS = ("clarabel", "osqp")
GUARD_TOL = 1e-4  # m: how far below d_s a pair may end a step (see QpStep._guard)
GUARD_CREEP = 1e-6  # m: how far a pair in the band below d_s - GUARD_TOL may creep per step
GUARD_HALVINGS = 6
CHOLESKY_MIN_DIAGONAL = 1e-8  # λ + μ from which the normal equations are solved directly


@dataclass(frozen=True)
class QpOptions:
    """Options of the QP step rule (defaults in docs/method.md)."""

    w_pos: float = 1.0  # weight of tool-position error (per metre)
    w_rot: float = 3.0  # weight of orientation error (per radian)
    damping: float = 1e-4  # λ
    limit_margin: float = 0.02  # rad: joints stay this far inside their position limits
    d_safe: float = 0.02  # m
    d_influence: float = 0.10  # m
    gain: float = 0.3  # ξ
    posture: str = "auto"  # "ik" (weighted pull to IK targets), "none", or "auto" (ik when n > 6)
    posture_weight: float = 0.1  # μ, against task weights of 1
    solver: str = (
        PERSISTENT  # "osqp" (persistent workspace), or a qpsolvers name ("qpsolvers:osqp", "daqp", ...)
    )
    residual_tol: float = 1e-6  # every row must hold to this after each solve
    fast_path: bool = True  # skip the solver when the unconstrained minimiser satisfies every row
    fallback: str | None = "daqp"  # tried once when the persistent OSQP solve fails; None: no retry
    eps: float = 1e-9  # OSQP's absolute and relative tolerances

    def __post_init__(self) -> None:
        for name in ("w_pos", "w_rot", "eps", "residual_tol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise OptionError(name, value, "must be a positive number")
        for name in ("damping", "posture_weight", "limit_margin"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise OptionError(name, value, "must be >= 0")
        if self.posture not in ("auto", "ik", "none"):
            raise OptionError("posture", self.posture, 'must be "auto", "ik" or "none"')
        if self.solver != PERSISTENT and self.backend not in qpsolvers.available_solvers:
            raise OptionError(
                "solver",
                self.solver,
                f"not available; choose from {[PERSISTENT, 'qpsolvers:osqp', *qpsolvers.available_solvers]}",
            )
        if self.fallback is not None and self.fallback not in qpsolvers.available_solvers:
            raise OptionError(
                "fallback", self.fallback, f"not available; choose from {qpsolvers.available_solvers}"
            )
        CollisionSettings(self.d_safe, self.d_influence, self.gain)

    @property
    def backend(self) -> str:
        """The qpsolvers solver name (``"qpsolvers:osqp"`` -> ``"osqp"``)."""
        return self.solver.removeprefix("qpsolvers:")

    @property
    def collision(self) -> CollisionSettings:
        """The collision-row settings."""
        return CollisionSettings(self.d_safe, self.d_influence, self.gain)


class QpStep:
    """The QP step rule; one instance per plan (it owns the OSQP workspace)."""

    def __init__(
        self,
        robot: Robot,
        obstacles: Sequence[Box],
        options: QpOptions | None = None,
        product: Product | None = None,
        posture: Sequence[Array | None] | None = None,
    ) -> None:
        self.robot = robot
        self.options = opts = options or QpOptions()
        self.product = product
        self.joints = JointRows(robot, opts.limit_margin)
        self.collisions = CollisionRows(robot, obstacles, opts.collision, product)
        self.posture = list(posture) if posture is not None else None
        n, r = robot.n, self.collisions.n_rows
        self._w = np.array([opts.w_pos] * 3 + [opts.w_rot] * 3)
        # Task rows W E J_s = W [J_p; J_r] (E turns the spatial twist into the tool point's velocity
        # and the angular velocity, which is MuJoCo's site Jacobian), then the normal equations
        # H Δθ = g with H = (W E J_s)ᵀ(W E J_s) + (λ + μ) I and g = (W E J_s)ᵀ W E Δξ + μ Δθ_p.
        self._task = np.zeros((6, n))
        self._rhs = np.zeros(6)
        self._H = np.zeros((n, n))
        self._factor = np.zeros((n, n))
        self._g = np.zeros(n)
        self._x = np.zeros(n)
        self._jac = (self._task[:3], self._task[3:])  # MuJoCo writes the site Jacobian here
        self._w_col = self._w[:, None]
        self._beta: tuple[float, Array] = (1.0, self._w)
        self._diagonal = opts.damping * np.eye(n)
        self._diagonal_posture = (opts.damping + opts.posture_weight) * np.eye(n)
        self._pull: Array | None = None  # the posture pull Δθ_p of the current step
        self._A = np.vstack([np.eye(n), np.zeros((r, n))])
        self._joint_rows = np.arange(n)
        self._lower = np.concatenate([np.zeros(n), np.full(r, -np.inf)])
        self._upper = np.full(n + r, np.inf)
        self._collision_block = (self._A[n:], self._lower[n:])  # views: the collision rows' part
        triu = np.triu_indices(n)
        # CSC orders entries column by column: the upper triangle of P, all of A.
        order = np.lexsort((triu[0], triu[1]))
        self._P_rows, self._P_cols = triu[0][order], triu[1][order]
        self._solver: osqp.OSQP | None = None
        self._polishing = True
        self._last: tuple[Array, Array, Array, NDArray[np.intp]] | None = None
        self.row_names = [f"joint {name}" for name in robot.joint_names] + [
            f"pair {name}" for name in self.collisions.names
        ]

    @property
    def binding(self) -> str:
        """The rows at their bounds after the last step, named (for stall messages)."""
        return self._describe(*self._last) if self._last is not None else ""

    # ----------------------------------------------------------------- QP data

    def _objective(self, request: StepRequest) -> tuple[Array, Array]:
        """The objective ``½ Δθᵀ H Δθ - gᵀ Δθ`` (task, damping and posture terms) as ``(H, g)``."""
        opts = self.options
        robot = self.robot
        robot.tool_jacobian(request.q, out=self._jac)
        # E Δξ = [v_s - p x ω_s; ω_s]: the tool point's displacement and the rotation
        tool = robot.data.site_xpos[robot.tool_site]
        xi = dq.twist_from_gamma_rate(request.gamma, request.delta_gamma, point=tool)
        self._task *= self._w_col
        np.multiply(xi, self._w_beta(request.beta), out=self._rhs)
        mujoco.mju_mulMatTMat(self._H, self._task, self._task)  # numpy's matmul costs 3x on 6×7
        mujoco.mju_mulMatTVec(self._g, self._task, self._rhs)
        target = self.posture[request.segment] if self.posture else None
        self._pull = None
        if target is not None and opts.posture_weight > 0.0:
            self._pull = request.tau * (target - request.q)
            self._g += opts.posture_weight * self._pull
            self._H += self._diagonal_posture
        else:
            self._H += self._diagonal
        return self._H, self._g

    def _w_beta(self, beta: float) -> Array:
        """``β W`` (cached for the last β)."""
        if self._beta[0] != beta:
            self._beta = (beta, beta * self._w)
        return self._beta[1]

    def _minimiser(self, H: Array, g: Array) -> Array:
        """Unconstrained minimiser ``H⁻¹ g``: MuJoCo's Cholesky of ``H``, or with ``λ + μ`` below
        ``CHOLESKY_MIN_DIAGONAL`` (nearly the report's undamped step) least squares on the stacked
        residual ``[W E J_s; √λ I; √μ I] Δθ ≈ [W E Δξ; 0; √μ Δθ_p]``, which stays well conditioned."""
        opts = self.options
        weight = opts.posture_weight if self._pull is not None else 0.0
        if opts.damping + weight >= CHOLESKY_MIN_DIAGONAL:
            self._factor[:] = H
            mujoco.mju_cholFactor(self._factor, 0.0)
            mujoco.mju_cholSolve(self._x, self._factor, g)
            return self._x.copy()
        eye = np.eye(self.robot.n)
        M = np.vstack([self._task, np.sqrt(opts.damping) * eye, np.sqrt(weight) * eye])
        pull = self._pull if self._pull is not None else np.zeros(self.robot.n)
        b = np.concatenate([self._rhs, np.zeros(self.robot.n), np.sqrt(weight) * pull])
        return np.asarray(np.linalg.lstsq(M, b, rcond=None)[0], dtype=float)

    def _carrying(self, request: StepRequest) -> bool:
        return bool(self.product is not None and self.product.carried(request.segment))

    def _constraints(self, request: StepRequest) -> tuple[Array, Array]:
        n = self.robot.n
        self._lower[:n], self._upper[:n] = self.joints.bounds(request.q, request.dt)
        self.collisions.rows(request.q, self._carrying(request), out=self._collision_block)
        return self._lower, self._upper

    # ------------------------------------------------------------------- solve

    def step(self, request: StepRequest) -> Array:
        H, g = self._objective(request)
        lower, upper = self._constraints(request)
        n, A = self.robot.n, self._A
        # Rows that can bind: the joints' and the active collision rows (the rest are -inf).
        active = self.collisions.active
        if active.size:
            rows = np.concatenate([self._joint_rows, n + active])
            A_rows: Array | None = A[rows]
            lower_rows, upper_rows = lower[rows], upper[rows]
        else:
            rows, A_rows = self._joint_rows, None
            lower_rows, upper_rows = lower[:n].copy(), upper[:n].copy()
        # The unconstrained minimiser is the QP's solution whenever it satisfies every row; only
        # otherwise is the QP solver called.
        x = self._minimiser(H, g)
        Ax = x if A_rows is None else A_rows @ x
        violation = np.maximum(lower_rows - Ax, Ax - upper_rows)
        binds = bool(violation.max() > 1e-3 * self.options.residual_tol)
        if binds or not self.options.fast_path:
            x = self._solve(H, -g, A, lower, upper, binds)
            Ax = x if A_rows is None else A_rows @ x
            violation = np.maximum(lower_rows - Ax, Ax - upper_rows)
            worst = int(np.argmax(violation))
            if violation[worst] > self.options.residual_tol:
                raise StepFailed(
                    Status.INFEASIBLE,
                    f"the QP step violates {self.row_names[rows[worst]]} by {violation[worst]:.2e} "
                    f"(binding: {self._describe(Ax, lower_rows, upper_rows, rows) or 'none'})",
                )
        self._last = (Ax, lower_rows, upper_rows, rows)
        return self._guard(request, x)

    def _guard(self, request: StepRequest, x: Array) -> Array:
        """Halve the step while a pair would end below its floor.

        The rows are first-order; on curved paths the true distance after a long step can fall a
        little short of the linear prediction. Checking the next configuration with FCL (cached for
        the next step's rows) and shortening the step keeps the safety distance to 0.1–0.2 mm.
        A pair at d >= d_s - GUARD_TOL may not go below that; a pair in the band down to
        d_s - 2 GUARD_TOL (sliding along an obstacle at the safety distance) may creep by 1 µm a
        step but not leave the band; a pair below the band (a start closer than d_s) may not get
        closer. Shortening keeps every joint row and every row of a pair at d >= d_s satisfied.
        """
        carrying = self._carrying(request)
        before = self.collisions.distances(request.q, carrying).distance
        top, bottom = self.options.d_safe - GUARD_TOL, self.options.d_safe - 2 * GUARD_TOL
        floor: Array | float = top
        if before.size and before.min() < top:  # only then does the floor differ between pairs
            floor = np.where(
                before >= top,
                top,
                np.where(before >= bottom, np.maximum(before - GUARD_CREEP, bottom), before - GUARD_CREEP),
            )
        for _ in range(GUARD_HALVINGS):
            after = self.collisions.distances(request.q + x, carrying).distance
            if not (after < floor).any():
                return x
            x = 0.5 * x
        k = int(np.argmax(floor - after))
        raise StepFailed(
            Status.INFEASIBLE,
            f"pair {self.collisions.pair_names[k]} would close to {after[k]:.4f} m even after "
            f"{GUARD_HALVINGS} halvings of the step",
        )

    def _solve(self, P: Array, c: Array, A: Array, lower: Array, upper: Array, binds: bool) -> Array:
        """The configured solver; when the persistent OSQP workspace fails (ADMM can stall on many
        nearly parallel rows), the ``fallback`` solver (active-set daqp by default) gets one try."""
        if self.options.solver != PERSISTENT:
            return self._solve_qpsolvers(P, c, A, lower, upper, self.options.backend)
        try:
            return self._solve_osqp(P, c, A, lower, upper, polish=binds)
        except StepFailed as failure:
            if self.options.fallback is None:
                raise
            try:
                return self._solve_qpsolvers(P, c, A, lower, upper, self.options.fallback)
            except StepFailed as second:
                raise StepFailed(Status.INFEASIBLE, f"{failure}; then {second}") from failure

    def _solve_osqp(self, P: Array, c: Array, A: Array, lower: Array, upper: Array, polish: bool) -> Array:
        """One solve in the persistent workspace (polishing only when some row binds: OSQP
        prints a line when asked to polish a solution with no active row)."""
        Px = P[self._P_rows, self._P_cols]
        Ax = A.ravel(order="F")
        if self._solver is None:
            n = A.shape[1]
            P_csc = sp.csc_matrix((Px, (self._P_rows, self._P_cols)), shape=(n, n))
            A_csc = sp.csc_matrix(np.ones_like(A))
            A_csc.data[:] = Ax
            self._solver = osqp.OSQP()
            self._solver.setup(
                P=P_csc,
                q=c,
                A=A_csc,
                l=lower,
                u=upper,
                verbose=False,
                polishing=polish,
                eps_abs=self.options.eps,
                eps_rel=self.options.eps,
                max_iter=20000,
                warm_starting=True,
            )
            self._polishing = polish
        else:
            self._solver.update(q=c, l=lower, u=upper, Px=Px, Ax=Ax)
            if polish != self._polishing:
                self._solver.update_settings(polishing=polish)
                self._polishing = polish
        result = self._solver.solve(raise_error=False)
        if result.info.status_val not in (
            osqp.SolverStatus.OSQP_SOLVED,
            osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
        ):
            still = self._describe(np.zeros(len(lower)), lower, upper, tol=0.0)
            raise StepFailed(
                Status.INFEASIBLE, f"OSQP: {result.info.status} (rows that forbid standing still: {still})"
            )
        return np.asarray(result.x, dtype=float)

    def _solve_qpsolvers(
        self, P: Array, c: Array, A: Array, lower: Array, upper: Array, solver: str
    ) -> Array:
        n, eps = self.robot.n, self.options.eps
        rows = np.isfinite(lower[n:])
        G: Array | sp.csc_matrix | None = -A[n:][rows] if rows.any() else None
        h = -lower[n:][rows] if rows.any() else None
        P_arg: Array | sp.csc_matrix = P
        if solver in SPARSE_SOLVERS:
            P_arg = sp.csc_matrix(P)
            G = sp.csc_matrix(G) if G is not None else None
        x = qpsolvers.solve_qp(
            P_arg, c, G=G, h=h, lb=lower[:n], ub=upper[:n], solver=solver, **_tolerances(solver, eps)
        )
        if x is None:
            raise StepFailed(Status.INFEASIBLE, f"{solver}: no solution")
        return np.asarray(x, dtype=float)

    def _describe(
        self, Ax: Array, lower: Array, upper: Array, rows: NDArray[np.intp] | None = None, tol: float = 1e-7
    ) -> str:
        """Rows at their bounds, named (``rows``: the row numbers of the given entries, default all)."""
        index = np.arange(len(Ax)) if rows is None else rows
        at_lower = np.isfinite(lower) & (Ax - lower <= tol)
        at_upper = np.isfinite(upper) & (upper - Ax <= tol)
        names = []
        for i in np.flatnonzero(at_lower | at_upper):
            k = int(index[i])
            if k < self.robot.n:
                names.append(f"{self.row_names[k]} {'lower' if at_lower[i] else 'upper'} bound")
            else:
                names.append(self.row_names[k])
        return ", ".join(names)


def _tolerances(solver: str, eps: float) -> dict[str, Any]:
    """Solver-specific keyword arguments for qpsolvers that ask for ``eps`` accuracy."""
    if solver == "proxqp":
        return {"eps_abs": eps, "eps_rel": 0.0}
    if solver == "osqp":
        return {"eps_abs": eps, "eps_rel": eps}  # no polishing: OSQP prints when nothing is active
    if solver == "clarabel":
        return {"tol_feas": eps, "tol_gap_abs": eps, "tol_gap_rel": eps}
    return {}

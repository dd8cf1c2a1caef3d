r"""Step rule 2: a quadratic program with joint limits and whole-arm collision rows.

The joint step :math:`\Delta\theta` solves

.. math::

    \min_{\Delta\theta}\; \lVert W E (J_s\Delta\theta - \Delta\xi)\rVert^2 + \lambda\lVert\Delta\theta\rVert^2
        + \mu\,\lVert \Delta\theta - \Delta\theta_p\rVert^2

subject to the rows of its constraint blocks (:mod:`qpmp.planners.blocks`): by default those of
:mod:`qpmp.planners.limits` (joint position with a margin, joint velocity, FCL collision rows for
every moving geom and the carried product), and any the user adds. Here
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
(MuJoCo's Cholesky). Their unconstrained minimiser is the step whenever it satisfies every row
(decided without computing the rows where a block can tell from cheaper facts,
:meth:`qpmp.planners.blocks.RowBlock.holds`: far collision pairs). Otherwise the QP is screened:
the collision blocks write only the rows of the pairs their bounds cannot show kept, and add any
that the solution might break (:meth:`qpmp.planners.blocks.RowBlock.fill_screened`, ``widen``);
a QP with a subset of the rows whose minimiser keeps every row has the full QP's minimiser. A
solver back-end (:mod:`qpmp.planners.backends`) solves it: by default one OSQP workspace per plan,
holding only the rows with a finite side (an inactive row has infinite bounds), updated in place
and warm-started, set up anew only when those rows outgrow its slots, with daqp as its fallback
(also for an OSQP solution that stopped at ``max_iter`` farther than ``residual_tol`` from
feasible). Every returned step is checked against the QP's rows to ``residual_tol`` (the rows
left out hold by their bounds); a failed or inaccurate solve ends the plan INFEASIBLE, naming what
binds. Then every block's ``accept`` sees the step (the collision block's FCL guard may shorten
it). Other solvers run through qpsolvers for comparison (``solver="daqp"``, …).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import mujoco
import numpy as np
import qpsolvers
from numpy.typing import NDArray

from qpmp import dualquat as dq
from qpmp._options import check_kinds, is_count, option
from qpmp._typing import Array
from qpmp.errors import OptionError
from qpmp.planners.backends import Fallback, OsqpWorkspace, QpBackend, QpsolversBackend, SolverError
from qpmp.planners.blocks import BlockStack, RowBlock, check_blocks
from qpmp.planners.escape import MIN_RESOLUTION, PLANNERS, EscapeSettings, OmplEscape
from qpmp.planners.limits import (
    CollisionBlock,
    CollisionSettings,
    JointPositionBlock,
    JointVelocityBlock,
    SelfCollisionBlock,
)
from qpmp.planners.loop import Status, StepFailed, StepRequest
from qpmp.robot import Robot
from qpmp.scene import Box, Product
from qpmp.self_collision import SelfCollisionChecker

PERSISTENT = "osqp"
SCREEN_ROUNDS = 4  # widenings of a screened fill before the QP step fills every row
MAX_TASK_WEIGHT = 1e12  # w_pos, w_rot: their squares in H stay far from what OSQP can factor
# λ + μ, per unit of the larger squared task weight, from which the normal equations are solved
# directly: H's condition number is then at most 1 + 1e8 ‖E J_s‖² (scale-free, as the minimiser is)
CHOLESKY_MIN_DIAGONAL = 1e-8


@dataclass(frozen=True)
class QpOptions:
    """Options of the QP step rule (defaults and reasons in docs/method.md)."""

    w_pos: float = option(1.0, "weight of the tool-position error (per metre; at most 1e12)")
    w_rot: float = option(3.0, "weight of the orientation error (per radian; at most 1e12)")
    damping: float = option(1e-4, "λ: weight of |Δθ|² in the objective (added to the normal equations)")
    limit_margin: float = option(0.02, "rad: joints stay this far inside their position limits")
    d_safe: float = option(0.02, "m: safety distance of the obstacle rows (robot and product to the scene)")
    d_safe_self: float = option(0.01, "m: safety distance of the own-body and self rows")
    d_influence: float = option(0.10, "m: pairs closer than this get collision rows")
    gain: float = option(0.3, "ξ: a pair may close this fraction of its distance beyond d_safe per step")
    posture: str = option(
        "auto",
        '"ik": pull towards IK solutions of the waypoints; "none"; "auto": "ik" when n > 6 (redundant arms)',
    )
    posture_weight: float = option(0.1, "μ: weight of the posture pull, against task weights of 1")
    solver: str = option(
        PERSISTENT, '"osqp" (one persistent workspace) or a qpsolvers name ("qpsolvers:osqp", "daqp", ...)'
    )
    residual_tol: float = option(1e-6, "every row must hold to this after each solve")
    fast_path: bool = option(True, "take the unconstrained minimiser when it satisfies every row")
    fallback: str | None = option(
        "daqp", "qpsolvers solver tried once when the OSQP workspace fails; None: none"
    )
    eps: float = option(1e-9, "OSQP's absolute and relative tolerances")
    self_collision: bool = option(
        True, "rows for the arm against its own body and itself (the model's allowed-collision list)"
    )
    escape: str = option(
        "ompl", '"ompl": a global OMPL escape where the local QP stalls or fails; "none": the local QP only'
    )
    escape_planner: str = option("RRTConnect", f"OMPL planner of the escape: one of {', '.join(PLANNERS)}")
    escape_fallback: str | None = option(
        "LBKPIECE1", "OMPL planner tried as long again when the first finds no path; None: none"
    )
    escape_checks: int = option(
        20_000, "state tests one escape's search may make (per planner): work, the same on every machine"
    )
    escape_time: float = option(30.0, "s: wall-clock cap of one escape's search (per planner)")
    escape_seed: int = option(0, "seed of OMPL's RNG and of the IK seeds (plans stay bitwise repeatable)")
    escape_resolution: float = option(
        0.02, "rad (at least 1e-4): the escape checks motions at this joint-space resolution"
    )
    carry_tilt: float = option(
        float(np.radians(10.0)), "rad: an escape may tilt the carried product this much beyond its ends"
    )
    ik_seeds: int = option(48, "random IK seeds per waypoint for the escape's goal set")
    max_escapes: int = option(2, "escapes per segment before the segment ends STALLED / STEP_BUDGET")
    constraints: Sequence[RowBlock] = option((), "extra constraint blocks (qpmp.RowBlock instances)")

    def __post_init__(self) -> None:
        check_kinds(self)
        for name in ("w_pos", "w_rot", "eps", "residual_tol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise OptionError(name, value, "must be a positive number")
        for name in ("w_pos", "w_rot"):
            value = getattr(self, name)
            if value > MAX_TASK_WEIGHT:
                raise OptionError(
                    name,
                    value,
                    f"must be at most {MAX_TASK_WEIGHT:g}: only the weights' ratios matter (to each "
                    "other, their squares to damping and posture_weight), and the QP's Hessian holds "
                    "their squares",
                )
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
        if isinstance(self.constraints, RowBlock) or not isinstance(self.constraints, (list, tuple)):
            raise OptionError("constraints", self.constraints, "expected a list of qpmp.RowBlock")
        object.__setattr__(self, "constraints", tuple(check_blocks(self.constraints)))
        if self.escape not in ("ompl", "none"):
            raise OptionError("escape", self.escape, 'must be "ompl" or "none"')
        if self.escape_planner not in PLANNERS:
            raise OptionError("escape_planner", self.escape_planner, f"choose one of {list(PLANNERS)}")
        if self.escape_fallback is not None and self.escape_fallback not in PLANNERS:
            raise OptionError(
                "escape_fallback", self.escape_fallback, f"choose one of {list(PLANNERS)} or None"
            )
        for name in ("escape_time", "escape_resolution"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0.0):
                raise OptionError(name, value, "must be a positive number")
        if self.escape_resolution < MIN_RESOLUTION:
            raise OptionError(
                "escape_resolution",
                self.escape_resolution,
                f"must be at least {MIN_RESOLUTION:g} rad (finer, one motion check costs several "
                "search budgets of state tests)",
            )
        if not (np.isfinite(self.carry_tilt) and 0.0 <= self.carry_tilt <= np.pi):
            raise OptionError("carry_tilt", self.carry_tilt, "must be an angle in [0, π] (radians)")
        for name, least in (("escape_checks", 1), ("escape_seed", 0), ("ik_seeds", 0), ("max_escapes", 0)):
            value = getattr(self, name)
            if not is_count(value, least):
                raise OptionError(
                    name, value, "must be a positive integer" if least else "must be a non-negative integer"
                )
        CollisionSettings(self.d_safe, self.d_influence, self.gain)
        if not (np.isfinite(self.d_safe_self) and 0.0 <= self.d_safe_self < self.d_influence):
            raise OptionError(  # (as CollisionSettings checks d_safe, under this option's name)
                "d_safe_self", self.d_safe_self, f"must be >= 0 and below d_influence = {self.d_influence}"
            )

    @property
    def backend(self) -> str:
        """The qpsolvers solver name (``"qpsolvers:osqp"`` -> ``"osqp"``)."""
        return self.solver.removeprefix("qpsolvers:")

    @property
    def collision(self) -> CollisionSettings:
        """The collision-row settings."""
        return CollisionSettings(self.d_safe, self.d_influence, self.gain)

    @property
    def self_collision_settings(self) -> CollisionSettings:
        """The own-body and self rows' settings (``d_safe_self``)."""
        return CollisionSettings(self.d_safe_self, self.d_influence, self.gain)

    def wants_posture(self, robot: Robot) -> bool:
        """Whether this rule pulls towards IK posture targets on ``robot``."""
        return self.posture == "ik" or (self.posture == "auto" and robot.n > 6)

    def record(self) -> dict[str, Any]:
        """The options as JSON-able values (constraint blocks by their labels)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["constraints"] = [block.label for block in self.constraints]
        return out

    def escape_settings(
        self, near_distance: float, tol_d: float = 0.01, tol_phi: float = 0.01
    ) -> EscapeSettings:
        """The escape's settings (``near_distance``: where it hands over to the QP; the loop's
        waypoint tolerances)."""
        return EscapeSettings(
            tol_d=tol_d,
            tol_phi=tol_phi,
            planner=self.escape_planner,
            fallback=self.escape_fallback,
            time_limit=float(self.escape_time),
            max_checks=int(self.escape_checks),
            seed=int(self.escape_seed),
            resolution=float(self.escape_resolution),
            carry_tilt=float(self.carry_tilt),
            ik_seeds=int(self.ik_seeds),
            limit_margin=self.limit_margin,
            near_distance=near_distance,
            max_escapes=int(self.max_escapes),
        )

    def make_backend(self, bound_rows: int | None = None) -> QpBackend:
        """The solver back-end these options ask for (``bound_rows``: see :class:`QpsolversBackend`)."""
        if self.solver != PERSISTENT:
            return QpsolversBackend(self.backend, self.eps, bound_rows)
        workspace = OsqpWorkspace(self.eps, inaccurate_tol=self.residual_tol)
        if self.fallback is None:
            return workspace
        return Fallback(workspace, QpsolversBackend(self.fallback, self.eps, bound_rows))


def default_blocks(
    robot: Robot,
    obstacles: Sequence[Box],
    options: QpOptions,
    product: Product | None = None,
    own_checker: SelfCollisionChecker | None = None,
) -> list[RowBlock]:
    """Joint position (with the margin), joint velocity, FCL obstacle and (unless switched off)
    own-body and self collision blocks, then the user's; ``own_checker`` (for ``robot`` and
    ``product``) is one the caller has built already."""
    return [
        JointPositionBlock(robot, options.limit_margin),
        JointVelocityBlock(robot),
        CollisionBlock(robot, obstacles, options.collision, product),
        *(
            [SelfCollisionBlock(robot, options.self_collision_settings, product, checker=own_checker)]
            if options.self_collision
            else []
        ),
        *options.constraints,
    ]


class TaskObjective:
    r"""The objective :math:`\tfrac12\Delta\theta^\top H\Delta\theta - g^\top\Delta\theta` of the step.

    Task rows :math:`W E J_s = W [J_p; J_r]` (:math:`E` turns the spatial twist into the tool
    point's velocity and the angular velocity, which is MuJoCo's site Jacobian), then the normal
    equations :math:`H = (W E J_s)^\top(W E J_s) + (\lambda + \mu) I`,
    :math:`g = (W E J_s)^\top W E\Delta\xi + \mu\Delta\theta_p` (μ only with a posture target).
    """

    def __init__(
        self, robot: Robot, options: QpOptions, posture: Sequence[Array | None] | None = None
    ) -> None:
        n = robot.n
        self.robot = robot
        self.options = options
        self.posture = list(posture) if posture is not None else None
        self._w = np.array([options.w_pos] * 3 + [options.w_rot] * 3)
        self._task = np.zeros((6, n))
        self._rhs = np.zeros(6)
        self.H = np.zeros((n, n))
        self.g = np.zeros(n)
        self._factor = np.zeros((n, n))
        self._x = np.zeros(n)
        self._jac = (self._task[:3], self._task[3:])  # MuJoCo writes the site Jacobian here
        self._w_col = self._w[:, None]
        self._beta: tuple[float, Array] = (1.0, self._w)
        self._diagonal = options.damping * np.eye(n)
        self._cholesky_from = CHOLESKY_MIN_DIAGONAL * max(options.w_pos, options.w_rot) ** 2
        self._diagonal_posture = (options.damping + options.posture_weight) * np.eye(n)
        self._pull: Array | None = None  # the posture pull Δθ_p of the current step

    def build(self, request: StepRequest) -> tuple[Array, Array]:
        """``(H, g)`` at ``request`` (buffers that the next call overwrites)."""
        opts, robot = self.options, self.robot
        robot.tool_jacobian(request.q, out=self._jac)
        # E Δξ = [v_s - p x ω_s; ω_s]: the tool point's displacement and the rotation
        tool = robot.data.site_xpos[robot.tool_site]
        xi = dq.twist_from_gamma_rate(request.gamma, request.delta_gamma, point=tool)
        self._task *= self._w_col
        np.multiply(xi, self._w_beta(request.beta), out=self._rhs)
        mujoco.mju_mulMatTMat(self.H, self._task, self._task)  # numpy's matmul costs 3x on 6×7
        mujoco.mju_mulMatTVec(self.g, self._task, self._rhs)
        target = self.posture[request.segment] if self.posture else None
        last_pull, self._pull = self._pull, None
        if target is not None and opts.posture_weight > 0.0:
            self._pull = request.tau * (target - request.q)
            if request.blend < 1.0 and last_pull is not None:  # a via pass: continue the last pull
                self._pull = request.blend * self._pull + (1.0 - request.blend) * last_pull
            self.g += opts.posture_weight * self._pull
            self.H += self._diagonal_posture
        else:
            self.H += self._diagonal
        return self.H, self.g

    def _w_beta(self, beta: float) -> Array:
        """``β W`` (cached for the last β)."""
        if self._beta[0] != beta:
            self._beta = (beta, beta * self._w)
        return self._beta[1]

    def minimiser(self) -> Array:
        """Unconstrained minimiser ``H⁻¹ g`` of the last :meth:`build`: MuJoCo's Cholesky of ``H``, or
        with ``λ + μ`` below ``CHOLESKY_MIN_DIAGONAL · max(w_pos, w_rot)²`` (nearly the report's
        undamped step, or task weights far apart: ``H`` squares their ratio) least squares on the
        stacked residual ``[W E J_s; √λ I; √μ I] Δθ ≈ [W E Δξ; 0; √μ Δθ_p]``, which stays well
        conditioned."""
        opts = self.options
        weight = opts.posture_weight if self._pull is not None else 0.0
        if opts.damping + weight >= self._cholesky_from:
            self._factor[:] = self.H
            mujoco.mju_cholFactor(self._factor, 0.0)
            mujoco.mju_cholSolve(self._x, self._factor, self.g)
            return self._x.copy()
        n = self.robot.n
        eye = np.eye(n)
        M = np.vstack([self._task, np.sqrt(opts.damping) * eye, np.sqrt(weight) * eye])
        pull = self._pull if self._pull is not None else np.zeros(n)
        b = np.concatenate([self._rhs, np.zeros(n), np.sqrt(weight) * pull])
        return np.asarray(np.linalg.lstsq(M, b, rcond=None)[0], dtype=float)


class QpStep:
    """The QP step rule; one instance per plan (it owns the solver workspace).

    ``step`` reads: objective, blocks, closed form or back-end, verify every row, accept.
    """

    def __init__(
        self,
        robot: Robot,
        blocks: Sequence[RowBlock],
        options: QpOptions | None = None,
        posture: Sequence[Array | None] | None = None,
        backend: QpBackend | None = None,
    ) -> None:
        self.robot = robot
        self.options = opts = options or QpOptions()
        self.objective = TaskObjective(robot, opts, posture)
        self.stack = BlockStack(check_blocks(blocks, "blocks"), robot.n)
        self.backend = backend if backend is not None else opts.make_backend(bound_rows=robot.n)
        self._all_rows = np.arange(len(self.stack.names))
        self.escape: OmplEscape | None = None  # the global escape the loop calls when a segment stalls
        self.ik_time = 0.0  # seconds its builder spent on the IK posture targets
        # the last request, A x on its rows and the rows (x itself and None until they are computed)
        self._last: tuple[StepRequest, Array, NDArray[np.intp] | None] | None = None
        self._solved = False  # the last step called the solver

    @classmethod
    def for_scene(
        cls,
        robot: Robot,
        obstacles: Sequence[Box],
        options: QpOptions | None = None,
        product: Product | None = None,
        posture: Sequence[Array | None] | None = None,
    ) -> QpStep:
        """The rule with :func:`default_blocks` for ``obstacles`` (and the options' own constraints)."""
        opts = options or QpOptions()
        return cls(robot, default_blocks(robot, obstacles, opts, product), opts, posture)

    @property
    def posture(self) -> list[Array | None] | None:
        """The IK posture target of every segment (None: no posture term)."""
        return self.objective.posture

    @property
    def binding(self) -> str:
        """The rows at their bounds after the last step, named (for stall messages; the rows of a step
        whose blocks held without them are computed now)."""
        if self._last is None:
            return ""
        request, Ax, rows = self._last
        if rows is None:
            rows = self.stack.fill(request)
            Ax = self._residual(Ax, rows)[0]
            self._last = (request, Ax, rows)
        return self.stack.describe(Ax, rows)

    def step(self, request: StepRequest) -> Array:
        H, g = self.objective.build(request)
        x = self.objective.minimiser()
        # The unconstrained minimiser is the QP's solution whenever it satisfies every row; where
        # the blocks can tell that without their rows (far pairs), the rows are not computed.
        # Binding steps come in runs (sliding along an obstacle): after one, the rows are filled
        # at once rather than first checked without them.
        tol = 1e-3 * self.options.residual_tol
        if self.options.fast_path and not self._solved and self.stack.holds(request, x, tol):
            self._last = (request, x, None)
            return self.stack.accept(request, x)
        # The rows that can bind: the bounds, the near pairs, ... With the fast path, only the pairs
        # whose rows might not hold for x; the solution's check (widen) adds any it might break.
        screen = x if self.options.fast_path else None
        rows = self.stack.fill(request, screen)
        Ax, violation = self._residual(x, rows)
        worst_violation = float(violation.max())
        binds = worst_violation > tol
        self._solved = binds
        if binds or not self.options.fast_path:
            stack = self.stack
            broken = worst_violation if binds else 0.0
            x = self._solve(H, g, broken)
            if screen is not None:
                x, rows = self._widened(request, H, g, broken, x, rows)
            Ax, violation = self._residual(x, rows)
            worst = int(np.argmax(violation))
            if violation[worst] > self.options.residual_tol:
                at_lower = bool(Ax[worst] < stack.lower[rows[worst]])
                raise StepFailed(
                    Status.INFEASIBLE,
                    f"the QP step violates {stack.row_name(int(rows[worst]), at_lower)} by "
                    f"{violation[worst]:.2e} (binding: {stack.describe(Ax, rows) or 'none'})",
                )
        self._last = (request, Ax, rows)
        return self.stack.accept(request, x)

    def _widened(
        self, request: StepRequest, H: Array, g: Array, violation: float, x: Array, rows: NDArray[np.intp]
    ) -> tuple[Array, NDArray[np.intp]]:
        """After a screened fill (``rows``): the solution and its rows once every row left out holds
        for the solution (:meth:`BlockStack.widen`, solving again after each widening); after
        SCREEN_ROUNDS widenings, every row."""
        for _ in range(SCREEN_ROUNDS):
            wider = self.stack.widen(request, x)
            if wider is None:
                return x, rows
            rows, x = wider, self._solve(H, g, violation)
        rows = self.stack.fill(request)
        return self._solve(H, g, violation), rows

    def _solve(self, H: Array, g: Array, violation: float) -> Array:
        """The back-end's solution of the QP with the stack's rows as they are now (``violation``:
        how far the unconstrained minimiser breaks them)."""
        stack = self.stack
        try:
            return self.backend.solve(H, -g, stack.A, stack.lower, stack.upper, violation)
        except SolverError as exc:
            still = stack.describe(np.zeros(len(self._all_rows)), self._all_rows, tol=0.0)
            raise StepFailed(
                Status.INFEASIBLE, f"{exc} (rows that forbid standing still: {still or 'none'})"
            ) from exc

    def _residual(self, x: Array, rows: NDArray[np.intp]) -> tuple[Array, Array]:
        """``A x`` on ``rows`` and each row's violation (positive where a bound is broken)."""
        stack = self.stack
        n = stack.n
        if len(rows) == n:  # the bound rows only: the identity
            return x, np.maximum(stack.lower[:n] - x, x - stack.upper[:n])
        Ax = stack.A[rows] @ x
        return Ax, np.maximum(stack.lower[rows] - Ax, Ax - stack.upper[rows])

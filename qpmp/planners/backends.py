r"""QP solver back-ends: ``solve(H, c, A, lower, upper) -> x`` for

.. math:: \min_x\; \tfrac12 x^\top H x + c^\top x \quad\text{s.t.}\quad l \le A x \le u

with two-sided rows (``±inf`` where a side is open). Three implementations:

* :class:`OsqpWorkspace`, one OSQP workspace per plan: set up on the first call, then updated in
  place and warm-started, holding only the rows with a finite side;
* :class:`QpsolversBackend`, any solver of qpsolvers by name (rebuilt every call; for comparison);
* :class:`Fallback`, a primary back-end with a second one tried once when the first fails.

A back-end that finds no solution raises :class:`SolverError`; the QP step turns it into an
INFEASIBLE ending that names the rows.
"""

from __future__ import annotations

import sys
import threading
from typing import Any, Protocol

import numpy as np
import osqp
import qpsolvers
import scipy.sparse as sp
from numpy.typing import NDArray

from qpmp._typing import Array
from qpmp.errors import QpmpError

SPARSE_SOLVERS = ("clarabel", "osqp")  # qpsolvers back-ends that want sparse matrices
# OsqpWorkspace's first stage stops no looser than the unconstrained minimiser's violation of the
# rows over this (ADMM's stop is relative as well as absolute: a row broken by 1.3e-6 was seen
# inactive at a 1e-6 stop, and OSQP then has no active set to polish)
POLISH_MARGIN = 10.0
OSQP_INFTY = float(osqp.constant("OSQP_INFTY"))  # OSQP's infinity: bounds are clipped to it


class SolverError(QpmpError):
    """A back-end found no solution."""


class QpBackend(Protocol):
    """Solves one QP; ``violation`` is how far the unconstrained minimiser breaks the rows (0: it
    keeps them all; an active-set refinement is worth it only where some row binds)."""

    def solve(
        self, H: Array, c: Array, A: Array, lower: Array, upper: Array, violation: float = np.inf
    ) -> Array:
        """The minimiser ``x``, or a :class:`SolverError`."""
        ...


class OsqpWorkspace:
    """One persistent OSQP workspace: ``setup`` on the first call, ``update`` + warm start after.

    The updates and solves go to the compiled solver that ``osqp.OSQP`` wraps, with what
    ``OSQP.update`` and ``OSQP.solve`` would pass it (bounds clipped to OSQP's infinity): the
    wrapper's own work, bookkeeping for OSQP's derivatives and a namespace of every statistic, is
    14 of the 52 µs of an update and solve of a 7-joint QP with 32 rows.

    Rows open on both sides (``±inf``) say nothing, and the QP step's layout has many of them (a
    row for every pair, finite only near the pair: at a binding step of ``report_baxter_executable``
    about 29 of 238 rows have a finite side, the 7 joint bounds among them). The workspace holds
    only the rows with a finite side, packed in order into ``slots`` rows (the spare ones open), so
    its KKT system and its ADMM iterations are as small as the rows that can bind. A call with more
    such rows sets the workspace up anew with 1.5 times as many slots (:attr:`setups` counts the
    set-ups). The sparsity is fixed per set-up: the upper triangle of ``H`` and every entry of the
    packed ``A``.

    Accuracy in two stages: ADMM runs to ``coarse_eps`` and the solution is polished (OSQP's
    active-set refinement, which solves the reduced KKT system exactly); only when the polish fails
    is ADMM continued, warm-started, to ``eps``. Where the unconstrained minimiser breaks the rows
    by less than POLISH_MARGIN times ``coarse_eps`` (``violation``), the first stage stops at that
    violation over POLISH_MARGIN instead (not below ``eps``): at ``coarse_eps`` ADMM may stop with
    no row active, and OSQP then skips the polish. On the shipped tasks 14 of about 1200 binding
    QPs are that close. ADMM can still stop with no row active (random tasks: about one plan in
    eight); the polish then fails and ADMM goes on to ``eps``. OSQP's C library says so on stdout
    whatever ``verbose`` is (:data:`POLISH_NOTICE`), so the solves run with that one line dropped
    from ``sys.stdout``.
    ``violation`` 0 (no row binds) runs to ``eps`` unpolished; ``coarse_eps=None`` runs to ``eps``
    at once and polishes where a row binds.
    ``experiments/binding_qps.py`` times a plan's solves.

    OSQP's "solved inaccurate" (``max_iter`` reached short of ``eps``) is a solution only when its
    primal residual is within ``inaccurate_tol``; beyond it the solve raises :class:`SolverError`, so
    that a :class:`Fallback` tries its second solver. (Seen on a QP with two copies of one active
    row, a capsule's end sphere and its witness point: ADMM stopped 5.5e-6 short after 20000
    iterations, where daqp solves it exactly.)
    """

    def __init__(
        self,
        eps: float = 1e-9,
        max_iter: int = 20000,
        coarse_eps: float | None = 1e-6,
        slots: int = 32,
        inaccurate_tol: float = 1e-6,
    ) -> None:
        self.eps = eps
        self.inaccurate_tol = inaccurate_tol
        self.coarse_eps = coarse_eps if coarse_eps is not None and coarse_eps > eps else None
        self.max_iter = max_iter
        self.slots = slots
        self.setups = 0
        self.solves = 0  # calls that returned a solution
        self.continued = 0  # of them, those whose polish failed: ADMM on to eps
        self._solver: osqp.OSQP | None = None
        self._n = -1
        self._polishing = True
        self._eps_now = eps
        self._P_index: tuple[NDArray[np.intp], NDArray[np.intp]] | None = None
        self._packed = _open_rows(0, 0)  # the rows with a finite side, packed: A, lower, upper
        self._filled = 0  # rows of the packed buffers written by the last solve

    def _tolerance(self, eps: float) -> None:
        assert self._solver is not None
        if eps != self._eps_now:
            self._solver.update_settings(eps_abs=eps, eps_rel=eps)
            self._eps_now = eps

    def solve(
        self, H: Array, c: Array, A: Array, lower: Array, upper: Array, violation: float = np.inf
    ) -> Array:
        n = H.shape[0]
        polish, first = violation > 0.0, self.eps
        if polish and self.coarse_eps is not None:
            first = max(self.eps, min(self.coarse_eps, violation / POLISH_MARGIN))
        if n != self._n:
            rows, cols = np.triu_indices(n)
            order = np.lexsort((rows, cols))  # CSC: column by column
            self._P_index, self._n, self._solver = (rows[order], cols[order]), n, None
        assert self._P_index is not None
        P_rows, P_cols = self._P_index
        Px = H[P_rows, P_cols]
        live = np.flatnonzero(np.isfinite(lower) | np.isfinite(upper))
        k = len(live)
        if k > self.slots:
            self.slots, self._solver = max(k, int(np.ceil(1.5 * self.slots))), None
        if self._solver is None:  # (a new size, of rows or of slots, always sets up anew)
            self._packed = _open_rows(self.slots, n)
            self._filled = 0
        A_packed, l_packed, u_packed = self._packed
        A_packed[:k], l_packed[:k], u_packed[:k] = A[live], lower[live], upper[live]
        if k < self._filled:  # the rows packed last time beyond these are opened again
            A_packed[k : self._filled], l_packed[k : self._filled], u_packed[k : self._filled] = _OPEN
        self._filled = k
        np.maximum(l_packed, -OSQP_INFTY, out=l_packed)  # as OSQP's own update and set-up clip them
        np.minimum(u_packed, OSQP_INFTY, out=u_packed)
        Ax = A_packed.ravel(order="F")  # (a view: the buffer is column-major)
        if self._solver is None:
            P_csc = sp.csc_matrix((Px, (P_rows, P_cols)), shape=(n, n))
            A_csc = sp.csc_matrix(np.ones_like(A_packed))
            A_csc.data[:] = Ax
            self._solver = osqp.OSQP()
            try:
                self._solver.setup(
                    P=P_csc,
                    q=c,
                    A=A_csc,
                    l=l_packed,
                    u=u_packed,
                    verbose=False,
                    polishing=polish,
                    eps_abs=first,
                    eps_rel=first,
                    max_iter=self.max_iter,
                    warm_starting=True,
                )
            except osqp.OSQPException as exc:  # (a KKT matrix it cannot factor: not convex to it)
                self._solver = None
                raise SolverError(f"OSQP: set-up failed (error code {exc})") from exc
            self._polishing, self._eps_now = polish, first
            self.setups += 1
        else:
            solver = self._solver._solver  # the compiled solver (see the class's text)
            code = solver.update_data_vec(q=c, l=l_packed, u=u_packed)
            if not code:
                code = solver.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
            if code:  # (an error code: the workspace holds an older problem) set up anew next time
                self._solver = None
                raise SolverError(
                    f"OSQP: the update failed (error code {code}; a KKT matrix it cannot factor)"
                )
            if polish != self._polishing:
                self._solver.update_settings(polishing=polish)
                self._polishing = polish
            self._tolerance(first)
        solver = self._solver._solver
        with _WITHOUT_POLISH_NOTICE:
            solver.solve()
        info = solver.info
        if first != self.eps and (not _solved(info) or info.status_polish != 1):
            self._tolerance(self.eps)  # the polish failed: ADMM on to eps, from where it stopped
            with _WITHOUT_POLISH_NOTICE:
                solver.solve()
            info = solver.info
            self.continued += 1
        if not _solved(info):
            raise SolverError(f"OSQP: {info.status}")
        if info.prim_res > self.inaccurate_tol:  # (a solved one is within eps)
            raise SolverError(f"OSQP: {info.status}, primal residual {info.prim_res:.1e}")
        self.solves += 1
        return np.asarray(solver.solution.x, dtype=float)  # (a new array each solve)


POLISH_NOTICE = "Polishing not needed - no active set detected at optimal point\n"
"""What OSQP's C library writes to ``sys.stdout`` whenever it is asked to polish a solution with no
active row, whatever ``verbose`` says (osqp/osqp#785; osqp-python's ``c_print`` is
``PySys_WriteStdout``)."""


class _StdoutWithoutNotice:
    """``sys.stdout`` less :data:`POLISH_NOTICE`: every other write goes to the stream it wraps."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream

    def write(self, text: str) -> Any:
        if text == POLISH_NOTICE:
            return len(text)
        return self.stream.write(text)  # (what the stream returns: some return None)

    def __getattr__(self, name: str) -> Any:  # flush, encoding, isatty, ...
        return getattr(self.stream, name)


class _WithoutPolishNotice:
    """A context in which :data:`POLISH_NOTICE` is dropped from ``sys.stdout`` and everything else
    written there passes (other threads' output included). Nested and concurrent uses share one
    wrapper: the first to enter installs it, the last to leave puts the stream back, unless someone
    else replaced ``sys.stdout`` meanwhile."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._depth = 0
        self._wrapper: _StdoutWithoutNotice | None = None

    def __enter__(self) -> None:
        with self._lock:
            if self._depth == 0 and sys.stdout is not None:
                self._wrapper = _StdoutWithoutNotice(sys.stdout)
                sys.stdout = self._wrapper
            self._depth += 1

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._depth -= 1
            if self._depth == 0 and self._wrapper is not None:
                if sys.stdout is self._wrapper:
                    sys.stdout = self._wrapper.stream
                self._wrapper = None


_WITHOUT_POLISH_NOTICE = _WithoutPolishNotice()

_OPEN = (0.0, -OSQP_INFTY, OSQP_INFTY)  # an open row: no coefficients, no bound


def _open_rows(slots: int, n: int) -> tuple[Array, Array, Array]:
    """``slots`` open rows over ``n`` variables: ``A`` (column-major, as OSQP's CSC data reads
    it), lower and upper bounds."""
    return np.zeros((slots, n), order="F"), np.full(slots, _OPEN[1]), np.full(slots, _OPEN[2])


def _solved(info: Any) -> bool:
    return bool(info.status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE))


class QpsolversBackend:
    """A qpsolvers solver by name, asked for ``eps`` accuracy.

    Unit rows become qpsolvers' ``lb``/``ub``, every other row ``G x <= h`` on each finite side.
    ``bound_rows = k`` says that the first k rows of ``A`` are the identity (the QP step's layout);
    without it unit rows are found by inspection.
    """

    def __init__(self, solver: str, eps: float = 1e-9, bound_rows: int | None = None) -> None:
        if solver not in qpsolvers.available_solvers:
            raise SolverError(f"qpsolvers has no solver {solver!r}; available: {qpsolvers.available_solvers}")
        self.solver = solver
        self.eps = eps
        self.bound_rows = bound_rows

    def solve(
        self, H: Array, c: Array, A: Array, lower: Array, upper: Array, violation: float = np.inf
    ) -> Array:
        n = H.shape[0]
        if self.bound_rows is not None:
            k = self.bound_rows
            lb, ub, has_bounds = lower[:k], upper[:k], k > 0
            A, lower, upper = A[k:], lower[k:], upper[k:]
        else:
            rows = np.flatnonzero(np.isfinite(lower) | np.isfinite(upper))  # open rows say nothing
            A, lower, upper = A[rows], lower[rows], upper[rows]
            nonzero = A != 0.0
            column = np.argmax(nonzero, axis=1)
            unit = (nonzero.sum(axis=1) == 1) & (A[np.arange(len(A)), column] == 1.0)
            lb, ub, has_bounds = np.full(n, -np.inf), np.full(n, np.inf), bool(unit.any())
            np.maximum.at(lb, column[unit], lower[unit])
            np.minimum.at(ub, column[unit], upper[unit])
            A, lower, upper = A[~unit], lower[~unit], upper[~unit]
        low, high = np.isfinite(lower), np.isfinite(upper)
        h = np.concatenate([-lower[low], upper[high]])
        G: Array | sp.csc_matrix | None = np.vstack([-A[low], A[high]]) if len(h) else None
        P: Array | sp.csc_matrix = H
        if self.solver in SPARSE_SOLVERS:
            P = sp.csc_matrix(H)
            G = sp.csc_matrix(G) if G is not None else None
        x = qpsolvers.solve_qp(
            P,
            c,
            G=G,
            h=h if len(h) else None,
            lb=lb if has_bounds else None,
            ub=ub if has_bounds else None,
            solver=self.solver,
            **_tolerances(self.solver, self.eps),
        )
        if x is None:
            raise SolverError(f"{self.solver}: no solution")
        return np.asarray(x, dtype=float)


class Fallback:
    """``primary``, and when it raises :class:`SolverError`, one try of ``secondary``."""

    def __init__(self, primary: QpBackend, secondary: QpBackend) -> None:
        self.primary = primary
        self.secondary = secondary
        self.fallbacks = 0  # how often the secondary was asked

    def solve(
        self, H: Array, c: Array, A: Array, lower: Array, upper: Array, violation: float = np.inf
    ) -> Array:
        try:
            return self.primary.solve(H, c, A, lower, upper, violation)
        except SolverError as failure:
            self.fallbacks += 1
            try:
                return self.secondary.solve(H, c, A, lower, upper, violation)
            except SolverError as second:
                raise SolverError(f"{failure}; then {second}") from failure


def _tolerances(solver: str, eps: float) -> dict[str, Any]:
    """Solver-specific keyword arguments for qpsolvers that ask for ``eps`` accuracy."""
    if solver == "proxqp":
        return {"eps_abs": eps, "eps_rel": 0.0}
    if solver == "osqp":
        return {"eps_abs": eps, "eps_rel": eps}  # no polishing: OSQP prints when nothing is active
    if solver == "clarabel":
        return {"tol_feas": eps, "tol_gap_abs": eps, "tol_gap_rel": eps}
    return {}

r"""Constraint blocks: groups of linear rows on the joint step of the QP.

A block contributes :math:`k` rows :math:`l \le A\,\Delta\theta \le u` (``A`` of shape (k, n);
``±inf`` bounds on rows that are inactive this step) and may check the step afterwards. The QP
step (:mod:`qpmp.planners.qp`) stacks every block's rows into one persistent solver workspace,
whose size is fixed by the blocks' row counts, and names rows by the blocks' ``names``.

Subclass :class:`RowBlock` for general rows, :class:`BoundBlock` for bounds on Δθ itself
(identity rows: every bound block is intersected into the workspace's first n rows)::

    class ToolAbovePlane(qpmp.RowBlock):
        names = ["tool z >= h"]
        def rows(self, request):
            ...  # A (1, n), lower (1,), upper (1,)
            return A, lower, upper

    qpmp.plan(task, method="qp", constraints=[ToolAbovePlane(...)])
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qpmp._typing import Array
from qpmp.errors import ConstraintError
from qpmp.planners.loop import Status, StepFailed, StepRequest

ACCEPT_PASSES = 4  # passes of BlockStack.accept that may still shorten the step


class RowBlock:
    """A group of rows ``lower <= A Δθ <= upper`` of the QP step (subclass and fill in ``rows``).

    ``names`` holds one name per row; it fixes the row count for the whole plan. ``accept`` is an
    optional post-step check that may shorten the step or raise :class:`qpmp.StepFailed`.
    """

    names: list[str]

    def rows(self, request: StepRequest) -> tuple[Array, Array, Array]:
        """``(A, lower, upper)`` at ``request``: ``A`` (k, n); bounds (k,), ``±inf`` where inactive."""
        raise NotImplementedError(f"{type(self).__name__}.rows")

    def accept(self, request: StepRequest, dtheta: Array) -> Array:
        """The step to take, given the QP's ``dtheta`` (default: unchanged)."""
        return dtheta

    def holds(self, request: StepRequest, dtheta: Array, tol: float) -> bool:
        """Whether every row of this block at ``request`` holds for ``dtheta`` to ``tol``, found more
        cheaply than by :meth:`fill` (default False: cannot say, so the rows are filled and checked).
        A block that overrides this must never answer True for a step that breaks one of its rows
        by more than ``tol``."""
        return False

    def fill_screened(
        self, request: StepRequest, dtheta: Array, A: Array, lower: Array, upper: Array
    ) -> NDArray[np.intp]:
        """:meth:`fill`, leaving out (as inactive) rows that the block can show hold for ``dtheta``
        exactly; :meth:`widen` then adds those that might not hold for the QP's solution (default:
        every row, as :meth:`fill`)."""
        return self.fill(request, A, lower, upper)

    def widen(
        self, request: StepRequest, dtheta: Array, A: Array, lower: Array, upper: Array
    ) -> NDArray[np.intp] | None:
        """After :meth:`fill_screened`: add the rows left out that might not hold for ``dtheta`` and
        return the rows that can bind, or None when every row left out holds (default: None, as
        :meth:`fill_screened` leaves none out)."""
        return None

    @property
    def label(self) -> str:
        """How messages name the block."""
        return type(self).__name__

    def row_names(self) -> list[str]:
        """The rows' names at the last step (default ``names``); a block whose rows change meaning
        from step to step (slots) overrides this."""
        return self.names

    def fill(self, request: StepRequest, A: Array, lower: Array, upper: Array) -> NDArray[np.intp]:
        """Write this step's rows into the views ``A`` (k, n), ``lower``, ``upper`` (k,) and return the
        rows that can bind (a finite bound). Built-in blocks override this with in-place code; the
        default calls :meth:`rows` and checks what it returns."""
        A_k, lo, up = checked_rows(self, request, A.shape)
        A[:] = A_k
        lower[:] = lo
        upper[:] = up
        return np.flatnonzero(np.isfinite(lo) | np.isfinite(up))


class BoundBlock(RowBlock):
    """Bounds ``lower <= Δθ <= upper`` on the joint step itself (rows of the identity).

    The QP step intersects every bound block into one set of n identity rows; row ``i`` is named
    ``names[i]`` and the message says which block's bound was the tighter.
    """

    def bounds(self, request: StepRequest) -> tuple[Array, Array]:
        """``(lower, upper)`` on Δθ, each (n,)."""
        raise NotImplementedError(f"{type(self).__name__}.bounds")

    def rows(self, request: StepRequest) -> tuple[Array, Array, Array]:
        lower, upper = self.bounds(request)
        return np.eye(len(lower)), lower, upper


def checked_step(block: RowBlock, step: object, n: int) -> Array:
    """What ``block.accept`` returned as a step of ``n`` floats, or a :class:`ConstraintError`."""
    try:
        out = np.asarray(step, dtype=float)
    except (TypeError, ValueError):
        out = np.zeros(0)
    if out.shape != (n,):
        raise ConstraintError(f"{block.label}.accept", repr(step), f"must return the step: {n} numbers")
    return out


def checked_rows(block: RowBlock, request: StepRequest, shape: tuple[int, ...]) -> tuple[Array, Array, Array]:
    """``block.rows(request)`` as float arrays of the expected shapes, or a :class:`ConstraintError`."""
    k, n = shape
    try:
        A, lo, up = block.rows(request)
        A, lo, up = (np.asarray(v, dtype=float) for v in (A, lo, up))
    except (TypeError, ValueError) as exc:
        raise ConstraintError(
            f"{block.label}.rows", repr(exc), "must return (A, lower, upper) arrays"
        ) from exc
    if A.shape != (k, n) or lo.shape != (k,) or up.shape != (k,):
        raise ConstraintError(
            f"{block.label}.rows",
            f"A {A.shape}, lower {lo.shape}, upper {up.shape}",
            f"expected A ({k}, {n}) and bounds ({k},) for its {k} names",
        )
    if not np.all(np.isfinite(A)) or np.isnan(lo).any() or np.isnan(up).any():
        raise ConstraintError(f"{block.label}.rows", "NaN or inf", "A must be finite and the bounds not NaN")
    if np.any(lo > up):
        i = int(np.argmax(lo - up))
        raise ConstraintError(
            f"{block.label}.rows", (float(lo[i]), float(up[i])), f"row {block.names[i]!r} has lower > upper"
        )
    return A, lo, up


def check_blocks(blocks: Sequence[object], field: str = "constraints") -> list[RowBlock]:
    """``blocks`` as a list of :class:`RowBlock`, each with a list of row names."""
    out = []
    for k, block in enumerate(blocks):
        if not isinstance(block, RowBlock):
            raise ConstraintError(f"{field}[{k}]", repr(block), "expected a qpmp.RowBlock")
        names = getattr(block, "names", None)
        if not isinstance(names, (list, tuple)) or not all(isinstance(s, str) for s in names):
            raise ConstraintError(f"{block.label}.names", names, "must be a list of row names")
        out.append(block)
    return out


class BlockStack:
    """The blocks of one QP step, stacked: ``n`` intersected bound rows, then every other block's.

    Owns the row buffers (``A``, ``lower``, ``upper``) that the solver workspace is sized from; the
    layout is fixed at construction.
    """

    def __init__(self, blocks: Sequence[RowBlock], n: int) -> None:
        self.bound_blocks = [b for b in blocks if isinstance(b, BoundBlock)]
        self.row_blocks = [b for b in blocks if not isinstance(b, BoundBlock)]
        for block in self.bound_blocks:
            if len(block.names) != n:
                raise ConstraintError(
                    f"{block.label}.names", len(block.names), f"a bound block needs one name per joint ({n})"
                )
        self.n = n
        sizes = [len(b.names) for b in self.row_blocks]
        self.offsets = np.concatenate([[n], n + np.cumsum(sizes)]).astype(np.intp)
        total = int(self.offsets[-1])
        self.A = np.zeros((total, n))
        self.A[:n] = np.eye(n)
        self.lower = np.full(total, -np.inf)
        self.upper = np.full(total, np.inf)
        self._row_views = [
            (int(a), block, (self.A[a:b], self.lower[a:b], self.upper[a:b]))
            for a, b, block in zip(self.offsets[:-1], self.offsets[1:], self.row_blocks, strict=True)
        ]
        self._bound_views = (self.lower[:n], self.upper[:n])
        # the blocks with their own post-step check, in order (the others return the step as it is)
        self._checks = [b for b in self.blocks if type(b).accept is not RowBlock.accept]
        self._last_bounds: list[tuple[Array, Array]] = []  # each bound block's last (lower, upper)
        self._bound_rows = np.arange(n)
        # each row block's rows that can bind, as of the last fill or widening
        self._filled = [np.zeros(0, dtype=np.intp) for _ in self.row_blocks]
        self.names = [""] * n + [name for b in self.row_blocks for name in b.names]
        self._renamed = [b for b in self.row_blocks if type(b).row_names is not RowBlock.row_names]

    @property
    def blocks(self) -> list[RowBlock]:
        """Every block, bound blocks first."""
        return [*self.bound_blocks, *self.row_blocks]

    def fill_bounds(self, request: StepRequest) -> tuple[Array, Array]:
        """The intersected bound rows at ``request`` into the buffers' first n rows: ``(lower, upper)``."""
        lower, upper = self._bound_views
        last = self._last_bounds = [block.bounds(request) for block in self.bound_blocks]
        if last:
            np.copyto(lower, last[0][0])
            np.copyto(upper, last[0][1])
            for lo, up in last[1:]:
                np.maximum(lower, lo, out=lower)
                np.minimum(upper, up, out=upper)
        return lower, upper

    def holds(self, request: StepRequest, dtheta: Array, tol: float) -> bool:
        """Whether no row at ``request`` is broken by ``dtheta`` by more than ``tol``: the bound rows
        computed (:meth:`fill_bounds`) and checked, every other block by its :meth:`RowBlock.holds`."""
        lower, upper = self.fill_bounds(request)
        if (lower - dtheta > tol).any() or (dtheta - upper > tol).any():
            return False
        return all(block.holds(request, dtheta, tol) for block in self.row_blocks)

    def fill(self, request: StepRequest, screen: Array | None = None) -> NDArray[np.intp]:
        """Every block's rows at ``request`` into the buffers; returns the rows that can bind. With
        ``screen`` (a step), each block leaves out rows it can show hold for it
        (:meth:`RowBlock.fill_screened`), and :meth:`widen` must check the QP's solution."""
        self.fill_bounds(request)
        for k, (offset, block, (A, lo, up)) in enumerate(self._row_views):
            if screen is None:
                rows = block.fill(request, A, lo, up)
            else:
                rows = block.fill_screened(request, screen, A, lo, up)
            self._filled[k] = self._written(offset, block, rows)
        return self._active()

    def widen(self, request: StepRequest, dtheta: Array) -> NDArray[np.intp] | None:
        """After a screened :meth:`fill`: every block adds the rows it left out that might not hold
        for ``dtheta`` (:meth:`RowBlock.widen`); the rows that can bind, or None if none was added
        (then every row left out holds for ``dtheta`` exactly)."""
        wider = False
        for k, (offset, block, (A, lo, up)) in enumerate(self._row_views):
            rows = block.widen(request, dtheta, A, lo, up)
            if rows is not None:
                self._filled[k] = self._written(offset, block, rows)
                wider = True
        return self._active() if wider else None

    def _written(self, offset: int, block: RowBlock, rows: NDArray[np.intp]) -> NDArray[np.intp]:
        """A block's rows that can bind, as rows of the stack (its slots renamed)."""
        if block in self._renamed:
            self.names[offset : offset + len(block.names)] = block.row_names()
        return rows + offset

    def _active(self) -> NDArray[np.intp]:
        """The rows that can bind: the bounds, then each block's."""
        return np.concatenate([self._bound_rows, *self._filled])

    def accept(self, request: StepRequest, dtheta: Array) -> Array:
        """Every block's post-step check, in order, repeated until a whole pass leaves the step as it
        is (one block shortening the step may change what an earlier one saw)."""
        for _ in range(ACCEPT_PASSES):
            start = dtheta
            for block in self._checks:
                dtheta = block.accept(request, dtheta)
                if type(dtheta) is not np.ndarray or dtheta.shape != (self.n,):
                    dtheta = checked_step(block, dtheta, self.n)
            if dtheta is start or len(self._checks) < 2 or np.array_equal(dtheta, start):
                return dtheta  # (a check may return an equal copy of the step it kept)
        names = ", ".join(block.label for block in self._checks)
        raise StepFailed(Status.INFEASIBLE, f"the post-step checks of {names} keep shortening the step")

    def row_name(self, row: int, at_lower: bool) -> str:
        """The name of row ``row`` at its lower (or upper) bound; for a bound row, the blocks whose
        bound is the binding one."""
        if row >= self.n:
            return self.names[row]
        side = 0 if at_lower else 1
        value = self.lower[row] if at_lower else self.upper[row]
        names = [
            b.names[row]
            for b, bounds in zip(self.bound_blocks, self._last_bounds, strict=False)
            if bounds[side][row] == value
        ] or [f"joint {row}"]
        return f"{' / '.join(names)} {'lower' if at_lower else 'upper'} bound"

    def describe(self, Ax: Array, rows: NDArray[np.intp], tol: float = 1e-7) -> str:
        """The rows (``rows``, with values ``Ax``) at their bounds, named."""
        lower, upper = self.lower[rows], self.upper[rows]
        at_lower = np.isfinite(lower) & (Ax - lower <= tol)
        at_upper = np.isfinite(upper) & (upper - Ax <= tol)
        return ", ".join(
            self.row_name(int(rows[i]), bool(at_lower[i])) for i in np.flatnonzero(at_lower | at_upper)
        )

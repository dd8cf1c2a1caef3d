"""QP back-ends (qpmp.planners.backends) against an independent reference, the fallback, the guard."""

from __future__ import annotations

import contextlib
import io
import sys

import numpy as np
import osqp
import pytest
import qpsolvers
import scipy.sparse as sp
from scipy.optimize import minimize

import qpmp
from qpmp.planners import LoopOptions, backends
from qpmp.planners.backends import Fallback, OsqpWorkspace, QpsolversBackend, SolverError
from qpmp.planners.limits import CollisionBlock
from qpmp.planners.qp import QpOptions, QpStep, default_blocks
from tests.conftest import DATA


def random_qp(rng: np.random.Generator, n: int = 6, k: int = 8) -> tuple[np.ndarray, ...]:
    """A strictly convex QP with n bound rows (identity) and k two-sided general rows, some open."""
    M = rng.normal(size=(n, n))
    H = M.T @ M + 0.1 * np.eye(n)
    c = rng.normal(size=n) * 3.0
    G = rng.normal(size=(k, n))
    lower = np.concatenate([-np.full(n, 0.5), -rng.uniform(0.1, 1.0, k)])
    upper = np.concatenate([np.full(n, 0.5), rng.uniform(0.1, 1.0, k)])
    lower[n + 1], upper[n + 2] = -np.inf, np.inf
    return H, c, np.vstack([np.eye(n), G]), lower, upper


def reference(
    H: np.ndarray, c: np.ndarray, A: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """scipy's SLSQP on the same problem."""
    cons = []
    for i in range(len(A)):
        if np.isfinite(lower[i]):
            cons.append(
                {"type": "ineq", "fun": lambda x, i=i: A[i] @ x - lower[i], "jac": lambda x, i=i: A[i]}
            )
        if np.isfinite(upper[i]):
            cons.append(
                {"type": "ineq", "fun": lambda x, i=i: upper[i] - A[i] @ x, "jac": lambda x, i=i: -A[i]}
            )
    result = minimize(
        lambda x: 0.5 * x @ H @ x + c @ x,
        np.zeros(len(c)),
        jac=lambda x: H @ x + c,
        constraints=cons,
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    return np.asarray(result.x)


@pytest.mark.parametrize(
    "solver", ["osqp-workspace", "daqp", "daqp-bound-rows", "proxqp", "clarabel", "osqp"]
)
def test_backends_solve_two_sided_rows_like_scipy(solver: str) -> None:
    rng = np.random.default_rng(11)
    if solver == "osqp-workspace":
        backend: OsqpWorkspace | QpsolversBackend = OsqpWorkspace()
    elif solver == "daqp-bound-rows":  # told that the first 6 rows are the identity
        backend = QpsolversBackend("daqp", bound_rows=6)
    else:
        backend = QpsolversBackend(solver)
    binding = 0
    for _ in range(8):
        H, c, A, lower, upper = random_qp(rng)
        x = backend.solve(H, c, A, lower, upper)
        np.testing.assert_allclose(x, reference(H, c, A, lower, upper), atol=1e-5)
        assert np.all(A @ x >= lower - 1e-6) and np.all(A @ x <= upper + 1e-6)
        binding += int(np.any(np.isclose(A @ x, upper, atol=1e-6) & (A[:, 0] != 0) & np.isfinite(upper)))
    assert binding > 0  # upper sides of general rows bound somewhere


def test_the_workspace_is_set_up_once() -> None:
    rng = np.random.default_rng(2)
    workspace = OsqpWorkspace()
    H, c, A, lower, upper = random_qp(rng)
    for _ in range(5):
        workspace.solve(H, c + rng.normal(size=len(c)), A, lower, upper)
    assert workspace.setups == 1


def test_a_matrix_osqp_cannot_factor_is_a_solver_error_at_set_up_and_at_update() -> None:
    """OSQP refuses a KKT matrix it cannot factor (here a P with a NaN), at set-up (an OSQPException)
    and at an in-place update (an error code; its workspace still holds the older problem): both are
    a SolverError (so the fallback takes over), and the next solve sets up anew rather than solving
    the older problem."""
    rng = np.random.default_rng(5)
    H, c, A, lower, upper = random_qp(rng)
    broken = H.copy()
    broken[0, 0] = np.nan
    fresh = OsqpWorkspace()
    with pytest.raises(SolverError, match="set-up failed"):
        fresh.solve(broken, c, A, lower, upper)
    workspace = OsqpWorkspace()
    workspace.solve(H + np.eye(len(c)), c, A, lower, upper)
    with pytest.raises(SolverError, match="update failed"):
        workspace.solve(broken, c, A, lower, upper)
    expected = reference(H, c, A, lower, upper)
    for backend in (fresh, workspace):
        np.testing.assert_allclose(backend.solve(H, c, A, lower, upper), expected, atol=1e-5)
    assert (fresh.setups, workspace.setups) == (1, 2)


def test_in_place_solves_are_osqps_own_update_and_solve() -> None:
    """The workspace drives OSQP's compiled solver itself; over a warm-started sequence of QPs (every
    row finite, as many as the slots, one stage at eps: nothing packed or staged), its solutions are
    bitwise those of ``osqp.OSQP``'s own ``update`` and ``solve`` given the same data."""
    rng = np.random.default_rng(4)
    n, k = 6, 8
    workspace = OsqpWorkspace(coarse_eps=None, slots=n + k)
    wrapper = osqp.OSQP()
    rows, cols = np.triu_indices(n)
    order = np.lexsort((rows, cols))
    rows, cols = rows[order], cols[order]
    for step in range(12):
        H, c, A, lower, upper = random_qp(rng, n, k)
        lower[n + 1], upper[n + 2] = -1.0, 1.0  # every row finite: none packed away
        x = workspace.solve(H, c, A, lower, upper, violation=1.0)
        if step == 0:  # every entry of A in the pattern, as the workspace's layout has it
            dense = sp.csc_matrix(np.ones_like(A))
            dense.data[:] = A.ravel(order="F")
            wrapper.setup(
                P=sp.csc_matrix((H[rows, cols], (rows, cols)), shape=(n, n)),
                q=c,
                A=dense,
                l=lower,
                u=upper,
                verbose=False,
                polishing=True,
                eps_abs=1e-9,
                eps_rel=1e-9,
                max_iter=workspace.max_iter,
                warm_starting=True,
            )
        else:
            wrapper.update(q=c, l=lower, u=upper, Px=H[rows, cols], Ax=A.ravel(order="F"))
        np.testing.assert_array_equal(x, wrapper.solve(raise_error=False).x)
    assert workspace.setups == 1


class Failing:
    """A back-end that always fails."""

    def __init__(self) -> None:
        self.calls = 0

    def solve(self, H, c, A, lower, upper, violation=np.inf):
        self.calls += 1
        raise SolverError("forced failure")


def test_fallback_takes_over_when_the_primary_fails() -> None:
    rng = np.random.default_rng(4)
    H, c, A, lower, upper = random_qp(rng)
    primary = Failing()
    fallback = Fallback(primary, QpsolversBackend("daqp"))
    x = fallback.solve(H, c, A, lower, upper)
    np.testing.assert_allclose(x, reference(H, c, A, lower, upper), atol=1e-5)
    assert primary.calls == 1 and fallback.fallbacks == 1
    with pytest.raises(SolverError, match="forced failure; then forced failure"):
        Fallback(Failing(), Failing()).solve(H, c, A, lower, upper)


def test_a_plan_whose_primary_solver_fails_finishes_on_the_fallback() -> None:
    """report_baxter with OSQP failing on every binding step: daqp solves them, the plan succeeds."""
    task = qpmp.Task.load("report_baxter")
    reference_plan = qpmp.plan(task, method="qp", solver="daqp")
    opts = QpOptions()
    primary = Failing()
    rule = QpStep(
        task.robot,
        default_blocks(task.robot, task.obstacles, opts, task.product),
        opts,
        qpmp.methods.build_qp(task, opts, LoopOptions())[0].posture,
        Fallback(primary, QpsolversBackend("daqp")),
    )
    from qpmp.planners import run

    assert task.product is not None
    stops = (task.product.pick, task.product.place)
    result = run(task.robot, task.start, task.waypoints, rule, LoopOptions(), stops=stops)
    assert result.status is qpmp.Status.SUCCESS, result.message
    assert primary.calls > 10  # rows bound, OSQP was asked and failed each time
    assert len(result.q) == reference_plan.steps + 1


def test_without_a_fallback_a_failed_solve_ends_infeasible_naming_rows() -> None:
    task = qpmp.Task.load("report_baxter")
    opts = QpOptions()
    rule = QpStep(
        task.robot, default_blocks(task.robot, task.obstacles, opts, task.product), opts, None, Failing()
    )
    from qpmp.planners import run

    result = run(task.robot, task.start, task.waypoints, rule, LoopOptions())
    assert result.status is qpmp.Status.INFEASIBLE
    assert "forced failure" in result.message and "rows that forbid standing still" in result.message


def test_the_guard_gives_up_naming_the_pair(elbow: qpmp.Robot) -> None:
    """A 0.1 rad step straight into a box from the safety distance: six halvings cannot save it."""
    q = np.radians([3.0] * 6)
    k = [g.name for g in elbow.collision_geoms].index("forearm")
    pos = elbow.geom_poses(q)[0][k]
    box = qpmp.Box(pos - [0.0, 0.0, 0.2], (0.1, 0.1, 0.1), name="post")
    gap = qpmp.CollisionChecker(elbow, [box]).distances(q).distance[k]
    box = qpmp.Box(box.center + np.array([0.0, 0.0, gap - 0.02]), box.size, name="post")  # forearm at d_s
    block = CollisionBlock(elbow, [box])
    request = qpmp.StepRequest(q, np.zeros(7), np.zeros(7), np.eye(4), 0.01, 1.0, 0, 0.01)
    down = np.zeros(6)
    down[1] = -0.1  # the shoulder swings the forearm down into the box
    pair = block.collisions.pair_names.index("(forearm, post)")
    if (
        block.collisions.distances(q + down / 64).distance[pair]
        > block.collisions.distances(q).distance[pair]
    ):
        down = -down
    with pytest.raises(qpmp.StepFailed, match=r"pair \(forearm, post\) would close to .* 6 halvings"):
        block.accept(request, down)
    small = block.accept(request, -down * 1e-3)  # moving away is accepted as it is
    np.testing.assert_array_equal(small, -down * 1e-3)


def test_qpsolvers_names_are_checked() -> None:
    with pytest.raises(SolverError, match="no solver"):
        QpsolversBackend("cplex-not-here")
    assert "daqp" in qpsolvers.available_solvers


def test_coarse_then_polished_solves_match_the_tight_ones() -> None:
    """The two-stage workspace (ADMM to 1e-6, polish, on to 1e-9 only if the polish fails) gives the
    same minimisers as ADMM run to 1e-9 at once, within the accuracy every row is checked to."""
    rng = np.random.default_rng(5)
    two_stage, tight = OsqpWorkspace(), OsqpWorkspace(coarse_eps=None)
    for _ in range(30):
        H, c, A, lower, upper = random_qp(rng)
        x, y = two_stage.solve(H, c, A, lower, upper), tight.solve(H, c, A, lower, upper)
        np.testing.assert_allclose(x, y, atol=1e-8)
        assert np.all(A @ x >= lower - 1e-9) and np.all(A @ x <= upper + 1e-9)
    assert two_stage.coarse_eps == 1e-6 and tight.coarse_eps is None


def test_open_rows_are_left_out_and_the_slots_grow() -> None:
    """Rows open on both sides change nothing; a QP with more finite rows than slots sets the
    workspace up anew with more slots, and the solutions still match scipy's."""
    rng = np.random.default_rng(8)
    workspace, bare = OsqpWorkspace(slots=10), OsqpWorkspace(slots=10)
    H, c, A, lower, upper = random_qp(rng)  # 6 bounds + 8 rows: 14 rows with a finite side
    padded_A = np.vstack([A[:3], rng.normal(size=(40, 6)), A[3:]])
    padded_lower = np.concatenate([lower[:3], np.full(40, -np.inf), lower[3:]])
    padded_upper = np.concatenate([upper[:3], np.full(40, np.inf), upper[3:]])
    x = workspace.solve(H, c, padded_A, padded_lower, padded_upper)
    np.testing.assert_allclose(x, bare.solve(H, c, A, lower, upper), atol=1e-12)
    np.testing.assert_allclose(x, reference(H, c, A, lower, upper), atol=1e-5)
    assert workspace.slots == 15 and workspace.setups == 1  # 14 > 10 rows: 1.5 × 10
    for _ in range(3):  # fewer rows later: the same workspace, updated
        H, c, A, lower, upper = random_qp(rng, k=5)
        np.testing.assert_allclose(
            workspace.solve(H, c, A, lower, upper), reference(H, c, A, lower, upper), atol=1e-5
        )
    assert workspace.setups == 1 and workspace.solves == 4
    H, c, A, lower, upper = random_qp(rng, k=30)  # 36 rows with a finite side
    np.testing.assert_allclose(
        workspace.solve(H, c, A, lower, upper), reference(H, c, A, lower, upper), atol=1e-5
    )
    assert workspace.slots == 36 and workspace.setups == 2


def test_an_inaccurate_osqp_solution_goes_to_the_fallback() -> None:
    """The 35 QPs of a stress task's plan (open/elbow6/s7/00465, the QP rule without escape) up to
    the step whose QP holds two copies of one active row (a capsule's witness point and its end
    sphere), solved in order by one workspace as in the plan: warm-started there, OSQP stops at
    ``max_iter`` 5.5e-6 short of feasible and calls it "solved inaccurate". The workspace must not
    return that (a SolverError instead), and the default back-end's fallback (daqp) solves it to
    1e-12 of every row."""
    data = np.load(DATA / "qp" / "elbow_open_465.npz")
    problems = [
        tuple(data[f"{key}{i}"] for key in ("H", "c", "A", "lower", "upper", "polish"))
        for i in range(int(data["count"]))
    ]
    workspace = OsqpWorkspace(inaccurate_tol=1e-6)
    backend = Fallback(OsqpWorkspace(inaccurate_tol=1e-6), QpsolversBackend("daqp", bound_rows=6))
    for k, (H, c, A, lower, upper, polish) in enumerate(problems):
        violation = np.inf if polish else 0.0  # (recorded as whether a row binds)
        x = backend.solve(H, c, A, lower, upper, violation)
        Ax = A @ x
        assert np.all(Ax >= lower - 1e-12) and np.all(Ax <= upper + 1e-12)
        try:
            y = workspace.solve(H, c, A, lower, upper, violation)
        except SolverError:
            assert k == len(problems) - 1  # only the last one stops short
            continue
        Ay = A @ y
        assert np.all(Ay >= lower - 1e-6) and np.all(Ay <= upper + 1e-6)
    assert backend.fallbacks == 1


def _no_active_set_qp() -> tuple[np.ndarray, ...]:
    """A QP whose minimiser (-1, -1) is inside every row: polishing it finds no active set."""
    return np.eye(2), np.ones(2), np.eye(2), np.full(2, -10.0), np.full(2, 10.0)


def test_osqp_announces_a_polish_with_no_active_set() -> None:
    """The notice the workspace drops is what this OSQP writes (to sys.stdout, verbose off)."""
    H, c, A, lower, upper = _no_active_set_qp()
    solver = osqp.OSQP()
    solver.setup(P=sp.csc_matrix(H), q=c, A=sp.csc_matrix(A), l=lower, u=upper, verbose=False, polishing=True)
    written = io.StringIO()
    with contextlib.redirect_stdout(written):
        solver.solve(raise_error=False)
    if not written.getvalue():
        pytest.skip("this OSQP no longer writes the polish notice (osqp/osqp#785 fixed)")
    assert written.getvalue() == backends.POLISH_NOTICE


def test_the_workspace_drops_only_osqps_polish_notice(capsys: pytest.CaptureFixture[str]) -> None:
    """A polished solve with no active row prints nothing (OSQP's notice is dropped, at both stages),
    while other writes to sys.stdout during the solve pass, and sys.stdout is put back."""
    stdout = sys.stdout
    workspace = OsqpWorkspace()
    H, c, A, lower, upper = _no_active_set_qp()
    x = workspace.solve(H, c, A, lower, upper, violation=1.0)  # a row "binds": polish asked for
    np.testing.assert_allclose(x, [-1.0, -1.0], atol=1e-9)
    assert workspace.continued == 1  # the first polish found no active set: ADMM went on to eps
    assert sys.stdout is stdout
    with backends._WITHOUT_POLISH_NOTICE:
        print("kept", flush=True)
        sys.stdout.write(backends.POLISH_NOTICE)
        with backends._WITHOUT_POLISH_NOTICE:  # nested: one wrapper
            print("also kept")
    assert sys.stdout is stdout
    assert capsys.readouterr().out == "kept\nalso kept\n"

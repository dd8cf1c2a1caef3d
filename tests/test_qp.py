"""The QP step rule: constraint checks on the report's tasks, their via-free variants and at several dt."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import osqp
import pytest

import qpmp
from qpmp import bench
from qpmp import dualquat as dq
from qpmp.collision import CollisionChecker
from qpmp.planners import BMatrixStep, StepRequest
from qpmp.planners.backends import OsqpWorkspace
from qpmp.planners.limits import CollisionBlock
from qpmp.planners.qp import QpOptions, QpStep, default_blocks
from tests.conftest import load_robot, shapes_task

D_SAFE = QpOptions().d_safe
REPORT = ["report_elbow", "report_baxter"]
DIRECT = ["report_elbow_direct", "report_baxter_direct"]


@pytest.fixture(scope="module")
def qp_runs() -> dict[str, tuple[qpmp.Task, qpmp.Trajectory, qpmp.Report]]:
    out = {}
    for name in REPORT + DIRECT:
        task = qpmp.Task.load(name)
        traj = qpmp.plan(task, method="qp")
        out[name] = (task, traj, qpmp.evaluate(traj, task))
    return out


def assert_safe(report: qpmp.Report) -> None:
    """Clearance (MuJoCo's, whole arm and product) at least d_s - 1 mm; limits and speeds respected."""
    assert report.clearance >= D_SAFE - 1e-3, report.clearance_pair
    assert report.penetrating_rows == 0
    assert report.joint_limit_violations == 0
    assert report.velocity_violations == 0
    assert report.speed_ratio <= 1.0 + 1e-6


@pytest.mark.parametrize("name", REPORT)
def test_report_tasks_succeed_safely(qp_runs: dict, name: str) -> None:
    task, traj, report = qp_runs[name]
    assert traj.status is qpmp.Status.SUCCESS, traj.message
    assert report.all_reached
    for k, row in enumerate(traj.segment_ends()):
        d, phi = dq.pose_distance(task.robot.fk(traj.q[row]), task.waypoints[k])
        assert d < 0.01 and phi < 0.01
    assert_safe(report)
    assert "product" in report.clearance_per_link


def test_elbow_holds_its_orientation_like_the_exact_update(qp_runs: dict) -> None:
    """Same Euler drift as the B-matrix run (0.0118 rad at tau = 0.01), though speeds are clipped."""
    _, _, report = qp_runs["report_elbow"]
    task = qpmp.Task.load("report_elbow")
    reference = qpmp.evaluate(qpmp.plan(task, method="bmatrix"), task).orientation_drift
    assert report.orientation_drift is not None and reference is not None
    assert report.orientation_drift <= 1.1 * reference


def test_baxter_within_the_official_limits_where_the_report_was_not(qp_runs: dict) -> None:
    task, traj, report = qp_runs["report_baxter"]
    assert report.joint_limit_worst == 0.0
    e1 = task.robot.joint_names.index("left_e1")
    assert traj.q[:, e1].min() >= task.robot.lower[e1] + QpOptions().limit_margin - 1e-9


@pytest.mark.parametrize("name", DIRECT)
def test_without_via_points_bmatrix_penetrates_and_qp_does_not(qp_runs: dict, name: str) -> None:
    task, traj, report = qp_runs[name]
    bmatrix = qpmp.evaluate(qpmp.plan(task, method="bmatrix"), task)
    assert bmatrix.clearance < 0.0 and bmatrix.penetrating_rows > 0
    assert traj.status in (qpmp.Status.SUCCESS, qpmp.Status.STALLED), traj.message
    assert_safe(report)


def test_a_blocked_plan_stalls_naming_the_binding_pairs() -> None:
    task = qpmp.Task.load("report_elbow_direct")  # the local QP alone cannot get round the bench
    traj = qpmp.plan(task, method="qp", escape="none")
    assert traj.status is qpmp.Status.STALLED
    assert "binding: " in traj.message and "pair (" in traj.message and "workbench" in traj.message


@pytest.mark.parametrize("dt", [0.002, 0.01, 0.04])
def test_clearance_is_held_at_every_dt(dt: float) -> None:
    task = qpmp.Task.load("report_baxter_direct")
    traj = qpmp.plan(task, method="qp", dt=dt, max_steps=20000)
    report = qpmp.evaluate(traj, task)
    assert traj.status in (qpmp.Status.SUCCESS, qpmp.Status.STALLED), traj.message
    assert_safe(report)
    np.testing.assert_allclose(np.diff(traj.t), dt)


class RecordingQpStep(QpStep):
    """Keeps every step's rows (rebuilt through each block's public ``rows``) and solution."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.records: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def step(self, request: StepRequest) -> np.ndarray:
        x = super().step(request)
        rows = [block.rows(request) for block in self.stack.blocks]
        A, lower, upper = (np.concatenate([r[i] for r in rows]) for i in range(3))
        self.records.append((A, lower, upper, x))
        return x


def test_every_step_satisfies_every_row_to_1e_6() -> None:
    task = qpmp.Task.load("report_baxter_direct")
    from qpmp.planners import LoopOptions, run

    opts = QpOptions(posture="none")
    rule = RecordingQpStep(task.robot, default_blocks(task.robot, task.obstacles, opts, task.product), opts)
    result = run(task.robot, task.start, task.waypoints, rule, LoopOptions(max_steps=400))
    assert len(rule.records) == len(result.q) - 1 > 50
    active = 0
    for A, lower, upper, x in rule.records:
        Ax = A @ x
        assert np.all(Ax >= lower - 1e-6) and np.all(Ax <= upper + 1e-6)
        active += int(np.any(np.isfinite(lower[2 * task.robot.n :])))  # after the two joint blocks
    assert active > 10  # collision rows were in play


def test_a_screened_step_solves_the_full_qp() -> None:
    """A step that binds solves the QP with the rows of the pairs whose bounds cannot show them kept
    by the unconstrained step, then adds those the solution might break (``widen``) and solves
    again. That QP has the full QP's minimiser: on report_baxter_executable's plan, for every solved
    step, daqp gives the screened QP (the rows the back-end saw last) and the full one (every row
    of a second set of blocks with their own caches, every near pair measured) the same minimiser
    to 1e-12, and every full row holds for the step to 1e-9. (OSQP's step is that minimiser only as
    far as its residuals pin x down: a few µrad along the weakly damped null space of the arm.) The
    screened QPs hold fewer rows, and some steps were widened."""
    import qpsolvers

    task = qpmp.Task.load("report_baxter_executable")
    method = qpmp.methods.get("qp")
    loop, opts = method.parse({})
    rule, _ = method.build(task, opts, loop)
    assert isinstance(rule, QpStep)
    full = default_blocks(task.robot, task.obstacles, opts, task.product)
    last: list[tuple[np.ndarray, ...]] = []  # the QP solved last
    widened = [0]
    solve, widen, accept = rule.backend.solve, rule.stack.widen, rule.stack.accept
    rows_held: list[tuple[int, int]] = []  # rows with a finite side: the screened QP's, the full one's

    def minimiser(H: np.ndarray, c: np.ndarray, A: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> Any:
        low, high = np.isfinite(lower), np.isfinite(upper)
        G, h = np.vstack([-A[low], A[high]]), np.concatenate([-lower[low], upper[high]])
        return qpsolvers.solve_qp(H, c, G, h, solver="daqp")

    def kept_solve(H: Any, c: Any, A: Any, lower: Any, upper: Any, violation: float = np.inf) -> Any:
        last[:] = [(H.copy(), c.copy(), A.copy(), lower.copy(), upper.copy())]
        return solve(H, c, A, lower, upper, violation)

    def counted_widen(request: StepRequest, dtheta: np.ndarray) -> Any:
        rows = widen(request, dtheta)
        widened[0] += rows is not None
        return rows

    def checked_accept(request: StepRequest, dtheta: np.ndarray) -> np.ndarray:
        if last:
            H, c, *screened = last.pop()
            rows = [block.rows(request) for block in full]
            A, lower, upper = (np.concatenate([r[i] for r in rows]) for i in range(3))
            Ax = A @ dtheta
            assert np.all(Ax >= lower - 1e-9) and np.all(Ax <= upper + 1e-9)
            x = minimiser(H, c, A, lower, upper)
            np.testing.assert_allclose(minimiser(H, c, *screened), x, rtol=0.0, atol=1e-12)
            finite = [np.isfinite(lo) | np.isfinite(up) for _, lo, up in (screened, (A, lower, upper))]
            rows_held.append((int(finite[0].sum()), int(finite[1].sum())))
        return accept(request, dtheta)

    rule.backend.solve = kept_solve  # type: ignore[method-assign]
    rule.stack.widen = counted_widen  # type: ignore[method-assign]
    rule.stack.accept = checked_accept  # type: ignore[method-assign]
    result = qpmp.planning.run_task(task, rule, loop)
    assert result.status is qpmp.Status.SUCCESS
    assert len(rows_held) > 500
    assert all(screened <= every for screened, every in rows_held)
    assert sum(screened < every for screened, every in rows_held) > len(rows_held) // 2
    assert widened[0] > 0


def test_widen_adds_the_rows_a_larger_step_might_break() -> None:
    """At binding steps of report_baxter_executable (arm and product near the workbench), the
    obstacle block screened for standing still writes few rows (pairs whose bound is below the
    safety distance); widened for a step of 0.002 rad per joint it adds rows, equal to those of a
    second block with its own cache, and for every pair it still leaves out that block's rows hold
    for the step; widened again for the same step it adds none."""
    task = qpmp.Task.load("report_baxter_executable")
    requests, solved = bench.requests(task, 0)
    opts = QpOptions()
    blocks = (default_blocks(task.robot, task.obstacles, opts, task.product) for _ in range(2))
    block, check = (next(b for b in made if isinstance(b, CollisionBlock)) for made in blocks)
    k = len(block.names)
    A, lower, upper = np.zeros((k, task.robot.n)), np.full(k, -np.inf), np.full(k, np.inf)
    step = np.full(task.robot.n, 0.002)
    added, left = 0, 0
    for request in [r for r, s in zip(requests, solved, strict=True) if s][::40]:
        A.fill(0.0)
        lower.fill(-np.inf)
        block.accept(request, np.zeros(task.robot.n))  # the guard's query here, as in a plan
        still = block.fill_screened(request, np.zeros(task.robot.n), A, lower, upper)
        wider = block.widen(request, step, A, lower, upper)
        if wider is None:
            continue
        added += len(wider) - len(still)
        C, lo, _ = check.rows(request)
        left_out = np.setdiff1d(np.flatnonzero(np.isfinite(lo)), wider)
        assert np.all(C[left_out] @ step >= lo[left_out])
        left += len(left_out)
        np.testing.assert_array_equal(C[wider], A[wider])
        assert block.widen(request, step, A, lower, upper) is None
    assert added > 0 and left > 0


def test_one_osqp_workspace_per_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    """One workspace, updated in place; set up again only to grow its slots (the rows with a finite
    side outgrew them), so the layouts it was set up with grow strictly."""
    layouts: list[int] = []
    calls = {"solve": 0}
    setup, solve = osqp.OSQP.setup, OsqpWorkspace.solve

    def counting_setup(self: osqp.OSQP, *args: Any, **kwargs: Any) -> Any:
        layouts.append(len(kwargs["l"]))
        return setup(self, *args, **kwargs)

    def counting_solve(self: OsqpWorkspace, *args: Any, **kwargs: Any) -> Any:
        calls["solve"] += 1
        return solve(self, *args, **kwargs)

    monkeypatch.setattr(osqp.OSQP, "setup", counting_setup)
    monkeypatch.setattr(OsqpWorkspace, "solve", counting_solve)
    task = qpmp.Task.load("report_elbow_direct")
    traj = qpmp.plan(task, method="qp")
    assert layouts and all(a < b for a, b in itertools.pairwise(layouts))
    assert layouts[-1] < len(QpStep.for_scene(task.robot, task.obstacles).stack.names)  # fewer than every row
    assert calls["solve"] - len(layouts) > 20  # the solves on a workspace updated in place
    assert traj.steps > calls["solve"]  # steps where no row binds skip the solver


@pytest.mark.parametrize("robot_name", ["elbow6", "baxter_left"])
def test_qp_step_is_the_bmatrix_step_when_no_row_binds(robot_name: str) -> None:
    robot = qpmp.Robot.load(robot_name)
    rng = np.random.default_rng(0)
    options = QpOptions(damping=1e-12, posture="none", limit_margin=0.0, self_collision=False)
    rule = QpStep.for_scene(robot, [], options)
    bmatrix = BMatrixStep(robot)
    for _ in range(20):
        q = rng.uniform(robot.lower + 0.3, robot.upper - 0.3)
        T = robot.fk(q)
        W = T.copy()
        W[:3, 3] += rng.normal(size=3) * 0.3
        W[:3, :3] = W[:3, :3] @ dq.rotation("z", rng.normal())
        request = StepRequest.toward(q, T, W, 0.01, 0.9, 0, dt=10.0)
        np.testing.assert_allclose(rule.step(request), bmatrix.step(request), atol=1e-6)


@pytest.mark.parametrize("weights", [{}, {"w_pos": 1e10}, {"w_rot": 1e-9}])
def test_unconstrained_step_is_the_stacked_least_squares_solution(weights: dict[str, Any]) -> None:
    """Away from every row the step is argmin |W E (J_s x - xi)|^2 + lam |x|^2 + mu |x - x_p|^2,
    solved here by numpy's lstsq on the stacked residual from J_s and J_2 as the report writes them;
    also with task weights ten orders apart, whose squared ratio the normal equations cannot hold
    (their Cholesky gave NaN steps with w_pos = 1e10)."""
    task = qpmp.Task.load("report_baxter")
    robot = task.robot
    opts = QpOptions(posture="ik", **weights)
    rng = np.random.default_rng(1)
    target = task.start + 0.1
    rule = QpStep.for_scene(robot, [], opts, None, [target])
    for _ in range(10):
        q = rng.uniform(robot.lower + 0.3, robot.upper - 0.3)
        T = robot.fk(q)
        W = T.copy()
        W[:3, 3] += rng.normal(size=3) * 0.2
        request = StepRequest.toward(q, T, W, 0.01, 0.9, 0, dt=10.0)
        xi = 0.9 * dq.jacobian_j2(request.gamma) @ request.delta_gamma
        E = np.block([[np.eye(3), -dq.skew(T[:3, 3])], [np.zeros((3, 3)), np.eye(3)]])
        w = np.diag([opts.w_pos] * 3 + [opts.w_rot] * 3)
        M = np.vstack(
            [w @ E @ robot.spatial_jacobian(q), np.sqrt(opts.damping) * np.eye(7), np.sqrt(0.1) * np.eye(7)]
        )
        b = np.concatenate([w @ E @ xi, np.zeros(7), np.sqrt(0.1) * 0.01 * (target - q)])
        expected = np.linalg.lstsq(M, b, rcond=None)[0]
        np.testing.assert_allclose(rule.step(request), expected, atol=1e-9)


def test_infeasible_rows_end_the_plan_naming_the_pair(elbow: qpmp.Robot) -> None:
    """A box 1 mm from the forearm, inside d_s, and steps too short (dt) to push out in time."""
    q0 = np.radians([3.0] * 6)
    pos, _ = elbow.geom_poses(q0)
    k = [g.name for g in elbow.collision_geoms].index("forearm")
    below = pos[k] - np.array([0.0, 0.0, 0.2])
    gap = CollisionChecker(elbow, [qpmp.Box(below, (0.1, 0.1, 0.1))]).distances(q0).distance[k]
    below[2] += gap - 0.001  # 1 mm under the forearm
    task = qpmp.Task(
        "elbow6",
        q0,
        [elbow.fk(np.radians([3.0, 3, 10, 3, 3, 3]))],
        obstacles=[qpmp.Box(below, (0.1, 0.1, 0.1), name="post")],
    )
    traj = qpmp.plan(task, method="qp", dt=1e-5)
    assert traj.status is qpmp.Status.INFEASIBLE
    assert "post" in traj.message


def test_start_in_collision_is_refused_with_the_pair(elbow: qpmp.Robot) -> None:
    q0 = np.radians([3.0] * 6)
    pos, _ = elbow.geom_poses(q0)
    k = [g.name for g in elbow.collision_geoms].index("forearm")
    task = qpmp.Task("elbow6", q0, [elbow.fk(q0)], obstacles=[qpmp.Box(pos[k], (0.1, 0.1, 0.1), name="post")])
    with pytest.raises(qpmp.JointError, match=r"forearm penetrates post"):
        qpmp.plan(task, method="qp")


@pytest.mark.parametrize("solver", ["daqp", "proxqp", "clarabel"])
def test_other_solvers_through_qpsolvers(solver: str) -> None:
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, method="qp", solver=solver)
    assert traj.status is qpmp.Status.SUCCESS
    assert_safe(qpmp.evaluate(traj, task))


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"d_safe": -0.1}, "d_safe"),
        ({"d_influence": 0.01}, "d_influence"),
        ({"gain": 0.0}, "gain"),
        ({"posture": "maybe"}, "posture"),
        ({"solver": "cplex"}, "solver"),
        ({"limit_margin": 5.0}, "limit_margin"),
        ({"fallback": "gurobi"}, "fallback"),
        ({"w_pos": 1e13}, "w_pos"),
        ({"escape_resolution": 1e-5}, "escape_resolution"),  # a motion check would never end
        ({"escape_resolution": 50.0}, "escape_resolution.*extent"),  # beyond the joint space
    ],
)
def test_bad_qp_options(options: dict, field: str) -> None:
    with pytest.raises(qpmp.OptionError, match=field):
        qpmp.plan(qpmp.Task.load("report_elbow"), method="qp", **options)


def test_an_arm_with_every_collision_shape_plans_valid_motions() -> None:
    """Sphere, capsule and box geoms on a model that is not shipped (a sphere geom crashed the
    obstacle checker's construction): both methods reach both waypoints carrying a product past
    a crate, the QP keeps its safety distance, and the evaluator (MuJoCo's distances) finds no
    penetration of any kind."""
    task = shapes_task(load_robot("shapes_arm"))
    for method in ("bmatrix", "qp"):
        traj = qpmp.plan(task, method=method)
        report = qpmp.evaluate(traj, task)
        assert traj.status is qpmp.Status.SUCCESS and report.valid, (method, traj.message)
        assert report.self_clearance > 0.0 and report.body_clearance > 0.0
    assert report.clearance >= 0.02 - 2e-4  # the QP's: the guard's band below d_safe

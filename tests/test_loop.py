"""Algorithm M (qpmp.planners.loop): requests, schedule, step budget, stall detection, records."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import qpmp
from qpmp import dualquat as dq
from qpmp.planners import LoopOptions, Schedule, Status, StepFailed, StepRequest, run


def test_request_toward_is_the_report_eq_3_1_target(robot: qpmp.Robot) -> None:
    """C = A (A* B)^tau from the dual quaternions directly; Δγ with C's quaternion in A's hemisphere."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(robot.lower, robot.upper) * 0.5
        T = robot.fk(q)
        W = robot.fk(rng.uniform(robot.lower, robot.upper) * 0.5)
        request = StepRequest.toward(q, T, W, 0.05, 0.9, 2, 0.02)
        A, B = dq.dq_from_matrix(T), dq.dq_from_matrix(W)
        C = dq.dq_mul(A, dq.dq_pow(dq.dq_mul(dq.dq_conj(A), B), 0.05))
        np.testing.assert_allclose(request.target, dq.dq_to_matrix(C), atol=1e-12)
        gA, gC = dq.gamma(A), dq.gamma(C)
        if gA[3:] @ gC[3:] < 0:
            gC[3:] = -gC[3:]
        np.testing.assert_allclose(request.delta_gamma, gC - gA, atol=1e-12)
        assert request.gamma[3:] @ (request.gamma[3:] + request.delta_gamma[3:]) > 0
        assert (request.tau, request.beta, request.segment, request.dt) == (0.05, 0.9, 2, 0.02)
        same = StepRequest.toward(q, T, B, 0.05, 0.9, 2, 0.02)  # the goal as a DQ
        np.testing.assert_allclose(same.delta_gamma, request.delta_gamma, rtol=0, atol=1e-15)


def test_request_toward_builds_what_the_constructor_builds(robot: qpmp.Robot) -> None:
    """toward fills the frozen dataclass's fields without its __init__: the same fields and values,
    still frozen, and dataclasses.replace works on it."""
    q = robot.lower * 0.3 + robot.upper * 0.2
    request = StepRequest.toward(q, robot.fk(q), robot.fk(0.9 * q), 0.05, 0.9, 1, 0.02)
    built = StepRequest(request.q, request.gamma, request.delta_gamma, request.target, 0.05, 0.9, 1, 0.02)
    assert vars(request).keys() == vars(built).keys() == {f.name for f in dataclasses.fields(StepRequest)}
    for name, value in vars(built).items():
        np.testing.assert_array_equal(getattr(request, name), value)
    assert request.blend == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        request.tau = 0.1  # type: ignore[misc]
    assert dataclasses.replace(request, tau=0.2).tau == request.replace(tau=0.2).tau == 0.2
    assert request.replace(blend=0.5).blend == 0.5 and request.blend == 1.0
    with pytest.raises(TypeError, match="no field"):
        request.replace(gama=request.gamma)


class Scripted:
    """A step rule that takes a fixed step, or raises."""

    def __init__(self, step: np.ndarray | None, binding: str = "") -> None:
        self._step = step
        self.binding = binding

    def step(self, request: StepRequest) -> np.ndarray:
        if self._step is None:
            raise StepFailed(Status.INFEASIBLE, "no admissible step")
        return self._step


def test_a_rule_that_stands_still_stalls_naming_what_binds(elbow: qpmp.Robot) -> None:
    task = qpmp.Task.load("report_elbow")
    options = LoopOptions(stall_time=0.2)
    result = run(elbow, task.start, task.waypoints, Scripted(np.zeros(6), "row X"), options)
    assert result.status is Status.STALLED
    assert len(result.q) == options.stall_window + 1
    assert "binding: row X" in result.message and "segment 0" in result.message


def test_a_rule_that_fails_ends_the_plan_with_its_status(elbow: qpmp.Robot) -> None:
    task = qpmp.Task.load("report_elbow")
    result = run(elbow, task.start, task.waypoints, Scripted(None), LoopOptions())
    assert result.status is Status.INFEASIBLE and "no admissible step" in result.message
    assert len(result.q) == 1


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_step_that_is_not_finite_ends_the_plan_before_it_is_recorded(elbow: qpmp.Robot, bad: float) -> None:
    """A rule's step with a NaN or an infinite entry (a singular solve) is a failure of the step,
    named, and no row of it is kept: the plan ends on the last finite configuration."""

    class GoesBad:
        def __init__(self) -> None:
            self.calls = 0

        def step(self, request: StepRequest) -> np.ndarray:
            self.calls += 1
            return np.full(6, 1e-3) if self.calls <= 5 else np.array([0.0, bad, 0, 0, 0, 0])

    task = qpmp.Task.load("report_elbow")
    result = run(elbow, task.start, task.waypoints, GoesBad(), LoopOptions())
    assert result.status is Status.INFEASIBLE and "not finite" in result.message
    assert len(result.q) == 6 and np.isfinite(result.q).all() and np.isfinite(result.poses).all()
    np.testing.assert_allclose(result.q[-1], task.start + 5e-3, atol=1e-15)
    assert len(result.tau) == len(result.q)


def test_a_stall_time_beyond_the_budget_leaves_the_budget_to_end_the_segment(elbow: qpmp.Robot) -> None:
    """A stall window longer than the step budget never ends a segment first (and 1e308 s is no
    overflow): the budget does, after max_steps steps."""
    task = qpmp.Task.load("report_elbow")
    options = LoopOptions(stall_time=1e308, max_steps=40)
    assert options.stall_window == 41
    result = run(elbow, task.start, task.waypoints, Scripted(np.zeros(6)), options)
    assert result.status is Status.STEP_BUDGET and len(result.q) == 41


def test_schedule_switches_near_the_goal() -> None:
    s = Schedule()
    assert s(0.2) == (0.01, 1.0) and s(0.05) == (0.05, 0.9)
    assert Schedule.constant(0.02, 0.5)(0.0) == (0.02, 0.5)


@pytest.mark.parametrize("robot_name", ["elbow6", "baxter_left"])
def test_unreachable_waypoint_ends_without_success_inside_the_budget(robot_name: str) -> None:
    start = np.radians([3.0] * 6) if robot_name == "elbow6" else np.radians([5.0] * 7)
    far = dq.pose(np.eye(3), [3.0, 0.0, 0.8])
    traj = qpmp.plan(qpmp.Task(robot_name, start, [far]), max_steps=400)
    assert traj.status is not qpmp.Status.SUCCESS
    assert traj.steps <= 400
    assert "segment 0" in traj.message


def test_budget_exhaustion_is_reported() -> None:
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, max_steps=50)
    assert traj.status is qpmp.Status.STEP_BUDGET
    assert traj.steps == 50


def test_every_step_is_recorded() -> None:
    task = qpmp.Task.load("report_baxter")
    traj = qpmp.plan(task, method="bmatrix")
    m = traj.steps
    assert traj.q.shape == (m + 1, 7) and traj.poses.shape == (m + 1, 4, 4)
    assert traj.theta.shape == (7, m + 1)
    np.testing.assert_allclose(traj.t, 0.01 * np.arange(m + 1))
    assert np.all(np.diff(traj.segment) >= 0) and traj.segment[-1] == 3
    assert np.all(np.isfinite(traj.tau[:-1])) and np.isnan(traj.tau[-1])
    near = traj.d[:-1] < 0.1
    np.testing.assert_array_equal(traj.tau[:-1][near], 0.05)
    np.testing.assert_array_equal(traj.beta[:-1][~near], 1.0)
    for i in (0, m // 2, m):
        np.testing.assert_allclose(traj.poses[i], task.robot.fk(traj.q[i]), atol=1e-15)


def test_constant_schedule_option() -> None:
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, schedule=qpmp.Schedule.constant(0.02, 1.0))
    assert traj.status is qpmp.Status.SUCCESS
    np.testing.assert_array_equal(traj.tau[:-1], 0.02)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"tau": 0.0}, "tau"),
        ({"tau": 1.5}, "tau"),
        ({"beta": -0.1}, "beta"),
        ({"max_steps": 0}, "max_steps"),
        ({"dt": -0.01}, "dt"),
        ({"dt": 1.5}, "dt"),  # more than a second a step
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_options_are_option_errors(options: dict, field: str) -> None:
    with pytest.raises(qpmp.OptionError, match=field):
        qpmp.plan(qpmp.Task.load("report_elbow"), **options)

"""Algorithm M with the report's B-matrix update on the report's two tasks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import qpmp
from qpmp import dualquat as dq
from qpmp.planners import BMatrixOptions, BMatrixStep, StepRequest
from qpmp.reference import REPORTED
from tests.conftest import fd_spatial_jacobian

REPORTED_STEPS = {task: steps for task, (_, steps) in REPORTED.items()}  # Tables 4.1, 4.2


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[qpmp.Task, qpmp.Trajectory, qpmp.Report]]:
    out = {}
    for name in REPORTED_STEPS:
        task = qpmp.Task.load(name)
        traj = qpmp.plan(task, method="bmatrix", via_steps=0)  # the report's method, plain switch
        out[name] = (task, traj, qpmp.evaluate(traj, task))
    return out


@pytest.mark.parametrize("name", list(REPORTED_STEPS))
def test_report_task_succeeds_with_table_3_1_at_every_segment(runs: dict, name: str) -> None:
    task, traj, report = runs[name]
    assert traj.status is qpmp.Status.SUCCESS
    for k, row in enumerate(traj.segment_ends()):
        d, phi = dq.pose_distance(task.robot.fk(traj.q[row]), task.waypoints[k])
        assert d < 0.01 and phi < 0.01
    assert report.all_reached
    # the step counts of the report's Tables 4.1 / 4.2, within 2 % (Baxter: other model, other tool frame)
    assert traj.steps == pytest.approx(REPORTED_STEPS[name], rel=0.02)


def test_baxter_ends_at_the_inclined_orientation(runs: dict) -> None:
    task, traj, _ = runs["report_baxter"]
    R_m = (
        Rotation.from_euler("y", 45, degrees=True).as_matrix()
        @ Rotation.from_euler("z", 45, degrees=True).as_matrix()
    )
    target = np.eye(4)
    target[:3, :3] = R_m
    target[:3, 3] = task.waypoints[-1][:3, 3]
    assert dq.pose_distance(traj.poses[-1], target)[1] < 0.01


def line_deviation(traj: qpmp.Trajectory, task: qpmp.Task) -> list[float]:
    """Largest distance of the tool from the line (segment start -> waypoint), per segment."""
    starts = [0, *traj.segment_ends()]
    out = []
    for k, W in enumerate(task.waypoints):
        a, b = traj.poses[starts[k], :3, 3], W[:3, 3]
        u = (b - a) / np.linalg.norm(b - a)
        P = traj.poses[starts[k] : starts[k + 1] + 1, :3, 3] - a
        out.append(float(np.linalg.norm(P - np.outer(P @ u, u), axis=1).max()))
    return out


def drift(traj: qpmp.Trajectory) -> float:
    R0 = traj.poses[0, :3, :3]
    return max(Rotation.from_matrix(R0.T @ T[:3, :3]).magnitude() for T in traj.poses)


def test_elbow_holds_r0_on_straight_lines_when_the_step_is_fine() -> None:
    """The report's check (Section 4.1) to 1e-3 rad and 1 mm, at tau = 0.0008.

    The Euler update adds a second-order orientation error every step and ScLERP corrects only
    the fraction tau of it, so the drift scales with tau: see the next test for tau = 0.01.
    """
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, tau=0.0008, near_tau=0.004, max_steps=20000)
    assert traj.status is qpmp.Status.SUCCESS
    assert drift(traj) <= 1e-3
    assert max(line_deviation(traj, task)) <= 1e-3
    report = qpmp.evaluate(traj, task)
    assert report.orientation_drift == pytest.approx(drift(traj), abs=1e-9)


def test_elbow_drift_at_the_report_settings_is_a_discretisation_error(runs: dict) -> None:
    """At tau = 0.01 (the report's) the orientation drifts 0.012 rad and the first segment bows 4 cm."""
    task, traj, report = runs["report_elbow"]
    assert 5e-3 < drift(traj) < 0.02
    assert report.orientation_drift == pytest.approx(drift(traj), abs=1e-9)
    deviations = line_deviation(traj, task)
    assert deviations[0] > 0.01  # the near-singular 3-degree start makes a 0.76 rad first step
    assert max(deviations[1:]) < 0.005


def test_one_step_is_the_pseudo_inverse_of_j_s_times_j_2(robot: qpmp.Robot) -> None:
    """dtheta = beta J_s^+ J_2 dgamma, J_s from finite differences, J_2 written out here."""
    rng = np.random.default_rng(0)
    rule = BMatrixStep(robot)
    for _ in range(5):
        q = rng.uniform(robot.lower, robot.upper) * 0.5
        T = robot.fk(q)
        g = dq.gamma(dq.dq_from_matrix(T))
        p, (q0, q1, q2, q3) = g[:3], g[3:]
        J1 = np.array([[-q1, q0, -q3, q2], [-q2, q3, q0, -q1], [-q3, -q2, q1, q0]])
        phat = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
        J2 = np.block([[np.eye(3), 2 * phat @ J1], [np.zeros((3, 3)), 2 * J1]])
        dgamma = rng.normal(size=7) * 1e-3
        beta = 0.9
        expected = beta * np.linalg.pinv(fd_spatial_jacobian(robot, q)) @ J2 @ dgamma
        request = StepRequest(q, g, dgamma, T, 0.01, beta, 0)
        np.testing.assert_allclose(rule.step(request), expected, atol=1e-8)


def test_a_step_from_zero_on_the_elbow_is_singular(elbow: qpmp.Robot) -> None:
    q = np.zeros(6)
    T = elbow.fk(q)
    g = dq.gamma(dq.dq_from_matrix(T))
    request = StepRequest(q, g, np.full(7, 1e-3), T, 0.01, 1.0, 0)
    with pytest.raises(qpmp.SingularityError, match="3 degrees"):
        BMatrixStep(elbow).step(request)
    task = qpmp.Task("elbow6", q, [qpmp.Task.load("report_elbow").waypoints[0]])
    with pytest.raises(qpmp.SingularityError, match=r"q = \[0\.0"):
        qpmp.plan(task)


def test_damped_variant_steps_through_the_singular_start() -> None:
    task = qpmp.Task("elbow6", np.zeros(6), [qpmp.Task.load("report_elbow").waypoints[1]])
    traj = qpmp.plan(task, damping=0.0025)
    assert traj.status is qpmp.Status.SUCCESS


@pytest.mark.parametrize("damping", [1e-4, 1e-2, 0.3])
def test_damping_is_the_weight_of_the_step_norm(robot: qpmp.Robot, damping: float) -> None:
    """Δθ = argmin |J_s Δθ - β J_2 Δγ|² + λ |Δθ|², solved by lstsq on the stacked residual
    [J_s; √λ I] with J_s from finite differences: λ = damping, not its square."""
    rng = np.random.default_rng(5)
    rule = BMatrixStep(robot, BMatrixOptions(damping=damping))
    for _ in range(5):
        q = rng.uniform(robot.lower, robot.upper) * 0.5
        T = robot.fk(q)
        request = StepRequest.toward(q, T, robot.fk(q + rng.normal(size=robot.n) * 0.2), 0.05, 0.9, 0)
        xi = 0.9 * dq.jacobian_j2(request.gamma) @ request.delta_gamma
        M = np.vstack([fd_spatial_jacobian(robot, q), np.sqrt(damping) * np.eye(robot.n)])
        expected = np.linalg.lstsq(M, np.concatenate([xi, np.zeros(robot.n)]), rcond=None)[0]
        np.testing.assert_allclose(rule.step(request), expected, atol=1e-7)

"""The evaluator catches collisions, limit and speed violations, and measures switch jumps."""

from __future__ import annotations

import numpy as np
import pytest

import qpmp
from qpmp.collision import CollisionChecker


def elbow_task(obstacles: list[qpmp.Box] | None = None) -> qpmp.Task:
    return qpmp.Task(
        "elbow6",
        np.radians([3.0] * 6),
        [qpmp.Task.load("report_elbow").waypoints[0]],
        obstacles=obstacles or [],
    )


def test_a_path_through_an_obstacle_has_negative_clearance(elbow: qpmp.Robot) -> None:
    """Swing j1 so the forearm sweeps through a box standing in its way."""
    path = np.tile(np.radians([3.0] * 6), (21, 1))
    path[:, 0] = np.linspace(-0.6, 0.6, 21)
    # a 10 cm cube where the forearm's middle passes at j1 = 0
    pos, _ = elbow.geom_poses(np.r_[0.0, path[0, 1:]])
    forearm = [g.name for g in elbow.collision_geoms].index("forearm")
    box = qpmp.Box(pos[forearm], (0.1, 0.1, 0.1), name="post")
    task = elbow_task([box])
    report = qpmp.evaluate(qpmp.Trajectory.from_joint_path(elbow, path), task)
    assert report.clearance < -0.02
    assert report.clearance_pair[1] == "post"
    assert report.clearance_per_link["forearm"] < -0.02
    assert report.penetrating_rows > 0
    assert 5 <= report.clearance_row <= 15
    # the ends of the swing are clear of the post: FCL agrees with MuJoCo's verdict there
    checker = CollisionChecker(elbow, [box])
    assert checker.distances(path[0]).min_distance() > 0.0
    assert checker.distances(path[10]).min_distance() < 0.0


def test_a_path_outside_the_joint_limits_is_a_violation(baxter: qpmp.Robot) -> None:
    path = np.tile(np.radians([5.0] * 7), (5, 1))
    path[2, 3] = -0.3  # left_e1 below its -0.05 limit by 0.25
    path[3, 1] = 1.2  # left_s1 above its 1.047 limit by 0.153
    task = qpmp.Task("baxter_left", path[0], [baxter.fk(path[0])])
    report = qpmp.evaluate(qpmp.Trajectory.from_joint_path(baxter, path, dt=0.1), task)
    assert report.joint_limit_violations == 2
    assert report.joint_limit_worst == pytest.approx(0.25)
    assert report.joint_limit_worst_joint == "left_e1"
    assert report.joint_limit_excess["left_s1"] == pytest.approx(0.153)


def test_implied_speeds_against_the_limits(elbow: qpmp.Robot) -> None:
    path = np.tile(np.radians([3.0] * 6), (4, 1))
    path[2:, 2] += 0.05  # one step of 0.05 rad on j3 at dt = 0.01: 5 rad/s against 2 rad/s
    report = qpmp.evaluate(qpmp.Trajectory.from_joint_path(elbow, path, dt=0.01), elbow_task())
    assert report.peak_speed["j3"] == pytest.approx(5.0)
    assert report.speed_ratio == pytest.approx(2.5)
    assert report.velocity_violations == 1
    slow = qpmp.evaluate(qpmp.Trajectory.from_joint_path(elbow, path, dt=0.1), elbow_task())
    assert slow.velocity_violations == 0 and slow.speed_ratio == pytest.approx(0.25)


def test_switch_jump_is_measured_at_the_segment_change(elbow: qpmp.Robot) -> None:
    steps = np.array([0.01, 0.01, 0.01, 0.002, 0.03, 0.01, 0.01])  # segment switch before the 0.03 step
    path = np.radians([3.0] * 6) + np.outer(np.r_[0.0, np.cumsum(steps)], np.eye(6)[1])
    segment = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    traj = qpmp.Trajectory.from_joint_path(elbow, path, segment=segment)
    T1 = elbow.fk(path[4])
    task = qpmp.Task("elbow6", path[0], [T1, elbow.fk(path[-1])])
    report = qpmp.evaluate(traj, task)
    (jump,) = report.switch_jumps
    assert jump.row == 4
    assert jump.step_before == pytest.approx(0.002) and jump.step_after == pytest.approx(0.03)
    assert report.median_step == pytest.approx(0.01)
    assert jump.ratio_to_median == pytest.approx(3.0)
    assert report.waypoints[0].position_error == pytest.approx(0.0, abs=1e-12)


def test_report_shows_the_baxter_limit_finding() -> None:
    """The report's method leaves Baxter's e1 range [-0.05, 2.618] far behind (about -1.8 rad)."""
    task = qpmp.Task.load("report_baxter")
    report = qpmp.evaluate(qpmp.plan(task), task)
    assert report.joint_limit_worst_joint == "left_e1"
    assert report.joint_limit_worst > 1.5
    assert report.as_dict()["joint_limit_violations"] == report.joint_limit_violations > 100

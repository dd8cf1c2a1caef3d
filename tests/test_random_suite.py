"""Seeded random tasks on both robots: the QP method (with its escape) never penetrates anything,
never leaves its limits, and nearly always ends valid."""

from __future__ import annotations

import collections
from typing import Any

import numpy as np

import qpmp
from qpmp.planners.qp import QpOptions
from qpmp.random_tasks import random_tasks

SUITE_OPTIONS: dict[str, Any] = {
    "max_steps": 200,
    "dt": 0.02,
    "stall_time": 0.5,
    "tau": 0.05,
    "near_tau": 0.2,
}


TASKS = 60


def test_random_tasks_are_safe_and_valid() -> None:
    statuses: collections.Counter[tuple[str, str]] = collections.Counter()
    clearances = []
    valid = 0
    escapes = QpOptions().max_escapes
    for task in random_tasks(("elbow6", "baxter_left"), TASKS, seed=2024):
        traj = qpmp.plan(task, method="qp", **SUITE_OPTIONS)
        report = qpmp.evaluate(traj, task)
        assert isinstance(traj.status, qpmp.Status)
        qp_rows = traj.steps - int(traj.escape_rows.sum())
        assert qp_rows <= len(task.waypoints) * SUITE_OPTIONS["max_steps"] * (1 + escapes)
        assert report.penetrating_rows == 0, task.name
        assert report.own_penetrating_rows == 0, (
            task.name,
            report.self_clearance_pair,
            report.body_clearance_pair,
        )
        assert report.clearance >= QpOptions().d_safe - 1e-3, (task.name, report.clearance_pair)
        assert report.joint_limit_violations == 0, task.name
        assert report.velocity_violations == 0, task.name
        if traj.status is qpmp.Status.SUCCESS:
            assert report.all_reached and report.valid
        valid += report.valid
        statuses[(task.robot.name, traj.status.name)] += 1
        clearances.append(report.clearance)
    assert sum(statuses.values()) == TASKS
    # the obstacles really are in the way: many plans come within the influence distance
    assert np.mean(np.array(clearances) < QpOptions().d_influence) > 0.3
    assert valid >= 0.85 * TASKS, statuses

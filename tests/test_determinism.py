"""The same task and options give the same trajectory, bit for bit."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import qpmp


@pytest.mark.parametrize("name", ["report_baxter", "report_elbow_direct"])
@pytest.mark.parametrize("method", ["bmatrix", "qp"])
def test_identical_trajectories(name: str, method: str) -> None:
    first = qpmp.plan(qpmp.Task.load(name), method=method)
    second = qpmp.plan(qpmp.Task.load(name), method=method)
    assert first.status is second.status and first.message == second.message
    for field in ("q", "poses", "t", "segment", "d", "phi", "tau", "beta"):
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field))
    assert first.options == second.options
    assert first.escapes == second.escapes


def test_a_plan_with_an_escape_does_not_depend_on_what_ran_before() -> None:
    """OMPL's generator is re-seeded for every escape: another plan with escapes in between (which
    draws from it) leaves the next plan unchanged."""
    task = qpmp.Task.load("report_elbow_direct")
    first = qpmp.plan(task, method="qp")
    assert first.escapes
    qpmp.plan(task, method="qp", escape_seed=11)
    again = qpmp.plan(task, method="qp")
    np.testing.assert_array_equal(first.q, again.q)
    assert first.escapes == again.escapes


def test_each_thread_has_its_own_kinematics() -> None:
    """One robot in two threads: each thread's forward kinematics leaves the other's as it was
    (one MuJoCo data for both would give the last thread's pose to both)."""
    import threading

    robot = qpmp.Robot.load("baxter_left")
    q1, q2 = np.zeros(robot.n), np.full(robot.n, 0.3)
    expected = {1: robot.fk(q1), 2: robot.fk(q2)}
    set_up, read = threading.Barrier(2), threading.Barrier(2)
    seen: dict[int, np.ndarray] = {}

    def worker(k: int, q: np.ndarray) -> None:
        robot.forward(q)
        set_up.wait()  # both threads have set their configuration before either reads
        seen[k] = np.array(robot.data.site_xpos[robot.tool_site])
        read.wait()

    threads = [threading.Thread(target=worker, args=(k, q)) for k, q in ((1, q1), (2, q2))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in (1, 2):
        np.testing.assert_array_equal(seen[k], expected[k][:3, 3])
    assert robot.data is robot.data and not np.array_equal(seen[1], seen[2])


def test_plans_in_threads_are_the_plans_made_alone() -> None:
    """Random tasks share their robot; planned two at a time in threads (the QP with its escape,
    whose OMPL generator is one for the process) they give the plans made one by one, bit for bit.
    Before each thread had its own MuJoCo data, one plan in four of these differed (one ended
    INFEASIBLE)."""
    from concurrent.futures import ThreadPoolExecutor

    from qpmp.methods import POSTURE_CACHE
    from qpmp.random_tasks import random_tasks

    options: dict[str, Any] = {"dt": 0.02, "max_steps": 200, "near_tau": 0.2, "stall_time": 0.5, "tau": 0.05}
    tasks = list(random_tasks(("elbow6", "baxter_left"), 6, seed=7, boxes=(1, 5), waypoints=(1, 3)))
    alone = [qpmp.plan(task, "qp", **options) for task in tasks]
    assert any(traj.escapes for traj in alone)
    POSTURE_CACHE.clear()  # the IK posture targets computed in the threads too
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(lambda task: qpmp.plan(task, "qp", **options), tasks))
    for a, b in zip(alone, together, strict=True):
        assert a.status is b.status and a.message == b.message
        np.testing.assert_array_equal(a.q, b.q)
        assert a.escapes == b.escapes


def test_a_pickled_task_plans_the_same() -> None:
    """Tasks go to other processes pickled (a process pool's arguments): the copy, robot included,
    gives the same plan bit for bit, and its robot's kinematics are its own."""
    import pickle

    task = qpmp.Task.load("report_elbow_direct")
    copy = pickle.loads(pickle.dumps(task))
    assert copy.robot is not task.robot and copy.robot.data is not task.robot.data
    first, again = qpmp.plan(task, "qp"), qpmp.plan(copy, "qp")
    np.testing.assert_array_equal(first.q, again.q)
    assert first.escapes == again.escapes and first.status is again.status

"""Scene families: tasks are what their labels say."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import qpmp
from qpmp.planners.analytic_ik import elbow_ik
from qpmp.planners.escape import StateValidity, path_exists
from qpmp.scene_families import FAMILIES, family_task, family_tasks


@pytest.mark.parametrize("family", FAMILIES)
def test_families_are_reproducible_and_start_clear(family: str) -> None:
    robot = qpmp.Robot.load("baxter_left")
    a = family_task(robot, family, np.random.default_rng(3), "a")
    b = family_task(robot, family, np.random.default_rng(3), "a")
    assert a.task == b.task and a.family == family and a.feasible
    check = StateValidity(robot, a.task.obstacles, None, 0.02, 0.01, 0.02)
    assert check.valid(a.task.start, False)


def test_feasible_elbow_waypoints_have_a_valid_ik_and_blocked_ones_none() -> None:
    """Checked with the closed-form IK (every solution), independently of the generator's witness."""
    generated = family_tasks(("elbow6",), FAMILIES[1:], 16, seed=5, infeasible_share=0.5)
    tasks = list(itertools.islice(generated, 16))
    assert {g.feasible for g in tasks} == {True, False}
    for g in tasks:
        robot = g.task.robot
        check = StateValidity(robot, g.task.obstacles, None, 0.02, 0.01, 0.02)
        solvable = [
            any(check.valid(q, False) for q in elbow_ik(robot, W) if robot.within_limits(q, tol=-0.02))
            for W in g.task.waypoints
        ]
        assert all(solvable) == g.feasible, (g.task.name, solvable)


def test_feasible_elbow_tasks_have_a_path_through_every_waypoint() -> None:
    """Not only an IK solution per waypoint: RRT-Connect joins the start to a valid closed-form IK
    solution of each waypoint in turn (the solutions, not the generator's witnesses). Before the
    generator witnessed paths, tasks 0 and 2 of these had no path to their first waypoint."""
    for g in itertools.islice(family_tasks(("elbow6",), ("table",), 3, seed=0), 3):
        robot = g.task.robot
        check = StateValidity(robot, g.task.obstacles, None, 0.02, 0.01, 0.02)
        reached = [g.task.start]
        for k, W in enumerate(g.task.waypoints):
            solutions = [q for q in elbow_ik(robot, W) if robot.within_limits(q, tol=-0.02)]
            goals = [q for q in solutions if check.valid(q, False)]
            reached = [q for q in goals if any(path_exists(check, r, q, k, 40_000) for r in reached)]
            assert reached, (g.task.name, k)


def test_structures_surround_the_target() -> None:
    robot = qpmp.Robot.load("elbow6")
    shelf = family_task(robot, "shelf", np.random.default_rng(1), "s").task
    names = qpmp.scene.obstacle_names(shelf.obstacles)
    assert len([n for n in names if n.startswith("shelf_")]) == 7
    p = shelf.waypoints[0][:3, 3]
    lo = np.min([b.lower for b in shelf.obstacles], axis=0)
    hi = np.max([b.upper for b in shelf.obstacles], axis=0)
    assert np.all(p > lo) and np.all(p < hi)  # the target is inside the shelf unit's bounds
    table = family_task(robot, "table", np.random.default_rng(1), "t").task
    top = next(b for b in table.obstacles if b.name == "table_top")
    assert table.waypoints[0][2, 3] < top.lower[2]  # under the table top

"""IK posture targets (qpmp.planners.ik): poses reached by FK, limits and clearance kept, least-time chain."""

from __future__ import annotations

import mink
import numpy as np

import qpmp
from qpmp import dualquat as dq
from qpmp.planners.ik import IkSolver, _cheapest_chain, posture_targets
from qpmp.planners.limits import FclCollisionLimit, JointPositionLimit
from qpmp.self_collision import SelfCollisionChecker


def test_ik_reaches_poses_of_random_configurations(robot: qpmp.Robot) -> None:
    rng = np.random.default_rng(6)
    ik = IkSolver(robot, margin=0.02)
    solved = 0
    for _ in range(10):
        goal = robot.fk(rng.uniform(robot.lower + 0.1, robot.upper - 0.1))
        for _ in range(10):  # several seeds, as posture_targets does
            q = ik.solve(goal, rng.uniform(robot.lower + 0.02, robot.upper - 0.02))
            if q is not None:
                break
        if q is None:
            continue
        solved += 1
        d, phi = dq.pose_distance(robot.fk(q), goal)
        assert d < 1e-6 and phi < 1e-6
        assert robot.within_limits(q, tol=-0.02 + 1e-9)
    assert solved >= 8


def test_an_ik_step_is_mink_solve_ik_with_daqp(robot: qpmp.Robot) -> None:
    """IkSolver's step (mink's problem assembled from the task's residual and handed to DAQP
    directly) is, bit for bit, what ``mink.solve_ik(..., solver="daqp")`` returns, away from the
    limits and against them, and with a collision-aware IK's extra rows; the residual's error has
    the task error's norm, bit for bit (the solver's stopping test reads it)."""
    task = qpmp.Task.load("report_baxter" if robot.name == "baxter_left" else "report_elbow")
    rng = np.random.default_rng(3)
    for limits in ((), (FclCollisionLimit(robot, task.obstacles),)):
        ik = IkSolver(robot, margin=0.02, limits=limits)
        for k in range(20):
            seed = rng.uniform(robot.lower + 0.02, robot.upper - 0.02)
            if k % 4 == 0:  # a seed on its margin: the limit rows bind
                seed[k % robot.n] = robot.upper[k % robot.n] - 0.02
            ik._task.set_target(mink.SE3.from_matrix(robot.fk(rng.uniform(robot.lower, robot.upper))))
            ik._config.update(q=seed)
            jacobian, error, mu = ik._task.compute_qp_residual(ik._config)
            assert np.linalg.norm(error) == np.linalg.norm(ik._task.compute_error(ik._config))
            step = ik._step(jacobian, error, mu)
            try:
                reference = mink.solve_ik(
                    ik._config,
                    [ik._task],
                    dt=1.0,
                    solver="daqp",
                    damping=1e-9,
                    limits=[JointPositionLimit(robot, 0.02), *limits],  # (mink's rows for IkSolver's)
                )
            except mink.NoSolutionFound:
                assert step is None
                continue
            assert step is not None
            np.testing.assert_array_equal(step, reference)


def test_posture_targets_are_valid_solutions_of_the_report_task() -> None:
    task = qpmp.Task.load("report_baxter")
    checker = qpmp.CollisionChecker(task.robot, task.obstacles)
    carrying = [False] * len(task.waypoints)
    own = SelfCollisionChecker(task.robot)

    def clear(q: np.ndarray, carry: bool) -> bool:  # obstacles at 0.02 m, own body at 0.01 m
        return checker.distances(q).min_distance() >= 0.02 and own.distances(q).min_distance() >= 0.01

    targets = posture_targets(task.robot, task.start, task.waypoints, clear, carrying, 0.02)
    assert len(targets) == len(task.waypoints) and all(t is not None for t in targets)
    for target, W in zip(targets, task.waypoints, strict=True):
        assert target is not None
        d, phi = dq.pose_distance(task.robot.fk(target), W)
        assert d < 1e-6 and phi < 1e-6
        assert checker.distances(target).min_distance() >= 0.02
        assert own.distances(target).min_distance() >= 0.01


def test_cheapest_chain_is_the_least_time_path() -> None:
    """Two layers of two candidates: the chain 0 -> b1 -> c0 costs 1 + 1, every other more."""
    vmax = np.ones(1)
    start = np.zeros(1)
    layers = [[np.array([3.0]), np.array([1.0])], [np.array([2.0]), np.array([-4.0])]]
    chain = _cheapest_chain(start, layers, vmax)
    assert [float(c[0]) for c in chain if c is not None] == [1.0, 2.0]
    assert _cheapest_chain(start, [[], [np.array([5.0])]], vmax)[0] is None

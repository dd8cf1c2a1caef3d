"""The elbow arm's closed-form IK against its forward kinematics."""

from __future__ import annotations

import numpy as np

import qpmp
from qpmp.planners.analytic_ik import elbow_ik


def test_every_random_configuration_is_among_the_solutions_of_its_pose(elbow: qpmp.Robot) -> None:
    rng = np.random.default_rng(0)
    counts = []
    for _ in range(300):
        q = rng.uniform(elbow.lower, elbow.upper)
        T = elbow.fk(q)
        solutions = elbow_ik(elbow, T)
        assert any(np.abs(s - q).max() < 1e-6 for s in solutions)
        for s in solutions:
            np.testing.assert_allclose(elbow.fk(s), T, atol=1e-9)
            assert elbow.within_limits(s)
        counts.append(len(solutions))
    assert max(counts) == 8  # both shoulders, both elbows, both wrists


def test_a_pose_out_of_reach_has_no_solution(elbow: qpmp.Robot) -> None:
    T = np.eye(4)
    T[:3, 3] = [2.5, 0.0, 0.8]
    assert elbow_ik(elbow, T) == []

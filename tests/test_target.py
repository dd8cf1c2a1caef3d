"""The loop's scalar per-step target (qpmp.planners.target) against the dual-quaternion library:
the ScLERP target, Δγ with the hemisphere choice, and the stop criteria, to rounding."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qpmp import dualquat as dq
from qpmp.planners.target import ScrewTarget


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _cases(count: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Random pose pairs: unrelated rotations, rotations from 1e-9 rad to 3 rad apart (the series
    branches near 0), rotations near π (the shorter-screw flip), pure translations and rotations."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        R1 = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
        kind = k % 5
        if kind == 0:
            R2 = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
        elif kind == 1:
            R2 = R1 @ Rotation.from_rotvec(rng.normal(size=3) * 10 ** rng.uniform(-9, 0.4)).as_matrix()
        elif kind == 2:
            axis = rng.normal(size=3)
            R2 = (
                R1
                @ Rotation.from_rotvec(
                    axis / np.linalg.norm(axis) * (np.pi - 10 ** rng.uniform(-8, -1))
                ).as_matrix()
            )
        else:
            R2 = R1
        p1 = rng.normal(size=3)
        p2 = p1 if kind == 4 else p1 + rng.normal(size=3) * 10 ** rng.uniform(-6, 0)
        out.append((_pose(R1, p1), _pose(R2, p2), float(rng.uniform(0.0, 1.0))))
    return out


@pytest.mark.parametrize(("A", "W", "tau"), _cases(400))
def test_step_target_matches_the_dual_quaternion_library(A: np.ndarray, W: np.ndarray, tau: float) -> None:
    DA, DB = dq.dq_from_matrix(A), dq.dq_from_matrix(W)
    C = dq.sclerp(DA, DB, tau)
    gA, gC = dq.gamma(DA), dq.gamma(C)
    if gC[3:] @ gA[3:] < 0.0:
        gC[3:] *= -1.0
    gamma_a, delta, target = ScrewTarget(W).step_target(A, tau)
    np.testing.assert_allclose(gamma_a, gA, rtol=0, atol=1e-14)
    np.testing.assert_allclose(delta, gC - gA, rtol=0, atol=1e-13)
    np.testing.assert_allclose(target, dq.dq_to_matrix(C), rtol=0, atol=1e-13)
    d, phi = ScrewTarget(W).distance(A)
    np.testing.assert_allclose((d, phi), dq.pose_distance(A, W), rtol=0, atol=1e-15)


def test_ends_and_memo() -> None:
    A, W, _ = _cases(1, seed=3)[0]
    target = ScrewTarget(W)
    _, delta0, C0 = target.step_target(A, 0.0)
    np.testing.assert_allclose(delta0, 0.0, atol=1e-15)
    np.testing.assert_allclose(C0, A, atol=1e-14)
    _, _, C1 = target.step_target(A, 1.0)
    np.testing.assert_allclose(C1, W, atol=1e-13)
    # the pose's quaternion and position are kept for the same pose only, even one changed in place
    d_before = target.distance(A)[0]
    A[:3, 3] += 0.1
    assert target.distance(A)[0] == pytest.approx(np.linalg.norm(A[:3, 3] - W[:3, 3]), abs=1e-15)
    assert target.distance(A)[0] != d_before

"""The loop's scalar per-step target (qpmp.planners.target) against the dual-quaternion library:
the ScLERP target, Δγ with the hemisphere choice, and the stop criteria, to rounding."""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qpmp import dualquat as dq
from qpmp.planners.target import ScrewTarget, screw_step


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


def _small_turns(count: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Pose pairs turned by 1e-3 to 3e-2 rad (just above the series switch) over a metre or so."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        R1 = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
        axis = rng.normal(size=3)
        turn = axis / np.linalg.norm(axis) * 10 ** rng.uniform(-3.0, -1.5)
        p1 = rng.normal(size=3)
        W = _pose(R1 @ Rotation.from_rotvec(turn).as_matrix(), p1 + rng.normal(size=3))
        out.append((_pose(R1, p1), W, float(rng.uniform(0.3, 1.0))))
    return out


def _screw_step_50_digits(A: np.ndarray, W: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """:math:`r_C` and :math:`p_C - p_A` of :math:`C = A (A^* B)^\\tau`, by the log and the exp of
    :math:`A^* B` in :math:`A`'s frame (Eq. 3.1 as :mod:`qpmp.dualquat` reads it), in 50-digit
    arithmetic from the poses' quaternions."""
    mp.mp.dps = 50

    def mul(a: tuple, b: tuple) -> tuple:
        aw, ax, ay, az = a
        bw, bx, by, bz = b
        return (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        )

    def conj(a: tuple) -> tuple:
        return (a[0], -a[1], -a[2], -a[3])

    def rotate(r: tuple, v: tuple) -> tuple:
        return mul(mul(r, (0, *v)), conj(r))[1:]

    def cross(a: tuple, b: tuple) -> tuple:
        return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])

    def unit(a: np.ndarray) -> tuple:
        v = [mp.mpf(float(c)) for c in a]
        n = mp.sqrt(sum(c * c for c in v))
        return tuple(c / n for c in v)

    ra, rb = unit(dq.quat_from_matrix(A[:3, :3])), unit(dq.quat_from_matrix(W[:3, :3]))
    pa, pb = [mp.mpf(float(c)) for c in A[:3, 3]], [mp.mpf(float(c)) for c in W[:3, 3]]
    t = mp.mpf(tau)
    rd = mul(conj(ra), rb)
    if rd[0] < 0:
        rd = tuple(-c for c in rd)
    td = rotate(conj(ra), tuple(b - a for a, b in zip(pa, pb, strict=True)))
    s = mp.sqrt(sum(c * c for c in rd[1:]))
    theta = 2 * mp.atan2(s, rd[0])
    omega = tuple(theta / s * c for c in rd[1:]) if s > 0 else (mp.mpf(0),) * 3
    alpha = (1 - theta / 2 * mp.cot(theta / 2)) / theta**2 if theta > 0 else mp.mpf(1) / 12
    wxt = cross(omega, td)
    v = tuple(t * (a - b / 2 + alpha * c) for a, b, c in zip(td, wxt, cross(omega, wxt), strict=True))
    w = tuple(t * c for c in omega)
    phi = t * theta
    if phi > 0:
        beta1, beta2 = (1 - mp.cos(phi)) / phi**2, (phi - mp.sin(phi)) / phi**3
        half_sinc = mp.sin(phi / 2) / phi
    else:
        beta1, beta2, half_sinc = mp.mpf(1) / 2, mp.mpf(1) / 6, mp.mpf(1) / 2
    wxv = cross(w, v)
    p_tau = tuple(a + beta1 * b + beta2 * c for a, b, c in zip(v, wxv, cross(w, wxv), strict=True))
    r_c = mul(ra, (mp.cos(phi / 2), *(half_sinc * c for c in w)))
    return np.array([float(c) for c in r_c]), np.array([float(c) for c in rotate(ra, p_tau)])


@pytest.mark.parametrize(("A", "W", "tau"), _cases(200, seed=7) + _small_turns(100, seed=1))
def test_screw_step_is_accurate_to_a_few_ulps(A: np.ndarray, W: np.ndarray, tau: float) -> None:
    """The closed form against a 50-digit log and exp: within 1e-15 of the scale of the poses
    (a few ulps)."""
    ra, rb = dq.quat_tuple_from_matrix(A[:3, :3]), dq.quat_tuple_from_matrix(W[:3, :3])
    (ax, ay, az), (bx, by, bz) = A[:3, 3].tolist(), W[:3, 3].tolist()
    r_c, dp = screw_step(ra, (ax, ay, az), rb, (bx, by, bz), tau)
    ref_r, ref_dp = _screw_step_50_digits(A, W, tau)
    scale = max(1.0, float(np.abs(W[:3, 3] - A[:3, 3]).max()))
    np.testing.assert_allclose(r_c, ref_r, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dp, ref_dp, rtol=0, atol=1e-15 * scale)


def test_see_takes_the_callers_frame_for_that_pose_only() -> None:
    A, W, _ = _cases(1, seed=4)[0]
    target, fresh = ScrewTarget(W), ScrewTarget(W)
    quat = tuple(dq.quat_from_matrix(A[:3, :3]).tolist())
    position = tuple(A[:3, 3].tolist())
    target.see(A, quat, position)
    assert target.distance(A) == fresh.distance(A)
    for got, want in zip(target.step_target(A, 0.3), fresh.step_target(A, 0.3), strict=True):
        np.testing.assert_array_equal(got, want)
    target.see(A, quat, (position[0] + 1.0, position[1], position[2]))  # used as given ...
    assert target.distance(A)[0] != fresh.distance(A)[0]
    B = A.copy()
    B[:3, 3] += 1e-3  # ... for that pose only
    assert target.distance(B) == fresh.distance(B)


@pytest.mark.parametrize(("A", "W", "tau"), _cases(100, seed=5) + _small_turns(100))
def test_dual_quaternion_sclerp_is_accurate_to_a_few_ulps(A: np.ndarray, W: np.ndarray, tau: float) -> None:
    """The library's ScLERP (``dq_log``, ``dq_exp``, ``dq_to_matrix``) against the 50-digit log and
    exp: within 4e-15 of the poses' scale (``dq_exp``'s β₁ without the cancellation of 1 - cos θ,
    which cost up to 1.2e-14 just above the series switch)."""
    C = dq.dq_to_matrix(dq.sclerp(dq.dq_from_matrix(A), dq.dq_from_matrix(W), tau))
    _, ref_dp = _screw_step_50_digits(A, W, tau)
    scale = max(1.0, float(np.abs(W[:3, 3] - A[:3, 3]).max()))
    np.testing.assert_allclose(C[:3, 3] - A[:3, 3], ref_dp, rtol=0, atol=4e-15 * scale)

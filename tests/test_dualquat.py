"""Dual-quaternion algebra and ScLERP against independent references (scipy, matrix exp/log)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from qpmp import dualquat as dq

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
coords = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_quats(draw: st.DrawFn) -> np.ndarray:
    q = np.array([draw(finite) for _ in range(4)])
    n = np.linalg.norm(q)
    assume(n > 1e-3)
    return q / n


@st.composite
def poses(draw: st.DrawFn) -> np.ndarray:
    return dq.pose(dq.quat_to_matrix(draw(unit_quats())), [draw(coords) for _ in range(3)])


def scipy_quat(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q, scalar_first=True)


def same_quat(a: np.ndarray, b: np.ndarray, tol: float = 1e-12) -> bool:
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


# ------------------------------------------------------------------ quaternions vs scipy


@given(unit_quats(), unit_quats())
def test_quat_mul_matches_scipy_composition(a: np.ndarray, b: np.ndarray) -> None:
    ref = (scipy_quat(a) * scipy_quat(b)).as_quat(scalar_first=True)
    assert same_quat(dq.quat_mul(a, b), ref)


@given(unit_quats())
def test_quat_conj_is_scipy_inverse(q: np.ndarray) -> None:
    assert same_quat(dq.quat_conj(q), scipy_quat(q).inv().as_quat(scalar_first=True))


@given(unit_quats())
def test_quat_to_matrix_matches_scipy(q: np.ndarray) -> None:
    np.testing.assert_allclose(dq.quat_to_matrix(q), scipy_quat(q).as_matrix(), atol=1e-12)


@given(unit_quats())
def test_quat_from_matrix_matches_scipy(q: np.ndarray) -> None:
    R = scipy_quat(q).as_matrix()
    out = dq.quat_from_matrix(R)
    assert out[0] >= 0.0
    assert same_quat(out, Rotation.from_matrix(R).as_quat(scalar_first=True), 1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-9, np.pi - 1e-9, np.pi])
@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_quat_from_matrix_at_0_and_pi(axis: str, angle: float) -> None:
    R = dq.rotation(axis, angle)
    ref = Rotation.from_matrix(R).as_quat(scalar_first=True)
    assert same_quat(dq.quat_from_matrix(R), ref, 1e-12)


# ------------------------------------------------------------------ dual quaternions


@given(poses())
def test_matrix_dq_round_trip(T: np.ndarray) -> None:
    np.testing.assert_allclose(dq.dq_to_matrix(dq.dq_from_matrix(T)), T, atol=1e-12)


@given(poses(), poses())
def test_dq_product_is_matrix_product(Ta: np.ndarray, Tb: np.ndarray) -> None:
    D = dq.dq_mul(dq.dq_from_matrix(Ta), dq.dq_from_matrix(Tb))
    np.testing.assert_allclose(dq.dq_to_matrix(D), Ta @ Tb, atol=1e-12)


@given(poses())
def test_dq_conjugate_is_inverse(T: np.ndarray) -> None:
    D = dq.dq_from_matrix(T)
    np.testing.assert_allclose(dq.dq_to_matrix(dq.dq_conj(D)), np.linalg.inv(T), atol=1e-12)
    identity = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(dq.dq_mul(D, dq.dq_conj(D)), identity, atol=1e-12)


@given(poses())
def test_gamma_is_position_and_quaternion(T: np.ndarray) -> None:
    g = dq.gamma(dq.dq_from_matrix(T))
    np.testing.assert_allclose(g[:3], T[:3, 3], atol=1e-12)
    assert same_quat(g[3:], Rotation.from_matrix(T[:3, :3]).as_quat(scalar_first=True), 1e-10)


@given(poses())
def test_log_exp_round_trip(T: np.ndarray) -> None:
    D = dq.dq_from_matrix(T)
    np.testing.assert_allclose(dq.dq_to_matrix(dq.dq_exp(dq.dq_log(D))), T, atol=1e-11)


# ------------------------------------------------------------------ ScLERP


@given(poses(), poses())
def test_sclerp_end_points(Ta: np.ndarray, Tb: np.ndarray) -> None:
    A, B = dq.dq_from_matrix(Ta), dq.dq_from_matrix(Tb)
    np.testing.assert_allclose(dq.dq_to_matrix(dq.sclerp(A, B, 0.0)), Ta, atol=1e-12)
    np.testing.assert_allclose(dq.dq_to_matrix(dq.sclerp(A, B, 1.0)), Tb, atol=1e-11)


@given(poses(), st.lists(coords, min_size=3, max_size=3), st.floats(0.0, 1.0))
def test_sclerp_with_fixed_rotation_is_a_straight_line(Ta: np.ndarray, p: list[float], tau: float) -> None:
    Tb = Ta.copy()
    Tb[:3, 3] = p
    C = dq.dq_to_matrix(dq.sclerp(dq.dq_from_matrix(Ta), dq.dq_from_matrix(Tb), tau))
    np.testing.assert_allclose(C[:3, 3], Ta[:3, 3] + tau * (Tb[:3, 3] - Ta[:3, 3]), atol=1e-12)
    np.testing.assert_allclose(C[:3, :3], Ta[:3, :3], atol=1e-12)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # scipy's logm norm estimate on tiny logs
@given(poses(), poses(), st.floats(0.0, 1.0))
def test_sclerp_equals_matrix_exponential_form(Ta: np.ndarray, Tb: np.ndarray, tau: float) -> None:
    rel = np.linalg.inv(Ta) @ Tb
    angle = Rotation.from_matrix(rel[:3, :3]).magnitude()
    assume(angle < 3.0)  # scipy's logm is ill-conditioned next to pi
    ref = Ta @ scipy.linalg.expm(tau * np.real(scipy.linalg.logm(rel)))
    C = dq.sclerp(dq.dq_from_matrix(Ta), dq.dq_from_matrix(Tb), tau)
    np.testing.assert_allclose(dq.dq_to_matrix(C), ref, atol=1e-9)


@given(poses(), poses())
def test_sclerp_takes_the_shorter_screw(Ta: np.ndarray, Tb: np.ndarray) -> None:
    """B and -B are the same pose; the interpolation must not depend on the sign."""
    A, B = dq.dq_from_matrix(Ta), dq.dq_from_matrix(Tb)
    for tau in (0.25, 0.5, 0.75):
        Cp = dq.dq_to_matrix(dq.sclerp(A, B, tau))
        Cm = dq.dq_to_matrix(dq.sclerp(A, -B, tau))
        np.testing.assert_allclose(Cp, Cm, atol=1e-10)
    half = Rotation.from_matrix(dq.dq_to_matrix(dq.sclerp(A, B, 0.5))[:3, :3])
    full = Rotation.from_matrix(Ta[:3, :3]).inv() * Rotation.from_matrix(Tb[:3, :3])
    rel_half = Rotation.from_matrix(Ta[:3, :3]).inv() * half
    assert rel_half.magnitude() == pytest.approx(full.magnitude() / 2, abs=1e-9)


@given(poses(), st.floats(0.0, 1.0))
def test_dq_pow_matches_the_screw_formula(T: np.ndarray, tau: float) -> None:
    """D^tau from the screw (theta, d, l, m), the closed form of the report's Eq. 3.1."""
    D = dq.dq_from_matrix(T)
    theta, d, l, m = dq.screw_parameters(D)
    assume(theta > 1e-3)
    s, c = np.sin(tau * theta / 2), np.cos(tau * theta / 2)
    ref = np.concatenate([[c], s * l, [-tau * d / 2 * s], s * m + tau * d / 2 * c * l])
    out = dq.dq_pow(D, tau)
    np.testing.assert_allclose(out * np.sign(out[0] * ref[0] or 1.0), ref, atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-4, 1.0, np.pi - 1e-6, np.pi - 1e-10, np.pi])
def test_sclerp_halves_compose_to_the_whole_near_0_and_pi(angle: float) -> None:
    """C(1/2) applied twice is B, and C(1/2) turns by half the angle, at the ends of [0, pi]."""
    A = dq.dq_from_matrix(dq.pose(dq.rotation("x", 0.3), [0.1, -0.2, 0.3]))
    rel = dq.pose(Rotation.from_rotvec(angle * np.array([1.0, 2.0, 2.0]) / 3).as_matrix(), [0.4, 0.5, -0.6])
    B = dq.dq_mul(A, dq.dq_from_matrix(rel))
    half = dq.dq_mul(dq.dq_conj(A), dq.sclerp(A, B, 0.5))
    np.testing.assert_allclose(dq.dq_to_matrix(dq.dq_mul(half, half)), rel, atol=1e-12)
    turned = Rotation.from_matrix(dq.dq_to_matrix(half)[:3, :3]).magnitude()
    assert turned == pytest.approx(angle / 2, abs=1e-9)


def test_sclerp_of_a_pure_translation_is_exact() -> None:
    Ta = dq.pose(np.eye(3), [0.0, 0.0, 0.0])
    Tb = dq.pose(np.eye(3), [1.0, 2.0, 3.0])
    for tau in np.linspace(0, 1, 11):
        C = dq.dq_to_matrix(dq.sclerp(dq.dq_from_matrix(Ta), dq.dq_from_matrix(Tb), tau))
        np.testing.assert_array_almost_equal(C[:3, 3], tau * np.array([1.0, 2.0, 3.0]), decimal=15)
        np.testing.assert_array_equal(C[:3, :3], np.eye(3))


# ------------------------------------------------------------------ pose distance


@given(poses(), poses())
def test_pose_distance_is_eq_3_7_and_3_8(Ta: np.ndarray, Tb: np.ndarray) -> None:
    d, phi = dq.pose_distance(Ta, Tb)
    qa = Rotation.from_matrix(Ta[:3, :3]).as_quat(scalar_first=True)
    qb = Rotation.from_matrix(Tb[:3, :3]).as_quat(scalar_first=True)
    assert d == pytest.approx(np.sqrt(np.sum((Ta[:3, 3] - Tb[:3, 3]) ** 2)), abs=1e-12)
    assert phi == pytest.approx(min(np.linalg.norm(qa - qb), np.linalg.norm(qa + qb)), abs=1e-9)
    assert 0.0 <= phi <= np.sqrt(2) + 1e-12


def test_pose_distance_ignores_the_quaternion_sign() -> None:
    T = dq.pose(dq.rotation("z", np.pi), [1.0, 0.0, 0.0])
    assert dq.pose_distance(T, T) == (0.0, 0.0)
    almost = dq.pose(dq.rotation("z", np.pi - 1e-9), [1.0, 0.0, 0.0])
    assert dq.pose_distance(T, almost)[1] < 1e-8

"""Dual-quaternion algebra and ScLERP against independent references (scipy, matrix exp/log)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import qpmp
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


# ------------------------------------------------------------------ argument checks

_D = dq.dq_from_matrix(dq.pose(dq.rotation("z", 0.4), [0.3, -0.2, 0.5]))
_T = dq.dq_to_matrix(_D)
_G = dq.gamma(_D)
_Q = _D[:4]
_SHEAR = np.eye(3) + np.triu(np.full((3, 3), 1e-3), 1)
_MIRROR = np.diag([1.0, 1.0, -1.0])

# (call, error, field, words of the message) per public function and kind of bad argument
BAD_CALLS = {
    "quat_mul of a 3-vector": (lambda: dq.quat_mul([1.0, 0.0, 0.0], _Q), qpmp.InputError, "a", "quaternion"),
    "quat_conj of text": (lambda: dq.quat_conj("wxyz"), qpmp.InputError, "q", "not numeric"),
    "quat_to_matrix of a non-unit quaternion": (
        lambda: dq.quat_to_matrix(2.0 * _Q),
        qpmp.InputError,
        "q",
        "not a unit quaternion (norm 2)",
    ),
    "quat_to_matrix of NaN": (lambda: dq.quat_to_matrix([np.nan] * 4), qpmp.InputError, "q", "norm nan"),
    "quat_tuple_from_matrix of a list": (
        lambda: dq.quat_tuple_from_matrix([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]),  # type: ignore[arg-type]
        qpmp.InputError,
        "R",
        "float64 array",
    ),
    "quat_from_matrix of a mirror": (lambda: dq.quat_from_matrix(_MIRROR), qpmp.PoseError, "R", "reflection"),
    "quat_from_matrix of a shear": (lambda: dq.quat_from_matrix(_SHEAR), qpmp.PoseError, "R", "orthonormal"),
    "quat_from_matrix of a 4x4": (lambda: dq.quat_from_matrix(np.eye(4)), qpmp.PoseError, "R", "3x3"),
    "dq_mul of a 7-vector": (lambda: dq.dq_mul(_D, _D[:7]), qpmp.InputError, "b", "dual quaternion"),
    "dq_conj of None": (lambda: dq.dq_conj(None), qpmp.InputError, "D", "dual quaternion"),  # type: ignore[arg-type]
    "dq_from_rt of a non-unit rotation": (
        lambda: dq.dq_from_rt([1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
        qpmp.InputError,
        "r",
        "unit quaternion",
    ),
    "dq_from_rt of a 2-vector": (lambda: dq.dq_from_rt(_Q, [0.0, 1.0]), qpmp.InputError, "p", "3-vector"),
    "dq_translation of a non-unit DQ": (
        lambda: dq.dq_translation(2.0 * _D),
        qpmp.InputError,
        "D",
        "not a unit dual quaternion",
    ),
    "dq_from_matrix of a mirror": (
        lambda: dq.dq_from_matrix(dq.pose(np.eye(3), [0, 0, 0]) @ np.diag([1.0, 1.0, -1.0, 1.0])),
        qpmp.PoseError,
        "T rotation",
        "reflection",
    ),
    "dq_from_matrix of a bad bottom row": (
        lambda: dq.dq_from_matrix(_T + np.diag([0.0, 0.0, 0.0, 0.5])),
        qpmp.PoseError,
        "T",
        "bottom row",
    ),
    "dq_from_matrix of a 3x4": (lambda: dq.dq_from_matrix(_T[:3]), qpmp.PoseError, "T", "4x4"),
    "dq_to_matrix of a dual part along r": (
        lambda: dq.dq_to_matrix(np.r_[_Q, 0.1 * _Q]),
        qpmp.InputError,
        "D",
        "r·d = 0.1",
    ),
    "dq_log of a zero DQ": (lambda: dq.dq_log(np.zeros(8)), qpmp.InputError, "D", "|r| = 0"),
    "dq_exp of a 3-vector": (lambda: dq.dq_exp([0.1, 0.2, 0.3]), qpmp.InputError, "xi", "twist"),
    "dq_pow of NaN tau": (lambda: dq.dq_pow(_D, np.nan), qpmp.InputError, "tau", "finite"),
    "dq_pow of a non-unit DQ": (lambda: dq.dq_pow(3.0 * _D, 0.5), qpmp.InputError, "D", "unit dual"),
    "screw_parameters of a non-unit DQ": (
        lambda: dq.screw_parameters(0.5 * _D),
        qpmp.InputError,
        "D",
        "unit dual",
    ),
    "sclerp of a non-unit end": (lambda: dq.sclerp(_D, 2.0 * _D, 0.5), qpmp.InputError, "B", "unit dual"),
    "sclerp of text tau": (lambda: dq.sclerp(_D, _D, "half"), qpmp.InputError, "tau", "finite numbers"),
    "sclerp of taus that do not broadcast": (
        lambda: dq.sclerp(np.stack([_D, _D]), _D, [0.1, 0.2, 0.3]),
        qpmp.InputError,
        "tau",
        "broadcast",
    ),
    "gamma of a 4x4": (lambda: dq.gamma(_T), qpmp.InputError, "D", "dual quaternion"),
    "jacobian_j1 of a non-unit quaternion": (
        lambda: dq.jacobian_j1([1.0, 1.0, 1.0, 1.0]),
        qpmp.InputError,
        "Q",
        "norm 2",
    ),
    "jacobian_j1 of a stack": (
        lambda: dq.jacobian_j1(np.stack([_Q, _Q])),
        qpmp.InputError,
        "Q",
        "shape (2, 4)",
    ),
    "jacobian_j2 of an 8-vector": (lambda: dq.jacobian_j2(_D), qpmp.InputError, "g", "gamma vector"),
    "twist_from_gamma_rate of an 8-vector": (
        lambda: dq.twist_from_gamma_rate(_D, _G),
        qpmp.InputError,
        "gamma",
        "7-vector",
    ),
    "pose_distance of a 3x3": (lambda: dq.pose_distance(_T, np.eye(3)), qpmp.PoseError, "Tb", "4x4"),
    "pose_distance of NaN": (
        lambda: dq.pose_distance(np.full((4, 4), np.nan), _T),
        qpmp.PoseError,
        "Ta",
        "finite",
    ),
    "pose_distance of a shear": (
        lambda: dq.pose_distance(_T, dq.pose(np.eye(3), [0, 0, 0]) @ np.diag([1.0, 1.001, 1.0, 1.0])),
        qpmp.PoseError,
        "Tb rotation",
        "orthonormal",
    ),
    "skew of a 4-vector": (lambda: dq.skew(_Q), qpmp.InputError, "v", "3-vector"),
    "rotation_angle of a mirror": (
        lambda: dq.rotation_angle(np.eye(3), _MIRROR),
        qpmp.PoseError,
        "Rb",
        "reflection",
    ),
    "rotation of text": (lambda: dq.rotation("x", "90deg"), qpmp.InputError, "angle", "finite number"),  # type: ignore[arg-type]
    "rotation about w": (lambda: dq.rotation("w", 0.1), qpmp.InputError, "axis", "'x', 'y' or 'z'"),
    "pose of a shear": (lambda: dq.pose(_SHEAR, [0.0, 0.0, 0.0]), qpmp.PoseError, "R", "orthonormal"),
    "pose of a 2-vector": (lambda: dq.pose(np.eye(3), [0.0, 0.0]), qpmp.InputError, "p", "3-vector"),
}


@pytest.mark.parametrize("case", list(BAD_CALLS))
def test_every_public_function_refuses_bad_arguments_naming_them(case: str) -> None:
    call, error, field, words = BAD_CALLS[case]
    with pytest.raises(error) as info:
        call()
    assert isinstance(info.value, ValueError)
    assert info.value.field == field
    assert words in str(info.value)


def test_every_public_function_has_a_bad_argument_case() -> None:
    public = {
        name
        for name, value in vars(dq).items()
        if callable(value) and not name.startswith("_") and getattr(value, "__module__", "") == dq.__name__
    }
    checked = {case.split(" ")[0] for case in BAD_CALLS} | {"check_pose", "check_rotation"}
    assert public - checked == set()


def test_a_stack_names_its_first_bad_entry() -> None:
    poses_ = np.stack([_T, _T, _T])
    poses_[2, :3, :3] = _MIRROR
    with pytest.raises(qpmp.PoseError) as info:
        dq.dq_from_matrix(poses_)
    assert info.value.field == "T[2] rotation"
    stack = np.stack([[_D, _D], [_D, 1.5 * _D]])
    with pytest.raises(qpmp.InputError) as unit:
        dq.gamma(stack)
    assert unit.value.field == "D[1, 1]"
    assert "|r| = 1.5" in str(unit.value)


def test_the_unit_checks_accept_single_precision_data() -> None:
    """Poses and DQs rounded to float32 (a sensor's, a file's) pass; an error of 1e-5 does not."""
    rng = np.random.default_rng(3)
    rotations = Rotation.random(200, random_state=rng)
    T = np.zeros((200, 4, 4))
    T[:, :3, :3] = rotations.as_matrix()
    T[:, :3, 3] = rng.uniform(-2.0, 2.0, (200, 3))
    T[:, 3, 3] = 1.0
    T32 = T.astype(np.float32).astype(float)
    D32 = dq.dq_from_matrix(T).astype(np.float32).astype(float)
    np.testing.assert_allclose(dq.dq_to_matrix(dq.dq_from_matrix(T32)), T32, atol=1e-6)
    np.testing.assert_allclose(dq.dq_to_matrix(D32), T, atol=1e-6)
    one = T32[0].copy()
    assert dq.pose_distance(one, one) == (0.0, 0.0)
    one[:3, :3] *= 1.0 + 1e-5
    with pytest.raises(qpmp.PoseError, match="orthonormal"):
        dq.pose_distance(one, T32[0])

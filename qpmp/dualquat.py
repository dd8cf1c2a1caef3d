r"""Quaternions, dual quaternions and screw interpolation (ScLERP) on SE(3).

Conventions (docs/conventions.md):

* quaternion ``[w, x, y, z]``, scalar first (the report's :math:`q_0..q_3`), Hamilton product;
* dual quaternion ``[r, d]`` (length 8) with :math:`d = \tfrac12\, t \otimes r`, :math:`t = (0, p)`;
* pose: 4×4 homogeneous matrix; gamma form :math:`\gamma = [p, Q]` (length 7).

The algebra accepts stacks: the last axis holds the 4, 8, 7 or 6 components (4×4 for poses); the
Jacobians, ``skew``, ``pose`` and the distances take one. Every public function checks its
arguments (docs/conventions.md): a bad one is an :class:`~qpmp.errors.InputError` naming it.

The logarithm of a unit dual quaternion is the screw of the motion,
:math:`\log D = \tfrac12(\theta + \varepsilon d)(l + \varepsilon m)`, written here as the twist
:math:`\tfrac12(\omega, v)` with :math:`\omega = \theta l` and :math:`v = d\,l + \theta m`, so that
:math:`D^\tau = \exp(\tau \log D)` is the screw motion scaled to the fraction :math:`\tau`
(report Eq. 3.1). The real part is taken with :math:`r_0 \ge 0`, i.e. the shorter of the two
screws (:math:`D` and :math:`-D` are the same pose), so :math:`\theta \in [0, \pi]`.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from qpmp._options import is_number
from qpmp._typing import Array
from qpmp.errors import InputError, PoseError

# Below this rotation angle the trigonometric ratios switch to their Taylor series.
_SMALL_ANGLE = 1e-3

UNIT_TOL = 1e-6
r"""How far from exact a unit quaternion's norm, a unit DQ's :math:`r \cdot d` (relative to
:math:`\lVert d \rVert`) and a rotation's :math:`R^T R` may be (float32 data stay within it)."""


# ------------------------------------------------------------------------- argument checks
# Every public function checks its arguments: numbers, the last axes' shape, and where the maths
# needs it unit quaternions and DQs or rotations; a bad one is an InputError (PoseError for
# matrices) naming the argument and, in a stack, the entry.

_WHAT = {
    (3,): "a 3-vector",
    (4,): "a quaternion [w, x, y, z]",
    (6,): "a twist [ω, v]",
    (7,): "a gamma vector [p, Q]",
    (8,): "a dual quaternion [r, d]",
    (3, 3): "a 3x3 rotation matrix",
}


def _components(x: ArrayLike, field: str, shape: tuple[int, ...], stack: bool = True) -> Array:
    """``x`` as floats whose last axes are ``shape`` (all of it with ``stack`` False), or an
    :class:`InputError` naming ``field``."""
    error = PoseError if len(shape) == 2 else InputError
    what = _WHAT[shape]
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise error(field, x, f"not numeric: expected {what}") from None
    if (a.shape[-len(shape) :] if stack else a.shape) != shape:
        several = " or a stack of them" if stack else ""
        raise error(field, x, f"expected {what}{several}, got shape {a.shape}")
    return a


def _first(bad: NDArray[np.bool_]) -> tuple[int, ...]:
    """Index of the first flagged entry of a stack (``()`` for one entry)."""
    return tuple(int(i) for i in np.argwhere(bad)[0]) if bad.ndim else ()


def _named(field: str, k: tuple[int, ...]) -> str:
    """``field``, with the index of the entry ``k`` of a stack."""
    return f"{field}[{', '.join(map(str, k))}]" if k else field


def _unit_quaternions(x: ArrayLike, field: str, stack: bool = True) -> Array:
    """``x`` as quaternions (..., 4) (:func:`_components`), or an :class:`InputError` for the first
    entry whose norm is not 1 to UNIT_TOL."""
    q = _components(x, field, (4,), stack)
    if q.ndim == 1:  # (one quaternion: scalar arithmetic, numpy's per-call cost dominates)
        norm = math.sqrt(q @ q)
        if abs(norm - 1.0) <= UNIT_TOL:  # (NaN is not)
            return q
        raise InputError(field, q, f"not a unit quaternion (norm {norm:.9g})")
    norms = np.sqrt(np.vecdot(q, q))
    bad = ~(np.abs(norms - 1.0) <= UNIT_TOL)
    if bad.any():
        k = _first(bad)
        raise InputError(_named(field, k), q[k], f"not a unit quaternion (norm {norms[k]:.9g})")
    return q


def _unit_dqs(x: ArrayLike, field: str) -> Array:
    r"""``x`` as DQs (..., 8) (:func:`_components`), or an :class:`InputError` for the first entry
    that is not a unit DQ: :math:`\lVert r \rVert = 1` and :math:`r \cdot d = 0` to UNIT_TOL
    (times :math:`\max(1, \lVert d \rVert)`)."""
    D = _components(x, field, (8,))
    if D.ndim == 1:  # (one DQ: scalar arithmetic)
        r0, r1, r2, r3, d0, d1, d2, d3 = D.tolist()
        norm = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2 + r3 * r3)
        dot = r0 * d0 + r1 * d1 + r2 * d2 + r3 * d3
        scale = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3), 1.0)
        if abs(norm - 1.0) <= UNIT_TOL and abs(dot) <= UNIT_TOL * scale:  # (NaN is not)
            return D
        raise InputError(field, D, _not_unit_dq(norm, dot))
    r, d = D[..., :4], D[..., 4:]
    norms, dots, scales = np.sqrt(np.vecdot(r, r)), np.vecdot(r, d), np.sqrt(np.vecdot(d, d))
    bad = ~((np.abs(norms - 1.0) <= UNIT_TOL) & (np.abs(dots) <= UNIT_TOL * np.maximum(scales, 1.0)))
    if bad.any():
        k = _first(bad)
        raise InputError(_named(field, k), D[k], _not_unit_dq(float(norms[k]), float(dots[k])))
    return D


def _not_unit_dq(norm: float, dot: float) -> str:
    return f"not a unit dual quaternion (|r| = {norm:.9g}, r·d = {dot:.3g})"


def _rotation_problem(R: Array) -> tuple[tuple[int, ...], str] | None:
    """The first matrix of ``R`` (..., 3, 3) that is not a rotation (orthonormal to UNIT_TOL,
    determinant +1), and what is wrong with it; None when every one is."""
    if R.ndim == 2:  # (one matrix: scalar arithmetic, numpy's per-call cost dominates)
        problem = _one_rotation_problem(R.tolist())
        return None if problem is None else ((), problem)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    bad = ~(err <= UNIT_TOL)  # (NaN is bad)
    if bad.any():
        k = _first(bad)
        return k, _not_orthonormal(float(err[k]))
    det = np.linalg.det(R)
    if (det < 0.0).any():
        k = _first(det < 0.0)
        return k, _reflection(float(det[k]))
    return None


def _one_rotation_problem(rows: list[list[float]]) -> str | None:
    """:func:`_rotation_problem` of one 3×3 matrix given as its rows of floats."""
    (a, b, c), (d, e, f), (g, h, i) = rows
    errors = (
        abs(a * a + d * d + g * g - 1.0),
        abs(b * b + e * e + h * h - 1.0),
        abs(c * c + f * f + i * i - 1.0),
        abs(a * b + d * e + g * h),
        abs(a * c + d * f + g * i),
        abs(b * c + e * f + h * i),
    )
    if not all(x <= UNIT_TOL for x in errors):  # (NaN is not)
        return _not_orthonormal(math.nan if any(math.isnan(x) for x in errors) else max(errors))
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    return _reflection(det) if det < 0.0 else None


def _not_orthonormal(err: float) -> str:
    return f"not orthonormal (|RᵀR − I| = {err:.2e} > {UNIT_TOL:g})"


def _reflection(det: float) -> str:
    return f"a reflection (det = {det:.6f}), not a rotation"


def check_rotation(R: Array, field: str) -> None:
    """Raise a :class:`PoseError` unless every matrix of ``R`` (..., 3, 3) is a rotation:
    orthonormal to UNIT_TOL with determinant +1 (naming the first that is not)."""
    problem = _rotation_problem(R)
    if problem is not None:
        k, text = problem
        raise PoseError(_named(field, k), R[k].tolist(), text)


def check_pose(T: ArrayLike, field: str, stack: bool = False) -> Array:
    """``T`` as a 4×4 rigid transform (a new array; with ``stack``, a stack of them, shape
    (..., 4, 4)), or a :class:`PoseError` naming ``field`` and, in a stack, the entry."""
    several = " or a stack of them" if stack else ""
    try:
        M = np.array(T, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PoseError(field, T, f"not a numeric 4x4 matrix{several}") from exc
    if (M.shape[-2:] if stack else M.shape) != (4, 4):
        raise PoseError(field, T, f"expected a 4x4 matrix{several}, got shape {M.shape}")
    if not np.isfinite(M).all():
        raise PoseError(field, T, "values must be finite")
    wrong = ~(np.abs(M[..., 3, :] - [0.0, 0.0, 0.0, 1.0]) <= 1e-12).all(axis=-1)
    if wrong.any():
        k = _first(wrong)
        row = M[k][3].tolist()
        raise PoseError(_named(field, k), M[k].tolist(), f"bottom row must be [0, 0, 0, 1], got {row}")
    problem = _rotation_problem(M[..., :3, :3])
    if problem is not None:
        k, text = problem
        raise PoseError(f"{_named(field, k)} rotation", M[k][:3, :3].tolist(), text)
    return M


def _tau(tau: ArrayLike, stack: tuple[int, ...]) -> Array:
    """``tau`` as finite floats that broadcast against a stack of shape ``stack``, or an
    :class:`InputError`."""
    expected = f"expected finite numbers that broadcast against a stack of shape {stack}"
    try:
        t = np.asarray(tau, dtype=float)
        np.broadcast_shapes(t.shape, stack)
    except (TypeError, ValueError):
        raise InputError("tau", tau, expected) from None
    if not np.all(np.isfinite(t)):
        raise InputError("tau", tau, expected)
    return t


# --------------------------------------------------------------------------- quaternions


# The public functions check their arguments and call the kernels (``_qmul``, ...), which call
# each other unchecked.


def quat_mul(a: ArrayLike, b: ArrayLike) -> Array:
    r"""Hamilton product :math:`a \otimes b` of quaternions ``[w, x, y, z]`` (MuJoCo's for one pair)."""
    return _qmul(_components(a, "a", (4,)), _components(b, "b", (4,)))


def _qmul(a: Array, b: Array) -> Array:
    if a.shape == (4,) and b.shape == (4,):
        out1 = np.empty(4)
        mujoco.mju_mulQuat(out1, a, b)
        return out1
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quat_conj(q: ArrayLike) -> Array:
    """Conjugate ``[w, -x, -y, -z]`` (the inverse of a unit quaternion)."""
    return _qconj(_components(q, "q", (4,)))


def _qconj(q: Array) -> Array:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix of a unit quaternion."""
    return _qmatrix(_unit_quaternions(q, "q"))


def _qmatrix(q: Array) -> Array:
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def quat_tuple_from_matrix(R: Array) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` of one 3×3 rotation matrix (float64; or its 9 entries row by
    row), with ``w >= 0``, as Python floats: MuJoCo's ``mju_mat2Quat``, for scalar code
    (:mod:`qpmp.planners.target`). The loop's kernel: only the kind of ``R`` is checked, not that
    it is a rotation (:func:`quat_from_matrix` checks that)."""
    if not isinstance(R, np.ndarray) or R.dtype != np.float64 or R.size != 9:
        raise InputError("R", R, "expected a float64 array of a 3x3 rotation matrix's 9 entries")
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R.ravel())
    w, x, y, z = q.tolist()
    if w < 0.0:
        return (-w, -x, -y, -z)
    return (w, x, y, z)


def quat_from_matrix(R: ArrayLike) -> Array:
    """Unit quaternion of a rotation matrix, with ``w >= 0``.

    One matrix goes to MuJoCo's ``mju_mat2Quat``; a stack is converted by Shepperd's method,
    vectorised (stable everywhere, like MuJoCo's).
    """
    R = _components(R, "R", (3, 3))
    check_rotation(R, "R")
    return _quat_from_rotations(R)


def _quat_from_rotations(R: Array) -> Array:
    """:func:`quat_from_matrix` of rotations ``R`` (..., 3, 3) already checked."""
    if R.shape == (3, 3):
        return np.array(quat_tuple_from_matrix(R))
    m = R.reshape(-1, 3, 3)
    trace = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([trace, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    pick = np.argmax(diag, axis=1)
    q = np.empty((m.shape[0], 4))
    for k in range(4):
        sel = pick == k
        if not np.any(sel):
            continue
        s = m[sel]
        if k == 0:
            c = np.sqrt(1.0 + trace[sel]) * 2.0
            q[sel] = np.stack(
                [
                    0.25 * c,
                    (s[:, 2, 1] - s[:, 1, 2]) / c,
                    (s[:, 0, 2] - s[:, 2, 0]) / c,
                    (s[:, 1, 0] - s[:, 0, 1]) / c,
                ],
                axis=1,
            )
        else:
            i = k - 1
            j, l = (i + 1) % 3, (i + 2) % 3
            c = np.sqrt(1.0 + s[:, i, i] - s[:, j, j] - s[:, l, l]) * 2.0
            out = np.empty((s.shape[0], 4))
            out[:, 0] = (s[:, l, j] - s[:, j, l]) / c
            out[:, 1 + i] = 0.25 * c
            out[:, 1 + j] = (s[:, j, i] + s[:, i, j]) / c
            out[:, 1 + l] = (s[:, l, i] + s[:, i, l]) / c
            q[sel] = out
    q *= np.where(q[:, :1] < 0.0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape((*R.shape[:-2], 4))


# ---------------------------------------------------------------------- dual quaternions


def dq_mul(a: ArrayLike, b: ArrayLike) -> Array:
    r"""Dual-quaternion product :math:`(r_a + \varepsilon d_a)(r_b + \varepsilon d_b)`."""
    return _dqmul(_components(a, "a", (8,)), _components(b, "b", (8,)))


def _dqmul(a: Array, b: Array) -> Array:
    ra, da = a[..., :4], a[..., 4:]
    rb, db = b[..., :4], b[..., 4:]
    return np.concatenate([_qmul(ra, rb), _qmul(ra, db) + _qmul(da, rb)], axis=-1)


def dq_conj(D: ArrayLike) -> Array:
    r"""Quaternion conjugate :math:`D^* = r^* + \varepsilon d^*` (the inverse of a unit DQ)."""
    return _dqconj(_components(D, "D", (8,)))


def _dqconj(D: Array) -> Array:
    return np.concatenate([_qconj(D[..., :4]), _qconj(D[..., 4:])], axis=-1)


def dq_from_rt(r: ArrayLike, p: ArrayLike) -> Array:
    r"""Unit DQ of rotation quaternion ``r`` and translation ``p``: :math:`d = \tfrac12 (0, p) \otimes r`."""
    return _from_rt(_unit_quaternions(r, "r"), _components(p, "p", (3,)))


def _from_rt(r: Array, p: Array) -> Array:
    t = np.concatenate([np.zeros((*p.shape[:-1], 1)), p], axis=-1)
    return np.concatenate([r, 0.5 * _qmul(t, r)], axis=-1)


def dq_translation(D: ArrayLike) -> Array:
    r"""Translation :math:`p` of a unit DQ: the vector part of :math:`2\, d \otimes r^*`."""
    return _translation(_unit_dqs(D, "D"))


def _translation(D: Array) -> Array:
    return 2.0 * _qmul(D[..., 4:], _qconj(D[..., :4]))[..., 1:]


def dq_from_matrix(T: ArrayLike) -> Array:
    """Unit DQ of a 4×4 pose (real part with ``w >= 0``), or of each of a stack of them."""
    T = check_pose(T, "T", stack=True)
    return _from_rt(_quat_from_rotations(T[..., :3, :3]), T[..., :3, 3])


def dq_to_matrix(D: ArrayLike) -> Array:
    """4×4 pose of a unit DQ."""
    D = _unit_dqs(D, "D")
    T = np.zeros((*D.shape[:-1], 4, 4))
    T[..., :3, :3] = _qmatrix(D[..., :4])
    T[..., :3, 3] = _translation(D)
    T[..., 3, 3] = 1.0
    return T


def _cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (numpy's ``cross`` costs ten times more on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _shorter(D: Array) -> Array:
    """``D`` or ``-D``, whichever has a non-negative real scalar part (the shorter screw)."""
    return D * np.where(D[..., :1] < 0.0, -1.0, 1.0)


def dq_log(D: ArrayLike) -> Array:
    r"""Twist ``[ω, v]`` (length 6) with :math:`\log D = \tfrac12(\omega + \varepsilon v)`.

    :math:`\omega = \theta l`, :math:`\theta \in [0, \pi]` (shorter screw), and
    :math:`v = t - \tfrac12\,\omega\times t + \alpha(\theta)\,\omega\times(\omega\times t)`,
    :math:`\alpha = (1 - \tfrac\theta2\cot\tfrac\theta2)/\theta^2`: the inverse of the SE(3)
    left Jacobian applied to the translation ``t``.
    """
    return _log(_unit_dqs(D, "D"))


def _log(D: Array) -> Array:
    D = _shorter(D)
    r = D[..., :4]
    s = np.linalg.norm(r[..., 1:], axis=-1)
    theta = 2.0 * np.arctan2(s, r[..., 0])
    safe_s = np.where(s > 0.0, s, 1.0)
    theta_over_s = np.where(s > 0.0, theta / safe_s, 2.0 / np.maximum(r[..., 0], 1e-300))
    omega = theta_over_s[..., None] * r[..., 1:]
    t = _translation(D)
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    alpha = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0 + theta**4 / 30240.0,
        (1.0 - 0.5 * th / np.tan(0.5 * th)) / th**2,
    )
    wxt = _cross(omega, t)
    v = t - 0.5 * wxt + alpha[..., None] * _cross(omega, wxt)
    return np.concatenate([omega, v], axis=-1)


def dq_exp(xi: ArrayLike) -> Array:
    r"""Unit DQ :math:`\exp(\tfrac12(\omega + \varepsilon v))` of a twist ``xi = [ω, v]``.

    Rotation :math:`(\cos\tfrac\theta2, \tfrac{\sin(\theta/2)}{\theta}\omega)`, translation
    :math:`t = (I + \beta_1\hat\omega + \beta_2\hat\omega^2) v` with
    :math:`\beta_1 = (1-\cos\theta)/\theta^2`, :math:`\beta_2 = (\theta-\sin\theta)/\theta^3`.
    """
    return _exp(_components(xi, "xi", (6,)))


def _exp(xi: Array) -> Array:
    omega, v = xi[..., :3], xi[..., 3:]
    theta = np.linalg.norm(omega, axis=-1)
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    t2 = theta**2
    half_sinc = np.where(small, 0.5 - t2 / 48.0 + t2**2 / 3840.0, np.sin(0.5 * th) / th)
    # β₁ = (1 - cos θ)/θ² = 2 (sin(θ/2)/θ)²: the second form has no cancellation near the switch
    beta1 = np.where(small, 0.5 - t2 / 24.0 + t2**2 / 720.0, 2.0 * half_sinc**2)
    beta2 = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0, (th - np.sin(th)) / th**3)
    r = np.concatenate([np.cos(0.5 * theta)[..., None], half_sinc[..., None] * omega], axis=-1)
    wxv = _cross(omega, v)
    t = v + beta1[..., None] * wxv + beta2[..., None] * _cross(omega, wxv)
    return _from_rt(r, t)


def dq_pow(D: ArrayLike, tau: ArrayLike) -> Array:
    r""":math:`D^\tau = \exp(\tau \log D)` along the shorter screw of ``D``."""
    return _pow(_unit_dqs(D, "D"), tau)


def _pow(D: Array, tau: ArrayLike) -> Array:
    xi = _log(D)
    return _exp(_tau(tau, xi.shape[:-1])[..., None] * xi)


def screw_parameters(D: ArrayLike) -> tuple[Array, Array, Array, Array]:
    r"""Screw ``(θ, d, l, m)`` of a unit DQ: angle, translation along the axis, unit axis, moment.

    :math:`D = \cos\tfrac{\hat\theta}2 + \sin\tfrac{\hat\theta}2\,\hat s` with
    :math:`\hat\theta = \theta + \varepsilon d`, :math:`\hat s = l + \varepsilon m`. For a pure
    translation (:math:`\theta = 0`) the axis is the direction of travel and ``m = 0``.
    """
    xi = dq_log(D)
    omega, v = xi[..., :3], xi[..., 3:]
    theta = np.linalg.norm(omega, axis=-1)
    rotating = theta > 1e-12
    axis_src = np.where(rotating[..., None], omega, v)
    norm = np.linalg.norm(axis_src, axis=-1, keepdims=True)
    l = axis_src / np.where(norm > 0.0, norm, 1.0)
    d = np.sum(l * v, axis=-1)
    safe_theta = np.where(rotating, theta, 1.0)[..., None]
    m = np.where(rotating[..., None], (v - d[..., None] * l) / safe_theta, 0.0)
    return theta, d, l, m


def sclerp(A: ArrayLike, B: ArrayLike, tau: ArrayLike) -> Array:
    r"""Screw linear interpolation :math:`C(\tau) = A \otimes (A^* \otimes B)^\tau` (report Eq. 3.1).

    ``A`` and ``B`` are unit DQs; ``sclerp(A, B, 0)`` is ``A`` and ``sclerp(A, B, 1)`` is ``B``
    as a pose (the sign of the result follows ``A``).
    """
    A = _unit_dqs(A, "A")
    B = _unit_dqs(B, "B")
    return _dqmul(A, _pow(_dqmul(_dqconj(A), B), tau))


# ------------------------------------------------------------------------- gamma form


def gamma(D: ArrayLike) -> Array:
    r"""The report's :math:`\gamma = [p, Q]` (length 7) of a unit DQ."""
    D = _unit_dqs(D, "D")
    return np.concatenate([_translation(D), D[..., :4]], axis=-1)


def jacobian_j1(Q: ArrayLike) -> Array:
    r"""3×4 matrix :math:`J_1(Q)` with :math:`\tfrac12\omega_s = J_1 \dot Q` (spatial angular velocity).

    :math:`J_1 = [-q_v,\; q_0 I + \hat q_v]`, i.e.
    :math:`\tfrac12\omega_s = \operatorname{vec}(\dot Q \otimes Q^*)`.
    The report's Eq. 3.4 prints :math:`[-q_v,\; q_0 I - \hat q_v]`, which maps :math:`\dot Q` to half
    the *body* angular velocity; docs/conventions.md records the finite-difference check.
    """
    return _j1(_unit_quaternions(Q, "Q", stack=False))


def _j1(Q: Array) -> Array:
    q0, q1, q2, q3 = Q
    return np.array(
        [
            [-q1, q0, -q3, q2],
            [-q2, q3, q0, -q1],
            [-q3, -q2, q1, q0],
        ]
    )


def jacobian_j2(g: ArrayLike) -> Array:
    r"""6×7 matrix :math:`J_2` with :math:`J_2\dot\gamma = [v_s; \omega_s]` (report Eq. 3.4).

    :math:`J_2 = \begin{bmatrix} I & 2\hat p J_1 \\ 0 & 2 J_1 \end{bmatrix}`. Only the shape of
    ``g`` is checked, not that ``Q`` is a unit quaternion (the B-matrix step calls this every step,
    with the loop's γ): :func:`jacobian_j1` checks that.
    """
    g = _components(g, "g", (7,), stack=False)
    p, Q = g[:3], g[3:]
    j1 = _j1(Q)
    out = np.zeros((6, 7))
    out[:3, :3] = np.eye(3)
    out[:3, 3:] = 2.0 * _skew(p) @ j1
    out[3:, 3:] = 2.0 * j1
    return out


def twist_from_gamma_rate(g: ArrayLike, g_dot: ArrayLike, point: ArrayLike | None = None) -> Array:
    r""":math:`J_2(\gamma)\,\dot\gamma = [v_s; \omega_s]` (length 6) without forming :math:`J_2`.

    :math:`\omega_s = 2\operatorname{vec}(\dot Q \otimes Q^*)` and :math:`v_s = \dot p + p \times \omega_s`
    (for one ``γ``). With ``point`` :math:`c`, the linear part is instead the velocity of the point
    :math:`c` moving with the body, :math:`v_s - c \times \omega_s = \dot p + (p - c)\times\omega_s`
    (so ``point = p`` gives :math:`[\dot p; \omega_s]`).
    """
    g = np.asarray(g, dtype=float)
    g_dot = np.asarray(g_dot, dtype=float)
    if g.shape != (7,) or g_dot.shape != (7,):
        raise InputError("gamma", g.shape, "twist_from_gamma_rate takes one 7-vector γ and one γ̇")
    # scalar arithmetic: numpy's per-call cost dominates on 7-vectors
    px, py, pz, q0, q1, q2, q3 = g.tolist()
    dx, dy, dz, d0, d1, d2, d3 = g_dot.tolist()
    if point is not None:
        cx, cy, cz = np.asarray(point, dtype=float).tolist()
        px, py, pz = px - cx, py - cy, pz - cz
    # ω = 2 vec(Q̇ ⊗ Q*) = 2 (q0 Q̇_v - Q̇_0 q_v + q_v × Q̇_v)
    wx = 2.0 * (q0 * d1 - d0 * q1 + q2 * d3 - q3 * d2)
    wy = 2.0 * (q0 * d2 - d0 * q2 + q3 * d1 - q1 * d3)
    wz = 2.0 * (q0 * d3 - d0 * q3 + q1 * d2 - q2 * d1)
    return np.array([dx + py * wz - pz * wy, dy + pz * wx - px * wz, dz + px * wy - py * wx, wx, wy, wz])


def pose_distance(Ta: ArrayLike, Tb: ArrayLike) -> tuple[float, float]:
    r"""The report's stop criteria between two poses: :math:`(d, \phi)`.

    :math:`d = \lVert p_a - p_b \rVert` (Eq. 3.7) and
    :math:`\phi = \min(\lVert Q_a - Q_b\rVert, \lVert Q_a + Q_b\rVert)` (Eq. 3.8).
    """
    Ta, Tb = check_pose(Ta, "Ta"), check_pose(Tb, "Tb")
    d = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    qa = _quat_from_rotations(Ta[:3, :3])
    qb = _quat_from_rotations(Tb[:3, :3])
    phi = float(min(np.linalg.norm(qa - qb), np.linalg.norm(qa + qb)))
    return d, phi


# --------------------------------------------------------------------- SE(3) helpers


def skew(v: ArrayLike) -> Array:
    r"""Cross-product matrix :math:`\hat v` with :math:`\hat v w = v \times w`."""
    return _skew(_components(v, "v", (3,), stack=False))


def _skew(v: Array) -> Array:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle(Ra: ArrayLike, Rb: ArrayLike) -> float:
    """Rotation angle of :math:`R_a^T R_b` (rad), accurate near 0 and π."""
    Ra, Rb = _components(Ra, "Ra", (3, 3), stack=False), _components(Rb, "Rb", (3, 3), stack=False)
    check_rotation(Ra, "Ra")
    check_rotation(Rb, "Rb")
    R = Ra.T @ Rb
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    c = 0.5 * (np.trace(R) - 1.0)
    return float(np.arctan2(s, c))


def rotation(axis: str, angle: float) -> Array:
    """Elementary rotation matrix about ``"x"``, ``"y"`` or ``"z"`` by ``angle`` radians."""
    if not is_number(angle) or not np.isfinite(angle):
        raise InputError("angle", angle, "expected a finite number of radians")
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    if axis == "z":
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    raise InputError("axis", axis, "expected 'x', 'y' or 'z'")


def pose(R: ArrayLike, p: ArrayLike) -> Array:
    """4×4 homogeneous matrix of rotation ``R`` and position ``p``."""
    R = _components(R, "R", (3, 3), stack=False)
    check_rotation(R, "R")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = _components(p, "p", (3,), stack=False)
    return T

r"""Quaternions, dual quaternions and screw interpolation (ScLERP) on SE(3).

Conventions (docs/conventions.md):

* quaternion ``[w, x, y, z]``, scalar first (the report's :math:`q_0..q_3`), Hamilton product;
* dual quaternion ``[r, d]`` (length 8) with :math:`d = \tfrac12\, t \otimes r`, :math:`t = (0, p)`;
* pose: 4×4 homogeneous matrix; gamma form :math:`\gamma = [p, Q]` (length 7).

Every function accepts stacks: the last axis holds the 4, 8 or 7 components (4×4 for poses).

The logarithm of a unit dual quaternion is the screw of the motion,
:math:`\log D = \tfrac12(\theta + \varepsilon d)(l + \varepsilon m)`, written here as the twist
:math:`\tfrac12(\omega, v)` with :math:`\omega = \theta l` and :math:`v = d\,l + \theta m`, so that
:math:`D^\tau = \exp(\tau \log D)` is the screw motion scaled to the fraction :math:`\tau`
(report Eq. 3.1). The real part is taken with :math:`r_0 \ge 0`, i.e. the shorter of the two
screws (:math:`D` and :math:`-D` are the same pose), so :math:`\theta \in [0, \pi]`.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from qpmp._typing import Array
from qpmp.errors import InputError

# Below this rotation angle the trigonometric ratios switch to their Taylor series.
_SMALL_ANGLE = 1e-3


# --------------------------------------------------------------------------- quaternions


def quat_mul(a: ArrayLike, b: ArrayLike) -> Array:
    r"""Hamilton product :math:`a \otimes b` of quaternions ``[w, x, y, z]`` (MuJoCo's for one pair)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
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
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix of a unit quaternion."""
    q = np.asarray(q, dtype=float)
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
    (:mod:`qpmp.planners.target`)."""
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
    R = np.asarray(R, dtype=float)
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
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ra, da = a[..., :4], a[..., 4:]
    rb, db = b[..., :4], b[..., 4:]
    return np.concatenate([quat_mul(ra, rb), quat_mul(ra, db) + quat_mul(da, rb)], axis=-1)


def dq_conj(D: ArrayLike) -> Array:
    r"""Quaternion conjugate :math:`D^* = r^* + \varepsilon d^*` (the inverse of a unit DQ)."""
    D = np.asarray(D, dtype=float)
    return np.concatenate([quat_conj(D[..., :4]), quat_conj(D[..., 4:])], axis=-1)


def dq_from_rt(r: ArrayLike, p: ArrayLike) -> Array:
    r"""Unit DQ of rotation quaternion ``r`` and translation ``p``: :math:`d = \tfrac12 (0, p) \otimes r`."""
    r = np.asarray(r, dtype=float)
    p = np.asarray(p, dtype=float)
    t = np.concatenate([np.zeros((*p.shape[:-1], 1)), p], axis=-1)
    return np.concatenate([r, 0.5 * quat_mul(t, r)], axis=-1)


def dq_translation(D: ArrayLike) -> Array:
    r"""Translation :math:`p` of a unit DQ: the vector part of :math:`2\, d \otimes r^*`."""
    D = np.asarray(D, dtype=float)
    return 2.0 * quat_mul(D[..., 4:], quat_conj(D[..., :4]))[..., 1:]


def dq_from_matrix(T: ArrayLike) -> Array:
    """Unit DQ of a 4×4 pose (real part with ``w >= 0``)."""
    T = np.asarray(T, dtype=float)
    return dq_from_rt(quat_from_matrix(T[..., :3, :3]), T[..., :3, 3])


def dq_to_matrix(D: ArrayLike) -> Array:
    """4×4 pose of a unit DQ."""
    D = np.asarray(D, dtype=float)
    T = np.zeros((*D.shape[:-1], 4, 4))
    T[..., :3, :3] = quat_to_matrix(D[..., :4])
    T[..., :3, 3] = dq_translation(D)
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
    D = _shorter(np.asarray(D, dtype=float))
    r = D[..., :4]
    s = np.linalg.norm(r[..., 1:], axis=-1)
    theta = 2.0 * np.arctan2(s, r[..., 0])
    safe_s = np.where(s > 0.0, s, 1.0)
    theta_over_s = np.where(s > 0.0, theta / safe_s, 2.0 / np.maximum(r[..., 0], 1e-300))
    omega = theta_over_s[..., None] * r[..., 1:]
    t = dq_translation(D)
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
    xi = np.asarray(xi, dtype=float)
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
    return dq_from_rt(r, t)


def dq_pow(D: ArrayLike, tau: ArrayLike) -> Array:
    r""":math:`D^\tau = \exp(\tau \log D)` along the shorter screw of ``D``."""
    tau = np.asarray(tau, dtype=float)
    return dq_exp(tau[..., None] * dq_log(D))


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
    A = np.asarray(A, dtype=float)
    return dq_mul(A, dq_pow(dq_mul(dq_conj(A), B), tau))


# ------------------------------------------------------------------------- gamma form


def gamma(D: ArrayLike) -> Array:
    r"""The report's :math:`\gamma = [p, Q]` (length 7) of a unit DQ."""
    D = np.asarray(D, dtype=float)
    return np.concatenate([dq_translation(D), D[..., :4]], axis=-1)


def jacobian_j1(Q: ArrayLike) -> Array:
    r"""3×4 matrix :math:`J_1(Q)` with :math:`\tfrac12\omega_s = J_1 \dot Q` (spatial angular velocity).

    :math:`J_1 = [-q_v,\; q_0 I + \hat q_v]`, i.e.
    :math:`\tfrac12\omega_s = \operatorname{vec}(\dot Q \otimes Q^*)`.
    The report's Eq. 3.4 prints :math:`[-q_v,\; q_0 I - \hat q_v]`, which maps :math:`\dot Q` to half
    the *body* angular velocity; docs/conventions.md records the finite-difference check.
    """
    q = np.asarray(Q, dtype=float)
    q0, q1, q2, q3 = q
    return np.array(
        [
            [-q1, q0, -q3, q2],
            [-q2, q3, q0, -q1],
            [-q3, -q2, q1, q0],
        ]
    )


def jacobian_j2(g: ArrayLike) -> Array:
    r"""6×7 matrix :math:`J_2` with :math:`J_2\dot\gamma = [v_s; \omega_s]` (report Eq. 3.4).

    :math:`J_2 = \begin{bmatrix} I & 2\hat p J_1 \\ 0 & 2 J_1 \end{bmatrix}`.
    """
    g = np.asarray(g, dtype=float)
    p, Q = g[:3], g[3:]
    j1 = jacobian_j1(Q)
    out = np.zeros((6, 7))
    out[:3, :3] = np.eye(3)
    out[:3, 3:] = 2.0 * skew(p) @ j1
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
    Ta = np.asarray(Ta, dtype=float)
    Tb = np.asarray(Tb, dtype=float)
    d = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]))
    qa = quat_from_matrix(Ta[:3, :3])
    qb = quat_from_matrix(Tb[:3, :3])
    phi = float(min(np.linalg.norm(qa - qb), np.linalg.norm(qa + qb)))
    return d, phi


# --------------------------------------------------------------------- SE(3) helpers


def skew(v: ArrayLike) -> Array:
    r"""Cross-product matrix :math:`\hat v` with :math:`\hat v w = v \times w`."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle(Ra: ArrayLike, Rb: ArrayLike) -> float:
    """Rotation angle of :math:`R_a^T R_b` (rad), accurate near 0 and π."""
    R = np.asarray(Ra, dtype=float).T @ np.asarray(Rb, dtype=float)
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    c = 0.5 * (np.trace(R) - 1.0)
    return float(np.arctan2(s, c))


def rotation(axis: str, angle: float) -> Array:
    """Elementary rotation matrix about ``"x"``, ``"y"`` or ``"z"`` by ``angle`` radians."""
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
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(p, dtype=float)
    return T

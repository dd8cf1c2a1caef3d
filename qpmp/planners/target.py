r"""Algorithm M's per-step work towards one waypoint, in scalar arithmetic.

Every step of the loop needs, for the current tool pose :math:`A` and the waypoint :math:`B`:
the stop criteria :math:`(d, \phi)` (report Eq. 3.7, 3.8), the ScLERP target
:math:`C = A \otimes (A^* \otimes B)^\tau` (Eq. 3.1) as a pose, and
:math:`\Delta\gamma = \gamma(C) - \gamma(A)` with :math:`C`'s quaternion in :math:`A`'s hemisphere.
:mod:`qpmp.dualquat` computes these with vectorised numpy, which on 8-vectors spends most of its
time creating small arrays. :class:`ScrewTarget` computes them on Python floats, in the world
frame and in closed form (:func:`screw_step`): the waypoint's quaternion once per segment, the
current pose's (:func:`qpmp.dualquat.quat_tuple_from_matrix`) once per step, shared by the stop
criteria and the next target. The results agree with the dual-quaternion library (``sclerp``,
``gamma``, ``dq_to_matrix``, ``pose_distance``) to rounding, and with a 50-digit evaluation of
:math:`\log` and :math:`\exp` to a few ulps (tests/test_target.py).

:math:`\log` and :math:`\exp` are :func:`qpmp.dualquat.dq_log` and :func:`qpmp.dualquat.dq_exp`
(the shorter screw, series below ``1e-3`` rad).
"""

from __future__ import annotations

import math

import numpy as np

from qpmp import dualquat as dq
from qpmp._typing import Array

Quat = tuple[float, float, float, float]
Vec = tuple[float, float, float]
SMALL_ANGLE = dq._SMALL_ANGLE


def pose_entries(r: Quat, p: Vec) -> tuple[float, ...]:
    """The 16 entries, row by row, of the 4×4 pose with unit quaternion ``r`` and position ``p``
    (the formula of :func:`qpmp.dualquat.quat_to_matrix`)."""
    w, x, y, z = r
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        p[0],
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        p[1],
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
        p[2],
        0.0,
        0.0,
        0.0,
        1.0,
    )


def screw_step(ra: Quat, pa: Vec, rb: Quat, pb: Vec, tau: float) -> tuple[Quat, Vec]:
    r"""The rotation :math:`r_C` and the displacement :math:`p_C - p_A` of
    :math:`C = A (A^* B)^\tau` for poses :math:`A = (r_A, p_A)`, :math:`B = (r_B, p_B)`, in
    closed form in the world frame.

    :math:`(A^* B)^\tau = \exp(\tau \log A^* B)` along the shorter screw, written out: with
    :math:`r = r_B r_A^*` (:math:`w \ge 0`) of angle :math:`\theta` and vector part :math:`u`,
    :math:`\omega = (\theta / |u|)\,u` the world-frame rotation vector, :math:`e = p_B - p_A` and
    :math:`\varphi = \tau\theta`,

    .. math:: r_C = (\cos\tfrac\varphi2,\ \sin\tfrac\varphi2\,u/|u|)\, r_A,\qquad
              p_C - p_A = \tau e + c_1\,\omega\times e + c_2\,\omega\times(\omega\times e),

    :math:`c_1 = -\tfrac\tau2 + \beta_1\tau^2 g + \tfrac12\beta_2\tau^3\theta^2`,
    :math:`c_2 = \alpha\tau - \tfrac12\beta_1\tau^2 + \beta_2\tau^3 g`, where
    :math:`g = 1 - \alpha\theta^2`, :math:`\alpha(\theta)` is :func:`qpmp.dualquat.dq_log`'s and
    :math:`\beta_{1,2}(\varphi)` are :func:`qpmp.dualquat.dq_exp`'s: the log's
    :math:`v = e - \tfrac12\omega\times e + \alpha\,\omega\times(\omega\times e)`, scaled by
    :math:`\tau` and mapped by the exp, stays in the span of :math:`e`, :math:`\omega\times e` and
    :math:`\omega\times(\omega\times e)`, since :math:`\omega\times(\omega\times(\omega\times e))
    = -\theta^2\,\omega\times e`. Two cross products instead of the log's and the exp's four, and no
    change of frame."""
    aw, ax, ay, az = ra
    bw, bx, by, bz = rb
    w = bw * aw + bx * ax + by * ay + bz * az  # r = r_B r_A^*
    x = bx * aw - bw * ax - by * az + bz * ay
    y = by * aw - bw * ay + bx * az - bz * ax
    z = bz * aw - bw * az - bx * ay + by * ax
    if w < 0.0:  # the shorter screw
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    theta = 2.0 * math.atan2(s, w)
    k = theta / s if s > 0.0 else 2.0 / max(w, 1e-300)  # |ω| / |u|
    phi = tau * theta
    p2 = phi * phi
    if theta < SMALL_ANGLE:
        alpha = 1.0 / 12.0 + theta**2 / 720.0 + theta**4 / 30240.0
    else:
        alpha = (1.0 - 0.5 * theta / math.tan(0.5 * theta)) / theta**2
    cos_half = math.cos(0.5 * phi)
    if phi < SMALL_ANGLE:
        half_sinc = 0.5 - p2 / 48.0 + p2**2 / 3840.0  # sin(φ/2) / φ
        beta1 = 0.5 - p2 / 24.0 + p2**2 / 720.0
        beta2 = 1.0 / 6.0 - p2 / 120.0 + p2**2 / 5040.0
    else:
        sin_half = math.sin(0.5 * phi)
        half_sinc = sin_half / phi
        beta1 = 2.0 * sin_half * sin_half / p2  # (1 - cos φ) / φ²
        beta2 = (phi - 2.0 * sin_half * cos_half) / (p2 * phi)  # (φ - sin φ) / φ³
    g = 1.0 - alpha * theta * theta
    tau2 = tau * tau
    c1 = (-0.5 * tau + beta1 * tau2 * g + 0.5 * beta2 * tau2 * tau * theta * theta) * k
    c2 = (alpha * tau - 0.5 * beta1 * tau2 + beta2 * tau2 * tau * g) * k * k
    ex, ey, ez = pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]
    ux, uy, uz = y * ez - z * ey, z * ex - x * ez, x * ey - y * ex  # u × e
    vx, vy, vz = y * uz - z * uy, z * ux - x * uz, x * uy - y * ux  # u × (u × e)
    dp = (tau * ex + c1 * ux + c2 * vx, tau * ey + c1 * uy + c2 * vy, tau * ez + c1 * uz + c2 * vz)
    f = tau * k * half_sinc  # sin(φ/2) / |u|
    qw, qx, qy, qz = cos_half, f * x, f * y, f * z
    rc = (
        qw * aw - qx * ax - qy * ay - qz * az,
        qw * ax + qx * aw + qy * az - qz * ay,
        qw * ay - qx * az + qy * aw + qz * ax,
        qw * az + qx * ay - qy * ax + qz * aw,
    )
    return rc, dp


class ScrewTarget:
    """The stop criteria and ScLERP targets towards the waypoint ``goal`` (a 4×4 pose, or its unit
    dual quaternion)."""

    def __init__(self, goal: Array) -> None:
        goal = np.asarray(goal, dtype=float)
        self.goal = dq.dq_to_matrix(goal) if goal.shape == (8,) else goal
        self._pB: Vec = tuple(self.goal[:3, 3].tolist())
        self._qB = dq.quat_tuple_from_matrix(self.goal[:3, :3])  # w >= 0, as dq_from_matrix
        self._key = b""  # the last pose seen (its bytes), with its quaternion and position
        self._qA: Quat = (1.0, 0.0, 0.0, 0.0)
        self._pA: Vec = (0.0, 0.0, 0.0)

    def _see(self, pose: Array) -> tuple[Quat, Vec]:
        """The quaternion and position of ``pose`` (kept for the next call with the same pose)."""
        key = pose.tobytes()
        if key != self._key:
            self._key, self._pA = key, tuple(pose[:3, 3].tolist())
            self._qA = dq.quat_tuple_from_matrix(pose[:3, :3])
        return self._qA, self._pA

    def see(self, pose: Array, quat: Quat, position: Vec) -> None:
        """Take ``quat`` and ``position`` (:meth:`qpmp.Robot.tool_frame`) as those of ``pose`` for the
        calls that follow with the same pose, instead of computing them from it."""
        self._key, self._qA, self._pA = pose.tobytes(), quat, position

    def distance(self, pose: Array) -> tuple[float, float]:
        r""":math:`(d, \phi)` of ``pose`` to the waypoint (:func:`qpmp.dualquat.pose_distance`)."""
        qa, pa = self._see(pose)
        pb, qb = self._pB, self._qB
        d = math.sqrt((pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2 + (pa[2] - pb[2]) ** 2)
        minus = math.sqrt(
            (qa[0] - qb[0]) ** 2 + (qa[1] - qb[1]) ** 2 + (qa[2] - qb[2]) ** 2 + (qa[3] - qb[3]) ** 2
        )
        plus = math.sqrt(
            (qa[0] + qb[0]) ** 2 + (qa[1] + qb[1]) ** 2 + (qa[2] + qb[2]) ** 2 + (qa[3] + qb[3]) ** 2
        )
        return d, min(minus, plus)

    def step_target(self, pose: Array, tau: float) -> tuple[Array, Array, Array]:
        r"""For the tool at ``pose``: :math:`\gamma(A)`, :math:`\Delta\gamma` and :math:`C(\tau)` as a
        4×4 pose (what :meth:`qpmp.planners.loop.StepRequest.toward` returns).

        :math:`C` in closed form (:func:`screw_step`); :math:`\Delta\gamma` is its displacement and
        :math:`r_C - r_A`, :math:`r_C` taken in :math:`r_A`'s hemisphere."""
        ra, pa = self._see(pose)
        rc, (dx, dy, dz) = screw_step(ra, pa, self._qB, self._pB, tau)
        sign = -1.0 if rc[0] * ra[0] + rc[1] * ra[1] + rc[2] * ra[2] + rc[3] * ra[3] < 0.0 else 1.0
        w, x, y, z = rc
        out = np.array(
            [
                *pa,
                *ra,
                dx,
                dy,
                dz,
                sign * w - ra[0],
                sign * x - ra[1],
                sign * y - ra[2],
                sign * z - ra[3],
                *pose_entries(rc, (pa[0] + dx, pa[1] + dy, pa[2] + dz)),
            ]
        )
        gamma_a, delta, target = out[:7], out[7:14], out[14:].reshape(4, 4)
        return gamma_a, delta, target

r"""Algorithm M's per-step work towards one waypoint, in scalar arithmetic.

Every step of the loop needs, for the current tool pose :math:`A` and the waypoint :math:`B`:
the stop criteria :math:`(d, \phi)` (report Eq. 3.7, 3.8), the ScLERP target
:math:`C = A \otimes (A^* \otimes B)^\tau` (Eq. 3.1) as a pose, and
:math:`\Delta\gamma = \gamma(C) - \gamma(A)` with :math:`C`'s quaternion in :math:`A`'s hemisphere.
:mod:`qpmp.dualquat` computes these with vectorised numpy, which on 8-vectors spends most of its
time creating small arrays. :class:`ScrewTarget` computes them on Python floats, on rotations and
translations rather than dual parts (:meth:`ScrewTarget.step_target`): the waypoint's quaternion
once per segment, the current pose's (:func:`qpmp.dualquat.quat_tuple_from_matrix`)
once per step, shared by the stop criteria and the next
target. The results agree with the dual-quaternion library (``sclerp``, ``gamma``,
``dq_to_matrix``, ``pose_distance``) to rounding, 1e-15 (tests/test_target.py).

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


def _mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product (the formula of :func:`qpmp.dualquat.quat_mul`)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _conj(a: Quat) -> Quat:
    return (a[0], -a[1], -a[2], -a[3])


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rotate(r: Quat, v: Vec, inverse: bool = False) -> Vec:
    r""":math:`R(r)\,v` (or :math:`R(r)^T v`): :math:`v + 2w\,u\times v + 2\,u\times(u\times v)` for
    :math:`r = (w, u)` (:math:`-w` for the inverse)."""
    w = -r[0] if inverse else r[0]
    ux, uy, uz = r[1], r[2], r[3]
    vx, vy, vz = v
    cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx  # u × v
    return (
        vx + 2.0 * (w * cx + uy * cz - uz * cy),
        vy + 2.0 * (w * cy + uz * cx - ux * cz),
        vz + 2.0 * (w * cz + ux * cy - uy * cx),
    )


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


def _pow(r: Quat, t: Vec, tau: float) -> tuple[Quat, Vec]:
    r""":math:`D^\tau = \exp(\tau \log D)` along the shorter screw of the unit DQ with rotation ``r``
    and translation ``t``; the result as (rotation, translation)."""
    if r[0] < 0.0:  # the shorter screw: -D (the translation is the same)
        r = (-r[0], -r[1], -r[2], -r[3])
    s = math.sqrt(r[1] * r[1] + r[2] * r[2] + r[3] * r[3])
    theta = 2.0 * math.atan2(s, r[0])
    theta_over_s = theta / s if s > 0.0 else 2.0 / max(r[0], 1e-300)
    omega = (theta_over_s * r[1], theta_over_s * r[2], theta_over_s * r[3])
    if theta < SMALL_ANGLE:
        alpha = 1.0 / 12.0 + theta**2 / 720.0 + theta**4 / 30240.0
    else:
        alpha = (1.0 - 0.5 * theta / math.tan(0.5 * theta)) / theta**2
    wxt = _cross(omega, t)
    wwxt = _cross(omega, wxt)
    v = (
        tau * (t[0] - 0.5 * wxt[0] + alpha * wwxt[0]),
        tau * (t[1] - 0.5 * wxt[1] + alpha * wwxt[1]),
        tau * (t[2] - 0.5 * wxt[2] + alpha * wwxt[2]),
    )
    w = (tau * omega[0], tau * omega[1], tau * omega[2])
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    t2 = th**2
    if th < SMALL_ANGLE:
        half_sinc = 0.5 - t2 / 48.0 + t2**2 / 3840.0
        beta1 = 0.5 - t2 / 24.0 + t2**2 / 720.0
        beta2 = 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0
    else:
        half_sinc = math.sin(0.5 * th) / th
        beta1 = (1.0 - math.cos(th)) / t2
        beta2 = (th - math.sin(th)) / th**3
    r_tau = (math.cos(0.5 * th), half_sinc * w[0], half_sinc * w[1], half_sinc * w[2])
    wxv = _cross(w, v)
    wwxv = _cross(w, wxv)
    p_tau = (
        v[0] + beta1 * wxv[0] + beta2 * wwxv[0],
        v[1] + beta1 * wxv[1] + beta2 * wwxv[1],
        v[2] + beta1 * wxv[2] + beta2 * wwxv[2],
    )
    return r_tau, p_tau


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

        With :math:`A = (r_A, p_A)`: :math:`A^* B` has rotation :math:`r_A^* r_B` and translation
        :math:`R_A^T (p_B - p_A)`; :math:`C` has rotation :math:`r_A r_\tau` and translation
        :math:`p_A + R_A p_\tau` for :math:`(A^* B)^\tau = (r_\tau, p_\tau)`."""
        ra, pa = self._see(pose)
        pb = self._pB
        rd = _mul(_conj(ra), self._qB)
        td = _rotate(ra, (pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]), inverse=True)
        r_tau, p_tau = _pow(rd, td, tau)
        rc = _mul(ra, r_tau)
        moved = _rotate(ra, p_tau)
        pc = (pa[0] + moved[0], pa[1] + moved[1], pa[2] + moved[2])
        sign = -1.0 if rc[0] * ra[0] + rc[1] * ra[1] + rc[2] * ra[2] + rc[3] * ra[3] < 0.0 else 1.0
        w, x, y, z = rc
        out = np.array(
            [
                *pa,
                *ra,
                pc[0] - pa[0],
                pc[1] - pa[1],
                pc[2] - pa[2],
                sign * w - ra[0],
                sign * x - ra[1],
                sign * y - ra[2],
                sign * z - ra[3],
                *pose_entries(rc, pc),
            ]
        )
        gamma_a, delta, target = out[:7], out[7:14], out[14:].reshape(4, 4)
        return gamma_a, delta, target

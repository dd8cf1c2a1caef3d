r"""Algorithm M's per-step work towards one waypoint, in scalar arithmetic.

Every step of the loop needs, for the current tool pose :math:`A` and the waypoint :math:`B`:
the stop criteria :math:`(d, \phi)` (report Eq. 3.7, 3.8), the ScLERP target
:math:`C = A \otimes (A^* \otimes B)^\tau` (Eq. 3.1) as a pose, and
:math:`\Delta\gamma = \gamma(C) - \gamma(A)` with :math:`C`'s quaternion in :math:`A`'s hemisphere.
:mod:`qpmp.dualquat` computes these with vectorised numpy, which on 8-vectors spends most of its
time creating small arrays. :class:`ScrewTarget` does the same operations, in the same order, on
Python floats: the waypoint's dual quaternion and quaternion are computed once per segment, the
current pose's quaternion (MuJoCo's ``mju_mat2Quat``, as in :func:`qpmp.dualquat.quat_from_matrix`)
once per step and shared by the stop criteria and the next target. The results agree with
:meth:`qpmp.planners.loop.StepRequest.toward` and :func:`qpmp.dualquat.pose_distance` to rounding
(tests/test_target.py).

:math:`\log` and :math:`\exp` are :func:`qpmp.dualquat.dq_log` and :func:`qpmp.dualquat.dq_exp`
(the shorter screw, series below ``1e-3`` rad).
"""

from __future__ import annotations

import math

import mujoco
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


def _dual_part(r: Quat, p: Vec) -> Quat:
    r""":math:`d = \tfrac12 (0, p) \otimes r`."""
    d = _mul((0.0, p[0], p[1], p[2]), r)
    return (0.5 * d[0], 0.5 * d[1], 0.5 * d[2], 0.5 * d[3])


def _translation(r: Quat, d: Quat) -> Vec:
    r"""The vector part of :math:`2\, d \otimes r^*`."""
    t = _mul(d, _conj(r))
    return (2.0 * t[1], 2.0 * t[2], 2.0 * t[3])


def _quat(pose: Array) -> Quat:
    """The rotation's unit quaternion with ``w >= 0`` (MuJoCo's conversion)."""
    out = np.empty(4)
    mujoco.mju_mat2Quat(out, pose[:3, :3].ravel())
    w, x, y, z = out.tolist()
    return (-w, -x, -y, -z) if w < 0.0 else (w, x, y, z)


def _pow(r: Quat, d: Quat, tau: float) -> tuple[Quat, Quat]:
    r""":math:`D^\tau = \exp(\tau \log D)` along the shorter screw of the unit DQ ``(r, d)``."""
    if r[0] < 0.0:
        r = (-r[0], -r[1], -r[2], -r[3])
        d = (-d[0], -d[1], -d[2], -d[3])
    s = math.sqrt(r[1] * r[1] + r[2] * r[2] + r[3] * r[3])
    theta = 2.0 * math.atan2(s, r[0])
    theta_over_s = theta / s if s > 0.0 else 2.0 / max(r[0], 1e-300)
    omega = (theta_over_s * r[1], theta_over_s * r[2], theta_over_s * r[3])
    t = _translation(r, d)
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
    # exp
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
    return r_tau, _dual_part(r_tau, p_tau)


class ScrewTarget:
    """The stop criteria and ScLERP targets towards the waypoint ``goal`` (a 4×4 pose)."""

    def __init__(self, goal: Array) -> None:
        B = dq.dq_from_matrix(goal)
        self.goal = np.asarray(goal, dtype=float)
        self._rB: Quat = tuple(B[:4].tolist())
        self._dB: Quat = tuple(B[4:].tolist())
        self._pB: Vec = tuple(self.goal[:3, 3].tolist())
        self._qB = _quat(self.goal)
        self._key = b""  # the last pose seen (its bytes), with its quaternion and position
        self._qA: Quat = (1.0, 0.0, 0.0, 0.0)
        self._pA: Vec = (0.0, 0.0, 0.0)

    def _see(self, pose: Array) -> tuple[Quat, Vec]:
        """The quaternion and position of ``pose`` (kept for the next call with the same pose)."""
        key = pose.tobytes()
        if key != self._key:
            self._key, self._qA, self._pA = key, _quat(pose), tuple(pose[:3, 3].tolist())
        return self._qA, self._pA

    def distance(self, pose: Array) -> tuple[float, float]:
        r""":math:`(d, \phi)` of ``pose`` to the waypoint (:func:`qpmp.dualquat.pose_distance`)."""
        qa, pa = self._see(pose)
        pb, qb = self._pB, self._qB
        d = math.sqrt((pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2 + (pa[2] - pb[2]) ** 2)
        minus = math.sqrt(sum((qa[i] - qb[i]) ** 2 for i in range(4)))
        plus = math.sqrt(sum((qa[i] + qb[i]) ** 2 for i in range(4)))
        return d, min(minus, plus)

    def step_target(self, pose: Array, tau: float) -> tuple[Array, Array, Array]:
        r"""For the tool at ``pose``: :math:`\gamma(A)`, :math:`\Delta\gamma` and :math:`C(\tau)` as a
        4×4 pose (what :meth:`qpmp.planners.loop.StepRequest.toward` computes)."""
        ra, pa = self._see(pose)
        da = _dual_part(ra, pa)
        ra_c, da_c = _conj(ra), _conj(da)
        rd = _mul(ra_c, self._rB)
        dd1, dd2 = _mul(ra_c, self._dB), _mul(da_c, self._rB)
        dd = (dd1[0] + dd2[0], dd1[1] + dd2[1], dd1[2] + dd2[2], dd1[3] + dd2[3])
        r_tau, d_tau = _pow(rd, dd, tau)
        rc = _mul(ra, r_tau)
        dc1, dc2 = _mul(ra, d_tau), _mul(da, r_tau)
        dc = (dc1[0] + dc2[0], dc1[1] + dc2[1], dc1[2] + dc2[2], dc1[3] + dc2[3])
        ga_p, gc_p = _translation(ra, da), _translation(rc, dc)
        sign = -1.0 if rc[0] * ra[0] + rc[1] * ra[1] + rc[2] * ra[2] + rc[3] * ra[3] < 0.0 else 1.0
        gamma_a = np.array([*ga_p, *ra])
        delta = np.array(
            [
                gc_p[0] - ga_p[0],
                gc_p[1] - ga_p[1],
                gc_p[2] - ga_p[2],
                sign * rc[0] - ra[0],
                sign * rc[1] - ra[1],
                sign * rc[2] - ra[2],
                sign * rc[3] - ra[3],
            ]
        )
        w, x, y, z = rc
        target = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y), gc_p[0]],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x), gc_p[1]],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y), gc_p[2]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        return gamma_a, delta, target

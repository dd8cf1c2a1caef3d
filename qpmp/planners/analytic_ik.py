r"""Closed-form inverse kinematics of the elbow manipulator (``elbow6``, report Table 1.1).

The arm (docs/conventions.md): j1 about +z through :math:`(0, 0, l_0)`; j2, j3 about −x through
the shoulder and the elbow :math:`(0, l_1, l_0)`; a spherical wrist at
:math:`w_0 = (0, l_1 + l_2, l_0)` with j4 (+z), j5 (−x), j6 (+y); the tool frame :math:`T` further
along +y, with identity orientation at θ = 0. For a goal pose :math:`(R, p)`:

1. wrist centre :math:`w = p - T\,R\,\hat y`;
2. j1 turns the arm's plane: :math:`\theta_1 = \operatorname{atan2}(-w_x, w_y)` or that + π
   (reaching over the shoulder), giving the in-plane reach :math:`r = \pm\sqrt{w_x^2 + w_y^2}` and
   height :math:`h = w_z - l_0`;
3. j2, j3 are a planar two-link arm, :math:`r = l_1 c_2 + l_2 c_{23}`,
   :math:`h = -(l_1 s_2 + l_2 s_{23})`: elbow up or down;
4. the wrist solves :math:`R_z(\theta_4) R_x(-\theta_5) R_y(\theta_6) = A^\top R` with
   :math:`A = R_z(\theta_1) R_x(-\theta_{23})` (two branches, :math:`\theta_5` and
   :math:`\pi - \theta_5`).

Up to 8 solutions; each is checked against the forward kinematics and the joint limits. The
dimensions are read from the model (joint and site positions at θ = 0), so a rescaled elbow arm
works too. The escape takes a closed form as the complete solution set, so it uses one only for the
shipped model it was written for (:func:`closed_form_ik`): a user's file of the same name may have
another structure, whose solutions the closed form would miss.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from qpmp._typing import Array
from qpmp.robot import Robot

FK_TOL = 1e-9  # m / rad: a candidate must reproduce the pose this closely


def _wrap(angle: Array) -> Array:
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def elbow_ik(robot: Robot, target: Array) -> list[Array]:
    """Every IK solution of ``target`` (4×4) within the joint limits, for the elbow arm."""
    zero = np.zeros(robot.n)
    robot.forward(zero)
    anchors = robot.data.xanchor
    shoulder, elbow, wrist = anchors[1], anchors[2], anchors[3]
    l0 = float(shoulder[2])
    l1 = float(np.linalg.norm(elbow - shoulder))
    l2 = float(np.linalg.norm(wrist - elbow))
    tool = robot.fk(zero)[:3, 3]
    offset = float(tool[1] - wrist[1])
    R, p = target[:3, :3], target[:3, 3]
    w = p - offset * R[:, 1]
    solutions: list[Array] = []
    base = np.arctan2(-w[0], w[1])
    for theta1, reach in ((base, np.hypot(w[0], w[1])), (base + np.pi, -np.hypot(w[0], w[1]))):
        h = w[2] - l0
        cos3 = (reach**2 + h**2 - l1**2 - l2**2) / (2.0 * l1 * l2)
        if abs(cos3) > 1.0 + 1e-12:
            continue
        for sign in (1.0, -1.0):
            theta3 = sign * np.arccos(np.clip(cos3, -1.0, 1.0))
            theta2 = np.arctan2(-h, reach) - np.arctan2(l2 * np.sin(theta3), l1 + l2 * np.cos(theta3))
            arm = _rz(theta1) @ _rx(-(theta2 + theta3))
            M = arm.T @ R
            beta = np.arcsin(np.clip(M[2, 1], -1.0, 1.0))
            for b in (beta, np.pi - beta):
                cb = np.cos(b)
                if abs(cb) < 1e-12:
                    continue
                theta4 = np.arctan2(-M[0, 1] / cb, M[1, 1] / cb)
                theta6 = np.arctan2(-M[2, 0] / cb, M[2, 2] / cb)
                q = _wrap(np.array([theta1, theta2, theta3, theta4, -b, theta6]))
                solutions.append(q)
    out: list[Array] = []
    for q in solutions:
        if not robot.within_limits(q):
            continue
        T = robot.fk(q)
        if np.abs(T[:3, 3] - p).max() > FK_TOL or np.abs(T[:3, :3] - R).max() > FK_TOL:
            continue
        if all(np.abs(q - other).max() > 1e-9 for other in out):
            out.append(q)
    return out


def _rz(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> Array:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


ANALYTIC_IK = {"elbow6": elbow_ik}  # shipped robot's name -> closed-form IK (all solutions)


def closed_form_ik(robot: Robot) -> Callable[[Robot, Array], list[Array]] | None:
    """The closed-form IK (every solution) of ``robot`` if it is a shipped model that has one."""
    return ANALYTIC_IK.get(robot.name) if robot.shipped else None

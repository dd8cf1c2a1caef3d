r"""Smooth passes through via points: the step carried across a waypoint switch.

Algorithm M as the report gives it starts every segment afresh: the step into a reached waypoint
has shrunk with the near-goal schedule, and the first step towards the next one is
:math:`\tau` of the whole way there, 14–40× larger and pointing elsewhere (the report's Section 4.3
"micro-flaw"). At a via point, where the robot is not meant to stop, :class:`ViaPass` carries the
last step across the switch instead. For the first ``steps`` steps of the new segment the
commanded increment is

.. math::
    \beta\,\Delta\gamma_j = (1 - w_j)\,\lvert u_j\rvert\,\hat u_{last} + w_j\,u_j, \qquad
    w_j = \tfrac{j + 1}{\text{steps} + 1},

where :math:`u_j` is the schedule's own :math:`\beta\,\Delta\gamma` towards the next waypoint,
shortened to at most ``growth``:sup:`j+1` times the last step's :math:`\lvert\beta\,\Delta\gamma\rvert`, and
:math:`\hat u_{last}` the last step's direction: the direction turns gradually from the approach to
the departure and the size grows geometrically from the last step's, so the joint velocity is
continuous through the via point. The size cap stays on after the blend until the schedule's step
is the smaller, and :math:`\tau` is shortened with it. A rule's posture pull blends the same way
(:attr:`StepRequest.blend` = :math:`w_j`: the QP's pull is :math:`w_j` of the new one plus
:math:`1 - w_j` of its last), or a redundant arm's first step would turn to the new posture target
at once. The target pose of a blended step is :math:`\gamma(A) + \Delta\gamma` (position, and
the quaternion renormalised).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from qpmp._typing import Array
from qpmp.planners.target import pose_entries

if TYPE_CHECKING:
    from qpmp.planners.loop import StepRequest


class ViaPass:
    """The blend of one via point's switch (see the module docstring)."""

    def __init__(self, last: StepRequest, steps: int, growth: float) -> None:
        self.last = last.beta * last.delta_gamma  # the last commanded increment
        self.last_quat = last.gamma[3:]
        self.steps = steps
        self.growth = growth
        self.j = 0
        self.done = not np.any(self.last)

    def shape(self, request: StepRequest) -> StepRequest:
        """``request`` (the schedule's step of the new segment) carried across the switch."""
        if self.done:
            return request
        last = self.last.copy()
        if request.gamma[3:] @ self.last_quat < 0.0:  # the pose's quaternion changed sign
            last[3:] *= -1.0
        u = request.beta * request.delta_gamma
        size, last_size = _norm(u), _norm(last)
        try:
            cap = last_size * self.growth ** (self.j + 1)
        except OverflowError:  # a growth so large that it caps nothing
            cap = math.inf
        shorten = 1.0
        if size > cap:
            shorten = cap / size
            u *= shorten
            size = cap
        elif self.j >= self.steps:
            self.done = True
            return request
        w = min(1.0, (self.j + 1) / (self.steps + 1))
        step = (1.0 - w) * size * last / last_size + w * u
        self.j += 1
        return _with_increment(request, step / request.beta, request.tau * shorten, w)


def _with_increment(request: StepRequest, delta_gamma: Array, tau: float, blend: float) -> StepRequest:
    r"""``request`` with the increment ``delta_gamma``, its target pose
    :math:`\gamma(A) + \Delta\gamma`, ``tau`` and the weight ``blend`` of the new segment's
    posture pull against the last step's (:attr:`StepRequest.blend`)."""
    g = request.gamma + delta_gamma
    w, x, y, z = (g[3:] / _norm(g[3:])).tolist()
    px, py, pz = g[:3].tolist()
    target = np.array(pose_entries((w, x, y, z), (px, py, pz))).reshape(4, 4)
    return request.replace(delta_gamma=delta_gamma, target=target, tau=tau, blend=blend)


def _norm(v: Array) -> float:
    r""":math:`\lVert v\rVert_2` as ``np.linalg.norm`` computes it (the root of ``v.dot(v)``), without
    its dispatch."""
    return math.sqrt(v.dot(v))

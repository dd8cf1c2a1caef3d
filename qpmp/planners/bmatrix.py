r"""Step rule 1, the report's update (Eq. 3.3–3.5).

.. math:: \Delta\theta = \beta\, B(\Theta)\, \Delta\gamma,\qquad
          B = J_s^\top (J_s J_s^\top)^{-1} J_2 \quad(n = 7),\qquad B = J_s^{-1} J_2 \quad(n = 6),

with :math:`J_2 = [[I, 2\hat p J_1], [0, 2 J_1]]` and the spatial-frame :math:`J_1` of
docs/conventions.md. No damping by default (this is the reproduction); ``damping = λ`` gives the
damped least-squares variant :math:`J_s^\top (J_s J_s^\top + \lambda I)^{-1} J_2`, the minimiser of
:math:`\lVert J_s\Delta\theta - \beta J_2\Delta\gamma\rVert^2 + \lambda\lVert\Delta\theta\rVert^2`:
λ is the weight of :math:`\lVert\Delta\theta\rVert^2`, added to the normal equations, as in the QP
rule and in ``mink.solve_ik`` (qpmp before 0.2 squared it here; see :data:`DAMPING_CONVENTION`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from qpmp import dualquat as dq
from qpmp._options import check_kinds, option
from qpmp._typing import Array
from qpmp.errors import OptionError
from qpmp.planners.loop import Status, StepFailed, StepRequest
from qpmp.robot import Robot

DAMPING_CONVENTION = 2
"""How ``damping`` is recorded: 2 = λ added to the normal equations (both rules). Trajectories of
convention 1 (no ``damping_convention`` in their options) squared the B-matrix rule's λ; loading
one converts it (:meth:`qpmp.Trajectory.load`)."""


class SingularityError(StepFailed):
    """The spatial Jacobian is (near) singular where the B-matrix update needs its inverse.

    Raised by ``qpmp.plan`` when the start is singular; mid-plan it ends the plan INFEASIBLE.
    """

    def __init__(self, q: Array, condition: float, threshold: float) -> None:
        self.q = q
        self.condition = condition
        super().__init__(
            Status.INFEASIBLE,
            f"J_s is singular at q = {np.round(q, 6).tolist()} (condition number {condition:.3g} > "
            f"{threshold:.3g}). The report's remedy (Section 3.2): start from a small offset, "
            "e.g. 3 degrees on every joint.",
        )


@dataclass(frozen=True)
class BMatrixOptions:
    """Options of the B-matrix step rule."""

    singular_cond: float = option(1e6, "condition number of J_s beyond which a step is refused")
    damping: float = option(0.0, "λ: weight of |Δθ|² (added to the normal equations); 0 is the report's")

    def __post_init__(self) -> None:
        check_kinds(self)
        if not (np.isfinite(self.singular_cond) and self.singular_cond > 1.0):
            raise OptionError("singular_cond", self.singular_cond, "must be a number > 1")
        if not (np.isfinite(self.damping) and self.damping >= 0.0):
            raise OptionError("damping", self.damping, "must be >= 0")

    def record(self) -> dict[str, Any]:
        """The options as JSON-able values."""
        return asdict(self)


def b_matrix(J_s: Array, J_2: Array, damping: float = 0.0) -> Array:
    r"""The report's :math:`B` (n×7).

    :math:`J_s^{-1} J_2` when :math:`J_s` is square and undamped, else
    :math:`J_s^\top (J_s J_s^\top + \lambda I)^{-1} J_2`.
    """
    if J_s.shape[0] == J_s.shape[1] and damping == 0.0:
        return np.asarray(np.linalg.solve(J_s, J_2), dtype=float)
    gram = J_s @ J_s.T + damping * np.eye(J_s.shape[0])
    return J_s.T @ np.linalg.solve(gram, J_2)


class BMatrixStep:
    """Δθ = β · B(Θ) · Δγ."""

    def __init__(self, robot: Robot, options: BMatrixOptions | None = None) -> None:
        self.robot = robot
        self.options = options or BMatrixOptions()

    def check(self, q: Array) -> Array:
        """J_s at ``q``, or a :class:`SingularityError` if undamped steps would need a singular inverse."""
        J_s = self.robot.spatial_jacobian(q)
        if self.options.damping == 0.0:
            condition = float(np.linalg.cond(J_s))
            if not condition < self.options.singular_cond:
                raise SingularityError(q, condition, self.options.singular_cond)
        return J_s

    def step(self, request: StepRequest) -> Array:
        J_s = self.check(request.q)
        B = b_matrix(J_s, dq.jacobian_j2(request.gamma), self.options.damping)
        return request.beta * (B @ request.delta_gamma)

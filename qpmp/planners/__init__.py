"""Algorithm M and its step rules."""

from qpmp.planners.bmatrix import BMatrixOptions, BMatrixStep, SingularityError, b_matrix
from qpmp.planners.loop import (
    LoopOptions,
    LoopResult,
    Schedule,
    Status,
    StepFailed,
    StepRequest,
    StepRule,
    run,
)

__all__ = [
    "BMatrixOptions",
    "BMatrixStep",
    "LoopOptions",
    "LoopResult",
    "Schedule",
    "SingularityError",
    "Status",
    "StepFailed",
    "StepRequest",
    "StepRule",
    "b_matrix",
    "run",
]

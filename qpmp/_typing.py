"""Type aliases shared by every module."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
"""A float64 array: joints, poses, Jacobians, rows."""

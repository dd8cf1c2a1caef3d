"""The same task and options give the same trajectory, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import qpmp


@pytest.mark.parametrize("name", ["report_baxter", "report_elbow_direct"])
@pytest.mark.parametrize("method", ["bmatrix", "qp"])
def test_identical_trajectories(name: str, method: str) -> None:
    first = qpmp.plan(qpmp.Task.load(name), method=method)
    second = qpmp.plan(qpmp.Task.load(name), method=method)
    assert first.status is second.status and first.message == second.message
    for field in ("q", "poses", "t", "segment", "d", "phi", "tau", "beta"):
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field))
    assert first.options == second.options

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
    assert first.escapes == second.escapes


def test_a_plan_with_an_escape_does_not_depend_on_what_ran_before() -> None:
    """OMPL's generator is re-seeded for every escape: another plan with escapes in between (which
    draws from it) leaves the next plan unchanged."""
    task = qpmp.Task.load("report_elbow_direct")
    first = qpmp.plan(task, method="qp")
    assert first.escapes
    qpmp.plan(task, method="qp", escape_seed=11)
    again = qpmp.plan(task, method="qp")
    np.testing.assert_array_equal(first.q, again.q)
    assert first.escapes == again.escapes

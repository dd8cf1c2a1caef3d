"""Smooth via-point passes: the step carried across a via point's switch (qpmp.planners.via)."""

from __future__ import annotations

import numpy as np
import pytest

import qpmp


def _via_jumps(task: qpmp.Task, traj: qpmp.Trajectory) -> list[float]:
    report = qpmp.evaluate(traj, task)
    assert task.product is not None
    ends = traj.segment_ends()
    vias = {ends[k] for k in range(len(ends) - 1) if k not in (task.product.pick, task.product.place)}
    jumps = [j.ratio_to_median for j in report.switch_jumps if j.row in vias]
    assert len(jumps) == len(vias) > 0
    return jumps


@pytest.mark.parametrize("name", ["report_elbow", "report_baxter", "report_baxter_executable"])
@pytest.mark.parametrize("method", ["qp", "bmatrix"])
def test_via_points_are_passed_without_a_step_jump(name: str, method: str) -> None:
    """The report's micro-flaw (plain switch: 2-5x the median step) falls within 1.5x, and every
    waypoint is still reached within the Table 3.1 tolerances."""
    task = qpmp.Task.load(name)
    plain = qpmp.plan(task, method=method, via_steps=0)
    smooth = qpmp.plan(task, method=method)
    assert max(_via_jumps(task, plain)) > 1.5  # the flaw the metric measures
    assert max(_via_jumps(task, smooth)) <= 1.5
    assert smooth.status is qpmp.Status.SUCCESS
    report = qpmp.evaluate(smooth, task)
    assert all(w.reached for w in report.waypoints)


def test_the_joint_step_turns_gradually_through_a_via_point() -> None:
    """No step turns by more than 30 degrees from the last around a via point (the retiming would
    stop the robot there), where the plain switch turns by far more."""
    task = qpmp.Task.load("report_baxter")
    for via_steps, bound in ((10, 30.0), (0, None)):
        traj = qpmp.plan(task, method="qp", via_steps=via_steps)
        assert task.product is not None
        ends = traj.segment_ends()
        steps = np.diff(traj.q, axis=0)
        unit = steps / np.linalg.norm(steps, axis=1)[:, None]
        turn = np.degrees(np.arccos(np.clip(np.vecdot(unit[1:], unit[:-1]), -1.0, 1.0)))
        for k in range(len(ends) - 1):
            if k in (task.product.pick, task.product.place):
                continue
            around = turn[ends[k] - 3 : ends[k] + 15].max()
            if bound is None:
                assert around > 30.0
            else:
                assert around < bound


def test_a_growth_cap_too_large_to_compute_caps_nothing() -> None:
    """via_growth = 1e308: its powers overflow (an OverflowError before); it caps nothing, as a cap of
    1e30 a step does not on this plan, so the plans are the same."""
    task = qpmp.Task.load("report_elbow")
    huge = qpmp.plan(task, method="bmatrix", via_growth=1e308)
    np.testing.assert_array_equal(huge.q, qpmp.plan(task, method="bmatrix", via_growth=1e30).q)


def test_via_options_are_checked() -> None:
    task = qpmp.Task.load("report_elbow")
    with pytest.raises(qpmp.OptionError, match="via_steps"):
        qpmp.plan(task, via_steps=-1)
    with pytest.raises(qpmp.OptionError, match="via_growth"):
        qpmp.plan(task, via_growth=1.0)

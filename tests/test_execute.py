"""Physics execution (qpmp.execute): the report tasks placed by torque control in MuJoCo (the
elbow's, and Baxter's made physically consistent, onto its 45° line)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import qpmp
from qpmp.execute import execute


@pytest.fixture(scope="module")
def elbow() -> tuple[qpmp.Task, qpmp.Trajectory]:
    task = qpmp.Task.load("report_elbow")
    return task, qpmp.retime(qpmp.plan(task, method="qp"), task)


@pytest.mark.parametrize(("name", "incline"), [("report_elbow", 0.0), ("report_baxter_executable", 45.0)])
def test_the_report_tasks_place_the_product(name: str, incline: float) -> None:
    task = qpmp.Task.load(name)
    timed = qpmp.retime(qpmp.plan(task, method="qp"), task)
    run = execute(timed, task)
    assert run.picked and run.placed, run.message
    assert run.tracking_error_max <= 0.005
    assert run.torque_ratio_max <= 1.0 and run.clipped_steps == 0
    assert not run.contacts, run.contacts  # neither arm nor product touched the workbench
    assert run.product_position_error <= 0.01 and run.product_angle_error <= np.radians(3.0)
    assert run.product_drift <= 1e-3 and run.on_place_line
    assert np.degrees(run.line_incline) == pytest.approx(incline, abs=1e-4)
    # the executed path is physics, not a replay: it differs from the reference, a little
    assert 0.0 < np.abs(run.q - run.q_ref).max() < 0.05


def test_the_gripper_closes_only_on_a_product_within_tolerance(
    elbow: tuple[qpmp.Task, qpmp.Trajectory],
) -> None:
    """The product lies 3 cm from where the plan picks it: not gripped, not placed, and said so."""
    task, timed = elbow
    assert task.product is not None
    moved = [W.copy() for W in task.waypoints]
    moved[task.product.pick][:3, 3] += [0.03, 0.0, 0.0]
    shifted = qpmp.Task(task.robot, task.start, moved, task.obstacles, name="shifted", product=task.product)
    run = execute(timed, shifted)
    assert not run.picked and not run.placed
    assert "not picked" in run.message and run.pick_error[0] > 0.02


def test_bad_input_is_refused_naming_the_field(elbow: tuple[qpmp.Task, qpmp.Trajectory]) -> None:
    task, timed = elbow
    baxter = qpmp.Task.load("report_baxter")
    with pytest.raises(qpmp.OptionError, match="traj"):
        execute(timed, baxter)
    bare = qpmp.Task(task.robot, task.start, task.waypoints, task.obstacles, name="bare")
    with pytest.raises(qpmp.OptionError, match=r"task\.product"):
        execute(timed, bare)
    backwards = dataclasses.replace(timed, t=timed.t[::-1].copy())
    with pytest.raises(qpmp.OptionError, match=r"traj\.t"):
        execute(backwards, task)
    with pytest.raises(qpmp.OptionError, match="retime"):
        execute(qpmp.plan(task, method="qp"), task)
    for gain in (
        0.0,
        -5.0,
        float("nan"),
        float("inf"),
        1e308,
        2e3,
        "60",
        True,
    ):  # NaN, 1e308 ran an unstable simulation
        with pytest.raises(qpmp.OptionError, match="gain"):
            execute(timed, task, gain=gain)  # type: ignore[arg-type]


def test_a_plan_beyond_the_joint_limits_is_run_and_reported_as_it_happens() -> None:
    """The report's B-matrix plan of Baxter leaves the joint ranges: the physics holds them, the
    arm falls behind, the torques clip, and the execution says all of it."""
    task = qpmp.Task.load("report_baxter")
    planned = qpmp.plan(task, method="bmatrix")
    assert qpmp.evaluate(planned, task).joint_limit_violations > 0
    run = execute(qpmp.retime(planned, task), task)
    assert not run.placed
    assert run.reference_beyond_limits and "leaves the joint ranges" in run.message
    assert run.clipped_steps > 0 and "clipped" in run.message
    robot = task.robot
    # MuJoCo's joint limits are soft: pushed at full torque they yield a few hundredths of a radian
    # (measured: 0.052 rad on left_e1)
    assert np.all(run.q >= robot.lower - 0.06) and np.all(run.q <= robot.upper + 0.06)

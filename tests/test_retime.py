"""Retiming (qpmp.retime): the limits hold on the saved samples, the path is the planned one."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

import qpmp
from qpmp.retime import finite_difference_rates

TASKS = ["report_elbow", "report_baxter", "report_elbow_direct", "report_baxter_executable"]


@pytest.fixture(scope="module", params=[(t, m) for t in TASKS for m in ("qp", "bmatrix")], ids=str)
def retimed(request: pytest.FixtureRequest) -> tuple[qpmp.Task, qpmp.Trajectory, qpmp.Trajectory]:
    name, method = request.param
    task = qpmp.Task.load(name)
    traj = qpmp.plan(task, method=method)
    return task, traj, qpmp.retime(traj, task)


def test_saved_samples_keep_every_velocity_and_acceleration_limit(
    retimed: tuple[qpmp.Task, qpmp.Trajectory, qpmp.Trajectory], tmp_path: Path
) -> None:
    """Recomputed by finite differences from the times and joints of the saved file."""
    task, _, timed = retimed
    loaded = qpmp.Trajectory.load(timed.save(tmp_path / "timed.npz"))
    assert np.all(np.diff(loaded.t) > 0.0)
    v, a = finite_difference_rates(loaded.t, loaded.q)
    robot = task.robot
    assert robot.acceleration_limit is not None
    assert np.all(np.abs(v) <= robot.velocity_limit * (1.0 + 1e-9))
    assert np.all(np.abs(a) <= robot.acceleration_limit * (1.0 + 1e-9))
    # the limits are used, not just respected: somewhere a joint is at its acceleration limit
    assert np.max(np.abs(a) / robot.acceleration_limit) > 0.99


def test_stored_rates_agree_with_the_samples(
    retimed: tuple[qpmp.Task, qpmp.Trajectory, qpmp.Trajectory],
) -> None:
    """qd at the rows against the finite-difference velocity between them (midpoint average)."""
    task, _, timed = retimed
    assert timed.qd is not None and timed.qdd is not None
    v, _ = finite_difference_rates(timed.t, timed.q)
    mid = 0.5 * (timed.qd[1:] + timed.qd[:-1])
    moving = np.any(timed.qd[1:] != 0.0, axis=1) | np.any(timed.qd[:-1] != 0.0, axis=1)
    error = np.max(np.abs(mid - v)[moving] / task.robot.velocity_limit, axis=1)  # not rest-to-rest steps
    assert np.percentile(error, 99) < 0.02 and error.max() < 0.1


def test_the_path_is_the_planned_one(retimed: tuple[qpmp.Task, qpmp.Trajectory, qpmp.Trajectory]) -> None:
    """Every retimed configuration is a planned one, in order; between samples the motion
    (interpolated from positions and velocities) stays on the planned polyline."""
    _, traj, timed = retimed
    k = 0
    for q in timed.q:
        while not np.array_equal(traj.q[k], q):
            k += 1  # raises IndexError if q is not a later planned configuration
    spline = CubicHermiteSpline(timed.t, timed.q, timed.qd)
    dense = spline(np.linspace(timed.t[0], timed.t[-1], 20 * len(timed.t)))
    a, b = traj.q[:-1], traj.q[1:]
    ab = b - a
    length2 = np.maximum(np.vecdot(ab, ab), 1e-300)
    worst = 0.0
    for q in dense[::7]:
        s = np.clip(np.vecdot(q - a, ab) / length2, 0.0, 1.0)
        worst = max(worst, float(np.min(np.linalg.norm(a + s[:, None] * ab - q, axis=1))))
    assert worst < 2.5e-3  # rad: a few mm at the tool; planned steps are up to ~0.08 rad


def test_retimed_plans_are_shorter_at_rest_at_pick_and_place_and_pass_via_points(
    retimed: tuple[qpmp.Task, qpmp.Trajectory, qpmp.Trajectory],
) -> None:
    task, traj, timed = retimed
    assert timed.duration < traj.duration
    assert timed.qd is not None
    ends = timed.segment_ends()
    product = task.product
    assert product is not None
    stops = {0, len(timed.q) - 1, ends[product.pick], ends[product.place]}
    for row in stops:
        assert np.all(timed.qd[row] == 0.0)
    vias = [ends[k] for k in range(len(ends) - 1) if k not in (product.pick, product.place)]
    for row in vias:
        assert np.abs(timed.qd[row]).max() > 1e-3  # passed without stopping
    report, planned = qpmp.evaluate(timed, task), qpmp.evaluate(traj, task)
    assert report.velocity_violations == 0
    assert report.clearance == pytest.approx(planned.clearance)  # the same geometry
    assert report.joint_limit_worst == pytest.approx(planned.joint_limit_worst)


def test_retimed_files_round_trip(
    retimed: tuple[qpmp.Task, qpmp.Trajectory, qpmp.Trajectory], tmp_path: Path
) -> None:
    _, _, timed = retimed
    loaded = qpmp.Trajectory.load(timed.save(tmp_path / "t.npz"))
    for name in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(timed, name))
    assert timed.qd is not None and timed.qdd is not None
    assert loaded.retimed and loaded.options["retimed"] == timed.options["retimed"]
    with timed.to_csv(tmp_path / "t.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(timed.q)
    joint = "q0"  # to_csv names joints q0, q1, ... by default
    assert float(rows[5][f"{joint}_qd"]) == timed.qd[5, 0]
    assert float(rows[5][f"{joint}_qdd"]) == timed.qdd[5, 0]
    assert float(rows[5]["t"]) == timed.t[5]
    data = timed.to_dict()
    assert len(data["qd"]) == len(timed.q) and len(data["qdd"][0]) == timed.q.shape[1]


def test_lower_limits_give_a_longer_motion() -> None:
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, method="qp")
    limit = task.robot.acceleration_limit
    assert limit is not None
    fast = qpmp.retime(traj, task)
    slow = qpmp.retime(traj, task, acceleration_limit=limit / 4)
    assert slow.duration > fast.duration
    _, a = finite_difference_rates(slow.t, slow.q)
    assert np.all(np.abs(a) <= limit / 4 * (1.0 + 1e-9))


def test_bad_input_is_refused_naming_the_field() -> None:
    elbow = qpmp.Task.load("report_elbow")
    baxter = qpmp.Task.load("report_baxter")
    traj = qpmp.plan(elbow, method="bmatrix", max_steps=20)
    with pytest.raises(qpmp.OptionError, match="traj"):
        qpmp.retime(traj, baxter)
    with pytest.raises(qpmp.OptionError, match="acceleration_limit"):
        qpmp.retime(traj, elbow, acceleration_limit=-1.0)
    with pytest.raises(qpmp.OptionError, match="velocity_limit"):
        qpmp.retime(traj, elbow, velocity_limit=[1.0, 2.0])
    with pytest.raises(qpmp.OptionError, match="velocity_limit"):  # (was numpy's ValueError)
        qpmp.retime(traj, elbow, velocity_limit="fast")
    with pytest.raises(qpmp.OptionError, match="task"):
        qpmp.retime(traj, "report_elbow")  # type: ignore[arg-type]


def test_a_path_that_does_not_move_rests_where_it_starts() -> None:
    """A plan of no step (the start already at the only waypoint) and a path of repeats retime to
    their one configuration at rest, with no time passing; the result saves, loads and is valid."""
    elbow = qpmp.Task.load("report_elbow")
    there = qpmp.Task(elbow.robot, elbow.start, [elbow.robot.fk(elbow.start)], elbow.obstacles, name="there")
    planned = qpmp.plan(there, method="qp")
    assert planned.status is qpmp.Status.SUCCESS and len(planned.q) == 1
    repeats = qpmp.Trajectory.from_joint_path(elbow.robot, np.repeat(elbow.start[None], 5, axis=0))
    for traj, task in ((planned, there), (repeats, elbow)):
        rested = qpmp.retime(traj, task)
        np.testing.assert_array_equal(rested.q, elbow.start[None])
        np.testing.assert_array_equal(rested.t, [0.0])
        np.testing.assert_array_equal(rested.qd, np.zeros((1, 6)))
        np.testing.assert_array_equal(rested.qdd, np.zeros((1, 6)))
        assert rested.duration == 0.0 and rested.options["retimed"]["stops"] == [0]
    assert qpmp.evaluate(qpmp.retime(planned, there), there).valid


def test_retiming_is_deterministic() -> None:
    task = qpmp.Task.load("report_elbow_direct")  # a plan with an escape
    traj = qpmp.plan(task, method="qp")
    assert traj.escapes
    a, b = qpmp.retime(traj, task), qpmp.retime(traj, task)
    for name in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_one_number_limits_every_joint() -> None:
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, method="qp")
    one, each = qpmp.retime(traj, task, velocity_limit=1.0), qpmp.retime(traj, task, velocity_limit=[1.0] * 6)
    np.testing.assert_array_equal(one.t, each.t)


def test_a_failed_time_law_is_an_error_and_prints_nothing() -> None:
    """An acceleration limit of 1e-9 rad/s² defeats toppra's solver: a RetimeError, and toppra's
    own warnings (17 lines of numerical retries) go to its logger, not to the terminal (qpmp used to
    add a stderr handler to it). Run in a fresh interpreter, as a user's script is."""
    script = (
        "import qpmp\n"
        "task = qpmp.Task.load('report_elbow')\n"
        "traj = qpmp.plan(task, method='qp')\n"
        "try:\n"
        "    qpmp.retime(traj, task, acceleration_limit=1e-9)\n"
        "except qpmp.RetimeError as exc:\n"
        "    print('RetimeError', exc)\n"
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("RetimeError toppra found no time law"), run.stdout
    assert run.stderr == ""


def test_a_model_without_limits_for_the_motion_says_how_to_give_them(tmp_path: Path) -> None:
    """A model without acceleration limits can be retimed with limits passed in, and says so; one
    without torque limits cannot be executed, and the error names the MJCF that adds them."""
    text = (Path(qpmp.robot.robots_dir()) / "elbow6.xml").read_text()
    xml = tmp_path / "elbow6.xml"  # (a copy: the plan is the shipped arm's)
    xml.write_text(re.sub(r'<numeric name="(acceleration|effort)_limit"[^>]*/>', "", text))
    base = qpmp.Task.load("report_elbow")
    task = qpmp.Task(xml, base.start, base.waypoints, base.obstacles, "mine", product=base.product)
    traj = qpmp.plan(task, method="qp")
    with pytest.raises(
        qpmp.OptionError, match=r'pass acceleration_limit=, or add .*name="acceleration_limit"'
    ):
        qpmp.retime(traj, task)
    shipped = qpmp.Robot.load("elbow6").acceleration_limit
    timed = qpmp.retime(traj, task, acceleration_limit=shipped)
    np.testing.assert_array_equal(timed.q, qpmp.retime(traj, base).q)  # as with the model's own limits
    with pytest.raises(qpmp.ModelError, match=r'<numeric name="effort_limit"'):
        qpmp.execute(timed, task)


def test_joints_that_move_in_step_do_not_defeat_toppra(tmp_path: Path) -> None:
    """Arm 8 of a seeded random-arm run (experiments/random_arms.py) carries a product; on one stretch
    of its QP plan three joints move in step, so their acceleration rows are parallel but for
    rounding, and toppra's 2-D LP found a stage infeasible that standing still satisfies ("Instance
    is not controllable"). With those rows left out for the tighter ones, the plan retimes, and the
    saved samples (differenced here) keep every limit."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    from random_arms import arm_task, random_arm

    robot, rng = random_arm(9008, "arm8", tmp_path)
    task = arm_task(robot, rng, product=True)
    traj = qpmp.plan(task, method="qp")
    assert traj.status is qpmp.Status.SUCCESS
    steps = np.diff(traj.q, axis=0)
    apart = np.abs(steps[:, 0] - steps[:, 1]) + np.abs(steps[:, 1] - steps[:, 2])
    in_step = apart < 1e-9 * np.abs(steps[:, 0])
    assert in_step.mean() > 0.5  # (the QP shares their motion equally: their axes coincide)
    timed = qpmp.retime(traj, task)
    h = np.diff(timed.t)
    v = np.diff(timed.q, axis=0) / h[:, None]
    a = np.diff(v, axis=0) / (0.5 * (h[1:] + h[:-1]))[:, None]
    assert robot.velocity_limit is not None and robot.acceleration_limit is not None
    assert np.all(np.abs(v) <= robot.velocity_limit * (1 + 1e-9))
    assert np.all(np.abs(a) <= robot.acceleration_limit * (1 + 1e-9))
    assert timed.duration < traj.duration

"""Trajectory files: npz round trip, CSV and JSON export."""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import qpmp


@pytest.fixture(scope="module")
def traj() -> qpmp.Trajectory:
    return qpmp.plan(qpmp.Task.load("report_baxter"))


def test_npz_round_trip(traj: qpmp.Trajectory, tmp_path: Path) -> None:
    again = qpmp.Trajectory.load(traj.save(tmp_path / "t.npz"))
    for name in ("q", "poses", "t", "segment", "d", "phi", "tau", "beta"):
        np.testing.assert_array_equal(getattr(again, name), getattr(traj, name))
    assert again.status is traj.status and again.message == traj.message
    assert (again.method, again.robot, again.task, again.steps) == (
        traj.method,
        traj.robot,
        traj.task,
        traj.steps,
    )
    assert again.compute_time == traj.compute_time
    assert again.options["tol_d"] == 0.01 and again.options["schedule"]["near_tau"] == 0.05


def test_numpy_option_values_are_saved_as_plain_values(tmp_path: Path) -> None:
    """Options given as numpy scalars come back as the numbers and switches they were, not reprs."""
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, method="qp", max_steps=np.int64(40), fast_path=np.True_, d_safe=np.float64(0.03))
    options = qpmp.Trajectory.load(traj.save(tmp_path / "t.npz")).options
    assert options["max_steps"] == 40 and type(options["max_steps"]) is int
    assert options["fast_path"] is True and options["d_safe"] == 0.03


def test_csv_export(traj: qpmp.Trajectory, tmp_path: Path) -> None:
    path = traj.to_csv(tmp_path / "t.csv", joint_names=list(qpmp.Robot.load("baxter_left").joint_names))
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["t", "segment", "left_s0"] and rows[0][-3:] == ["d", "phi", "escape"]
    assert len(rows) == traj.steps + 2
    last = rows[-1]
    np.testing.assert_array_equal(np.array(last[2:9], dtype=float), traj.q[-1])
    np.testing.assert_array_equal(np.array(last[9:12], dtype=float), traj.poses[-1, :3, 3])


def test_json_export(traj: qpmp.Trajectory, tmp_path: Path) -> None:
    data = json.loads(traj.to_json(tmp_path / "t.json").read_text())
    assert data["status"] == "success" and data["steps"] == traj.steps
    np.testing.assert_array_equal(np.array(data["q"]), traj.q)
    assert data["tau"][-1] is None  # NaN becomes null


def test_missing_or_foreign_file(tmp_path: Path) -> None:
    with pytest.raises(qpmp.TaskFileError, match="no such trajectory"):
        qpmp.Trajectory.load(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    np.savez(junk, a=np.zeros(3))
    with pytest.raises(qpmp.TaskFileError, match="not a qpmp trajectory"):
        qpmp.Trajectory.load(junk)


def _edited(traj: qpmp.Trajectory, folder: Path, meta: dict | None = None, **arrays: np.ndarray) -> Path:
    """``traj`` saved, then rewritten with ``meta`` changes (None values delete) and ``arrays``."""
    path = traj.save(folder / "t.npz")
    with np.load(path) as data:
        stored = {k: data[k] for k in data.files}
    info = json.loads(str(stored.pop("meta")))
    for key, value in (meta or {}).items():
        if value is None:
            info.pop(key)
        else:
            info[key] = value
    np.savez(path, meta=np.array(json.dumps(info)), **{**stored, **arrays})
    return path


@pytest.mark.parametrize(
    ("meta", "arrays", "words"),
    [
        ({"status": "done"}, None, "'status' is 'done', not one of"),
        ({"message": None}, None, "has no 'message'"),
        ({"compute_time": "fast"}, None, "'compute_time' is 'fast', not a number"),
        ({"options": [1]}, None, "'options' is [1], not a mapping"),
        ({"escapes": [[3]]}, None, "'escapes' is [[3]], not a list of [first, last] rows"),
        ({}, lambda traj: {"t": np.array("soon")}, "t is not an array of numbers"),
        ({}, lambda traj: {"segment": traj.segment + 0.5}, "segment: expected"),
    ],
)
def test_a_damaged_file_names_what_is_damaged(
    traj: qpmp.Trajectory,
    tmp_path: Path,
    meta: dict,
    arrays: Callable[[qpmp.Trajectory], dict[str, np.ndarray]] | None,
    words: str,
) -> None:
    """A hand-edited or damaged file is a TaskFileError naming the field (each was a KeyError,
    ValueError or TypeError from inside load, or from evaluate later)."""
    changed = arrays(traj) if arrays is not None else {}
    with pytest.raises(qpmp.TaskFileError, match=re.escape(words)):
        qpmp.Trajectory.load(_edited(traj, tmp_path, meta, **changed))


def test_from_joint_path_validates(elbow: qpmp.Robot) -> None:
    with pytest.raises(qpmp.JointError, match="joint path"):
        qpmp.Trajectory.from_joint_path(elbow, np.zeros((3, 5)))
    with pytest.raises(qpmp.JointError, match="finite"):
        qpmp.Trajectory.from_joint_path(elbow, np.full((3, 6), np.nan))


def test_timing_breakdown_recorded_and_saved(tmp_path: Path) -> None:
    task = qpmp.Task.load("report_baxter_direct")
    traj = qpmp.plan(task, method="qp")
    assert 0.0 < traj.ik_time <= traj.setup_time <= traj.compute_time  # Baxter: IK posture targets
    assert traj.escape_time + traj.setup_time <= traj.compute_time
    back = qpmp.Trajectory.load(traj.save(tmp_path / "t.npz"))
    assert (back.setup_time, back.ik_time) == (traj.setup_time, traj.ik_time)
    bm = qpmp.plan(task, method="bmatrix")
    assert bm.ik_time == 0.0 and bm.setup_time < 0.01


@pytest.mark.parametrize(
    ("arguments", "field"),
    [({"robot": "elbow6"}, "robot"), ({"task": 3}, "task"), ({"method": None}, "method")],
)
def test_a_joint_path_needs_a_robot_and_names(arguments: dict, field: str) -> None:
    """A robot's name where a Robot is expected raised AttributeError."""
    given = {"robot": qpmp.Robot.load("elbow6"), "q": np.zeros((3, 6)), **arguments}
    with pytest.raises(qpmp.OptionError) as info:
        qpmp.Trajectory.from_joint_path(**given)
    assert info.value.field == field


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf"), 1e308, "0.01", True])
def test_a_joint_path_needs_a_positive_time_step(dt: object) -> None:
    """dt = 0 or NaN gave a trajectory whose times were all 0 or NaN, silently (1e308: inf from the
    third row)."""
    robot = qpmp.Robot.load("elbow6")
    with pytest.raises(qpmp.OptionError, match="dt"):
        qpmp.Trajectory.from_joint_path(robot, np.zeros((3, 6)), dt=dt)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("segment", "words"),
    [
        ([0, 1], "3 whole"),
        ([0, 0.5, 1], "3 whole"),
        (["a", "b", "c"], "3 whole"),
        ([0, 2, 1], "never decrease"),
        ([-1, 0, 0], "0 or more"),
    ],
)
def test_a_joint_path_needs_whole_increasing_segments(segment: list[object], words: str) -> None:
    robot = qpmp.Robot.load("elbow6")
    with pytest.raises(qpmp.JointError, match=words):
        qpmp.Trajectory.from_joint_path(robot, np.zeros((3, 6)), segment=segment)  # type: ignore[arg-type]


def test_a_joint_path_of_text_is_a_joint_error() -> None:
    robot = qpmp.Robot.load("elbow6")
    with pytest.raises(qpmp.JointError, match="joint path of numbers"):
        qpmp.Trajectory.from_joint_path(robot, "abc")

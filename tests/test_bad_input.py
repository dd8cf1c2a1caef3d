"""The bad-input battery: every way a user can hand us wrong data gets a typed error naming the
field and the value, at once (a 2 s guard catches hangs), never a traceback from deep inside."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import qpmp
from qpmp import dualquat as dq
from qpmp.collision import CollisionChecker
from qpmp.random_tasks import random_task, random_tasks
from qpmp.scene_families import family_task, family_tasks
from qpmp.self_collision import SelfCollisionChecker

START6 = np.radians([3.0] * 6)


def pose(p: tuple[float, float, float] = (0.5, 0.9, 0.6), R: Any = None) -> np.ndarray:
    return dq.pose(np.eye(3) if R is None else R, p)


def task(**kw: Any) -> qpmp.Task:
    args: dict[str, Any] = {"robot": "elbow6", "start": START6, "waypoints": [pose()]}
    args.update(kw)
    return qpmp.Task(**args)


def with_entry(i: int, j: int, value: float) -> np.ndarray:
    T = pose()
    T[i, j] = value
    return T


def two_segments() -> qpmp.Trajectory:
    """A joint path of two segments (for a task of one waypoint: a mismatch)."""
    robot = qpmp.Robot.load("elbow6")
    return qpmp.Trajectory.from_joint_path(robot, np.repeat(START6[None], 3, axis=0), segment=[0, 1, 1])


def with_nan(traj: qpmp.Trajectory) -> qpmp.Trajectory:
    traj.q[1, 2] = np.nan
    return traj


GOOD_TOML = """
robot = "elbow6"
start_deg = [3, 3, 3, 3, 3, 3]
workbench = [0.0, 0.5, 0.0]
[[waypoints]]
position = [0.7, 0.5, 0.2]
rotation = "start"
"""

CASES: dict[str, tuple[Callable[[Path], object], type[Exception], str]] = {
    "non-orthonormal rotation": (
        lambda _: task(waypoints=[pose(R=np.diag([1.0, 1.0, 1.01]))]),
        qpmp.PoseError,
        "orthonormal",
    ),
    "reflection": (
        lambda _: task(waypoints=[pose(R=np.diag([1.0, -1.0, 1.0]))]),
        qpmp.PoseError,
        "reflection",
    ),
    "NaN in a waypoint": (lambda _: task(waypoints=[with_entry(1, 3, np.nan)]), qpmp.PoseError, "finite"),
    "inf in a waypoint": (lambda _: task(waypoints=[with_entry(0, 0, np.inf)]), qpmp.PoseError, "finite"),
    "NaN in the start": (
        lambda _: task(start=[0.05, np.nan, 0.05, 0.05, 0.05, 0.05]),
        qpmp.JointError,
        "finite",
    ),
    "inf in a box": (lambda _: qpmp.Box((0, 0, np.inf), (1, 1, 1)), qpmp.ObstacleError, "finite"),
    "waypoint of wrong shape": (lambda _: task(waypoints=[np.eye(3)]), qpmp.PoseError, "4x4"),
    "bottom row": (lambda _: task(waypoints=[with_entry(3, 0, 0.5)]), qpmp.PoseError, "bottom row"),
    "start of wrong length": (lambda _: task(start=np.zeros(7)), qpmp.JointError, "expected 6"),
    "fk of wrong length": (lambda _: qpmp.Robot.load("elbow6").fk([0.1, 0.2]), qpmp.JointError, "expected 6"),
    "tool frame of text": (
        lambda _: qpmp.Robot.load("baxter_left").tool_frame("home"),
        qpmp.JointError,
        "numeric",
    ),
    "point Jacobian of an unknown body": (
        lambda _: qpmp.Robot.load("elbow6").point_jacobian(START6, "gripper", [0.0, 0.0, 0.0]),
        qpmp.InputError,
        "not a body of elbow6",
    ),
    "point Jacobian of a body id past the last": (
        lambda _: qpmp.Robot.load("elbow6").point_jacobian(START6, 99, [0.0, 0.0, 0.0]),
        qpmp.InputError,
        r"an id in \[0, ",
    ),
    "point Jacobian of a 2-D point": (
        lambda _: qpmp.Robot.load("elbow6").point_jacobian(START6, 1, [0.0, 0.0]),
        qpmp.InputError,
        r"point \[x, y, z\]",
    ),
    "point Jacobians of 2-D points": (
        lambda _: qpmp.Robot.load("elbow6").point_jacobians(START6, 1, np.zeros((4, 2))),
        qpmp.InputError,
        r"points \(k, 3\)",
    ),
    "limits check of text": (
        lambda _: qpmp.Robot.load("elbow6").within_limits("home"),
        qpmp.JointError,
        "numeric",
    ),
    "limits check with a text tolerance": (
        lambda _: qpmp.Robot.load("elbow6").within_limits(START6, tol="1e-3"),  # type: ignore[arg-type]
        qpmp.OptionError,
        "tol",
    ),
    "start outside the limits": (
        lambda _: task(start=[4.0, 0, 0, 0, 0, 0]),
        qpmp.JointError,
        "outside the limits",
    ),
    "unknown robot": (lambda _: qpmp.Robot.load("kuka_lbr"), qpmp.RobotNotFoundError, "kuka_lbr"),
    "unknown method": (lambda _: qpmp.plan(task(), method="rrt"), qpmp.OptionError, "method"),
    "no waypoints": (lambda _: task(waypoints=[]), qpmp.PoseError, "at least one"),
    "duplicate consecutive waypoints": (
        lambda _: task(waypoints=[pose(), pose()]),
        qpmp.PoseError,
        "same pose",
    ),
    "waypoint inside an obstacle": (
        lambda _: qpmp.plan(
            task(obstacles=[qpmp.Box((0.5, 0.9, 0.6), (0.2, 0.2, 0.2), name="crate")]), method="qp"
        ),
        qpmp.PoseError,
        "inside obstacle crate",
    ),
    "start in collision": (
        lambda _: qpmp.plan(
            task(obstacles=[qpmp.Box((0.0, 0.0, 0.4), (0.3, 0.3, 0.3), name="pillar")]), method="qp"
        ),
        qpmp.JointError,
        "base_column penetrates pillar",
    ),
    "zero box size": (lambda _: qpmp.Box((0, 0, 0), (0.1, 0.0, 0.1)), qpmp.ObstacleError, "size"),
    "negative box size": (lambda _: qpmp.Box((0, 0, 0), (-0.1, 0.1, 0.1)), qpmp.ObstacleError, "size"),
    "tau zero": (lambda _: qpmp.plan(task(), tau=0.0), qpmp.OptionError, "tau"),
    "tau above one": (lambda _: qpmp.plan(task(), tau=1.5), qpmp.OptionError, "tau"),
    "beta zero": (lambda _: qpmp.plan(task(), beta=0.0), qpmp.OptionError, "beta"),
    "beta above one": (lambda _: qpmp.plan(task(), beta=1.2), qpmp.OptionError, "beta"),
    "NaN tau": (lambda _: qpmp.plan(task(), tau=float("nan")), qpmp.OptionError, "tau"),
    "negative step budget": (lambda _: qpmp.plan(task(), max_steps=-5), qpmp.OptionError, "max_steps"),
    "negative dt": (lambda _: qpmp.plan(task(), dt=-0.01), qpmp.OptionError, "dt"),
    "unknown option": (lambda _: qpmp.plan(task(), colour="red"), qpmp.OptionError, "colour"),
    "text for a number (loop)": (
        lambda _: qpmp.plan(task(), tau="abc"),
        qpmp.OptionError,
        r"^tau: must be a number \(got 'abc'\)$",
    ),
    "text for a number (QP)": (
        lambda _: qpmp.plan(task(), method="qp", d_safe="0.02"),
        qpmp.OptionError,
        "d_safe: must be a number",
    ),
    "a list for a number (B-matrix)": (
        lambda _: qpmp.plan(task(), damping=[0.1]),
        qpmp.OptionError,
        "damping: must be a number",
    ),
    "text for a switch": (
        lambda _: qpmp.plan(task(), method="qp", fast_path="no"),
        qpmp.OptionError,
        "fast_path: must be true or false",
    ),
    "a number for a name": (
        lambda _: qpmp.plan(task(), method="qp", escape_planner=3),
        qpmp.OptionError,
        "escape_planner: must be a string",
    ),
    "evaluate with the arguments swapped": (
        lambda _: qpmp.evaluate(task(), qpmp.plan(task(), max_steps=5)),  # type: ignore[arg-type]
        qpmp.OptionError,
        "traj: expected a qpmp.Trajectory",
    ),
    "evaluate a plan of more segments than the task's waypoints": (
        lambda _: qpmp.evaluate(two_segments(), task()),
        qpmp.OptionError,
        "2 segments; task 'task' has 1 waypoints",
    ),
    "retime a plan of more segments than the task's waypoints": (
        lambda _: qpmp.retime(two_segments(), task()),
        qpmp.OptionError,
        "2 segments",
    ),
    "evaluate a trajectory with a NaN joint": (
        lambda _: qpmp.evaluate(with_nan(two_segments()), task(waypoints=[pose(), pose((0.5, 0.8, 0.6))])),
        qpmp.JointError,
        r"traj\.q\[1\]: joint values must be finite",
    ),
    "a trajectory file with a NaN joint": (
        lambda d: qpmp.Trajectory.load(with_nan(two_segments()).save(d / "nan.npz")),
        qpmp.TaskFileError,
        "a damaged trajectory file: q is not finite in row 1",
    ),
    "malformed TOML": (
        lambda d: qpmp.Task.load(_write(d, "robot = [\n")),
        qpmp.TaskFileError,
        "not valid TOML",
    ),
    "TOML without waypoints": (
        lambda d: qpmp.Task.load(_write(d, GOOD_TOML.split("[[waypoints]]")[0])),
        qpmp.TaskFileError,
        "waypoints",
    ),
    "TOML without a position": (
        lambda d: qpmp.Task.load(_write(d, GOOD_TOML.replace("position = [0.7, 0.5, 0.2]\n", ""))),
        qpmp.TaskFileError,
        r"waypoints\[0\].position",
    ),
    "TOML with a typo'd key": (
        lambda d: qpmp.Task.load(_write(d, GOOD_TOML.replace("workbench", "workbnech"))),
        qpmp.TaskFileError,
        "workbnech",
    ),
    "TOML with a short position": (
        lambda d: qpmp.Task.load(_write(d, GOOD_TOML.replace("[0.7, 0.5, 0.2]", "[0.7, 0.5]"))),
        qpmp.TaskFileError,
        "expected 3 numbers",
    ),
    "missing task file": (
        lambda d: qpmp.Task.load(d / "absent.toml"),
        qpmp.TaskFileError,
        "no such task file",
    ),
    "missing trajectory file": (
        lambda d: qpmp.Trajectory.load(d / "absent.npz"),
        qpmp.TaskFileError,
        "no such trajectory",
    ),
    "MJCF that is not a robot": (
        lambda d: qpmp.Robot.load(_write(d, "<mujoco/>", "x.xml")),
        qpmp.ModelError,
        "no joints",
    ),
    "obstacles None": (lambda _: task(obstacles=None), qpmp.ObstacleError, "sequence of qpmp.Box"),
    "an obstacle that is not a box": (
        lambda _: task(obstacles=[np.zeros(3)]),
        qpmp.ObstacleError,
        r"obstacles\[0\]: expected a qpmp.Box",
    ),
    "task name not text": (
        lambda _: qpmp.Task("elbow6", START6, [pose()], name=5),  # type: ignore[arg-type]
        qpmp.TaskFileError,
        "name",
    ),
    "robot by number": (
        lambda _: qpmp.Robot.load(5),  # type: ignore[arg-type]
        qpmp.RobotNotFoundError,
        "path to an MJCF",
    ),
    "scene of text": (
        lambda _: qpmp.scene_model(qpmp.Robot.load("elbow6"), "boxes"),  # type: ignore[arg-type]
        qpmp.ObstacleError,
        "sequence of qpmp.Box",
    ),
    "checker of a robot name": (
        lambda _: qpmp.CollisionChecker("elbow6", []),  # type: ignore[arg-type]
        qpmp.OptionError,
        "qpmp.Robot",
    ),
    "waypoints that are one number": (
        lambda _: task(waypoints=0.5),
        qpmp.PoseError,
        "waypoints: expected a sequence of 4x4 poses",
    ),
    "waypoint names that are not text": (
        lambda _: task(waypoints=[pose(), pose((0.4, 0.9, 0.6))], waypoint_names=3),
        qpmp.TaskFileError,
        "waypoint_names: expected a list of names",
    ),
    "the same waypoint name twice": (
        lambda _: task(waypoints=[pose(), pose((0.4, 0.9, 0.6))], waypoint_names=["a", "a"]),
        qpmp.TaskFileError,
        "names must be distinct",
    ),
    "an obstacle name that is not text": (
        lambda _: qpmp.Box((0, 0, 0), (1, 1, 1), name=np.zeros((2, 2))),  # type: ignore[arg-type]
        qpmp.ObstacleError,
        "obstacle.name: expected a string",
    ),
    "a trajectory saved to a number": (
        lambda _: two_segments().save(3),  # type: ignore[arg-type]
        qpmp.OptionError,
        "path: expected a file path",
    ),
    "a task file named by None": (
        lambda _: qpmp.Task.load(None),  # type: ignore[arg-type]
        qpmp.OptionError,
        "path: expected a file path",
    ),
    "CSV joint names of the wrong count": (
        lambda d: two_segments().to_csv(d / "t.csv", joint_names=["a", "b"]),
        qpmp.OptionError,
        "joint_names: expected 6 names",
    ),
    "task name to plan": (
        lambda _: qpmp.plan("report_elbow"),  # type: ignore[arg-type]
        qpmp.OptionError,
        r"qpmp.Task.load\('report_elbow'\)",
    ),
    "task path to evaluate": (
        lambda tmp: qpmp.evaluate(two_segments(), tmp / "task.toml"),  # type: ignore[arg-type]
        qpmp.OptionError,
        r"qpmp.Task.load\(.*task.toml'\) reads a task file",
    ),
    "unknown site": (
        lambda _: qpmp.Robot.load("elbow6").site_pose(START6, "gripper"),
        qpmp.InputError,
        r"not a site of elbow6: one of \['tool'\]",
    ),
    "site id out of range": (
        lambda _: qpmp.Robot.load("elbow6").site_pose(START6, 3),
        qpmp.InputError,
        "site",
    ),
    "rigid_with_tool of no body": (
        lambda _: qpmp.Robot.load("elbow6").rigid_with_tool(99),
        qpmp.InputError,
        "not a body of elbow6",
    ),
    "box contains a 2-vector": (
        lambda _: qpmp.Box((0, 0, 0), (1, 1, 1)).contains([0.1, 0.2]),
        qpmp.InputError,
        "point: expected three numbers",
    ),
    "box contains with a NaN margin": (
        lambda _: qpmp.Box((0, 0, 0), (1, 1, 1)).contains([0.1, 0.2, 0.3], margin=np.nan),
        qpmp.OptionError,
        "margin",
    ),
    "position tolerance of no waypoint": (
        lambda _: task().position_tolerance(1, 0.002),
        qpmp.OptionError,
        r"k: expected a waypoint index in \[0, 1\)",
    ),
    "NaN threshold for the obstacle broad phase": (
        lambda _: CollisionChecker(
            qpmp.Robot.load("elbow6"), [qpmp.Box((2, 0, 0), (1, 1, 1))]
        ).smallest_distance(START6, np.nan),
        qpmp.OptionError,
        "below",
    ),
    "text threshold for the own-body broad phase": (
        lambda _: SelfCollisionChecker(qpmp.Robot.load("elbow6")).near_pairs(START6, "0.1"),  # type: ignore[arg-type]
        qpmp.OptionError,
        "below",
    ),
    "random task for a robot name": (
        lambda _: random_task("elbow6", np.random.default_rng(0)),  # type: ignore[arg-type]
        qpmp.OptionError,
        "robot: expected a qpmp.Robot",
    ),
    "random task with a seed for a generator": (
        lambda _: random_task(qpmp.Robot.load("elbow6"), 0),  # type: ignore[arg-type]
        qpmp.OptionError,
        "rng: expected a numpy.random.Generator",
    ),
    "random task box counts reversed": (
        lambda _: random_task(qpmp.Robot.load("elbow6"), np.random.default_rng(0), boxes=(3, 1)),
        qpmp.OptionError,
        "boxes: expected",
    ),
    "random task with no waypoints": (
        lambda _: random_task(qpmp.Robot.load("elbow6"), np.random.default_rng(0), waypoints=(0, 0)),
        qpmp.OptionError,
        "waypoints: expected",
    ),
    "random task NaN clearance": (
        lambda _: random_task(qpmp.Robot.load("elbow6"), np.random.default_rng(0), clearance=np.nan),
        qpmp.OptionError,
        "clearance: must be a finite number",
    ),
    "random tasks of a lone name": (
        lambda _: random_tasks("elbow6", 2),  # type: ignore[arg-type]
        qpmp.OptionError,
        "robot_names",
    ),
    "random tasks negative seed": (
        lambda _: random_tasks(("elbow6",), 2, seed=-1),
        qpmp.OptionError,
        "seed: must be a whole number",
    ),
    "family tasks unknown family": (
        lambda _: family_tasks(("elbow6",), ("forest",), 2),
        qpmp.OptionError,
        "family: choose one of",
    ),
    "family tasks share as text": (
        lambda _: family_tasks(("elbow6",), ("shelf",), 2, infeasible_share="0.5"),  # type: ignore[arg-type]
        qpmp.OptionError,
        "infeasible_share",
    ),
    "family task infeasible as text": (
        lambda _: family_task(
            qpmp.Robot.load("elbow6"),
            "shelf",
            np.random.default_rng(0),
            "x",
            infeasible="yes",  # type: ignore[arg-type]
        ),
        qpmp.OptionError,
        "infeasible: expected true or false",
    ),
    "singular start (B-matrix)": (
        lambda _: qpmp.plan(task(start=np.zeros(6))),
        qpmp.SingularityError,
        "3 degrees",
    ),
}


def _write(folder: Path, text: str, name: str = "task.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_refused_with_a_typed_error(case: str, tmp_path: Path) -> None:
    make, error, message = CASES[case]
    t0 = time.perf_counter()
    with pytest.raises(error, match=message) as info:
        make(tmp_path)
    assert time.perf_counter() - t0 < 2.0  # refused at once, no hang
    assert isinstance(info.value, qpmp.QpmpError)
    if isinstance(info.value, qpmp.InputError):
        assert isinstance(info.value, ValueError)
        assert info.value.field in str(info.value) and "got" in str(info.value)


@pytest.mark.parametrize("robot", ["elbow6", "baxter_left"])
@pytest.mark.parametrize("method", ["bmatrix", "qp"])
def test_an_unreachable_waypoint_ends_without_success_inside_the_budget(robot: str, method: str) -> None:
    start = np.radians([3.0] * 6) if robot == "elbow6" else np.radians([5.0] * 7)
    traj = qpmp.plan(qpmp.Task(robot, start, [pose((2.5, 0.0, 0.8))]), method=method, max_steps=300)
    assert traj.status is not qpmp.Status.SUCCESS
    assert traj.steps <= 300


def test_the_cli_reports_bad_input_without_a_traceback(tmp_path: Path) -> None:
    bad = _write(tmp_path, GOOD_TOML.replace('rotation = "start"', 'rotation = "Rq(4)"'))
    result = subprocess.run([sys.executable, "-m", "qpmp", "plan", str(bad)], capture_output=True, text=True)
    assert result.returncode == 2
    assert "waypoints[0].rotation" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("word", "message"),
    [
        ("d_safe=nan", "d_safe: must be >= 0 (got nan)"),
        ("tau=abc", "tau: must be a number (got 'abc')"),
        ("self_collision=yes", "self_collision: must be true or false (got 'yes')"),
        ("tau=0.01 tau=0.02", "tau: given twice (first as tau=0.01) (got '0.02')"),  # the last won
    ],
)
def test_the_cli_names_a_bad_option_value(word: str, message: str) -> None:
    """``nan`` and ``inf`` are read as numbers, other words as text, and the option's check names
    them; an option given twice is refused rather than the last one taken."""
    result = subprocess.run(
        [sys.executable, "-m", "qpmp", "plan", "report_elbow", "--method", "qp", *word.split()],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert result.stderr.strip() == f"qpmp: error: {message}"


ODD_VALUES: tuple[Any, ...] = (
    None,
    "x",
    -1,
    0,
    1e-12,
    1e308,
    np.nan,
    np.inf,
    [],
    True,
    0.5,
    2,
    10**12,
    "none",
)


@pytest.mark.parametrize("method", ["bmatrix", "qp"])
def test_odd_option_values_give_a_typed_error_or_a_finite_plan(method: str) -> None:
    """Every option of the method, one at a time, set to odd values (0, negative, tiny, huge, NaN,
    inf, text, a list, a bool, None): each is refused with an InputError naming that option (or,
    for the B-matrix rule, a SingularityError: every start is singular to singular_cond = 2), or
    planned, within the budget, with finite joints and an evaluation. This found NaN steps taken
    silently, overflows (stall_time, via_growth), a hang (escape_resolution) and a MemoryError (dt)."""
    task = qpmp.Task.load("report_elbow")
    names = sorted(qpmp.methods.get(method).option_names() - {"schedule", "constraints"})
    planned = 0
    for name in names:
        for value in ODD_VALUES:
            t0 = time.perf_counter()
            try:
                traj = qpmp.plan(task, method, **{name: value})
            except qpmp.SingularityError:
                assert (method, name) == ("bmatrix", "singular_cond")
                continue
            except qpmp.InputError as exc:
                assert name in str(exc) and isinstance(exc, ValueError)  # (or the option it must exceed)
                continue
            assert time.perf_counter() - t0 < 60.0, (name, value)
            assert isinstance(traj.status, qpmp.Status) and np.isfinite(traj.q).all(), (name, value)
            qpmp.evaluate(traj, task)
            planned += 1
    assert planned >= 20  # the accepted values were planned, not only refused


@pytest.mark.parametrize("robot_name", ["elbow6", "baxter_left"])
def test_a_start_in_collision_names_the_deepest_overlap(robot_name: str) -> None:
    """The QP's set-up measures the start only where the pre-filter allows an overlap; the pair and
    depth it reports are those of a full query (every pair exact), for the obstacles and the own body."""
    robot = qpmp.Robot.load(robot_name)
    rng = np.random.default_rng(5)
    box = qpmp.Box((0.35, 0.35, 0.45), (0.3, 0.3, 0.3), name="crate")
    own_checker, checker = SelfCollisionChecker(robot), CollisionChecker(robot, [box])
    found = {"obstacle": False, "own": False}
    for q in rng.uniform(robot.lower, robot.upper, size=(400, robot.n)):
        full_own, full = own_checker.distances(q), checker.distances(q)
        kind = "obstacle" if full.min_distance() < 0.0 else "own" if full_own.min_distance() < 0.0 else None
        if kind is None or found[kind]:
            continue
        found[kind] = True
        if kind == "obstacle":
            k = int(np.argmin(full.distance))
            expected = f"{checker.geoms[full.geom[k]].name} penetrates crate by {-full.distance[k]:.4f} m"
        else:
            k = int(np.argmin(full_own.distance))
            expected = f"pair {own_checker.pair_names[k]} overlaps by {-full_own.distance[k]:.4f} m"
        bad = qpmp.Task(robot=robot, start=q, waypoints=[robot.fk(robot.lower)], obstacles=[box])
        with pytest.raises(qpmp.JointError, match=re.escape(expected)):
            qpmp.plan(bad, method="qp")
        if all(found.values()):
            break
    assert all(found.values())

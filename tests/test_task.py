"""Tasks: the report's two tasks exactly, TOML round trip, validation with named fields."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import qpmp
from qpmp.collision import CollisionChecker
from qpmp.planners.analytic_ik import closed_form_ik

REPORT_TASKS = ["report_elbow", "report_baxter", "report_baxter_executable"]


def rz(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def ry(deg: float) -> np.ndarray:
    return Rotation.from_euler("y", deg, degrees=True).as_matrix()


@pytest.fixture(scope="module", params=REPORT_TASKS)
def report_task(request: pytest.FixtureRequest) -> qpmp.Task:
    return qpmp.Task.load(request.param)


def test_report_elbow_is_section_4_1() -> None:
    task = qpmp.Task.load("report_elbow")
    assert task.robot.name == "elbow6"
    np.testing.assert_allclose(task.start, np.radians([3.0] * 6), rtol=0, atol=1e-15)
    R_rand = task.robot.fk(task.start)[:3, :3]
    positions = [[0.7, 0.5, 0.2], [0.0, 1.0, 1.2], [-0.7, 0.5, 0.2]]
    for T, p in zip(task.waypoints, positions, strict=True):
        np.testing.assert_array_equal(T[:3, 3], p)
        np.testing.assert_array_equal(T[:3, :3], R_rand)
    assert task.obstacles == qpmp.workbench((0.0, 0.5, 0.0))


def test_report_baxter_is_section_4_2() -> None:
    task = qpmp.Task.load("report_baxter")
    assert task.robot.name == "baxter_left"
    np.testing.assert_allclose(task.start, np.radians([5.0] * 7), rtol=0, atol=1e-15)
    R_rand = task.robot.fk(task.start)[:3, :3]
    expected = [
        ([0.6, 0.7, 0.2], R_rand),
        ([0.0, 0.8, 0.8], rz(45)),
        ([-0.6, 0.7, 0.5], rz(45)),
        ([-0.6, 0.7, 0.2], ry(45) @ rz(45)),
    ]
    for T, (p, R) in zip(task.waypoints, expected, strict=True):
        np.testing.assert_array_equal(T[:3, 3], p)
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-15)
    assert task.obstacles == qpmp.workbench((0.0, 0.7, 0.0))


def test_the_executable_baxter_task_tilts_the_product_by_45_degrees() -> None:
    """The report's layout turned by -45° about z, grasped from above: level from pick to via2, the
    product's up axis turned by exactly 45° at the place (the report's own task: 81°)."""
    task = qpmp.Task.load("report_baxter_executable")
    top_down = Rotation.from_euler("x", -90, degrees=True)
    level = task.waypoints[0][:3, :3]
    np.testing.assert_allclose(level, top_down.as_matrix(), atol=1e-15)
    np.testing.assert_allclose(level[:, 1], [0.0, 0.0, -1.0], atol=1e-15)  # tool y, the approach, down
    for T in task.waypoints[1:3]:
        np.testing.assert_allclose(T[:3, :3], level, atol=1e-15)
    place = task.waypoints[3][:3, :3]
    up = level.T @ [0.0, 0.0, 1.0]
    assert np.degrees(np.arccos((place @ up)[2])) == pytest.approx(45.0, abs=1e-9)
    assert task.obstacles == qpmp.workbench((0.45, 0.45, -0.35))  # in front of the left arm
    pick, place_point = task.waypoints[0][:3, 3], task.waypoints[3][:3, 3]
    assert np.linalg.norm(pick - place_point) == pytest.approx(0.9, abs=1e-4)  # the report: 1.2 m
    assert task.tolerances == [0.002, None, None, 0.002]


def ik(robot: qpmp.Robot, target: np.ndarray, starts: np.ndarray) -> tuple[float, np.ndarray]:
    """Bounded least squares on position and rotation-vector error: best residual over starts."""

    def residual(q: np.ndarray) -> np.ndarray:
        T = robot.fk(q)
        rot = Rotation.from_matrix(target[:3, :3].T @ T[:3, :3]).as_rotvec()
        return np.concatenate([T[:3, 3] - target[:3, 3], rot])

    best = (np.inf, starts[0])
    for q0 in starts:
        sol = least_squares(residual, q0, bounds=(robot.lower, robot.upper), xtol=1e-14, ftol=1e-14)
        err = float(np.abs(residual(sol.x)).max())
        if err < best[0]:
            best = (err, sol.x)
        if err < 1e-9:
            break
    return best


def test_every_report_waypoint_is_reachable_within_limits(report_task: qpmp.Task) -> None:
    robot = report_task.robot
    rng = np.random.default_rng(0)
    starts = np.vstack([report_task.start, rng.uniform(robot.lower, robot.upper, size=(30, robot.n))])
    for name, T in zip(report_task.waypoint_names, report_task.waypoints, strict=True):
        err, q = ik(robot, T, starts)
        assert err < 1e-8, f"{report_task.name} {name}: residual {err:.2e}"
        assert robot.within_limits(q)


def test_report_starts_are_clear_of_the_workbench(report_task: qpmp.Task) -> None:
    robot = report_task.robot
    ours = CollisionChecker(robot, report_task.obstacles).distances(report_task.start)
    assert ours.min_distance() > 0.0
    model, ids = qpmp.scene_model(robot, report_task.obstacles)
    data = mujoco.MjData(model)
    data.qpos[:] = report_task.start
    mujoco.mj_kinematics(model, data)
    for geom in robot.collision_geoms:
        for oid in ids:
            gid = model.geom(geom.name).id
            assert mujoco.mj_geomDistance(model, data, gid, oid, 10.0, None) > 0.0


def test_save_load_round_trip(report_task: qpmp.Task, tmp_path: Path) -> None:
    path = report_task.save(tmp_path / "task.toml")
    again = qpmp.Task.load(path)
    assert again == report_task
    for a, b in zip(again.waypoints, report_task.waypoints, strict=True):
        np.testing.assert_array_equal(a, b)


def test_constructor_round_trip_with_a_robot_object(elbow: qpmp.Robot, tmp_path: Path) -> None:
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.5, 0.5]
    task = qpmp.Task(
        robot=elbow,
        start=np.full(6, 0.05),
        waypoints=[T],
        obstacles=[qpmp.Box(center=(0, 0.5, 0.15), size=(0.35, 0.35, 0.3))],
    )
    assert qpmp.Task.load(task.save(tmp_path / "t.toml")) == task


# ------------------------------------------------------------------------ validation


def good_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.5, 0.5]
    return T


def bad(transform: str) -> np.ndarray:
    T = good_pose()
    if transform == "scaled":
        T[:3, :3] *= 1.001
    elif transform == "reflection":
        T[:3, :3] = np.diag([1.0, 1.0, -1.0])
    elif transform == "bottom":
        T[3] = [0.0, 0.0, 0.1, 1.0]
    elif transform == "nan":
        T[0, 3] = np.nan
    elif transform == "inf":
        T[1, 1] = np.inf
    return T


@pytest.mark.parametrize(
    ("transform", "message"),
    [
        ("scaled", "orthonormal"),
        ("reflection", "reflection"),
        ("bottom", "bottom row"),
        ("nan", "finite"),
        ("inf", "finite"),
    ],
)
def test_bad_waypoint_is_a_pose_error_naming_it(transform: str, message: str) -> None:
    with pytest.raises(qpmp.PoseError, match=message) as info:
        qpmp.Task("elbow6", np.full(6, 0.05), [good_pose(), bad(transform)])
    assert info.value.field.startswith("waypoints[1]")
    assert isinstance(info.value, ValueError)


def test_wrong_shape_waypoint() -> None:
    with pytest.raises(qpmp.PoseError, match=r"waypoints\[0\].*4x4"):
        qpmp.Task("elbow6", np.full(6, 0.05), [np.eye(3)])


def test_single_matrix_instead_of_a_list() -> None:
    with pytest.raises(qpmp.PoseError, match="sequence of 4x4"):
        qpmp.Task("elbow6", np.full(6, 0.05), np.eye(4))  # type: ignore[arg-type]


def test_no_waypoints() -> None:
    with pytest.raises(qpmp.PoseError, match="at least one waypoint"):
        qpmp.Task("elbow6", np.full(6, 0.05), [])


def test_start_of_wrong_length() -> None:
    with pytest.raises(qpmp.JointError, match=r"start.*expected 6") as info:
        qpmp.Task("elbow6", np.zeros(7), [good_pose()])
    assert info.value.field == "start"


def test_start_outside_limits_names_the_joint() -> None:
    start = np.full(7, 0.1)
    start[3] = -0.5  # left_e1 lower limit is -0.05
    with pytest.raises(qpmp.JointError, match=r"start\[3\].*left_e1") as info:
        qpmp.Task("baxter_left", start, [good_pose()])
    assert info.value.value == -0.5


def test_non_finite_start() -> None:
    with pytest.raises(qpmp.JointError, match="finite"):
        qpmp.Task("elbow6", [0.0, 0.0, np.nan, 0.0, 0.0, 0.0], [good_pose()])


def test_unknown_robot() -> None:
    with pytest.raises(qpmp.RobotNotFoundError, match=r"robot.*puma560"):
        qpmp.Task("puma560", np.zeros(6), [good_pose()])


def test_non_positive_box_size() -> None:
    with pytest.raises(qpmp.ObstacleError, match="size"):
        qpmp.Task("elbow6", np.full(6, 0.05), [good_pose()], obstacles=[qpmp.Box((0, 0, 0), (1, 0, 1))])


def test_non_box_obstacle() -> None:
    with pytest.raises(qpmp.ObstacleError, match=r"obstacles\[0\]"):
        qpmp.Task("elbow6", np.full(6, 0.05), [good_pose()], obstacles=[(0, 0, 0)])  # type: ignore[list-item]


# ------------------------------------------------------------------------ task files

GOOD = """
robot = "elbow6"
start_deg = [3, 3, 3, 3, 3, 3]
[[waypoints]]
position = [0.7, 0.5, 0.2]
rotation = "start"
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "task.toml"
    path.write_text(text)
    return path


def test_minimal_file_loads(tmp_path: Path) -> None:
    task = qpmp.Task.load(write(tmp_path, GOOD))
    assert len(task.waypoints) == 1 and task.obstacles == []


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (GOOD.replace('robot = "elbow6"\n', ""), "robot"),
        (GOOD.replace("start_deg", "begin"), "begin"),
        (GOOD.replace("start_deg = [3, 3, 3, 3, 3, 3]", ""), "start"),
        (GOOD.replace('rotation = "start"', 'rotation = "Rq(4)"'), r"waypoints\[0\].rotation"),
        (GOOD.replace('rotation = "start"', ""), r"waypoints\[0\].rotation"),
        (
            GOOD.replace("position = [0.7, 0.5, 0.2]", 'position = "here"'),
            r"waypoints\[0\].position",
        ),
        (GOOD.replace("position = [0.7, 0.5, 0.2]\n", ""), r"waypoints\[0\].position"),
        (GOOD + "[[obstacles]]\ncenter = [0, 0, 0]\n", r"obstacles\[0\].size"),
        (GOOD + "[[obstacles]]\ncenter = [0, 0, 0]\nsize = [1, 1]\n", r"obstacles\[0\].size"),
        (GOOD.split("[[waypoints]]")[0], "waypoints"),
    ],
)
def test_incomplete_or_wrong_file_names_the_key(tmp_path: Path, text: str, field: str) -> None:
    with pytest.raises(qpmp.InputError, match=field):
        qpmp.Task.load(write(tmp_path, text))


def test_start_deg_errors_name_the_key_and_speak_degrees(tmp_path: Path) -> None:
    """A start written in degrees is reported in degrees: the limits are the model's, converted."""
    robot = qpmp.Robot.load("elbow6")
    upper = np.degrees(robot.upper[2])
    text = GOOD.replace("[3, 3, 3, 3, 3, 3]", f"[3, 3, {upper + 1.0}, 3, 3, 3]")
    with pytest.raises(qpmp.JointError, match=rf"start_deg\[2\].*\b{upper:.6g}\] degrees.*'j3'") as info:
        qpmp.Task.load(write(tmp_path, text))
    assert info.value.field == "start_deg[2]" and info.value.value == pytest.approx(upper + 1.0)
    with pytest.raises(qpmp.JointError, match=r"^start_deg: expected 6 .*\(got \[3\.0, 3\.0, 3\.0\]\)$"):
        qpmp.Task.load(write(tmp_path, GOOD.replace("[3, 3, 3, 3, 3, 3]", "[3, 3, 3]")))
    at_limit = GOOD.replace("[3, 3, 3, 3, 3, 3]", f"[3, 3, {upper}, 3, 3, 3]")
    assert qpmp.Task.load(write(tmp_path, at_limit)).start[2] == pytest.approx(robot.upper[2], abs=1e-12)


def test_error_values_read_as_plain_python() -> None:
    """numpy values in a message read as the lists and numbers a user typed, not numpy reprs."""
    error = qpmp.JointError("q", (np.float64(-1.0), np.array([1.5, 2.0]), Path("a/b.xml")), "bad")
    assert str(error) == "q: bad (got (-1.0, [1.5, 2.0], 'a/b.xml'))"
    assert error.value[0] == -1.0  # the value itself is kept as given


def test_waypoint_tolerances_load_save_and_are_checked(tmp_path: Path) -> None:
    task = qpmp.Task.load(
        write(tmp_path, GOOD.replace('rotation = "start"', 'rotation = "start"\ntolerance = 0.003'))
    )
    assert task.tolerances == [0.003] and task.position_tolerance(0, 0.01) == 0.003
    assert qpmp.Task.load(task.save(tmp_path / "again.toml")) == task
    plain = qpmp.Task.load(write(tmp_path, GOOD))
    assert plain.tolerances == [None] and plain.position_tolerance(0, 0.01) == 0.01 and plain != task
    for bad in ("0", "-0.001", "nan", '"tight"', "true"):
        text = GOOD.replace('rotation = "start"', f'rotation = "start"\ntolerance = {bad}')
        with pytest.raises(qpmp.TaskFileError, match=r"waypoints\[0\]\.tolerance"):
            qpmp.Task.load(write(tmp_path, text))


def test_a_plan_reaches_each_waypoint_within_its_own_tolerance(tmp_path: Path) -> None:
    """Measured from the plan's own joints by MuJoCo's forward kinematics, not the loop's distances."""
    task = qpmp.Task.load("report_baxter_executable")
    loose = qpmp.Task(
        task.robot, task.start, task.waypoints, task.obstacles, task.name, task.waypoint_names, task.product
    )
    for t, bound in ((task, [0.002, 0.01, 0.01, 0.002]), (loose, [0.01] * 4)):
        traj = qpmp.plan(t, method="qp")
        assert traj.status is qpmp.Status.SUCCESS, traj.message
        model = t.robot.model
        data = mujoco.MjData(model)
        errors = []
        for row, W in zip(traj.segment_ends(), t.waypoints, strict=True):
            data.qpos[:] = traj.q[row]
            mujoco.mj_kinematics(model, data)
            errors.append(float(np.linalg.norm(data.site("tool").xpos - W[:3, 3])))
        assert all(e < b for e, b in zip(errors, bound, strict=True)), errors
        assert qpmp.evaluate(traj, t).all_reached
    assert max(errors[0], errors[3]) > 0.002  # with the report's 1 cm the pick or place ends farther


def test_malformed_toml(tmp_path: Path) -> None:
    with pytest.raises(qpmp.TaskFileError, match="not valid TOML"):
        qpmp.Task.load(write(tmp_path, "robot = \n"))


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(qpmp.TaskFileError, match="no such task file") as info:
        qpmp.Task.load(tmp_path / "nope.toml")
    assert info.value.field == "path"


def test_rotation_forms_agree(tmp_path: Path) -> None:
    R = ry(45) @ rz(45)
    quat = Rotation.from_matrix(R).as_quat(scalar_first=True).tolist()
    forms = ['rotation = "Ry(45) Rz(45)"', f"rotation = {R.tolist()}", f"quat = {quat}"]
    rotations = []
    for form in forms:
        task = qpmp.Task.load(write(tmp_path, GOOD.replace('rotation = "start"', form)))
        rotations.append(task.waypoints[0][:3, :3])
    for R_loaded in rotations:
        np.testing.assert_allclose(R_loaded, R, atol=1e-15)


def test_robot_path_is_relative_to_the_task_file(tmp_path: Path) -> None:
    xml = Path(qpmp.robot.robots_dir()) / "elbow6.xml"
    (tmp_path / "arm.xml").write_text(xml.read_text())
    task = qpmp.Task.load(write(tmp_path, GOOD.replace('"elbow6"', '"arm.xml"')))
    assert task.robot.n == 6


def test_a_task_with_its_own_robot_file_saves_and_loads_back_from_anywhere(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A robot loaded by a path relative to the working folder is written relative to the task
    file, which is how the file is read. (It was written as given: a task saved into another
    folder, or loaded from another working folder, named a file that is not there.)"""
    (tmp_path / "robots").mkdir()
    arm = (Path(qpmp.robot.robots_dir()) / "elbow6.xml").read_text()
    (tmp_path / "robots" / "arm.xml").write_text(arm)
    monkeypatch.chdir(tmp_path)
    base = qpmp.Task.load("report_elbow")
    task = qpmp.Task(robot="robots/arm.xml", start=base.start, waypoints=base.waypoints, name="mine")
    (tmp_path / "tasks").mkdir()
    saved = task.save(Path("tasks") / "mine.toml")
    assert f'robot = "{Path("..") / "robots" / "arm.xml"}"' in saved.read_text()
    monkeypatch.chdir(tmp_path / "robots")  # anywhere else
    again = qpmp.Task.load(tmp_path / "tasks" / "mine.toml")
    assert again == task and again.robot.path == tmp_path / "robots" / "arm.xml"
    assert qpmp.Task.from_dict(task.to_dict()).robot.path == task.robot.path  # absolute without a base
    (tmp_path / "robots" / "elbow6.xml").write_text(arm)  # an unmodified copy: the same model
    copy = qpmp.Task(
        robot=tmp_path / "robots" / "elbow6.xml", start=base.start, waypoints=base.waypoints, name="mine"
    )
    shipped = qpmp.Task(robot="elbow6", start=base.start, waypoints=base.waypoints, name="mine")
    assert copy == shipped and not copy.robot.shipped


def test_a_robot_path_may_start_at_the_home_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "arms").mkdir()
    (tmp_path / "arms" / "arm.xml").write_text((Path(qpmp.robot.robots_dir()) / "elbow6.xml").read_text())
    (tmp_path / "tasks").mkdir()
    task = qpmp.Task.load(write(tmp_path / "tasks", GOOD.replace('"elbow6"', '"~/arms/arm.xml"')))
    assert task.robot.path == tmp_path / "arms" / "arm.xml"
    assert qpmp.Robot.load("~/arms/arm.xml").path == task.robot.path


def test_a_copy_of_a_shipped_robot_is_not_taken_for_it(tmp_path: Path) -> None:
    """A user's modified elbow6.xml is named "elbow6" (its file's stem) but is not the shipped
    model: a saved task refers to the file (it named the shipped robot, and loaded the wrong
    model back), and the escape does not take the shipped arm's closed-form IK as complete for it."""
    shipped = qpmp.Robot.load("elbow6")
    text = (Path(qpmp.robot.robots_dir()) / "elbow6.xml").read_text()
    copy_path = tmp_path / "elbow6.xml"
    copy_path.write_text(re.sub(r'(name="j1"[^>]*range=")[^"]*"', r'\1-1 1"', text, count=1))
    copy = qpmp.Robot.load(copy_path)
    assert copy.name == "elbow6" and shipped.shipped and not copy.shipped
    assert copy.lower[0] == -1.0 != shipped.lower[0]
    task = qpmp.Task(robot=copy, start=np.zeros(6), waypoints=[copy.fk(np.full(6, 0.1))])
    assert task.to_dict(base=tmp_path)["robot"] == "elbow6.xml"
    again = qpmp.Task.load(task.save(tmp_path / "task.toml"))
    assert again.robot.lower[0] == -1.0 and again == task
    assert again != qpmp.Task(robot="elbow6", start=np.zeros(6), waypoints=task.waypoints)
    assert closed_form_ik(copy) is None and closed_form_ik(shipped) is not None


def test_a_robot_without_a_file_cannot_be_saved_in_a_task(tmp_path: Path) -> None:
    robot = qpmp.Robot(qpmp.Robot.load("elbow6").model, name="in_memory")
    task = qpmp.Task(robot=robot, start=np.zeros(6), waypoints=[robot.fk(np.full(6, 0.1))])
    with pytest.raises(qpmp.TaskFileError, match="no MJCF file"):
        task.save(tmp_path / "task.toml")
    traj = qpmp.plan(task, method="qp")  # planning needs no file: the trajectory holds no task
    assert traj.status is qpmp.Status.SUCCESS and traj.task_data is None


def test_a_task_file_without_a_name_is_named_after_the_file(tmp_path: Path) -> None:
    """(Every such task was called "task": two of them in one qpmp compare overwrote each other's figures.)"""
    text = (
        'robot = "elbow6"\nstart_deg = [3, 3, 3, 3, 3, 3]\n'
        '[[waypoints]]\nposition = [0.5, 0.9, 0.6]\nrotation = "start"\n'
    )
    (tmp_path / "shelf_pick.toml").write_text(text)
    (tmp_path / "named.toml").write_text('name = "mine"\n' + text)
    assert qpmp.Task.load(tmp_path / "shelf_pick.toml").name == "shelf_pick"
    assert qpmp.Task.load(tmp_path / "named.toml").name == "mine"


def test_with_obstacles_keeps_everything_but_the_obstacles() -> None:
    task = qpmp.Task.load("report_baxter_executable")
    boxes = [qpmp.Box([0.6, 0.4, 0.2], [0.1, 0.1, 0.1], "crate")]
    moved = task.with_obstacles(boxes)
    assert moved.obstacles == boxes and moved.obstacle_names == ["crate"]
    assert moved.product == task.product and moved.tolerances == task.tolerances
    assert moved.waypoint_names == task.waypoint_names and moved.name == task.name
    assert moved.with_obstacles(task.obstacles) == task
    assert task.with_obstacles([], name="bare").name == "bare"

"""The evaluator catches collisions, limit and speed violations, and measures switch jumps."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

import qpmp
from qpmp.collision import CollisionChecker
from qpmp.evaluate import (
    DIST_MAX,
    OWN_DIST_MAX,
    _box_bounds,
    _sphere_bounds,
    carried_rows,
    measure,
    own_pairs,
)
from qpmp.scene import PRODUCT_GEOM, scene_model


def elbow_task(obstacles: list[qpmp.Box] | None = None) -> qpmp.Task:
    return qpmp.Task(
        "elbow6",
        np.radians([3.0] * 6),
        [qpmp.Task.load("report_elbow").waypoints[0]],
        obstacles=obstacles or [],
    )


def test_a_path_through_an_obstacle_has_negative_clearance(elbow: qpmp.Robot) -> None:
    """Swing j1 so the forearm sweeps through a box standing in its way."""
    path = np.tile(np.radians([3.0] * 6), (21, 1))
    path[:, 0] = np.linspace(-0.6, 0.6, 21)
    # a 10 cm cube where the forearm's middle passes at j1 = 0
    pos, _ = elbow.geom_poses(np.r_[0.0, path[0, 1:]])
    forearm = [g.name for g in elbow.collision_geoms].index("forearm")
    box = qpmp.Box(pos[forearm], (0.1, 0.1, 0.1), name="post")
    task = elbow_task([box])
    report = qpmp.evaluate(qpmp.Trajectory.from_joint_path(elbow, path), task)
    assert report.clearance < -0.02
    assert report.clearance_pair[1] == "post"
    assert report.clearance_per_link["forearm"] < -0.02
    assert report.penetrating_rows > 0
    assert 5 <= report.clearance_row <= 15
    # the ends of the swing are clear of the post: FCL agrees with MuJoCo's verdict there
    checker = CollisionChecker(elbow, [box])
    assert checker.distances(path[0]).min_distance() > 0.0
    assert checker.distances(path[10]).min_distance() < 0.0


def test_a_path_outside_the_joint_limits_is_a_violation(baxter: qpmp.Robot) -> None:
    path = np.tile(np.radians([5.0] * 7), (5, 1))
    path[2, 3] = -0.3  # left_e1 below its -0.05 limit by 0.25
    path[3, 1] = 1.2  # left_s1 above its 1.047 limit by 0.153
    task = qpmp.Task("baxter_left", path[0], [baxter.fk(path[0])])
    report = qpmp.evaluate(qpmp.Trajectory.from_joint_path(baxter, path, dt=0.1), task)
    assert report.joint_limit_violations == 2
    assert report.joint_limit_worst == pytest.approx(0.25)
    assert report.joint_limit_worst_joint == "left_e1"
    assert report.joint_limit_excess["left_s1"] == pytest.approx(0.153)


def test_implied_speeds_against_the_limits(elbow: qpmp.Robot) -> None:
    path = np.tile(np.radians([3.0] * 6), (4, 1))
    path[2:, 2] += 0.05  # one step of 0.05 rad on j3 at dt = 0.01: 5 rad/s against 2 rad/s
    report = qpmp.evaluate(qpmp.Trajectory.from_joint_path(elbow, path, dt=0.01), elbow_task())
    assert report.peak_speed["j3"] == pytest.approx(5.0)
    assert report.speed_ratio == pytest.approx(2.5)
    assert report.velocity_violations == 1
    slow = qpmp.evaluate(qpmp.Trajectory.from_joint_path(elbow, path, dt=0.1), elbow_task())
    assert slow.velocity_violations == 0 and slow.speed_ratio == pytest.approx(0.25)


def test_switch_jump_is_measured_at_the_segment_change(elbow: qpmp.Robot) -> None:
    steps = np.array([0.01, 0.01, 0.01, 0.002, 0.03, 0.01, 0.01])  # segment switch before the 0.03 step
    path = np.radians([3.0] * 6) + np.outer(np.r_[0.0, np.cumsum(steps)], np.eye(6)[1])
    segment = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    traj = qpmp.Trajectory.from_joint_path(elbow, path, segment=segment)
    T1 = elbow.fk(path[4])
    task = qpmp.Task("elbow6", path[0], [T1, elbow.fk(path[-1])])
    report = qpmp.evaluate(traj, task)
    (jump,) = report.switch_jumps
    assert jump.row == 4
    assert jump.step_before == pytest.approx(0.002) and jump.step_after == pytest.approx(0.03)
    assert report.median_step == pytest.approx(0.01)
    assert jump.ratio_to_median == pytest.approx(3.0)
    assert report.waypoints[0].position_error == pytest.approx(0.0, abs=1e-12)


def test_report_shows_the_baxter_limit_finding() -> None:
    """The report's method leaves Baxter's e1 range [-0.05, 2.618] far behind (about -1.8 rad)."""
    task = qpmp.Task.load("report_baxter")
    report = qpmp.evaluate(qpmp.plan(task), task)
    assert report.joint_limit_worst_joint == "left_e1"
    assert report.joint_limit_worst > 1.5
    assert report.as_dict()["joint_limit_violations"] == report.joint_limit_violations > 100


def every_pair(traj: qpmp.Trajectory, task: qpmp.Task) -> tuple[np.ndarray, np.ndarray]:
    """The brute-force reference: MuJoCo's ``mj_geomDistance`` of every robot geom (and the
    carried product) to every obstacle, (rows, geoms, obstacles), and of every own pair within its
    bounding spheres' reach of ``OWN_DIST_MAX``, (rows, pairs); the far values as ``measure``
    reports them."""
    model, obstacle_ids = scene_model(task.robot, task.obstacles, task.product)
    data = mujoco.MjData(model)
    names = [g.name for g in task.robot.collision_geoms] + ([PRODUCT_GEOM] if task.product else [])
    geoms = [model.geom(name).id for name in names]
    own_a, own_b, _ = own_pairs(model, geoms)
    carrying = carried_rows(traj, task)
    obstacles = np.full((len(traj.q), len(geoms), len(obstacle_ids)), DIST_MAX)
    own = np.full((len(traj.q), len(own_a)), OWN_DIST_MAX)
    for i, q in enumerate(traj.q):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for a, g in enumerate(geoms):
            if names[a] != PRODUCT_GEOM or carrying[i]:
                for b, o in enumerate(obstacle_ids):
                    obstacles[i, a, b] = mujoco.mj_geomDistance(model, data, g, o, DIST_MAX, None)
        for k, (ga, gb) in enumerate(zip(own_a, own_b, strict=True)):
            near = np.linalg.norm(data.geom_xpos[ga] - data.geom_xpos[gb]) - (
                model.geom_rbound[ga] + model.geom_rbound[gb]
            )
            product = PRODUCT_GEOM in (model.geom(ga).name, model.geom(gb).name)
            if near < OWN_DIST_MAX and (carrying[i] or not product):
                own[i, k] = mujoco.mj_geomDistance(model, data, ga, gb, OWN_DIST_MAX, None)
    return obstacles, own


@pytest.mark.parametrize("name, method", [("report_baxter", "bmatrix"), ("report_elbow_direct", "qp")])
def test_the_measurements_are_the_nearest_of_every_pair(name: str, method: str) -> None:
    """``measure`` queries only the pairs its lower bounds cannot rule out, and geoms welded to the
    world once: its nearest obstacle per geom and row, and nearest self and own-body pair per row,
    are bit for bit the minima (the first of equals) of the brute-force query of every pair,
    through penetration (the report's Baxter plan runs the arm through the workbench) and with the
    product held or not."""
    task = qpmp.Task.load(name)
    traj = qpmp.plan(task, method=method)
    m = measure(traj, task)
    obstacles, own = every_pair(traj, task)
    np.testing.assert_array_equal(m.clearance, obstacles.min(axis=2))
    np.testing.assert_array_equal(m.obstacle, obstacles.argmin(axis=2))
    for nearest, pair, kind in (
        (m.self_clearance, m.self_pair, ~m.own_static),
        (m.body_clearance, m.body_pair, m.own_static),
    ):
        members = np.flatnonzero(kind)
        np.testing.assert_array_equal(nearest, own[:, members].min(axis=1))
        np.testing.assert_array_equal(pair, members[own[:, members].argmin(axis=1)])
    assert m.clearance.min() < 0.0 if method == "bmatrix" else m.clearance.min() > 0.0
    assert m.carrying.any() and not m.carrying.all()


@pytest.mark.parametrize("robot_name", ["elbow6", "baxter_left"])
def test_the_lower_bounds_hold_through_penetration(robot_name: str) -> None:
    """The bounds ``measure`` skips pairs by are never above MuJoCo's distance: the bounding sphere
    against a box (tilted boxes, and boxes holding the sphere's centre deep inside) and against
    another sphere, at random configurations."""
    robot = qpmp.Robot.load(robot_name)
    rng = np.random.default_rng(8)
    reach = float(np.linalg.norm(robot.fk(np.zeros(robot.n))[:3, 3]))
    centres = rng.uniform(-reach, reach, (12, 3)) * [0.6, 0.6, 0.4] + [0.0, 0.0, 0.4]
    boxes = [qpmp.Box(c, rng.uniform(0.05, 1.0, 3), name=f"b{k}") for k, c in enumerate(centres)]
    model, obstacle_ids = scene_model(robot, boxes, None)
    tilted = obstacle_ids[:4]  # turned about a random axis (a MuJoCo box may have any orientation)
    for o in tilted:
        mujoco.mju_axisAngle2Quat(quat := np.zeros(4), rng.normal(size=3) / 2.0, 0.7)
        model.geom_quat[o] = quat
    data = mujoco.MjData(model)  # (after the turns: MuJoCo places world geoms when it makes the data)
    geoms = np.array([model.geom(g.name).id for g in robot.collision_geoms], dtype=np.intp)
    own_a, own_b, _ = own_pairs(model, geoms.tolist())
    a, b = np.array(own_a, dtype=np.intp), np.array(own_b, dtype=np.intp)
    boxes_ = np.array(obstacle_ids, dtype=np.intp)
    inside = 0
    assert not np.allclose(data.geom_xmat[tilted[0]], np.eye(3).ravel())
    for _ in range(60):
        data.qpos[: robot.n] = rng.uniform(robot.lower, robot.upper)
        mujoco.mj_kinematics(model, data)
        bound = _box_bounds(data, model.geom_rbound, geoms, boxes_, model.geom_size[boxes_])
        for i, g in enumerate(geoms.tolist()):
            for j, o in enumerate(obstacle_ids):
                d = mujoco.mj_geomDistance(model, data, g, o, DIST_MAX, None)
                assert min(bound[i, j], DIST_MAX) <= d + 1e-9  # (MuJoCo reports farther as DIST_MAX)
                inside += bound[i, j] < -model.geom_rbound[g] - 0.05
        spheres = _sphere_bounds(data, a, b, model.geom_rbound[a] + model.geom_rbound[b])
        for k, (ga, gb) in enumerate(zip(own_a, own_b, strict=True)):
            d = mujoco.mj_geomDistance(model, data, ga, gb, OWN_DIST_MAX, None)
            assert min(spheres[k], OWN_DIST_MAX) <= d + 1e-9
    assert inside > 0  # centres 5 cm and more inside a box occur


def test_the_box_bound_is_a_balls_distance_to_the_box() -> None:
    """For a ball the bound against a box is exact: MuJoCo's own ball–box distance, outside the
    box, inside it (the depth below the nearest face) and against turned boxes."""
    model = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody>
          <body><joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>
            <joint type="slide" axis="0 0 1"/><geom name="ball" type="sphere" size="0.04"/></body>
          <geom name="upright" type="box" size="0.2 0.1 0.3" pos="0.3 0 0"/>
          <geom name="turned" type="box" size="0.15 0.25 0.1" pos="-0.2 0.3 0.1" euler="0.3 0.5 0.7"/>
        </worldbody></mujoco>"""
    )
    data = mujoco.MjData(model)
    ball = np.array([model.geom("ball").id], dtype=np.intp)
    boxes = np.array([model.geom("upright").id, model.geom("turned").id], dtype=np.intp)
    rng = np.random.default_rng(2)
    inside = outside = 0
    for _ in range(400):
        data.qpos[:] = rng.uniform(-0.5, 0.6, 3)
        mujoco.mj_kinematics(model, data)
        bound = _box_bounds(data, model.geom_rbound, ball, boxes, model.geom_size[boxes])
        for j, o in enumerate(boxes.tolist()):
            d = mujoco.mj_geomDistance(model, data, int(ball[0]), o, DIST_MAX, None)
            assert bound[0, j] == pytest.approx(d, abs=1e-9)
            inside += d < -0.06
            outside += d > 0.0
    assert inside > 10 and outside > 100


def test_a_plan_of_another_model_of_the_robot_is_refused(tmp_path: Path) -> None:
    """A saved plan measured on a model of the same name whose kinematics differ (an edited file,
    another file of that name) would be measured wrongly, silently: evaluate, retime and execute
    refuse it, naming the tool-pose gap. An identical copy of the model is the same robot."""
    task = qpmp.Task.load("report_elbow")
    traj = qpmp.plan(task, method="qp")
    text = (Path(qpmp.robot.robots_dir()) / "elbow6.xml").read_text()
    (tmp_path / "same").mkdir()
    (tmp_path / "same" / "elbow6.xml").write_text(text)
    (tmp_path / "longer").mkdir()
    longer = text.replace('<body name="link3" pos="0 0.8 0">', '<body name="link3" pos="0 0.82 0">')
    assert longer != text
    (tmp_path / "longer" / "elbow6.xml").write_text(longer)

    def on(folder: str) -> qpmp.Task:
        robot = tmp_path / folder / "elbow6.xml"
        return qpmp.Task(
            robot,
            task.start,
            task.waypoints,
            task.obstacles,
            task.name,
            waypoint_names=task.waypoint_names,
            product=task.product,
        )

    assert qpmp.evaluate(traj, on("same")).as_dict() == qpmp.evaluate(traj, task).as_dict()
    for refuses in (qpmp.evaluate, qpmp.retime, qpmp.execute):
        with pytest.raises(
            qpmp.OptionError,
            match=r"another model of robot 'elbow6': at row 0 its tool pose is 20\.0 mm and 0\.00°",
        ):
            refuses(traj, on("longer"))


def test_the_product_counts_against_the_arm_only_while_it_is_held() -> None:
    """Rows where the product is not held (before the pick, after the place) have no product pairs,
    whichever geom of a pair the product is. (Its pairs with a moving link, where it is the second
    geom, were counted on every row: a plan on a random arm was reported invalid for a product that
    its tool had not picked up yet.) Checked against MuJoCo's distance of every pair."""
    task = qpmp.Task.load("report_elbow")
    robot, product = task.robot, qpmp.Product(0, 1, (0.3, 0.5, 0.3))  # large enough to reach the arm
    big = qpmp.Task(robot, task.start, task.waypoints[:2], [], "big", product=product)
    model, _ = scene_model(robot, [], product)
    data = mujoco.MjData(model)
    names = [g.name for g in robot.collision_geoms] + [PRODUCT_GEOM]
    own_a, own_b, static = own_pairs(model, [model.geom(n).id for n in names])
    held = [
        k
        for k, (a, b) in enumerate(zip(own_a, own_b, strict=True))
        if PRODUCT_GEOM in (model.geom(a).name, model.geom(b).name) and not static[k]
    ]
    rng = np.random.default_rng(4)
    overlapping = []
    for q in rng.uniform(robot.lower, robot.upper, (400, robot.n)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        if min(mujoco.mj_geomDistance(model, data, own_a[k], own_b[k], 1.0, None) for k in held) < -0.01:
            overlapping.append(q)
    assert len(overlapping) >= 2
    path = np.array(overlapping[:2])
    for segment, carried in ((0, False), (1, True)):
        traj = qpmp.Trajectory.from_joint_path(robot, path, segment=[segment, segment], task="big")
        m = measure(traj, big)
        assert bool(m.carrying.all()) is carried
        _, own = every_pair(traj, big)
        members = np.flatnonzero(~m.own_static)
        np.testing.assert_array_equal(m.self_clearance, own[:, members].min(axis=1))
        assert bool(m.self_clearance.max() < -0.01) is carried  # every row overlaps while held

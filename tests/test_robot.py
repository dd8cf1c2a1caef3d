"""Robot models and kinematics against independent references."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

import qpmp
from qpmp import dualquat as dq
from tests.conftest import DATA, fd_spatial_jacobian, shapes_task

ROOT = Path(__file__).resolve().parents[1]
L0, L1, L2, TOOL = 0.8, 0.8, 0.5, 0.2


def twist_matrix(omega: np.ndarray, point: np.ndarray) -> np.ndarray:
    """4x4 se(3) matrix of a revolute joint: axis omega through point (v = -omega x point)."""
    xi = np.zeros((4, 4))
    xi[:3, :3] = [[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]]
    xi[:3, 3] = -np.cross(omega, point)
    return xi


def elbow_poe(theta: np.ndarray) -> np.ndarray:
    """Murray-Li-Sastry product of exponentials for the elbow, from design.md's axes."""
    z, x, y = np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    wrist = np.array([0, L1 + L2, L0])
    joints = [
        (z, np.array([0, 0, L0])),
        (-x, np.array([0, 0, L0])),
        (-x, np.array([0, L1, L0])),
        (z, wrist),
        (-x, wrist),
        (y, wrist),
    ]
    g = np.eye(4)
    for (omega, point), th in zip(joints, theta, strict=True):
        g = g @ scipy.linalg.expm(twist_matrix(omega, point) * th)
    g0 = np.eye(4)
    g0[:3, 3] = [0, L1 + L2 + TOOL, L0]
    return g @ g0


def random_configs(robot: qpmp.Robot, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(robot.lower, robot.upper, size=(n, robot.n))


# ----------------------------------------------------------------------------- fk


def test_elbow_fk_matches_product_of_exponentials(elbow: qpmp.Robot) -> None:
    np.testing.assert_allclose(elbow.fk(np.zeros(6)), elbow_poe(np.zeros(6)), atol=1e-15)
    for q in random_configs(elbow, 50):
        np.testing.assert_allclose(elbow.fk(q), elbow_poe(q), atol=1e-12)


def test_elbow_tool_at_zero_is_design_pose(elbow: qpmp.Robot) -> None:
    T = elbow.fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [0, L1 + L2 + TOOL, L0], atol=1e-15)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-15)


def baxter_reference() -> dict:
    return json.loads((DATA / "baxter" / "left_arm.json").read_text())


def test_baxter_fk_matches_reference_poses(baxter: qpmp.Robot) -> None:
    configs = baxter_reference()["reference_configurations"]
    assert len(configs) == 20
    worst_p = worst_r = 0.0
    for c in configs:
        T = baxter.site_pose(c["q"], "left_hand")
        ref = np.array(c["T_torso_left_hand"])
        worst_p = max(worst_p, float(np.linalg.norm(T[:3, 3] - ref[:3, 3])))
        worst_r = max(worst_r, Rotation.from_matrix(T[:3, :3].T @ ref[:3, :3]).magnitude())
    assert worst_p < 1e-6
    assert worst_r < 1e-6


def test_baxter_tool_is_left_hand_turned_about_x(baxter: qpmp.Robot) -> None:
    for q in random_configs(baxter, 10):
        hand = baxter.site_pose(q, "left_hand")
        np.testing.assert_allclose(
            baxter.fk(q), hand @ dq.pose(dq.rotation("x", np.pi / 2), [0, 0, 0]), atol=1e-12
        )
        # the tool's y axis is the hand's approach (z) axis
        np.testing.assert_allclose(baxter.fk(q)[:3, 1], hand[:3, 2], atol=1e-12)


def test_baxter_limits_equal_the_urdf(baxter: qpmp.Robot) -> None:
    ref = baxter_reference()
    joints = {j["name"]: j for j in ref["joints"]}
    assert baxter.joint_names == tuple(ref["arm_joint_names"])
    for i, name in enumerate(baxter.joint_names):
        limit = joints[name]["limit"]
        assert baxter.lower[i] == limit["lower"]
        assert baxter.upper[i] == limit["upper"]
        assert baxter.velocity_limit[i] == limit["velocity"]


def test_baxter_collision_capsules_cover_the_urdf_cylinders(baxter: qpmp.Robot) -> None:
    prims = {p["link"]: p for p in baxter_reference()["collision_primitives"]}
    capsules = {g.link: g for g in baxter.collision_geoms if g.shape == "capsule"}
    assert set(prims) == set(capsules)
    for link, p in prims.items():
        assert capsules[link].size == (p["radius"], p["length"] / 2)
    static = {g.link for g in baxter.collision_geoms if g.static}
    assert static == {"torso", "pedestal"}


def test_baxter_mjcf_is_generated_from_the_urdf() -> None:
    result = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "build_baxter_left.py"), "--check"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_elbow_has_capsules_on_every_moving_link_and_the_column(elbow: qpmp.Robot) -> None:
    links = {g.link for g in elbow.collision_geoms if not g.static}
    assert links == {f"link{i}" for i in range(1, 7)}
    assert [g.name for g in elbow.collision_geoms if g.static] == ["base_column", "column_top"]
    assert all(g.shape == "capsule" for g in elbow.collision_geoms)


def test_elbow_upper_arm_cannot_point_down_through_its_column(elbow: qpmp.Robot) -> None:
    """Only the column's top (which the upper arm touches at its hinge) is an allowed collision:
    with the upper arm pointing down (θ2 = π/2 about -x) MuJoCo measures it inside the column
    below, and the own-body checker counts that pair (the two capsules are then coaxial, where FCL's
    EPA did not return); level, it is clear."""
    import mujoco

    from qpmp.self_collision import SelfCollisionChecker

    model, data = elbow.model, mujoco.MjData(elbow.model)
    arm, column = model.geom("upper_arm").id, model.geom("base_column").id
    checker = SelfCollisionChecker(elbow)
    pair = checker.pair_names.index("(upper_arm, base_column)")
    for q2, inside in ((np.pi / 2, True), (0.0, False)):
        q = np.array([0.0, q2, 0.0, 0.0, 0.0, 0.0])
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        distance = mujoco.mj_geomDistance(model, data, arm, column, 1.0, None)
        assert (distance < 0.0) == inside
        assert (checker.distances(q).distance[pair] < 0.0) == inside


def test_tool_frame_is_the_pose_with_its_quaternion_and_position(robot: qpmp.Robot) -> None:
    """The loop's tool frame: fk's pose, scipy's quaternion of it (w >= 0) and its position."""
    for q in random_configs(robot, 20, seed=4):
        pose, quat, position = robot.tool_frame(q)
        np.testing.assert_array_equal(pose, robot.fk(q))
        x, y, z, w = Rotation.from_matrix(pose[:3, :3]).as_quat()
        expected = np.array([w, x, y, z]) * (1.0 if w >= 0.0 else -1.0)
        np.testing.assert_allclose(quat, expected, rtol=0, atol=1e-14)
        assert quat[0] >= 0.0
        assert position == tuple(pose[:3, 3])
        assert all(type(v) is float for v in (*quat, *position))
    pose[0, 3] += 1.0  # a fresh pose each call, not a view of the model's
    np.testing.assert_array_equal(robot.tool_frame(q)[0], robot.fk(q))


# ----------------------------------------------------------------------- Jacobians


def test_spatial_jacobian_matches_finite_differences(robot: qpmp.Robot) -> None:
    for q in random_configs(robot, 20, seed=1):
        np.testing.assert_allclose(robot.spatial_jacobian(q), fd_spatial_jacobian(robot, q), atol=1e-6)


def gamma_of(robot: qpmp.Robot, q: np.ndarray, hemisphere: np.ndarray | None = None) -> np.ndarray:
    g = dq.gamma(dq.dq_from_matrix(robot.fk(q)))
    if hemisphere is not None and g[3:] @ hemisphere < 0:
        g[3:] *= -1
    return g


def report_j1(Q: np.ndarray) -> np.ndarray:
    """J_1 exactly as printed in the report's Eq. 3.4."""
    q0, q1, q2, q3 = Q
    return np.array([[-q1, q0, q3, -q2], [-q2, -q3, q0, q1], [-q3, q2, -q1, q0]])


def test_j2_maps_gamma_rate_to_spatial_velocity_settling_j1(robot: qpmp.Robot) -> None:
    """J_2(gamma) gamma_dot = J_s theta_dot along random joint motions; the report's printed J_1 fails."""
    rng = np.random.default_rng(2)
    h = 1e-6
    report_errors = []
    for q in random_configs(robot, 20, seed=3):
        v = rng.normal(size=robot.n)
        g = gamma_of(robot, q)
        gdot = (gamma_of(robot, q + h * v, g[3:]) - gamma_of(robot, q - h * v, g[3:])) / (2 * h)
        twist = robot.spatial_jacobian(q) @ v
        np.testing.assert_allclose(dq.jacobian_j2(g) @ gdot, twist, atol=1e-6)
        # the printed form maps Q_dot to half the *body* angular velocity instead
        omega_body = 2 * report_j1(g[3:]) @ gdot[3:]
        R = robot.fk(q)[:3, :3]
        np.testing.assert_allclose(R @ omega_body, twist[3:], atol=1e-6)
        report_errors.append(np.abs(omega_body - twist[3:]).max())
    assert min(report_errors) > 1e-3


def test_twist_from_gamma_rate_is_j2_applied(robot: qpmp.Robot) -> None:
    """The J_2-free form equals J_2 gamma_dot, and about the tool point it is MuJoCo's site velocity."""
    rng = np.random.default_rng(6)
    h = 1e-6
    for q in random_configs(robot, 10, seed=8):
        v = rng.normal(size=robot.n)
        g = gamma_of(robot, q)
        gdot = (gamma_of(robot, q + h * v, g[3:]) - gamma_of(robot, q - h * v, g[3:])) / (2 * h)
        np.testing.assert_allclose(dq.twist_from_gamma_rate(g, gdot), dq.jacobian_j2(g) @ gdot, atol=1e-14)
        jacp, jacr = (J.copy() for J in robot.tool_jacobian(q))
        at_tool = dq.twist_from_gamma_rate(g, gdot, point=robot.fk(q)[:3, 3])
        np.testing.assert_allclose(at_tool, np.concatenate([jacp @ v, jacr @ v]), atol=1e-6)


def test_tool_jacobian_is_the_spatial_jacobian_seen_at_the_tool(robot: qpmp.Robot) -> None:
    """J_s = [J_p + p^ J_r; J_r], and ``out`` buffers receive the same matrices."""
    for q in random_configs(robot, 5, seed=9):
        p = robot.fk(q)[:3, 3]
        jacp, jacr = np.zeros((3, robot.n)), np.zeros((3, robot.n))
        robot.tool_jacobian(q, out=(jacp, jacr))
        J_s = fd_spatial_jacobian(robot, q)
        np.testing.assert_allclose(jacr, J_s[3:], atol=1e-6)
        np.testing.assert_allclose(jacp + np.cross(p, jacr.T).T, J_s[:3], atol=1e-6)


def test_j1_is_the_quaternion_rate_identity() -> None:
    """1/2 omega_s = vec(Q_dot Q*), checked on scipy's rotation of a fixed spatial rate."""
    omega = np.array([0.3, -0.5, 0.7])
    Q = Rotation.from_rotvec([0.4, 0.1, -1.2]).as_quat(scalar_first=True)
    h = 1e-7
    Qp = (Rotation.from_rotvec(omega * h) * Rotation.from_quat(Q, scalar_first=True)).as_quat(
        scalar_first=True
    )
    Qm = (Rotation.from_rotvec(-omega * h) * Rotation.from_quat(Q, scalar_first=True)).as_quat(
        scalar_first=True
    )
    Qp *= np.sign(Qp @ Q)
    Qm *= np.sign(Qm @ Q)
    np.testing.assert_allclose(2 * dq.jacobian_j1(Q) @ ((Qp - Qm) / (2 * h)), omega, atol=1e-7)


def test_elbow_singular_at_zero_full_rank_at_three_degrees(elbow: qpmp.Robot) -> None:
    s0 = np.linalg.svd(elbow.spatial_jacobian(np.zeros(6)), compute_uv=False)
    s3 = np.linalg.svd(elbow.spatial_jacobian(np.full(6, np.radians(3))), compute_uv=False)
    assert s0[-1] < 1e-12 and s0[-2] > 1e-3  # rank 5
    assert s3[-1] > 1e-3  # rank 6


def test_point_jacobian_matches_finite_differences(robot: qpmp.Robot) -> None:
    rng = np.random.default_rng(4)
    moving = [g for g in robot.collision_geoms if not g.static]
    h = 1e-6
    for q in random_configs(robot, 5, seed=5):
        for geom in moving:
            body = geom.body_id
            offset = rng.normal(size=3) * 0.1

            def world_point(qq: np.ndarray, body: int = body, offset: np.ndarray = offset) -> np.ndarray:
                robot.forward(qq)
                R = robot.data.xmat[body].reshape(3, 3)
                return robot.data.xpos[body] + R @ offset

            point = world_point(q)
            J = robot.point_jacobian(q, body, point)
            fd = np.column_stack(
                [(world_point(q + h * e) - world_point(q - h * e)) / (2 * h) for e in np.eye(robot.n)]
            )
            np.testing.assert_allclose(J, fd, atol=1e-7)


def test_point_jacobians_of_points_on_many_bodies_are_mujocos(robot: qpmp.Robot) -> None:
    """``point_jacobians`` with one body per point (every body, the world and the tool's included)
    against MuJoCo's ``mj_jac`` called point by point, and with a single body for all points."""
    rng = np.random.default_rng(8)
    model = robot.model
    for q in random_configs(robot, 6, seed=9):
        robot.forward(q)
        bodies = np.concatenate([np.arange(model.nbody), rng.integers(0, model.nbody, 12)])
        points = robot.data.xpos[bodies] + rng.normal(size=(len(bodies), 3)) * 0.2
        J = robot.point_jacobians(q, bodies, points)
        assert J.shape == (len(bodies), 3, robot.n)
        for k, (body, point) in enumerate(zip(bodies.tolist(), points, strict=True)):
            ref = np.zeros((3, model.nv))
            mujoco.mj_jac(model, robot.data, ref, None, point, body)
            np.testing.assert_allclose(J[k], ref, rtol=0.0, atol=1e-14)
            np.testing.assert_allclose(robot.point_jacobian(q, body, point), ref, rtol=0.0, atol=0.0)
        last = int(bodies[-1])
        np.testing.assert_array_equal(
            robot.point_jacobians(q, last, points), robot.point_jacobians(q, [last] * len(points), points)
        )
    assert not robot.point_jacobians(np.zeros(robot.n), 0, np.ones((2, 3))).any()  # the world does not move
    for wrong in ([0, model.nbody], [-1, 0], [0], ["world", "world"]):  # no body ids, or not one per point
        with pytest.raises(qpmp.InputError, match="one body id"):
            robot.point_jacobians(np.zeros(robot.n), wrong, np.ones((2, 3)))


# --------------------------------------------------------------------------- loading


def test_load_by_path_equals_load_by_name(tmp_path: Path) -> None:
    path = Path(qpmp.robot.robots_dir()) / "elbow6.xml"
    robot = qpmp.Robot.load(path)
    assert robot.n == 6 and robot.joint_names == qpmp.Robot.load("elbow6").joint_names


def test_unknown_robot_is_a_typed_error() -> None:
    with pytest.raises(qpmp.RobotNotFoundError, match="robot") as info:
        qpmp.Robot.load("ur5")
    assert isinstance(info.value, ValueError) and isinstance(info.value, qpmp.QpmpError)
    assert "ur5" in str(info.value)


@pytest.mark.parametrize(
    ("body", "problem"),
    [
        ('<body><joint name="a" type="hinge" range="-1 1"/><geom size="0.1"/></body>', "tool"),
        (
            '<body><joint name="a" type="slide" range="-1 1"/><site name="tool"/><geom size="0.1"/></body>',
            "hinge",
        ),
        (
            '<body><joint name="a" type="hinge"/><site name="tool"/><geom size="0.1"/></body>',
            "range",
        ),
        (  # an open end (it reached numpy's sampling as an OverflowError)
            '<body><joint name="a" type="hinge" range="-inf 1"/><site name="tool"/><geom size="0.1"/></body>',
            r"range \[-inf, 1.0\] needs finite ends",
        ),
        (  # nothing in group 3 (a CollisionChecker's ValueError from numpy before)
            '<body><joint name="a" type="hinge" range="-1 1"/><site name="tool"/><geom size="0.1"/></body>',
            "no collision geoms: qpmp checks the geoms in group 3",
        ),
        (
            '<body><joint name="a" type="hinge" range="-1 1"/><site name="tool"/><geom size="0.1" group="3"/>'
            '</body></worldbody><custom><numeric name="acceleration_limit" data="inf"/></custom><worldbody>',
            r"acceleration_limit needs 1 positive finite values, got \[inf\]",
        ),
    ],
)
def test_unusable_mjcf_is_a_model_error(tmp_path: Path, body: str, problem: str) -> None:
    xml = tmp_path / "arm.xml"
    xml.write_text(
        '<mujoco><compiler angle="radian"/><custom><numeric name="velocity_limit" data="1"/></custom>'
        f"<worldbody>{body}</worldbody></mujoco>"
    )
    with pytest.raises(qpmp.ModelError, match=problem):
        qpmp.Robot.load(xml)


def test_missing_velocity_limits_name_the_mjcf_that_adds_them(tmp_path: Path) -> None:
    xml = tmp_path / "arm.xml"
    xml.write_text(
        '<mujoco><worldbody><body><joint name="a" type="hinge" axis="1 0 0" range="-1 1"/><joint name="b" '
        'type="hinge" axis="0 1 0" range="-1 1"/><site name="tool"/><geom size="0.1"/></body></worldbody>'
        "</mujoco>"
    )
    with pytest.raises(qpmp.ModelError, match=r'<numeric name="velocity_limit".* 2 values in rad/s'):
        qpmp.Robot.load(xml)


def test_a_start_overlapping_an_adjacent_link_asks_for_the_allowed_collisions(tmp_path: Path) -> None:
    """A model without its allowed-collision list: the links joined at each joint overlap there,
    and the error says what the model is missing."""
    text = (Path(qpmp.robot.robots_dir()) / "elbow6.xml").read_text()
    xml = tmp_path / "arm.xml"
    xml.write_text(re.sub(r"<contact>.*?</contact>", "", text, flags=re.S))
    base = qpmp.Task.load("report_elbow")
    task = qpmp.Task(robot=xml, start=base.start, waypoints=base.waypoints)
    with pytest.raises(qpmp.JointError, match=r"robot itself: .* adjacent: .*with_contact_section"):
        qpmp.plan(task, method="qp")


def test_malformed_xml_is_a_model_error(tmp_path: Path) -> None:
    xml = tmp_path / "broken.xml"
    xml.write_text("<mujoco><worldbody>")
    with pytest.raises(qpmp.ModelError, match=r"broken\.xml"):
        qpmp.Robot.load(xml)


def test_wrong_joint_vector_is_a_joint_error(elbow: qpmp.Robot) -> None:
    with pytest.raises(qpmp.JointError, match="expected 6"):
        elbow.check_joints([0.0] * 5)
    with pytest.raises(qpmp.JointError, match="finite"):
        elbow.check_joints([0.0] * 5 + [np.nan])


def test_a_robot_from_mjcf_text_is_the_robot_of_its_file(tmp_path: Path) -> None:
    """``Robot.from_xml``: the model of the file (the same fingerprint), the same plan bit for bit,
    the same evaluation in every field, and the same motion in physics (the scene models are built
    from its text). A task of it cannot be saved (a task file names its robot's file), and a robot
    from a compiled model alone says how to give its MJCF when a scene model is asked of it."""
    text = DATA.joinpath("shapes_arm.xml").read_text()
    from_file, from_text = qpmp.Robot.load(DATA / "shapes_arm.xml"), qpmp.Robot.from_xml(text)
    assert from_text.name == "shapes_arm" and from_text.path is None and not from_text.shipped
    assert from_text.fingerprint == from_file.fingerprint
    results = []
    for arm in (from_file, from_text):
        task = shapes_task(arm)
        traj = qpmp.plan(task, method="qp")
        run = qpmp.execute(qpmp.retime(traj, task), task)
        report = {k: v for k, v in qpmp.evaluate(traj, task).as_dict().items() if k != "compute_time"}
        results.append((traj.q, report, run.as_dict()))
    assert np.array_equal(results[0][0], results[1][0])
    assert results[0][1] == results[1][1] and results[0][1]["valid"]
    assert results[0][2] == results[1][2]
    with pytest.raises(qpmp.TaskFileError, match="robot"):
        task.save(tmp_path / "shapes.toml")
    compiled = qpmp.Robot(from_file.model, name="compiled")
    with pytest.raises(qpmp.ModelError, match=r"Robot\.from_xml"):
        qpmp.scene_model(compiled, [])
    with pytest.raises(qpmp.ModelError, match="could not load"):
        qpmp.Robot.from_xml("<mujoco><worldbody><body/></mujoco>")

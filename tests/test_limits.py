"""qpmp's limits inside mink.solve_ik: the FCL collision limit holds clearance there too."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest

import qpmp
from qpmp.collision import CollisionChecker
from qpmp.planners.limits import (
    CollisionSettings,
    FclCollisionLimit,
    JointPositionLimit,
    JointVelocityLimit,
    SelfCollisionBlock,
)
from qpmp.self_collision import SelfCollisionChecker


def mujoco_clearance(robot: qpmp.Robot, boxes: list[qpmp.Box], q: np.ndarray) -> float:
    model, ids = qpmp.scene_model(robot, boxes)
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    return min(
        mujoco.mj_geomDistance(model, data, model.geom(g.name).id, o, 10.0, None)
        for g in robot.collision_geoms
        for o in ids
    )


def test_mink_solve_ik_with_qpmp_limits_keeps_the_clearance(elbow: qpmp.Robot) -> None:
    """Drive the tool to a target behind a post; the post sits across the straight path."""
    q0 = np.radians([3.0] * 6)
    start = elbow.fk(q0)
    target = start.copy()
    target[:3, 3] += [0.0, -0.6, -0.5]
    post = qpmp.Box(start[:3, 3] + [0.0, -0.3, -0.25], (0.3, 0.1, 0.1), name="post")
    settings = CollisionSettings(d_safe=0.03, d_influence=0.15, gain=0.3)
    limits = [
        JointPositionLimit(elbow, margin=0.02),
        JointVelocityLimit(elbow),
        FclCollisionLimit(elbow, [post], settings),
    ]
    configuration = mink.Configuration(elbow.model, q=q0)
    task = mink.FrameTask("tool", "site", position_cost=1.0, orientation_cost=0.1)
    task.set_target(mink.SE3.from_matrix(target))
    dt = 0.005
    clearances, unconstrained = [], []
    for _ in range(300):
        v = mink.solve_ik(configuration, [task], dt, solver="daqp", damping=1e-3, limits=limits)
        configuration.integrate_inplace(v, dt)
        clearances.append(mujoco_clearance(elbow, [post], configuration.q))
        assert np.all(np.abs(v) <= elbow.velocity_limit + 1e-9)
    # the same IK without the collision limit goes through the post
    free = mink.Configuration(elbow.model, q=q0)
    for _ in range(300):
        v = mink.solve_ik(free, [task], dt, solver="daqp", damping=1e-3, limits=limits[:2])
        free.integrate_inplace(v, dt)
        unconstrained.append(mujoco_clearance(elbow, [post], free.q))
    assert min(unconstrained) < 0.0
    assert min(clearances) >= settings.d_safe - 1e-3
    assert min(clearances) < settings.d_safe + 0.01  # the limit was engaged, not idle


def test_the_own_body_rows_take_a_checker_only_for_their_robot_and_product() -> None:
    """The set-up hands the rows the checker it built for the start and the escape; one built for
    another robot or product is refused, and a matching one is used as it is."""
    elbow, baxter = qpmp.Robot.load("elbow6"), qpmp.Robot.load("baxter_left")
    product = qpmp.Product(0, 1, (0.06, 0.08, 0.05))
    with pytest.raises(qpmp.OptionError, match="checker"):
        SelfCollisionBlock(elbow, checker=SelfCollisionChecker(baxter))
    with pytest.raises(qpmp.OptionError, match="checker"):
        SelfCollisionBlock(elbow, product=product, checker=SelfCollisionChecker(elbow))
    shared = SelfCollisionChecker(elbow, product)
    assert SelfCollisionBlock(elbow, product=product, checker=shared).collisions.checker is shared


def test_a_block_without_pairs_queries_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without obstacles the obstacle block has no pair: its check, rows and guard ask no distance
    (the checker was measured every step, about 20 µs a step on Baxter)."""
    task = qpmp.Task.load("report_baxter").with_obstacles([])
    calls = []
    measure = CollisionChecker.measure

    def counted(self: CollisionChecker, *args: object, **kwargs: object) -> object:
        calls.append(args)
        return measure(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(CollisionChecker, "measure", counted)
    plan = qpmp.plan(task, method="qp", self_collision=False)
    assert plan.status is qpmp.Status.SUCCESS and plan.steps > 100
    assert len(calls) <= 1  # the start's check as the rule is built; none a step

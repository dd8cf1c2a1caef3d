"""Constraint blocks (qpmp.planners.blocks): user rows in the QP, their names, malformed blocks."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import qpmp
from qpmp.planners.blocks import BlockStack
from qpmp.planners.limits import JointPositionBlock, JointVelocityBlock
from qpmp.planners.qp import QpOptions, QpStep, default_blocks


class ToolBelowCeiling(qpmp.RowBlock):
    """The tool point stays below z = h: J_p[z] Δθ <= ξ (h - p_z)."""

    def __init__(self, robot: qpmp.Robot, h: float, gain: float = 0.3) -> None:
        self.robot, self.h, self.gain = robot, h, gain
        self.names = [f"tool z <= {h}"]
        self.calls = 0

    def rows(self, request: qpmp.StepRequest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.calls += 1
        J_p, _ = self.robot.tool_jacobian(request.q)
        z = request.gamma[2]
        return J_p[2:3].copy(), np.array([-np.inf]), np.array([self.gain * (self.h - z)])


def test_a_user_block_binds_and_the_plan_respects_it() -> None:
    """report_elbow lifts the product to its via point at z = 1.2 m; with a 1.1 m ceiling the plan
    runs along the ceiling, never above it, and stalls below the via point, naming the user row."""
    task = qpmp.Task.load("report_elbow")
    free = qpmp.plan(task, method="qp")
    assert free.poses[:, 2, 3].max() > 1.19
    ceiling = ToolBelowCeiling(task.robot, 1.1)
    traj = qpmp.plan(task, method="qp", constraints=[ceiling])
    assert ceiling.calls >= traj.steps
    z = traj.poses[:, 2, 3]
    assert z.max() <= 1.1 + 1e-6  # measured by FK, not by the row
    assert z.max() > 1.09  # it bound
    assert traj.status is qpmp.Status.STALLED
    assert "tool z <= 1.1" in traj.message
    assert traj.options["constraints"] == ["ToolBelowCeiling"]


def test_a_user_block_that_does_not_bind_changes_nothing() -> None:
    task = qpmp.Task.load("report_baxter")
    free = qpmp.plan(task, method="qp")
    high = qpmp.plan(task, method="qp", constraints=[ToolBelowCeiling(task.robot, 5.0)])
    np.testing.assert_array_equal(free.q, high.q)


class FixJoint(qpmp.BoundBlock):
    """Joint j may move at most `reach` rad a step (a user bound block)."""

    def __init__(self, robot: qpmp.Robot, j: int, reach: float) -> None:
        self.j, self.reach = j, reach
        self.names = [f"user cap on {name}" for name in robot.joint_names]
        self.n = robot.n

    def bounds(self, request: qpmp.StepRequest) -> tuple[np.ndarray, np.ndarray]:
        lower, upper = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        lower[self.j], upper[self.j] = -self.reach, self.reach
        return lower, upper


def test_bound_blocks_intersect_and_the_binding_one_is_named(elbow: qpmp.Robot) -> None:
    opts = QpOptions(posture="none")
    blocks = [*default_blocks(elbow, [], opts), FixJoint(elbow, 0, 1e-4)]
    rule = QpStep(elbow, blocks, opts)
    q = np.radians([10.0, 20, 30, 10, 20, 10])
    T = elbow.fk(q)
    W = T.copy()
    W[:3, 3] += [0.2, -0.2, 0.1]
    x = rule.step(qpmp.StepRequest.toward(q, T, W, 0.05, 1.0, 0, 0.01))
    assert abs(x[0]) <= 1e-4 + 1e-9
    assert "user cap on j1 upper bound" in rule.binding or "user cap on j1 lower bound" in rule.binding


def test_stack_layout_and_names(baxter: qpmp.Robot) -> None:
    task = qpmp.Task.load("report_baxter")
    blocks = default_blocks(baxter, task.obstacles, QpOptions(), task.product)
    stack = BlockStack([*blocks, ToolBelowCeiling(baxter, 1.0)], baxter.n)
    n_pairs = len(blocks[2].names) + len(blocks[3].names)  # obstacle pairs, then own-body and self
    assert stack.A.shape == (baxter.n + n_pairs + 1, baxter.n)
    np.testing.assert_array_equal(stack.A[: baxter.n], np.eye(baxter.n))
    assert stack.names[-1] == "tool z <= 1.0"
    assert stack.names[baxter.n].startswith("pair (")
    assert stack.names[baxter.n + len(blocks[2].names)] == "own-body/self slot 0"
    stack.fill(qpmp.StepRequest.toward(task.start, baxter.fk(task.start), task.waypoints[0], 0.01, 1.0, 0))
    own = stack.names[baxter.n + len(blocks[2].names)]  # a slot in use is named after its pair
    assert own.startswith(("self (", "body (")), own


def test_built_in_blocks_public_rows_match_their_fast_path() -> None:
    """The collision block's in-place fill (clearing only what it wrote) equals its rows()."""
    task = qpmp.Task.load("report_baxter_direct")
    traj = qpmp.plan(task, method="qp", max_steps=300)
    block = default_blocks(task.robot, task.obstacles, QpOptions(), task.product)[2]
    k, n = len(block.names), task.robot.n
    A, lower, upper = np.zeros((k, n)), np.full(k, -np.inf), np.full(k, np.inf)
    checked = 0
    for i in range(0, traj.steps, 7):
        request = qpmp.StepRequest.toward(
            traj.q[i], traj.poses[i], task.waypoints[traj.segment[i]], 0.01, 1.0, int(traj.segment[i])
        )
        active = block.fill(request, A, lower, upper)
        C, lo, up = block.rows(request)
        np.testing.assert_array_equal(A, C)
        np.testing.assert_array_equal(lower, lo)
        assert np.all(np.isinf(up))
        np.testing.assert_array_equal(active, np.flatnonzero(np.isfinite(lo)))
        checked += int(active.size > 0)
    assert checked > 5


def test_joint_blocks_are_the_position_and_velocity_limits(baxter: qpmp.Robot) -> None:
    q = baxter.lower + 0.01  # inside the 0.02 margin band on every joint
    request = qpmp.StepRequest(q, np.zeros(7), np.zeros(7), np.eye(4), 0.01, 1.0, 0, 0.01)
    lo, up = JointPositionBlock(baxter, 0.02).bounds(request)
    np.testing.assert_array_equal(lo, 0.0)  # may not go deeper
    np.testing.assert_allclose(up, baxter.upper - 0.02 - q)
    vlo, vup = JointVelocityBlock(baxter).bounds(request)
    np.testing.assert_allclose(vup, baxter.velocity_limit * 0.01)
    np.testing.assert_allclose(vlo, -baxter.velocity_limit * 0.01)


class Broken(qpmp.RowBlock):
    def __init__(self, result: object, names: object = ("a row",)) -> None:
        self.result = result
        self.names = list(names)  # type: ignore[call-overload]

    def rows(self, request: qpmp.StepRequest):
        return self.result


@pytest.mark.parametrize(
    ("block", "match"),
    [
        (Broken((np.zeros((2, 6)), np.zeros(2), np.zeros(2))), r"Broken\.rows.*expected A \(1, 6\)"),
        (Broken((np.zeros((1, 6)), np.ones(1), np.zeros(1))), "lower > upper"),
        (Broken((np.full((1, 6), np.nan), np.zeros(1), np.ones(1))), "finite"),
        (Broken(None), "must return"),
    ],
)
def test_malformed_rows_are_typed_errors_naming_the_block(block: qpmp.RowBlock, match: str) -> None:
    with pytest.raises(qpmp.ConstraintError, match=match):
        qpmp.plan(qpmp.Task.load("report_elbow"), method="qp", constraints=[block])


class BadCheck(qpmp.RowBlock):
    """No rows; a post-step check that returns ``change(dtheta)``."""

    def __init__(self, change: Callable[[np.ndarray], object]) -> None:
        self.names: list[str] = []
        self.change = change

    def rows(self, request: qpmp.StepRequest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.zeros((0, 6)), np.zeros(0), np.zeros(0)

    def accept(self, request: qpmp.StepRequest, dtheta: np.ndarray) -> Any:
        return self.change(dtheta)


@pytest.mark.parametrize(
    "change", [lambda x: None, lambda x: 0.0, lambda x: np.append(x, 0.0), lambda x: x[None]]
)
def test_a_post_step_check_must_return_a_step(change: Callable[[np.ndarray], object]) -> None:
    """(None and a longer step raised numpy's errors in the guard; a scalar was taken as a step.)"""
    with pytest.raises(qpmp.ConstraintError, match=r"BadCheck\.accept: must return the step: 6 numbers"):
        qpmp.plan(qpmp.Task.load("report_elbow"), method="qp", constraints=[BadCheck(change)])


def test_a_post_step_check_may_return_a_list() -> None:
    """A list of the step's numbers is the step: the plan is the one without the check."""
    task = qpmp.Task.load("report_elbow")
    listed = qpmp.plan(task, method="qp", constraints=[BadCheck(list)], escape="none")
    np.testing.assert_array_equal(listed.q, qpmp.plan(task, method="qp", escape="none").q)


@pytest.mark.parametrize("constraints", [["not a block"], qpmp.RowBlock(), [Broken(None, names=[3])]])
def test_malformed_blocks_are_refused_before_planning(constraints: object) -> None:
    with pytest.raises(qpmp.InputError, match=r"constraints|names"):
        qpmp.plan(qpmp.Task.load("report_elbow"), method="qp", constraints=constraints)

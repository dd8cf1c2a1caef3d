"""The method registry (qpmp.methods): one entry per method, options parsed once, one damping."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

import qpmp
from qpmp import dualquat as dq
from qpmp._options import option
from qpmp.methods import METHODS, Method, get, register
from qpmp.planners import BMatrixStep, StepRequest
from qpmp.planners.bmatrix import BMatrixOptions
from qpmp.planners.qp import QpOptions, QpStep


def test_unknown_method() -> None:
    with pytest.raises(qpmp.OptionError, match="method"):
        qpmp.plan(qpmp.Task.load("report_elbow"), method="rrt")


def test_unknown_option_is_refused_with_the_valid_names() -> None:
    with pytest.raises(qpmp.OptionError, match=r"d_saf.*unknown option for method 'qp'; valid: .*'d_safe'"):
        qpmp.plan(qpmp.Task.load("report_elbow"), method="qp", d_saf=0.02)
    with pytest.raises(qpmp.OptionError, match="unknown option for method 'bmatrix'"):
        qpmp.plan(qpmp.Task.load("report_elbow"), method="bmatrix", d_safe=0.02)  # a QP option


@dataclass(frozen=True)
class HalfOptions:
    scale: float = option(0.5, "fraction of the B-matrix step")

    def record(self) -> dict[str, Any]:
        return asdict(self)


class HalfStep:
    def __init__(self, robot: qpmp.Robot, scale: float) -> None:
        self.inner, self.scale = BMatrixStep(robot), scale

    def step(self, request: StepRequest) -> np.ndarray:
        return self.scale * self.inner.step(request)


def test_a_new_method_is_one_registry_entry(tmp_path: Path) -> None:
    method = Method(
        "half", "half the B-matrix step", HalfOptions, lambda t, o, loop: (HalfStep(t.robot, o.scale), {})
    )
    register(method)
    try:
        task = qpmp.Task.load("report_elbow")
        traj = qpmp.plan(task, method="half", scale=0.8)
        assert traj.status is qpmp.Status.SUCCESS and traj.options["scale"] == 0.8
        assert traj.steps > qpmp.plan(task, method="bmatrix").steps
        with pytest.raises(qpmp.OptionError, match="already"):
            register(method)
    finally:
        del METHODS["half"]
    assert get("qp").options is QpOptions


def test_register_refuses_what_is_not_a_method() -> None:
    """(A string or None raised AttributeError.)"""

    def build(t: qpmp.Task, o: HalfOptions, loop: object) -> tuple[HalfStep, dict[str, object]]:
        return HalfStep(t.robot, o.scale), {}

    for bad, field in (
        ("half", "method"),
        (None, "method"),
        (Method("", "no name", HalfOptions, build), "method.name"),
        (Method("half", "options not a dataclass", dict, build), "method 'half'"),
        (Method("half", "build not callable", HalfOptions, None), "method 'half'"),  # type: ignore[arg-type]
    ):
        with pytest.raises(qpmp.OptionError) as info:
            register(bad)  # type: ignore[arg-type]
        assert info.value.field == field
    assert "half" not in METHODS


def test_plan_help_lists_every_option_of_every_method() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "qpmp", "plan", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for method in METHODS.values():
        assert f"{method.name} options" in out
        for name, _, text in method.help():
            assert f"{name}=" in out and text[:20] in out
    for name in ("tau", "near_tau", "max_steps", "dt"):
        assert f"  {name}=" in out


def normal_equation_residual(M: np.ndarray, b: np.ndarray, x: np.ndarray, damping: float) -> float:
    """|Mᵀ(M x - b) + λ x|: zero at the minimiser of |M x - b|² + λ|x|²."""
    return float(np.abs(M.T @ (M @ x - b) + damping * x).max())


@pytest.mark.parametrize("damping", [1e-3, 0.05])
def test_equal_damping_is_equal_regularisation(robot: qpmp.Robot, damping: float) -> None:
    """Both rules minimise their task residual plus damping·|Δθ|², with λ = damping in each: the
    B-matrix rule's residual J_s Δθ - β J_2 Δγ, the QP's (w = 1, no posture, no binding row)
    E (J_s Δθ - β J_2 Δγ)."""
    rng = np.random.default_rng(8)
    bmatrix = BMatrixStep(robot, BMatrixOptions(damping=damping))
    qp = QpStep.for_scene(
        robot,
        [],
        QpOptions(damping=damping, w_rot=1.0, posture="none", limit_margin=0.0, self_collision=False),
    )
    for _ in range(5):
        q = rng.uniform(robot.lower, robot.upper) * 0.5
        T = robot.fk(q)
        request = StepRequest.toward(
            q, T, robot.fk(q + rng.normal(size=robot.n) * 0.1), 0.02, 0.9, 0, dt=100.0
        )
        xi = 0.9 * dq.jacobian_j2(request.gamma) @ request.delta_gamma
        J = robot.spatial_jacobian(q)
        E = np.block([[np.eye(3), -dq.skew(T[:3, 3])], [np.zeros((3, 3)), np.eye(3)]])
        assert normal_equation_residual(J, xi, bmatrix.step(request), damping) < 1e-9
        assert normal_equation_residual(E @ J, E @ xi, qp.step(request), damping) < 1e-9
        # and not the square: λ² would leave a residual of order λ |Δθ|
        assert normal_equation_residual(J, xi, bmatrix.step(request), damping**2) > 1e-6


def test_old_bmatrix_files_keep_the_damping_they_ran_with(tmp_path: Path) -> None:
    """A trajectory saved when the B-matrix rule squared its λ loads with the value it used."""
    task = qpmp.Task("elbow6", np.zeros(6), [qpmp.Task.load("report_elbow").waypoints[1]])
    traj = qpmp.plan(task, damping=0.0025)
    assert traj.options["damping_convention"] == 2
    new = traj.save(tmp_path / "new.npz")
    assert qpmp.Trajectory.load(new).options["damping"] == 0.0025
    old_options = {k: v for k, v in traj.options.items() if k != "damping_convention"}
    traj.options = {**old_options, "damping": 0.05}  # as the old code recorded λ = 0.05
    old = qpmp.Trajectory.load(traj.save(tmp_path / "old.npz"))
    assert old.options["damping"] == pytest.approx(0.0025)
    assert old.options["damping_convention"] == 2


def test_posture_targets_are_reused_across_plans_of_one_task() -> None:
    """A second QP plan of a task reuses the first's IK posture targets (a sweep's variants, a
    benchmark's rounds): same targets, same plan, a fraction of the IK time; anything the targets
    depend on (an obstacle, a safety distance) asks for new ones; user blocks switch reuse off."""
    from qpmp.methods import POSTURE_CACHE

    task = qpmp.Task.load("report_baxter_direct")
    POSTURE_CACHE.clear()
    hits = POSTURE_CACHE.hits
    first = qpmp.plan(task, method="qp", escape="none")
    second = qpmp.plan(task, method="qp")  # the escape on: other options, same targets
    assert POSTURE_CACHE.hits == hits + 1
    assert second.options["posture_targets"] == first.options["posture_targets"]
    assert second.ik_time < 0.05 * first.ik_time
    again = qpmp.plan(task, method="qp", escape="none")
    np.testing.assert_array_equal(again.q, first.q)

    POSTURE_CACHE.clear()  # cold: the same plan
    np.testing.assert_array_equal(qpmp.plan(task, method="qp", escape="none").q, first.q)

    moved = qpmp.Task(
        task.robot,
        task.start,
        task.waypoints,
        [*task.obstacles, qpmp.Box((2.0, 2.0, 2.0), (0.1, 0.1, 0.1))],
        product=task.product,
    )
    for other, options in ((moved, {}), (task, {"d_safe": 0.025}), (task, {"constraints": [ToolAbove(0.0)]})):
        hits = POSTURE_CACHE.hits
        qpmp.plan(other, method="qp", escape="none", max_steps=5, **options)
        assert POSTURE_CACHE.hits == hits


def test_the_posture_cache_knows_a_robot_by_its_model() -> None:
    """The cache knows a robot by what a plan reads of its model (Robot.fingerprint), not by its
    file or name: the shipped arm by name or by path is one robot; two models that differ only in
    a velocity limit (which chooses among the IK candidates) or a joint axis are two. (The key read
    the file or name, the limits, geom sizes and body positions: two such in-memory models of one
    name shared their targets.)"""
    from qpmp.methods import POSTURE_CACHE

    task = qpmp.Task.load("report_baxter")  # (a redundant arm: the QP has a posture term)
    by_path = qpmp.Robot.load(qpmp.robot.robots_dir() / "baxter_left.xml")
    assert by_path.fingerprint == task.robot.fingerprint
    slow, tilted = (mujoco.MjModel.from_xml_path(str(by_path.path)) for _ in range(2))
    slow.numeric("velocity_limit").data[0] = 0.5
    tilted.jnt_axis[6] = (0.0, 0.6, 0.8)
    arms = [qpmp.Robot(m, name="arm") for m in (task.robot.model, slow, tilted)]
    assert len({a.fingerprint for a in arms}) == 3
    POSTURE_CACHE.clear()
    for robot in (task.robot, by_path, *arms):
        hits = POSTURE_CACHE.hits
        moved = qpmp.Task(robot, task.start, task.waypoints, task.obstacles, product=task.product)
        qpmp.plan(moved, method="qp", max_steps=5, escape="none")
        shared = robot is by_path or robot is arms[0]  # the shipped arm's model
        assert POSTURE_CACHE.hits == hits + shared


def test_the_posture_cache_hands_out_copies() -> None:
    from qpmp.methods import PostureCache

    cache = PostureCache(size=2)
    cache.put(("a",), [np.zeros(3), None])
    got = cache.get(("a",))
    assert got is not None and got[0] is not None and got[1] is None
    got[0][:] = 1.0
    again = cache.get(("a",))
    assert again is not None and np.all(again[0] == 0.0)
    cache.put(("b",), [])
    cache.put(("c",), [])
    assert cache.get(("a",)) is None  # least recently used, dropped beyond size


class ToolAbove(qpmp.RowBlock):
    """A user block whose one row is never active (only its presence counts here)."""

    def __init__(self, h: float) -> None:
        self.names = ["tool z"]
        self.h = h

    def rows(self, request: StepRequest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.zeros((1, len(request.q))), np.array([-np.inf]), np.array([np.inf])

"""``qpmp.plan``: run algorithm M on a task with a chosen step rule."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, fields
from typing import Any

import numpy as np

from qpmp.collision import CollisionChecker
from qpmp.errors import JointError, OptionError, PoseError
from qpmp.planners.bmatrix import BMatrixOptions, BMatrixStep
from qpmp.planners.ik import posture_targets
from qpmp.planners.loop import LoopOptions, StepRule, run
from qpmp.planners.qp import QpOptions, QpStep
from qpmp.task import Task
from qpmp.trajectory import Trajectory


def bmatrix_rule(task: Task, options: dict[str, Any]) -> tuple[BMatrixStep, dict[str, Any]]:
    """The B-matrix step rule for ``task``, taking its options out of ``options``; a singular start raises."""
    own = {f.name for f in fields(BMatrixOptions)}
    opts = BMatrixOptions(**{k: options.pop(k) for k in list(options) if k in own})
    rule = BMatrixStep(task.robot, opts)
    rule.check(task.start)  # a singular start is bad input: raise, with the report's remedy
    return rule, asdict(opts)


def qp_rule(task: Task, options: dict[str, Any]) -> tuple[QpStep, dict[str, Any]]:
    """The QP step rule for ``task``, taking its options out of ``options``; also what to record.

    Refuses a start in collision and waypoints inside obstacles, and computes the IK posture
    targets (7-DOF arms by default).
    """
    own = {f.name for f in fields(QpOptions)}
    opts = QpOptions(**{k: options.pop(k) for k in list(options) if k in own})
    robot, product = task.robot, task.product
    checker = CollisionChecker(robot, task.obstacles, product)
    start = checker.distances(task.start, carrying=bool(product and product.carried(0)))
    worst = int(np.argmin(start.distance)) if start.distance.size else -1
    if worst >= 0 and start.distance[worst] < 0.0:
        geom = checker.geoms[start.geom[worst]].name
        obstacle = task.obstacles[start.obstacle[worst]].name or f"obstacle{start.obstacle[worst]}"
        raise JointError(
            "start",
            task.start.tolist(),
            f"in collision: {geom} penetrates {obstacle} by {-start.distance[worst]:.4f} m",
        )
    for k, W in enumerate(task.waypoints):
        for b, box in enumerate(task.obstacles):
            if box.contains(W[:3, 3]):
                raise PoseError(
                    f"waypoints[{k}]",
                    W[:3, 3].tolist(),
                    f"the tool point lies inside obstacle {box.name or f'obstacle{b}'}",
                )
    targets = None
    if opts.posture == "ik" or (opts.posture == "auto" and robot.n > 6):
        near = [
            bool(product and (product.carried(k) or product.carried(k + 1)))
            for k in range(len(task.waypoints))
        ]
        targets = posture_targets(
            robot, task.start, task.waypoints, checker, near, opts.limit_margin, opts.d_safe
        )
    rule = QpStep(robot, task.obstacles, opts, product, targets)
    recorded = asdict(opts)
    recorded["posture_targets"] = [None if t is None else t.tolist() for t in targets] if targets else None
    return rule, recorded


Builder = Callable[[Task, dict[str, Any]], tuple[StepRule, dict[str, Any]]]
METHODS: dict[str, tuple[Builder, set[str]]] = {
    "bmatrix": (bmatrix_rule, {f.name for f in fields(BMatrixOptions)}),
    "qp": (qp_rule, {f.name for f in fields(QpOptions)}),
}


def plan(
    task: Task,
    method: str = "bmatrix",
    on_step: Callable[[int], None] | None = None,
    **options: Any,
) -> Trajectory:
    """Plan ``task`` with ``method`` (``"bmatrix"`` or ``"qp"``); options as keyword arguments.

    Loop options: ``tau``, ``beta``, ``near_distance``, ``near_tau``, ``near_beta`` (or a
    ``schedule``), ``tol_d``, ``tol_phi``, ``max_steps`` (per segment), ``stall_time``,
    ``stall_motion``, ``stall_rtol``, ``dt``. B-matrix options: ``singular_cond``, ``damping``.
    QP options (:class:`qpmp.planners.qp.QpOptions`): ``w_pos``, ``w_rot``, ``damping``,
    ``limit_margin``, ``d_safe``, ``d_influence``, ``gain``, ``posture``, ``posture_weight``,
    ``solver`` ("osqp", the persistent workspace, or a qpsolvers name such as "daqp", "proxqp",
    "clarabel" from the ``solvers`` extra), ``residual_tol``, ``eps``. ``on_step(i)`` is called
    after every step (for progress bars). The recorded compute time covers the step loop and the
    QP's set-up (IK posture targets), not model loading.
    """
    if not isinstance(task, Task):
        raise OptionError("task", task, "expected a qpmp.Task")
    if method not in METHODS:
        raise OptionError("method", method, f"unknown method; choose one of {sorted(METHODS)}")
    build, rule_names = METHODS[method]
    remaining = dict(options)
    unknown = sorted(set(remaining) - LoopOptions.names() - rule_names)
    if unknown:
        allowed = sorted(LoopOptions.names() | rule_names)
        raise OptionError(
            unknown[0], remaining[unknown[0]], f"unknown option for {method!r}; allowed: {allowed}"
        )
    loop_options = LoopOptions.from_options(remaining)
    t0 = time.perf_counter()
    rule, rule_options = build(task, remaining)
    setup = time.perf_counter() - t0
    result = run(task.robot, task.start, task.waypoints, rule, loop_options, on_step=on_step)
    result.compute_time += setup
    recorded = {**asdict(loop_options), **rule_options}
    return Trajectory.from_loop(
        result, loop_options.dt, method, task.robot.name, task.name, recorded, task.to_dict()
    )

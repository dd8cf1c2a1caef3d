"""``qpmp.plan``: run algorithm M on a task with a registered method (:mod:`qpmp.methods`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from qpmp.methods import get, recorded_options
from qpmp.planners.loop import LoopOptions, LoopResult, StepRule, run
from qpmp.task import Task, check_task
from qpmp.trajectory import Trajectory


def plan(
    task: Task,
    method: str = "bmatrix",
    on_step: Callable[[int], None] | None = None,
    **options: Any,
) -> Trajectory:
    """Plan ``task`` with ``method`` (``"bmatrix"``, ``"qp"``: see ``qpmp.methods.METHODS``).

    Options as keyword arguments: the loop's (``tau``, ``beta``, ``near_distance``, ``near_tau``,
    ``near_beta`` or a ``schedule``; ``tol_d``, ``tol_phi``, ``max_steps`` per segment,
    ``stall_time``, ``stall_motion``, ``stall_rtol``, ``dt``) and the method's
    (:class:`qpmp.planners.bmatrix.BMatrixOptions`, :class:`qpmp.planners.qp.QpOptions`, whose
    ``constraints=[...]`` adds :class:`qpmp.RowBlock` instances); an unknown one is refused with the
    list of valid names (``qpmp plan --help`` prints them all). ``on_step(i)`` is called after every
    step (for progress bars). The recorded compute time covers the step loop and the rule's set-up
    (the QP's IK posture targets), not model loading.
    """
    check_task(task)
    entry = get(method)
    loop_options, rule_options = entry.parse(options)
    t0 = time.perf_counter()
    rule, extra = entry.build(task, rule_options, loop_options)
    setup = time.perf_counter() - t0
    result = run_task(task, rule, loop_options, on_step)
    result.compute_time += setup
    return Trajectory.from_loop(
        result,
        loop_options.dt,
        method,
        task.robot.name,
        task.name,
        recorded_options(loop_options, rule_options, extra),
        task.to_dict() if task.robot.path is not None else None,  # (a model in memory: no file)
        setup_time=setup,
        ik_time=float(getattr(rule, "ik_time", 0.0)),
    )


def run_task(
    task: Task, rule: StepRule, options: LoopOptions, on_step: Callable[[int], None] | None = None
) -> LoopResult:
    """Algorithm M with ``rule`` on ``task``: its start and waypoints, the waypoints where the robot
    rests (:attr:`Task.stops`) and each waypoint's position tolerance (its own, else ``tol_d``)."""
    tolerances = [task.position_tolerance(k, options.tol_d) for k in range(len(task.waypoints))]
    return run(
        task.robot,
        task.start,
        task.waypoints,
        rule,
        options,
        on_step=on_step,
        stops=task.stops,
        tolerances=tolerances,
    )

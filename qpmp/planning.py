"""``qpmp.plan``: run algorithm M on a task with a chosen step rule."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, fields
from typing import Any

from qpmp.errors import OptionError
from qpmp.planners.bmatrix import BMatrixOptions, BMatrixStep
from qpmp.planners.loop import LoopOptions, StepRule, run
from qpmp.task import Task
from qpmp.trajectory import Trajectory


def _bmatrix(task: Task, options: dict[str, Any]) -> tuple[StepRule, dict[str, Any]]:
    own = {f.name for f in fields(BMatrixOptions)}
    opts = BMatrixOptions(**{k: options.pop(k) for k in list(options) if k in own})
    rule = BMatrixStep(task.robot, opts)
    rule.check(task.start)  # a singular start is bad input: raise, with the report's remedy
    return rule, asdict(opts)


METHODS: dict[str, tuple[Callable[[Task, dict[str, Any]], tuple[StepRule, dict[str, Any]]], set[str]]] = {
    "bmatrix": (_bmatrix, {f.name for f in fields(BMatrixOptions)}),
}


def plan(
    task: Task,
    method: str = "bmatrix",
    on_step: Callable[[int], None] | None = None,
    **options: Any,
) -> Trajectory:
    """Plan ``task`` with ``method`` (``"bmatrix"``); options as keyword arguments.

    Loop options: ``tau``, ``beta``, ``near_distance``, ``near_tau``, ``near_beta`` (or a
    ``schedule``), ``tol_d``, ``tol_phi``, ``max_steps`` (per segment), ``stall_window``,
    ``stall_rtol``, ``dt``. B-matrix options: ``singular_cond``, ``damping``. ``on_step(i)`` is
    called after every step (for progress bars). Planning time excludes model loading.
    """
    if not isinstance(task, Task):
        raise OptionError("task", task, "expected a qpmp.Task")
    if method not in METHODS:
        raise OptionError("method", method, f"unknown method; choose one of {sorted(METHODS)}")
    build, rule_names = METHODS[method]
    remaining = dict(options)
    unknown = sorted(set(remaining) - LoopOptions.names() - rule_names - {"schedule"})
    if unknown:
        allowed = sorted(LoopOptions.names() | rule_names)
        raise OptionError(
            unknown[0], remaining[unknown[0]], f"unknown option for {method!r}; allowed: {allowed}"
        )
    loop_options = LoopOptions.from_options(remaining)
    rule, rule_options = build(task, remaining)
    result = run(task.robot, task.start, task.waypoints, rule, loop_options, on_step=on_step)
    recorded = {**asdict(loop_options), **rule_options}
    return Trajectory.from_loop(result, loop_options.dt, method, task.robot.name, task.name, recorded)

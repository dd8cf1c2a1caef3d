"""One unit of a sweep: generate its task, plan it with every variant × option combination,
evaluate every plan, return one row per plan. Every back-end runs exactly this function.

A row depends only on the unit and its part: the task comes from the unit's own seed sequence,
the robot model is loaded afresh for every unit (no state carried between units of a worker),
and the planners are seeded. Only the timing columns (:data:`TIMING_COLUMNS`) vary between runs.

Faults become rows: a plan (with its evaluation) that runs past the part's ``time_limit`` gets the
status ``TIMEOUT``, one that raises gets ``ERROR`` (``SINGULAR_START`` for a start the planner
refuses as singular) with the exception in ``message``; a task that cannot be generated gives an
``ERROR`` row for each of its plans.
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from qpmp.errors import QpmpError
from qpmp.evaluate import evaluate
from qpmp.planners.bmatrix import SingularityError
from qpmp.planning import plan
from qpmp.robot import Robot
from qpmp.scene_families import GeneratedTask, family_task
from qpmp.sweeps.spec import Part, Unit, Variant

TIMING_COLUMNS = ("compute_time", "escape_time", "wall_time", "generate_time")
RESULT_COLUMNS = (
    "status",
    "message",
    "valid",
    "all_reached",
    "clearance",
    "self_clearance",
    "body_clearance",
    "penetrating_rows",
    "own_penetrating_rows",
    "joint_limit_violations",
    "velocity_violations",
    "speed_ratio",
    "escapes",
    "steps",
    "product_tilt_max",
)


class PlanTimeout(QpmpError):
    """A plan ran past the sweep's time limit."""


@dataclass
class Deadline:
    """What :func:`deadline` yields: whether its time ran out (its alarm went off)."""

    expired: bool = False


def generate(part: Part, unit: Unit) -> GeneratedTask:
    """The unit's task, from its own seed sequence (labelled infeasible with the part's share)."""
    rng = np.random.default_rng(unit.entropy())
    infeasible = unit.family != "open" and bool(rng.random() < part.infeasible_share)
    name = unit.task_id.replace("/", "_")
    return family_task(Robot.load(unit.model or unit.robot), unit.family, rng, name, infeasible)


def run_unit(part: Part, unit: Unit) -> list[dict[str, Any]]:
    """Every row of ``unit`` (one per variant × swept combination, in :meth:`Part.plans` order)."""
    t0 = time.perf_counter()
    try:
        generated = generate(part, unit)
    except Exception as exc:  # a generator failure is one task's fault, not the sweep's
        message = f"task generation failed: {type(exc).__name__}: {exc}"
        return fault_rows(part, unit, "ERROR", message, time.perf_counter() - t0)
    generate_time = time.perf_counter() - t0
    rows = []
    for variant, combo in part.plans():
        row = _identity(part, unit, generated, variant, combo)
        row["generate_time"] = generate_time
        row.update(_plan_row(part, generated, variant, combo))
        rows.append(row)
    return rows


def fault_rows(
    part: Part, unit: Unit, status: str, message: str, generate_time: float | None = None
) -> list[dict[str, Any]]:
    """The rows of a unit with no task to plan (its generation failed: ``ERROR``; its worker died:
    ``CRASHED``): identity columns, ``status`` and ``message``."""
    rows = []
    for variant, combo in part.plans():
        row = _identity(part, unit, None, variant, combo)
        row["generate_time"] = generate_time
        row.update(_fault(status, message))
        rows.append(row)
    return rows


def without_timing(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """``rows`` without their :data:`TIMING_COLUMNS`: what must be the same on every back-end."""
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]


def _identity(
    part: Part, unit: Unit, generated: GeneratedTask | None, variant: Variant, combo: dict[str, Any]
) -> dict[str, Any]:
    task = generated.task if generated is not None else None
    row: dict[str, Any] = {
        "part": unit.part,
        "task_id": unit.task_id,
        "seed": unit.seed,
        "index": unit.index,
        "robot": unit.robot,
        "family": unit.family,
        "feasible": generated.feasible if generated is not None else None,
        "obstacles": len(task.obstacles) if task is not None else None,
        "waypoints": len(task.waypoints) if task is not None else None,
        "label": variant.label,
        "method": variant.method,
        "options": json.dumps(combo, sort_keys=True),
    }
    row.update({f"option_{name}": value for name, value in combo.items()})
    return row


def _plan_row(
    part: Part, generated: GeneratedTask, variant: Variant, combo: dict[str, Any]
) -> dict[str, Any]:
    options = {**part.options, **variant.options, **combo}
    t0 = time.perf_counter()
    clock = Deadline()
    try:
        with deadline(part.time_limit) as clock:
            traj = plan(generated.task, method=variant.method, **options)
            report = evaluate(traj, generated.task)
    except PlanTimeout as exc:
        return _fault("TIMEOUT", str(exc), time.perf_counter() - t0)
    except Exception as exc:  # one plan's fault becomes its row; the sweep goes on
        fault = f"{type(exc).__name__}: {exc}"
        if clock.expired:  # the alarm's PlanTimeout came out as another error (code that wraps them)
            message = f"the plan ran past the time limit of {part.time_limit} s (and then {fault})"
            return _fault("TIMEOUT", message, time.perf_counter() - t0)
        if isinstance(exc, SingularityError):
            return _fault("SINGULAR_START", str(exc), time.perf_counter() - t0)
        return _fault("ERROR", fault, time.perf_counter() - t0)
    return {
        "status": traj.status.name,
        "message": traj.message,
        "valid": bool(report.valid),
        "all_reached": bool(report.all_reached),
        "clearance": float(report.clearance),
        "self_clearance": float(report.self_clearance),
        "body_clearance": float(report.body_clearance),
        "penetrating_rows": int(report.penetrating_rows),
        "own_penetrating_rows": int(report.own_penetrating_rows),
        "joint_limit_violations": int(report.joint_limit_violations),
        "velocity_violations": int(report.velocity_violations),
        "speed_ratio": float(report.speed_ratio),
        "escapes": int(report.escapes),
        "steps": int(traj.steps),
        "product_tilt_max": report.product_tilt_max,
        "compute_time": float(traj.compute_time),
        "escape_time": float(traj.escape_time),
        "wall_time": time.perf_counter() - t0,
    }


def _fault(status: str, message: str, wall_time: float = 0.0) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(RESULT_COLUMNS)
    row.update(status=status, message=message, valid=False, compute_time=None, escape_time=None)
    row["wall_time"] = wall_time
    return row


@contextlib.contextmanager
def deadline(seconds: float | None) -> Iterator[Deadline]:
    """Raise :class:`PlanTimeout` in the block after ``seconds`` of wall time (``SIGALRM``; only in a
    process's main thread, which is where every back-end runs a unit; elsewhere unbounded). The
    :class:`Deadline` it yields says whether the time ran out, whatever the block then raised."""
    clock = Deadline()
    usable = seconds is not None and hasattr(signal, "setitimer")
    usable = usable and threading.current_thread() is threading.main_thread()
    if not usable:
        yield clock
        return

    def expire(signum: int, frame: Any) -> None:
        clock.expired = True
        raise PlanTimeout(f"the plan ran past the time limit of {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, float(seconds))  # type: ignore[arg-type]
    try:
        yield clock
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)

"""Whole-plan cost, side by side in one run: every shipped task with every registered method and
with ``mink.solve_ik`` (daqp, mink's own limits, :func:`qpmp.bench.mink_step`) as the step rule of
the same algorithm-M loop and ScLERP targets.

Rounds are interleaved (every task and rule once per round) so that machine noise hits them
alike; medians over rounds. Per plan the time is broken down (per step, µs): the step rule's
``step()`` and, inside it, the collision-distance queries (obstacles, own body and self) and the
QP solver calls; the loop around the rule (ScLERP targets, stop criteria, forward kinematics,
bookkeeping); and per plan (ms) the set-up before the first step, of which the IK posture targets,
and the escape. The breakdown wraps the plan's own objects with timers (a few hundred ns a call).

    qpmp bench --plans [--rounds 5]
"""

from __future__ import annotations

import collections
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import qpmp
from qpmp import summary
from qpmp._typing import Array
from qpmp.bench import MINK_DAQP, mink_step
from qpmp.methods import METHODS, POSTURE_CACHE
from qpmp.planners import StepRequest
from qpmp.planners.limits import CollisionRows, SelfCollisionRows
from qpmp.planners.loop import LoopOptions
from qpmp.planning import run_task
from qpmp.results import COMPARE_TASKS


class Stopwatch:
    """Seconds spent in wrapped callables, by label."""

    def __init__(self) -> None:
        self.seconds: collections.defaultdict[str, float] = collections.defaultdict(float)
        self.calls: collections.Counter[str] = collections.Counter()

    def wrap(self, function: Callable[..., Any], label: str) -> Callable[..., Any]:
        """``function`` timed under ``label``."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds[label] += time.perf_counter() - t0
                self.calls[label] += 1

        return timed


class _MinkRule:
    """mink.solve_ik as a step rule of the loop."""

    def __init__(self, task: qpmp.Task) -> None:
        settings = METHODS["qp"].options()
        self.step: Callable[[StepRequest], Array] = mink_step(
            task, "daqp", settings.d_safe, settings.d_influence
        )


QP_OBSTACLES_ONLY = "qp, obstacle rows only"
"""The QP rule without its own-body and self rows (``self_collision=False``): the rows mink's limits
have (joint position, velocity, robot against obstacles), for a like-for-like ratio."""
VARIANTS = {QP_OBSTACLES_ONLY: ("qp", {"self_collision": False})}


def timed_plan(task: qpmp.Task, method: str) -> dict[str, Any]:
    """Plan ``task`` with ``method`` (a registered one, one of :data:`VARIANTS`, or
    :data:`MINK_DAQP`) at its defaults; its status, steps and timing breakdown (seconds)."""
    clock = Stopwatch()
    rule: Any
    POSTURE_CACHE.clear()  # the set-up of a first plan: its IK posture targets computed, not reused
    t0 = time.perf_counter()
    if method == MINK_DAQP:
        loop_options, rule, ik = LoopOptions(), _MinkRule(task), 0.0
    else:
        name, options = VARIANTS.get(method, (method, {}))
        entry = METHODS[name]
        loop_options, rule_options = entry.parse(dict(options))
        rule, _ = entry.build(task, rule_options, loop_options)
        ik = float(getattr(rule, "ik_time", 0.0))
    setup = time.perf_counter() - t0
    rule.step = clock.wrap(rule.step, "step rule")
    stack = getattr(rule, "stack", None)
    for block in stack.row_blocks if stack is not None else []:
        rows = getattr(block, "collisions", None)
        if isinstance(rows, CollisionRows | SelfCollisionRows):
            cache = rows.cache  # the queries: the checkers, and the motion bounds that spare them
            cache.measure = clock.wrap(cache.measure, "collision")
            cache.poses = clock.wrap(cache.poses, "collision")
            cache.motion.fall = clock.wrap(cache.motion.fall, "collision")  # type: ignore[method-assign]
            if cache.lower is not None:
                cache.lower = clock.wrap(cache.lower, "collision")
    backend = getattr(rule, "backend", None)
    if backend is not None:
        backend.solve = clock.wrap(backend.solve, "solver")
    result = run_task(task, rule, loop_options)
    steps = len(result.q) - 1
    loop = result.compute_time - clock.seconds["step rule"] - result.escape_time
    return {
        "status": result.status.name,
        "steps": steps,
        "total": setup + result.compute_time,
        "per_step": (result.compute_time - result.escape_time) / steps,
        "step rule": clock.seconds["step rule"] / steps,
        "collision": clock.seconds["collision"] / steps,
        "solver": clock.seconds["solver"] / steps,
        "solver calls": clock.calls["solver"],
        "loop": loop / steps,
        "setup": setup,
        "ik": ik,
        "escape": result.escape_time,
    }


def measure(tasks: list[qpmp.Task], methods: list[str], rounds: int) -> dict[tuple[str, str], dict[str, Any]]:
    """Medians over ``rounds`` interleaved rounds of :func:`timed_plan` per (task, method)."""
    samples: dict[tuple[str, str], list[dict[str, Any]]] = collections.defaultdict(list)
    for _ in range(rounds):
        for task in tasks:
            for method in methods:
                samples[task.name, method].append(timed_plan(task, method))
    out = {}
    for key, runs in samples.items():
        statuses = {(r["status"], r["steps"]) for r in runs}
        if len(statuses) > 1:
            raise qpmp.QpmpError(f"{key}: plans differ between rounds: {sorted(statuses)}")
        out[key] = {
            k: (runs[0][k] if isinstance(runs[0][k], str) else float(np.median([r[k] for r in runs])))
            for k in runs[0]
        }
    return out


HEADER = [
    "task",
    "rule",
    "status",
    "steps",
    "plan (ms)",
    "per step (µs)",
    "step rule",
    "of which collision",
    "of which solver (calls)",
    "loop",
    "set-up (ms)",
    "of which IK",
    "escape (ms)",
    "per step / mink's",
]


def table_rows(results: dict[tuple[str, str], dict[str, Any]]) -> list[list[str]]:
    """:data:`HEADER` cells per (task, rule)."""
    out = []
    for (task, method), r in results.items():
        mink = results.get((task, MINK_DAQP))
        out.append(
            [
                task,
                method,
                r["status"],
                f"{r['steps']:.0f}",
                f"{r['total'] * 1e3:.0f}",
                f"{r['per_step'] * 1e6:.0f}",
                f"{r['step rule'] * 1e6:.0f}",
                f"{r['collision'] * 1e6:.0f}",
                f"{r['solver'] * 1e6:.0f} ({r['solver calls']:.0f})",
                f"{r['loop'] * 1e6:.0f}",
                f"{r['setup'] * 1e3:.0f}",
                f"{r['ik'] * 1e3:.0f}",
                f"{r['escape'] * 1e3:.0f}",
                "–" if mink is None else f"{r['per_step'] / mink['per_step']:.2f}",
            ]
        )
    return out


def targets(results: dict[tuple[str, str], dict[str, Any]]) -> str:
    """Issue 13's ratios: the QP plan against mink in the same loop on report_baxter, and every
    B-matrix plan's per-step time against its own step rule's."""
    qp, mink = results["report_baxter", "qp"], results["report_baxter", MINK_DAQP]
    bm = [r["per_step"] / r["step rule"] for (_, m), r in results.items() if m == "bmatrix"]
    alike = results.get(("report_baxter", QP_OBSTACLES_ONLY))
    return (
        f"Targets: report_baxter QP per step <= 0.5x mink's: {qp['per_step'] / mink['per_step']:.2f}"
        + (
            ""
            if alike is None
            else f" (with the rows mink's limits have, {QP_OBSTACLES_ONLY}: "
            f"{alike['per_step'] / mink['per_step']:.2f})"
        )
        + f";  B-matrix plan per step <= 1.5x its step rule: {min(bm):.2f}–{max(bm):.2f}"
    )


def run_plans(rounds: int, out: Path | None = None) -> int:
    """Print (and with ``out``, write as Markdown) the whole-plan table and the targets."""
    tasks = [qpmp.Task.load(name) for name in COMPARE_TASKS]
    methods = [*METHODS, *VARIANTS, MINK_DAQP]
    results = measure(tasks, methods, rounds)
    print(f"Whole plans, {rounds} interleaved rounds, medians\n")
    print(summary.table(HEADER, table_rows(results)))
    line = targets(results)
    print("\n" + line)
    if out is not None:
        machine = platform.processor() or platform.machine()
        intro = (
            f"`qpmp bench --plans --rounds {rounds}` on {machine}: every shipped task with every method and "
            "with mink.solve_ik + daqp (mink's ConfigurationLimit, VelocityLimit, CollisionAvoidanceLimit) "
            "as the step rule of the same loop; interleaved rounds, medians. Per step in µs: the plan "
            "(set-up and escape excluded), the step rule and inside it the collision queries and the QP "
            "solver calls, the loop around the rule; per plan in ms: the set-up (IK posture targets "
            "and checkers) and the escape."
        )
        out.write_text(f"{intro}\n\n{summary.markdown(HEADER, table_rows(results))}\n\n{line}.\n")
        print(f"wrote {out}")
    return 0

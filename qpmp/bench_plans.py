"""Whole-plan cost, side by side in one run: every shipped task with every registered method and
with ``mink.solve_ik`` (daqp, mink's own limits, :func:`qpmp.bench.mink_step`) as the step rule of
the same algorithm-M loop and ScLERP targets.

Rounds are interleaved (every task and rule once per round) so that machine noise hits them alike;
medians over rounds, and ratios taken within each round before their median. Per plan the time is
broken down (per step, µs): the step rule's ``step()`` and, inside it, the collision-distance
queries (obstacles, own body and self) and the QP solver calls; the loop around the rule (ScLERP
targets, stop criteria, forward kinematics, bookkeeping); and per plan (ms) the set-up before the
first step, of which the IK posture targets, and the escape. The breakdown wraps the plan's own
objects with timers, which cost the plan time of their own (about 3 µs a step for the step rule's
timer, more than the timer's own 0.4 µs a call: the plan runs slower around it). So each round plans
every task three times: without timers (the plan's cost), timing only the step rule (its share; the
loop is the rest), and timing the queries and solver calls inside the rule too (:func:`measure`). A
fourth run replays the plan's steps with a rule that only returns them (:func:`loop_alone`): the
loop's own cost, without the slowdown of running next to the rule that the loop column carries.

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
from qpmp.bench import MINK_DAQP, MINK_OWN, mink_step
from qpmp.methods import METHODS, POSTURE_CACHE
from qpmp.planners import StepRequest
from qpmp.planners.limits import CollisionRows, SelfCollisionRows
from qpmp.planners.loop import LoopOptions, Status, StepFailed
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
    """mink.solve_ik as a step rule of the loop (with ``own_body``, :data:`qpmp.bench.MINK_OWN`)."""

    def __init__(self, task: qpmp.Task, own_body: bool = False) -> None:
        settings = METHODS["qp"].options()
        self.step: Callable[[StepRequest], Array] = mink_step(
            task, "daqp", settings.d_safe, settings.d_influence, settings.d_safe_self if own_body else None
        )


QP_OBSTACLES_ONLY = "qp, obstacle rows only"
"""The QP rule without its own-body and self rows (``self_collision=False``): the rows mink's limits
have (joint position, velocity, robot against obstacles), for a like-for-like ratio."""
QP_JOINT_ROWS_ONLY = "qp, joint rows only (no obstacles)"
"""The QP rule with no collision rows at all (``self_collision=False``, the task without its
obstacles): the loop, the objective and the joint rows, the floor under every collision check."""
VARIANTS = {
    QP_OBSTACLES_ONLY: ("qp", {"self_collision": False}),
    QP_JOINT_ROWS_ONLY: ("qp", {"self_collision": False}),
}
WITHOUT_OBSTACLES = {QP_JOINT_ROWS_ONLY}  # variants planned on the task without its obstacles


def planned_task(task: qpmp.Task, method: str) -> qpmp.Task:
    """The task ``method`` (a method or a variant's label) plans: ``task``, or for the variants of
    :data:`WITHOUT_OBSTACLES` the same task with no obstacle."""
    return task.with_obstacles([]) if method in WITHOUT_OBSTACLES else task


class _Replay:
    """A step rule that returns, in order, the steps another run's rule took, and then ends the plan
    with that run's ``status`` (which the rule raised, if the loop did not end the plan first)."""

    def __init__(self, steps: list[Array], status: Status) -> None:
        self._steps = iter(steps)
        self._status = status

    def step(self, request: StepRequest) -> Array:
        dtheta = next(self._steps, None)
        if dtheta is None:
            raise StepFailed(self._status, "the replayed steps end here")
        return dtheta


TIMERS = ("none", "rule", "inside")
"""What :func:`timed_plan` times: nothing (the plan's own cost), the step rule's ``step()`` (its
share against the loop's), or also the collision queries and solver calls inside it."""


def timed_plan(
    task: qpmp.Task, method: str, timers: str = "inside", record: list[Array] | None = None
) -> dict[str, Any]:
    """Plan ``task`` with ``method`` (a registered one, one of :data:`VARIANTS`, :data:`MINK_DAQP` or
    :data:`MINK_OWN`) at its defaults; its status, steps and timing breakdown (seconds) with the
    ``timers`` of :data:`TIMERS`. Every timer costs the plan time of its own (about 3 µs a step for
    the step rule's), so a plan's cost is read without them and a share with the fewest that
    measure it (:func:`measure`). With ``record``, the rule's steps are appended to it."""
    if timers not in TIMERS:
        raise ValueError(f"timers must be one of {TIMERS}, not {timers!r}")
    clock = Stopwatch()
    rule: Any
    POSTURE_CACHE.clear()  # the set-up of a first plan: its IK posture targets computed, not reused
    t0 = time.perf_counter()
    if method in (MINK_DAQP, MINK_OWN):
        loop_options, rule, ik = LoopOptions(), _MinkRule(task, own_body=method == MINK_OWN), 0.0
    else:
        name, options = VARIANTS.get(method, (method, {}))
        entry = METHODS[name]
        loop_options, rule_options = entry.parse(dict(options))
        rule, _ = entry.build(task, rule_options, loop_options)
        ik = float(getattr(rule, "ik_time", 0.0))
    setup = time.perf_counter() - t0
    if timers != "none":
        rule.step = clock.wrap(rule.step, "step rule")
    if record is not None:
        rule.step = _recording(rule.step, record)
    inside = _time_inside(rule, clock) if timers == "inside" else _has_inside(rule)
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
        "escapes": len(result.escapes),
        "inside": inside,
    }


def _recording(step: Callable[[StepRequest], Array], steps: list[Array]) -> Callable[[StepRequest], Array]:
    def recorded(request: StepRequest) -> Array:
        dtheta = step(request)
        steps.append(dtheta)
        return dtheta

    return recorded


def loop_alone(task: qpmp.Task, steps: list[Array], status: str) -> dict[str, Any]:
    """The loop's own cost: ``task`` planned at the loop's defaults with a rule that returns
    ``steps`` (another run's, without an escape, that ended with ``status``) in order; its status,
    steps and seconds a step."""
    result = run_task(task, _Replay(steps, Status[status]), LoopOptions())
    count = len(result.q) - 1
    return {"status": result.status.name, "steps": count, "per_step": result.compute_time / count}


def _collision_caches(rule: Any) -> list[Any]:
    """The distance caches of ``rule``'s collision blocks (none for a rule without a block stack)."""
    stack = getattr(rule, "stack", None)
    blocks = stack.row_blocks if stack is not None else []
    rows = [getattr(block, "collisions", None) for block in blocks]
    return [r.cache for r in rows if isinstance(r, CollisionRows | SelfCollisionRows)]


def _has_inside(rule: Any) -> bool:
    """Whether ``rule`` has collision queries or solver calls to time."""
    return bool(_collision_caches(rule)) or getattr(rule, "backend", None) is not None


def _time_inside(rule: Any, clock: Stopwatch) -> bool:
    """Wrap ``rule``'s collision queries (the checkers, and the motion bounds that spare them) and
    solver calls with ``clock``; whether there were any."""
    for cache in _collision_caches(rule):
        cache.measure = clock.wrap(cache.measure, "collision")
        cache.poses = clock.wrap(cache.poses, "collision")
        cache.motion.fall = clock.wrap(cache.motion.fall, "collision")
        if cache.lower is not None:
            cache.lower = clock.wrap(cache.lower, "collision")
    backend = getattr(rule, "backend", None)
    if backend is not None:
        backend.solve = clock.wrap(backend.solve, "solver")
    return _has_inside(rule)


def measure(tasks: list[qpmp.Task], methods: list[str], rounds: int) -> dict[tuple[str, str], dict[str, Any]]:
    """Medians over ``rounds`` interleaved rounds per (task, method): the plan's cost (per step,
    set-up, IK, escape) from a run without timers, the step rule's share (and the loop's, the
    rest) from a run that times only the rule, and the collision queries and solver calls from a
    run that times them too (only for rules that have them). Ratios are taken within each round,
    then their median: the plan per step to its rule's (``"plan / rule"``) and to mink's plan of the
    same task (``"to mink"``, ``"to mink own"``: :data:`MINK_DAQP`, :data:`MINK_OWN`; NaN without
    it). An untimed plan of the same task and method goes first, so that each of these runs follows
    the same plan (the first run after another task's plan was a few µs a step slower)."""
    samples: dict[tuple[str, str], list[dict[str, Any]]] = collections.defaultdict(list)
    for _ in range(rounds):
        for listed in tasks:
            for method in methods:
                task = planned_task(listed, method)
                steps: list[Array] = []
                warm = timed_plan(task, method, "none", steps)  # every timed plan follows the same plan
                plain = timed_plan(task, method, "none")
                ruled = timed_plan(task, method, "rule")
                runs = [plain, ruled]
                sample = {**plain, "step rule": ruled["step rule"]}
                sample["loop"] = plain["per_step"] - ruled["step rule"]
                sample["plan / rule"] = plain["per_step"] / ruled["step rule"]
                if plain["inside"]:
                    inside = timed_plan(task, method, "inside")
                    runs.append(inside)
                    sample.update({k: inside[k] for k in ("collision", "solver", "solver calls")})
                sample["loop alone"] = np.nan  # an escape's configurations are not the rule's steps
                if warm["escapes"] == 0:
                    replayed = loop_alone(task, steps, warm["status"])
                    runs.append(replayed)
                    sample["loop alone"] = replayed["per_step"]
                plans = {(r["status"], r["steps"]) for r in runs}
                if len(plans) > 1:
                    raise qpmp.QpmpError(f"{task.name}, {method}: the timed runs differ: {sorted(plans)}")
                samples[task.name, method].append(sample)
    for (task_name, _), runs in samples.items():  # ratios within each round: its noise cancels
        for mink, field in ((MINK_DAQP, "to mink"), (MINK_OWN, "to mink own")):
            reference = samples.get((task_name, mink))
            for k, run in enumerate(runs):
                run[field] = run["per_step"] / reference[k]["per_step"] if reference else np.nan
    out = {}
    for key, runs in samples.items():
        statuses = {(r["status"], r["steps"]) for r in runs}
        if len(statuses) > 1:
            raise qpmp.QpmpError(f"{key}: plans differ between rounds: {sorted(statuses)}")
        out[key] = {
            k: (runs[0][k] if isinstance(runs[0][k], str | bool) else float(np.median([r[k] for r in runs])))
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
    "loop alone",
    "set-up (ms)",
    "of which IK",
    "escape (ms)",
    "per step / mink's",
]


def table_rows(results: dict[tuple[str, str], dict[str, Any]]) -> list[list[str]]:
    """:data:`HEADER` cells per (task, rule)."""
    out = []
    for (task, method), r in results.items():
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
                "–" if np.isnan(r["loop alone"]) else f"{r['loop alone'] * 1e6:.0f}",
                f"{r['setup'] * 1e3:.0f}",
                f"{r['ik'] * 1e3:.0f}",
                f"{r['escape'] * 1e3:.0f}",
                "–" if np.isnan(r["to mink"]) else f"{r['to mink']:.2f}",
            ]
        )
    return out


def targets(results: dict[tuple[str, str], dict[str, Any]]) -> str:
    """Issue 13's ratios (medians of the ratios within each round): the QP plan against mink in the
    same loop on report_baxter, and every B-matrix plan's per-step time against its own step rule's."""
    qp = results["report_baxter", "qp"]
    bm = [r["plan / rule"] for (_, m), r in results.items() if m == "bmatrix"]
    alike = []  # like for like: the QP with mink's rows, and mink with the QP's pairs
    if ("report_baxter", QP_OBSTACLES_ONLY) in results:
        rows_only = results["report_baxter", QP_OBSTACLES_ONLY]["to mink"]
        alike.append(f"with the rows mink's limits have, {QP_OBSTACLES_ONLY}: {rows_only:.2f}")
    if not np.isnan(qp["to mink own"]):
        alike.append(f"against {MINK_OWN}: {qp['to mink own']:.2f}")
    if ("report_baxter", QP_JOINT_ROWS_ONLY) in results:
        floor = results["report_baxter", QP_JOINT_ROWS_ONLY]["to mink"]
        alike.append(f"with no collision rows at all, {QP_JOINT_ROWS_ONLY}: {floor:.2f}")
    return (
        f"Targets: report_baxter QP per step <= 0.5x mink's: {qp['to mink']:.2f}"
        + (f" ({'; '.join(alike)})" if alike else "")
        + f";  B-matrix plan per step <= 1.5x its step rule: {min(bm):.2f}–{max(bm):.2f}"
    )


def run_plans(rounds: int, out: Path | None = None) -> int:
    """Print (and with ``out``, write as Markdown) the whole-plan table and the targets."""
    tasks = [qpmp.Task.load(name) for name in COMPARE_TASKS]
    methods = [*METHODS, *VARIANTS, MINK_DAQP, MINK_OWN]
    results = measure(tasks, methods, rounds)
    print(f"Whole plans, {rounds} interleaved rounds, medians\n")
    print(summary.table(HEADER, table_rows(results)))
    line = targets(results)
    print("\n" + line)
    if out is not None:
        machine = platform.processor() or platform.machine()
        intro = (
            f"`qpmp bench --plans --rounds {rounds}` on {machine}: every shipped task with every method and "
            "with mink.solve_ik + daqp (mink's ConfigurationLimit, VelocityLimit, CollisionAvoidanceLimit "
            f"on the arm against the obstacles; `{MINK_OWN}`: also on the own-body and self pairs the "
            "QP checks, without a carried product) as the step rule of the same loop; interleaved rounds, "
            "medians, every timed plan after an "
            "untimed one of the same task and method. Per step in µs: the plan "
            "(set-up and escape excluded; planned without timers), the step rule (timed alone) and "
            "inside it the collision queries and the QP solver calls (timed in a third plan), the loop "
            "around the rule (the plan less the rule) and the loop alone (the plan's steps replayed by "
            "a rule that only returns them; not for plans that escape); per plan in ms: the set-up (IK "
            "posture targets and checkers) and the escape. Ratios (the last column, the targets) are the "
            f"medians of the ratios within each round. `{QP_JOINT_ROWS_ONLY}` plans the task without its "
            "obstacles and without own-body rows: no collision work at all, the floor under the QP rows."
        )
        out.write_text(f"{intro}\n\n{summary.markdown(HEADER, table_rows(results))}\n\n{line}.\n")
        print(f"wrote {out}")
    return 0

"""Per-step cost of the step rules, side by side in one run, on the Baxter report task.

Every rule is timed on the same states (configurations along the QP plan of report_baxter, with
the ScLERP target algorithm M would give there), the same robot, scene and limits:

* every registered method's default step rule (:data:`qpmp.methods.METHODS`: the report's
  B-matrix step; the QP step, unconstrained least squares when no row binds, else the persistent
  OSQP workspace), and each method's ``bench_variants`` (the QP with the solver called every
  step: persistent OSQP; qpsolvers' osqp, daqp, proxqp);
* ``mink.solve_ik`` with mink's own ``CollisionAvoidanceLimit``, ``ConfigurationLimit`` and
  ``VelocityLimit`` (daqp, osqp) and a ``FrameTask`` on the tool at the same target; with daqp
  also with a second ``CollisionAvoidanceLimit`` on the own-body and self pairs the QP step checks
  (:data:`MINK_OWN`);

then the default QP step against the number of boxes (3, 10, 30, 100), and a copy of it whose OSQP
calls are timed (on the binding steps: the part of their time no collision work can save). The
rules take turns on every run of CHUNK_STATES states, so that machine noise hits every rule alike;
medians and 95th percentiles; ratios to mink + daqp.

    qpmp bench [--rounds 5] [--states 200]        # or: python experiments/bench_step.py

Solvers that are not installed (the ``solvers`` extra: proxsuite) are left out with a note.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
from numpy.typing import NDArray
from qpsolvers.warnings import SparseConversionWarning

import qpmp
from qpmp import summary
from qpmp._options import at_least
from qpmp._typing import Array
from qpmp.errors import OptionError
from qpmp.methods import METHODS, Method
from qpmp.planners import StepRequest
from qpmp.planners.loop import StepRule
from qpmp.planners.qp import QpStep
from qpmp.planning import run_task
from qpmp.self_collision import collision_pairs

# the rules the targets are measured against
BMATRIX = "bmatrix"
QP_DEFAULT = "qp"
MINK_DAQP = "mink.solve_ik + daqp"
MINK_OWN = "mink.solve_ik + daqp, own body too"
"""mink checking every pair the QP step checks: its obstacle limit and one more for the arm's own
body and itself (:func:`mink_step` with ``d_safe_self``), for a like-for-like ratio."""
SCALING_METHOD = "qp"  # whose default step is timed against the number of boxes
SOLVER_TIMED = "qp, its OSQP calls timed"  # (not a row of the table: see :func:`solver_timed_step`)
CHUNK_STATES = 25  # states each rule takes in turn (:func:`measure`)


def requests(task: qpmp.Task, count: int) -> tuple[list[StepRequest], NDArray[np.bool_]]:
    """``count`` consecutive requests of the default QP plan of ``task`` (from its middle; all if 0),
    exactly as algorithm M made them (via passes included), and which of them the plan's QP step
    solved with its back-end (a row bound). From the plan's start they chain as in the plan (each
    step leads to the next request's joints), so that the QP step's distance cache works as it
    does there."""
    entry = METHODS[QP_DEFAULT]
    loop, options = entry.parse({})
    rule, _ = entry.build(task, options, loop)
    made: list[StepRequest] = []
    solved: list[bool] = []
    if not isinstance(rule, QpStep):
        raise qpmp.QpmpError(f"the {QP_DEFAULT!r} method's rule is a {type(rule).__name__}, not a QpStep")
    step, backend = rule.step, rule.backend
    solve = backend.solve

    def record(request: StepRequest) -> Array:
        made.append(request)
        solved.append(False)
        return step(request)

    def flag(*args: Any, **kwargs: Any) -> Array:
        solved[-1] = True
        return solve(*args, **kwargs)

    rule.step = record  # type: ignore[method-assign]
    backend.solve = flag  # type: ignore[method-assign]
    run_task(task, rule, loop)
    first = max(0, (len(made) - count) // 2) if count else 0
    last = first + count if count else len(made)
    return made[first:last], np.array(solved[first:last], dtype=bool)


def rule_step(method: Method, task: qpmp.Task, **options: object) -> Callable[[StepRequest], Array]:
    """The step of ``method``'s rule for ``task`` with ``options`` (the registry's builder)."""
    loop_options, rule_options = method.parse(options)
    rule: StepRule = method.build(task, rule_options, loop_options)[0]
    return rule.step


def solver_timed_step(method: Method, task: qpmp.Task) -> tuple[Callable[[StepRequest], Array], list[float]]:
    """``method``'s default step rule for ``task`` (a :class:`QpStep`), and the seconds its back-end
    calls (OSQP's update and solve) take within each step, one entry a step, appended as it runs."""
    loop_options, rule_options = method.parse({})
    rule = method.build(task, rule_options, loop_options)[0]
    if not isinstance(rule, QpStep):
        raise qpmp.QpmpError(f"the {method.name!r} method's rule is a {type(rule).__name__}, not a QpStep")
    step, solve = rule.step, rule.backend.solve
    spent: list[float] = []

    def timed_solve(*args: Any, **kwargs: Any) -> Array:
        start = time.perf_counter()
        try:
            return solve(*args, **kwargs)
        finally:
            spent[-1] += time.perf_counter() - start

    def timed_step(request: StepRequest) -> Array:
        spent.append(0.0)
        return step(request)

    rule.backend.solve = timed_solve  # type: ignore[method-assign]
    return timed_step, spent


def mink_limits(
    task: qpmp.Task, d_safe: float, d_influence: float, d_safe_self: float | None = None
) -> tuple[mujoco.MjModel, list[mink.Limit]]:
    """The scene's MuJoCo model and mink's own limits on it: joint position (2 cm from the limits)
    and velocity, a ``CollisionAvoidanceLimit`` of the arm's moving geoms against the obstacles, and
    with ``d_safe_self`` a second one on every own-body and self pair the QP step checks
    (:func:`qpmp.self_collision.collision_pairs`, the model's allowed-collision list) at that safety
    distance. mink carries no product."""
    robot = task.robot
    model, obstacle_ids = qpmp.scene_model(robot, task.obstacles)
    geom_ids = [model.geom(g.name).id for g in robot.collision_geoms]
    moving = [i for i, g in zip(geom_ids, robot.collision_geoms, strict=True) if not g.static]
    own = (
        [([geom_ids[a]], [geom_ids[b]]) for a, b in collision_pairs(robot)] if d_safe_self is not None else []
    )
    # mink pairs only geoms that pass contype/conaffinity
    for g in [*(geom_ids if own else moving), *obstacle_ids]:
        model.geom_contype[g] = model.geom_conaffinity[g] = 1
    velocity = {name: float(v) for name, v in zip(robot.joint_names, robot.velocity_limit, strict=True)}
    limits: list[mink.Limit] = [
        mink.ConfigurationLimit(model, min_distance_from_limits=0.02),
        mink.VelocityLimit(model, velocity),
        mink.CollisionAvoidanceLimit(
            model,
            geom_pairs=[(moving, obstacle_ids)],
            minimum_distance_from_collisions=d_safe,
            collision_detection_distance=d_influence,
        ),
    ]
    if d_safe_self is not None:
        own_limit = mink.CollisionAvoidanceLimit(
            model,
            geom_pairs=own,
            minimum_distance_from_collisions=d_safe_self,
            collision_detection_distance=d_influence,
        )
        if len(own_limit.geom_id_pairs) != len(own):
            raise qpmp.QpmpError(
                f"mink keeps {len(own_limit.geom_id_pairs)} of the {len(own)} own-body and self pairs"
            )
        limits.append(own_limit)
    return model, limits


def mink_step(
    task: qpmp.Task,
    solver: str,
    d_safe: float,
    d_influence: float,
    d_safe_self: float | None = None,
) -> Callable[[StepRequest], Array]:
    """A step of mink.solve_ik with :func:`mink_limits` (``d_safe_self``: the own-body and self
    pairs too) and a ``FrameTask`` on the tool at the request's target."""
    model, limits = mink_limits(task, d_safe, d_influence, d_safe_self)
    configuration = mink.Configuration(model)
    frame = mink.FrameTask("tool", "site", position_cost=1.0, orientation_cost=1.0)

    def step(request: StepRequest) -> Array:
        configuration.update(q=request.q)
        frame.set_target(mink.SE3.from_matrix(request.target))
        v = mink.solve_ik(configuration, [frame], request.dt, solver=solver, damping=1e-4, limits=limits)
        return np.asarray(v * request.dt)

    return step


def scattered_boxes(
    count: int, rng: np.random.Generator, robot: qpmp.Robot, states: Sequence[StepRequest]
) -> list[qpmp.Box]:
    """``count`` 5–15 cm boxes around the workspace, each at least 0.15 m from the arm in every state."""
    boxes: list[qpmp.Box] = []
    for _ in range(100 * count):
        if len(boxes) == count:
            break
        box = qpmp.Box(rng.uniform([-1.2, -0.6, -0.4], [1.4, 1.8, 1.4]), rng.uniform(0.05, 0.15, 3))
        checker = qpmp.CollisionChecker(robot, [box])
        if all(checker.distances(s.q, max_distance=0.15).min_distance() >= 0.15 for s in states[::10]):
            boxes.append(qpmp.Box(box.center, box.size, name=f"scatter{len(boxes)}"))
    if len(boxes) < count:
        raise qpmp.QpmpError(f"placed only {len(boxes)} of {count} boxes clear of the arm")
    return boxes


def measure(
    rules: dict[str, Callable[[StepRequest], Array]], states: Sequence[StepRequest], rounds: int
) -> dict[str, Array]:
    """Microseconds of every rule's step on every state (rounds × states, in order), interleaved in
    runs of CHUNK_STATES states: every rule takes the same run of states before the next run, so a
    burst of load on the shared machine (seconds) hits every rule alike, while each rule still
    sees the states in order (its caches and warm starts work as in a plan)."""
    samples: dict[str, list[float]] = {name: [] for name in rules}
    for _ in range(rounds):
        for start in range(0, len(states), CHUNK_STATES):
            chunk = states[start : start + CHUNK_STATES]
            for name, step in rules.items():
                for request in chunk:
                    t0 = time.perf_counter()
                    step(request)
                    samples[name].append(time.perf_counter() - t0)
    return {name: np.array(values) * 1e6 for name, values in samples.items()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The benchmark's command-line options (shared by ``qpmp bench``)."""
    parser.add_argument("--rounds", type=at_least(1), default=5, help="interleaved rounds (default 5)")
    parser.add_argument(
        "--states", type=at_least(0), default=200, help="consecutive states (0: the whole plan)"
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the tables as Markdown here")
    parser.add_argument(
        "--plans", action="store_true", help="whole plans instead: every shipped task, method and mink"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its tables."""
    # qpsolvers' osqp turns the dense box rows into sparse ones and says so at every call
    warnings.filterwarnings("ignore", category=SparseConversionWarning)
    task = qpmp.Task.load("report_baxter")
    # without its product: mink carries none, so every rule here checks the same bodies
    task = qpmp.Task(task.robot, task.start, task.waypoints, task.obstacles, task.name, task.waypoint_names)
    states, binding = requests(task, args.states)
    rules: dict[str, Callable[[StepRequest], Array]] = {}
    for method in METHODS.values():
        rules[method.name] = rule_step(method, task)
        for label, options in method.bench_variants.items():
            try:
                rules[f"{method.name}, {label}"] = rule_step(method, task, **options)
            except OptionError as exc:
                print(f"({method.name}, {label}: left out, {exc}; pip install 'qpmp[solvers]')")
    collision = METHODS[SCALING_METHOD].options()
    rules[MINK_DAQP] = mink_step(task, "daqp", collision.d_safe, collision.d_influence)
    rules["mink.solve_ik + osqp"] = mink_step(task, "osqp", collision.d_safe, collision.d_influence)
    rules[MINK_OWN] = mink_step(task, "daqp", collision.d_safe, collision.d_influence, collision.d_safe_self)
    # the obstacle-count runs share the interleaved rounds, so the same noise hits them all
    extra = scattered_boxes(97, np.random.default_rng(0), task.robot, states)
    counts = (3, 10, 30, 100)
    for count in counts:
        boxes = [*task.obstacles, *extra[: count - 3]]
        scene = task.with_obstacles(boxes)
        rules[f"{SCALING_METHOD}, {count} boxes"] = rule_step(METHODS[SCALING_METHOD], scene)
    # a copy of the default QP step whose OSQP calls are timed (apart: the timer costs a little)
    rules[SOLVER_TIMED], spent = solver_timed_step(METHODS[QP_DEFAULT], task)
    times = measure(rules, states, args.rounds)
    del times[SOLVER_TIMED]
    scaling = {count: float(np.median(times.pop(f"{SCALING_METHOD}, {count} boxes"))) for count in counts}
    reference = float(np.median(times[MINK_DAQP]))
    header = ["step rule", "median (µs)", "p95 (µs)", "ratio to mink+daqp"]
    rows = [
        [name, f"{np.median(t):.0f}", f"{np.percentile(t, 95):.0f}", f"{np.median(t) / reference:.2f}"]
        for name, t in times.items()
    ]
    print(f"Baxter report task, {len(states)} states x {args.rounds} rounds, 3 workbench boxes\n")
    print(summary.table(header, rows))

    scale_header = ["boxes", "median (µs)", "ratio to 3 boxes"]
    scale_rows = [[str(k), f"{v:.0f}", f"{v / scaling[3]:.2f}"] for k, v in scaling.items()]
    print(f"\n{SCALING_METHOD} default step against the number of boxes (median µs):")
    print(summary.table(scale_header, scale_rows))
    qp_med = float(np.median(times[QP_DEFAULT]))
    bm_med = float(np.median(times[BMATRIX]))
    own_med = float(np.median(times[MINK_OWN]))
    solver_steps = times[QP_DEFAULT].reshape(args.rounds, len(states))[:, binding].ravel()
    binding_note = (
        f"The default QP step's {int(binding.sum())} binding steps (those where the plan called its "
        f"OSQP workspace): median {np.median(solver_steps):.0f} µs, "
        f"p95 {np.percentile(solver_steps, 95):.0f} µs."
        if binding.any()
        else "No step of the plan called the QP step's OSQP workspace."
    )
    binding_p95 = float(np.percentile(solver_steps, 95)) if binding.any() else float("nan")
    if binding.any():
        osqp = (np.array(spent) * 1e6).reshape(args.rounds, len(states))[:, binding].ravel()
        osqp_p95 = float(np.percentile(osqp, 95))
        binding_note += (
            f" Of which the OSQP calls alone (the workspace's update and solve; timed in a copy of the "
            f"rule): median {np.median(osqp):.0f} µs, p95 {osqp_p95:.0f} µs, {osqp_p95 / reference:.2f} "
            "of mink+daqp's median (the floor under the binding-step target, as long as OSQP is the "
            "solver of record)."
        )
    targets = (
        f"Targets: QP <= 0.5x mink+daqp: {qp_med / reference:.2f};  QP <= 3x B-matrix: "
        f"{qp_med / bm_med:.2f};  100 boxes <= 3x 3 boxes: {scaling[100] / scaling[3]:.2f};  "
        f"QP binding steps' p95 <= 1.5x mink+daqp's median: {binding_p95 / reference:.2f}"
    )
    alike = (
        f"Against {MINK_OWN} (the same pairs as the QP step): QP {qp_med / own_med:.2f}, "
        f"binding steps' p95 {binding_p95 / own_med:.2f} of its median"
    )
    print("\n" + binding_note)
    print(targets)
    print(alike)
    if args.out is not None:
        machine = platform.processor() or platform.machine()
        intro = (
            f"`qpmp bench --rounds {args.rounds} --states {args.states}` on {machine} "
            f"({len(states)} consecutive states of the Baxter report task's QP plan, {args.rounds} "
            f"rounds, the rules taking turns on every run of {CHUNK_STATES} states; medians and 95th "
            "percentiles in µs). Rows are the registered methods' "
            "default step rules and their variants. The default QP step (`qp`) takes the "
            "closed-form minimiser when it satisfies every row and calls the persistent OSQP "
            "workspace otherwise (near the workbench; its binding steps are timed apart below). "
            "Its rows include the "
            f"arm's {len(collision_pairs(task.robot))} own-body and self pairs, which mink's rule does "
            f"not check (`{MINK_OWN}` checks them too); `self_collision=False` leaves them out of the QP."
        )
        scale_intro = (
            "The default QP step against the number of boxes (the workbench plus boxes scattered at "
            "least 0.15 m from the arm):"
        )
        args.out.write_text(
            f"{intro}\n\n{summary.markdown(header, rows)}\n\n{scale_intro}\n\n"
            f"{summary.markdown(scale_header, scale_rows)}\n\n{binding_note}\n\n{targets}.\n\n{alike}.\n"
        )
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

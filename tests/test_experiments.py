"""The experiment scripts run (small sizes; the full runs' figures are in docs/results.md)."""

from __future__ import annotations

import itertools
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import mink
import numpy as np
import pytest

import qpmp
from qpmp import bench_plans
from qpmp.bench import CHUNK_STATES, MINK_DAQP, MINK_OWN, measure, mink_limits, requests, solver_timed_step
from qpmp.bench_plans import TIMERS, loop_alone, timed_plan
from qpmp.methods import METHODS
from qpmp.planners.qp import QpStep
from qpmp.planning import run_task
from qpmp.self_collision import SelfCollisionChecker, collision_pairs

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd)


def test_bench_prints_ratios() -> None:
    result = run("-m", "qpmp", "bench", "--rounds", "1", "--states", "0")  # (the whole plan: binding steps)
    assert result.returncode == 0, result.stderr
    for text in (*qpmp.METHODS, MINK_OWN, "ratio to mink+daqp", "100", "Targets:", "the same pairs"):
        assert text in result.stdout
    assert "binding steps" in result.stdout and "OSQP calls alone" in result.stdout
    assert "qp, persistent OSQP every step" in result.stdout  # the registry's bench variants


def test_bench_rules_take_turns_on_short_runs_of_states() -> None:
    """Each rule steps through every state in order, once a round, and no rule runs more than
    CHUNK_STATES states before the other has taken the same ones (a burst of load hits both)."""
    calls: list[tuple[str, int]] = []
    states = list(range(2 * CHUNK_STATES + 7))
    rules = {name: (lambda r, name=name: calls.append((name, r))) for name in ("a", "b")}
    times = measure(rules, states, rounds=2)  # type: ignore[arg-type]
    for name in rules:
        assert [r for n, r in calls if n == name] == states * 2
        assert times[name].shape == (2 * len(states),) and np.all(times[name] > 0.0)
    runs = [len(list(group)) for _, group in itertools.groupby(n for n, _ in calls)]
    assert max(runs) == CHUNK_STATES and len(runs) == 2 * 2 * 3


def test_bench_flags_the_requests_the_plan_solved_with_osqp() -> None:
    """bench.requests marks as binding exactly as many requests as the plan's OSQP workspace counts
    solves, and the requests chain as the plan's steps did."""
    task = qpmp.Task.load("report_elbow")
    states, binding = requests(task, 0)
    loop, options = METHODS["qp"].parse({})
    rule, _ = METHODS["qp"].build(task, options, loop)
    assert isinstance(rule, QpStep)
    result = run_task(task, rule, loop)
    workspace = rule.backend.primary  # type: ignore[attr-defined]
    assert len(states) == len(binding) == len(result.q) - 1
    assert 0 < binding.sum() == workspace.solves + rule.backend.fallbacks  # type: ignore[attr-defined]
    np.testing.assert_array_equal(np.array([s.q for s in states]), result.q[:-1])


def test_bench_times_the_osqp_calls_of_the_binding_steps_only() -> None:
    """bench.solver_timed_step: replaying a plan's requests, one entry a step, positive exactly on
    the steps the plan solved with OSQP and below the whole step's time there."""
    task = qpmp.Task.load("report_elbow")
    states, binding = requests(task, 0)
    step, spent = solver_timed_step(METHODS["qp"], task)
    whole = []
    for request in states:
        start = time.perf_counter()
        step(request)
        whole.append(time.perf_counter() - start)
    spent_arr, whole_arr = np.array(spent), np.array(whole)
    assert len(spent_arr) == len(states)
    np.testing.assert_array_equal(spent_arr > 0.0, binding)
    assert np.all(spent_arr[binding] < whole_arr[binding])


def test_minks_own_body_limit_holds_the_qp_steps_pairs_at_mujocos_distances() -> None:
    """The bench's like-for-like mink rule (MINK_OWN) has one own-body row per pair the QP step
    checks, and at configurations of the QP plan its active rows are exactly the pairs our checker
    finds within the influence distance, at the distances MuJoCo's mj_geomDistance gives
    (read back from mink's bound h = ξ (d - d_s) / dt)."""
    task = qpmp.Task.load("report_baxter")
    options = METHODS["qp"].options()
    d_i = options.d_influence
    model, limits = mink_limits(task, options.d_safe, d_i, options.d_safe_self)
    own = limits[-1]
    assert isinstance(own, mink.CollisionAvoidanceLimit)
    robot = task.robot
    ids = [model.geom(g.name).id for g in robot.collision_geoms]
    index = {tuple(sorted((ids[a], ids[b]))): k for k, (a, b) in enumerate(collision_pairs(robot))}
    assert sorted(index) == sorted(tuple(sorted(p)) for p in own.geom_id_pairs)
    checker = SelfCollisionChecker(robot)
    configuration = mink.Configuration(model)
    traj = qpmp.plan(task, method="qp")
    dt, compared = 0.01, 0
    for q in traj.q[::40]:
        ours = checker.distances(q, max_distance=d_i)
        configuration.update(q=q)
        h = own.compute_qp_inequalities(configuration, dt).h
        assert h is not None
        rows = np.flatnonzero(np.isfinite(h))
        theirs = {index[tuple(sorted(own.geom_id_pairs[r]))]: h[r] for r in rows}
        near = set(np.flatnonzero(ours.exact & (ours.distance < d_i)).tolist())
        edge = set(np.flatnonzero(np.abs(ours.distance - d_i) < 1e-6).tolist())
        assert set(theirs) - edge == near - edge, q
        for k, bound in theirs.items():
            d = ours.distance[k]
            if d > options.d_safe_self:
                assert bound * dt / own.gain + options.d_safe_self == pytest.approx(d, abs=1e-5)
        compared += len(theirs)
    assert compared > 20  # the plan passes near the body: the comparison bites


def test_step_size_study_small_grid(tmp_path: Path) -> None:
    result = run(
        str(ROOT / "experiments" / "step_size_study.py"),
        "--out",
        str(tmp_path),
        "--taus",
        "0.05",
        "--betas",
        "1.0",
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "step_size_study.png").is_file() and (tmp_path / "step_size_study.csv").is_file()
    assert "report_baxter" in result.stdout and "qp" in result.stdout


def test_bench_plans_prints_the_breakdown_and_targets() -> None:
    result = run("-m", "qpmp", "bench", "--plans", "--rounds", "1")
    assert result.returncode == 0, result.stderr
    for text in (
        "report_baxter_direct",
        "mink.solve_ik + daqp",
        "qp, obstacle rows only",
        "with the rows mink's limits have",
        f"against {MINK_OWN}",
        "with no collision rows at all, qp, joint rows only (no obstacles)",
        "of which collision",
        "Targets:",
        "B-matrix plan",
    ):
        assert text in result.stdout


def test_the_floor_variant_plans_the_task_without_obstacles() -> None:
    """Only the joint-rows-only variant plans the task without its obstacles, and its plan has no
    collision rows to time (nothing inside it reaches a distance query)."""
    task = qpmp.Task.load("report_baxter")
    bare = bench_plans.planned_task(task, bench_plans.QP_JOINT_ROWS_ONLY)
    assert bare.obstacles == [] and bare.name == task.name and bare.product == task.product
    assert bench_plans.planned_task(task, bench_plans.QP_OBSTACLES_ONLY) is task
    assert bench_plans.planned_task(task, "qp") is task
    run = timed_plan(bare, bench_plans.QP_JOINT_ROWS_ONLY, "inside")
    assert run["status"] == "SUCCESS" and run["collision"] == 0.0


def test_plan_timers_time_what_they_say_and_leave_the_plan_alone() -> None:
    """``timed_plan``'s three timer settings plan the same steps; without timers nothing inside the
    plan is timed, with the rule's only the rule, and with the inside ones the collision queries
    and solver calls too (the QP rule has them, the B-matrix rule not)."""
    task = qpmp.Task.load("report_elbow")
    runs = {timers: timed_plan(task, "qp", timers) for timers in TIMERS}
    assert len({(r["status"], r["steps"]) for r in runs.values()}) == 1
    assert runs["none"]["step rule"] == runs["none"]["collision"] == 0.0
    assert runs["rule"]["step rule"] > 0.0 and runs["rule"]["collision"] == 0.0
    inside = runs["inside"]
    assert 0.0 < inside["collision"] + inside["solver"] < inside["step rule"] < inside["per_step"]
    assert inside["inside"] and not timed_plan(task, "bmatrix", "none")["inside"]
    with pytest.raises(ValueError, match="timers"):
        timed_plan(task, "qp", "all")


def test_plan_ratios_are_taken_within_each_round(monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole-plan bench takes each ratio within a round, then the median: with scripted plan
    costs whose ratio of medians (2.0) differs from the median of ratios (1.0), it reads 1.0; and
    the ratio to a mink rule that was not measured is NaN."""
    plan_cost = iter([1.0, 1.0, 2.0, 2.0, 10.0, 10.0])  # per round: the plan, then mink's
    rule_cost = iter([1.0, 1.0, 1.0, 2.0, 10.0, 10.0])

    def scripted(
        task: qpmp.Task, method: str, timers: str = "inside", record: object = None
    ) -> dict[str, object]:
        run = {"status": "SUCCESS", "steps": 10, "escapes": 0, "inside": False}
        cost = {"none": 0.0, "rule": 0.0}
        if timers == "none" and record is None:
            cost["none"] = next(plan_cost)
        if timers == "rule":
            cost["rule"] = next(rule_cost)
        return {**run, "per_step": cost["none"], "step rule": cost["rule"], "total": 0.0}

    monkeypatch.setattr(bench_plans, "timed_plan", scripted)
    monkeypatch.setattr(
        bench_plans,
        "loop_alone",
        lambda task, steps, status: {"status": status, "steps": 10, "per_step": 0.0},
    )
    task = qpmp.Task.load("report_elbow")
    results = bench_plans.measure([task], ["bmatrix", MINK_DAQP], rounds=3)
    plan, minks = results["report_elbow", "bmatrix"], results["report_elbow", MINK_DAQP]
    assert plan["plan / rule"] == 1.0  # per round 1/1, 2/1, 10/10
    assert minks["to mink"] == 1.0 and plan["to mink"] == 1.0
    assert np.isnan(plan["to mink own"])


def test_loop_alone_replays_the_plans_steps() -> None:
    """The replayed plan takes the recorded steps to the same end, costs less a step than the plan
    with its rule, and ends with the given status where the steps run out first."""
    task = qpmp.Task.load("report_elbow")
    steps: list[np.ndarray] = []
    planned = timed_plan(task, "bmatrix", "none", steps)
    assert len(steps) == planned["steps"] and planned["escapes"] == 0
    replayed = loop_alone(task, steps, planned["status"])
    assert (replayed["status"], replayed["steps"]) == (planned["status"], planned["steps"])
    assert 0.0 < replayed["per_step"] < planned["per_step"]
    cut = loop_alone(task, steps[:100], "INFEASIBLE")
    assert (cut["status"], cut["steps"]) == ("INFEASIBLE", 100)


def test_binding_qps_replays_every_solver() -> None:
    result = run(str(ROOT / "experiments" / "binding_qps.py"), "--task", "report_elbow")
    assert result.returncode == 0, result.stderr
    for text in (
        "binding steps' QPs",
        "(shipped)",
        "with a finite side",
        "slots",
        "daqp",
        "worst row violation",
    ):
        assert text in result.stdout
    shipped = next(line for line in result.stdout.splitlines() if "(shipped)" in line)
    assert float(shipped.split("|")[4]) < 1e-6  # every row holds to residual_tol
    polished = [line for line in result.stdout.splitlines() if line.startswith("  polish")]
    assert sum(int(line.split("|")[1]) for line in polished) == int(
        shipped.split("|")[1]
    )  # the split adds up


def test_random_arms_plan_valid_motions_on_models_other_than_the_shipped_two(tmp_path: Path) -> None:
    """Three random arms (the first of the experiment's hundred: every shape among their links),
    each with a random task: the QP plans every one valid, and each retimes; the script writes its
    JSON. Two more carry a product."""
    result = run(
        str(ROOT / "experiments" / "random_arms.py"),
        "--n",
        "3",
        "--out",
        str(tmp_path / "arms.json"),
        "--work",
        str(tmp_path / "arms"),
    )
    assert result.returncode == 0, result.stderr
    data = json.loads((tmp_path / "arms.json").read_text())
    assert data["with_task"] == 3 and data["statuses"]["qp: SUCCESS, valid"] == 3 and not data["qp_failures"]
    assert data["statuses"]["qp: valid, retimed"] == 3 and not data["retime_failures"]
    models = "".join(f.read_text() for f in (tmp_path / "arms").glob("*.xml"))
    assert set(re.findall(r'name="link\d+_(\w+)"', models)) == {"sphere", "capsule", "box"}
    script = str(ROOT / "experiments" / "random_arms.py")
    carried = run(script, "--n", "2", "--product", "--work", str(tmp_path))
    assert carried.returncode == 0, carried.stderr
    assert "each carrying a product" in carried.stdout and "qp: SUCCESS, valid: 2" in carried.stdout
    assert "qp: valid, retimed: 2" in carried.stdout

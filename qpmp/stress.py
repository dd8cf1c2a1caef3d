"""Stress run: N seeded random tasks on both robots, both methods, every plan evaluated.

Tasks: a random start, 1–3 reachable waypoints, 1–5 boxes near the straight tool path (see
qpmp.random_tasks). Per robot and method it prints and writes (JSON) the success rate, status
counts, penetrations (plans with negative whole-arm clearance, MuJoCo's measurement, and the
deepest), own-body and self penetrations, joint-limit and velocity violations, valid success
(SUCCESS and none of those), escapes, the smallest clearance and planning-time percentiles, for
the B-matrix rule, the local QP alone and the QP with its OMPL escape. The QP must show no
penetration of any kind and no limit violation.

    python experiments/stress.py [--n 1000] [--seed 7] [--families 200] [--out stress.json]

``--families N`` adds N tasks of the structured families (shelf, window, table, clutter; 10 %
labelled infeasible), planned with the QP and its escape, reported per robot and family.

``qpmp compare --out DIR`` embeds ``DIR/stress.json`` in its results.md when the file exists.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import qpmp
from qpmp import summary
from qpmp.random_tasks import random_tasks
from qpmp.scene_families import FAMILIES, family_tasks

OPTIONS: dict[str, Any] = {"max_steps": 200, "dt": 0.02, "stall_time": 0.5, "tau": 0.05, "near_tau": 0.2}
# label -> (method, options): the report's rule, the local QP alone, and the QP with its escape
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "bmatrix": ("bmatrix", {}),
    "qp, no escape": ("qp", {"escape": "none"}),
    "qp": ("qp", {}),
}


def run(n: int, seed: int) -> dict[str, dict[str, Any]]:
    """Plan and evaluate ``n`` tasks with every method of :data:`METHODS`; aggregate per robot and method."""
    raw: dict[str, dict[str, list[Any]]] = collections.defaultdict(lambda: collections.defaultdict(list))
    tasks = random_tasks(("elbow6", "baxter_left"), n, seed=seed, boxes=(1, 5), waypoints=(1, 3))
    for task in tqdm(tasks, total=n, desc="stress", unit="task", disable=None):
        for label, (method, options) in METHODS.items():
            key = f"{task.robot.name}/{label}"
            try:
                traj = qpmp.plan(task, method=method, **OPTIONS, **options)
            except qpmp.SingularityError:
                raw[key]["status"].append("SINGULAR_START")
                continue
            report = qpmp.evaluate(traj, task)
            raw[key]["status"].append(traj.status.name)
            raw[key]["valid"].append(report.valid)
            raw[key]["clearance"].append(report.clearance)
            raw[key]["own"].append(min(report.self_clearance, report.body_clearance))
            raw[key]["limits"].append(report.joint_limit_violations)
            raw[key]["speed"].append(report.velocity_violations)
            raw[key]["escapes"].append(report.escapes)
            raw[key]["time"].append(traj.compute_time)
    out = {}
    for key, r in sorted(raw.items()):
        clearance, own, times = np.array(r["clearance"]), np.array(r["own"]), np.array(r["time"]) * 1000
        counts = collections.Counter(r["status"])
        out[key] = {
            "plans": len(r["status"]),
            "success_rate": counts["SUCCESS"] / len(r["status"]),
            "valid_success_rate": float(np.mean(r["valid"])) if r["valid"] else 0.0,
            "statuses": dict(counts),
            "penetrating_plans": int(np.sum(clearance < 0.0)),
            "deepest_penetration_m": float(max(0.0, -clearance.min())) if clearance.size else 0.0,
            "min_clearance_m": float(clearance.min()) if clearance.size else None,
            "own_penetrating_plans": int(np.sum(own < 0.0)),
            "min_own_clearance_m": float(own.min()) if own.size else None,
            "plans_outside_joint_limits": int(np.sum(np.array(r["limits"]) > 0)),
            "plans_over_velocity_limits": int(np.sum(np.array(r["speed"]) > 0)),
            "plans_with_escapes": int(np.sum(np.array(r["escapes"]) > 0)),
            "time_ms_p50_p90_p99": [float(np.percentile(times, p)) for p in (50, 90, 99)]
            if times.size
            else None,
        }
    return out


HEADER = [
    "robot/method",
    "plans",
    "success",
    "valid success",
    "statuses",
    "penetrating (deepest)",
    "min clearance",
    "own-body/self penetrating (min)",
    "outside limits",
    "over speed",
    "escaped",
    "time p50/p90/p99 (ms)",
]


def rows(results: dict[str, dict[str, Any]]) -> list[list[str]]:
    """One table row (:data:`HEADER`) per robot and method."""
    out = []
    for key, r in results.items():
        t = r["time_ms_p50_p90_p99"] or [float("nan")] * 3
        out.append(
            [
                key,
                str(r["plans"]),
                f"{r['success_rate']:.1%}",
                f"{r.get('valid_success_rate', float('nan')):.1%}",
                " ".join(f"{k}:{v}" for k, v in r["statuses"].items()),
                f"{r['penetrating_plans']} ({r['deepest_penetration_m'] * 1000:.0f} mm)",
                f"{(r['min_clearance_m'] or 0.0) * 1000:+.1f} mm",
                f"{r.get('own_penetrating_plans', '-')} "
                f"({(r.get('min_own_clearance_m') or 0.0) * 1000:+.1f} mm)",
                str(r["plans_outside_joint_limits"]),
                str(r["plans_over_velocity_limits"]),
                str(r.get("plans_with_escapes", "-")),
                "/".join(f"{v:.0f}" for v in t),
            ]
        )
    return out


FAMILY_HEADER = [
    "robot/family",
    "tasks",
    "feasible",
    "valid success (feasible)",
    "statuses (feasible)",
    "infeasible → INFEASIBLE",
    "infeasible max time (s)",
    "penetrating",
    "escaped",
    "time p50/p90 (s)",
]


def run_families(n: int, seed: int, infeasible_share: float = 0.1) -> dict[str, dict[str, Any]]:
    """The QP (with its escape, default options) on ``n`` tasks of the structured families
    (:mod:`qpmp.scene_families`), both robots; aggregated per robot and family."""
    raw: dict[str, list[tuple[Any, ...]]] = collections.defaultdict(list)
    tasks = family_tasks(
        ("elbow6", "baxter_left"), FAMILIES[1:], n, seed=seed, infeasible_share=infeasible_share
    )
    for g in tqdm(tasks, total=n, desc="families", unit="task", disable=None):
        traj = qpmp.plan(g.task, method="qp")
        report = qpmp.evaluate(traj, g.task)
        bad = report.penetrating_rows + report.own_penetrating_rows + report.joint_limit_violations
        raw[f"{g.task.robot.name}/{g.family}"].append(
            (g.feasible, report.valid, traj.status.name, traj.compute_time, bad, report.escapes)
        )
    out = {}
    for key, r in sorted(raw.items()):
        feasible = [x for x in r if x[0]]
        blocked = [x for x in r if not x[0]]
        times = np.array([x[3] for x in r])
        out[key] = {
            "tasks": len(r),
            "feasible": len(feasible),
            "valid_success_rate_feasible": float(np.mean([x[1] for x in feasible])) if feasible else None,
            "statuses_feasible": dict(collections.Counter(x[2] for x in feasible)),
            "infeasible_ended_infeasible": sum(x[2] == "INFEASIBLE" for x in blocked),
            "infeasible": len(blocked),
            "infeasible_max_time_s": max((x[3] for x in blocked), default=None),
            "plans_with_violations": sum(x[4] > 0 for x in r),
            "plans_with_escapes": sum(x[5] > 0 for x in r),
            "time_s_p50_p90": [float(np.percentile(times, p)) for p in (50, 90)],
        }
    return out


def family_rows(results: dict[str, dict[str, Any]]) -> list[list[str]]:
    """One table row (:data:`FAMILY_HEADER`) per robot and family."""
    out = []
    for key, r in results.items():
        rate = r["valid_success_rate_feasible"]
        worst = r["infeasible_max_time_s"]
        out.append(
            [
                key,
                str(r["tasks"]),
                str(r["feasible"]),
                "-" if rate is None else f"{rate:.1%}",
                " ".join(f"{k}:{v}" for k, v in r["statuses_feasible"].items()),
                f"{r['infeasible_ended_infeasible']}/{r['infeasible']}",
                "-" if worst is None else f"{worst:.2f}",
                str(r["plans_with_violations"]),
                str(r["plans_with_escapes"]),
                "/".join(f"{v:.2f}" for v in r["time_s_p50_p90"]),
            ]
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="number of tasks (alternating robots)")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--families", type=int, default=0, help="also this many structured-family tasks")
    parser.add_argument("--out", type=Path, default=Path("stress.json"))
    args = parser.parse_args(argv)
    results = run(args.n, args.seed) if args.n > 0 else {}
    data: dict[str, Any] = {"n": args.n, "seed": args.seed, "options": OPTIONS, "results": results}
    if results:
        print(f"{args.n} random tasks, seed {args.seed}, options {OPTIONS}\n")
        print(summary.table(HEADER, rows(results)))
    if args.families > 0:
        families = run_families(args.families, args.seed)
        data["families"] = {"n": args.families, "infeasible_share": 0.1, "results": families}
        print(f"\n{args.families} structured tasks (QP with escape, default options), seed {args.seed}\n")
        print(summary.table(FAMILY_HEADER, family_rows(families)))
    args.out.write_text(json.dumps(data, indent=1))
    print(f"\nwrote {args.out}")
    qp_bad = sum(
        r["penetrating_plans"] + r["own_penetrating_plans"] + r["plans_outside_joint_limits"]
        for k, r in results.items()
        if "/qp" in k
    ) + sum(r["plans_with_violations"] for r in data.get("families", {}).get("results", {}).values())
    return 1 if qp_bad else 0


if __name__ == "__main__":
    raise SystemExit(main())

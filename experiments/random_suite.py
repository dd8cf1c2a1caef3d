"""The random constraint suite at scale: N seeded tasks on both robots, QP and B-matrix methods.

    python experiments/random_suite.py [--n 1000] [--seed 2024]

Prints per robot and method: status counts, success rate, penetrations (rows with negative
whole-arm clearance, measured with MuJoCo), the smallest clearance, joint-limit violations and
median planning time. The test suite runs the same generator with N = 200 (QP only).
"""

from __future__ import annotations

import argparse
import collections
import statistics
from typing import Any

import qpmp
from qpmp.random_tasks import random_tasks

OPTIONS: dict[str, Any] = {"max_steps": 200, "dt": 0.02, "stall_time": 0.5, "tau": 0.05, "near_tau": 0.2}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="number of tasks (alternating robots)")
    parser.add_argument("--seed", type=int, default=2024)
    args = parser.parse_args(argv)

    rows: dict[tuple[str, str], dict[str, list[float]]] = collections.defaultdict(
        lambda: collections.defaultdict(list)
    )
    statuses: dict[tuple[str, str], collections.Counter[str]] = collections.defaultdict(collections.Counter)
    for task in random_tasks(("elbow6", "baxter_left"), args.n, seed=args.seed):
        for method in ("qp", "bmatrix"):
            try:
                traj = qpmp.plan(task, method=method, **OPTIONS)
            except qpmp.SingularityError:
                statuses[(task.robot.name, method)]["SINGULAR_START"] += 1
                continue
            report = qpmp.evaluate(traj, task)
            key = (task.robot.name, method)
            statuses[key][traj.status.name] += 1
            rows[key]["clearance"].append(report.clearance)
            rows[key]["penetrating"].append(float(report.penetrating_rows > 0))
            rows[key]["limits"].append(float(report.joint_limit_violations > 0))
            rows[key]["time"].append(traj.compute_time)
    print(f"{args.n} random tasks, seed {args.seed}, options {OPTIONS}")
    for key in sorted(rows):
        r, counts = rows[key], statuses[key]
        total = sum(counts.values())
        penetrating, outside = int(sum(r["penetrating"])), int(sum(r["limits"]))
        print(
            f"{key[0]:12s} {key[1]:8s} success {counts['SUCCESS'] / total:6.1%}  statuses {dict(counts)}  "
            f"plans penetrating {penetrating}  min clearance {min(r['clearance']) * 1000:+.1f} mm  "
            f"plans outside limits {outside}  median time {statistics.median(r['time']) * 1000:.0f} ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

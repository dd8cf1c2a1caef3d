"""Reproduce the report's two tasks with its own method (algorithm M, B-matrix update).

Prints our steps and planning times beside the report's Tables 4.1 / 4.2 (MATLAB, another
machine) with the evaluation columns, and writes the Fig. 4.1 / 4.3-style path plots.

    python experiments/reproduce_report.py [--figures docs/figures] [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

import qpmp
from qpmp.evaluate import Report, evaluate
from qpmp.viz import plot_tool_path

REPORTED = {  # Tables 4.1 and 4.2: computational time (s), number of steps
    "report_elbow": (0.54346, 920),
    "report_baxter": (0.63648, 865),
}


def row(report: Report, median_time: float) -> list[str]:
    t_rep, n_rep = REPORTED[report.task]
    worst_wp = max(report.waypoints, key=lambda w: w.position_error)
    drift = "—" if report.orientation_drift is None else f"{np.degrees(report.orientation_drift):.2f}°"
    jump = max((j.ratio_to_median for j in report.switch_jumps), default=0.0)
    return [
        report.task,
        report.status,
        f"{report.steps} ({n_rep})",
        f"{median_time:.3f} ({t_rep:.3f})",
        f"{worst_wp.position_error * 1000:.1f} mm / {max(w.phi for w in report.waypoints):.4f}",
        drift,
        f"{report.ee_obstacle_distance:.3f} m",
        f"{report.clearance * 1000:+.0f} mm ({report.clearance_pair[0]})",
        f"{report.joint_limit_violations} / {report.joint_limit_worst:.3f} rad "
        f"({report.joint_limit_worst_joint})",
        f"{report.speed_ratio:.1f}×",
        f"{jump:.1f}×",
    ]


HEADER = [
    "task",
    "status",
    "steps (report)",
    "plan time s (report)",
    "worst final d / φ",
    "R₀ drift",
    "min |P−P_obs| (3)",
    "whole-arm clearance",
    "limit violations / worst",
    "peak speed / limit",
    "switch jump / median step",
]


def table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [HEADER, *rows]) for i in range(len(HEADER))]
    lines = [" | ".join(h.ljust(w) for h, w in zip(HEADER, widths, strict=True))]
    lines.append("-+-".join("-" * w for w in widths))
    lines += [" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figures", type=Path, default=Path("docs/figures"), help="where to write the plots")
    parser.add_argument("--repeat", type=int, default=5, help="plans per task; the median time is reported")
    args = parser.parse_args(argv)

    rows = []
    for name in REPORTED:
        task = qpmp.Task.load(name)
        runs = [qpmp.plan(task, method="bmatrix") for _ in range(max(1, args.repeat))]
        traj = runs[-1]
        report = evaluate(traj, task)
        rows.append(row(report, statistics.median(r.compute_time for r in runs)))
        figure = plot_tool_path(traj, task, args.figures / f"{name}_bmatrix_path.png")
        print(f"wrote {figure}")
    print()
    print("Algorithm M with the report's B-matrix update; in brackets the report's Tables 4.1/4.2")
    print("(MATLAB on another machine). Time = median planning time over", args.repeat, "runs.")
    print()
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Reproduce the report's two tasks with its own method (algorithm M, B-matrix update).

Prints our steps and planning times beside the report's Tables 4.1 / 4.2 (MATLAB, another
machine) with the evaluation columns, and writes the Fig. 4.1 / 4.3-style path plots.

    python experiments/reproduce_report.py [--figures docs/figures] [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import qpmp
from qpmp import summary
from qpmp.evaluate import Report, evaluate
from qpmp.reference import REPORTED
from qpmp.viz import plot_tool_path

HEADER = ["task", "status", "steps (report)", "plan time s (report)", *summary.COLUMNS[5:]]


def row(report: Report, median_time: float) -> list[str]:
    """Our figures with the report's in brackets, then the evaluation columns."""
    t_rep, n_rep = REPORTED[report.task]
    cells = summary.row(report)
    return [
        report.task,
        report.status,
        f"{report.steps} ({n_rep})",
        f"{median_time:.3f} ({t_rep:.3f})",
        *cells[5:],
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figures", type=Path, default=Path("docs/figures"), help="where to write the plots")
    parser.add_argument("--repeat", type=int, default=5, help="plans per task; the median time is reported")
    args = parser.parse_args(argv)

    rows = []
    for name in REPORTED:
        task = qpmp.Task.load(name)
        runs = [qpmp.plan(task, method="bmatrix", via_steps=0) for _ in range(max(1, args.repeat))]
        traj = runs[-1]
        report = evaluate(traj, task)
        rows.append(row(report, statistics.median(r.compute_time for r in runs)))
        figure = plot_tool_path(traj, task, args.figures / f"{name}_bmatrix_path.png")
        print(f"wrote {figure}")
    print()
    print("Algorithm M with the report's B-matrix update; in brackets the report's Tables 4.1/4.2")
    print("(MATLAB on another machine). Time = median planning time over", args.repeat, "runs.")
    print()
    print(summary.table(HEADER, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

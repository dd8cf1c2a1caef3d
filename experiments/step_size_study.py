"""Step-size study (report Section 3.3): sweep tau and beta for both methods on both report tasks.

For every (task, method, tau, beta) it plans with the report's switch rule kept (near the goal
tau -> min(1, 5 tau), beta -> 0.9 beta) and records steps, planning time, final position error
and status. Prints a table, writes a CSV and one figure.

    python experiments/step_size_study.py [--out docs/figures] [--taus 0.005 0.01 ...] [--betas ...]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import qpmp
from qpmp import summary
from qpmp.evaluate import evaluate

TASKS = ("report_elbow", "report_baxter")
METHODS = ("bmatrix", "qp")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures"))
    parser.add_argument("--taus", type=float, nargs="+", default=[0.005, 0.01, 0.02, 0.05, 0.1])
    parser.add_argument("--betas", type=float, nargs="+", default=[0.5, 0.75, 1.0])
    args = parser.parse_args(argv)

    records = []
    for name in TASKS:
        task = qpmp.Task.load(name)
        for method in METHODS:
            for beta in args.betas:
                for tau in args.taus:
                    traj = qpmp.plan(
                        task,
                        method=method,
                        tau=tau,
                        beta=beta,
                        near_tau=min(1.0, 5 * tau),
                        near_beta=0.9 * beta,
                        max_steps=20000,
                    )
                    report = evaluate(traj, task)
                    final = max(w.position_error for w in report.waypoints)
                    records.append(
                        (name, method, tau, beta, traj.status.name, traj.steps, traj.compute_time, final)
                    )
    header = ["task", "method", "tau", "beta", "status", "steps", "time (s)", "worst final d (mm)"]
    rows = [
        [n, m, f"{t:g}", f"{b:g}", s, str(k), f"{c:.3f}", f"{f * 1000:.2f}"]
        for n, m, t, b, s, k, c, f in records
    ]
    print(summary.table(header, rows))
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "step_size_study.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows([header, *rows])

    fig = Figure(figsize=(11, 7.5), dpi=100)
    FigureCanvasAgg(fig)
    for i, name in enumerate(TASKS):
        for j, (column, label) in enumerate(
            ((5, "steps"), (6, "planning time (s)"), (7, "worst final d (mm)"))
        ):
            ax = fig.add_subplot(len(TASKS), 3, 3 * i + j + 1)
            for method, style in zip(METHODS, ("-", "--"), strict=True):
                for k, beta in enumerate(args.betas):
                    sel = [r for r in records if r[0] == name and r[1] == method and r[3] == beta]
                    values = np.array([r[column] for r in sel], dtype=float) * (1000 if column == 7 else 1)
                    ax.plot(
                        [r[2] for r in sel],
                        values,
                        style,
                        marker="o",
                        ms=3,
                        color=f"C{k}",
                        label=f"{method}, β = {beta:g}",
                    )
            ax.set_xscale("log")
            if column != 7:
                ax.set_yscale("log")
            ax.set_xlabel("τ")
            ax.set_title(f"{name}: {label}", fontsize=9)
            ax.grid(alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.suptitle("Step-size study: τ and β (near the goal τ → 5τ, β → 0.9β, report Section 3.3)", fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out / "step_size_study.png")
    print(f"\nwrote {args.out / 'step_size_study.png'} and {args.out / 'step_size_study.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

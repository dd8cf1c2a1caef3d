"""The QPs of a plan's binding steps, replayed with each solver: where an OSQP step's time goes.

Plans a task with the default QP rule and keeps every QP its OSQP workspace was asked to solve
(the steps where a row binds), then solves them again, in the plan's order, with

* the persistent OSQP workspace as shipped (the fixed layout: every row of every block);
* a persistent OSQP workspace holding only the rows that can bind, padded to ``--slots`` rows
  (what a smaller fixed layout would cost; its solutions are not the shipped ones);
* daqp through qpsolvers (an active-set method).

and prints per solver the median and 95th-percentile time, the worst row violation and the
largest distance to daqp's solution.

    python experiments/binding_qps.py [--task report_baxter_executable] [--slots 64]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import qpsolvers

import qpmp
from qpmp import summary
from qpmp._typing import Array
from qpmp.methods import METHODS
from qpmp.planners.backends import Fallback, OsqpWorkspace
from qpmp.planners.qp import QpStep
from qpmp.planning import run_task

Problem = tuple[Array, Array, Array, Array, Array, bool]  # H, c, A, lower, upper, polish


def binding_qps(task: qpmp.Task) -> list[Problem]:
    """Every QP the default QP rule's OSQP workspace solves while planning ``task``."""
    entry = METHODS["qp"]
    loop, options = entry.parse({})
    rule, _ = entry.build(task, options, loop)
    assert isinstance(rule, QpStep) and isinstance(rule.backend, Fallback)
    workspace = rule.backend.primary
    assert isinstance(workspace, OsqpWorkspace)
    solve = workspace.solve
    kept: list[Problem] = []

    def keep(H: Array, c: Array, A: Array, lower: Array, upper: Array, polish: bool = True) -> Array:
        kept.append((H.copy(), c.copy(), A.copy(), lower.copy(), upper.copy(), polish))
        return solve(H, c, A, lower, upper, polish)

    workspace.solve = keep  # type: ignore[method-assign]
    run_task(task, rule, loop)
    return kept


def compact(problem: Problem, slots: int) -> Problem:
    """``problem`` with the bound rows and only the other rows that can bind, padded to ``slots``."""
    H, c, A, lower, upper, polish = problem
    n = H.shape[0]
    rows = n + np.flatnonzero(np.isfinite(lower[n:]) | np.isfinite(upper[n:]))
    if len(rows) > slots:
        raise qpmp.QpmpError(f"{len(rows)} rows can bind, more than --slots {slots}")
    A_k, lo, up = np.zeros((n + slots, n)), np.full(n + slots, -np.inf), np.full(n + slots, np.inf)
    A_k[:n], lo[:n], up[:n] = A[:n], lower[:n], upper[:n]
    A_k[n : n + len(rows)], lo[n : n + len(rows)], up[n : n + len(rows)] = A[rows], lower[rows], upper[rows]
    return H, c, A_k, lo, up, polish


def daqp(problem: Problem) -> Array:
    """``problem`` solved by daqp (the first n rows are bounds, the rest one-sided ``A x >= lower``)."""
    H, c, A, lower, upper, _ = problem
    n = H.shape[0]
    rows = n + np.flatnonzero(np.isfinite(lower[n:]))
    x = qpsolvers.solve_qp(H, c, G=-A[rows], h=-lower[rows], lb=lower[:n], ub=upper[:n], solver="daqp")
    if x is None:
        raise qpmp.QpmpError("daqp found no solution")
    return np.asarray(x)


def replay(problems: list[Problem], solve: Callable[[Problem], Array]) -> tuple[Array, Array]:
    """Solutions and seconds per problem, in order."""
    xs, seconds = [], []
    for problem in problems:
        t0 = time.perf_counter()
        xs.append(solve(problem))
        seconds.append(time.perf_counter() - t0)
    return np.array(xs), np.array(seconds)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="report_baxter_executable", help="a shipped task or a TOML file")
    parser.add_argument("--slots", type=int, default=64, help="rows of the compact layout beyond the bounds")
    args = parser.parse_args(argv)
    problems = binding_qps(qpmp.Task.load(args.task))
    if not problems:
        print(f"{args.task}: no step called the solver")
        return 0
    shipped, small = OsqpWorkspace(), OsqpWorkspace()
    solvers: dict[str, Callable[[Problem], Array]] = {
        f"OSQP, persistent, all {problems[0][2].shape[0]} rows (shipped)": lambda p: shipped.solve(*p),
        f"OSQP, persistent, {args.slots} slots": lambda p: small.solve(*compact(p, args.slots)),
        "daqp (qpsolvers)": daqp,
    }
    results = {name: replay(problems, solve) for name, solve in solvers.items()}
    reference = results["daqp (qpsolvers)"][0]
    rows = []
    for name, (xs, seconds) in results.items():
        worst = max(
            float(max(np.max(lo - A @ x), np.max(A @ x - up)))
            for (_, _, A, lo, up, _), x in zip(problems, xs, strict=True)
        )
        rows.append(
            [
                name,
                f"{np.median(seconds) * 1e6:.0f}",
                f"{np.percentile(seconds, 95) * 1e6:.0f}",
                f"{worst:.1e}",
                f"{np.abs(xs - reference).max():.1e}",
            ]
        )
    print(f"{args.task}: {len(problems)} binding steps' QPs, replayed in order\n")
    header = ["solver", "median (µs)", "p95 (µs)", "worst row violation", "max |x - x_daqp|"]
    print(summary.table(header, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

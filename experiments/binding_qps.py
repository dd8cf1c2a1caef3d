"""The QPs of a plan's binding steps, replayed with each solver: where an OSQP step's time goes.

Plans a task with the default QP rule and keeps every QP its OSQP workspace was asked to solve
(the steps where a row binds), then solves them again, in the plan's order, with

* the persistent OSQP workspace as shipped (the rows with a finite side, packed into slots), with
  its solves split into those whose polish succeeded and those that went on to ``eps``;
* daqp through qpsolvers (an active-set method).

and prints per solver the median and 95th-percentile time, the worst row violation and the
largest distance to daqp's solution.

    python experiments/binding_qps.py [--task report_baxter_executable]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

import qpmp
from qpmp import summary
from qpmp._typing import Array
from qpmp.methods import METHODS
from qpmp.planners.backends import Fallback, OsqpWorkspace, QpsolversBackend
from qpmp.planners.qp import QpStep
from qpmp.planning import run_task

Problem = tuple[Array, Array, Array, Array, Array, float]  # H, c, A, lower, upper, violation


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

    def keep(H: Array, c: Array, A: Array, lower: Array, upper: Array, violation: float = np.inf) -> Array:
        kept.append((H.copy(), c.copy(), A.copy(), lower.copy(), upper.copy(), violation))
        return solve(H, c, A, lower, upper, violation)

    workspace.solve = keep  # type: ignore[method-assign]
    run_task(task, rule, loop)
    return kept


def daqp(problem: Problem) -> Array:
    """``problem`` solved by daqp through the QP step's own qpsolvers back-end (the first n rows are
    the joint bounds)."""
    H, c, A, lower, upper, violation = problem
    return QpsolversBackend("daqp", bound_rows=H.shape[0]).solve(H, c, A, lower, upper, violation)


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
    args = parser.parse_args(argv)
    problems = binding_qps(qpmp.Task.load(args.task))
    if not problems:
        print(f"{args.task}: no step called the solver")
        return 0
    shipped = OsqpWorkspace()
    continued: list[bool] = []

    def osqp_shipped(problem: Problem) -> Array:
        before = shipped.continued
        x = shipped.solve(*problem)
        continued.append(shipped.continued > before)
        return x

    results = {
        "OSQP workspace (shipped)": replay(problems, osqp_shipped),
        "daqp (qpsolvers)": replay(problems, daqp),
    }
    reference = results["daqp (qpsolvers)"][0]
    went_on = np.array(continued)
    rows = []
    for name, (xs, seconds) in results.items():
        worst = max(
            float(max(np.max(lo - A @ x), np.max(A @ x - up)))
            for (_, _, A, lo, up, _), x in zip(problems, xs, strict=True)
        )
        groups: list[tuple[str, NDArray[np.bool_]]] = [(name, np.ones(len(problems), dtype=bool))]
        if name.startswith("OSQP"):
            groups += [("  polished", ~went_on), ("  polish failed: ADMM on to eps", went_on)]
        for label, which in groups:
            part = seconds[which]
            if len(part) == 0:
                continue
            rows.append(
                [
                    label,
                    str(len(part)),
                    f"{np.median(part) * 1e6:.0f}",
                    f"{np.percentile(part, 95) * 1e6:.0f}",
                    f"{worst:.1e}" if label == name else "",
                    f"{np.abs(xs - reference).max():.1e}" if label == name else "",
                ]
            )
    n_rows = problems[0][2].shape[0]
    print(f"{args.task}: {len(problems)} binding steps' QPs ({n_rows} rows each, about ", end="")
    finite = [np.count_nonzero(np.isfinite(p[3]) | np.isfinite(p[4])) for p in problems]
    slots = f"the workspace ended with {shipped.slots} slots"
    print(f"{np.median(finite):.0f} with a finite side; {slots}), in order\n")
    header = ["solver", "QPs", "median (µs)", "p95 (µs)", "worst row violation", "max |x - x_daqp|"]
    print(summary.table(header, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Stress run: the ``stress`` sweep preset, then its tables (the same as ``qpmp sweep --preset stress``).

python experiments/stress.py [--n N] [--workers W] [--out DIR] [--resume]

``--n`` sets the tasks per robot × family cell (default: 500 easy tasks per robot, 20 per robot
and structured family). The rows, summary and plots go to ``DIR`` (default ``docs/stress``), where
``qpmp compare --out docs`` finds them. Exit status 1 if a QP plan penetrates anything or leaves
the joint limits.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from qpmp import stress, summary
from qpmp.sweeps import as_spec, sweep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=None, help="tasks per robot x family cell")
    parser.add_argument("--workers", type=int, default=None, help="local processes (default: every core)")
    parser.add_argument("--out", type=Path, default=Path("docs/stress"))
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)
    spec = as_spec("stress")
    rows = sweep(
        spec.with_n(args.n) if args.n is not None else spec,
        workers=args.workers,
        out=args.out,
        resume=args.resume,
    )
    print(summary.table(stress.HEADER, stress.rows(stress.easy_results(rows))))
    print()
    print(summary.table(stress.FAMILY_HEADER, stress.family_rows(stress.family_results(rows))))
    print(f"\nwrote {args.out}")
    return 1 if stress.qp_violations(rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())

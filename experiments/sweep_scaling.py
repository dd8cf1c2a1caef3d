"""Sweep throughput: the same sweep serial, on local worker processes and on a local Ray instance,
one after the other in one run; prints tasks per second, the ratios to serial, and whether the
rows (all but the timing columns) are identical.

python experiments/sweep_scaling.py [--n 1000] [--workers 2] [--out docs/sweep_scaling.json] [--work DIR]

The sweep: ``open``-family tasks on both robots (``--n`` per robot), planned with the B-matrix
rule under the stress run's options; every plan evaluated, journalled and written with its
summary and plots (each back-end into its own folder under ``--work``, a temporary one by default).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from qpmp.sweeps import Part, Variant, sweep, without_timing
from qpmp.sweeps.presets import STRESS_OPTIONS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="tasks per robot")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=Path("docs/sweep_scaling.json"))
    parser.add_argument("--work", type=Path, default=None, help="the sweeps' output folders go here")
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="qpmp-scaling-"))
    part = Part(
        families=("open",), variants=(Variant("bmatrix", "bmatrix"),), options=STRESS_OPTIONS, n=args.n
    )
    backends: dict[str, dict[str, Any]] = {
        "serial": {"workers": 1},
        f"{args.workers} local processes": {"workers": args.workers},
    }
    if not args.no_ray:
        backends[f"Ray, local instance ({args.workers} CPUs)"] = {"ray": "local"}
    tasks = 2 * args.n
    results, reference = [], None
    for k, (label, kwargs) in enumerate(backends.items()):
        t0 = time.perf_counter()
        rows = sweep(part, out=work / f"backend{k}", **kwargs)
        seconds = time.perf_counter() - t0
        same = reference is None or without_timing(rows) == reference
        reference = reference if reference is not None else without_timing(rows)
        results.append(
            {"backend": label, "seconds": seconds, "tasks_per_s": tasks / seconds, "same_rows": same}
        )
    base = results[0]["tasks_per_s"]
    machine = platform.processor() or platform.machine()
    print(f"{tasks} tasks ({machine}, {os.cpu_count()} cores); rows in {work}")
    for r in results:
        r["ratio_to_serial"] = r["tasks_per_s"] / base
        print(
            f"{r['backend']:<32} {r['seconds']:8.1f} s  {r['tasks_per_s']:6.2f} tasks/s  "
            f"x{r['ratio_to_serial']:.2f}  rows identical to serial: {r['same_rows']}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"tasks": tasks, "cores": os.cpu_count(), "results": results}, indent=1))
    return 0 if all(r["same_rows"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())

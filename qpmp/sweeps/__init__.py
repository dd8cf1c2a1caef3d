"""Sweeps: many generated tasks × methods × option values, planned and evaluated on all local
cores or a Ray cluster, one row per (task, plan).

>>> rows = qpmp.sweep(spec, workers=2, out="runs/sweep")          # or ray="auto"
>>> rows = qpmp.sweep("stress", out="runs/stress")                  # a preset

``spec`` is a :class:`SweepSpec`, a :class:`Part`, plain data (:meth:`SweepSpec.from_dict`) or a
preset name (:mod:`qpmp.sweeps.presets`). The rows are the same whatever the back-end (serial, local
processes, Ray) apart from the timing columns. With ``out``, the rows are journalled as units
finish (``resume=True`` continues a killed sweep) and the folder gets ``rows.parquet``,
``summary.md``, ``summary.json`` and the plots.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from qpmp._options import is_switch
from qpmp._paths import as_path
from qpmp.errors import OptionError
from qpmp.sweeps import report
from qpmp.sweeps.backends import backend
from qpmp.sweeps.presets import PRESETS, preset
from qpmp.sweeps.spec import Part, SweepSpec, Unit, Variant
from qpmp.sweeps.store import Store, read_rows
from qpmp.sweeps.work import TIMING_COLUMNS, run_unit, without_timing

__all__ = [
    "PRESETS",
    "TIMING_COLUMNS",
    "Part",
    "SweepSpec",
    "Unit",
    "Variant",
    "as_spec",
    "preset",
    "read_rows",
    "run_unit",
    "sweep",
    "without_timing",
]


def as_spec(spec: SweepSpec | Part | Mapping[str, Any] | str) -> SweepSpec:
    """``spec`` as a :class:`SweepSpec` (a part, plain data or a preset name), validated."""
    if isinstance(spec, str):
        result = preset(spec)
    elif isinstance(spec, Part):
        result = SweepSpec((spec,))
    elif isinstance(spec, SweepSpec):
        result = spec
    elif isinstance(spec, Mapping):
        result = SweepSpec.from_dict(spec)
    else:
        raise OptionError("spec", spec, "expected a SweepSpec, a Part, a mapping or a preset name")
    result.validate()
    return result


def sweep(
    spec: SweepSpec | Part | Mapping[str, Any] | str,
    workers: int | None = None,
    ray: str | None = None,
    out: str | Path | None = None,
    resume: bool | np.bool_ = False,
    plots: bool | np.bool_ = True,
    progress: bool | np.bool_ | None = None,
) -> list[dict[str, Any]]:
    """Plan and evaluate every task of ``spec``; the rows, in spec order.

    ``workers``: local processes (``None``: every core; 1: this process); ``ray``: run on Ray
    instead (``"auto"``, ``"local"`` or a cluster address). ``out``: the output folder (journal,
    table, summary, plots); ``resume``: continue the sweep journalled there, skipping finished
    tasks. ``progress``: a progress bar with ETA (``None``: when writing to a terminal).
    """
    checked = as_spec(spec)
    for name, value, none in (
        ("resume", resume, False),
        ("plots", plots, False),
        ("progress", progress, True),
    ):
        if not (is_switch(value) or (none and value is None)):
            raise OptionError(name, value, "expected true or false" + (" or None" if none else ""))
    resume, plots = bool(resume), bool(plots)
    progress = None if progress is None else bool(progress)
    if resume and out is None:
        raise OptionError("resume", resume, "needs the output folder of the sweep to resume (out=)")
    store = Store(as_path(out, "out")) if out is not None else None
    if store is not None:
        store.check(checked, resume)  # before the back-end starts, which may refuse its own arguments
    runner = backend(workers, ray)  # before the folder is written: a refusal leaves no sweep there
    bar = None
    try:
        done = store.open(checked, resume) if store is not None else {}
        pending = ((checked.parts[u.part], u) for u in checked.units() if u.key not in done)
        left = sum(1 for u in checked.units() if u.key not in done)
        disable = None if progress is None else not progress
        bar = tqdm(total=left, desc=checked.name, unit="task", disable=disable)
        for unit, rows in runner.run(pending):
            done[unit.key] = rows
            if store is not None:
                store.append(rows)
            bar.update()
    finally:
        if bar is not None:
            bar.close()
        runner.close()
    rows = [row for u in checked.units() for row in done[u.key]]
    if store is not None:
        store.write_table(rows)
        report.write(rows, store.out, plots=plots)
    return rows

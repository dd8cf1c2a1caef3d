"""A sweep's summary table and plots, from its rows alone.

Per group (part, robot, family, method label, swept values): tasks, feasible tasks, valid success
among the feasible ones (SUCCESS, every waypoint reached, no penetration of any kind, no limit or
speed violation), plain success, labelled-infeasible tasks that ended INFEASIBLE, the status
counts, plans that penetrate obstacles or the robot's own body, plans outside the limits or over
speed, the smallest clearance, faults, and planning-time percentiles. Plots: valid success and
clearance against clutter (the number of obstacles) and against every swept option, and the
planning-time CDF per method.
"""

from __future__ import annotations

import collections
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from qpmp import summary

FAULTS = ("ERROR", "TIMEOUT", "CRASHED")
CLUTTER_BINS = ((0, 0), (1, 2), (3, 5), (6, 10), (11, 20), (21, 40), (41, 10**6))

Row = dict[str, Any]


def _key(row: Row) -> tuple[Any, ...]:
    return (row["part"], row["robot"], row["family"], row["label"], row["options"])


def groups(rows: Sequence[Row]) -> dict[tuple[Any, ...], list[Row]]:
    """Rows by (part, robot, family, label, swept values), in first-seen order."""
    out: dict[tuple[Any, ...], list[Row]] = {}
    for row in rows:
        out.setdefault(_key(row), []).append(row)
    return out


def _rate(values: Sequence[bool]) -> float | None:
    return float(np.mean(values)) if values else None


def stats(rows: Sequence[Row]) -> dict[str, Any]:
    """The summary figures of one group of rows."""
    feasible = [r for r in rows if r["feasible"]]
    blocked = [r for r in rows if r["feasible"] is False]
    planned = [r for r in rows if r["clearance"] is not None]
    clearance = np.array([r["clearance"] for r in planned], float)
    own = np.array([min(r["self_clearance"], r["body_clearance"]) for r in planned], float)
    times = np.array([r["compute_time"] for r in planned], float)
    return {
        "tasks": len(rows),
        "feasible": len(feasible),
        "valid_success_rate": _rate([bool(r["valid"]) for r in feasible]),
        "success_rate": _rate([r["status"] == "SUCCESS" for r in rows]),
        "infeasible": len(blocked),
        "infeasible_ended_infeasible": sum(r["status"] == "INFEASIBLE" for r in blocked),
        "statuses": dict(collections.Counter(r["status"] for r in rows)),
        "faults": sum(r["status"] in FAULTS for r in rows),
        "penetrating_plans": int(np.sum(clearance < 0.0)),
        "min_clearance_m": float(clearance.min()) if clearance.size else None,
        "own_penetrating_plans": int(np.sum(own < 0.0)),
        "min_own_clearance_m": float(own.min()) if own.size else None,
        "plans_outside_joint_limits": sum((r["joint_limit_violations"] or 0) > 0 for r in planned),
        "plans_over_velocity_limits": sum((r["velocity_violations"] or 0) > 0 for r in planned),
        "plans_with_escapes": sum((r["escapes"] or 0) > 0 for r in planned),
        "time_ms_p50_p90_p99": [float(np.percentile(times, p)) * 1000 for p in (50, 90, 99)]
        if times.size
        else None,
    }


def summarize(rows: Sequence[Row]) -> list[dict[str, Any]]:
    """One entry per group: its key fields and :func:`stats`."""
    out = []
    for (part, robot, family, label, options), members in groups(rows).items():
        entry = {
            "part": part,
            "robot": robot,
            "family": family,
            "label": label,
            "options": json.loads(options),
        }
        out.append({**entry, **stats(members)})
    return out


HEADER = [
    "part",
    "robot",
    "family",
    "method",
    "swept",
    "tasks",
    "valid success (feasible)",
    "success",
    "infeasible → INFEASIBLE",
    "statuses",
    "penetrating / own body",
    "min clearance",
    "limits / speed",
    "faults",
    "time p50/p90/p99 (ms)",
]


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{value:.1%}"


def table_rows(entries: Sequence[dict[str, Any]]) -> list[list[str]]:
    """:data:`HEADER` cells of every summary entry."""
    out = []
    for e in entries:
        times = e["time_ms_p50_p90_p99"]
        clearance = e["min_clearance_m"]
        out.append(
            [
                str(e["part"]),
                e["robot"],
                e["family"],
                e["label"],
                " ".join(f"{k}={v}" for k, v in e["options"].items()) or "–",
                str(e["tasks"]),
                f"{_percent(e['valid_success_rate'])} of {e['feasible']}",
                _percent(e["success_rate"]),
                f"{e['infeasible_ended_infeasible']}/{e['infeasible']}" if e["infeasible"] else "–",
                " ".join(f"{k}:{v}" for k, v in e["statuses"].items()),
                f"{e['penetrating_plans']} / {e['own_penetrating_plans']}",
                "–" if clearance is None else f"{clearance * 1000:+.1f} mm",
                f"{e['plans_outside_joint_limits']} / {e['plans_over_velocity_limits']}",
                str(e["faults"]),
                "–" if times is None else "/".join(f"{t:.0f}" for t in times),
            ]
        )
    return out


def write(rows: Sequence[Row], out: Path, plots: bool = True) -> list[Path]:
    """``summary.json``, ``summary.md`` and (with ``plots``) the figures into ``out``."""
    entries = summarize(rows)
    paths = [out / "summary.json", out / "summary.md"]
    paths[0].write_text(json.dumps(entries, indent=1))
    paths[1].write_text(summary.markdown(HEADER, table_rows(entries)) + "\n")
    if plots:
        paths += [
            plot_clutter(rows, out / "success_vs_clutter.png"),
            plot_time_cdf(rows, out / "planning_time_cdf.png"),
        ]
        swept = sorted({k[len("option_") :] for r in rows for k in r if k.startswith("option_")})
        paths += [plot_option(rows, name, out / f"success_vs_{name}.png") for name in swept]
    return paths


def _labels(rows: Sequence[Row]) -> list[str]:
    return list(dict.fromkeys(r["label"] for r in rows))


def _panels(
    rows: Sequence[Row], x_of: Any, xs: Sequence[Any], xlabel: str, ticks: Sequence[str], path: Path
) -> Path:
    """Valid success (feasible tasks) and clearance (median, min) per label against ``xs``."""
    fig = Figure(figsize=(9, 3.6))
    FigureCanvasAgg(fig)
    ax_rate, ax_clear = fig.subplots(1, 2)
    positions = np.arange(len(xs))
    for label in _labels(rows):
        mine = [r for r in rows if r["label"] == label]
        rate, median, low = [], [], []
        for x in xs:
            at = [r for r in mine if x_of(r) == x]
            value = _rate([bool(r["valid"]) for r in at if r["feasible"]])
            rate.append(np.nan if value is None else value)
            c = [r["clearance"] * 1000 for r in at if r["clearance"] is not None]
            median.append(np.median(c) if c else np.nan)
            low.append(np.min(c) if c else np.nan)
        ax_rate.plot(positions, np.array(rate) * 100, "o-", label=label)
        line = ax_clear.plot(positions, median, "o-", label=f"{label} median")[0]
        ax_clear.plot(positions, low, "v--", color=line.get_color(), label=f"{label} min")
    ax_rate.set_ylabel("valid success, feasible tasks (%)")
    ax_rate.set_ylim(-2, 102)
    ax_clear.set_ylabel("clearance (mm)")
    ax_clear.axhline(0.0, color="k", lw=0.8)
    for ax in (ax_rate, ax_clear):
        ax.set_xticks(positions, ticks)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    if ax_rate.get_legend_handles_labels()[0]:
        ax_rate.legend(fontsize=7)
        ax_clear.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_clutter(rows: Sequence[Row], path: Path) -> Path:
    """Valid success and clearance against the number of obstacles (binned)."""
    planned = [r for r in rows if r["obstacles"] is not None]

    def bin_of(row: Row) -> int:
        return next(k for k, (lo, hi) in enumerate(CLUTTER_BINS) if lo <= row["obstacles"] <= hi)

    used = sorted({bin_of(r) for r in planned})
    ticks = [
        f"{CLUTTER_BINS[k][0]}–{CLUTTER_BINS[k][1]}" if k < len(CLUTTER_BINS) - 1 else "> 40" for k in used
    ]
    return _panels(planned, bin_of, used, "obstacles in the scene", ticks, path)


def plot_option(rows: Sequence[Row], name: str, path: Path) -> Path:
    """Valid success and clearance against the swept option ``name``."""
    column = f"option_{name}"
    mine = [r for r in rows if r.get(column) is not None]
    values = list(dict.fromkeys(r[column] for r in mine))
    return _panels(mine, lambda r: r[column], values, name, [str(v) for v in values], path)


def plot_time_cdf(rows: Sequence[Row], path: Path) -> Path:
    """Cumulative distribution of planning time per method label."""
    fig = Figure(figsize=(5.5, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for label in _labels(rows):
        times = np.sort(
            [r["compute_time"] for r in rows if r["label"] == label and r["compute_time"] is not None]
        )
        if times.size:
            ax.step(times, np.arange(1, times.size + 1) / times.size * 100, where="post", label=label)
    ax.set_xscale("log")
    ax.set_xlabel("planning time (s)")
    ax.set_ylabel("plans (%)")
    ax.grid(alpha=0.3, which="both")
    if ax.lines:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return path

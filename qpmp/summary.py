"""One-line summaries of evaluation reports, as plain-text and Markdown tables."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from qpmp.evaluate import Report

COLUMNS = (
    "task",
    "method",
    "status",
    "steps",
    "time (s)",
    "worst final d / φ",
    "R₀ drift",
    "min ‖P−P_obs‖ (3)",
    "whole-arm clearance",
    "limit violations / worst",
    "peak speed / limit",
    "switch jump / median",
)


def clearance_mm(clearance: float, geom: str) -> str:
    """A clearance in mm, signed; "—" where the scene has no obstacle (no nearest geom)."""
    return f"{clearance * 1000:+.0f} mm" if geom else "—"


def row(report: Report) -> list[str]:
    """The :data:`COLUMNS` of one report, formatted."""
    worst_d = max((w.position_error for w in report.waypoints), default=float("nan"))
    worst_phi = max((w.phi for w in report.waypoints), default=float("nan"))
    drift = "—" if report.orientation_drift is None else f"{np.degrees(report.orientation_drift):.2f}°"
    ee = "—" if report.ee_obstacle_distance is None else f"{report.ee_obstacle_distance:.3f} m"
    jumps = [j.ratio_to_median for j in report.switch_jumps]
    geom = report.clearance_pair[0]  # "" without obstacles
    return [
        report.task,
        report.method,
        report.status,
        str(report.steps),
        f"{report.compute_time:.3f}",
        f"{worst_d * 1000:.1f} mm / {worst_phi:.4f}",
        drift,
        ee,
        f"{clearance_mm(report.clearance, geom)} ({geom})" if geom else "— (no obstacles)",
        f"{report.joint_limit_violations} / {report.joint_limit_worst:.3f} rad",
        f"{report.speed_ratio:.2f}×",
        f"{max(jumps):.1f}×" if jumps else "— (no switch)",
    ]


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table with aligned columns."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    lines = [" | ".join(str(h).ljust(w) for h, w in zip(header, widths, strict=True))]
    lines.append("-+-".join("-" * w for w in widths))
    lines += [" | ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)

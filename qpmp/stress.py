"""The stress run's tables, from the rows of the ``stress`` sweep preset (:mod:`qpmp.sweeps.presets`).

Part 0 (easy tasks), per robot and method: success, valid success (SUCCESS and no penetration of
any kind, no limit or velocity violation), statuses, penetrating plans (negative whole-arm
clearance, MuJoCo's measurement) and the deepest, own-body and self penetrations, limit and
velocity violations, escapes, the smallest clearance and planning-time percentiles, for the
B-matrix rule, the local QP alone and the QP with its OMPL escape. Part 1 (structured families),
per robot and family: valid success among the feasible tasks, and whether the labelled-infeasible
ones end INFEASIBLE and how fast. The QP must show no penetration of any kind and no limit
violation.

    qpmp sweep --preset stress --out docs/stress      # then qpmp compare --out docs reads it
"""

from __future__ import annotations

import collections
from collections.abc import Sequence
from typing import Any

from qpmp.sweeps.report import Row, stats

HEADER = [
    "robot/method",
    "plans",
    "success",
    "valid success",
    "statuses",
    "penetrating (deepest)",
    "min clearance",
    "own-body/self penetrating (min)",
    "outside limits",
    "over speed",
    "escaped",
    "time p50/p90/p99 (ms)",
]
FAMILY_HEADER = [
    "robot/family",
    "tasks",
    "feasible",
    "valid success (feasible)",
    "statuses (feasible)",
    "infeasible → INFEASIBLE",
    "infeasible max time (s)",
    "penetrating / own body / outside limits",
    "escaped",
    "time p50/p90 (s)",
]


def _by(rows: Sequence[Row], part: int, key: str) -> dict[str, list[Row]]:
    out: dict[str, list[Row]] = {}
    for row in rows:
        if row["part"] == part:
            out.setdefault(f"{row['robot']}/{row[key]}", []).append(row)
    return dict(sorted(out.items()))


def easy_results(rows: Sequence[Row]) -> dict[str, dict[str, Any]]:
    """Part 0's figures per ``robot/method label``."""
    return {key: stats(members) for key, members in _by(rows, 0, "label").items()}


def family_results(rows: Sequence[Row]) -> dict[str, dict[str, Any]]:
    """Part 1's figures per ``robot/family``, with the feasible tasks' statuses and the slowest
    labelled-infeasible plan."""
    out = {}
    for key, members in _by(rows, 1, "family").items():
        feasible = [r for r in members if r["feasible"]]
        blocked = [
            r["compute_time"] for r in members if r["feasible"] is False and r["compute_time"] is not None
        ]
        out[key] = {
            **stats(members),
            "statuses_feasible": dict(collections.Counter(r["status"] for r in feasible)),
            "infeasible_max_time_s": max(blocked, default=None),
        }
    return out


def _ms(values: Sequence[float] | None) -> str:
    return "/".join(f"{v:.0f}" for v in values) if values else "–"


def rows(results: dict[str, dict[str, Any]]) -> list[list[str]]:
    """One :data:`HEADER` row per robot and method."""
    out = []
    for key, r in results.items():
        low, own = r["min_clearance_m"], r["min_own_clearance_m"]
        out.append(
            [
                key,
                str(r["tasks"]),
                f"{r['success_rate']:.1%}",
                f"{r['valid_success_rate']:.1%}",
                " ".join(f"{k}:{v}" for k, v in r["statuses"].items()),
                f"{r['penetrating_plans']} ({max(0.0, -(low or 0.0)) * 1000:.0f} mm)",
                "–" if low is None else f"{low * 1000:+.1f} mm",
                f"{r['own_penetrating_plans']} (" + ("–" if own is None else f"{own * 1000:+.1f} mm") + ")",
                str(r["plans_outside_joint_limits"]),
                str(r["plans_over_velocity_limits"]),
                str(r["plans_with_escapes"]),
                _ms(r["time_ms_p50_p90_p99"]),
            ]
        )
    return out


def family_rows(results: dict[str, dict[str, Any]]) -> list[list[str]]:
    """One :data:`FAMILY_HEADER` row per robot and family."""
    out = []
    for key, r in results.items():
        rate, worst, times = r["valid_success_rate"], r["infeasible_max_time_s"], r["time_ms_p50_p90_p99"]
        out.append(
            [
                key,
                str(r["tasks"]),
                str(r["feasible"]),
                "–" if rate is None else f"{rate:.1%}",
                " ".join(f"{k}:{v}" for k, v in r["statuses_feasible"].items()),
                f"{r['infeasible_ended_infeasible']}/{r['infeasible']}",
                "–" if worst is None else f"{worst:.2f}",
                f"{r['penetrating_plans']} / {r['own_penetrating_plans']} "
                f"/ {r['plans_outside_joint_limits']}",
                str(r["plans_with_escapes"]),
                "–" if times is None else "/".join(f"{t / 1000:.2f}" for t in times[:2]),
            ]
        )
    return out


def qp_violations(rows: Sequence[Row]) -> int:
    """QP plans (any variant) that penetrate anything or leave the joint limits."""
    return sum(
        1
        for r in rows
        if r["method"] == "qp"
        and r["clearance"] is not None
        and (
            r["clearance"] < 0.0
            or min(r["self_clearance"], r["body_clearance"]) < 0.0
            or (r["joint_limit_violations"] or 0) > 0
        )
    )

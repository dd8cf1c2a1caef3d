"""Named sweeps: ``qpmp sweep --preset NAME``.

* ``stress``: the stress run. Part 0, the *easy* tasks (the ``open`` family: a random start,
  1–3 reachable waypoints, 1–5 boxes near the straight tool path), each planned with the
  report's B-matrix rule, the local QP alone and the QP with its OMPL escape, under the shared
  :data:`STRESS_OPTIONS`; 500 tasks per robot. Part 1, the structured families (shelf, window,
  table, clutter; 10 % labelled infeasible), planned with the QP and its escape at its default
  options; 20 tasks per robot and family.
* ``smoke``: a few tasks of every family with both methods (a quick check of an installation).
"""

from __future__ import annotations

from typing import Any

from qpmp.errors import OptionError
from qpmp.robot import SHIPPED_ROBOTS
from qpmp.scene_families import FAMILIES
from qpmp.sweeps.spec import Part, SweepSpec, Variant

STRESS_OPTIONS: dict[str, Any] = {
    "max_steps": 200,
    "dt": 0.02,
    "stall_time": 0.5,
    "tau": 0.05,
    "near_tau": 0.2,
}
STRESS_VARIANTS = (
    Variant("bmatrix", "bmatrix"),
    Variant("qp, no escape", "qp", {"escape": "none"}),
    Variant("qp", "qp"),
)
STRUCTURED = FAMILIES[1:]

PRESETS: dict[str, SweepSpec] = {
    "stress": SweepSpec(
        (
            Part(SHIPPED_ROBOTS, ("open",), STRESS_VARIANTS, options=STRESS_OPTIONS, seeds=(7,), n=500),
            Part(SHIPPED_ROBOTS, STRUCTURED, (Variant("qp", "qp"),), seeds=(7,), n=20, infeasible_share=0.1),
        ),
        name="stress",
    ),
    "smoke": SweepSpec(
        (Part(SHIPPED_ROBOTS, FAMILIES, (Variant("bmatrix", "bmatrix"), Variant("qp", "qp")), n=2),),
        name="smoke",
    ),
}


def preset(name: str) -> SweepSpec:
    """The preset ``name`` (see the module docstring)."""
    if name not in PRESETS:
        raise OptionError("preset", name, f"unknown preset; choose one of {sorted(PRESETS)}")
    return PRESETS[name]

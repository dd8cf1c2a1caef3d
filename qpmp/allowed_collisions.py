"""The allowed-collision list of a robot model, as MoveIt's setup assistant builds it.

Two bodies of the arm are never checked against each other when

* they are **adjacent**: rigidly joined (the same weld group, e.g. a fixed helper link and its
  parent, or two static bodies), or one weld group is the parent of the other across a joint
  (links joined by one joint, counting the static base as one group); or
* they are **always in contact**: some collision geom of one touches or overlaps some collision geom
  of the other in every one of ``samples`` configurations drawn uniformly within the joint limits
  (seeded, so the list is reproducible); or
* they are **in contact by default**: in contact at the model's reference configuration
  (``qpos0``, clipped to the limits), which MoveIt disables too. On Baxter this is the two
  ``_visual`` capsules that meet at the elbow: their end caps overhang the URDF's cylinders and
  overlap near a straight elbow (-20 mm at zero, -15 mm at the report's start), where the
  cylinders are 72 mm apart.

The list lives in the MJCF as MuJoCo's own ``<contact><exclude body1= body2=/></contact>``
entries; ``tools/allowed_collisions.py`` writes them. Every other pair of bodies with collision
geoms (group 3) counts: the planners' own-body and self rows and the evaluator both read the list
from the compiled model (:func:`excluded_body_pairs`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from itertools import combinations

import mujoco
import numpy as np

from qpmp._typing import Array
from qpmp.robot import Robot

COLLISION_GROUP = 3
SAMPLES = 1000  # configurations sampled for "always in contact"
SEED = 0
DIST_MAX = 1.0  # m: mj_geomDistance's search cutoff (only its sign matters here)


@dataclass(frozen=True)
class AllowedPair:
    """A pair of bodies left out of collision checking, and why (``"adjacent"`` or ``"always"``)."""

    body1: str
    body2: str
    reason: str


def collision_bodies(model: mujoco.MjModel) -> list[int]:
    """Ids of the bodies that carry collision geoms, in body order."""
    return sorted(
        {int(model.geom_bodyid[g]) for g in range(model.ngeom) if model.geom_group[g] == COLLISION_GROUP}
    )


def _weld_parent(model: mujoco.MjModel, body: int) -> int:
    """The weld group of the parent of ``body``'s weld group (-1 for the world's)."""
    root = int(model.body_weldid[body])
    return -1 if root == 0 else int(model.body_weldid[int(model.body_parentid[root])])


def adjacent(model: mujoco.MjModel, a: int, b: int) -> bool:
    """Whether bodies ``a`` and ``b`` are rigidly joined or joined by one joint."""
    wa, wb = int(model.body_weldid[a]), int(model.body_weldid[b])
    return wa == wb or _weld_parent(model, a) == wb or _weld_parent(model, b) == wa


def _contact_counts(
    model: mujoco.MjModel,
    pairs: list[tuple[int, int]],
    samples: int,
    seed: int,
    configuration: Array | None = None,
) -> dict[tuple[int, int], int]:
    """In how many of ``samples`` seeded uniform configurations (or at ``configuration``) each body
    pair is in contact."""
    geoms: dict[int, list[int]] = {}
    for g in range(model.ngeom):
        if model.geom_group[g] == COLLISION_GROUP:
            geoms.setdefault(int(model.geom_bodyid[g]), []).append(g)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    lower, upper = model.jnt_range[:, 0], model.jnt_range[:, 1]
    counts = dict.fromkeys(pairs, 0)
    for _ in range(samples):
        data.qpos[:] = rng.uniform(lower, upper) if configuration is None else configuration
        mujoco.mj_kinematics(model, data)
        for a, b in pairs:
            if any(
                mujoco.mj_geomDistance(model, data, ga, gb, DIST_MAX, None) <= 0.0
                for ga in geoms[a]
                for gb in geoms[b]
            ):
                counts[(a, b)] += 1
    return counts


def allowed_collisions(model: mujoco.MjModel, samples: int = SAMPLES, seed: int = SEED) -> list[AllowedPair]:
    """The allowed-collision list of ``model`` (its own ``<exclude>`` entries are not read)."""
    out, candidates = [], []
    for a, b in combinations(collision_bodies(model), 2):
        if adjacent(model, a, b):
            out.append(AllowedPair(model.body(a).name, model.body(b).name, "adjacent"))
        else:
            candidates.append((a, b))
    counts = _contact_counts(model, candidates, samples, seed)
    default = np.clip(model.qpos0, model.jnt_range[:, 0], model.jnt_range[:, 1])
    at_default = _contact_counts(model, candidates, 1, seed, configuration=default)
    for a, b in candidates:
        if counts[(a, b)] == samples:
            out.append(AllowedPair(model.body(a).name, model.body(b).name, "always"))
        elif at_default[(a, b)]:
            out.append(AllowedPair(model.body(a).name, model.body(b).name, "default"))
    return out


def contact_section(pairs: list[AllowedPair], indent: str = "  ") -> list[str]:
    """The ``<contact>`` element listing ``pairs`` as MJCF lines."""
    lines = [f"{indent}<contact>"]
    reasons = (
        ("adjacent", "adjacent bodies"),
        ("always", f"in contact in all {SAMPLES} sampled configurations (seed {SEED})"),
        ("default", "in contact at the reference configuration"),
    )
    for reason, text in reasons:
        chosen = [p for p in pairs if p.reason == reason]
        if chosen:
            lines.append(f"{indent}  <!-- {text} -->")
            lines += [f'{indent}  <exclude body1="{p.body1}" body2="{p.body2}"/>' for p in chosen]
    lines.append(f"{indent}</contact>")
    return lines


def excluded_body_pairs(model: mujoco.MjModel) -> set[tuple[int, int]]:
    """The model's ``<exclude>`` entries as (smaller, larger) body-id pairs."""
    pairs = set()
    for signature in model.exclude_signature:
        a, b = int(signature) >> 16, int(signature) & 0xFFFF
        pairs.add((min(a, b), max(a, b)))
    return pairs


_CONTACT = re.compile(r"\n[ \t]*<contact>.*?</contact>[ \t]*", re.DOTALL)


def with_contact_section(mjcf: str, samples: int = SAMPLES, seed: int = SEED) -> str:
    """``mjcf`` (an MJCF document as text) with its ``<contact>`` element replaced by the computed
    allowed-collision list (inserted before ``</mujoco>`` if it had none)."""
    bare = _CONTACT.sub("", mjcf)
    model = Robot.from_xml(bare).model  # (a ModelError for text that is not a qpmp robot)
    lines = contact_section(allowed_collisions(model, samples, seed))
    head, tail = bare.rsplit("</mujoco>", 1)
    return head + "\n".join(lines) + "\n</mujoco>" + tail

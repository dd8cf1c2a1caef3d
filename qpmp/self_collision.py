r"""Signed distances between the robot's own collision geoms: self pairs and own-body pairs.

A **self** pair is two geoms that both move with the joints (and, while it is carried, the product
against the arm's links); an **own-body** pair is a moving geom (or the product) against one of the
robot's static geoms (Baxter's torso and pedestal, the elbow arm's base column). Which pairs count
is the model's allowed-collision list (:mod:`qpmp.allowed_collisions`): pairs of bodies listed as
MuJoCo ``<exclude>`` entries are left out; the product is not checked against the link it hangs
from or that link's neighbours.

Every pair :math:`(a, b)` gets the signed distance :math:`d`, witness points :math:`p_a`,
:math:`p_b` and the unit normal :math:`\hat n` from :math:`b` towards :math:`a`, so that
:math:`\dot d = \hat n^\top(\dot p_a - \dot p_b)` to first order. A capsule or sphere is its core
segment (or point) swept by its radius, so between two of them the distance is the closed-form
segment–segment distance less both radii. A pair with a box (a static box, the product) goes to
FCL as in :mod:`qpmp.collision`: the cores as triangle meshes, exact triangle–triangle distance,
and FCL's signed distance on the primitive shapes when the cores touch or one holds the other.
Pairs whose segment bound (a box counts as its bounding sphere) is at least ``max_distance`` are
reported as that bound, ``exact = False``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import fcl
import numpy as np
from numpy.typing import ArrayLike, NDArray

from qpmp._options import is_switch
from qpmp._typing import Array
from qpmp.allowed_collisions import adjacent, excluded_body_pairs
from qpmp.collision import (
    CollisionChecker,
    GeomPoses,
    check_below,
    check_product,
    check_query,
    core_shapes,
    fcl_distance,
    product_geom,
)
from qpmp.errors import OptionError
from qpmp.robot import Robot, check_robot
from qpmp.scene import Box, Product

_TOUCH = 1e-9
_EPS = 1e-12
FEW_PAIRS = 8  # up to this many pairs, segment_distances works on Python floats


@dataclass(frozen=True)
class PairDistances:
    """Distances of every counted pair; ``a``/``b`` index :attr:`SelfCollisionChecker.geoms`.

    ``distance`` (P,), ``exact`` (P,), ``point_a``, ``point_b``, ``normal`` (P, 3), NaN where not
    exact; ``normal`` points from ``b`` to ``a``.
    """

    distance: Array
    exact: NDArray[np.bool_]
    point_a: Array
    point_b: Array
    normal: Array

    def min_distance(self) -> float:
        """Smallest distance over all pairs (``inf`` with none)."""
        return float(self.distance.min()) if self.distance.size else float("inf")


def _crossing_normal(axis_a: Array, axis_b: Array, offset: Array) -> Array:
    """Unit separating directions (P, 3) for capsule cores that meet: across both axes where they
    are not parallel, else ``offset`` (centre of a less centre of b) off the shared axis, else any
    direction across it. (FCL's EPA did not return on coaxial capsules.)"""
    n = np.cross(axis_a, axis_b)
    n *= np.sign(np.vecdot(n, offset))[:, None] + (np.vecdot(n, offset) == 0.0)[:, None]
    lateral = offset - np.vecdot(offset, axis_a)[:, None] * axis_a
    any_across = np.cross(axis_a, np.where(np.abs(axis_a[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    for candidate in (lateral, any_across):
        weak = np.linalg.norm(n, axis=1) < 1e-9
        n[weak] = candidate[weak]
    return n / np.linalg.norm(n, axis=1)[:, None]


def collision_pairs(robot: Robot, product: Product | None = None) -> list[tuple[int, int]]:
    """Pairs ``(a, b)`` of indices into the robot's collision geoms (and ``len(collision_geoms)``
    for the product) that count: different bodies, ``a`` moving, not both static, not excluded,
    and for the product not the tool's link or its neighbours. Own-body pairs have ``b`` static."""
    model = robot.model
    excluded = excluded_body_pairs(model)
    geoms = robot.collision_geoms
    pairs = []
    for i, gi in enumerate(geoms):
        for j in range(i + 1, len(geoms)):
            gj = geoms[j]
            if gi.static and gj.static:
                continue
            bodies = (min(gi.body_id, gj.body_id), max(gi.body_id, gj.body_id))
            if gi.body_id == gj.body_id or bodies in excluded:
                continue
            pairs.append((j, i) if gi.static else (i, j))
    if product is not None:
        tool_body = int(model.site_bodyid[robot.tool_site])
        pairs += [(len(geoms), k) for k, g in enumerate(geoms) if not adjacent(model, tool_body, g.body_id)]
    return pairs


def segment_distances(p1: Array, q1: Array, p2: Array, q2: Array) -> tuple[Array, Array, Array]:
    """Closest points of segments ``p1 q1`` and ``p2 q2`` (arrays of shape (P, 3)) and their
    distances (Ericson, Real-Time Collision Detection, 5.1.9), vectorised; a segment may be a point.
    Up to FEW_PAIRS pairs, the same arithmetic runs on Python floats (:func:`_few_segment_distances`):
    a numpy call costs more than one pair's whole closed form."""
    if len(p1) <= FEW_PAIRS:
        return _few_segment_distances(p1, q1, p2, q2)
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    ae = a * e
    denom = ae - b * b
    line = e > _EPS  # the second segment is not a point
    first = a > _EPS
    # s on the first segment's line nearest the second's (0 where the lines are parallel), clamped
    skew = denom > _EPS * np.maximum(ae, _EPS)
    s = _unit_clamp(np.divide(b * f - c * e, denom, out=np.zeros_like(a), where=skew))
    t = np.divide(b * s + f, e, out=np.zeros_like(a), where=line)
    s_low = _unit_clamp(np.divide(-c, a, out=np.zeros_like(a), where=first))
    s_high = _unit_clamp(np.divide(b - c, a, out=np.zeros_like(a), where=first))
    s = np.where(t < 0.0, s_low, np.where(t > 1.0, s_high, s))
    s = np.where(line, s, s_low)  # the second segment is a point: its nearest point on the first
    t = _unit_clamp(t)
    c1 = p1 + s[:, None] * d1
    c2 = p2 + t[:, None] * d2
    gap = c1 - c2
    gap *= gap
    return c1, c2, np.sqrt(np.add.reduce(gap, axis=1))  # np.linalg.norm(c1 - c2, axis=1), its own sum


def _few_segment_distances(p1: Array, q1: Array, p2: Array, q2: Array) -> tuple[Array, Array, Array]:
    """:func:`segment_distances`, pair by pair in Python floats (:func:`_segment_closest`)."""
    near_a: list[tuple[float, float, float]] = []
    near_b: list[tuple[float, float, float]] = []
    gaps: list[float] = []
    for e1, e2, e3, e4 in zip(p1.tolist(), q1.tolist(), p2.tolist(), q2.tolist(), strict=True):
        a, b, gap = _segment_closest(e1, e2, e3, e4)
        near_a.append(a)
        near_b.append(b)
        gaps.append(gap)
    return (
        np.array(near_a).reshape(-1, 3),
        np.array(near_b).reshape(-1, 3),
        np.array(gaps, dtype=float),
    )


def _segment_closest(
    p1: Sequence[float], q1: Sequence[float], p2: Sequence[float], q2: Sequence[float]
) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """Closest points and distance of segments ``p1 q1`` and ``p2 q2`` (three floats each), operation
    for operation as :func:`segment_distances` on arrays (its dot products sum as numpy's
    ``einsum`` does: the first and third terms first), so that both give the same bits."""
    x1, y1, z1 = p1
    x2, y2, z2 = q1
    x3, y3, z3 = p2
    x4, y4, z4 = q2
    d1x, d1y, d1z = x2 - x1, y2 - y1, z2 - z1
    d2x, d2y, d2z = x4 - x3, y4 - y3, z4 - z3
    rx, ry, rz = x1 - x3, y1 - y3, z1 - z3
    a = (d1x * d1x + d1z * d1z) + d1y * d1y
    e = (d2x * d2x + d2z * d2z) + d2y * d2y
    f = (d2x * rx + d2z * rz) + d2y * ry
    c = (d1x * rx + d1z * rz) + d1y * ry
    b = (d1x * d2x + d1z * d2z) + d1y * d2y
    ae = a * e
    denom = ae - b * b
    s = _clamp((b * f - c * e) / denom) if denom > _EPS * max(ae, _EPS) else 0.0
    t = (b * s + f) / e if e > _EPS else 0.0
    if e <= _EPS or t < 0.0:  # the second segment is a point, or s's nearest lies before it
        s = _clamp(-c / a) if a > _EPS else 0.0
    elif t > 1.0:
        s = _clamp((b - c) / a) if a > _EPS else 0.0
    t = _clamp(t)
    ax, ay, az = x1 + s * d1x, y1 + s * d1y, z1 + s * d1z
    bx, by, bz = x3 + t * d2x, y3 + t * d2y, z3 + t * d2z
    gx, gy, gz = ax - bx, ay - by, az - bz
    return (ax, ay, az), (bx, by, bz), math.sqrt((gx * gx + gy * gy) + gz * gz)


def _clamp(x: float) -> float:
    """``x`` clamped to [0, 1] (as :func:`_unit_clamp`)."""
    return min(max(x, 0.0), 1.0)


def _unit_clamp(x: Array) -> Array:
    """``x`` clamped to [0, 1], in place."""
    np.maximum(x, 0.0, out=x)
    return np.minimum(x, 1.0, out=x)


class SelfCollisionChecker:
    """Distances of the counted self and own-body pairs of one robot (and its carried product)."""

    def __init__(self, robot: Robot, product: Product | None = None) -> None:
        check_robot(robot)
        check_product(product)
        self.robot = robot
        self.product = product
        geoms = [*robot.collision_geoms, *([product_geom(robot, product)] if product is not None else [])]
        self.geoms = tuple(geoms)
        pairs = collision_pairs(robot, product)
        self.a = np.array([p[0] for p in pairs], dtype=np.intp)
        self.b = np.array([p[1] for p in pairs], dtype=np.intp)
        self.kind = ["body" if self.geoms[b].static else "self" for _, b in pairs]
        self.pair_names = [f"({self.geoms[a].name}, {self.geoms[b].name})" for a, b in pairs]
        self._product_pairs = (
            (self.a == len(geoms) - 1) if product is not None else np.zeros(len(pairs), bool)
        )
        self._half = np.array([g.size[1] if g.shape == "capsule" else 0.0 for g in self.geoms])
        self._radius = np.array([0.0 if g.shape == "box" else g.size[0] for g in self.geoms])
        self._bound_radius = np.array(
            [g.size[0] if g.shape != "box" else g.bounding_radius for g in self.geoms]
        )
        self._sphere_radius = np.array([g.bounding_radius for g in self.geoms])  # about the centre
        # the same, as Python floats, for the few-pairs path of :meth:`smallest_distance`
        self._pair_geoms = list(zip(self.a.tolist(), self.b.tolist(), strict=True))
        self._radii, self._bound_radii = self._radius.tolist(), self._bound_radius.tolist()
        is_box = np.array([g.shape == "box" for g in self.geoms])
        self._is_box = is_box
        # Own-body pairs with an axis-aligned static box go to a CollisionChecker whose obstacles are
        # those boxes (its sphere-chain pre-filter is tighter than one bounding sphere per box).
        robot.forward(np.clip(np.zeros(robot.n), robot.lower, robot.upper))
        frames = robot.data.geom_xmat[[g.geom_id for g in robot.collision_geoms]]
        unturned = np.isclose(frames, np.eye(3).ravel()).all(axis=1)  # (np.allclose, geom by geom)
        aligned = [
            k for k, g in enumerate(robot.collision_geoms) if g.static and g.shape == "box" and unturned[k]
        ]
        boxes = [
            Box(
                robot.data.geom_xpos[robot.collision_geoms[k].geom_id],
                2.0 * np.array(robot.collision_geoms[k].size),
            )
            for k in aligned
        ]
        moving = [k for k, g in enumerate(self.geoms) if not g.static]
        box_pairs = np.array([int(b) in aligned for b in self.b], dtype=bool)
        self._box_pairs = np.flatnonzero(box_pairs)
        self._box_index = np.array(
            [
                moving.index(int(self.a[k])) * len(aligned) + aligned.index(int(self.b[k]))
                for k in self._box_pairs
            ],
            dtype=np.intp,
        )
        self._box_slot = np.full(len(pairs), -1, dtype=np.intp)  # pair -> its row of _box_pairs
        self._box_slot[self._box_pairs] = np.arange(len(self._box_pairs))
        others = np.flatnonzero(~box_pairs)
        self._segment_pairs = others  # the closed form (with FCL for the few pairs with a moving box)
        self._segment_pairs_free = others[~self._product_pairs[others]]  # while not carrying
        skip = np.ones(len(moving) * len(aligned), dtype=bool)
        skip[self._box_index] = False
        self._boxes = CollisionChecker(robot, boxes, product, moving_only=True, skip=skip)
        self._moving = np.array(moving, dtype=np.intp)  # the box checker's geoms among ours
        # the broad phase of :meth:`near_pairs` for the pairs without a static box: both geoms
        # and their two bounding radii
        self._broad_pairs = (self.a[others], self.b[others])
        self._broad_radii = self._sphere_radius[self.a[others]] + self._sphere_radius[self.b[others]]
        self._fcl_pairs = (is_box[self.a] | is_box[self.b]) & ~box_pairs
        cores = [core_shapes(g) for g in self.geoms]
        self._core_objects = [fcl.CollisionObject(mesh, fcl.Transform()) for mesh, _, _ in cores]
        self._shape_objects = [fcl.CollisionObject(prim, fcl.Transform()) for _, prim, _ in cores]
        self._plain_request = fcl.DistanceRequest(enable_nearest_points=True)
        self._signed_request = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        self._result = fcl.DistanceResult()  # reused by every query (fcl_distance)
        self._poses = GeomPoses(robot, [g.geom_id for g in robot.collision_geoms], product)

    @property
    def n_pairs(self) -> int:
        """Number of counted pairs."""
        return len(self.a)

    def geom_poses(self, q: ArrayLike) -> tuple[Array, Array]:
        """World positions (k, 3) and rotations (k, 3, 3) of every geom, the product's last
        (:class:`qpmp.collision.GeomPoses`' buffers: read them, do not write them)."""
        return self._poses(q)

    def distances(
        self,
        q: ArrayLike,
        max_distance: float = np.inf,
        carrying: bool = False,
        pairs: ArrayLike | None = None,
        witnesses: bool = True,
    ) -> PairDistances:
        """Signed distance, witness points and normal of every counted pair at ``q``; the product's
        pairs only when ``carrying`` (``inf`` otherwise). With ``pairs`` (indices), only those are
        measured; the others read ``inf`` (``exact`` False). Without ``witnesses`` the capsule
        pairs' witness points and normals are left NaN (the distances are the same). The arguments
        are checked (:func:`qpmp.collision.check_query`); :meth:`measure` is the same without the
        checks, for the planner's calls of every step."""
        arr, index = check_query(self.robot, q, max_distance, carrying, pairs, self.n_pairs)
        if not is_switch(witnesses):
            raise OptionError("witnesses", witnesses, "expected true or false")
        return self.measure(arr, max_distance, carrying, index, witnesses)

    def measure(
        self,
        q: ArrayLike,
        max_distance: float = np.inf,
        carrying: bool = False,
        pairs: NDArray[np.intp] | None = None,
        witnesses: bool = True,
    ) -> PairDistances:
        """:meth:`distances` without checking its arguments."""
        P = len(self.a)
        distance, exact = np.full(P, np.inf), np.zeros(P, dtype=bool)
        witness = np.full((3, P, 3), np.nan)
        point_a, point_b, normal = witness[0], witness[1], witness[2]
        if pairs is not None and not len(pairs):  # nothing to measure: no forward kinematics
            return PairDistances(distance, exact, point_a, point_b, normal)
        pos, rot = self.geom_poses(q)
        cutoff = max(max_distance, 0.0)
        if pairs is None:
            k, i, box_pairs = self._box_pairs, self._box_index, None
            pairs = self._segment_pairs if carrying else self._segment_pairs_free
        else:
            slot = self._box_slot[pairs]
            k = pairs[slot >= 0]
            i = self._box_index[slot[slot >= 0]]
            box_pairs = i
            pairs = pairs[(slot < 0) & (carrying | ~self._product_pairs[pairs])]
        if k.size:
            boxes = self._boxes.distances_from_poses(
                pos[self._moving], rot[self._moving], max_distance, carrying, pairs=box_pairs
            )
            measured = boxes.exact[i]
            distance[k], exact[k] = boxes.distance[i], measured
            if measured.any():  # (the other pairs' witnesses are NaN there as here)
                k, i = k[measured], i[measured]
                point_a[k], point_b[k] = boxes.point_robot[i], boxes.point_obstacle[i]
                normal[k] = boxes.normal[i]
        if not pairs.size:
            return PairDistances(distance, exact, point_a, point_b, normal)
        a, b = self.a[pairs], self.b[pairs]
        axis = rot[:, :, 2] * self._half[:, None]
        pa, pb, d_core = segment_distances(
            pos[a] - axis[a], pos[a] + axis[a], pos[b] - axis[b], pos[b] + axis[b]
        )
        bound = d_core - self._bound_radius[a] - self._bound_radius[b]
        distance[pairs] = bound
        exact[pairs] = close = bound < cutoff
        closed_form = close & ~self._fcl_pairs[pairs] & (d_core > _TOUCH)
        if witnesses and closed_form.any():
            k = pairs[closed_form]
            n = (pa[closed_form] - pb[closed_form]) / d_core[closed_form, None]
            normal[k] = n
            point_a[k] = pa[closed_form] - self._radius[a[closed_form], None] * n
            point_b[k] = pb[closed_form] + self._radius[b[closed_form], None] * n
        crossing = close & ~self._fcl_pairs[pairs] & ~closed_form  # capsule cores that meet
        if crossing.any():
            k = pairs[crossing]
            distance[k] = -(self._radius[a[crossing]] + self._radius[b[crossing]])
        if witnesses and crossing.any():
            n = _crossing_normal(
                rot[a[crossing], :, 2], rot[b[crossing], :, 2], pos[a[crossing]] - pos[b[crossing]]
            )
            normal[k] = n
            point_a[k] = pa[crossing] - self._radius[a[crossing], None] * n
            point_b[k] = pb[crossing] + self._radius[b[crossing], None] * n
        for k in pairs[close & self._fcl_pairs[pairs]].tolist():
            distance[k], point_a[k], point_b[k], normal[k] = self._fcl_pair(
                int(self.a[k]), int(self.b[k]), pos, rot
            )
        return PairDistances(distance, exact, point_a, point_b, normal)

    def near_pairs(self, q: ArrayLike, below: float, carrying: bool = False) -> NDArray[np.intp]:
        """The counted pairs (indices) whose geoms' bounding spheres come within ``below`` of each
        other at ``q`` (of the box, for a pair with an aligned static box), the product's only when
        ``carrying``: every pair :meth:`distances` can find closer than ``below`` is among them. A
        broad phase for a query that asks only whether some pair is that close:
        ``distances(q, pairs=near_pairs(q, d))`` reads every pair closer than ``d`` as
        :meth:`distances` does."""
        check_below(below)
        pos, _ = self.geom_poses(q)
        bound = np.empty(len(self.a))
        box_gaps = self._boxes.bounding_gaps(pos[self._moving])  # (the box checker's pair order)
        bound[self._box_pairs] = box_gaps.reshape(-1)[self._box_index]
        a, b = self._broad_pairs
        gap = pos[a] - pos[b]
        bound[self._segment_pairs] = np.sqrt(np.vecdot(gap, gap)) - self._broad_radii
        near = bound < below
        if not carrying:
            near &= ~self._product_pairs
        return np.flatnonzero(near)

    def smallest_distance(self, q: ArrayLike, below: float, carrying: bool = False) -> float:
        """The smallest distance of any counted pair at ``q`` as :meth:`distances` reads it, where
        that is less than ``below``; a value of at least ``below`` otherwise. Only the pairs the
        broad phase keeps (:meth:`near_pairs`) are measured, by the same arithmetic as there, and no
        array over every pair is built: for a test that asks only whether some pair is that close."""
        pairs = self.near_pairs(q, below, carrying)
        if not pairs.size:
            return np.inf
        pos, rot = self.geom_poses(q)
        slot = self._box_slot[pairs]
        boxed = slot >= 0
        smallest = np.inf
        if boxed.any():
            smallest = self._boxes.smallest_distance_from_poses(
                pos[self._moving], rot[self._moving], below, self._box_index[slot[boxed]]
            )
        pairs = pairs[~boxed]
        if not pairs.size:
            return smallest
        if len(pairs) > FEW_PAIRS:  # the arrays' arithmetic of :meth:`distances`
            return min(smallest, self.measure(q, below, carrying, pairs, witnesses=False).min_distance())
        return min(smallest, self._smallest_few(pairs, pos, rot, max(below, 0.0)))

    def _smallest_few(self, pairs: NDArray[np.intp], pos: Array, rot: Array, cutoff: float) -> float:
        """The smallest distance of up to FEW_PAIRS ``pairs`` without a static box, where below
        ``cutoff``, pair by pair in Python floats (:func:`_segment_closest`: the bits of
        :meth:`distances`)."""
        axis = rot[:, :, 2] * self._half[:, None]
        starts, ends = (pos - axis).tolist(), (pos + axis).tolist()
        smallest = np.inf
        for k in pairs.tolist():
            a, b = self._pair_geoms[k]
            d_core = _segment_closest(starts[a], ends[a], starts[b], ends[b])[2]
            distance = d_core - self._bound_radii[a] - self._bound_radii[b]
            if distance < cutoff:
                if self._fcl_pairs[k]:
                    distance = self._fcl_pair(a, b, pos, rot)[0]
                elif d_core <= _TOUCH:  # capsule cores that meet
                    distance = -(self._radii[a] + self._radii[b])
            smallest = min(smallest, distance)
        return float(smallest)

    def pair_bounds(self, q: ArrayLike, carrying: bool, pairs: NDArray[np.intp]) -> Array:
        """Lower bounds, where positive, on the distances of ``pairs`` at ``q`` (len(pairs),), without
        exact distances: the box checker's pre-filter for pairs with a static box, else the bounding
        spheres' ``‖c_a - c_b‖ - ρ_a - ρ_b``. The product's pairs read ``inf`` while not
        ``carrying``, as in :meth:`distances`."""
        pos, rot = self.geom_poses(q)
        bound = np.empty(len(pairs))
        slot = self._box_slot[pairs]
        boxed = slot >= 0
        if boxed.any():
            bound[boxed] = self._boxes.pair_lower_bounds(
                pos[self._moving], rot[self._moving], self._box_index[slot[boxed]]
            )
        free = ~boxed
        if free.any():
            a, b = self.a[pairs[free]], self.b[pairs[free]]
            gap = pos[a] - pos[b]
            bound[free] = np.sqrt(np.vecdot(gap, gap)) - self._sphere_radius[a] - self._sphere_radius[b]
        if not carrying:
            bound[self._product_pairs[pairs]] = np.inf
        return bound

    def _holds(self, box: int, other: int, pos: Array, rot: Array) -> bool:
        """Whether box geom ``box`` holds the centre of geom ``other`` (surface meshes miss that)."""
        local = rot[box].T @ (pos[other] - pos[box])
        return bool(np.all(np.abs(local) <= np.asarray(self.geoms[box].size)))

    def _fcl_pair(self, a: int, b: int, pos: Array, rot: Array) -> tuple[float, Array, Array, Array]:
        poses = [fcl.Transform(rot[g], pos[g]) for g in (a, b)]
        self._core_objects[a].setTransform(poses[0])
        self._core_objects[b].setTransform(poses[1])
        d_core, pa, pb = fcl_distance(
            self._core_objects[a], self._core_objects[b], self._plain_request, self._result
        )
        ra, rb = self._radius[a], self._radius[b]
        contained = (self._is_box[a] and self._holds(a, b, pos, rot)) or (
            self._is_box[b] and self._holds(b, a, pos, rot)
        )
        if d_core > _TOUCH and not contained:
            n = (pa - pb) / d_core
            return d_core - ra - rb, pa - ra * n, pb + rb * n, n
        self._shape_objects[a].setTransform(poses[0])
        self._shape_objects[b].setTransform(poses[1])
        d, pa, pb = fcl_distance(
            self._shape_objects[a], self._shape_objects[b], self._signed_request, self._result
        )
        n = (pa - pb) / d if d < -_TOUCH else (pos[a] - pos[b]) / max(np.linalg.norm(pos[a] - pos[b]), _EPS)
        return (min(d, -(ra + rb)) if d_core <= _TOUCH and not contained else d), pa, pb, n

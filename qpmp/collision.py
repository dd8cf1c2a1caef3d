r"""Signed distances between the robot's collision geoms and box obstacles, with python-fcl.

For every (robot geom, obstacle) pair, :meth:`CollisionChecker.distances` returns the signed
distance :math:`d` (negative when they overlap), the witness points on the robot geom
:math:`p_r` and on the obstacle :math:`p_o`, and the unit normal :math:`\hat n` from the obstacle
towards the robot, so that moving the robot's witness point along :math:`\hat n` increases
:math:`d` to first order: :math:`\dot d = \hat n^\top \dot p_r`.

How FCL is used. Each robot geom is its *core* swept by a ball of radius :math:`r`: a capsule is
a segment, a sphere a point, a box itself (:math:`r = 0`). Cores and obstacles are given to FCL as
triangle meshes (``BVHModel``; a segment is a degenerate triangle), whose distance FCL computes
with exact triangle–triangle geometry, and the radius is subtracted:

.. math:: d = d_{core} - r,\qquad \hat n = (p_{core} - p_o)/d_{core},\qquad p_r = p_{core} - r\hat n.

This is exact for separated cores (a capsule is a segment swept by a ball). FCL's GJK path for
primitive shapes is not used for separated pairs: in python-fcl 0.7 it returns distances that are
too large by up to centimetres for axis-aligned boxes and segments (FCL issue #508, and the
binding passes the solver type where FCL expects ``rel_err``, so ``GST_INDEP`` cannot be chosen).
When a core touches or enters its obstacle (penetration deeper than :math:`r`), FCL's signed
distance on the primitive shapes (GJK + EPA) gives the depth, bounded above by :math:`-r`.

A vectorised pre-filter bounds every pair from below by spheres that cover the geom (a chain of
SUB_SPHERES along a capsule, one bounding sphere otherwise), ``min_s (dist(c_s, box) - r_s)``,
and skips FCL for pairs whose bound is at least ``max_distance``: their distance is reported as
that lower bound with ``exact = False`` and NaN witness points. From BROADPHASE_OBSTACLES boxes
on, one bounding sphere per geom first picks the boxes that get the chains.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import fcl
import numpy as np
from numpy.typing import ArrayLike, NDArray

from qpmp._options import is_count, is_number, is_switch
from qpmp._typing import Array
from qpmp.errors import OptionError
from qpmp.robot import CollisionGeom, Robot, check_robot
from qpmp.scene import PRODUCT_GEOM, Box, Product, check_boxes

# Core distances below this count as touching: the normal comes from the deep-penetration path.
_TOUCH = 1e-9
_UNSET = sys.float_info.max  # a DistanceResult's min_distance before any query
SUB_SPHERES = 4  # spheres per capsule in the pre-filter
BROADPHASE_OBSTACLES = 8  # from this many obstacles on, the pre-filter starts with one sphere per geom
AXIS_SAMPLES = 5  # spheres along a capsule's axis that add collision rows (qpmp.planners.limits)
# FCL shapes kept per shape and size (python-fcl's objects keep a reference to their geometry
# and never free it themselves, so one geometry serves many objects): every checker of a plan,
# and of every plan of a sweep, builds the robot's same ones.
SHAPE_CACHE = 4096

_CUBE_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_CUBE_TRIANGLES = np.array(
    [
        tri
        for a, b, c, d in (
            (0, 1, 3, 2),
            (4, 6, 7, 5),
            (0, 4, 5, 1),
            (2, 3, 7, 6),
            (0, 2, 6, 4),
            (1, 5, 7, 3),
        )
        for tri in ((a, b, c), (a, c, d))
    ]
)


@dataclass(frozen=True)
class Distances:
    """Distances of every (robot geom, obstacle) pair, flattened as ``pair = geom * n_obstacles + obstacle``.

    ``distance`` (P,), ``exact`` (P,) bool, ``point_robot``, ``point_obstacle``, ``normal`` (P, 3)
    (NaN where not exact), ``geom`` and ``obstacle`` (P,) the pair's indices into
    ``robot.collision_geoms`` and the obstacle list.
    """

    distance: Array
    exact: NDArray[np.bool_]
    point_robot: Array
    point_obstacle: Array
    normal: Array
    geom: NDArray[np.intp]
    obstacle: NDArray[np.intp]

    def min_distance(self) -> float:
        """Smallest distance over all pairs (``inf`` with no pairs)."""
        return float(self.distance.min()) if self.distance.size else float("inf")


def _mesh(vertices: Array, triangles: NDArray[np.intp]) -> fcl.BVHModel:
    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(triangles))
    model.addSubModel(vertices, triangles)
    model.endModel()
    return model


def fcl_distance(
    o1: fcl.CollisionObject, o2: fcl.CollisionObject, request: fcl.DistanceRequest, result: fcl.DistanceResult
) -> tuple[float, Array, Array]:
    """FCL's distance of two objects and their nearest points, into a reused ``result``: python-fcl
    writes the points only when the distance is below ``result.min_distance``, which is reset first."""
    result.min_distance = _UNSET
    d = fcl.distance(o1, o2, request, result)
    a, b = result.nearest_points  # new arrays each query
    return d, a, b


def box_mesh(size: ArrayLike) -> fcl.BVHModel:
    """Triangle mesh (12 triangles) of a box with full extents ``size``, centred at the origin
    (shared by every caller asking for that size: do not modify it)."""
    return _box_mesh(*(float(v) for v in np.asarray(size, dtype=float)))


@functools.lru_cache(maxsize=SHAPE_CACHE)
def _box_mesh(x: float, y: float, z: float) -> fcl.BVHModel:
    return _mesh(_CUBE_CORNERS * (np.array([x, y, z]) / 2.0), _CUBE_TRIANGLES)


@functools.lru_cache(maxsize=SHAPE_CACHE)
def box_shape(x: float, y: float, z: float) -> fcl.Box:
    """FCL's box primitive of full extents ``(x, y, z)`` (shared, as :func:`box_mesh`)."""
    return fcl.Box(x, y, z)


def core_shapes(geom: CollisionGeom) -> tuple[fcl.BVHModel, fcl.CollisionGeometry, float]:
    """The geom's core as a mesh, the geom itself as an FCL primitive, and the core's inflation
    radius (shared by the geoms of the same shape and size: every checker builds the same ones)."""
    return _core_shapes(geom.shape, geom.size)


@functools.lru_cache(maxsize=SHAPE_CACHE)
def _core_shapes(shape: str, size: tuple[float, ...]) -> tuple[fcl.BVHModel, fcl.CollisionGeometry, float]:
    if shape == "box":
        full = 2.0 * np.asarray(size)
        return box_mesh(full), box_shape(*full.tolist()), 0.0
    radius = size[0]
    half = size[1] if shape == "capsule" else 0.0
    segment = np.array([[0.0, 0.0, -half], [0.0, 0.0, half], [0.0, 0.0, half]])
    primitive = fcl.Capsule(radius, 2.0 * half) if half > 0.0 else fcl.Sphere(radius)
    return _mesh(segment, np.array([[0, 1, 2]])), primitive, radius


def _sphere_box_gaps(centres: Array, radius: Array, box_centre: Array, box_half: Array) -> Array:
    """``‖max(|c - m| - h, 0)‖ - r`` for every sphere (rows) and axis-aligned box (columns)."""
    rel = centres[:, None, :] - box_centre
    np.abs(rel, out=rel)  # per axis, how far the centre lies outside the box's slab (0 inside)
    rel -= box_half
    np.maximum(rel, 0.0, out=rel)
    gaps = np.sqrt(np.einsum("sbk,sbk->sb", rel, rel))
    gaps -= radius[:, None]
    return gaps


def _gap_outside(rel: Array, half: Array, radius: Array) -> Array:
    """``‖max(|rel| - h, 0)‖ - r`` over the last axis: a sphere's gap to an axis-aligned box, for
    ``rel`` its centre less the box's (overwritten), ``half`` the box's half extents."""
    np.abs(rel, out=rel)  # per axis, how far the centre lies outside the box's slab
    rel -= half
    np.maximum(rel, 0.0, out=rel)
    gap = np.sqrt(np.vecdot(rel, rel))
    gap -= radius
    return gap


def product_geom(robot: Robot, product: Product) -> CollisionGeom:
    """The carried product as a box geom on the tool's body (``geom_id`` -1: not in the model)."""
    body = int(robot.model.site_bodyid[robot.tool_site])
    return CollisionGeom(
        geom_id=-1,
        name=PRODUCT_GEOM,
        body_id=body,
        link=robot.model.body(body).name,
        shape="box",
        size=tuple(v / 2.0 for v in product.size),
        static=False,
    )


def product_pose(
    robot: Robot, product: Product, out: tuple[Array, Array] | None = None
) -> tuple[Array, Array]:
    """World position (3,) and rotation (3, 3) of the carried product's centre, from ``robot.data``
    (call ``robot.forward(q)`` first); written into ``out`` if given."""
    tool = robot.tool_site
    position, rotation = out if out is not None else (np.empty(3), np.empty((3, 3)))
    rotation[:] = robot.data.site_xmat[tool].reshape(3, 3)
    np.matmul(rotation, product.offset, out=position)
    position += robot.data.site_xpos[tool]
    return position, rotation


class GeomPoses:
    """World positions (k, 3) and rotations (k, 3, 3) of the robot geoms ``geom_ids``, then the
    carried ``product``'s (if given), kept for the last configuration asked: the checkers and their
    motion bounds ask at one configuration several times a step."""

    def __init__(self, robot: Robot, geom_ids: Sequence[int], product: Product | None = None) -> None:
        self.robot = robot
        self.product = product
        self._geom_ids = np.array(geom_ids, dtype=np.intp)
        k = len(self._geom_ids) + (product is not None)
        self.pos = np.zeros((k, 3))
        self._mat = np.zeros((k, 9))
        self.rot = self._mat.reshape(-1, 3, 3)  # a view of _mat
        self._key = b""  # the configuration (its bytes) whose poses the buffers hold

    def __call__(self, q: ArrayLike) -> tuple[Array, Array]:
        """``(pos, rot)`` at ``q``: buffers that a call at another configuration overwrites (read
        them, do not write them)."""
        arr = np.asarray(q, dtype=float)
        key = arr.tobytes()
        if key == self._key:
            return self.pos, self.rot
        self.robot.forward(arr)
        data, n = self.robot.data, len(self._geom_ids)
        data.geom_xpos.take(self._geom_ids, axis=0, out=self.pos[:n])
        data.geom_xmat.take(self._geom_ids, axis=0, out=self._mat[:n])
        if self.product is not None:
            product_pose(self.robot, self.product, out=(self.pos[-1], self.rot[-1]))
        self._key = key
        return self.pos, self.rot


def check_query(
    robot: Robot, q: ArrayLike, max_distance: float, carrying: bool, pairs: ArrayLike | None, n_pairs: int
) -> tuple[Array, NDArray[np.intp] | None]:
    """The arguments of a checker's ``distances``, checked (a :class:`JointError` or an
    :class:`OptionError` naming the argument): ``q`` as joints, ``pairs`` as indices (or None)."""
    arr = robot.check_joints(q, "q")
    if not is_number(max_distance) or np.isnan(max_distance):
        raise OptionError("max_distance", max_distance, "expected a distance in m (inf: every pair exact)")
    if not is_switch(carrying):
        raise OptionError("carrying", carrying, "expected true or false")
    if pairs is None:
        return arr, None
    try:
        index = np.asarray(pairs)
    except (TypeError, ValueError):  # (ragged)
        index = np.zeros((0, 0))
    whole = index.size == 0 or np.issubdtype(index.dtype, np.integer)
    if index.ndim != 1 or not whole or (index.size and not (index.min() >= 0 and index.max() < n_pairs)):
        raise OptionError("pairs", pairs, f"expected a list of pair indices from 0 to {n_pairs - 1}")
    return arr, index.astype(np.intp)


def check_below(below: object) -> None:
    """An :class:`OptionError` unless ``below`` (a broad phase's threshold) is a number, not NaN (a
    NaN would keep no pair, and read as clear). Floats are told apart first: the escape's validity
    test asks this of every state."""
    if (type(below) is not float and not is_number(below)) or below != below:
        raise OptionError("below", below, "expected a distance in m (inf: every pair)")


def check_product(product: object) -> None:
    """An :class:`OptionError` unless ``product`` is a :class:`Product` or None."""
    if product is not None and not isinstance(product, Product):
        raise OptionError("product", product, "expected a qpmp.Product or None")


def box_face_normal(box: Box, point: ArrayLike) -> Array:
    """Outward unit normal of the face of ``box`` nearest to ``point``."""
    local = (np.asarray(point, dtype=float) - box.center) / box.half
    axis = int(np.argmax(np.abs(local)))
    n = np.zeros(3)
    n[axis] = 1.0 if local[axis] >= 0.0 else -1.0
    return n


class CollisionChecker:
    """FCL distance queries between one robot's collision geoms and a fixed set of boxes.

    With a ``product``, the carried box is one more geom (the last), attached to the tool's body;
    its pairs count only when ``distances(..., carrying=True)``. With ``moving_only``, the robot's
    static geoms (welded to the world: a base column, a pedestal) are left out, as a planner's
    rows never need them; ``geoms`` lists the geoms the pairs refer to. Pairs flagged in ``skip``
    (bool, one per pair) are never measured and read ``inf`` (allowed collisions).
    """

    def __init__(
        self,
        robot: Robot,
        obstacles: Sequence[Box],
        product: Product | None = None,
        moving_only: bool = False,
        skip: NDArray[np.bool_] | None = None,
    ) -> None:
        check_robot(robot)
        check_product(product)
        self.robot = robot
        self.obstacles = tuple(check_boxes(obstacles))
        self.product = product
        robot_geoms = [g for g in robot.collision_geoms if not (moving_only and g.static)]
        geoms = [*robot_geoms, *([product_geom(robot, product)] if product is not None else [])]
        self.geoms = tuple(geoms)
        self._n_robot = len(robot_geoms)
        self._poses = GeomPoses(robot, [g.geom_id for g in robot_geoms], product)
        cores = [core_shapes(g) for g in self.geoms]
        self._core_objects = [fcl.CollisionObject(mesh, fcl.Transform()) for mesh, _, _ in cores]
        self._shape_objects = [fcl.CollisionObject(prim, fcl.Transform()) for _, prim, _ in cores]
        self._inflation = np.array([radius for _, _, radius in cores])
        self._axis_sphere = [fcl.CollisionObject(fcl.Sphere(g.size[0]), fcl.Transform()) for g in self.geoms]
        self._core_half = np.array([g.size[1] if g.shape == "capsule" else 0.0 for g in self.geoms])
        # the axis spheres' offsets from a capsule's centre along its axis, t · half-length (k, 1)
        self._axis_offset = np.array(
            [[[t * half] for t in np.linspace(-1.0, 1.0, AXIS_SAMPLES)] for half in self._core_half]
        ).reshape(len(self.geoms), AXIS_SAMPLES, 1)
        self._is_capsule = np.array([g.shape == "capsule" for g in self.geoms], dtype=bool)
        self._is_box = np.array([g.shape == "box" for g in self.geoms], dtype=bool)
        self._box_geom_half = np.array(
            [g.size if g.shape == "box" else (0.0, 0.0, 0.0) for g in self.geoms]
        ).reshape(-1, 3)
        self._obstacle_meshes = [
            fcl.CollisionObject(box_mesh(b.size), fcl.Transform(np.eye(3), b.center)) for b in self.obstacles
        ]
        self._obstacle_shapes = [
            fcl.CollisionObject(box_shape(*b.size.tolist()), fcl.Transform(np.eye(3), b.center))
            for b in self.obstacles
        ]
        self._box_centre = np.array([b.center for b in self.obstacles]).reshape(-1, 3)
        self._box_half = np.array([b.half for b in self.obstacles]).reshape(-1, 3)
        # Pre-filter spheres, ordered by geom: a capsule is covered by SUB_SPHERES spheres along
        # its axis, at offsets t * half_length (t in (-1, 1)) with radius r + half_length /
        # SUB_SPHERES; a sphere or box by one bounding sphere.
        k = SUB_SPHERES
        spheres = [
            ((-1.0 + (2.0 * np.arange(k) + 1.0) / k) * g.size[1], np.full(k, g.size[0] + g.size[1] / k))
            if g.shape == "capsule"
            else (np.zeros(1), np.full(1, g.bounding_radius))
            for g in self.geoms
        ]
        self._sphere_geom = np.concatenate(
            [np.full(len(o), g, dtype=np.intp) for g, (o, _) in enumerate(spheres)]
        )
        self._sphere_offset = np.concatenate([o for o, _ in spheres]).reshape(-1, 1)
        self._sphere_radius = np.concatenate([r for _, r in spheres])
        self._sphere_start = np.searchsorted(self._sphere_geom, np.arange(len(self.geoms)))
        # each geom's covering spheres, padded to SUB_SPHERES by repeating its last (for one pair)
        counts = np.diff(np.append(self._sphere_start, len(self._sphere_geom)))
        self._geom_spheres = np.array(
            [
                start + np.minimum(np.arange(SUB_SPHERES), count - 1)
                for start, count in zip(self._sphere_start, counts, strict=True)
            ],
            dtype=np.intp,
        ).reshape(len(self.geoms), SUB_SPHERES)
        self._sphere_centre = np.zeros((len(self._sphere_geom), 3))
        self._sphere_axis = np.zeros((len(self._sphere_geom), 3))
        self._bounding_radius = np.array([g.bounding_radius for g in self.geoms])
        # Every (pair, covering sphere) as one row, pair-major, for scenes below BROADPHASE_OBSTACLES:
        # flat arrays cost fewer numpy calls than broadcasting spheres against boxes.
        row_sphere: list[int] = []
        row_obstacle: list[int] = []
        row_start: list[int] = []
        for g in range(len(self.geoms) if len(self.obstacles) < BROADPHASE_OBSTACLES else 0):
            own = np.flatnonzero(self._sphere_geom == g).tolist()
            for o in range(len(self.obstacles)):
                row_start.append(len(row_sphere))
                row_sphere += own
                row_obstacle += [o] * len(own)
        self._row_sphere = np.array(row_sphere, dtype=np.intp)
        self._row_box_centre = self._box_centre[row_obstacle].reshape(-1, 3)
        self._row_box_half = self._box_half[row_obstacle].reshape(-1, 3)
        self._row_radius = self._sphere_radius[self._row_sphere]
        self._row_start = np.array(row_start, dtype=np.intp)
        self._row_gap = np.zeros((len(row_sphere), 3))
        n_geom, n_obs = len(self.geoms), len(self.obstacles)
        self.geom_index = np.repeat(np.arange(n_geom), n_obs)
        self.obstacle_index = np.tile(np.arange(n_obs), n_geom)
        self._pair_geom, self._pair_obstacle = self.geom_index.tolist(), self.obstacle_index.tolist()
        self._product_pairs = self.geom_index == len(geoms) - 1 if product is not None else None
        self._skip = np.flatnonzero(skip) if skip is not None else np.zeros(0, dtype=np.intp)
        self._skipped = np.zeros(self.n_pairs, dtype=bool)
        self._skipped[self._skip] = True
        self._plain_request = fcl.DistanceRequest(enable_nearest_points=True)
        self._signed_request = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        self._result = fcl.DistanceResult()  # reused by every query (fcl_distance)

    @property
    def n_pairs(self) -> int:
        """Number of (robot geom, obstacle) pairs."""
        return len(self.geoms) * len(self.obstacles)

    def lower_bounds(self, centres: Array, rotations: Array, max_distance: float = np.inf) -> Array:
        """Bound from spheres covering each geom, shape (P,): where positive, no more than the distance.

        ``min_s (‖max(|c_s - m| - h, 0)‖ - r_s)`` over the geom's covering spheres ``s`` (centre
        ``c_s``, radius ``r_s``), for the box of centre ``m`` and half extents ``h``. From
        BROADPHASE_OBSTACLES obstacles on, one bounding sphere per geom is tried first, and only
        boxes within ``max_distance`` of some geom's bounding sphere get the covering spheres; the
        rest keep the (looser, still valid) bounding-sphere bound. (A negative bound says only that
        a covering sphere meets the box.)
        """
        box_centre, box_half = self._box_centre, self._box_half
        coarse: Array | None = None
        if len(self.obstacles) >= BROADPHASE_OBSTACLES:
            coarse = self.bounding_gaps(centres)
            near = np.flatnonzero((coarse < max_distance).any(axis=0))
            if near.size == 0:
                return coarse.reshape(-1)
            box_centre, box_half = box_centre[near], box_half[near]
        c = self._sphere_centres(centres, rotations)
        if coarse is None:  # every pair: the flat rows
            rel = self._row_gap
            c.take(self._row_sphere, axis=0, out=rel)
            rel -= self._row_box_centre
            gap = _gap_outside(rel, self._row_box_half, self._row_radius)
            return np.minimum.reduceat(gap, self._row_start)
        gaps = _sphere_box_gaps(c, self._sphere_radius, box_centre, box_half)
        fine = np.minimum.reduceat(gaps, self._sphere_start, axis=0)  # (geoms, near boxes)
        coarse[:, near] = fine  # a covering chain's bound is never below the bounding sphere's
        return coarse.reshape(-1)

    def bounding_gaps(self, centres: Array) -> Array:
        """Gap (G, B) of every geom's bounding sphere about its centre (``centres`` (G, 3)) to every
        box, ``‖max(|c - m| - h, 0)‖ - ρ``: where positive, no more than the pair's distance."""
        return _sphere_box_gaps(centres, self._bounding_radius, self._box_centre, self._box_half)

    def pair_lower_bounds(self, centres: Array, rotations: Array, pairs: NDArray[np.intp]) -> Array:
        """The covering spheres' bound of :meth:`lower_bounds` for ``pairs`` only, shape (len(pairs),)."""
        g, o = self.geom_index[pairs], self.obstacle_index[pairs]
        spheres = self._geom_spheres[g]  # (k, SUB_SPHERES)
        owner = self._sphere_geom[spheres]
        rel = rotations[owner, :, 2] * self._sphere_offset[spheres]  # as _sphere_centres, for these
        rel += centres[owner]
        rel -= self._box_centre[o, None]
        gap = _gap_outside(rel, self._box_half[o, None], self._sphere_radius[spheres])
        return np.asarray(gap.min(axis=1))

    def _sphere_centres(self, centres: Array, rotations: Array) -> Array:
        """Centres of every covering sphere (a buffer that the next call overwrites)."""
        c, axis = self._sphere_centre, self._sphere_axis
        centres.take(self._sphere_geom, axis=0, out=c)
        rotations[:, :, 2].take(self._sphere_geom, axis=0, out=axis)
        axis *= self._sphere_offset
        c += axis
        return c

    def contained(self, centres: Array, rotations: Array, pairs: NDArray[np.intp]) -> NDArray[np.bool_]:
        """For each of ``pairs``: does one of core and box hold the other whole?

        Surface meshes miss that case. Tested by a point of each: an end of a capsule's or sphere's
        core inside the box; for a box geom, its centre inside the obstacle or the obstacle's
        centre inside it.
        """
        g, o = self.geom_index[pairs], self.obstacle_index[pairs]
        c, box_c, box_h = centres[g], self._box_centre[o], self._box_half[o]
        tip_in = np.all(np.abs(c + self._core_half[g, None] * rotations[g, :, 2] - box_c) <= box_h, axis=-1)
        is_box = self._is_box[g]
        if not is_box.any():  # (capsules and spheres only: most calls)
            return tip_in
        centre_in = np.all(np.abs(c - box_c) <= box_h, axis=-1)
        local = np.einsum("pji,pj->pi", rotations[g], box_c - c)
        holds = np.all(np.abs(local) <= self._box_geom_half[g], axis=-1)
        return np.where(is_box, centre_in | holds, tip_in)

    def geom_poses(self, q: ArrayLike) -> tuple[Array, Array]:
        """World positions (k, 3) and rotations (k, 3, 3) of every geom, the product's last
        (:class:`GeomPoses`' buffers: read them, do not write them)."""
        return self._poses(q)

    def distances(
        self,
        q: ArrayLike,
        max_distance: float = np.inf,
        carrying: bool = False,
        pairs: ArrayLike | None = None,
    ) -> Distances:
        """Signed distance, witness points and normal of every pair at ``q``.

        Pairs whose pre-filter bound is at least ``max_distance`` (and positive) are not sent to FCL.
        The product's pairs are measured only when ``carrying``; otherwise they read ``inf``. With
        ``pairs`` (indices), only those are measured; the others read ``inf`` (``exact`` False).
        The arguments are checked (:func:`check_query`); :meth:`measure` is the same without the
        checks, for the planner's calls of every step.
        """
        arr, index = check_query(self.robot, q, max_distance, carrying, pairs, self.n_pairs)
        return self.measure(arr, max_distance, carrying, index)

    def measure(
        self,
        q: ArrayLike,
        max_distance: float = np.inf,
        carrying: bool = False,
        pairs: NDArray[np.intp] | None = None,
    ) -> Distances:
        """:meth:`distances` without checking its arguments."""
        if pairs is not None and not len(pairs):  # nothing to measure: no forward kinematics
            return self._distances(self._poses.pos, self._poses.rot, max_distance, carrying, pairs=pairs)
        pos, rot = self.geom_poses(q)
        return self._distances(pos, rot, max_distance, carrying, pairs=pairs)

    def near_pairs(self, q: ArrayLike, below: float, carrying: bool = False) -> NDArray[np.intp]:
        """The pairs (indices) whose geom's bounding sphere comes within ``below`` of the box at ``q``,
        the product's only when ``carrying`` and no skipped pair: every pair :meth:`distances` can
        find closer than ``below`` is among them. A broad phase (one sphere per geom) for a query
        that asks only whether some pair is that close: ``distances(q, pairs=near_pairs(q, d))``
        reads every pair closer than ``d`` as :meth:`distances` does."""
        check_below(below)
        pos, _ = self.geom_poses(q)
        near = self.bounding_gaps(pos).reshape(-1) < below  # (pairs are geom-major: g * obstacles + o)
        near &= ~self._skipped
        if self._product_pairs is not None and not carrying:
            near &= ~self._product_pairs
        return np.flatnonzero(near)

    def smallest_distance(self, q: ArrayLike, below: float, carrying: bool = False) -> float:
        """The smallest distance of any pair at ``q`` as :meth:`distances` reads it, where that is
        less than ``below``; a value of at least ``below`` otherwise. Only the pairs the broad phase
        keeps (:meth:`near_pairs`) are measured, and no array over every pair is built: for a test
        that asks only whether some pair is closer than a threshold."""
        pairs = self.near_pairs(q, below, carrying)
        if not pairs.size:
            return np.inf
        pos, rot = self.geom_poses(q)
        return self.smallest_distance_from_poses(pos, rot, below, pairs)

    def smallest_distance_from_poses(
        self, pos: Array, rot: Array, below: float, pairs: NDArray[np.intp]
    ) -> float:
        """:meth:`smallest_distance` over ``pairs`` (pairs :meth:`distances` measures: not skipped,
        the product's only while carried) with the geoms at ``pos``, ``rot``. The pairs whose
        pre-filter bound reaches ``below`` are left out, as they are not sent to FCL there."""
        cutoff = max(below, 0.0)
        bound = self.pair_lower_bounds(pos, rot, pairs)
        close = bound < cutoff
        if not close.any():
            return np.inf
        measured = self._exact(pos, rot, pairs[close].tolist(), pairs[bound < 0.0])
        return float(min(distance for _, (distance, *_) in measured))

    def pair_bounds(self, q: ArrayLike, carrying: bool, pairs: NDArray[np.intp]) -> Array:
        """Lower bounds, where positive, on the distances of ``pairs`` at ``q`` (len(pairs),), from
        the pre-filter alone (:meth:`pair_lower_bounds`): no FCL query. Pairs that
        :meth:`distances` does not measure (the product's while not ``carrying``, skipped pairs)
        read ``inf``, as they do there."""
        pos, rot = self.geom_poses(q)
        bound = self.pair_lower_bounds(pos, rot, pairs)
        unmeasured = self._skipped[pairs]
        if self._product_pairs is not None and not carrying:
            unmeasured |= self._product_pairs[pairs]
        bound[unmeasured] = np.inf
        return bound

    def distances_from_poses(
        self,
        pos: Array,
        rot: Array,
        max_distance: float = np.inf,
        carrying: bool = False,
        pairs: NDArray[np.intp] | None = None,
    ) -> Distances:
        """:meth:`distances` with the geoms at ``pos`` (k, 3), ``rot`` (k, 3, 3), ordered as
        :attr:`geoms` (a caller that has the poses already)."""
        return self._distances(pos, rot, max_distance, carrying, pairs=pairs)

    def tool_rigid(self) -> NDArray[np.bool_]:
        """For every geom: is it rigid with the tool (the tool body's weld group, or the product)?"""
        rigid = [self.robot.rigid_with_tool(g.body_id) for g in self.geoms[: self._n_robot]]
        return np.array(rigid + [True] * (len(self.geoms) - self._n_robot), dtype=bool)

    def tool_rigid_reach(self) -> float:
        """Farthest any point of a geom rigid with the tool lies from the tool point, m (bounding
        spheres)."""
        pos, _ = self.geom_poses(np.zeros(self.robot.n))
        tool = self.robot.fk(np.zeros(self.robot.n))[:3, 3]
        rigid = self.tool_rigid()
        return float(np.max(np.linalg.norm(pos[rigid] - tool, axis=1) + self._bounding_radius[rigid]))

    def distances_at_tool_pose(
        self, pose: Array, max_distance: float = np.inf, carrying: bool = False
    ) -> Distances:
        """Distances of the geoms rigid with the tool (:meth:`tool_rigid`) with the tool at ``pose``
        (4×4); every other pair reads ``inf``. They hold for every configuration that puts the tool
        there, so no IK is needed: where one is in collision, no IK solution of ``pose`` is free."""
        pos, rot = (x.copy() for x in self.geom_poses(np.zeros(self.robot.n)))
        tool = self.robot.fk(np.zeros(self.robot.n))
        move = pose @ np.linalg.inv(tool)  # carries the tool frame at zero onto ``pose``
        rigid = self.tool_rigid()
        pos[rigid] = pos[rigid] @ move[:3, :3].T + move[:3, 3]
        rot[rigid] = move[:3, :3] @ rot[rigid]
        return self._distances(pos, rot, max_distance, carrying, ~rigid[self.geom_index])

    def _distances(
        self,
        pos: Array,
        rot: Array,
        max_distance: float,
        carrying: bool,
        ignore: NDArray[np.bool_] | None = None,
        pairs: NDArray[np.intp] | None = None,
    ) -> Distances:
        """:meth:`distances` for geoms at ``pos``, ``rot``; pairs flagged in ``ignore`` read ``inf``, and
        with ``pairs`` every other pair too."""
        n_pairs = self.n_pairs
        cutoff = max(max_distance, 0.0)
        if pairs is None:
            distance = self.lower_bounds(pos, rot, cutoff) if n_pairs else np.zeros(0)
        else:
            distance = np.full(n_pairs, np.inf)
            if len(pairs):
                distance[pairs] = self.pair_lower_bounds(pos, rot, pairs)
        if self._product_pairs is not None and not carrying:
            distance[self._product_pairs] = np.inf
        distance[self._skip] = np.inf
        if ignore is not None:
            distance[ignore] = np.inf
        exact = distance < cutoff
        witness = np.empty((3, n_pairs, 3))
        witness.fill(np.nan)
        p_r, p_o, normal = witness[0], witness[1], witness[2]
        near = exact.nonzero()[0].tolist()
        if near:
            for pair, measured in self._exact(pos, rot, near, np.flatnonzero(distance < 0.0)):
                distance[pair], p_r[pair], p_o[pair], normal[pair] = measured
        return Distances(distance, exact, p_r, p_o, normal, self.geom_index, self.obstacle_index)

    def _exact(
        self, pos: Array, rot: Array, near: list[int], overlapping: NDArray[np.intp]
    ) -> Iterator[tuple[int, tuple[float, Array, Array, Array]]]:
        """FCL's distance, witness points and normal of each pair of ``near`` with the geoms at
        ``pos``, ``rot``. ``overlapping`` are the pairs whose pre-filter bound is negative: a core
        wholly inside its box puts a covering sphere's centre in the box, so those are tested for
        containment (:meth:`contained`), which surface meshes miss."""
        contained = (
            set(overlapping[self.contained(pos, rot, overlapping)].tolist()) if overlapping.size else set()
        )
        placed: dict[int, fcl.Transform] = {}
        for pair in near:
            g, o = self._pair_geom[pair], self._pair_obstacle[pair]
            if g not in placed:
                placed[g] = fcl.Transform(rot[g], pos[g])
                self._core_objects[g].setTransform(placed[g])
            yield pair, self._pair(g, o, pair in contained, placed[g])

    def axis_distances(self, q: ArrayLike, pair: int) -> list[tuple[float, Array, Array]]:
        """For a capsule's pair: distance, witness point and normal of spheres along the capsule's axis.

        The spheres (radius r, centred at AXIS_SAMPLES points from one end of the segment to the
        other) lie inside the capsule, so each distance bounds the capsule's from above. Where the
        segment lies parallel to a box face or edge, the capsule's closest points form a whole
        interval and one witness point's gradient misses how a rotation brings the rest closer;
        the spheres' gradients see it. Empty for spheres and boxes. (:meth:`axis_samples` gives
        the same for several pairs at once, as arrays.)
        """
        if not is_count(pair, 0) or pair >= self.n_pairs:
            raise OptionError("pair", pair, f"expected a pair index from 0 to {self.n_pairs - 1}")
        arr, _ = check_query(self.robot, q, 0.0, False, None, self.n_pairs)
        if not self._is_capsule[self.geom_index[pair]]:
            return []
        d, points, normals = self.measure_axis_samples(arr, np.array([pair], dtype=np.intp))
        return list(zip(d[0], points[0], normals[0], strict=True))

    def axis_samples(self, q: ArrayLike, pairs: ArrayLike) -> tuple[Array, Array, Array]:
        r""":meth:`axis_distances` of capsule ``pairs`` at once, as arrays: distances
        (len(pairs), AXIS_SAMPLES), witness points and normals (len(pairs), AXIS_SAMPLES, 3). The
        arguments are checked (an :class:`OptionError` for a pair that is not a capsule's);
        :meth:`measure_axis_samples` is the same without the checks, for the planner's rows.
        """
        arr, index = check_query(self.robot, q, 0.0, False, pairs, self.n_pairs)
        assert index is not None
        if not self._is_capsule[self.geom_index[index]].all():
            raise OptionError("pairs", pairs, "axis samples are defined for the pairs of capsules only")
        return self.measure_axis_samples(arr, index)

    def measure_axis_samples(self, q: ArrayLike, pairs: NDArray[np.intp]) -> tuple[Array, Array, Array]:
        r""":meth:`axis_samples` without checking its arguments.

        A sphere of radius :math:`r` centred at :math:`c` and a box of centre :math:`m` and half
        extents :math:`h` (axis-aligned) are apart when the nearest point of the box,
        :math:`n = m + \operatorname{clip}(c - m, -h, h)`, lies farther than :math:`r`: the distance
        is :math:`\lVert c - n\rVert - r`, the sphere's witness point :math:`n + (c - n)(1 - r/
        \lVert c - n\rVert)`. This is FCL's plain sphere–box query, in its order of operations (so
        the same bits, without a call per sphere). FCL's signed query (GJK and EPA; off by up to
        0.5 mm in the distance and 7 mm in the witness points, and three times slower) is asked
        only for a sphere that meets the box.
        """
        g, o = self.geom_index.take(pairs), self.obstacle_index.take(pairs)
        pos, rot = self.geom_poses(q)
        # the spheres' centres (pairs, samples, 3); ``take`` costs a third of fancy indexing here
        centres = self._axis_offset.take(g, axis=0) * rot[:, :, 2].take(g, axis=0)[:, None]
        centres += pos.take(g, axis=0)[:, None]
        box_centre, half = self._box_centre.take(o, axis=0)[:, None], self._box_half.take(o, axis=0)[:, None]
        radius = self._inflation.take(g)[:, None]
        rel = centres - box_centre  # FCL's sphere centre in the box's frame
        near = np.minimum(np.maximum(rel, -half), half)  # the box's point nearest to it, in that frame
        gap = rel - near
        squared = gap * gap  # summed x, y, z in turn (as FCL; np.vecdot's order differs)
        squared = squared[..., 0] + squared[..., 1] + squared[..., 2]
        length = np.sqrt(squared)
        d = length - radius
        apart = (squared > radius * radius) & (d > 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):  # (spheres that meet the box: below)
            on_sphere = (gap / length[..., None]) * d[..., None] + near
        on_sphere += box_centre
        near += box_centre
        if not apart.all():
            for k, e in zip(*np.nonzero(~apart), strict=True):
                sphere = self._axis_sphere[g[k]]
                sphere.setTranslation(centres[k, e])
                d[k, e], on_sphere[k, e], near[k, e] = fcl_distance(
                    sphere, self._obstacle_shapes[o[k]], self._signed_request, self._result
                )
        normal = on_sphere - near
        touching = np.abs(d) <= _TOUCH
        if touching.any():
            for k, e in zip(*np.nonzero(touching), strict=True):
                normal[k, e] = box_face_normal(self.obstacles[o[k]], near[k, e])
            normal /= np.where(touching, 1.0, d)[..., None]  # (a face normal is a unit vector already)
        else:
            normal /= d[..., None]
        return d, on_sphere, normal

    def _pair(
        self, g: int, o: int, contained: bool, pose: fcl.Transform
    ) -> tuple[float, Array, Array, Array]:
        d_core, a, b = fcl_distance(
            self._core_objects[g], self._obstacle_meshes[o], self._plain_request, self._result
        )
        radius = self._inflation[g]
        if d_core > _TOUCH and not contained:
            n = a - b
            n /= d_core
            return d_core - radius, a - radius * n, b, n
        # The core touches or enters the box: penetration deeper than the radius.
        self._shape_objects[g].setTransform(pose)
        d, a, b = fcl_distance(
            self._shape_objects[g], self._obstacle_shapes[o], self._signed_request, self._result
        )
        n = (a - b) / d if d < -_TOUCH else box_face_normal(self.obstacles[o], b)
        return min(d, -radius), a, b, n

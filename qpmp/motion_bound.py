r"""How far a robot's collision geoms can move between two configurations.

Every point :math:`p` of a geom moves, between configurations :math:`q` and :math:`q'`, by at most

.. math:: \lVert p(q') - p(q)\rVert \;\le\; D_g(q, q') = \sum_j R_{gj}\,\lvert q'_j - q_j\rvert,

where :math:`R_{gj}` bounds the distance of any point of geom :math:`g` from the axis of hinge
:math:`j`, over all configurations (0 when the geom does not move with the joint). Change the
joints one at a time: each change turns the geom about one axis, moving a point at distance
:math:`\rho` from it along an arc of length :math:`\rho\,\lvert\Delta q_j\rvert`, at least the
chord. :math:`R_{gj}` follows from the kinematic chain: between joint :math:`j` and the next
hinge :math:`k` below it on the way to the geom nothing moves, so the distance of :math:`k`'s
anchor :math:`a_k` from :math:`j`'s axis is the same in every configuration, and (the distance
from a line being 1-Lipschitz)

.. math:: R_{gj} = \operatorname{dist}(a_k, \text{axis}_j) + A_{gk},\qquad
    A_{gk} = \lVert a_{k'} - a_k\rVert + A_{gk'},

with :math:`A_{gk}` the farthest any point of the geom gets from :math:`a_k`; for the last hinge
above the geom, whose body carries it rigidly, both are the exact largest distances of the geom's
hull (box corners, the ends of a capsule's or sphere's core plus the radius). All of these are
read off MuJoCo's frames in one configuration.

Where the geoms' poses at both configurations are known (MuJoCo computes them anyway), a point
at most :math:`\rho_g` (the bounding radius) from its geom's centre :math:`c` moves by at most

.. math:: \lVert\Delta c\rVert + \rho_g\,\lVert R' - R\rVert_2,\qquad
    \lVert R' - R\rVert_2 = 2\sin\tfrac{\theta}{2} = \lVert R' - R\rVert_F/\sqrt2

(:math:`\theta` the angle of :math:`R^\top R'`), which is tight where the joints' bound is loose.

So the distance of two geoms can fall by no more than :math:`D_a + D_b`: a pair at distance
:math:`d` at :math:`q` is at least :math:`d - D_a - D_b` apart at :math:`q'`. A joint that moves
both geoms of a pair moves them as one rigid body and leaves their distance as it is, so for two
links of the arm only the joints between them count (:func:`pair_reach`). Nor does a joint whose
axis is fixed in the world change a link's distance to a static body of revolution about that
axis (the elbow's base column about its first joint; :func:`revolution_joints`): turning the link
about the axis is turning the column about it, which leaves the column where it was.
:class:`PairMotion` takes the smaller of the two bounds for every pair, step by step;
:class:`qpmp.planners.limits.PairDistanceCache` uses it to measure only the pairs that may have
come near since they were last measured.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from qpmp._typing import Array
from qpmp.robot import CollisionGeom, Robot
from qpmp.scene import Product


def joint_reach(robot: Robot, geoms: Sequence[CollisionGeom], product: Product | None = None) -> Array:
    """``R`` of shape (len(geoms), n): ``R[g, j]`` bounds the distance of any point of geom ``g``
    from hinge ``j``'s axis in every configuration (0 where ``g`` does not move with ``j``).

    A geom with ``geom_id`` -1 is the carried ``product`` (a box centred at ``product.offset`` in
    the tool frame, on the tool site's body).
    """
    model, data = robot.model, robot.data
    robot.forward(np.clip(np.zeros(robot.n), robot.lower, robot.upper))
    anchor, axis = data.xanchor, data.xaxis
    reach = np.zeros((len(geoms), robot.n))
    for g, geom in enumerate(geoms):
        points, radius = _hull(robot, geom, product)
        below: int | None = None  # the next hinge below, on the way from the joint to the geom
        farthest = 0.0  # A: how far the geom's points get from that hinge's anchor
        for j in _chain(model, geom.body_id):
            if below is None:
                reach[g, j] = np.max(_from_axis(points, anchor[j], axis[j])) + radius
                farthest = float(np.max(np.linalg.norm(points - anchor[j], axis=1))) + radius
            else:
                reach[g, j] = _from_axis(anchor[below][None], anchor[j], axis[j])[0] + farthest
                farthest += float(np.linalg.norm(anchor[below] - anchor[j]))
            below = j
    return reach


def _chain(model: mujoco.MjModel, body: int) -> list[int]:
    """The hinges that move ``body``, the last applied first (MuJoCo applies a body's joints in order)."""
    out: list[int] = []
    while body != 0:
        out += np.flatnonzero(model.jnt_bodyid == body)[::-1].tolist()
        body = int(model.body_parentid[body])
    return out


def _from_axis(points: Array, anchor: Array, axis: Array) -> Array:
    """Distances of ``points`` (k, 3) from the line through ``anchor`` along the unit ``axis``."""
    rel = points - anchor
    return np.asarray(np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1))


_CORNERS = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])


def _hull(robot: Robot, geom: CollisionGeom, product: Product | None) -> tuple[Array, float]:
    """World points whose ``radius``-balls cover the geom, in the configuration ``robot.data`` holds:
    a box's corners (radius 0), the ends of a capsule's or sphere's core (its radius)."""
    data = robot.data
    if geom.geom_id >= 0:
        centre, rotation = data.geom_xpos[geom.geom_id], data.geom_xmat[geom.geom_id].reshape(3, 3)
    else:
        if product is None:
            raise ValueError(f"geom {geom.name!r} is the product, but no product was given")
        rotation = data.site_xmat[robot.tool_site].reshape(3, 3)
        centre = data.site_xpos[robot.tool_site] + rotation @ product.offset
    if geom.shape == "box":
        return centre + (_CORNERS * np.asarray(geom.size)) @ rotation.T, 0.0
    half = geom.size[1] if geom.shape == "capsule" else 0.0
    return centre + np.array([[0.0, 0.0, -half], [0.0, 0.0, half]]) @ rotation.T, float(geom.size[0])


def revolution_joints(robot: Robot, geoms: Sequence[CollisionGeom]) -> NDArray[np.bool_]:
    """``S`` of shape (len(geoms), n): ``S[g, j]`` when geom ``g`` is static and a body of revolution
    about hinge ``j``'s axis (a sphere or capsule whose core's ends lie on it, to 1e-12 m) and no
    other joint moves that axis. Turning ``j`` then leaves the distance of ``g`` to any geom as it is."""
    model, data = robot.model, robot.data
    robot.forward(np.clip(np.zeros(robot.n), robot.lower, robot.upper))
    still = np.zeros((len(geoms), robot.n), dtype=bool)
    for j in range(robot.n):
        movers = _chain(model, int(model.jnt_bodyid[j]))
        if movers[movers.index(j) + 1 :]:  # joints applied before ``j`` move its axis
            continue
        for g, geom in enumerate(geoms):
            if geom.static and geom.shape != "box" and geom.geom_id >= 0:
                ends, _ = _hull(robot, geom, None)
                still[g, j] = bool(np.max(_from_axis(ends, data.xanchor[j], data.xaxis[j])) <= 1e-12)
    return still


def pair_reach(
    reach: Array,
    a: NDArray[np.intp],
    b: NDArray[np.intp],
    revolution: NDArray[np.bool_] | None = None,
) -> Array:
    """Per pair of geoms ``(a[k], b[k])``, shape (len(a), n): how fast joint ``j`` can change their
    distance, ``R[a, j] + R[b, j]``, or 0 for a joint that moves both (``reach`` from
    :func:`joint_reach`; a static geom or an obstacle has a row of zeros), and 0 for a joint about
    whose axis one of the two is a static body of revolution (``revolution`` from
    :func:`revolution_joints`)."""
    ra, rb = reach[a], reach[b]
    out = np.where((ra > 0.0) & (rb > 0.0), 0.0, ra + rb)
    if revolution is not None:
        out[revolution[a] | revolution[b]] = 0.0
    return out


SLACK = 1e-12  # m added to every bound: rounding in the poses cannot make it too small


class PairMotion:
    """Per pair of geoms ``(a[k], b[k])``: how much their distance can have fallen since the last call.

    ``reach`` (P, n) is :func:`pair_reach` of the pairs; ``radius`` (G,) the geoms' bounding
    radii; ``b[k] = -1`` for a pair with a fixed obstacle. Each :meth:`fall` takes the smaller of
    the joints' bound and the poses' bound, pair by pair.
    """

    def __init__(self, reach: Array, radius: Array, a: NDArray[np.intp], b: NDArray[np.intp]) -> None:
        self.reach = reach
        self.radius = np.append(radius, 0.0)  # index -1: a fixed obstacle
        self.a, self.b = a, b
        g = len(radius)
        self._q: Array | None = None
        self._pos, self._rot = np.zeros((g, 3)), np.zeros((g, 9))
        self._move = np.zeros(g + 1)  # the last entry stays 0 (obstacles)
        self._dq = np.zeros(reach.shape[1])

    def fall(self, q: Array, pos: Array, rot: Array) -> Array:
        """Upper bound (P,) on how much each pair's distance fell from the last call's configuration
        to ``q``, whose geom poses are ``pos`` (G, 3) and ``rot`` (G, 3, 3); ``inf`` on the first call."""
        rot = rot.reshape(len(pos), 9)
        if self._q is None:
            self._q = np.array(q, dtype=float)
            np.copyto(self._pos, pos)
            np.copyto(self._rot, rot)
            return np.full(len(self.a), np.inf)
        np.subtract(q, self._q, out=self._dq)
        np.abs(self._dq, out=self._dq)
        joints = self.reach @ self._dq  # BLAS: 1.5 µs against vecdot's 3.7 for 403 pairs
        move = self._move[:-1]
        self._pos -= pos
        self._rot -= rot
        np.sqrt(np.vecdot(self._pos, self._pos), out=move)
        turn = np.sqrt(0.5 * np.vecdot(self._rot, self._rot))
        turn *= self.radius[:-1]
        move += turn
        poses = self._move[self.a] + self._move[self.b]
        np.copyto(self._q, q)
        np.copyto(self._pos, pos)
        np.copyto(self._rot, rot)
        fall = np.minimum(joints, poses, out=poses)
        fall += SLACK
        return fall

r"""How far a robot's collision geoms can move between two configurations: a bound without FK.

Every point :math:`p` of a geom moves, between configurations :math:`q` and :math:`q'`, by at most

.. math:: \lVert p(q') - p(q)\rVert \;\le\; D_g(q, q') = \sum_j R_{gj}\,\lvert q'_j - q_j\rvert,

where :math:`R_{gj}` bounds the distance of any point of geom :math:`g` from the axis of hinge
:math:`j`, over all configurations (0 when the geom does not move with the joint). Change the
joints one at a time: each change turns the geom about one axis, moving a point at distance
:math:`\rho` from it along an arc of length :math:`\rho\,\lvert\Delta q_j\rvert`, at least the
chord. :math:`R_{gj}` follows from the kinematic tree alone (the triangle inequality along the
chain from the joint's anchor to the geom): the anchor's offset in its body, then for every body
below, down to the geom's, its offset from its parent plus twice each of its own joints' anchor
offsets (a hinge off the body origin swings the origin by at most that much), then the geom
centre's offset in its body and the geom's bounding radius.

Where the geoms' poses at both configurations are known (MuJoCo computes them anyway), a point
at most :math:`\rho_g` (the bounding radius) from its geom's centre :math:`c` moves by at most

.. math:: \lVert\Delta c\rVert + \rho_g\,\lVert R' - R\rVert_2,\qquad
    \lVert R' - R\rVert_2 = 2\sin\tfrac{\theta}{2} = \lVert R' - R\rVert_F/\sqrt2

(:math:`\theta` the angle of :math:`R^\top R'`), which is tight where the joints' bound is loose.

So the distance of two geoms can fall by no more than :math:`D_a + D_b`: a pair at distance
:math:`d` at :math:`q` is at least :math:`d - D_a - D_b` apart at :math:`q'`. A joint that moves
both geoms of a pair moves them as one rigid body and leaves their distance as it is, so for two
links of the arm only the joints between them count (:func:`pair_reach`).
:class:`PairMotion` takes the smaller of the two bounds for every pair, step by step;
:class:`qpmp.planners.limits.PairDistanceCache` uses it to measure only the pairs that may have
come near since they were last measured.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from qpmp._typing import Array
from qpmp.robot import CollisionGeom, Robot
from qpmp.scene import Product


def joint_reach(robot: Robot, geoms: Sequence[CollisionGeom], product: Product | None = None) -> Array:
    """``R`` of shape (len(geoms), n): ``R[g, j]`` bounds the distance of any point of geom ``g``
    from hinge ``j``'s axis in every configuration (0 where ``g`` does not move with ``j``).

    A geom with ``geom_id`` -1 is the carried ``product`` (centred at ``product.offset`` in the
    tool frame, on the tool site's body).
    """
    model = robot.model
    anchor = np.linalg.norm(model.jnt_pos, axis=1)
    # per body: its origin's largest distance from its parent's, whatever its own joints' angles
    swing = np.linalg.norm(model.body_pos, axis=1)
    np.add.at(swing, model.jnt_bodyid, 2.0 * anchor)
    reach = np.zeros((len(geoms), robot.n))
    for g, geom in enumerate(geoms):
        if geom.geom_id >= 0:
            local = float(np.linalg.norm(model.geom_pos[geom.geom_id]))
        else:
            if product is None:
                raise ValueError(f"geom {geom.name!r} is the product, but no product was given")
            site = robot.tool_site
            local = float(np.linalg.norm(model.site_pos[site]) + np.linalg.norm(product.offset))
        tail = local + geom.bounding_radius  # farthest point of the geom from its body's origin
        body = geom.body_id
        while body != 0:  # up the chain: every joint on it moves the geom
            joints = np.flatnonzero(model.jnt_bodyid == body)
            # the body's other hinges may swing its origin about this one's anchor
            reach[g, joints] = anchor[joints] + 2.0 * anchor[joints].sum() + tail
            tail += swing[body]
            body = int(model.body_parentid[body])
    return reach


def pair_reach(reach: Array, a: NDArray[np.intp], b: NDArray[np.intp]) -> Array:
    """Per pair of geoms ``(a[k], b[k])``, shape (len(a), n): how fast joint ``j`` can change their
    distance, ``R[a, j] + R[b, j]``, or 0 for a joint that moves both (``reach`` from
    :func:`joint_reach`; a static geom or an obstacle has a row of zeros)."""
    ra, rb = reach[a], reach[b]
    return np.where((ra > 0.0) & (rb > 0.0), 0.0, ra + rb)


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
        joints = np.vecdot(self.reach, self._dq)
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

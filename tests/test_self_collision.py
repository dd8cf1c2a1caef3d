"""Own-body and self distances against MuJoCo's, and their rows against finite differences."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import qpmp
from qpmp.planners.limits import CollisionSettings, SelfCollisionRows
from qpmp.self_collision import FEW_PAIRS, SelfCollisionChecker, collision_pairs, segment_distances
from tests.conftest import (
    ROBOTS,
    check_near_pairs,
    check_pair_subset_queries,
    check_smallest_distance,
    load_robot,
)


def _segments(rng: np.random.Generator, count: int) -> tuple[np.ndarray, ...]:
    """Random segment pairs, among them points and parallel pairs."""
    p1, q1, p2, q2 = (rng.normal(size=(count, 3)) for _ in range(4))
    q2[: count // 6] = p2[: count // 6]  # points
    q1[count // 6 : count // 4] = p1[count // 6 : count // 4]
    q2[count // 3 : count // 2] = p2[count // 3 : count // 2] + (q1 - p1)[count // 3 : count // 2]  # parallel
    return p1, q1, p2, q2


@pytest.mark.parametrize("chunk", [300, 1, 3, FEW_PAIRS])
def test_segment_distances_match_a_dense_search(chunk: int) -> None:
    """Both of segment_distances' paths (arrays; Python floats up to FEW_PAIRS pairs) against a
    dense sampling of both segments."""
    p1, q1, p2, q2 = _segments(np.random.default_rng(0), 300)
    parts = [segment_distances(*(x[k : k + chunk] for x in (p1, q1, p2, q2))) for k in range(0, 300, chunk)]
    c1, c2, d = (np.concatenate(part) for part in zip(*parts, strict=True))
    np.testing.assert_allclose(np.linalg.norm(c1 - c2, axis=1), d, atol=1e-12)
    t = np.linspace(0.0, 1.0, 301)
    for i in range(300):
        a = p1[i] + np.outer(t, q1[i] - p1[i])
        b = p2[i] + np.outer(t, q2[i] - p2[i])
        dense = np.min(np.linalg.norm(a[:, None] - b[None], axis=2))
        assert dense - 0.02 <= d[i] <= dense + 1e-12  # never above a sampled distance


def test_few_segment_pairs_are_the_arrays_arithmetic() -> None:
    """Up to FEW_PAIRS pairs the closed form runs on Python floats, operation for operation as on
    arrays: the two agree to rounding (bit for bit where numpy's einsum sums three terms as the
    floats' version does, the first and third first: so on this project's x86-64 machines)."""
    p1, q1, p2, q2 = _segments(np.random.default_rng(1), 3000)
    arrays = segment_distances(p1, q1, p2, q2)
    few = [
        segment_distances(*(x[k : k + FEW_PAIRS] for x in (p1, q1, p2, q2)))
        for k in range(0, 3000, FEW_PAIRS)
    ]
    for whole, part in zip(arrays, zip(*few, strict=True), strict=True):
        np.testing.assert_allclose(np.concatenate(part), whole, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("name", ROBOTS)
def test_distances_match_mujoco(name: str) -> None:
    """Exact pairs equal mj_geomDistance where they do not overlap deeply; every bound is below it."""
    robot = load_robot(name)
    product = qpmp.Product(0, 1, (0.06, 0.08, 0.05))
    checker = SelfCollisionChecker(robot, product)
    model, _ = qpmp.scene_model(robot, [], product)
    data = mujoco.MjData(model)
    ids = [model.geom(g.name).id for g in checker.geoms]
    rng = np.random.default_rng(3)
    exact_pairs = 0
    for _ in range(150):
        q = rng.uniform(robot.lower, robot.upper)
        d = checker.distances(q, max_distance=0.1, carrying=True)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pairs = zip(checker.a, checker.b, strict=True)
        ref = np.array([mujoco.mj_geomDistance(model, data, ids[a], ids[b], 10.0, None) for a, b in pairs])
        assert np.all(d.distance[~d.exact] <= ref[~d.exact] + 1e-12)
        assert np.all(np.sign(d.distance[d.exact]) == np.sign(ref[d.exact]))
        shallow = d.exact & (ref > -0.005)
        np.testing.assert_allclose(d.distance[shallow], ref[shallow], atol=1e-9)
        exact_pairs += int(shallow.sum())
    assert exact_pairs > 100


def test_pairs_follow_the_allowed_collision_list(baxter: qpmp.Robot) -> None:
    pairs = collision_pairs(baxter)
    names = {(baxter.collision_geoms[a].link, baxter.collision_geoms[b].link) for a, b in pairs}
    assert ("left_lower_shoulder", "torso") in names  # counted: it can swing into the chest
    assert ("left_upper_shoulder", "torso") not in names  # adjacent
    assert ("left_upper_forearm_visual", "left_upper_elbow_visual") not in names  # in contact at zero
    assert all(not baxter.collision_geoms[a].static for a, _ in pairs)


@pytest.mark.parametrize("name", ROBOTS)
def test_rows_are_the_distance_gradient(name: str) -> None:
    """For near pairs, C Δθ predicts the change of the distance to first order (both points move)."""
    robot = load_robot(name)
    rows = SelfCollisionRows(robot, CollisionSettings(d_safe=0.01, d_influence=0.3))
    rng = np.random.default_rng(5)
    checked = 0
    while checked < 30:
        q = rng.uniform(robot.lower + 0.2, robot.upper - 0.2)
        C, _, active = rows.rows(q)
        d0 = rows.distances(q).distance.copy()
        for k in active[d0[active] > 0.005]:
            direction = rng.normal(size=robot.n)
            h = 1e-6
            plus = rows.checker.distances(q + h * direction).distance[k]
            minus = rows.checker.distances(q - h * direction).distance[k]
            np.testing.assert_allclose(C[k] @ direction, (plus - minus) / (2 * h), atol=1e-5)
            checked += 1


@pytest.mark.parametrize("name", ROBOTS)
def test_a_query_of_some_pairs_reads_what_the_full_query_reads(name: str) -> None:
    """``pairs=`` (own-body boxes, segments and FCL pairs alike): the chosen pairs read bitwise what
    a full query reads, every other pair ``inf``."""
    robot = load_robot(name)
    checker = SelfCollisionChecker(robot, qpmp.Product(0, 1, (0.06, 0.08, 0.05)))
    check_pair_subset_queries(checker, robot, ("point_a", "point_b", "normal"), seed=9)


@pytest.mark.parametrize("name", ROBOTS)
def test_the_broad_phase_keeps_every_pair_closer_than_its_threshold(name: str) -> None:
    """``near_pairs`` (bounding spheres, a static box's own extents): every pair closer than the
    threshold is kept and reads what the full query reads; most pairs are left out."""
    robot = load_robot(name)
    check_near_pairs(SelfCollisionChecker(robot, qpmp.Product(0, 1, (0.06, 0.08, 0.05))), robot, seed=12)


@pytest.mark.parametrize("name", ["elbow6", "baxter_left"])  # (arms with pairs enough for both paths)
def test_the_smallest_distance_is_the_full_querys_below_its_threshold(name: str) -> None:
    """``smallest_distance`` (the broad phase, then the kept pairs in Python floats or arrays): the
    full query's smallest distance, bitwise, wherever that is below the threshold."""
    robot = load_robot(name)
    check_smallest_distance(
        SelfCollisionChecker(robot, qpmp.Product(0, 1, (0.06, 0.08, 0.05))), robot, seed=16
    )


def test_distances_without_witnesses_are_the_same_distances(baxter: qpmp.Robot) -> None:
    """``witnesses=False`` (``smallest_distance`` over more than FEW_PAIRS pairs) reads bitwise the
    distances and flags of the full query, crossing capsule cores included, and leaves the capsule
    pairs' normals NaN."""
    checker = SelfCollisionChecker(baxter, qpmp.Product(0, 1, (0.06, 0.08, 0.05)))
    rng = np.random.default_rng(15)
    crossing = 0
    for q in rng.uniform(baxter.lower, baxter.upper, (600, baxter.n)):
        carrying = bool(rng.integers(2))
        full = checker.distances(q, 0.1, carrying)
        bare = checker.distances(q, 0.1, carrying, witnesses=False)
        np.testing.assert_array_equal(bare.distance, full.distance)
        np.testing.assert_array_equal(bare.exact, full.exact)
        capsules = full.exact & ~np.isin(np.arange(checker.n_pairs), checker._box_pairs) & ~checker._fcl_pairs
        assert np.isnan(bare.normal[capsules]).all()
        crossing += int(np.sum(full.distance[capsules] < 0.0))
    assert crossing > 5

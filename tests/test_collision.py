"""FCL distances against MuJoCo's own geom distances, analytic cases and finite differences."""

from __future__ import annotations

from typing import Any

import fcl
import mujoco
import numpy as np
import pytest

import qpmp
from qpmp.collision import AXIS_SAMPLES, CollisionChecker
from qpmp.scene import scene_model
from qpmp.self_collision import SelfCollisionChecker
from tests.conftest import check_near_pairs, check_pair_subset_queries, check_smallest_distance

OBSTACLES = [
    *qpmp.workbench((0.0, 0.5, 0.0)),
    qpmp.Box((0.3, 1.2, 0.8), (0.2, 0.2, 0.2)),
    qpmp.Box((0.5, 0.5, 0.5), (0.4, 0.3, 0.2)),
    qpmp.Box((0.2, 0.3, -0.3), (0.3, 0.3, 0.3)),
]


def mujoco_distances(robot: qpmp.Robot, checker: CollisionChecker, q: np.ndarray) -> np.ndarray:
    model, ids = scene_model(robot, checker.obstacles)
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    out = np.empty(checker.n_pairs)
    for pair in range(checker.n_pairs):
        geom = model.geom(robot.collision_geoms[checker.geom_index[pair]].name).id
        out[pair] = mujoco.mj_geomDistance(model, data, geom, ids[checker.obstacle_index[pair]], 10.0, None)
    return out


def test_fcl_distances_match_mujoco(robot: qpmp.Robot) -> None:
    checker = CollisionChecker(robot, OBSTACLES)
    rng = np.random.default_rng(0)
    separated = penetrating = 0
    for q in rng.uniform(robot.lower, robot.upper, size=(40, robot.n)):
        ours = checker.distances(q)
        ref = mujoco_distances(robot, checker, q)
        apart = ref > 1e-9
        np.testing.assert_allclose(ours.distance[apart], ref[apart], atol=1e-9)
        # Penetration depths differ between the two libraries' algorithms; the sign must agree.
        assert np.all(ours.distance[ref < -1e-9] < 0)
        separated += int(apart.sum())
        penetrating += int((ref < -1e-9).sum())
    assert separated > 1000 and penetrating > 0


def test_analytic_capsule_box_distance(elbow: qpmp.Robot) -> None:
    """At theta = 0 the flange capsule runs (0, 1.3, 0.8) -> (0, 1.46, 0.8), radius 0.04."""
    box = qpmp.Box((0.0, 1.6, 0.8), (0.1, 0.1, 0.1))  # face at y = 1.55
    d = CollisionChecker(elbow, [box]).distances(np.zeros(6))
    flange = [g.name for g in elbow.collision_geoms].index("flange")
    assert d.distance[flange] == pytest.approx(0.05, abs=1e-12)
    np.testing.assert_allclose(d.point_robot[flange], [0.0, 1.5, 0.8], atol=1e-12)
    np.testing.assert_allclose(d.point_obstacle[flange], [0.0, 1.55, 0.8], atol=1e-12)
    np.testing.assert_allclose(d.normal[flange], [0.0, -1.0, 0.0], atol=1e-12)


def test_analytic_edge_case_that_trips_fcls_gjk(elbow: qpmp.Robot) -> None:
    """A horizontal capsule level with the middle of a box whose nearest feature is an edge.

    FCL's GJK on the primitive shapes reports 4.8 mm too much here; the mesh path is exact.
    """
    box = qpmp.Box((0.3, 1.2, 0.8), (0.2, 0.2, 0.2))
    q = np.array([-2.3286, 0, 0, 0, 0, 0])
    checker = CollisionChecker(elbow, [box])
    d = checker.distances(q)
    shoulder = [g.name for g in elbow.collision_geoms].index("shoulder")
    # The shoulder segment (radius 0.08) spans +-0.1 (cos q1, sin q1) at z = 0.8, the box's
    # mid-height, so the nearest box feature is its vertical edge through (0.2, 1.1).
    a, b = (
        0.1 * np.array([np.cos(q[0]), np.sin(q[0])]),
        -0.1 * np.array([np.cos(q[0]), np.sin(q[0])]),
    )
    corner = np.array([0.2, 1.1])
    t = np.clip((corner - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    ref = np.linalg.norm(a + t * (b - a) - corner) - 0.08
    assert d.distance[shoulder] == pytest.approx(ref, abs=1e-12)
    assert d.distance[shoulder] == pytest.approx(mujoco_distances(elbow, checker, q)[shoulder], abs=1e-12)


def test_deep_penetration_is_negative_beyond_the_radius(elbow: qpmp.Robot) -> None:
    box = qpmp.Box((0.0, 1.38, 0.8), (0.4, 0.4, 0.4))  # swallows the flange segment
    d = CollisionChecker(elbow, [box]).distances(np.zeros(6))
    flange = [g.name for g in elbow.collision_geoms].index("flange")
    assert d.distance[flange] <= -0.04
    # the shortest way out is sideways: 0.2 to the x faces from the axis, plus r = 0.04
    # (along y the whole segment would have to travel 0.32)
    assert d.distance[flange] == pytest.approx(-0.24, abs=1e-6)
    assert np.linalg.norm(d.normal[flange]) == pytest.approx(1.0)


def test_normal_and_witness_give_the_distance_gradient(robot: qpmp.Robot) -> None:
    """d(q + h v) - d(q - h v) = 2 h n^T J_p(witness) v for separated pairs."""
    checker = CollisionChecker(robot, OBSTACLES)
    rng = np.random.default_rng(6)
    h = 1e-6
    checked = 0
    for q in rng.uniform(robot.lower, robot.upper, size=(10, robot.n)):
        base = checker.distances(q)
        v = rng.normal(size=robot.n)
        up, down = checker.distances(q + h * v), checker.distances(q - h * v)
        for pair in np.flatnonzero(base.distance > 0.02):
            geom = robot.collision_geoms[base.geom[pair]]
            if geom.static:
                continue
            J = robot.point_jacobian(q, geom.body_id, base.point_robot[pair])
            predicted = base.normal[pair] @ J @ v
            measured = (up.distance[pair] - down.distance[pair]) / (2 * h)
            assert measured == pytest.approx(predicted, abs=1e-5 * max(1.0, abs(predicted)))
            checked += 1
    assert checked > 100


def test_prefilter_bounds_are_below_true_distances(robot: qpmp.Robot) -> None:
    checker = CollisionChecker(robot, OBSTACLES)
    rng = np.random.default_rng(7)
    for q in rng.uniform(robot.lower, robot.upper, size=(20, robot.n)):
        full = checker.distances(q)
        assert np.all(full.exact)
        pos, rot = robot.geom_poses(q)
        assert np.all(checker.lower_bounds(pos, rot) <= np.maximum(full.distance, 0.0) + 1e-12)
        near = checker.distances(q, max_distance=0.1)
        assert np.all(near.exact[full.distance < 0.1])
        np.testing.assert_array_equal(near.distance[near.exact], full.distance[near.exact])
        assert np.all(np.isnan(near.normal[~near.exact]))
        assert np.all(near.distance[~near.exact] >= 0.1)


def test_far_scene_sends_nothing_to_fcl(elbow: qpmp.Robot) -> None:
    far = [qpmp.Box((10.0 + k, 10.0, 0.0), (0.5, 0.5, 0.5)) for k in range(50)]
    d = CollisionChecker(elbow, far).distances(np.full(6, 0.05), max_distance=0.2)
    assert not d.exact.any()
    assert d.min_distance() > 8.0


def test_obstacle_inside_a_robot_box_is_penetrating(baxter: qpmp.Robot) -> None:
    """A small box wholly inside a torso box: no surface triangles meet, yet it penetrates."""
    chest = max((g for g in baxter.collision_geoms if g.link == "torso"), key=lambda g: min(g.size))
    centre = baxter.model.geom_pos[chest.geom_id]
    inner = qpmp.Box(centre, (0.05, 0.05, 0.05))
    d = CollisionChecker(baxter, [inner]).distances(np.zeros(7))
    torso = [g.name for g in baxter.collision_geoms].index(chest.name)
    # the shortest way out is along the box's thinnest half extent, plus the inner half-width
    assert d.distance[torso] == pytest.approx(-(min(chest.size) + 0.025), abs=1e-6)


def test_capsule_core_wholly_inside_an_obstacle(elbow: qpmp.Robot) -> None:
    big = qpmp.Box((0.0, 0.0, 0.5), (1.0, 1.0, 1.0))  # swallows the base column
    d = CollisionChecker(elbow, [big]).distances(np.zeros(6))
    column = [g.name for g in elbow.collision_geoms].index("base_column")
    # the shortest way out is sideways: 0.5 to a face from the axis plus the radius 0.1
    assert d.distance[column] == pytest.approx(-0.6, abs=1e-6)


def test_moving_only_leaves_out_the_static_geoms_and_nothing_else(robot: qpmp.Robot) -> None:
    full = CollisionChecker(robot, OBSTACLES)
    moving = CollisionChecker(robot, OBSTACLES, moving_only=True)
    keep = [k for k, g in enumerate(robot.collision_geoms) if not g.static]
    assert [g.name for g in moving.geoms] == [robot.collision_geoms[k].name for k in keep]
    pairs = np.flatnonzero(np.isin(full.geom_index, keep))
    for q in np.random.default_rng(3).uniform(robot.lower, robot.upper, size=(10, robot.n)):
        a, b = full.distances(q), moving.distances(q)
        np.testing.assert_array_equal(b.distance, a.distance[pairs])
        np.testing.assert_array_equal(b.normal, a.normal[pairs])


def test_broadphase_of_many_obstacles_keeps_bounds_and_distances(robot: qpmp.Robot) -> None:
    """From BROADPHASE_OBSTACLES boxes on, the pre-filter starts from one sphere per geom. Its bounds
    must stay below MuJoCo's distances, match the covering-sphere bounds of one box at a time where
    they are refined, and the near pairs' distances must not change."""
    from qpmp.collision import BROADPHASE_OBSTACLES

    rng = np.random.default_rng(11)
    boxes = [
        qpmp.Box(rng.uniform([-1.0, -1.0, -0.5], [1.0, 1.5, 1.5]), rng.uniform(0.05, 0.3, 3))
        for _ in range(2 * BROADPHASE_OBSTACLES)
    ]
    many = CollisionChecker(robot, boxes)
    singles = [CollisionChecker(robot, [b]) for b in boxes]
    for q in rng.uniform(robot.lower, robot.upper, size=(10, robot.n)):
        pos, rot = robot.geom_poses(q)
        each = np.column_stack([s.lower_bounds(pos, rot) for s in singles]).reshape(-1)
        # with no cutoff every box is refined: the same bounds as one box at a time
        np.testing.assert_allclose(many.lower_bounds(pos, rot), each, atol=1e-15)
        coarse = many.lower_bounds(pos, rot, max_distance=0.1)
        true = mujoco_distances(robot, many, q)
        assert np.all(coarse <= np.maximum(true, 0.0) + 1e-9)
        near, full = many.distances(q, max_distance=0.1), many.distances(q)
        refined = full.distance < 0.1
        assert np.all(near.exact[refined])
        np.testing.assert_array_equal(near.distance[refined], full.distance[refined])


@pytest.mark.parametrize("task_name", ["report_elbow", "report_baxter"])
def test_a_query_of_some_pairs_reads_what_the_full_query_reads(task_name: str) -> None:
    """``pairs=``: the chosen pairs read bitwise what a full query reads (exact ones with their
    witnesses; a skipped one a bound at least the cutoff), every other pair ``inf``."""
    task = qpmp.Task.load(task_name)
    checker = CollisionChecker(task.robot, task.obstacles, task.product, moving_only=True)
    check_pair_subset_queries(checker, task.robot, ("point_robot", "point_obstacle", "normal"), seed=8)


def sphere_box(centre: np.ndarray, radius: float, box: qpmp.Box) -> tuple[float, np.ndarray, np.ndarray]:
    """Signed distance, sphere point and normal of a sphere and an axis-aligned box, in closed form:
    outside, the centre's gap to its clamp into the box; inside, the way out through the nearest face."""
    rel = centre - box.center
    clamped = np.clip(rel, -box.half, box.half)
    gap = rel - clamped
    if np.linalg.norm(gap) > 0.0:
        n = gap / np.linalg.norm(gap)
        return float(np.linalg.norm(gap) - radius), centre - radius * n, n
    depth = box.half - np.abs(rel)
    axis = int(np.argmin(depth))
    n = np.zeros(3)
    n[axis] = 1.0 if rel[axis] >= 0.0 else -1.0
    return float(-depth[axis] - radius), centre - radius * n, n


def test_axis_samples_of_many_pairs_are_fcls_sphere_box_queries(elbow: qpmp.Robot) -> None:
    """``axis_samples`` of several capsule pairs at once against FCL's own sphere–box queries, one
    sphere at a time: its plain query where the sphere is apart from the box, its signed one where
    they meet. Apart spheres read what FCL reads (the closed form follows its operations)."""
    boxes = qpmp.workbench((0.0, 0.8, 0.0))
    checker = CollisionChecker(elbow, boxes)
    plain = fcl.DistanceRequest(enable_nearest_points=True)
    signed = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
    capsule = np.array([checker.geoms[g].shape == "capsule" for g in checker.geom_index])
    rng = np.random.default_rng(11)
    apart = meeting = 0
    for q in rng.uniform(elbow.lower, elbow.upper, size=(2000, elbow.n)):
        d = checker.distances(q, max_distance=0.05)
        pairs = np.flatnonzero(d.exact & (d.distance < 0.05) & capsule)
        if not pairs.size:
            continue
        distance, points, normals = checker.axis_samples(q, pairs)
        assert distance.shape == (len(pairs), AXIS_SAMPLES) and points.shape == normals.shape
        elbow.forward(q)
        for k, pair in enumerate(pairs.tolist()):
            geom = checker.geoms[checker.geom_index[pair]]
            box = boxes[checker.obstacle_index[pair]]
            centre = elbow.data.geom_xpos[geom.geom_id]
            axis = elbow.data.geom_xmat[geom.geom_id].reshape(3, 3)[:, 2]
            obstacle = fcl.CollisionObject(fcl.Box(*box.size.tolist()), fcl.Transform(np.eye(3), box.center))
            for e, t in enumerate(np.linspace(-1.0, 1.0, AXIS_SAMPLES)):
                sphere = fcl.CollisionObject(
                    fcl.Sphere(geom.size[0]), fcl.Transform(centre + t * geom.size[1] * axis)
                )
                result = fcl.DistanceResult()
                ref = fcl.distance(sphere, obstacle, plain, result)
                if ref > 0.0:
                    apart += 1
                    assert distance[k, e] == pytest.approx(ref, abs=1e-13)
                    np.testing.assert_allclose(points[k, e], result.nearest_points[0], atol=1e-13)
                    normal = result.nearest_points[0] - result.nearest_points[1]
                    np.testing.assert_allclose(normals[k, e], normal / ref, atol=1e-9)
                else:
                    meeting += 1
                    result = fcl.DistanceResult()
                    ref = fcl.distance(sphere, obstacle, signed, result)
                    assert distance[k, e] == pytest.approx(ref, abs=1e-12)
                    np.testing.assert_allclose(points[k, e], result.nearest_points[0], atol=1e-12)
                    assert np.linalg.norm(normals[k, e]) == pytest.approx(1.0)
    assert apart > 500 and meeting > 100
    q = np.zeros(elbow.n)
    for bad in ([checker.n_pairs], [-1], [0.5], [[0, 1]]):
        with pytest.raises(qpmp.OptionError, match="pairs"):
            checker.axis_samples(q, bad)
    for wrong in (checker.n_pairs, -1, 0.5, "0"):
        with pytest.raises(qpmp.OptionError, match="pair"):
            checker.axis_distances(q, wrong)  # type: ignore[arg-type]
    with pytest.raises(qpmp.JointError):
        checker.axis_samples(np.zeros(3), [0])
    carrying = CollisionChecker(elbow, boxes, qpmp.Product(0, 1))  # the product: a box geom, the last
    box_pair = int(np.flatnonzero(carrying.geom_index == len(carrying.geoms) - 1)[0])
    with pytest.raises(qpmp.OptionError, match="capsules"):
        carrying.axis_samples(q, [box_pair])
    assert carrying.axis_distances(q, box_pair) == []


def test_axis_spheres_read_the_closed_form_sphere_box_distance(elbow: qpmp.Robot) -> None:
    """The axis spheres' distances, points and normals (CollisionChecker.axis_distances) against the
    closed form, at configurations that bring capsules within 3 cm of the workbench's boxes or into
    them: FCL's plain sphere-box query is exact; its signed one (GJK/EPA) was off by up to 0.5 mm."""
    boxes = qpmp.workbench((0.0, 0.8, 0.0))
    checker = CollisionChecker(elbow, boxes)
    rng = np.random.default_rng(3)
    apart, depth_errors = 0, []
    for q in rng.uniform(elbow.lower, elbow.upper, size=(400, elbow.n)):
        d = checker.distances(q, max_distance=0.03)
        for pair in np.flatnonzero(d.exact & (d.distance < 0.03)):
            geom = checker.geoms[checker.geom_index[pair]]
            if geom.shape != "capsule":
                continue
            elbow.forward(q)
            centre = elbow.data.geom_xpos[geom.geom_id]
            axis = elbow.data.geom_xmat[geom.geom_id].reshape(3, 3)[:, 2]
            box = boxes[checker.obstacle_index[pair]]
            samples = checker.axis_distances(q, int(pair))
            ends = np.linspace(-1.0, 1.0, len(samples)) * geom.size[1]
            for (dist, point, normal), t in zip(samples, ends, strict=True):
                ref = sphere_box(centre + t * axis, geom.size[0], box)
                if ref[0] > 0.0:  # apart: distance, point and normal exact
                    assert dist == pytest.approx(ref[0], abs=1e-12)
                    np.testing.assert_allclose(point, ref[1], atol=1e-12)
                    np.testing.assert_allclose(normal, ref[2], atol=1e-9)
                    apart += 1
                else:  # meeting the box: FCL's EPA depth is approximate, its sign is not
                    assert dist < 0.0
                    depth_errors.append(abs(dist - ref[0]))
                    # the signed query's own witness on the sphere (its points are off by millimetres)
                    sphere_centre = centre + t * axis
                    assert abs(np.linalg.norm(point - sphere_centre) - geom.size[0]) < 0.01
    assert apart > 50 and depth_errors and max(depth_errors) < 1e-3


@pytest.mark.parametrize("task_name", ["report_elbow", "report_baxter"])
def test_the_broad_phase_keeps_every_pair_closer_than_its_threshold(task_name: str) -> None:
    """``near_pairs`` (one bounding sphere per geom against the boxes): every pair closer than the
    threshold is kept and reads what the full query reads; most pairs are left out."""
    task = qpmp.Task.load(task_name)
    checker = CollisionChecker(task.robot, task.obstacles, task.product, moving_only=True)
    check_near_pairs(checker, task.robot, seed=13)


@pytest.mark.parametrize("task_name", ["report_elbow", "report_baxter"])
def test_the_smallest_distance_is_the_full_querys_below_its_threshold(task_name: str) -> None:
    """``smallest_distance`` (the broad phase, then FCL on the kept pairs): the full query's smallest
    distance, bitwise, wherever that is below the threshold."""
    task = qpmp.Task.load(task_name)
    checker = CollisionChecker(task.robot, task.obstacles, task.product, moving_only=True)
    check_smallest_distance(checker, task.robot, seed=17)


@pytest.mark.parametrize(
    ("arguments", "field"),
    [
        ({"q": "x"}, "q"),
        ({"q": [0.1] * 5}, "q"),
        ({"q": [np.nan] * 6}, "q"),
        ({"max_distance": None}, "max_distance"),
        ({"max_distance": np.nan}, "max_distance"),
        ({"carrying": np.zeros(2)}, "carrying"),
        ({"pairs": 3}, "pairs"),
        ({"pairs": [0.5]}, "pairs"),
        ({"pairs": [-1]}, "pairs"),  # (it measured the last pair)
        ({"pairs": [10_000]}, "pairs"),
        ({"witnesses": "no"}, "witnesses"),  # (the own-body checker's switch)
    ],
)
def test_public_distance_queries_name_a_bad_argument(
    elbow: qpmp.Robot, arguments: dict[str, Any], field: str
) -> None:
    """Both checkers' ``distances`` check what they are given (numpy's TypeError, ValueError or
    IndexError from deep inside before); ``measure`` is the same query unchecked, bit for bit."""
    task = qpmp.Task.load("report_elbow")
    obstacles = CollisionChecker(elbow, task.obstacles, task.product)
    own = SelfCollisionChecker(elbow, task.product)
    for checker in (own,) if "witnesses" in arguments else (obstacles, own):
        with pytest.raises(qpmp.InputError) as info:
            checker.distances(**{"q": task.start, **arguments})
        assert info.value.field == field
        checked = checker.distances(task.start, 0.1, True, [0, 2])
        np.testing.assert_array_equal(
            checked.distance, checker.measure(task.start, 0.1, True, np.array([0, 2])).distance
        )


def test_a_checker_needs_a_product_or_none(elbow: qpmp.Robot) -> None:
    """(A product's name raised AttributeError.)"""
    with pytest.raises(qpmp.OptionError, match="product"):
        CollisionChecker(elbow, [], product="cube")  # type: ignore[arg-type]
    with pytest.raises(qpmp.OptionError, match="product"):
        SelfCollisionChecker(elbow, "cube")  # type: ignore[arg-type]

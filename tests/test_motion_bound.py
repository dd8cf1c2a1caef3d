"""Motion bounds and the pair-distance cache: sound against MuJoCo's geom poses and full queries.

The references are independent of the bounds: points of every geom placed by MuJoCo's forward
kinematics at both configurations, and the checkers' full distance queries.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
import pytest

import qpmp
from qpmp.collision import CollisionChecker, product_geom
from qpmp.motion_bound import PairMotion, joint_reach, pair_reach, revolution_joints
from qpmp.planners.limits import (
    CULL_PAIRS,
    CollisionBlock,
    CollisionRows,
    CollisionSettings,
    PairBlock,
    SelfCollisionBlock,
    SelfCollisionRows,
    uncertain_pairs,
)
from qpmp.planners.loop import LoopOptions
from qpmp.planners.qp import QpStep
from qpmp.self_collision import SelfCollisionChecker
from tests.conftest import ROBOTS, load_robot

SAME_PLAN_ATOL = 1e-12  # rad


def assert_same_plan(a: Any, b: Any) -> None:
    """Two successful plans (loop results or trajectories) of one task that differ only in what the
    distance caches measured: the same steps, and joints equal to SAME_PLAN_ATOL. (A step that binds
    solves the QP with the rows of the pairs whose bounds cannot show them kept, so what was
    measured changes the QP's rows but not its minimiser: only OSQP's rounding differs, about
    1e-15 rad on these plans.)"""
    assert a.status is b.status is qpmp.Status.SUCCESS
    assert a.q.shape == b.q.shape  # the same number of steps
    np.testing.assert_allclose(a.q, b.q, rtol=0.0, atol=SAME_PLAN_ATOL)


def geom_points(robot: qpmp.Robot, q: np.ndarray, product: qpmp.Product) -> list[np.ndarray]:
    """Points on the hull of every collision geom (and the product last), from MuJoCo's poses:
    box corners, capsule ends pushed out by the radius along the axes, sphere poles."""
    robot.forward(q)
    data = robot.data
    out = []
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    for geom in [*robot.collision_geoms, product_geom(robot, product)]:
        if geom.geom_id >= 0:
            c, R = data.geom_xpos[geom.geom_id], data.geom_xmat[geom.geom_id].reshape(3, 3)
        else:
            R = data.site_xmat[robot.tool_site].reshape(3, 3)
            c = data.site_xpos[robot.tool_site] + R @ product.offset
        if geom.shape == "box":
            local = signs * np.asarray(geom.size)
        else:
            half = geom.size[1] if geom.shape == "capsule" else 0.0
            r = geom.size[0]
            ends = np.array([[0.0, 0.0, -half], [0.0, 0.0, half]])
            local = np.vstack([e + r * np.vstack([np.eye(3), -np.eye(3)]) for e in ends])
        out.append(c + local @ R.T)
    return out


@pytest.mark.parametrize("name", ROBOTS)
def test_no_geom_point_moves_farther_than_the_joint_bound(name: str) -> None:
    robot = load_robot(name)
    product = qpmp.Product(0, 1, (0.06, 0.08, 0.05))
    geoms = [*robot.collision_geoms, product_geom(robot, product)]
    reach = joint_reach(robot, geoms, product)
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(robot.lower, robot.upper)
        step = rng.normal(size=robot.n) * rng.choice([1e-3, 0.05, 0.5])
        q2 = np.clip(q + step, robot.lower, robot.upper)
        before, after = geom_points(robot, q, product), geom_points(robot, q2, product)
        bound = reach @ np.abs(q2 - q)
        for g, (a, b) in enumerate(zip(before, after, strict=True)):
            moved = np.linalg.norm(b - a, axis=1).max()
            assert moved <= bound[g] + 1e-12, (geoms[g].name, moved, bound[g])
            if bound[g] > 0:
                worst = max(worst, moved / bound[g])
    assert worst > 0.3  # not vacuous: some geom moves a good part of its bound
    static = [g for g, geom in enumerate(geoms) if geom.static]
    assert np.all(reach[static] == 0.0)


@pytest.mark.parametrize("name", ROBOTS)
def test_a_joint_without_reach_leaves_the_geom_in_place(name: str) -> None:
    """R[g, j] = 0 says joint j does not move geom g: turning that joint alone moves no point."""
    robot = load_robot(name)
    product = qpmp.Product(0, 1)
    reach = joint_reach(robot, robot.collision_geoms, product)
    q = np.clip(np.full(robot.n, 0.3), robot.lower, robot.upper)
    for j in range(robot.n):
        turned = q.copy()
        turned[j] = np.clip(turned[j] + 0.4, robot.lower[j], robot.upper[j])
        before, after = geom_points(robot, q, product), geom_points(robot, turned, product)
        for g in np.flatnonzero(reach[:, j] == 0.0):
            np.testing.assert_array_equal(before[g], after[g])


@pytest.mark.parametrize("name", ROBOTS)
def test_pair_distances_fall_no_faster_than_the_pair_bound(name: str) -> None:
    """Along random walks (small steps and jumps), every pair's exact distance at the next
    configuration is at least its distance less ``PairMotion.fall``: for own pairs (where joints
    that move both geoms leave out) and for obstacle pairs."""
    robot = load_robot(name)
    product = qpmp.Product(0, 1)
    own = SelfCollisionChecker(robot, product)
    boxes = [qpmp.Box((0.2, 0.6, 0.4), (0.3, 0.3, 0.3)), qpmp.Box((-0.3, 0.3, 0.9), (0.2, 0.2, 0.2))]
    obstacles = CollisionChecker(robot, boxes, product, moving_only=True)
    radius_own = np.array([g.bounding_radius for g in own.geoms])
    radius_obs = np.array([g.bounding_radius for g in obstacles.geoms])
    motions: list[tuple[SelfCollisionChecker | CollisionChecker, PairMotion]] = [
        (
            own,
            PairMotion(
                pair_reach(
                    joint_reach(robot, own.geoms, product), own.a, own.b, revolution_joints(robot, own.geoms)
                ),
                radius_own,
                own.a,
                own.b,
            ),
        ),
        (
            obstacles,
            PairMotion(
                joint_reach(robot, obstacles.geoms, product)[obstacles.geom_index],
                radius_obs,
                obstacles.geom_index,
                np.full(obstacles.n_pairs, -1, dtype=np.intp),
            ),
        ),
    ]
    rng = np.random.default_rng(11)
    for checker, motion in motions:
        q = rng.uniform(robot.lower, robot.upper)
        assert np.all(np.isinf(motion.fall(q, *checker.geom_poses(q))))  # first call: unknown
        d = checker.distances(q, carrying=True).distance
        tight = 0
        for k in range(150):
            scale = 0.5 if k % 25 == 0 else 0.01
            q = np.clip(q + rng.normal(size=robot.n) * scale, robot.lower, robot.upper)
            fall = motion.fall(q, *checker.geom_poses(q))
            d_next = checker.distances(q, carrying=True).distance
            assert np.all(d_next >= d - fall - 1e-12)
            tight += int(np.any((fall > 0) & (d - d_next > 0.5 * fall)))
            d = d_next
        assert tight > 10  # the bound is close on some pairs, not just safe


def test_turning_about_a_static_body_of_revolution_leaves_its_distances(robot: qpmp.Robot) -> None:
    """revolution_joints flags the elbow's base column and column top (capsules along the first
    joint's axis) for that joint and nothing on Baxter; turning the joint leaves every distance to
    them as it was (MuJoCo's mj_geomDistance, at random configurations), and their pairs' reach
    for the joint is 0."""
    geoms = robot.collision_geoms
    still = revolution_joints(robot, geoms)
    flagged = {(geoms[g].name, int(j)) for g, j in zip(*np.nonzero(still), strict=True)}
    if robot.name != "elbow6":
        assert not flagged
        return
    assert flagged == {("base_column", 0), ("column_top", 0)}
    own = SelfCollisionChecker(robot)
    reach = pair_reach(joint_reach(robot, own.geoms), own.a, own.b, revolution_joints(robot, own.geoms))
    column = [k for k in range(own.n_pairs) if own.geoms[own.b[k]].name in ("base_column", "column_top")]
    assert column and np.all(reach[column, 0] == 0.0) and np.all(reach[column, 1] > 0.0)
    model, data = robot.model, mujoco.MjData(robot.model)

    def distances(q: np.ndarray) -> np.ndarray:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pairs = [(geoms[own.a[k]].geom_id, geoms[own.b[k]].geom_id) for k in column]
        return np.array([mujoco.mj_geomDistance(model, data, i, k, 10.0, None) for i, k in pairs])

    rng = np.random.default_rng(5)
    changed = np.zeros(2)  # the most any distance changed, turning joint 1 and joint 2 by 0.7 rad
    for q in rng.uniform(robot.lower, robot.upper, size=(20, robot.n)):
        for j in (0, 1):
            turned = np.clip(q + 0.7 * np.eye(robot.n)[j], robot.lower, robot.upper)
            changed[j] = max(changed[j], float(np.max(np.abs(distances(turned) - distances(q)))))
    assert changed[0] < 1e-12 < 1e-3 < changed[1]


def test_the_pose_bound_is_tighter_than_the_joints_for_a_far_joint(baxter: qpmp.Robot) -> None:
    """The shoulder joint's reach over the hand is about a metre; for a turn of the shoulder by
    1e-3 rad the pose bound (the hand's centre displacement plus its size times the angle) is
    close to the true motion, and smaller than the joints' bound whenever a far joint turns."""
    geoms = baxter.collision_geoms
    hand = next(g for g, geom in enumerate(geoms) if geom.link == "left_hand")
    reach = joint_reach(baxter, geoms)
    radius = np.array([g.bounding_radius for g in geoms])
    motion = PairMotion(reach[[hand]], radius, np.array([hand]), np.array([-1]))
    checker = CollisionChecker(baxter, [qpmp.Box((1.0, 1.0, 1.0), (0.1, 0.1, 0.1))])
    q = np.zeros(7)
    motion.fall(q, *checker.geom_poses(q))
    q2 = q.copy()
    q2[0] = 1e-3
    fall = motion.fall(q2, *checker.geom_poses(q2))[0]
    moved = np.linalg.norm(baxter.geom_poses(q2)[0][hand] - baxter.geom_poses(q)[0][hand])
    assert moved <= fall < reach[hand, 0] * 1e-3
    assert fall < moved + radius[hand] * 1e-3 + 1e-9


def counting(measure: Callable[..., Any], n_pairs: int, measured: list[int]) -> Callable[..., Any]:
    """``measure`` that appends how many pairs each call measures to ``measured``."""

    def counted(*args: Any, pairs: np.ndarray | None = None, **kwargs: Any) -> Any:
        measured.append(n_pairs if pairs is None else len(pairs))
        return measure(*args, pairs=pairs, **kwargs)

    return counted


@pytest.mark.parametrize("name", ["report_baxter", "report_elbow"])
def test_the_cache_reads_what_a_full_query_reads_below_its_threshold(name: str) -> None:
    """Queries along a walk (steps, jumps, product picked up and put down, repeated and growing
    thresholds at one configuration): every pair below the threshold is exact and equal to the
    full query, bitwise; every other pair reads a lower bound at least the threshold. The guard's
    ``distance_bounds`` reads the same, asked first at a configuration or after a query."""
    task = qpmp.Task.load(name)
    robot = task.robot
    settings = CollisionSettings(0.02, 0.10, 0.3)
    rng = np.random.default_rng(2)
    for rows in (
        CollisionRows(robot, task.obstacles, settings, task.product),
        SelfCollisionRows(robot, settings, task.product),
    ):
        reference = (
            CollisionChecker(robot, task.obstacles, task.product, moving_only=True)
            if isinstance(rows, CollisionRows)
            else SelfCollisionChecker(robot, task.product)
        )
        measured: list[int] = []
        rows.cache.measure = counting(rows.cache.measure, len(rows.cache.motion.a), measured)
        q, carrying = task.start.copy(), False
        for k in range(200):
            if k % 40 == 39:
                carrying = not carrying
            q = q + rng.normal(size=robot.n) * (0.3 if k % 50 == 0 else 0.004)
            q = np.clip(q, robot.lower, robot.upper)
            full = reference.distances(q, max_distance=0.1, carrying=carrying)
            truth = reference.distances(q, carrying=carrying).distance
            thresholds = sorted(rng.choice([0.0099, 0.0199, 0.05, 0.1], size=2))
            if k % 2:  # the guard's query first: only the distances, nothing else built
                bounds = rows.cache.distance_bounds(q, carrying, thresholds[0]).copy()
                check = full.exact & (full.distance < thresholds[0])
                np.testing.assert_array_equal(bounds[check], full.distance[check])
                assert np.all(bounds[~check] >= thresholds[0])
                assert np.all(bounds <= truth + 1e-12)
            for below in thresholds:
                got = rows.distances(q, carrying, below)
                np.testing.assert_array_equal(rows.cache.distance_bounds(q, carrying, below), got.distance)
                check = full.exact & (full.distance < below)
                assert np.all(got.exact[check])
                np.testing.assert_array_equal(got.distance[check], full.distance[check])
                np.testing.assert_array_equal(got.normal[check], full.normal[check])
                # a pair read exactly reads what the full query reads; any other reads a bound
                np.testing.assert_array_equal(got.distance[got.exact], full.distance[got.exact])
                assert np.all(got.distance[~got.exact] >= below)
                assert np.all(got.distance <= truth + 1e-12)
        n_pairs = len(rows.cache.motion.a)
        if rows.cache.cull:  # Baxter's 452 own pairs: most queries measure a few of them
            assert np.median(measured) < 0.1 * n_pairs
        elif rows.cache.lazy:  # the obstacles: a full query a configuration, then the pairs asked for
            assert n_pairs < CULL_PAIRS and measured.count(n_pairs) >= 200
            if name == "report_baxter":  # the arm comes near the bench: some queries measure a few more
                assert any(0 < m < n_pairs for m in measured)
        else:  # few pairs: every new configuration is one full query, exact to the influence distance
            assert n_pairs < CULL_PAIRS and set(measured) == {n_pairs}


@pytest.mark.parametrize("name", ["report_baxter", "report_elbow"])
def test_rows_hold_only_when_every_row_holds(name: str) -> None:
    """rows_hold (no distance query) is never True for a step that breaks a row of the full rows.
    Configurations from the task's QP plan, which slides along the bench and the body at the
    safety distances."""
    task = qpmp.Task.load(name)
    robot = task.robot
    path = qpmp.plan(task, method="qp", escape="none").q[::5]
    settings = CollisionSettings(0.02, 0.10, 0.3)
    rng = np.random.default_rng(4)
    certified = broken = 0
    for make in (
        lambda: CollisionRows(robot, task.obstacles, settings, task.product),
        lambda: SelfCollisionRows(robot, settings, task.product),
    ):
        rows, reference = make(), make()
        for q in path:
            rows.cache.distance_bounds(q, False, 0.0099)  # as the guard leaves it
            for scale in (1e-4, 3e-3, 3e-2, 0.3):
                x = rng.normal(size=robot.n) * scale
                holds = rows.holds(q, False, x, 0.0)
                C, lo, active = reference.rows(q, False)
                ok = bool(np.all(C[active] @ x >= lo[active]))
                assert ok or not holds
                certified += holds
                broken += not ok
    assert certified > 10  # and it does certify steps
    assert broken > 0  # the check can fail: some steps do break a row


def qp_rule(task: qpmp.Task) -> tuple[QpStep, LoopOptions]:
    """The default QP rule of ``task`` without the escape, and its loop options."""
    loop, options = qpmp.methods.get("qp").parse({"escape": "none"})
    rule, _ = qpmp.methods.get("qp").build(task, options, loop)
    assert isinstance(rule, QpStep)
    return rule, loop


def test_a_plan_with_every_pair_measured_every_query_is_the_same_plan() -> None:
    """With the motion bound switched off (every pair measured at every query, every row computed
    every step), report_elbow's QP plan is the same (:func:`assert_same_plan`)."""
    task = qpmp.Task.load("report_elbow")
    plans = []
    for bounded in (True, False):
        rule, loop = qp_rule(task)
        if not bounded:
            rule.stack.holds = lambda request, dtheta, tol: False  # type: ignore[method-assign]
            for block in rule.stack.row_blocks:
                assert isinstance(block, PairBlock)
                motion = block.collisions.cache.motion
                motion.fall = lambda q, pos, rot, m=motion: np.full(len(m.a), 1e9)  # type: ignore[method-assign,misc]
        plans.append(qpmp.planning.run_task(task, rule, loop))
    assert_same_plan(plans[0], plans[1])


def test_the_reach_bounds_the_distance_from_the_joint_axis(elbow: qpmp.Robot) -> None:
    """Independent of the chain sum: over many configurations, the flange's points' distance from
    joint 1's axis (MuJoCo's xanchor, xaxis) stays within R."""
    geoms = elbow.collision_geoms
    reach = joint_reach(elbow, geoms)
    g = next(k for k, geom in enumerate(geoms) if geom.name == "flange")
    rng = np.random.default_rng(0)
    far = 0.0
    for _ in range(300):
        q = rng.uniform(elbow.lower, elbow.upper)
        points = geom_points(elbow, q, qpmp.Product(0, 1))[g]
        anchor, axis = elbow.data.xanchor[0], elbow.data.xaxis[0]
        rel = points - anchor
        far = max(far, float(np.max(np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1))))
    assert 0.5 * reach[g, 0] < far <= reach[g, 0]


def test_far_boxes_leave_the_plan_the_same() -> None:
    """Twelve boxes far from the arm take the obstacle checker over CULL_PAIRS (and past the
    broad-phase threshold): its queries are culled, and the plan is the plan without them."""
    task = qpmp.Task.load("report_elbow")
    far = [qpmp.Box((2.0 + k, 2.0, 2.0), (0.1, 0.1, 0.1)) for k in range(12)]
    crowded = qpmp.Task(task.robot, task.start, task.waypoints, [*task.obstacles, *far], product=task.product)
    rule, loop = qp_rule(crowded)
    pairs = [b.collisions for b in rule.stack.row_blocks if isinstance(b, PairBlock)]
    assert any(isinstance(rows, CollisionRows) and rows.cache.cull for rows in pairs)
    plain = qpmp.plan(task, method="qp", escape="none")
    assert_same_plan(qpmp.planning.run_task(crowded, rule, loop), plain)


@pytest.mark.parametrize("name", ["report_baxter_executable", "report_elbow"])
def test_pair_bounds_stay_below_the_distances(name: str) -> None:
    """Both checkers' cheap ``pair_bounds`` (pre-filter only), where positive, never exceed the
    distances a full FCL query measures; they read ``inf`` exactly where that query does (the
    product's pairs while not carried), and are not vacuous: some pairs' bounds lie within 5 mm of
    their distance."""
    task = qpmp.Task.load(name)
    robot = task.robot
    rng = np.random.default_rng(5)
    for checker in (
        CollisionChecker(robot, task.obstacles, task.product, moving_only=True),
        SelfCollisionChecker(robot, task.product),
    ):
        pairs = np.arange(checker.n_pairs)
        close = 0
        for k in range(60):
            q, carrying = rng.uniform(robot.lower, robot.upper), bool(k % 2)
            truth = checker.distances(q, carrying=carrying).distance
            bound = checker.pair_bounds(q, carrying, pairs)
            np.testing.assert_array_equal(np.isinf(bound), np.isinf(truth))
            finite = np.isfinite(truth)
            positive = finite & (bound > 0.0)
            assert np.all(bound[positive] <= truth[positive] + 1e-12)
            some = rng.choice(checker.n_pairs, size=5, replace=False)
            np.testing.assert_array_equal(checker.pair_bounds(q, carrying, some), bound[some])
            close += int(np.sum(truth[finite] - bound[finite] < 0.005))
        assert close > 0


@pytest.mark.parametrize("name", ["report_baxter", "report_baxter_executable"])
def test_lazy_obstacle_queries_leave_the_plan_the_same(name: str) -> None:
    """The obstacle cache's lazy full queries (exact only below the distance asked for) against
    full queries exact to the influence distance: the same QP plan, with fewer FCL calls."""
    task = qpmp.Task.load(name)
    plans, calls = [], []
    for lazy in (True, False):
        rule, loop = qp_rule(task)
        rows = next(b.collisions for b in rule.stack.row_blocks if isinstance(b, CollisionBlock))
        assert isinstance(rows, CollisionRows) and rows.cache.lazy
        rows.cache.lazy = lazy
        count = [0]
        pair = rows.checker._pair

        def counted(*args: Any, pair: Callable[..., Any] = pair, count: list[int] = count) -> Any:
            count[0] += 1
            return pair(*args)

        rows.checker._pair = counted  # type: ignore[method-assign,assignment]
        plans.append(qpmp.planning.run_task(task, rule, loop))
        calls.append(count[0])
    assert_same_plan(plans[0], plans[1])
    assert 0 < calls[0] < calls[1]


def test_tightening_the_bounds_leaves_the_plan_the_same() -> None:
    """report_baxter's QP plan (own-body cache culled: 452 pairs) with the pre-filter's tightening
    of the uncertain pairs' bounds and without it: the same plan, and with the tightening
    fewer pairs are measured exactly."""
    task = qpmp.Task.load("report_baxter")
    plans, counts = [], []
    for tighten in (True, False):
        rule, loop = qp_rule(task)
        measured: list[int] = []
        for block in rule.stack.row_blocks:
            assert isinstance(block, PairBlock)
            cache = block.collisions.cache
            if not tighten:
                cache.lower = None
            cache.measure = counting(cache.measure, len(cache.motion.a), measured)
        plans.append(qpmp.planning.run_task(task, rule, loop))
        counts.append(sum(measured))
    assert_same_plan(plans[0], plans[1])
    assert counts[0] < counts[1]


def test_tightening_every_near_pair_at_once_leaves_the_plan_the_same() -> None:
    """report_baxter's QP plan with the own-body cache's tightening of every pair below the
    influence distance (as shipped) and of the uncertain pairs only: the same plan, with
    far fewer tightenings; every tightening covers every near pair not measured there."""
    task = qpmp.Task.load("report_baxter")
    plans, calls = [], []
    for every_near in (True, False):
        rule, loop = qp_rule(task)
        rows = next(b.collisions for b in rule.stack.row_blocks if isinstance(b, SelfCollisionBlock))
        cache, settings = rows.cache, rows.settings
        assert cache.cull and not cache.lazy
        tighten, count, step = cache.tighten, [0], [np.zeros(task.robot.n)]

        def tightened(
            q: np.ndarray,
            carrying: bool,
            pairs: np.ndarray,
            tighten: Callable[..., bool] = tighten,
            count: list[int] = count,
            every_near: bool = every_near,
            cache: Any = cache,
            settings: Any = settings,
            step: list[np.ndarray] = step,
        ) -> bool:
            count[0] += 1
            bound = cache.bounds(q, carrying)
            near = np.flatnonzero((bound < settings.d_influence) & ~cache._measured)
            if every_near:
                assert set(near.tolist()) <= set(pairs.tolist())
            else:  # only the pairs that are uncertain for this step, as before
                pairs = np.intersect1d(pairs, uncertain_pairs(cache, settings, q, carrying, step[0]))
            return bool(tighten(q, carrying, pairs))

        holds = rows.holds

        def kept(
            q: np.ndarray,
            carrying: bool,
            dtheta: np.ndarray,
            tol: float,
            holds: Any = holds,
            step: list[np.ndarray] = step,
        ) -> bool:
            step[0] = dtheta
            return bool(holds(q, carrying, dtheta, tol))

        rows.holds = kept  # type: ignore[method-assign]
        cache.tighten = tightened  # type: ignore[method-assign]
        plans.append(qpmp.planning.run_task(task, rule, loop))
        calls.append(count[0])
    assert_same_plan(plans[0], plans[1])
    assert 0 < 3 * calls[0] < calls[1]

"""The OMPL escape: valid success where the local QP stalls, clear endings, and what it respects."""

from __future__ import annotations

import gc
import re
import sys
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import qpmp
from qpmp.errors import InputError
from qpmp.planners.escape import RETRACE_BAND, RETRACEABLE, STATE_MEMO, VALID, StateValidity, path_exists
from qpmp.planners.qp import QpOptions
from qpmp.self_collision import SelfCollisionChecker

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def direct_elbow() -> tuple[qpmp.Task, qpmp.Trajectory, qpmp.Report]:
    task = qpmp.Task.load("report_elbow_direct")
    traj = qpmp.plan(task, method="qp")
    return task, traj, qpmp.evaluate(traj, task)


def test_the_escape_turns_a_stall_into_valid_success(direct_elbow: tuple) -> None:
    task, traj, report = direct_elbow
    assert qpmp.plan(task, method="qp", escape="none").status is qpmp.Status.STALLED
    assert traj.status is qpmp.Status.SUCCESS and traj.escapes
    assert report.valid and report.escapes == len(traj.escapes)
    assert "escape" in traj.message
    assert report.clearance >= QpOptions().d_safe - 1e-3


def test_every_waypoint_is_reached_by_the_qp_not_the_escape(direct_elbow: tuple) -> None:
    _, traj, _ = direct_elbow
    escape = traj.escape_rows
    for row in traj.segment_ends():
        assert not escape[row]
    for first, last in traj.escapes:  # the QP takes over short of the waypoint
        assert traj.d[last] >= 0.1 - 1e-9
        assert np.all(np.isnan(traj.tau[first - 1 : last]))


def test_the_carried_product_stays_within_its_tilt_bound(direct_elbow: tuple) -> None:
    _, _, report = direct_elbow
    assert report.product_tilt_beyond_ends is not None
    assert report.product_tilt_beyond_ends <= QpOptions().carry_tilt + 1e-9


def test_a_tighter_tilt_bound_is_kept() -> None:
    """7°: a narrower free space, so a longer search (5° takes about 5 s here)."""
    task = qpmp.Task.load("report_elbow_direct")
    bound = np.radians(7.0)
    traj = qpmp.plan(task, method="qp", carry_tilt=bound, escape_time=4.0)
    report = qpmp.evaluate(traj, task)
    assert report.valid and report.escapes
    assert report.product_tilt_beyond_ends is not None and report.product_tilt_beyond_ends <= bound + 1e-9


def test_escape_rows_keep_the_velocity_limits(direct_elbow: tuple) -> None:
    task, traj, _ = direct_elbow
    first, last = traj.escapes[0]
    steps = np.abs(np.diff(traj.q[first - 1 : last + 1], axis=0)) / traj.dt
    assert np.all(steps <= task.robot.velocity_limit * (1 + 1e-9))


class Harmless(qpmp.RowBlock):
    """An inactive row; optionally with a state test that keeps one joint below a value."""

    def __init__(self) -> None:
        self.names = ["harmless"]

    def rows(self, request: qpmp.StepRequest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.zeros((1, len(request.q))), np.array([-np.inf]), np.array([np.inf])


class HarmlessWithTest(Harmless):
    def __init__(self, joint: int, limit: float) -> None:
        super().__init__()
        self.joint, self.limit = joint, limit

    def valid(self, q: np.ndarray) -> bool:
        return bool(q[self.joint] < self.limit)


def test_a_user_block_without_a_state_test_is_not_escaped_past_silently() -> None:
    task = qpmp.Task.load("report_elbow_direct")
    traj = qpmp.plan(task, method="qp", constraints=[Harmless()])
    assert traj.status is qpmp.Status.STALLED
    assert "Harmless" in traj.message and "valid(q)" in traj.message


def test_a_user_block_state_test_is_respected_by_the_escape(direct_elbow: tuple) -> None:
    task, free, _ = direct_elbow
    first, last = free.escapes[0]
    joint = 4  # j5: the free escape swings it up to about -0.1 rad
    limit = float(free.q[first : last + 1, joint].max()) - 0.02
    traj = qpmp.plan(task, method="qp", constraints=[HarmlessWithTest(joint, limit)])
    assert traj.status is qpmp.Status.SUCCESS and traj.escapes, traj.message
    for a, b in traj.escapes:
        assert np.all(traj.q[a : b + 1, joint] < limit)


def _blocked_waypoint_task() -> qpmp.Task:
    """The elbow arm's report task with a small box where the flange must be at the first waypoint:
    every IK solution of that pose puts the flange (rigid with the tool) inside the box."""
    task = qpmp.Task.load("report_elbow")
    W = task.waypoints[0]
    centre = W[:3, 3] - 0.1 * W[:3, 1]  # the flange lies along -y of the tool frame
    blocker = qpmp.Box(centre, (0.04, 0.04, 0.04), name="blocker")
    return qpmp.Task(
        task.robot,
        task.start,
        task.waypoints,
        [*task.obstacles, blocker],
        name="blocked",
        waypoint_names=task.waypoint_names,
        product=task.product,
    )


def test_a_waypoint_without_a_collision_free_ik_ends_infeasible_quickly() -> None:
    task = _blocked_waypoint_task()
    t0 = time.perf_counter()
    traj = qpmp.plan(task, method="qp")
    assert time.perf_counter() - t0 < 2.0 * 5  # the target is 2 s; CI machines are slower and shared
    assert traj.status is qpmp.Status.INFEASIBLE
    assert "waypoint 0 is blocked for every IK solution: flange" in traj.message
    assert "blocker" in traj.message


@pytest.mark.parametrize("name", ["elbow6", "baxter_left"])
def test_tool_rigid_distances_need_no_configuration(name: str) -> None:
    """The geoms rigid with the tool, placed from the tool pose alone, are where the configuration
    puts them: the same distances as at the configuration, and only those pairs."""
    from qpmp.collision import CollisionChecker

    robot = qpmp.Robot.load(name)
    rng = np.random.default_rng(4)
    for _ in range(10):
        q = rng.uniform(robot.lower, robot.upper)
        T = robot.fk(q)
        boxes = [
            qpmp.Box(T[:3, 3] + rng.normal(scale=0.1, size=3), (0.05, 0.06, 0.07), name=f"b{k}")
            for k in range(3)
        ]
        checker = CollisionChecker(robot, boxes, moving_only=True)
        rigid = checker.tool_rigid()[checker.geom_index]
        assert rigid.any() and not rigid.all()
        at_pose = checker.distances_at_tool_pose(T).distance
        at_q = checker.distances(q).distance
        np.testing.assert_allclose(at_pose[rigid], at_q[rigid], atol=1e-9)
        assert np.all(np.isinf(at_pose[~rigid]))


def test_an_unreachable_waypoint_ends_infeasible() -> None:
    task = qpmp.Task.load("report_elbow")
    far = task.waypoints[0].copy()
    far[:3, 3] = [2.5, 0.0, 0.8]  # beyond the arm's reach of 1.5 m
    task = qpmp.Task(task.robot, task.start, [far], task.obstacles, name="far")
    traj = qpmp.plan(task, method="qp")
    assert traj.status is qpmp.Status.INFEASIBLE and "out of reach" in traj.message


def test_an_escape_that_times_out_says_so() -> None:
    task = qpmp.Task.load("report_elbow_direct")
    traj = qpmp.plan(task, method="qp", escape_time=1e-6)
    assert traj.status is qpmp.Status.ESCAPE_TIMEOUT
    assert "found no path" in traj.message


def test_an_escape_path_of_too_many_steps_ends_the_segment_at_once() -> None:
    """At dt = 1e-12 s the escape's path would take some 8e11 steps within the velocity limits: the
    segment ends STEP_BUDGET saying so (sampling it ran the machine out of memory)."""
    task = qpmp.Task.load("report_elbow")
    t0 = time.perf_counter()
    traj = qpmp.plan(task, method="qp", dt=1e-12)
    assert time.perf_counter() - t0 < 30.0
    assert traj.status is qpmp.Status.STEP_BUDGET
    assert re.search(r"the escape's path takes \d{9,} steps of 1e-12 s .* more than 100000", traj.message)


def test_the_escape_budget_is_work_not_time(direct_elbow: tuple) -> None:
    """A budget of state tests ends the search the same way however long they take: a budget too
    small to find the path fails at once; the default finds the same path with the validity test
    slowed down tenfold (as on a slow or loaded machine)."""
    task, free, _ = direct_elbow
    starved = qpmp.plan(task, method="qp", escape_checks=5)
    assert starved.status is qpmp.Status.ESCAPE_TIMEOUT and "5 state tests" in starved.message
    slow = SlowTest()
    traj = qpmp.plan(task, method="qp", constraints=[slow])
    assert slow.calls > 0 and traj.status is qpmp.Status.SUCCESS
    np.testing.assert_array_equal(traj.q, free.q)
    assert traj.escape_time > free.escape_time


class SlowTest(Harmless):
    """An inactive row with a state test that accepts everything, slowly (the row is inactive, so
    the plan is the free one; the test only costs time)."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def valid(self, q: np.ndarray) -> bool:
        self.calls += 1
        time.sleep(2e-4)
        return True


def test_escape_options_are_checked() -> None:
    task = qpmp.Task.load("report_elbow")
    with pytest.raises(qpmp.OptionError, match="escape"):
        qpmp.plan(task, method="qp", escape="rrt")
    with pytest.raises(qpmp.OptionError, match="escape_planner"):
        qpmp.plan(task, method="qp", escape_planner="Dijkstra")
    with pytest.raises(qpmp.OptionError, match="escape_time"):
        qpmp.plan(task, method="qp", escape_time=0.0)
    for bad in (0, 2.5, True):
        with pytest.raises(qpmp.OptionError, match="escape_checks"):
            qpmp.plan(task, method="qp", escape_checks=bad)


class OutsideBand(HarmlessWithTest):
    """A state test that forbids a band of one joint's range: it cuts the joint space in two."""

    def valid(self, q: np.ndarray) -> bool:
        return not self.limit <= q[self.joint] <= self.limit + 0.2


def test_path_exists_joins_free_configurations_and_not_across_a_cut() -> None:
    robot = qpmp.Robot.load("elbow6")
    a, b = np.zeros(robot.n), np.array([1.0, -0.5, 0.8, 0.3, -0.4, 0.6])
    free = StateValidity(robot, [], None, 0.02, 0.01, 0.02)
    assert path_exists(free, a, b, seed=1, max_checks=20_000)
    assert not path_exists(free, a, b, seed=1, max_checks=2)  # the budget is a real bound
    cut = StateValidity(robot, [], None, 0.02, 0.01, 0.02, [OutsideBand(0, 0.4)])
    assert cut.valid(a, False) and cut.valid(b, False)
    assert not path_exists(cut, a, b, seed=1, max_checks=20_000)  # joint 1 must cross [0.4, 0.6]


@pytest.mark.parametrize("name", ["report_elbow_direct", "report_baxter_executable"])
def test_the_state_test_grades_as_the_full_distance_queries(name: str) -> None:
    """The escape's state test (broad phase, then the pairs it keeps) grades every state as the
    thresholds grade the full exact queries of separate checkers: along the task's plan (sliding at
    the safety distances), near it and at random, product held or not, for the start and the
    retrace grades alike; and every grade occurs."""
    task = qpmp.Task.load(name)
    robot = task.robot
    validity = StateValidity(robot, task.obstacles, task.product, 0.02, 0.01, 0.0)
    obstacles = qpmp.CollisionChecker(robot, task.obstacles, task.product, moving_only=True)
    own = SelfCollisionChecker(robot, task.product)
    rng = np.random.default_rng(14)
    path = qpmp.plan(task, method="qp", escape="none").q[::6]
    states = [
        *path,
        *(path + rng.normal(size=path.shape) * 0.03),
        *rng.uniform(robot.lower, robot.upper, (150, robot.n)),
    ]
    seen, seen_clear = set(), set()
    for q in states:
        if not robot.within_limits(q):
            continue
        for carrying in (False, True):
            d_obstacles = obstacles.distances(q, carrying=carrying).min_distance()
            d_own = own.distances(q, carrying=carrying).min_distance()
            for band, grade in (
                (0.0, validity.valid(q, carrying)),
                (RETRACE_BAND, validity.retrace_grade(q, carrying)),
            ):
                expected = VALID
                for d, threshold in ((d_obstacles, 0.02), (d_own, 0.01)):
                    if d < threshold - band:
                        expected = 0
                        break
                    if d < threshold:
                        expected = RETRACEABLE
                assert grade == (expected == VALID if band == 0.0 else expected)
                seen.add(expected)
            # the IK targets' test: the thresholds alone, as the slack of the full queries reads them
            expected_clear = d_obstacles >= 0.02 and d_own >= 0.01
            assert validity.clear(q, carrying) == expected_clear == (validity.slack(q, carrying)[0] >= 0.0)
            seen_clear.add(expected_clear)
    assert seen == {0, RETRACEABLE, VALID}
    assert seen_clear == {False, True}


def test_the_retrace_grades_each_row_as_the_state_test_does() -> None:
    """Walking back along a plan, the retrace's grades are the state test's, row by row, up to the
    first row it may not pass (one placed inside an obstacle, or one folded into the arm itself),
    and measure fewer rows than they grade: rows near a measured one are settled by how little the
    arm moved since."""
    task = qpmp.Task.load("report_elbow_direct")
    robot = task.robot
    rows = qpmp.plan(task, method="qp", escape="none").q
    walker = StateValidity(robot, task.obstacles, task.product, 0.02, 0.01, 0.0)
    rng = np.random.default_rng(3)

    def colliding(obstacle: bool) -> np.ndarray:
        """A configuration inside an obstacle but clear of the arm itself, or the other way round."""
        while True:
            q = rng.uniform(robot.lower, robot.upper)
            d_obstacles = walker.obstacles.smallest_distance(q, 0.05)
            d_own = walker.own.smallest_distance(q, 0.05)
            if (
                (d_obstacles < -0.01 and d_own >= 0.01)
                if obstacle
                else (d_own < -0.005 and d_obstacles >= 0.02)
            ):
                return q

    queries = [0]

    def counting(measure: Callable[..., float]) -> Callable[..., float]:
        def counted(*args: Any) -> float:
            queries[0] += 1
            return measure(*args)

        return counted

    walker.obstacles.smallest_distance = counting(walker.obstacles.smallest_distance)  # type: ignore[method-assign]
    walker.own.smallest_distance = counting(walker.own.smallest_distance)  # type: ignore[method-assign]
    cut = len(rows) // 3
    for obstacle in (True, False):
        trail = np.vstack([rows[:cut], colliding(obstacle)[None], rows[cut:]])
        for carrying in (False, True):
            queries[0] = 0
            reference = StateValidity(robot, task.obstacles, task.product, 0.02, 0.01, 0.0)
            expected = []
            for q in trail[::-1]:
                expected.append(reference.retrace_grade(q, carrying))
                if not expected[-1]:
                    break
            grades = list(walker.retrace_grades(trail, carrying))
            assert grades == expected and grades[-1] == 0 and len(grades) == len(rows) - cut + 1
            assert VALID in grades and queries[0] < len(grades)


def test_the_state_test_remembers_what_it_measured() -> None:
    """A state tested again (as OMPL, the retrace and the goals' samples do) reads the distances
    measured the first time, without a query; the product held or not are two states; the memory
    keeps the last STATE_MEMO states, so a long search cannot grow it without bound."""
    task = qpmp.Task.load("report_baxter")
    robot = task.robot
    validity = StateValidity(robot, task.obstacles, task.product, 0.02, 0.01, 0.0)
    reference = StateValidity(robot, task.obstacles, task.product, 0.02, 0.01, 0.0)
    queries = {"obstacles": 0, "own": 0}

    def counting(name: str, measure: Callable[..., float]) -> Callable[..., float]:
        def counted(*args: Any) -> float:
            queries[name] += 1
            return measure(*args)

        return counted

    validity.obstacles.smallest_distance = counting("obstacles", validity.obstacles.smallest_distance)  # type: ignore[method-assign]
    validity.own.smallest_distance = counting("own", validity.own.smallest_distance)  # type: ignore[method-assign]
    rng = np.random.default_rng(5)
    path = qpmp.plan(task, method="qp", escape="none").q[::40]
    states = [*path, *rng.uniform(robot.lower, robot.upper, (20, robot.n))]
    grades = {}
    for carrying in (False, True):
        for q in states:
            grades[q.tobytes(), carrying] = validity.retrace_grade(q, carrying)
    first = dict(queries)
    assert first["obstacles"] == 2 * len(states) and 0 < first["own"] <= first["obstacles"]
    for carrying in (True, False):
        for q in states:
            assert validity.retrace_grade(q.copy(), carrying) == grades[q.tobytes(), carrying]
            assert validity.valid(q, carrying) == (reference.retrace_grade(q, carrying) == VALID)
            assert grades[q.tobytes(), carrying] == reference.retrace_grade(q, carrying)
    assert queries == first  # nothing measured again
    assert set(grades.values()) >= {0, VALID}
    assert validity._obstacle_memo.cache_info().maxsize == STATE_MEMO
    gc.disable()  # the memory holds no reference cycle: a state test is freed when dropped
    try:
        dropped = weakref.ref(reference)
        del reference
        assert dropped() is None
    finally:
        gc.enable()


def test_state_tests_share_an_own_body_checker_of_their_robot_only() -> None:
    """Among different boxes, state tests of one robot may share its own-body checker and grade as
    with their own; one of another robot or product is refused by name."""
    task = qpmp.Task.load("report_baxter")
    robot = task.robot
    own = SelfCollisionChecker(robot, task.product)
    rng = np.random.default_rng(3)
    states = rng.uniform(robot.lower, robot.upper, (30, robot.n))
    for boxes in (task.obstacles, task.obstacles[:1], []):
        shared = StateValidity(robot, boxes, task.product, 0.02, 0.01, 0.0, own=own)
        alone = StateValidity(robot, boxes, task.product, 0.02, 0.01, 0.0)
        assert shared.own is own
        for q in states:
            assert shared.retrace_grade(q, True) == alone.retrace_grade(q, True)
    with pytest.raises(InputError, match="own"):
        StateValidity(robot, [], None, 0.02, 0.01, 0.0, own=own)  # a checker with the product
    with pytest.raises(InputError, match="own"):
        StateValidity(qpmp.Robot.load("elbow6"), [], task.product, 0.02, 0.01, 0.0, own=own)


def test_a_step_that_fails_is_mended_by_the_escape(tmp_path: Path) -> None:
    """Arm 48 of experiments/random_arms.py: a box link sliding along a box, where the guard cannot
    keep the pair at its safety distance even after six halvings (one witness row misses the
    rotation that brings the box's edge closer). The loop hands such a failed step to the escape,
    as it does a stall: the plan succeeds, valid, where without the escape it ends INFEASIBLE."""
    sys.path.insert(0, str(ROOT / "experiments"))
    from random_arms import arm_task, random_arm

    task = arm_task(*random_arm(5048, "arm48", tmp_path))
    alone = qpmp.plan(task, method="qp", escape="none")
    assert alone.status is qpmp.Status.INFEASIBLE and "even after 6 halvings" in alone.message
    mended = qpmp.plan(task, method="qp")
    assert mended.status is qpmp.Status.SUCCESS and len(mended.escapes) >= 1
    assert qpmp.evaluate(mended, task).valid


def test_a_carry_blocked_by_the_tilt_bound_says_so(tmp_path: Path) -> None:
    """Arm 78 of ``experiments/random_arms.py --product``: the product is level at both ends of its
    carry, so the escape keeps it within 13° of level, and finds no way round within that band.
    The message says that a search without the bound finds one, and it is right: with any tilt
    allowed the plan succeeds, valid."""
    sys.path.insert(0, str(ROOT / "experiments"))
    from random_arms import arm_task, random_arm

    task = arm_task(*random_arm(5078, "arm78", tmp_path), product=True)
    blocked = qpmp.plan(task, method="qp")
    assert blocked.status is qpmp.Status.ESCAPE_TIMEOUT
    assert "without its tilt bound (13°" in blocked.message
    assert "RRTConnect finds one: a larger carry_tilt lets the product through" in blocked.message
    free = qpmp.plan(task, method="qp", carry_tilt=np.pi)
    assert free.status is qpmp.Status.SUCCESS and qpmp.evaluate(free, task).valid

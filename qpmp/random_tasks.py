"""Seeded random tasks for constraint suites and stress runs.

Each task starts at a random configuration within the joint limits and visits the poses of
further random configurations (so every waypoint is reachable), with boxes placed near the
straight tool path between them, where a planner that ignores them would hit them. All these
configurations are kept clear of every box and of the robot's own body and itself (the model's
allowed-collision list), so no task starts in contact.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from qpmp._options import check_count_range, is_count, is_number
from qpmp.collision import CollisionChecker
from qpmp.errors import OptionError, QpmpError
from qpmp.robot import Robot, check_robot
from qpmp.scene import Box
from qpmp.self_collision import SelfCollisionChecker
from qpmp.task import Task


def random_task(
    robot: Robot,
    rng: np.random.Generator,
    boxes: tuple[int, int] = (1, 3),
    waypoints: tuple[int, int] = (1, 1),
    clearance: float = 0.05,
    own_clearance: float = 0.02,
    name: str = "random",
    max_tries: int = 200,
) -> Task:
    """One random task for ``robot``: a start, reachable waypoint poses (the poses of random
    configurations within the limits), boxes near the straight tool path of the segments; every
    configuration ``clearance`` from the boxes and ``own_clearance`` from the robot's own body
    (metres); ``boxes`` and ``waypoints`` bound their counts, ``(low, high)`` inclusive."""
    check_robot(robot)
    check_generator(rng)
    boxes = check_count_range(boxes, "boxes", 0)
    waypoints = check_count_range(waypoints, "waypoints", 1)
    for field, value in (("clearance", clearance), ("own_clearance", own_clearance)):
        if not is_number(value) or not 0.0 <= value < np.inf:
            raise OptionError(field, value, "must be a finite number of metres, at least 0")
    if not is_count(max_tries, 1):
        raise OptionError("max_tries", max_tries, "must be a whole number, at least 1")
    margin = 0.1
    lower, upper = robot.lower + margin, robot.upper - margin
    own = SelfCollisionChecker(robot)
    for _ in range(max_tries):
        count = int(rng.integers(waypoints[0], waypoints[1] + 1))
        configs = [rng.uniform(lower, upper) for _ in range(count + 1)]
        if min(own.smallest_distance(q, own_clearance) for q in configs) < own_clearance:
            continue
        poses = [robot.fk(q) for q in configs]
        points = [T[:3, 3] for T in poses]
        if min(np.linalg.norm(b - a) for a, b in itertools.pairwise(points)) < 0.2:
            continue
        obstacles = []
        for k in range(int(rng.integers(boxes[0], boxes[1] + 1))):
            seg = int(rng.integers(0, count))
            obstacles.append(_box_near(points[seg], points[seg + 1], rng, f"box{k}"))
        checker = CollisionChecker(robot, obstacles)
        if min(checker.smallest_distance(q, clearance) for q in configs) < clearance:
            continue
        names = [f"goal{k}" for k in range(count)] if count > 1 else ["goal"]
        return Task(robot, configs[0], poses[1:], obstacles, name=name, waypoint_names=names)
    raise QpmpError(f"no clear random task for {robot.name} in {max_tries} tries")


def _box_near(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, name: str) -> Box:
    """A box of 5–20 cm beside the segment a→b, 5–25 cm off it."""
    point = a + rng.uniform(0.2, 0.8) * (b - a)
    direction = rng.normal(size=3)
    axis = (b - a) / np.linalg.norm(b - a)
    direction -= (direction @ axis) * axis
    direction /= np.linalg.norm(direction)
    size = rng.uniform(0.05, 0.2, size=3)
    return Box(point + rng.uniform(0.05, 0.25) * direction, size, name=name)


def random_tasks(
    robot_names: tuple[str, ...],
    count: int,
    seed: int = 0,
    boxes: tuple[int, int] = (1, 3),
    waypoints: tuple[int, int] = (1, 1),
) -> Iterator[Task]:
    """``count`` tasks, alternating between the robots, reproducible from ``seed``. The arguments
    are checked here, before the first task is drawn."""
    robots = [Robot.load(name) for name in check_robot_names(robot_names)]
    check_seeded_count(count, seed)
    boxes = check_count_range(boxes, "boxes", 0)
    waypoints = check_count_range(waypoints, "waypoints", 1)
    return _random_tasks(robots, count, seed, boxes, waypoints)


def _random_tasks(
    robots: list[Robot], count: int, seed: int, boxes: tuple[int, int], waypoints: tuple[int, int]
) -> Iterator[Task]:
    """The tasks of :func:`random_tasks`, drawn one by one."""
    rng = np.random.default_rng(seed)
    for k in range(count):
        robot = robots[k % len(robots)]
        yield random_task(robot, rng, boxes, waypoints, name=f"random{k:04d}_{robot.name}")


def check_generator(rng: object) -> None:
    """An :class:`OptionError` unless ``rng`` is a numpy random generator."""
    if not isinstance(rng, np.random.Generator):
        raise OptionError(
            "rng", rng, "expected a numpy.random.Generator, e.g. numpy.random.default_rng(seed)"
        )


def check_robot_names(robot_names: Any) -> Sequence[Any]:
    """``robot_names`` if it is a non-empty sequence (of names, which :meth:`Robot.load` checks),
    else an :class:`OptionError`: a lone string would be read letter by letter."""
    if isinstance(robot_names, (str, bytes)) or not isinstance(robot_names, Sequence) or not robot_names:
        raise OptionError("robot_names", robot_names, "expected a non-empty sequence of robot names")
    return robot_names


def check_seeded_count(count: Any, seed: Any) -> None:
    """An :class:`OptionError` unless ``count`` and ``seed`` are whole numbers, at least 0."""
    for field, value in (("count", count), ("seed", seed)):
        if not is_count(value, 0):
            raise OptionError(field, value, "must be a whole number, at least 0")

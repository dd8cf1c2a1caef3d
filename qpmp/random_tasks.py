"""Seeded random tasks for constraint suites and stress runs.

Each task starts at a random configuration within the joint limits and visits the poses of
further random configurations (so every waypoint is reachable), with boxes placed near the
straight tool path between them, where a planner that ignores them would hit them. All these
configurations are kept clear of every box and of the robot's own body and itself (the model's
allowed-collision list), so no task starts in contact.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np

from qpmp.collision import CollisionChecker
from qpmp.errors import QpmpError
from qpmp.robot import Robot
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
    configuration ``clearance`` from the boxes and ``own_clearance`` from the robot's own body."""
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
    """``count`` tasks, alternating between the robots, reproducible from ``seed``."""
    robots = [Robot.load(name) for name in robot_names]
    rng = np.random.default_rng(seed)
    for k in range(count):
        robot = robots[k % len(robots)]
        yield random_task(robot, rng, boxes, waypoints, name=f"random{k:04d}_{robot.name}")

"""Seeded random tasks for constraint suites and stress runs.

Each task starts at a random configuration within the joint limits and goes to the pose of
another random configuration (so the goal is reachable), with boxes placed near the straight tool
path between them, where a planner that ignores them would hit them. Start and goal
configurations are kept clear of every box.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from qpmp.collision import CollisionChecker
from qpmp.robot import Robot
from qpmp.scene import Box
from qpmp.task import Task


def random_task(
    robot: Robot,
    rng: np.random.Generator,
    boxes: tuple[int, int] = (1, 3),
    clearance: float = 0.05,
    name: str = "random",
    max_tries: int = 200,
) -> Task:
    """One random task for ``robot``: start, one reachable goal pose, 1–3 boxes near the path."""
    margin = 0.1
    lower, upper = robot.lower + margin, robot.upper - margin
    for _ in range(max_tries):
        q_start, q_goal = rng.uniform(lower, upper), rng.uniform(lower, upper)
        p_start, T_goal = robot.fk(q_start)[:3, 3], robot.fk(q_goal)
        p_goal = T_goal[:3, 3]
        if np.linalg.norm(p_goal - p_start) < 0.2:
            continue
        obstacles = [
            _box_near(p_start, p_goal, rng, f"box{k}")
            for k in range(int(rng.integers(boxes[0], boxes[1] + 1)))
        ]
        checker = CollisionChecker(robot, obstacles)
        if min(checker.distances(q).min_distance() for q in (q_start, q_goal)) < clearance:
            continue
        return Task(robot, q_start, [T_goal], obstacles, name=name, waypoint_names=["goal"])
    raise RuntimeError(f"no clear random task for {robot.name} in {max_tries} tries")


def _box_near(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, name: str) -> Box:
    """A box of 5–20 cm beside the segment a→b, 5–25 cm off it."""
    point = a + rng.uniform(0.2, 0.8) * (b - a)
    direction = rng.normal(size=3)
    axis = (b - a) / np.linalg.norm(b - a)
    direction -= (direction @ axis) * axis
    direction /= np.linalg.norm(direction)
    size = rng.uniform(0.05, 0.2, size=3)
    return Box(point + rng.uniform(0.05, 0.25) * direction, size, name=name)


def random_tasks(robot_names: tuple[str, ...], count: int, seed: int = 0) -> Iterator[Task]:
    """``count`` tasks, alternating between the robots, reproducible from ``seed``."""
    robots = [Robot.load(name) for name in robot_names]
    rng = np.random.default_rng(seed)
    for k in range(count):
        robot = robots[k % len(robots)]
        yield random_task(robot, rng, name=f"random{k:04d}_{robot.name}")

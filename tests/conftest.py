"""Shared fixtures: the two shipped robots, loaded once per session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings
from scipy.spatial.transform import Rotation

import qpmp
from qpmp.collision import CollisionChecker
from qpmp.self_collision import FEW_PAIRS, SelfCollisionChecker

settings.register_profile("qpmp", deadline=None, max_examples=150, derandomize=True)
settings.load_profile("qpmp")

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def elbow() -> qpmp.Robot:
    return qpmp.Robot.load("elbow6")


@pytest.fixture(scope="session")
def baxter() -> qpmp.Robot:
    return qpmp.Robot.load("baxter_left")


SHAPES_ARM = Path(__file__).resolve().parent / "data" / "shapes_arm.xml"  # every collision shape
ROBOTS = ["elbow6", "baxter_left", "shapes_arm"]  # the shipped robots, and the test arm


def load_robot(name: str) -> qpmp.Robot:
    """A shipped robot, or ``"shapes_arm"``: a test arm with sphere, capsule and box collision geoms."""
    return qpmp.Robot.load(SHAPES_ARM if name == "shapes_arm" else name)


def shapes_task(arm: qpmp.Robot) -> qpmp.Task:
    """The test arm (or a copy of it) carrying a product from a pick pose to a place pose past a crate."""
    pick = arm.fk(np.array([0.8, -0.3, 1.0, 0.2, 0.6, 0.1]))
    place = arm.fk(np.array([-0.7, -0.4, 1.1, -0.2, 0.5, 0.0]))
    crate = qpmp.Box(center=(0.45, 0.0, 0.1), size=(0.2, 0.2, 0.2), name="crate")
    start = np.array([0.0, -0.6, 1.2, 0.0, 0.4, 0.0])
    return qpmp.Task(arm, start, [pick, place], [crate], "shapes", product=qpmp.Product(0, 1))


@pytest.fixture(scope="session", params=ROBOTS)
def robot(request: pytest.FixtureRequest) -> qpmp.Robot:
    return load_robot(request.param)


def fd_spatial_jacobian(robot: qpmp.Robot, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of fk: columns [p_dot + p x omega; omega] with omega spatial."""
    J = np.zeros((6, robot.n))
    p = robot.fk(q)[:3, 3]
    for i in range(robot.n):
        e = np.zeros(robot.n)
        e[i] = h
        Tp, Tm = robot.fk(q + e), robot.fk(q - e)
        pdot = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        omega = Rotation.from_matrix(Tp[:3, :3] @ Tm[:3, :3].T).as_rotvec() / (2 * h)
        J[:, i] = np.concatenate([pdot + np.cross(p, omega), omega])
    return J


def check_pair_subset_queries(
    checker: CollisionChecker | SelfCollisionChecker,
    robot: qpmp.Robot,
    witnesses: tuple[str, ...],
    seed: int,
    cutoff: float = 0.1,
) -> None:
    """``checker.distances(..., pairs=)`` at 100 random configurations (product held or not, random
    subsets): the chosen pairs read bitwise what a full query reads (``exact`` flags; distance and
    the ``witnesses`` fields of the exact ones; a skipped one a bound at least ``cutoff``), every
    other pair ``inf`` and not exact; and enough pairs are exact for the check to mean something."""
    rng = np.random.default_rng(seed)
    exact = 0
    for _ in range(100):
        q = rng.uniform(robot.lower, robot.upper)
        carrying = bool(rng.integers(2))
        full = checker.distances(q, cutoff, carrying)
        pairs = np.sort(rng.choice(checker.n_pairs, size=rng.integers(0, checker.n_pairs + 1), replace=False))
        part = checker.distances(q, cutoff, carrying, pairs=pairs)
        np.testing.assert_array_equal(part.exact[pairs], full.exact[pairs])
        e = pairs[full.exact[pairs]]
        for name in ("distance", *witnesses):
            np.testing.assert_array_equal(getattr(part, name)[e], getattr(full, name)[e])
        assert np.all(part.distance[pairs[~full.exact[pairs]]] >= cutoff)
        rest = np.setdiff1d(np.arange(checker.n_pairs), pairs)
        assert np.all(np.isinf(part.distance[rest])) and not part.exact[rest].any()
        exact += len(e)
    assert exact > 20


def check_near_pairs(checker: CollisionChecker | SelfCollisionChecker, robot: qpmp.Robot, seed: int) -> None:
    """``checker.near_pairs`` at random configurations (product held or not) and thresholds: every
    pair closer than the threshold (an exact query of every pair) is among them, their query reads
    bitwise what a full query to the threshold reads for those pairs, and the broad phase leaves
    most pairs out."""
    rng = np.random.default_rng(seed)
    close = kept = total = 0
    for _ in range(100):
        q = rng.uniform(robot.lower, robot.upper)
        carrying = bool(rng.integers(2))
        exact = checker.distances(q, carrying=carrying).distance
        for below in (0.011, 0.021, 0.1):
            near = checker.near_pairs(q, below, carrying)
            closer = np.flatnonzero(exact < below)
            assert np.isin(closer, near).all()
            full = checker.distances(q, below, carrying)
            part = checker.distances(q, below, carrying, pairs=near)
            np.testing.assert_array_equal(part.distance[closer], full.distance[closer])
            assert part.min_distance() == full.min_distance() or full.min_distance() >= below
            close, kept, total = close + len(closer), kept + len(near), total + checker.n_pairs
    assert close > 20 and kept < 0.5 * total


def check_smallest_distance(
    checker: CollisionChecker | SelfCollisionChecker, robot: qpmp.Robot, seed: int
) -> None:
    """``checker.smallest_distance`` at random configurations (product held or not) and thresholds:
    bitwise the smallest distance of an exact query of every pair where that is below the
    threshold, at least the threshold otherwise; both occur often, and the broad phase keeps up to
    FEW_PAIRS pairs (the floats' path) as well as more (the arrays')."""
    rng = np.random.default_rng(seed)
    closer = farther = few = many = 0
    for _ in range(100):
        q = rng.uniform(robot.lower, robot.upper)
        carrying = bool(rng.integers(2))
        exact = checker.distances(q, carrying=carrying).min_distance()
        for below in (0.011, 0.021, 0.1, 0.3):
            smallest = checker.smallest_distance(q, below, carrying)
            if exact < below:
                assert smallest == exact
                closer += 1
            else:
                assert smallest >= below
                farther += 1
            kept = len(checker.near_pairs(q, below, carrying))
            few, many = few + (0 < kept <= FEW_PAIRS), many + (kept > FEW_PAIRS)
    assert closer > 20 and farther > 20 and few > 20 and many > 20

"""Shared fixtures: the two shipped robots, loaded once per session."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings
from scipy.spatial.transform import Rotation

import qpmp

settings.register_profile("qpmp", deadline=None, max_examples=150, derandomize=True)
settings.load_profile("qpmp")

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def elbow() -> qpmp.Robot:
    return qpmp.Robot.load("elbow6")


@pytest.fixture(scope="session")
def baxter() -> qpmp.Robot:
    return qpmp.Robot.load("baxter_left")


@pytest.fixture(scope="session", params=["elbow6", "baxter_left"])
def robot(request: pytest.FixtureRequest) -> qpmp.Robot:
    return qpmp.Robot.load(request.param)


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

"""Shared fixtures: the two shipped robots, loaded once per session."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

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

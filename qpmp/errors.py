"""Exceptions raised by qpmp.

Every error raised on purpose derives from :class:`QpmpError`. Errors about bad input
also derive from :class:`ValueError` and carry the offending ``field`` and ``value``.
"""

from __future__ import annotations

from pathlib import PurePath
from typing import Any


class QpmpError(Exception):
    """Base class of every error qpmp raises on purpose."""


class InputError(QpmpError, ValueError):
    """Bad input: the message names the field and the value."""

    def __init__(self, field: str, value: Any, problem: str) -> None:
        self.field = field
        self.value = value
        self.problem = problem
        super().__init__(f"{field}: {problem} (got {_short(value)})")


class PoseError(InputError):
    """A pose is not a rigid transform (shape, finiteness, rotation, bottom row)."""


class JointError(InputError):
    """A joint vector has the wrong length, is not finite, or leaves the joint limits."""


class ObstacleError(InputError):
    """An obstacle is malformed (shape, non-finite values, non-positive size)."""


class RobotNotFoundError(InputError, LookupError):
    """The robot name is not a shipped model and not a path to an MJCF file."""


class ModelError(InputError):
    """An MJCF model lacks what qpmp needs (a tool site, hinge joints, limits)."""


class TaskFileError(InputError):
    """A task file is missing, is not valid TOML, or lacks a key."""


class OptionError(InputError):
    """A planner option is unknown or out of range."""


class ConstraintError(InputError):
    """A constraint block is malformed: its names, or the rows it returned."""


class RenderError(QpmpError, RuntimeError):
    """MuJoCo cannot render on this machine (no OpenGL context): the message says why and what to
    install or set."""


def _short(value: Any, limit: int = 120) -> str:
    """``repr`` of ``value``, numpy arrays and scalars as plain lists and numbers, cut to ``limit``."""
    text = repr(_plain(value))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _plain(value: Any) -> Any:
    """numpy arrays and scalars as Python lists and numbers, paths as strings, inside tuples and
    lists too."""
    if isinstance(value, PurePath):
        return str(value)
    if hasattr(value, "tolist") and type(value).__module__ == "numpy":
        return value.tolist()
    if isinstance(value, (tuple, list)):
        return type(value)(_plain(v) for v in value)
    return value

"""Where the shipped robot models and task files live.

From a wheel they are package data (``qpmp/_data/``); from a source checkout or an editable
install they are the repository's ``robots/`` and ``experiments/tasks/``.
"""

from __future__ import annotations

import os
from pathlib import Path

from qpmp.errors import OptionError

_PACKAGE = Path(__file__).resolve().parent


def _find(packaged: str, in_repo: str) -> Path:
    for candidate in (_PACKAGE / "_data" / packaged, _PACKAGE.parent / in_repo):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"qpmp data folder {in_repo!r} not found next to {_PACKAGE}")


def robots_dir() -> Path:
    """Folder holding the shipped MJCF models (``elbow6.xml``, ``baxter_left.xml``)."""
    return _find("robots", "robots")


def tasks_dir() -> Path:
    """Folder holding the shipped task files (``report_elbow.toml``, ``report_baxter.toml``)."""
    return _find("tasks", "experiments/tasks")


def as_path(value: object, field: str = "path") -> Path:
    """``value`` as a Path, or an :class:`OptionError` naming ``field`` for anything but a string or
    an ``os.PathLike``."""
    if not isinstance(value, (str, os.PathLike)):
        raise OptionError(field, value, "expected a file path (a string or os.PathLike)")
    return Path(value)

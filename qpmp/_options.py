"""Option dataclasses: each field's default and help text, in one place for parsing, ``--help`` and docs."""

from __future__ import annotations

import argparse
import dataclasses
import numbers
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from qpmp.errors import OptionError


def is_number(value: Any) -> bool:
    """Whether ``value`` is a real number (numpy's too), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def is_switch(value: Any) -> bool:
    """Whether ``value`` is true or false (a bool, numpy's too)."""
    return isinstance(value, (bool, np.bool_))


def is_count(value: Any, least: int) -> bool:
    """Whether ``value`` is a whole number (numpy's too, not a bool) of at least ``least``."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and bool(value >= least)


def check_share(value: Any, field: str) -> None:
    """An :class:`OptionError` naming ``field`` unless ``value`` is a number in [0, 1]."""
    if not (is_number(value) and 0.0 <= value <= 1.0):
        raise OptionError(field, value, "must be a number in [0, 1]")


def check_count_range(value: Any, field: str, least: int) -> tuple[int, int]:
    """``value`` as a ``(low, high)`` pair of whole numbers with ``least <= low <= high``, or an
    :class:`OptionError` naming ``field``."""
    if (
        isinstance(value, (str, bytes))
        or not isinstance(value, Sequence)
        or len(value) != 2
        or not all(is_count(v, least) for v in value)
        or value[0] > value[1]
    ):
        raise OptionError(field, value, f"expected (low, high): whole numbers with {least} <= low <= high")
    return int(value[0]), int(value[1])


# An option's declared type, as the annotation's text, and what its value must be.
_KINDS: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "float": ("a number", is_number),
    "bool": ("true or false", is_switch),
    "str": ("a string", lambda v: isinstance(v, str)),
    "str | None": ("a string or None", lambda v: v is None or isinstance(v, str)),
}


def option(default: Any, help: str) -> Any:
    """A dataclass field with a ``default`` and a one-line ``help`` text."""
    return dataclasses.field(default=default, metadata={"help": help})


def option_help(cls: type) -> list[tuple[str, Any, str]]:
    """``(name, default, help)`` for every field of the option dataclass ``cls`` that has a default."""
    out = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            continue
        out.append((f.name, default, str(f.metadata.get("help", ""))))
    return out


def check_kinds(options: Any) -> None:
    """An :class:`OptionError` for the first field of the option dataclass ``options`` whose value is
    not of the kind its annotation declares (a number for ``float``, not a bool; a bool for
    ``bool``; ...), before any range check compares it: ``tau="abc"`` is named, not a numpy
    ``TypeError``, and ``fast_path="no"`` is refused, not read as true. Fields of other types
    (integers, whose checks name their range) are left to the class."""
    for f in dataclasses.fields(options):
        kind = _KINDS.get(str(f.type))
        value = getattr(options, f.name)
        if kind is not None and not kind[1](value):
            raise OptionError(f.name, value, f"must be {kind[0]}")


def at_least(least: int) -> Callable[[str], int]:
    """An argparse type: an integer of at least ``least`` (a command line's counts)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer (got {text!r})") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be at least {least} (got {value})")
        return value

    return parse

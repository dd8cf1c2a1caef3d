"""Option dataclasses: each field's default and help text, in one place for parsing, ``--help`` and docs."""

from __future__ import annotations

import dataclasses
from typing import Any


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

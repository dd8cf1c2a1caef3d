"""What a sweep plans: parts (grids of robots × families × seeds × methods × option values), and
the units of work they expand to.

A **part** is a grid: every robot × family × seed is a *cell* of ``n`` generated tasks, and every
task is planned with every method variant × every combination of the swept option values (the
Cartesian product of ``grid``), on top of the part's fixed ``options``. A **unit** is one task
with all its plans: it is generated once, and its rows are written together. A task is generated
from its own seed sequence ``(seed, robot, family, index)``, so it is the same in every part,
sweep, worker and back-end.

A spec is checked before any work starts (:meth:`SweepSpec.validate`): unknown robots, families,
methods or options, empty grids and ``n < 1`` are refused, naming the field.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from qpmp._options import check_share, is_number
from qpmp.errors import InputError, OptionError
from qpmp.methods import get
from qpmp.robot import Robot, robot_source
from qpmp.scene_families import FAMILIES
from qpmp.task import tomllib


@dataclass(frozen=True)
class Variant:
    """A planner configuration under a label: ``method`` with fixed ``options``."""

    label: str
    method: str
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Part:
    """One grid of a sweep (see the module docstring). ``time_limit`` bounds one plan and its
    evaluation (seconds of wall time, ``None``: unbounded)."""

    robots: tuple[str, ...] = ("elbow6", "baxter_left")
    families: tuple[str, ...] = ("open",)
    variants: tuple[Variant, ...] = (Variant("qp", "qp"),)
    grid: Mapping[str, tuple[Any, ...]] = field(default_factory=dict)
    options: Mapping[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0,)
    n: int = 10
    infeasible_share: float = 0.0
    time_limit: float | None = 120.0

    def combos(self) -> list[dict[str, Any]]:
        """Every combination of the swept option values (one empty combination without a grid)."""
        names = sorted(self.grid)
        return [
            dict(zip(names, values, strict=True))
            for values in itertools.product(*(self.grid[k] for k in names))
        ]

    def plans(self) -> list[tuple[Variant, dict[str, Any]]]:
        """(variant, swept values) of every plan of one task, in row order."""
        return [(v, combo) for v in self.variants for combo in self.combos()]


@dataclass(frozen=True)
class Unit:
    """One task of a part and the plans to make of it."""

    part: int
    robot: str
    family: str
    seed: int
    index: int
    model: str | None = None  # the file to load when ``robot`` is a relative path read elsewhere

    @property
    def task_id(self) -> str:
        """The task's identity: the same task wherever the same id appears."""
        return f"{self.family}/{self.robot}/s{self.seed}/{self.index:05d}"

    @property
    def key(self) -> str:
        """The unit's identity in a sweep (a task may be planned in two parts)."""
        return f"{self.part}:{self.task_id}"

    def entropy(self) -> list[int]:
        """The task's seed sequence: it depends on nothing but the seed, robot, family and index."""
        return [self.seed, zlib.crc32(self.robot.encode()), zlib.crc32(self.family.encode()), self.index]


@dataclass(frozen=True)
class SweepSpec:
    """A sweep: one or more parts under a name."""

    parts: tuple[Part, ...]
    name: str = "sweep"
    base: str | None = None  # the folder robot files named by a relative path are in (None: cwd)

    def validate(self) -> None:
        """Refuse a spec that cannot run, naming the field (before any work starts)."""
        if not self.parts:
            raise OptionError("parts", self.parts, "a sweep needs at least one part")
        if self.base is not None and not Path(self.base).is_absolute():
            raise OptionError("base", self.base, "must be an absolute folder")
        for k, part in enumerate(self.parts):
            _validate_part(part, f"parts[{k}]", self.model)

    def model(self, robot: str) -> str:
        """What :meth:`qpmp.Robot.load` reads for ``robot``: a shipped name as it is, a relative
        path under ``base``. The task's identity and seed keep ``robot`` as the spec gives it, so
        a spec file and its robots moved together give the same tasks."""
        return robot_source(robot, self.base)

    def units(self) -> Iterator[Unit]:
        """Every unit, in row order (part, robot, family, seed, index)."""
        for k, part in enumerate(self.parts):
            for robot, family, seed in itertools.product(part.robots, part.families, part.seeds):
                model = self.model(robot)
                for index in range(part.n):
                    yield Unit(k, robot, family, seed, index, None if model == robot else model)

    def with_n(self, n: int) -> SweepSpec:
        """The same sweep with ``n`` tasks in every cell."""
        return SweepSpec(tuple(dataclasses.replace(p, n=n) for p in self.parts), self.name, self.base)

    def to_json(self) -> str:
        """The spec as JSON (stored beside a sweep's rows, so that it can be resumed)."""
        data: dict[str, Any] = {"name": self.name, "parts": [asdict(p) for p in self.parts]}
        if self.base is not None:
            data["base"] = self.base
        return json.dumps(data, sort_keys=True)

    @classmethod
    def load(cls, path: str | Path) -> SweepSpec:
        """A spec file (TOML, or JSON by its ``.json`` suffix; the fields of :meth:`from_dict`).
        Robot files named by a relative path are read from the file's folder, as a task file's are."""
        path = Path(path).expanduser()
        if not path.is_file():
            raise OptionError("spec", str(path), "no such file")
        kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
        text = path.read_text()
        try:
            data = json.loads(text) if kind == "JSON" else tomllib.loads(text)
        except (ValueError, tomllib.TOMLDecodeError) as exc:
            raise OptionError("spec", str(path), f"not valid {kind}: {exc}") from exc
        if not isinstance(data, Mapping):
            raise OptionError("spec", str(path), "expected a mapping of spec fields")
        base = path.resolve().parent
        if isinstance(data.get("base"), str):
            base = base / Path(data["base"]).expanduser()
        return cls.from_dict({**data, "base": str(base)})

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SweepSpec:
        """A spec from plain data (JSON, TOML): ``{"name": ..., "parts": [{...}, ...]}``, or one
        part's fields at the top level; a variant may be a method name or ``{label, method, options}``;
        ``base``: the folder relative robot paths are read from (:meth:`load` sets the file's)."""
        if not isinstance(data, Mapping):
            raise OptionError("spec", data, "expected a mapping")
        raw_parts = data.get("parts", [{k: v for k, v in data.items() if k not in ("name", "base")}])
        if not isinstance(raw_parts, Sequence) or isinstance(raw_parts, str):
            raise OptionError("parts", raw_parts, "expected a list of parts")
        parts = tuple(_part_from_dict(p, f"parts[{k}]") for k, p in enumerate(raw_parts))
        base = data.get("base")
        if base is not None and not isinstance(base, str):
            raise OptionError("base", base, "expected a folder (a string)")
        return cls(parts, str(data.get("name", "sweep")), base)


PART_FIELDS = frozenset(Part.__dataclass_fields__)


def _part_from_dict(data: Any, where: str) -> Part:
    if not isinstance(data, Mapping):
        raise OptionError(where, data, "expected a mapping of part fields")
    unknown = sorted(set(data) - PART_FIELDS)
    if unknown:
        raise OptionError(
            f"{where}.{unknown[0]}", data[unknown[0]], f"unknown field; valid: {sorted(PART_FIELDS)}"
        )
    fields: dict[str, Any] = dict(data)
    for name in ("robots", "families", "seeds"):
        if name in fields:
            fields[name] = tuple(_as_list(fields[name], f"{where}.{name}"))
    if "variants" in fields:
        fields["variants"] = tuple(
            _variant(v, f"{where}.variants[{k}]") for k, v in enumerate(_as_list(fields["variants"], where))
        )
    if "grid" in fields:
        grid = fields["grid"]
        if not isinstance(grid, Mapping):
            raise OptionError(f"{where}.grid", grid, "expected a mapping option -> list of values")
        fields["grid"] = {k: tuple(_as_list(v, f"{where}.grid.{k}")) for k, v in grid.items()}
    if "options" in fields and not isinstance(fields["options"], Mapping):
        raise OptionError(f"{where}.options", fields["options"], "expected a mapping option -> value")
    return Part(**fields)


def _as_list(value: Any, where: str) -> list[Any]:
    if isinstance(value, str | int | float):
        return [value]
    if not isinstance(value, Sequence):
        raise OptionError(where, value, "expected a list")
    return list(value)


def _variant(value: Any, where: str) -> Variant:
    if isinstance(value, Variant):
        return value
    if isinstance(value, str):
        return Variant(value, value)
    if isinstance(value, Mapping) and "method" in value:
        extra = sorted(set(value) - {"label", "method", "options"})
        if extra:
            raise OptionError(
                f"{where}.{extra[0]}", value[extra[0]], "unknown field; valid: label, method, options"
            )
        options = value.get("options", {})
        if not isinstance(options, Mapping):
            raise OptionError(f"{where}.options", options, "expected a mapping option -> value")
        return Variant(str(value.get("label", value["method"])), str(value["method"]), dict(options))
    raise OptionError(where, value, "expected a method name or {label, method, options}")


def _validate_part(part: Part, where: str, model: Callable[[str], str]) -> None:
    if not isinstance(part.n, int) or isinstance(part.n, bool) or part.n < 1:
        raise OptionError(f"{where}.n", part.n, "tasks per cell must be an integer >= 1")
    for name in ("robots", "families", "seeds", "variants"):
        if not getattr(part, name):
            raise OptionError(f"{where}.{name}", getattr(part, name), "must not be empty")
    for robot in part.robots:
        if not isinstance(robot, str):
            raise OptionError(f"{where}.robots", robot, "expected a robot name or an MJCF path (a string)")
        try:
            Robot.load(model(robot))
        except InputError as exc:
            raise OptionError(f"{where}.robots", robot, exc.problem) from exc
    for family in part.families:
        if family not in FAMILIES:
            raise OptionError(f"{where}.families", family, f"unknown family; choose from {FAMILIES}")
    for seed in part.seeds:
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise OptionError(f"{where}.seeds", seed, "seeds are integers >= 0")
    labels = [v.label for v in part.variants]
    if len(set(labels)) != len(labels):
        raise OptionError(f"{where}.variants", labels, "labels must be distinct")
    for name, values in part.grid.items():
        if not values:
            raise OptionError(f"{where}.grid.{name}", values, "a swept option needs at least one value")
        if name in part.options:
            raise OptionError(f"{where}.grid.{name}", values, "is also a fixed option")
    check_share(part.infeasible_share, f"{where}.infeasible_share")
    if part.time_limit is not None and not (is_number(part.time_limit) and part.time_limit > 0):
        raise OptionError(f"{where}.time_limit", part.time_limit, "must be > 0 seconds (or None)")
    for variant, combo in part.plans():
        options = {**part.options, **variant.options, **combo}
        try:
            get(variant.method).parse(options)
        except OptionError as exc:
            raise OptionError(f"{where}.{variant.label}.{exc.field}", exc.value, exc.problem) from exc

"""A sweep's output folder: the spec, a journal of finished units, and the final tables.

* ``spec.json``: the spec, written before the first unit; ``--resume`` continues it.
* ``rows.jsonl``: the journal, one JSON row per line; a finished unit's rows are appended in one
  write, flushed and synced before the next unit is recorded, so a killed sweep loses at most the
  units that were still running. On resume, a torn last line or a unit with only some of its rows
  (a kill in mid-write) is dropped and that unit planned again, so every unit appears exactly once.
* ``rows.parquet`` (pyarrow), written when the sweep finishes: every row in spec order.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from qpmp.errors import OptionError
from qpmp.sweeps.spec import SweepSpec

SPEC_FILE, JOURNAL_FILE, TABLE_FILE = "spec.json", "rows.jsonl", "rows.parquet"


class Store:
    """The output folder of one sweep."""

    def __init__(self, out: Path) -> None:
        self.out = Path(out)
        self.journal = self.out / JOURNAL_FILE

    def check(self, spec: SweepSpec, resume: bool) -> None:
        """Refuse, writing nothing, what :meth:`open` would refuse: a file in the folder's place, a
        folder holding another sweep (unless resuming), resuming a different spec."""
        spec_file = self.out / SPEC_FILE
        if self.out.exists() and not self.out.is_dir():
            raise OptionError("out", str(self.out), "is a file, not a folder")
        if spec_file.exists():
            if not resume:
                raise OptionError(
                    "out", str(self.out), "holds a sweep already; resume it or choose another folder"
                )
            stored = spec_file.read_text()
            if json.loads(stored) != json.loads(spec.to_json()):
                raise OptionError("resume", str(self.out), "the folder holds a different sweep spec")

    def open(self, spec: SweepSpec, resume: bool) -> dict[str, list[dict[str, Any]]]:
        """Prepare the folder for ``spec`` (:meth:`check` first); the rows already finished, by unit
        key (empty unless resuming)."""
        self.check(spec, resume)
        spec_file = self.out / SPEC_FILE
        if not spec_file.exists():
            self.out.mkdir(parents=True, exist_ok=True)
            spec_file.write_text(spec.to_json())
        done = self._finished(spec) if resume else {}
        self._rewrite(row for rows in done.values() for row in rows)
        return done

    def _finished(self, spec: SweepSpec) -> dict[str, list[dict[str, Any]]]:
        expected = {u.key: len(spec.parts[u.part].plans()) for u in spec.units()}
        found: dict[str, list[dict[str, Any]]] = {}
        if self.journal.exists():
            for line in self.journal.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:  # the torn last line of a killed write
                    continue
                found.setdefault(f"{row['part']}:{row['task_id']}", []).append(row)
        return {key: rows for key, rows in found.items() if len(rows) == expected.get(key)}

    def _rewrite(self, rows: Iterable[dict[str, Any]]) -> None:
        tmp = self.journal.with_suffix(".tmp")
        with tmp.open("w") as f:
            for row in rows:
                f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(self.journal)

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        """Record one finished unit (one write, flushed and synced)."""
        with self.journal.open("a") as f:
            f.write("".join(json.dumps(row) + "\n" for row in rows))
            f.flush()
            os.fsync(f.fileno())

    def write_table(self, rows: Sequence[dict[str, Any]]) -> Path:
        """Every row as ``rows.parquet`` (columns: the union of the rows' keys, in first-seen order)."""
        columns: dict[str, None] = {}
        for row in rows:
            columns.update(dict.fromkeys(row))
        mixed = {c for c in columns if c.startswith("option_") and len(_kinds(rows, c)) > 1}
        table = pa.Table.from_pylist(
            [{c: json.dumps(row.get(c)) if c in mixed else row.get(c) for c in columns} for row in rows]
        )
        path = self.out / TABLE_FILE
        pq.write_table(table, path)
        return path


def _kinds(rows: Sequence[dict[str, Any]], column: str) -> set[type]:
    """The value types of a swept option's column (int and float count as one; a column of several
    kinds, say numbers and strings, is stored as JSON text)."""
    kinds = {type(row[column]) for row in rows if row.get(column) is not None}
    return {float if k is int else k for k in kinds}


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a sweep's ``rows.parquet`` (or of the folder holding it)."""
    path = Path(path)
    if path.is_dir():
        path = path / TABLE_FILE
    if not path.is_file():
        raise OptionError("rows", str(path), "no such sweep table")
    rows: list[dict[str, Any]] = pq.read_table(path).to_pylist()
    return rows

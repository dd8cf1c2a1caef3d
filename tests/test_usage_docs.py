"""The examples in docs/usage.md run as written."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "usage.md"
BLOCK = re.compile(r"```(bash|python)\n(.*?)```", re.S)


def blocks(kind: str) -> list[str]:
    return [body for lang, body in BLOCK.findall(DOC.read_text()) if lang == kind]


def test_the_page_has_examples() -> None:
    assert len(blocks("bash")) >= 3 and len(blocks("python")) >= 5


def test_command_line_examples(tmp_path: Path) -> None:
    for body in blocks("bash"):
        for line in body.splitlines():
            if not line.startswith("qpmp "):
                continue
            words = shlex.split(line.split("#", 1)[0])
            result = subprocess.run(
                [sys.executable, "-m", "qpmp", *words[1:]], cwd=tmp_path, capture_output=True, text=True
            )
            assert result.returncode == 0, f"{line}\n{result.stdout}\n{result.stderr}"
    assert (tmp_path / "results" / "results.md").is_file()
    assert (tmp_path / "runs" / "figures" / "report_baxter_qp.gif").is_file()
    for sweep in ("sweep-tau", "sweep-ray"):  # the local and the Ray sweep wrote their tables
        assert (tmp_path / sweep / "rows.parquet").is_file() and (tmp_path / sweep / "summary.md").is_file()


def test_python_examples(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    for body in blocks("python"):
        exec(compile(body, str(DOC), "exec"), namespace)
    for name in ("my_task.toml", "my_run.npz", "path.png", "joints.png", "clearance.png", "run.gif"):
        assert (tmp_path / name).is_file(), name

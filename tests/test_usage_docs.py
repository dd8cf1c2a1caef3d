"""The examples in docs/usage.md run as written."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "usage.md"
BLOCK = re.compile(r"```(bash|python|xml)\n(.*?)```", re.S)
MODEL = re.compile(r'<mujoco model="(\w+)"')
PRINTS = re.compile(r"prints `([^`]+)`(?: and `([^`]+)`)?")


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


def test_python_examples(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    for body in blocks("xml"):  # an MJCF model the page asks the reader to save as MODEL.xml
        match = MODEL.search(body)
        assert match, body[:80]
        (tmp_path / f"{match.group(1)}.xml").write_text(body)
    namespace: dict[str, object] = {}
    for body in blocks("python"):
        exec(compile(body, str(DOC), "exec"), namespace)
    files = (
        "my_task.toml",
        "my_run.npz",
        "path.png",
        "joints.png",
        "clearance.png",
        "run.gif",
        "my_arm_task.toml",
    )
    for name in files:
        assert (tmp_path / name).is_file(), name
    assert "<exclude" in (tmp_path / "my_arm.xml").read_text()  # the allowed-collision list written
    assert 'robot = "my_arm.xml"' in (tmp_path / "my_arm_task.toml").read_text()
    printed = capsys.readouterr().out.splitlines()
    said = PRINTS.findall(DOC.read_text().replace("\n", " "))  # what the page says is printed
    assert said
    for line in (line for lines in said for line in lines if line):
        assert line in printed

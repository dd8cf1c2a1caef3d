"""The package finds its robots and tasks from an editable install and from a wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image

import qpmp
from qpmp._paths import robots_dir, tasks_dir

ROOT = Path(__file__).resolve().parents[1]


def test_data_folders_are_the_repository_folders() -> None:
    assert robots_dir() == ROOT / "robots"
    assert tasks_dir() == ROOT / "experiments" / "tasks"


def test_installed_package_loads_robots_and_tasks_from_any_directory(tmp_path: Path) -> None:
    code = (
        "import qpmp, sys; "
        "t = qpmp.Task.load('report_baxter'); r = qpmp.Robot.load('elbow6'); "
        "print(qpmp.__file__, t.robot.n, r.n)"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, check=True
    )
    path, n_baxter, n_elbow = out.stdout.split()
    assert Path(path).resolve() == Path(qpmp.__file__).resolve()
    assert (n_baxter, n_elbow) == ("7", "6")


def test_wheel_ships_robots_and_tasks(tmp_path: Path) -> None:
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("qpmp-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for needed in (
        "qpmp/_data/robots/elbow6.xml",
        "qpmp/_data/robots/baxter_left.xml",
        "qpmp/_data/tasks/report_elbow.toml",
        "qpmp/_data/tasks/report_baxter.toml",
        "qpmp/robot.py",
    ):
        assert needed in names
    # Unpacked on the path ahead of the source tree, the wheel's copy of the data is what loads.
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = "import qpmp; r = qpmp.Robot.load('baxter_left'); print(qpmp.__file__); print(r.path)"
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(site)},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert Path(out[0]).is_relative_to(site)
    assert Path(out[1]) == site / "qpmp" / "_data" / "robots" / "baxter_left.xml"


def test_demo_reproduces_both_report_tasks(tmp_path: Path) -> None:
    """The README's demo: both tasks, the report's numbers beside ours, both figures written."""
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "reproduce_report.py"),
            "--repeat",
            "1",
            "--figures",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "report_elbow  | SUCCESS | 920 (920)" in out
    assert "report_baxter | SUCCESS" in out and "(865)" in out and "(0.636)" in out
    for name in ("report_elbow", "report_baxter"):
        pixels = np.asarray(Image.open(tmp_path / f"{name}_bmatrix_path.png").convert("L"), dtype=float)
        assert pixels.std() > 10.0  # not blank

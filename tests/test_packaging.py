"""The package finds its robots and tasks from an editable install and from a wheel."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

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


def test_demo_prints_both_start_poses() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "show_start_poses.py")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "report_elbow: elbow6" in out and "report_baxter: baxter_left" in out
    task = qpmp.Task.load("report_elbow")
    x = task.robot.fk(task.start)[0, 3]
    assert f"{x:+.6f}" in out

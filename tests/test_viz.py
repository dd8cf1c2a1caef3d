"""Every figure function on a tiny trajectory: files written, not blank."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import qpmp
from qpmp import viz


def tiny() -> tuple[qpmp.Trajectory, qpmp.Task]:
    task = qpmp.Task.load("report_elbow")
    path = task.start + np.outer(np.linspace(0.0, 1.0, 6), np.radians([20, -10, 15, 5, 5, 5]))
    segment = np.array([0, 0, 0, 1, 1, 2])
    return qpmp.Trajectory.from_joint_path(task.robot, path, dt=0.1, segment=segment, task=task.name), task


def variance(path: Path) -> float:
    return float(np.asarray(Image.open(path).convert("L"), dtype=float).std())


def test_every_figure_on_a_tiny_trajectory(tmp_path: Path) -> None:
    traj, task = tiny()
    outputs = [
        viz.plot_tool_path(traj, task, tmp_path / "path.png"),
        viz.plot_joints(traj, task, tmp_path / "joints.png"),
        viz.plot_clearance(traj, task, tmp_path / "clearance.png", d_safe=0.02),
        viz.plot_switch_steps({"a": traj, "b": traj}, tmp_path / "switch.png", window=3),
        viz.key_moments(traj, task, tmp_path / "moments.png", width=120, height=90),
        viz.animation(traj, task, tmp_path / "run.gif", frames=3, width=120, height=90),
    ]
    for path in outputs:
        assert path.is_file() and variance(path) > 5.0, path.name
    assert getattr(Image.open(tmp_path / "run.gif"), "n_frames", 1) == 3


def test_renders_show_the_product_only_while_carried(tmp_path: Path) -> None:
    task = qpmp.Task.load("report_elbow")
    with viz.SceneRenderer(task, 160, 120) as scene:
        without = scene.frame(task.start, carrying=False)
        with_product = scene.frame(task.start, carrying=True)
    assert without.shape == (120, 160, 3)
    assert np.abs(without.astype(int) - with_product.astype(int)).sum() > 0


def test_renders_need_whole_positive_sizes(tmp_path: Path) -> None:
    """A width of 0 failed deep in PIL ("cannot write empty image")."""
    traj, task = tiny()
    for size in ((0, 24), (32, -1), (32.5, 24), (True, 24)):
        with pytest.raises(qpmp.OptionError, match=r"width|height"):
            width, height = size
            viz.animation(traj, task, tmp_path / "a.gif", frames=2, width=width, height=height)  # type: ignore[arg-type]


def test_an_animation_needs_two_frames_or_more(tmp_path: Path) -> None:
    """Fewer frames were taken as two without a word (``qpmp compare --frames -1`` ran)."""
    traj, task = tiny()
    for frames in (1, 0, -1, 2.5, True):
        with pytest.raises(qpmp.OptionError, match="frames"):
            viz.animation(traj, task, tmp_path / "a.gif", frames=frames)  # type: ignore[arg-type]
    result = subprocess.run(
        [sys.executable, "-m", "qpmp", "compare", "--frames", "1", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "--frames: must be at least 2 (got 1)" in result.stderr
    assert not (tmp_path / "results.md").exists()


def test_figures_of_a_task_without_obstacles(tmp_path: Path) -> None:
    """A task may have no obstacles: the clearance plot shows the own-body line alone (it raised
    IndexError on the empty per-geom table), and the switch plot of one waypoint has no legend."""
    task = qpmp.Task.load("report_elbow")
    bare = qpmp.Task(task.robot, task.start, task.waypoints[:1], [], "bare")
    traj = qpmp.plan(bare, "qp")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib's "No artists with labels" among them
        paths = [
            viz.plot_clearance(traj, bare, tmp_path / "clearance.png", d_safe=0.02),
            viz.plot_switch_steps({"qp": traj}, tmp_path / "switch.png"),
        ]
    assert all(p.is_file() and variance(p) > 5.0 for p in paths)


def test_figures_name_a_bad_argument(tmp_path: Path) -> None:
    """Each figure checks what it is given (AttributeError, TypeError or matplotlib's ValueError
    from inside before): the trajectory and task as a pair, the path, and its own numbers."""
    traj, task = tiny()
    out = tmp_path / "f.png"
    calls = {
        "traj": lambda: viz.plot_joints("run.npz", task, out),  # type: ignore[arg-type]
        "path": lambda: viz.plot_tool_path(traj, task, 3),  # type: ignore[arg-type]
        "frame_every": lambda: viz.plot_tool_path(traj, task, out, frame_every=0),
        "d_safe": lambda: viz.plot_clearance(traj, task, out, d_safe="2 cm"),  # type: ignore[arg-type]
        "window": lambda: viz.plot_switch_steps({"run": traj}, out, window=-1),
        "trajectories": lambda: viz.plot_switch_steps([traj], out),  # type: ignore[arg-type]
    }
    for field, call in calls.items():
        with pytest.raises(qpmp.OptionError) as info:
            call()
        assert info.value.field == field

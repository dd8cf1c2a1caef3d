"""The OpenGL backend choice and the reason given when MuJoCo cannot render."""

from __future__ import annotations

import ctypes.util
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest

import qpmp
from qpmp import _gl, results, viz
from tests.test_viz import tiny


def _machine(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], libraries: set[str], context: str | None = None
) -> None:
    """Pretend this machine has the environment ``env`` (display and MUJOCO_GL) and ``libraries``,
    and that mujoco chose the GL context of module ``context`` at import (by default the one its
    import picks for ``env``'s MUJOCO_GL: egl, osmesa, else glfw)."""
    for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    found = {name: f"lib{name}.so" for name in libraries}
    monkeypatch.setattr(ctypes.util, "find_library", found.get)
    asked = env.get("MUJOCO_GL", "")
    module = context or (f"mujoco.{asked}" if asked in ("egl", "osmesa") else "mujoco.glfw")
    monkeypatch.setattr(mujoco, "GLContext", type("GLContext", (), {"__module__": module}))


@pytest.mark.parametrize(
    ("env", "libraries", "backend"),
    [
        ({}, {"EGL", "OSMesa"}, "egl"),
        ({}, {"OSMesa"}, "osmesa"),
        ({}, set(), None),
        ({"MUJOCO_GL": "osmesa"}, {"EGL"}, "osmesa"),  # the user's choice stands
        ({"DISPLAY": ":0"}, {"EGL"}, None),  # a display: MuJoCo's own default
    ],
)
def test_the_backend_is_chosen_only_without_a_display_or_a_choice(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], libraries: set[str], backend: str | None
) -> None:
    _machine(monkeypatch, env, libraries)
    assert _gl.choose_backend() == backend
    assert os.environ.get("MUJOCO_GL") == (backend if backend or "MUJOCO_GL" in env else None)


@pytest.mark.parametrize(
    ("env", "libraries", "words"),
    [
        ({"MUJOCO_GL": "osmesa"}, {"EGL"}, ["MUJOCO_GL=osmesa", "no OSMesa library", "libosmesa6"]),
        ({"MUJOCO_GL": "egl"}, {"OSMesa"}, ["MUJOCO_GL=egl", "no EGL library", "libegl1"]),
        ({"MUJOCO_GL": "glfw"}, {"EGL"}, ["MUJOCO_GL=glfw needs a display"]),
        ({}, set(), ["neither EGL nor OSMesa", "libegl1", "libosmesa6"]),
    ],
)
def test_why_mujoco_cannot_render_names_the_backend_and_the_fix(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], libraries: set[str], words: list[str]
) -> None:
    _machine(monkeypatch, env, libraries)
    problem = _gl.render_problem()
    assert problem is not None and all(word in problem for word in words), problem
    assert not _gl.can_render()


@pytest.mark.parametrize(
    ("env", "libraries"),
    [({"MUJOCO_GL": "egl"}, {"EGL"}), ({"MUJOCO_GL": "osmesa"}, {"OSMesa"}), ({"DISPLAY": ":0"}, set())],
)
def test_a_backend_with_its_library_or_a_display_renders(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], libraries: set[str]
) -> None:
    _machine(monkeypatch, env, libraries)
    assert _gl.render_problem() is None and _gl.can_render()


def test_skipped_renders_are_announced_once(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Figures of several plans on a machine that cannot render: the plots are written, and the
    reason the renders are skipped is said once, not once a plan."""
    traj, task = tiny()
    _machine(monkeypatch, {"MUJOCO_GL": "osmesa"}, set())
    results._say_once.cache_clear()
    for k in range(3):
        paths = results.trajectory_figures(traj, task, tmp_path, f"plan{k}", True, 2, 64, 48)
        assert [p.suffix for p in paths] == [".png"] * 3 and all(p.is_file() for p in paths)
    problem = _gl.render_problem()
    assert problem is not None
    err = capsys.readouterr().err.splitlines()
    assert err == [f"qpmp: no OpenGL for MuJoCo here, skipping the renders: {problem}"]


def test_mujoco_imported_before_qpmp_chose_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    """mujoco imported first, with MUJOCO_GL unset: it took GLFW; qpmp's choice (egl) came too late.
    The reason says so, and a renderer raises a typed error instead of MuJoCo's FatalError."""
    _machine(monkeypatch, {"MUJOCO_GL": "egl"}, {"EGL"}, context="mujoco.glfw")
    assert _gl.backend_in_force() == "glfw"
    problem = _gl.render_problem()
    assert problem is not None and "imported before MUJOCO_GL=egl" in problem
    assert "import qpmp before mujoco" in problem
    with pytest.raises(qpmp.RenderError, match="imported before MUJOCO_GL=egl"):
        viz.SceneRenderer(qpmp.Task.load("report_elbow"))


def test_rendering_turned_off_at_import_is_named(monkeypatch: pytest.MonkeyPatch) -> None:
    _machine(monkeypatch, {"MUJOCO_GL": "disable"}, {"EGL"})
    monkeypatch.delattr(mujoco, "GLContext")
    assert _gl.backend_in_force() == "disable"
    assert "turn rendering off" in (_gl.render_problem() or "")


def test_a_renderer_where_mujoco_can_render_draws() -> None:
    """The check lets a working backend through: the real one of this test run."""
    if not _gl.can_render():
        pytest.skip(f"no OpenGL here: {_gl.render_problem()}")
    task = qpmp.Task.load("report_elbow")
    with viz.SceneRenderer(task, 64, 48) as scene:
        image = scene.frame(task.start)
    assert image.shape == (48, 64, 3) and float(np.std(image)) > 1.0

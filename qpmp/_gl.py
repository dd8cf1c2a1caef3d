"""Choose MuJoCo's OpenGL backend for offscreen rendering before mujoco is imported.

MuJoCo reads ``MUJOCO_GL`` once, at import. Without a display (no ``DISPLAY`` or
``WAYLAND_DISPLAY``) and with no choice made by the user, pick EGL if its library is present,
else OSMesa. Nothing changes when ``MUJOCO_GL`` is already set or a display exists.
"""

from __future__ import annotations

import ctypes.util
import os


def choose_backend() -> str | None:
    """Set ``MUJOCO_GL`` when it is unset and there is no display; return the backend in force."""
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return backend
    return None


def can_render() -> bool:
    """Whether MuJoCo can open an OpenGL context here (a display, or EGL / OSMesa offscreen)."""
    backend = os.environ.get("MUJOCO_GL")
    if backend == "egl":
        return ctypes.util.find_library("EGL") is not None
    if backend == "osmesa":
        return ctypes.util.find_library("OSMesa") is not None
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))

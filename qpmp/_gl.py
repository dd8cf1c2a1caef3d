"""Choose MuJoCo's OpenGL backend for offscreen rendering before mujoco is imported.

MuJoCo reads ``MUJOCO_GL`` once, at import. Without a display (no ``DISPLAY`` or
``WAYLAND_DISPLAY``) and with no choice made by the user, pick EGL if its library is present,
else OSMesa. Nothing changes when ``MUJOCO_GL`` is already set or a display exists. Where MuJoCo
cannot render, :func:`render_problem` says why (also when mujoco was imported before qpmp, too
early for the choice).
"""

from __future__ import annotations

import ctypes.util
import os
import sys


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


_INSTALL = {"egl": "libegl1 and libgl1-mesa-dri", "osmesa": "libosmesa6"}
_LIBRARY = {"egl": "EGL", "osmesa": "OSMesa"}


# MuJoCo's context classes by module, and the backend each is
_CONTEXT_BACKEND = {
    "mujoco.egl": "egl",
    "mujoco.osmesa": "osmesa",
    "mujoco.glfw": "glfw",
    "mujoco.cgl": "cgl",
}


def backend_in_force() -> str | None:
    """The OpenGL backend MuJoCo renders with: once mujoco is imported, the one it chose then (its
    ``GLContext``; ``"disable"`` without one); before, what ``MUJOCO_GL`` asks for (None: unset)."""
    asked = os.environ.get("MUJOCO_GL")
    mujoco = sys.modules.get("mujoco")
    if mujoco is None:
        return asked
    context = getattr(mujoco, "GLContext", None)
    if context is None:
        return "disable"
    return _CONTEXT_BACKEND.get(context.__module__, asked)  # (a placeholder where the import failed)


def render_problem() -> str | None:
    """Why MuJoCo cannot open an OpenGL context here, naming the backend in force and what to
    do; None when it can (EGL or OSMesa with its library, or another backend with a display)."""
    backend, asked = backend_in_force(), os.environ.get("MUJOCO_GL")
    if backend in _LIBRARY:
        if ctypes.util.find_library(_LIBRARY[backend]) is not None:
            return None
        return (
            f"MUJOCO_GL={backend}, but there is no {_LIBRARY[backend]} library "
            f"(Debian: apt-get install {_INSTALL[backend]})"
        )
    if backend == "disable":
        return "mujoco was imported with MUJOCO_GL set to turn rendering off"
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    if asked in _LIBRARY:  # set after mujoco chose its backend: by qpmp, or by the user too late
        return (
            f"mujoco was imported before MUJOCO_GL={asked} was set and renders with {backend}, "
            "which needs a display: import qpmp before mujoco, or set MUJOCO_GL before Python starts"
        )
    if asked:
        return f"MUJOCO_GL={asked} needs a display, and there is none (egl or osmesa render offscreen)"
    return (
        "no display, and neither EGL nor OSMesa is installed "
        f"(Debian: apt-get install {_INSTALL['egl']}, or {_INSTALL['osmesa']})"
    )


def can_render() -> bool:
    """Whether MuJoCo can open an OpenGL context here (a display, or EGL / OSMesa offscreen)."""
    return render_problem() is None

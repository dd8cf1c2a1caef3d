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


_INSTALL = {"egl": "libegl1 and libgl1-mesa-dri", "osmesa": "libosmesa6"}
_LIBRARY = {"egl": "EGL", "osmesa": "OSMesa"}


def render_problem() -> str | None:
    """Why MuJoCo cannot open an OpenGL context here, naming the backend in force and what to
    install; None when it can (a display, or the EGL / OSMesa library of ``MUJOCO_GL``)."""
    backend = os.environ.get("MUJOCO_GL")
    if backend in _LIBRARY:
        if ctypes.util.find_library(_LIBRARY[backend]) is not None:
            return None
        return (
            f"MUJOCO_GL={backend}, but there is no {_LIBRARY[backend]} library "
            f"(Debian: apt-get install {_INSTALL[backend]})"
        )
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    if backend:
        return f"MUJOCO_GL={backend} needs a display, and there is none (egl or osmesa render offscreen)"
    return (
        "no display, and neither EGL nor OSMesa is installed "
        f"(Debian: apt-get install {_INSTALL['egl']}, or {_INSTALL['osmesa']})"
    )


def can_render() -> bool:
    """Whether MuJoCo can open an OpenGL context here (a display, or EGL / OSMesa offscreen)."""
    return render_problem() is None

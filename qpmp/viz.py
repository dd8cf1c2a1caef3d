"""Figures: tool path (report Fig. 4.1/4.3), key moments (4.2/4.4), animation, joints, clearance,
and the micro-flaw close-up (4.5).

Matplotlib is used through its object API (``Figure`` + Agg canvas), so nothing here needs a
display or touches pyplot's global state. MuJoCo renders offscreen (``qpmp._gl`` picks EGL or
OSMesa when there is no display).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from numpy.typing import NDArray
from PIL import Image

from qpmp._gl import render_problem
from qpmp._options import is_count, is_number
from qpmp._paths import as_path
from qpmp._typing import Array
from qpmp.errors import OptionError, RenderError
from qpmp.evaluate import DIST_MAX, carried_rows, measure
from qpmp.execute import Execution, execution_spec
from qpmp.scene import PRODUCT_GEOM, Box, scene_spec
from qpmp.task import Task
from qpmp.trajectory import Trajectory, check_pair

_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")  # tool x, y (approach), z
_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def box_faces(box: Box) -> list[Array]:
    """The six faces of a box as 4×3 corner arrays."""
    corners = np.array(
        [
            [x, y, z]
            for x in (box.lower[0], box.upper[0])
            for y in (box.lower[1], box.upper[1])
            for z in (box.lower[2], box.upper[2])
        ]
    )
    return [corners[list(face)] for face in _FACES]


def _draw_boxes(ax: object, boxes: Sequence[Box]) -> None:
    for box in boxes:
        ax.add_collection3d(  # type: ignore[attr-defined]
            Poly3DCollection(
                box_faces(box), facecolor="burlywood", edgecolor="saddlebrown", alpha=0.35, lw=0.6
            )
        )


def plot_tool_path(
    traj: Trajectory, task: Task, path: str | Path, frame_every: int = 40, frame_size: float = 0.08
) -> Path:
    """Save the tool path, tool frames every ``frame_every`` rows, waypoints and obstacles as a PNG."""
    check_pair(traj, task)
    if not is_count(frame_every, 1):
        raise OptionError("frame_every", frame_every, "expected a whole number of rows, at least 1")
    if not is_number(frame_size) or not 0.0 < frame_size < np.inf:
        raise OptionError("frame_size", frame_size, "expected a positive length (m)")
    fig = Figure(figsize=(7.5, 6.5), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    positions = traj.poses[:, :3, 3]
    n_segments = len(task.waypoints)
    colours = [f"C{k}" for k in range(n_segments)]
    for k in range(n_segments):
        rows = np.flatnonzero(traj.segment == k)
        if rows.size == 0:
            continue
        rows = np.append(rows, min(rows[-1] + 1, len(positions) - 1))
        ax.plot(
            *positions[rows].T, color=colours[k], lw=2.0, label=f"segment {k + 1} → {task.waypoint_names[k]}"
        )
    for i in [*range(0, len(positions), max(1, frame_every)), len(positions) - 1]:
        R = traj.poses[i, :3, :3]
        for axis in range(3):
            ax.quiver(*positions[i], *(frame_size * R[:, axis]), color=_AXIS_COLOURS[axis], lw=0.8)
    way = np.array([W[:3, 3] for W in task.waypoints])
    ax.scatter(*way.T, color="black", s=30, depthshade=False)
    for name, p in zip(task.waypoint_names, way, strict=True):
        ax.text(p[0], p[1], p[2] + 0.04, name, fontsize=8)
    ax.scatter(*positions[0], color="grey", marker="s", s=30, depthshade=False)
    ax.text(positions[0, 0], positions[0, 1], positions[0, 2] + 0.04, "start", fontsize=8, color="grey")
    _draw_boxes(ax, task.obstacles)

    pts = np.vstack([positions, way] + [np.array([b.lower, b.upper]) for b in task.obstacles])
    lo, hi = pts.min(axis=0) - 0.05, pts.max(axis=0) + 0.05
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(
        f"{task.name} — {traj.method}: {traj.steps} steps, {traj.status.name}\n"
        "tool frames: x red, y (approach) green, z blue",
        fontsize=10,
    )
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


# ------------------------------------------------------------------- MuJoCo renders


SHADOW_MAP = 1024  # texels a side of the renders' shadow map


class SceneRenderer:
    """Offscreen MuJoCo renders of a task's robot, obstacles and carried product.

    Use as a context manager (the GL context is released on exit; MuJoCo complains at interpreter
    shutdown otherwise). The camera looks at the middle of the waypoints and obstacles.
    """

    def __init__(
        self, task: Task, width: int = 320, height: int = 240, spec: mujoco.MjSpec | None = None
    ) -> None:
        """``spec``: another scene of the task to show (the physics execution's), whose ``qpos``
        :meth:`frame` then sets in full; by default the planning scene with the held product.
        :class:`qpmp.RenderError` where MuJoCo cannot render here (:func:`qpmp._gl.render_problem`)."""
        for name, pixels in (("width", width), ("height", height)):
            if not is_count(pixels, 1):
                raise OptionError(name, pixels, "expected a whole number of pixels, at least 1")
        problem = render_problem()
        if problem is not None:
            raise RenderError(f"MuJoCo cannot render here: {problem}")
        own = spec is None
        if spec is None:
            spec, _ = scene_spec(task.robot, task.obstacles, task.product)
        spec.worldbody.add_geom(
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[3.0, 3.0, 0.05],
            rgba=[0.85, 0.85, 0.85, 1],
            group=0,
            contype=0,
            conaffinity=0,
        )
        spec.worldbody.add_light(pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0], diffuse=[0.8, 0.8, 0.8])
        spec.visual.global_.offwidth = max(width, 640)
        spec.visual.global_.offheight = max(height, 480)
        # MuJoCo's 4096² shadow map is most of a frame's cost in software OpenGL (64 ms of a
        # 320×240 frame here); at SHADOW_MAP the frames look the same (0.05 % of pixels differ by
        # more than 10 of 255) and take 24 ms
        spec.visual.quality.shadowsize = SHADOW_MAP
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.task = task
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 1
        points = np.vstack(
            [[W[:3, 3] for W in task.waypoints]] + [[b.lower, b.upper] for b in task.obstacles]
        )
        lo, hi = points.min(axis=0), points.max(axis=0)
        self.camera = mujoco.MjvCamera()
        self.camera.lookat[:] = (lo + hi) / 2
        self.camera.distance = max(1.5, 1.6 * float(np.linalg.norm(hi - lo)))
        self.camera.azimuth = -135.0  # from +x, +y: in front of Baxter, beside the elbow
        self.camera.elevation = -25.0
        self._product = self.model.geom(PRODUCT_GEOM).id if own and task.product is not None else -1

    def frame(self, q: Array, carrying: bool = False) -> NDArray[np.uint8]:
        """RGB image (height, width, 3) of the robot at ``q`` (or of the whole scene at its qpos)."""
        self.data.qpos[: len(q)] = q
        mujoco.mj_forward(self.model, self.data)
        if self._product >= 0:
            self.model.geom_rgba[self._product, 3] = 1.0 if carrying else 0.0
        self.renderer.update_scene(self.data, camera=self.camera, scene_option=self.option)
        return np.asarray(self.renderer.render(), dtype=np.uint8)

    def close(self) -> None:
        """Release the GL context."""
        self.renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def key_moments(traj: Trajectory, task: Task, path: str | Path, width: int = 320, height: int = 240) -> Path:
    """The robot at the start and at every waypoint reached (report Fig. 4.2 / 4.4), one PNG."""
    check_pair(traj, task)
    rows = [0, *traj.segment_ends()]
    labels = ["start", *task.waypoint_names[: len(rows) - 1]]
    carrying = carried_rows(traj, task)
    with SceneRenderer(task, width, height) as scene:
        images = [scene.frame(traj.q[r], bool(carrying[r])) for r in rows]
    fig = Figure(figsize=(2.6 * len(images), 2.4), dpi=110)
    FigureCanvasAgg(fig)
    for k, (image, label, row) in enumerate(zip(images, labels, rows, strict=True)):
        ax = fig.add_subplot(1, len(images), k + 1)
        ax.imshow(image)
        ax.set_axis_off()
        ax.set_title(f"{label} (t = {traj.t[row]:.2f} s)", fontsize=9)
    fig.suptitle(f"{task.name} — {traj.method}: key moments", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def animation(
    traj: Trajectory, task: Task, path: str | Path, frames: int = 40, width: int = 320, height: int = 240
) -> Path:
    """An animated GIF of the run with ``frames`` frames, timed to the trajectory."""
    check_pair(traj, task)
    rows = _frame_rows(len(traj.q), frames)
    carrying = carried_rows(traj, task)
    with SceneRenderer(task, width, height) as scene:
        images = [Image.fromarray(scene.frame(traj.q[r], bool(carrying[r]))) for r in rows]
    return _save_gif(images, float(traj.t[-1]), path)


def _frame_rows(count: int, frames: int) -> NDArray[np.intp]:
    """``frames`` rows spread evenly over ``count`` (fewer where rows repeat); an :class:`OptionError`
    for fewer than 2 frames."""
    if not is_count(frames, 2):
        raise OptionError("frames", frames, "an animation needs an integer of at least 2 frames")
    return np.unique(np.linspace(0, count - 1, frames).round().astype(np.intp))


def _save_gif(images: list[Image.Image], seconds: float, path: str | Path) -> Path:
    """``images`` as a looping GIF lasting ``seconds`` (at least 40 ms a frame)."""
    duration = max(40, int(1000 * seconds / max(1, len(images) - 1)))
    out = as_path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(out, save_all=True, append_images=images[1:], duration=duration, loop=0)
    return out


def execution_animation(
    run: Execution, task: Task, path: str | Path, frames: int = 40, width: int = 320, height: int = 240
) -> Path:
    """An animated GIF of a physics execution (:func:`qpmp.execute`): the arm, the product and the
    production lines as the simulation had them, until the product came to rest."""
    rows = _frame_rows(len(run.frames_t), frames)
    spec, _ = execution_spec(task)
    with SceneRenderer(task, width, height, spec) as scene:
        images = [Image.fromarray(scene.frame(run.frames_qpos[r])) for r in rows]
    return _save_gif(images, float(run.frames_t[-1]), path)


# ------------------------------------------------------------------------ time plots


def _mark_escapes(ax: Any, traj: Trajectory, label: bool = False) -> None:
    """Shade the time spans an escape planned (:attr:`Trajectory.escapes`)."""
    for k, (first, last) in enumerate(traj.escapes):
        ax.axvspan(
            traj.t[max(first - 1, 0)],
            traj.t[last],
            color="gold",
            alpha=0.25,
            lw=0,
            label="escape (OMPL)" if label and k == 0 else None,
        )


def plot_joints(traj: Trajectory, task: Task, path: str | Path) -> Path:
    """Joint angles and speeds against time, with the position and velocity limits."""
    check_pair(traj, task)
    robot = task.robot
    n = robot.n
    speed = np.abs(np.diff(traj.q, axis=0)) / np.diff(traj.t)[:, None] if traj.steps else np.zeros((0, n))
    fig = Figure(figsize=(10, 1.6 * n + 0.8), dpi=100)
    FigureCanvasAgg(fig)
    for j, name in enumerate(robot.joint_names):
        ax = fig.add_subplot(n, 2, 2 * j + 1)
        ax.plot(traj.t, traj.q[:, j], color="C0", lw=1.2)
        for bound in (robot.lower[j], robot.upper[j]):
            ax.axhline(bound, color="crimson", ls="--", lw=0.9)
        ax.set_ylabel(f"{name}\n(rad)", fontsize=8)
        ax2 = fig.add_subplot(n, 2, 2 * j + 2)
        ax2.plot(traj.t[1:], speed[:, j], color="C1", lw=1.0)
        ax2.axhline(robot.velocity_limit[j], color="crimson", ls="--", lw=0.9)
        ax2.set_ylabel("|speed|\n(rad/s)", fontsize=8)
        _mark_escapes(ax, traj)
        _mark_escapes(ax2, traj)
        if j == 0:
            ax.set_title("joint angle, limits dashed", fontsize=9)
            timing = "retimed" if traj.retimed else f"at dt = {traj.dt:g} s"
            ax2.set_title(f"joint speed ({timing}), limit dashed", fontsize=9)
        if j == n - 1:
            ax.set_xlabel("t (s)")
            ax2.set_xlabel("t (s)")
    fig.suptitle(f"{task.name} — {traj.method}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_clearance(traj: Trajectory, task: Task, path: str | Path, d_safe: float | None = None) -> Path:
    """Whole-arm clearance against time, per link (MuJoCo's distances), with the safety distance."""
    if d_safe is not None and not (is_number(d_safe) and 0.0 <= d_safe < np.inf):
        raise OptionError("d_safe", d_safe, "expected a distance in m, or None")
    m = measure(traj, task)
    per_geom = m.clearance
    fig = Figure(figsize=(9, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for a, name in enumerate(m.geom_names if per_geom.shape[1] else []):  # (no columns: no obstacles)
        series = np.where(per_geom[:, a] < DIST_MAX, per_geom[:, a], np.nan)
        if np.all(np.isnan(series)) or np.nanmin(series) > 0.5:
            continue
        ax.plot(traj.t, series, lw=1.1, label=name)
    own = np.minimum(m.self_clearance, m.body_clearance) if m.own_pairs else None
    if own is not None and np.nanmin(own) < 0.5:
        ax.plot(traj.t, own, lw=1.1, color="black", ls=":", label="own body / self (nearest pair)")
    _mark_escapes(ax, traj, label=True)
    ax.axhline(0.0, color="black", lw=0.8)
    if d_safe is not None:
        ax.axhline(d_safe, color="crimson", ls="--", lw=1.0, label=f"d_s = {d_safe:g} m")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("signed distance to the nearest obstacle (m)")
    ax.set_ylim(min(-0.05, float(np.nanmin(per_geom)) - 0.02) if per_geom.size else -0.05, 0.5)
    ax.set_title(f"{task.name} — {traj.method}: whole-arm clearance (links within 0.5 m)", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=2, loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_switch_steps(trajectories: dict[str, Trajectory], path: str | Path, window: int = 15) -> Path:
    """The micro-flaw close-up (report Fig. 4.5): joint-step size around every waypoint switch."""
    if (
        not isinstance(trajectories, Mapping)
        or not trajectories
        or not all(isinstance(t, Trajectory) for t in trajectories.values())
    ):
        raise OptionError("trajectories", trajectories, "expected a mapping of labels to trajectories")
    if not is_count(window, 1):
        raise OptionError("window", window, "expected a whole number of steps, at least 1")
    first = next(iter(trajectories.values()))
    switches = len(first.segment_ends()) - 1
    fig = Figure(figsize=(4.2 * max(1, switches), 3.4), dpi=100)
    FigureCanvasAgg(fig)
    for k in range(max(1, switches)):
        ax = fig.add_subplot(1, max(1, switches), k + 1)
        for label, traj in trajectories.items():
            ends = traj.segment_ends()
            if k >= len(ends) - 1:
                continue
            norms = np.linalg.norm(np.diff(traj.q, axis=0), axis=1)
            row = ends[k]
            lo, hi = max(0, row - window), min(len(norms), row + window)
            ax.plot(np.arange(lo, hi) - row, norms[lo:hi], marker="o", ms=3, lw=1.0, label=label)
        ax.axvline(-0.5, color="grey", ls=":", lw=1.0)
        ax.set_yscale("log")
        ax.set_xlabel("step relative to the switch")
        ax.set_title(f"switch {k + 1}", fontsize=9)
        if k == 0:
            ax.set_ylabel("|Δθ| per step (rad)")
            if ax.get_legend_handles_labels()[0]:  # (a task of one waypoint has no switch)
                ax.legend(fontsize=8)
    fig.suptitle(f"{first.task}: joint step around waypoint switches (micro-flaw)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Figure, path: str | Path) -> Path:
    out = as_path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out

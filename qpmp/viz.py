"""Figures: the 3D tool path with frames and the workbench (report Fig. 4.1 / 4.3).

Matplotlib is used through its object API (``Figure`` + Agg canvas), so nothing here needs a
display or touches pyplot's global state.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from numpy.typing import NDArray

from qpmp.scene import Box
from qpmp.task import Task
from qpmp.trajectory import Trajectory

Array = NDArray[np.float64]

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
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out

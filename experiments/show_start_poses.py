"""Print both robots' tool poses at the report's start configurations, and their clearance.

python experiments/show_start_poses.py
"""

from __future__ import annotations

import numpy as np

import qpmp
from qpmp import dualquat as dq


def describe(task: qpmp.Task) -> str:
    robot = task.robot
    T = robot.fk(task.start)
    g = dq.gamma(dq.dq_from_matrix(T))
    clearance = qpmp.CollisionChecker(robot, task.obstacles).distances(task.start).min_distance()
    sv = np.linalg.svd(robot.spatial_jacobian(task.start), compute_uv=False)
    start_deg = np.degrees(task.start).round(3).tolist()
    lines = [
        f"{task.name}: {robot.name}, {robot.n} joints, start = {start_deg} deg",
        "  tool pose fk(start) =",
        *(f"    [{' '.join(f'{v:+.6f}' for v in row)}]" for row in T),
        f"  gamma = [p, Q] = {np.array2string(g, precision=6, suppress_small=True)}",
        f"  J_s singular values: max {sv[0]:.4f}, min {sv[-1]:.4f}",
        f"  whole-arm clearance to the workbench: {clearance * 1000:.1f} mm",
        "  waypoints: "
        + ", ".join(
            f"{name} {np.round(W[:3, 3], 3).tolist()}"
            for name, W in zip(task.waypoint_names, task.waypoints, strict=True)
        ),
    ]
    return "\n".join(lines)


def main() -> None:
    for name in ("report_elbow", "report_baxter"):
        print(describe(qpmp.Task.load(name)))
        print()


if __name__ == "__main__":
    main()

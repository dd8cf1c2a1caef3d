"""Robots other than the shipped two: random serial arms, random tasks, both methods.

python experiments/random_arms.py [--n 100] [--seed 5000] [--product] [--out FILE.json] [--work DIR]

Each arm has 6 or 7 hinge joints (the first about z, the others about a random principal axis),
random link lengths and joint ranges, a box pedestal and one collision geom per link, a sphere,
a capsule or a box; its allowed-collision list is computed (`qpmp.allowed_collisions`). Each
gets one random task (`qpmp.random_tasks.random_task`: 1-3 boxes near the path, 1-2 waypoints)
planned with the B-matrix rule and the QP (its defaults, the escape on) and evaluated; every valid
QP plan is also retimed (`qpmp.retime`, within the arm's velocity and acceleration limits). With
``--product`` every task has two waypoints and carries a 5 cm cube from the first to the second.
It prints the statuses, how many plans are valid and retimed, and every QP plan that did not
succeed or retime, with the shapes of the pair it names: a check that nothing in the planners is
tuned to the shipped models.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import qpmp
from qpmp.allowed_collisions import with_contact_section
from qpmp.random_tasks import random_task

AXES = ("1 0 0", "0 1 0", "0 0 1", "-1 0 0", "0 -1 0")
SHAPES = ("sphere", "capsule", "box")


def random_arm_mjcf(rng: np.random.Generator, name: str) -> str:
    """An MJCF arm (without its allowed-collision list): 6-7 hinge joints, one geom per link."""
    n = int(rng.integers(6, 8))
    speeds = " ".join(f"{v:.2f}" for v in rng.uniform(1.0, 3.0, n))
    head = [
        f'<mujoco model="{name}">',
        '  <compiler angle="radian"/>',
        f'  <custom><numeric name="velocity_limit" data="{speeds}"/>'
        f'<numeric name="acceleration_limit" data="{" ".join(["5"] * n)}"/>'
        f'<numeric name="effort_limit" data="{" ".join(["300"] * n)}"/></custom>',
        '  <default><joint type="hinge" armature="0.01" damping="1"/><geom group="3"/></default>',
        "  <worldbody>",
        '    <geom name="pedestal" type="box" pos="0 0 0.1" size="0.12 0.12 0.1"/>',
    ]
    body, offset = [], 0.3
    for j in range(n):
        length, radius = float(rng.uniform(0.05, 0.4)), float(rng.uniform(0.02, 0.06))
        axis = AXES[int(rng.integers(len(AXES)))] if j else "0 0 1"
        low, high = -float(rng.uniform(1.5, 3.0)), float(rng.uniform(1.5, 3.0))
        shape = SHAPES[int(rng.integers(len(SHAPES)))] if length >= 0.08 else "sphere"
        r, half = f"{radius:.3f}", length / 2
        if shape == "sphere":
            geom = f'type="sphere" pos="0 0 {half:.3f}" size="{r}"'
        elif shape == "capsule":
            geom = f'type="capsule" fromto="0 0 {min(0.06, length / 3):.3f} 0 0 {length:.3f}" size="{r}"'
        else:
            geom = f'type="box" pos="0 0 {half:.3f}" size="{r} {r} {half - 0.01:.3f}"'
        body += [
            f'<body name="link{j}" pos="0 0 {offset:.3f}">',
            f'<joint name="j{j}" axis="{axis}" range="{low:.3f} {high:.3f}"/>',
            f'<geom name="link{j}_{shape}" {geom}/>',
        ]
        offset = length
    body.append(f'<site name="tool" pos="0 0 {offset + 0.05:.3f}"/>')
    return "\n".join([*head, *body, "</body>" * n, "  </worldbody>", "</mujoco>"])


PRODUCT = qpmp.Product(0, 1, (0.05, 0.05, 0.05))  # (--product) picked at waypoint 0, placed at 1


def random_arm(seed: int, name: str, work: Path) -> tuple[qpmp.Robot, np.random.Generator]:
    """Arm ``name`` drawn from ``seed``, its MJCF (with its allowed-collision list) written to
    ``work``, and the generator, which draws the arm's task next (:func:`arm_task`)."""
    rng = np.random.default_rng(seed)
    path = work / f"{name}.xml"
    path.write_text(with_contact_section(random_arm_mjcf(rng, name)))
    return qpmp.Robot.load(path), rng


def arm_task(robot: qpmp.Robot, rng: np.random.Generator, product: bool = False) -> qpmp.Task:
    """The arm's random task: 1-3 boxes, 1-2 waypoints, or two carrying :data:`PRODUCT` (a
    :class:`qpmp.QpmpError` when no clear task is found near the arm)."""
    task = random_task(robot, rng, (1, 3), (2, 2) if product else (1, 2), name=f"{robot.name}_task")
    if product:
        task = qpmp.Task(robot, task.start, task.waypoints, task.obstacles, task.name, product=PRODUCT)
    return task


def run(n: int, seed: int, work: Path, product: bool = False) -> dict[str, Any]:
    """Plan and evaluate one random task on each of ``n`` random arms; the tallies and failures."""
    statuses: collections.Counter[str] = collections.Counter()
    failures: list[dict[str, Any]] = []
    retime_failures: list[dict[str, Any]] = []
    arms = 0
    for k in range(n):
        robot, rng = random_arm(seed + k, f"arm{k}", work)
        try:
            task = arm_task(robot, rng, product)
        except qpmp.QpmpError:  # no clear task near this arm within the tries
            statuses["no task"] += 1
            continue
        arms += 1
        for method in ("bmatrix", "qp"):
            try:
                traj = qpmp.plan(task, method=method)
            except qpmp.QpmpError as exc:  # refused before planning (a singular start for the B-matrix)
                statuses[f"{method}: {type(exc).__name__}"] += 1
                continue
            valid = qpmp.evaluate(traj, task).valid
            statuses[f"{method}: {traj.status.name}{', valid' if valid else ''}"] += 1
            if method == "qp" and valid:
                try:
                    qpmp.retime(traj, task)
                    statuses["qp: valid, retimed"] += 1
                except qpmp.RetimeError as exc:
                    retime_failures.append({"arm": k, "message": str(exc)})
            if method == "qp" and traj.status is not qpmp.Status.SUCCESS:
                shapes = sorted(set(re.findall(r"_(sphere|capsule|box)\b", traj.message)))
                failures.append(
                    {"arm": k, "status": traj.status.name, "message": traj.message, "shapes": shapes}
                )
    return {
        "arms": n,
        "with_task": arms,
        "seed": seed,
        "product": product,
        "statuses": dict(sorted(statuses.items())),
        "qp_failures": failures,
        "retime_failures": retime_failures,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100, help="random arms")
    parser.add_argument("--seed", type=int, default=5000, help="arm k is drawn from seed + k")
    parser.add_argument("--product", action="store_true", help="every task carries a product")
    parser.add_argument("--out", type=Path, default=None, help="also write the results as JSON here")
    parser.add_argument("--work", type=Path, default=None, help="the arms' MJCF files go here")
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="qpmp-arms-"))
    work.mkdir(parents=True, exist_ok=True)
    result = run(args.n, args.seed, work, args.product)
    carried = ", each carrying a product" if args.product else ""
    print(f"{result['arms']} random arms ({result['with_task']} with a task{carried}), models in {work}")
    for status, count in result["statuses"].items():
        print(f"  {status}: {count}")
    for failure in result["qp_failures"]:
        print(f"  QP on arm {failure['arm']}: {failure['status']}: {failure['message']}")
    for failure in result["retime_failures"]:
        print(f"  QP plan of arm {failure['arm']} not retimed: {failure['message']}")
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The ``qpmp`` command: compare the two methods, plan one task, render or view a trajectory.

Exit codes: 0 success, 1 a plan did not succeed, 2 bad input (the typed error's message, no
traceback).
"""

from __future__ import annotations

import argparse
import ast
import datetime
import json
import os
import platform
import statistics
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

import qpmp
from qpmp import bench, stress, summary, viz
from qpmp._gl import can_render
from qpmp.errors import OptionError, QpmpError
from qpmp.evaluate import Report, evaluate
from qpmp.planners.qp import QpOptions
from qpmp.planning import METHODS, plan
from qpmp.task import Task
from qpmp.trajectory import Trajectory

COMPARE_TASKS = ("report_elbow", "report_baxter", "report_elbow_direct", "report_baxter_direct")

EPILOG = {
    "compare": """
examples:
  qpmp compare                          # both report tasks and their via-free variants, both methods
  qpmp compare --out docs               # regenerate docs/results.md, results.json and docs/figures/
  qpmp compare --tasks report_elbow --methods qp --no-render
""",
    "plan": """
examples:
  qpmp plan experiments/tasks/report_baxter.toml --method qp
  qpmp plan report_elbow --method bmatrix tau=0.02 dt=0.005 --out runs/elbow
  qpmp plan my_task.toml --method qp d_safe=0.05 solver=daqp --render
""",
    "render": """
examples:
  qpmp render runs/elbow/report_elbow_bmatrix.npz --out runs/elbow/figures
""",
    "view": """
examples:
  qpmp view runs/elbow/report_elbow_qp.npz     # needs a display
""",
    "bench": """
examples:
  qpmp bench                    # 200 states x 5 rounds on the Baxter report task
  qpmp bench --rounds 2 --states 50
""",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qpmp`` console script."""
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    # ``qpmp plan`` takes trailing option=value words wherever they stand among the flags
    if args.command == "plan":
        args.options += [word for word in extra if "=" in word and not word.startswith("-")]
        extra = [word for word in extra if word not in args.options]
    if extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        result: int = args.run(args)
        return result
    except QpmpError as exc:
        print(f"qpmp: error: {exc}", file=sys.stderr)
        return 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qpmp",
        description="Pick-and-place motion planning: the report's B-matrix method and a QP step "
        "with joint limits and FCL collision rows.",
    )
    parser.add_argument("--version", action="version", version=f"qpmp {qpmp.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def command(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name,
            help=help_text,
            description=help_text,
            epilog=textwrap.dedent(EPILOG[name]),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        return p

    p = command(
        "compare", "Run tasks with both methods; print one table; write figures, results.md, results.json."
    )
    p.add_argument(
        "--out", type=Path, default=Path("qpmp-results"), help="output folder (default: qpmp-results)"
    )
    p.add_argument("--tasks", nargs="+", default=list(COMPARE_TASKS), help="task names or TOML files")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--frames", type=int, default=40, help="frames per animation (default 40)")
    p.add_argument("--size", default="320x240", help="render size WIDTHxHEIGHT (default 320x240)")
    p.add_argument("--no-render", action="store_true", help="skip MuJoCo renders (key moments, GIFs)")
    p.add_argument("--repeat", type=int, default=1, help="plans per run; median planning time reported")
    p.set_defaults(run=_compare)

    p = command("plan", "Plan one task, evaluate it, save the trajectory (npz, CSV, JSON).")
    p.add_argument("task", help="a task file (TOML) or a shipped task name")
    p.add_argument("--method", default="qp", choices=list(METHODS))
    p.add_argument("--out", type=Path, default=Path("."), help="output folder (default: .)")
    p.add_argument("--render", action="store_true", help="also write the figures and the animation")
    p.add_argument(
        "options", nargs="*", metavar="option=value", help="planner options, e.g. tau=0.02 d_safe=0.05"
    )
    p.set_defaults(run=_plan)

    p = command("render", "Pictures and an animation of a saved trajectory.")
    p.add_argument("trajectory", type=Path, help="a .npz file written by qpmp plan")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: next to the file)")
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--size", default="320x240")
    p.set_defaults(run=_render)

    p = command("view", "Play a saved trajectory in the MuJoCo viewer (needs a display).")
    p.add_argument("trajectory", type=Path)
    p.set_defaults(run=_view)

    p = command(
        "bench", "Per-step cost of the step rules side by side, against mink.solve_ik and obstacle count."
    )
    bench.add_arguments(p)
    p.set_defaults(run=bench.run)
    return parser


# ---------------------------------------------------------------------- commands


def _compare(args: argparse.Namespace) -> int:
    width, height = _size(args.size)
    out: Path = args.out
    figures = out / "figures"
    tasks = [Task.load(name) for name in args.tasks]
    results: list[tuple[Task, Trajectory, Report]] = []
    times: dict[tuple[str, str], float] = {}
    runs = [(task, method) for task in tasks for method in args.methods]
    for task, method in tqdm(runs, desc="planning", unit="plan", disable=None):
        repeats = [plan(task, method=method) for _ in range(max(1, args.repeat))]
        times[(task.name, method)] = statistics.median(t.compute_time for t in repeats)
        results.append((task, repeats[-1], evaluate(repeats[-1], task)))
    for task in tqdm(tasks, desc="figures", unit="task", disable=None):
        trajs = {traj.method: traj for t, traj, _ in results if t is task}
        for method, traj in trajs.items():
            _figures(
                traj, task, figures, f"{task.name}_{method}", not args.no_render, args.frames, width, height
            )
        if len(trajs) > 1:
            viz.plot_switch_steps(trajs, figures / f"{task.name}_switch_steps.png")
    rows = [summary.row(report) for _, _, report in results]
    print(summary.table(summary.COLUMNS, rows))
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(_results_json(results), indent=1))
    (out / "results.md").write_text(
        _results_markdown(
            results, rows, figures.relative_to(out), not args.no_render, times, args.repeat, out
        )
    )
    print(f"\nwrote {out / 'results.md'}, {out / 'results.json'} and {figures}/")
    return 0


def _plan(args: argparse.Namespace) -> int:
    task = Task.load(args.task)
    options = _options(args.options)
    with tqdm(desc=f"{task.name} ({args.method})", unit="step", disable=None) as bar:
        traj = plan(task, method=args.method, on_step=lambda _: bar.update(1), **options)
    report = evaluate(traj, task)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    stem = out / f"{task.name}_{args.method}"
    traj.save(stem.with_suffix(".npz"))
    traj.to_csv(stem.with_suffix(".csv"), list(task.robot.joint_names))
    traj.to_json(stem.with_suffix(".json"))
    (out / f"{task.name}_{args.method}_report.json").write_text(json.dumps(report.as_dict(), indent=1))
    print(summary.table(summary.COLUMNS, [summary.row(report)]))
    print(f"\n{traj.status.name}: {traj.message}")
    print(f"wrote {stem}.npz, .csv, .json and _report.json")
    if args.render:
        _figures(traj, task, out / "figures", stem.name, True, 40, 320, 240)
        print(f"wrote figures to {out / 'figures'}/")
    return 0 if traj.status is qpmp.Status.SUCCESS else 1


def _render(args: argparse.Namespace) -> int:
    traj = Trajectory.load(args.trajectory)
    task = _trajectory_task(traj)
    width, height = _size(args.size)
    out = args.out or args.trajectory.parent / "figures"
    paths = _figures(traj, task, out, args.trajectory.stem, True, args.frames, width, height)
    print("\n".join(f"wrote {p}" for p in paths))
    return 0


def _view(args: argparse.Namespace) -> int:
    traj = Trajectory.load(args.trajectory)
    task = _trajectory_task(traj)
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print(
            "qpmp view: no display (DISPLAY and WAYLAND_DISPLAY are unset), so the MuJoCo viewer cannot "
            f"open. Use `qpmp render {args.trajectory}` for pictures and an animation instead.",
            file=sys.stderr,
        )
        return 2
    import time

    import mujoco
    import mujoco.viewer

    model, _ = qpmp.scene_model(task.robot, task.obstacles, task.product)
    data = mujoco.MjData(model)
    with mujoco.viewer.launch_passive(model, data) as viewer:
        while viewer.is_running():
            for q in traj.q:
                data.qpos[:] = q
                mujoco.mj_forward(model, data)
                viewer.sync()
                time.sleep(traj.dt)
                if not viewer.is_running():
                    break
    return 0


# ----------------------------------------------------------------------- helpers


def _trajectory_task(traj: Trajectory) -> Task:
    if traj.task_data is not None:
        return Task.from_dict(traj.task_data)
    return Task.load(traj.task)


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise OptionError("--size", text, "expected WIDTHxHEIGHT, e.g. 320x240") from None
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise OptionError("--size", text, "width and height must be between 16 and 4096")
    return width, height


def _options(pairs: Sequence[str]) -> dict[str, Any]:
    """``key=value`` words as planner options (numbers, booleans and None parsed, else strings)."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise OptionError("option", pair, "expected key=value, e.g. tau=0.02")
        try:
            options[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            options[key] = value
    return options


def _figures(
    traj: Trajectory, task: Task, out: Path, stem: str, render: bool, frames: int, width: int, height: int
) -> list[Path]:
    d_safe = traj.options.get("d_safe", QpOptions().d_safe if traj.method == "qp" else None)
    paths = [
        viz.plot_tool_path(traj, task, out / f"{stem}_path.png"),
        viz.plot_joints(traj, task, out / f"{stem}_joints.png"),
        viz.plot_clearance(traj, task, out / f"{stem}_clearance.png", d_safe=d_safe),
    ]
    if render and not can_render():
        print(
            "qpmp: no OpenGL for MuJoCo here (no display, no EGL or OSMesa library): skipping the "
            "renders. Install libegl1 and libgl1-mesa-dri (or libosmesa6) to get them.",
            file=sys.stderr,
        )
    elif render:
        paths.append(viz.key_moments(traj, task, out / f"{stem}_key_moments.png", width, height))
        paths.append(viz.animation(traj, task, out / f"{stem}.gif", frames, width, height))
    return paths


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import fcl
    import mujoco
    import numpy
    import osqp

    return (
        f"{cpu}, {os.cpu_count()} cores; {platform.system()} {platform.release()}; Python "
        f"{platform.python_version()}, numpy {numpy.__version__}, mujoco {mujoco.__version__}, "
        f"python-fcl {getattr(fcl, '__version__', '?')}, osqp {osqp.__version__}, qpmp {qpmp.__version__}"
    )


def _extra_sections(out: Path) -> list[str]:
    """The stress run (``stress.json``) and the step benchmark (``bench.md``) found in ``out``."""
    parts = []
    stress_file = out / "stress.json"
    if stress_file.is_file():
        data = json.loads(stress_file.read_text())
        parts += [
            "## Stress run",
            "",
            f"`python experiments/stress.py --n {data['n']} --seed {data['seed']} --out {stress_file}`: "
            f"{data['n']} random tasks (1–3 reachable waypoints, 1–5 boxes near the path), options "
            f"`{data['options']}`. Penetration and clearance are MuJoCo's whole-arm measurements.",
            "",
            summary.markdown(stress.HEADER, stress.rows(data["results"])),
            "",
        ]
    bench_file = out / "bench.md"
    if bench_file.is_file():
        parts += ["## Per-step cost", "", bench_file.read_text().strip(), ""]
    return parts


def _results_json(results: list[tuple[Task, Trajectory, Report]]) -> dict[str, Any]:
    return {
        "generated": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": _machine(),
        "runs": [
            {"task": task.name, "method": traj.method, "message": traj.message, "report": report.as_dict()}
            for task, traj, report in results
        ],
    }


def _headline(results: list[tuple[Task, Trajectory, Report]]) -> str:
    lines = []
    for task, _, report in results:
        if task.name != "report_baxter":
            continue
        if report.method == "bmatrix":
            lines.append(
                f"- Report method on Baxter: {report.status}, but {report.joint_limit_violations} "
                f"joint-limit violations (worst {report.joint_limit_worst:.2f} rad on "
                f"{report.joint_limit_worst_joint}) and whole-arm clearance "
                f"{report.clearance * 1000:+.0f} mm."
            )
        else:
            lines.append(
                f"- QP method on Baxter: {report.status} in {report.steps} steps, no limit violation, "
                f"clearance {report.clearance * 1000:+.0f} mm (safety distance 20 mm), peak speed "
                f"{report.speed_ratio:.2f}× the limits."
            )
    return "\n".join(lines)


REPORTED = {"report_elbow": (0.54346, 920), "report_baxter": (0.63648, 865)}  # Tables 4.1, 4.2


def _timing_markdown(
    times: dict[tuple[str, str], float], steps: dict[tuple[str, str], int], repeat: int
) -> str:
    header = ["task", "method", f"median planning time (s, {repeat} runs)", "steps", "report (MATLAB)"]
    rows = []
    for (task, method), t in times.items():
        reported = REPORTED.get(task)
        ref = f"{reported[0]:.3f} s, {reported[1]} steps" if reported else "—"
        rows.append([task, method, f"{t:.3f}", str(steps[(task, method)]), ref])
    return summary.markdown(header, rows)


def _results_markdown(
    results: list[tuple[Task, Trajectory, Report]],
    rows: list[list[str]],
    figures: Path,
    rendered: bool,
    times: dict[tuple[str, str], float],
    repeat: int,
    out: Path,
) -> str:
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    parts = [
        "# Results",
        "",
        f"Generated by `qpmp compare` on {now}. Machine: {_machine()}.",
        "",
        "Both methods run algorithm M with the same ScLERP targets and schedule (τ = 0.01, β = 1; "
        "τ = 0.05, β = 0.9 within 0.1 m); they differ only in the step rule. Clearance is MuJoCo's "
        "own signed distance (whole arm and carried product, every row); limits and speeds are "
        "checked against the models' ranges and velocity limits at dt = 0.01 s. Compute time is "
        "one plan on this machine; docs/reproduction.md has the medians beside the report's.",
        "",
        _headline(results),
        "",
        summary.markdown(summary.COLUMNS, rows),
        "",
        "## Whole-task planning time",
        "",
        "Planning only (the QP's includes its IK posture targets), not model loading; the report's "
        "Tables 4.1 / 4.2 were measured in MATLAB on another machine.",
        "",
        _timing_markdown(times, {(t.name, traj.method): traj.steps for t, traj, _ in results}, repeat),
        "",
        *_extra_sections(out),
    ]
    tasks: list[Task] = []
    for task, _, _ in results:
        if not any(task is t for t in tasks):
            tasks.append(task)
    for task in tasks:
        parts += [f"## {task.name}", ""]
        for _, traj, _ in (r for r in results if r[0] is task):
            stem = f"{figures}/{task.name}_{traj.method}"
            parts += [f"### {traj.method}: {traj.status.name} — {traj.message}", ""]
            parts += [f"![path]({stem}_path.png)"]
            if rendered:
                parts += [f"![key moments]({stem}_key_moments.png)", f"![animation]({stem}.gif)"]
            parts += [f"![joints]({stem}_joints.png)", f"![clearance]({stem}_clearance.png)", ""]
        switch = figures / f"{task.name}_switch_steps.png"
        parts += [f"![switch steps]({switch})", ""]
    return "\n".join(parts)


if __name__ == "__main__":
    sys.exit(main())

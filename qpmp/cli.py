"""The ``qpmp`` command: compare the two methods, plan one task, render, view or execute a trajectory.

Exit codes: 0 success, 1 a plan did not succeed (``execute``: the product was not placed), 2 bad
input (the typed error's message, no traceback).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import qpmp
from qpmp import bench, bench_plans, results, summary
from qpmp._options import at_least, option_help
from qpmp.errors import OptionError, QpmpError, TaskFileError
from qpmp.evaluate import evaluate
from qpmp.methods import METHODS
from qpmp.planners.loop import LoopOptions, Schedule
from qpmp.planning import plan
from qpmp.scene_families import FAMILIES
from qpmp.sweeps import PRESETS, SweepSpec, as_spec, sweep
from qpmp.sweeps.store import SPEC_FILE, TABLE_FILE
from qpmp.task import Task
from qpmp.trajectory import Trajectory

EPILOG = {
    "compare": """
examples:
  qpmp compare                          # both report tasks and their via-free variants, both methods
  qpmp compare --out docs --readme README.md   # regenerate docs/ and the README's headline table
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
    "execute": """
examples:
  qpmp plan report_elbow --method qp --out runs
  qpmp execute runs/report_elbow_qp.npz          # retimes a plan first; exit 0 when placed, 1 when not
""",
    "sweep": """
examples:
  qpmp sweep --preset stress --out runs/stress            # the stress run, on every core
  qpmp sweep --preset stress --n 20 --workers 2 --out runs/small
  qpmp sweep --families open clutter --methods qp bmatrix --grid tau=0.05,0.1 --n 50 --out runs/tau
  qpmp sweep --spec my_sweep.toml --ray auto --out runs/big   # on a Ray cluster (pip install 'qpmp[ray]')
  qpmp sweep --resume --out runs/big                      # continue a killed sweep
""",
    "bench": """
examples:
  qpmp bench                    # 200 states x 5 rounds on the Baxter report task
  qpmp bench --rounds 2 --states 50
  qpmp bench --plans --rounds 3       # whole plans: every shipped task, every method and mink.solve_ik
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
    except OSError as exc:  # a file or folder that cannot be read or written: the command cannot run
        where = f": {exc.filename!r}" if exc.filename is not None else ""
        print(f"qpmp: error: {exc.strerror or exc}{where}", file=sys.stderr)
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
        "--out", type=_folder, default=Path("qpmp-results"), help="output folder (default: qpmp-results)"
    )
    p.add_argument("--tasks", nargs="+", default=list(results.COMPARE_TASKS), help="task names or TOML files")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--frames", type=at_least(2), default=40, help="frames per animation (default 40)")
    p.add_argument("--size", default="320x240", help="render size WIDTHxHEIGHT (default 320x240)")
    p.add_argument("--no-render", action="store_true", help="skip MuJoCo renders (key moments, GIFs)")
    p.add_argument(
        "--repeat", type=at_least(1), default=1, help="plans per run; median planning time reported"
    )
    p.add_argument("--readme", type=Path, default=None, help="also rewrite this file's headline table")
    p.set_defaults(run=_compare)

    p = command("plan", "Plan one task, evaluate it, save the trajectory (npz, CSV, JSON).")
    p.epilog = (p.epilog or "") + options_help()
    p.add_argument("task", help="a task file (TOML) or a shipped task name")
    p.add_argument("--method", default="qp", choices=list(METHODS))
    p.add_argument("--out", type=_folder, default=Path("."), help="output folder (default: .)")
    p.add_argument("--render", action="store_true", help="also write the figures and the animation")
    p.add_argument(
        "options", nargs="*", metavar="option=value", help="planner options, e.g. tau=0.02 d_safe=0.05"
    )
    p.set_defaults(run=_plan)

    p = command("render", "Pictures and an animation of a saved trajectory.")
    p.add_argument("trajectory", type=Path, help="a .npz file written by qpmp plan")
    p.add_argument("--out", type=_folder, default=None, help="output folder (default: next to the file)")
    p.add_argument("--task", default=None, help="the task (default: the one saved in the file)")
    p.add_argument("--frames", type=at_least(2), default=40)
    p.add_argument("--size", default="320x240")
    p.set_defaults(run=_render)

    p = command(
        "execute", "Run a saved plan in MuJoCo physics (retimed first if it is not) and report the placement."
    )
    p.add_argument("trajectory", type=Path, help="a .npz file written by qpmp plan (or a retimed one)")
    p.add_argument("--task", default=None, help="the task (default: the one saved in the file)")
    p.add_argument(
        "--out", type=_folder, default=None, help="where to write the JSON (default: next to the file)"
    )
    p.set_defaults(run=_execute)

    p = command("view", "Play a saved trajectory in the MuJoCo viewer (needs a display).")
    p.add_argument("trajectory", type=Path)
    p.add_argument("--task", default=None, help="the task (default: the one saved in the file)")
    p.set_defaults(run=_view)

    p = command(
        "sweep",
        "Plan and evaluate many generated tasks (families x robots x methods x option values x seeds); "
        "write rows.parquet, a summary and plots.",
    )
    p.add_argument("--preset", default=None, help=f"a named sweep: {', '.join(sorted(PRESETS))}")
    p.add_argument("--spec", type=Path, default=None, help="a sweep spec file (TOML or JSON)")
    p.add_argument("--robots", nargs="+", default=None, help="robots (default: both shipped ones)")
    p.add_argument("--families", nargs="+", default=None, help=f"scene families: {', '.join(FAMILIES)}")
    p.add_argument("--methods", nargs="+", default=None, help="methods (each at its default options)")
    p.add_argument(
        "--grid",
        nargs="+",
        action="extend",
        default=[],
        metavar="option=v1,v2",
        help="swept planner options (Cartesian product; --grid may be given again)",
    )
    p.add_argument("--seeds", nargs="+", type=int, default=None, help="sweep seeds (default 0)")
    p.add_argument("--n", type=int, default=None, help="tasks per robot x family x seed")
    p.add_argument("--infeasible-share", type=float, default=None, help="share labelled infeasible")
    p.add_argument("--time-limit", type=float, default=None, help="seconds per plan (default 120)")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: every core)")
    p.add_argument("--ray", default=None, metavar="auto|local|ADDRESS", help="run on Ray instead")
    p.add_argument(
        "--resume", action="store_true", help="continue the sweep in --out, skipping finished tasks"
    )
    p.add_argument(
        "--out", type=_folder, default=Path("qpmp-sweep"), help="output folder (default: qpmp-sweep)"
    )
    p.add_argument("--no-plots", action="store_true", help="skip the plots")
    p.add_argument("options", nargs="*", metavar="option=value", help="fixed planner options for every plan")
    p.set_defaults(run=_sweep)

    p = command(
        "bench", "Per-step cost of the step rules side by side, against mink.solve_ik and obstacle count."
    )
    bench.add_arguments(p)
    p.set_defaults(run=_bench)
    return parser


# ---------------------------------------------------------------------- commands


def _compare(args: argparse.Namespace) -> int:
    tasks = [Task.load(name) for name in args.tasks]
    out: Path = args.out
    runs = results.compare(
        tasks, args.methods, out, not args.no_render, args.frames, _size(args.size), args.repeat
    )
    print(summary.table(summary.COLUMNS, [summary.row(r.report) for r in runs]))
    if args.readme is not None:
        results.update_readme(args.readme, json.loads((out / "results.json").read_text()))
        print(f"updated the headline table in {args.readme}")
    print(f"\nwrote {out / 'results.md'}, {out / 'results.json'} and {out / 'figures'}/")
    return 0


def _plan(args: argparse.Namespace) -> int:
    task = Task.load(args.task)
    options = _options(args.options)
    METHODS[args.method].parse(options)  # bad options refused before the output folder is made
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)  # (a folder that cannot be made fails before the plan)
    with tqdm(desc=f"{task.name} ({args.method})", unit="step", disable=None) as bar:
        traj = plan(task, method=args.method, on_step=lambda _: bar.update(1), **options)
    report = evaluate(traj, task)
    stem = out / f"{task.name}_{args.method}"
    traj.save(stem.with_suffix(".npz"))
    traj.to_csv(stem.with_suffix(".csv"), list(task.robot.joint_names))
    traj.to_json(stem.with_suffix(".json"))
    (out / f"{task.name}_{args.method}_report.json").write_text(json.dumps(report.as_dict(), indent=1))
    print(summary.table(summary.COLUMNS, [summary.row(report)]))
    print(f"\n{traj.status.name}: {traj.message}")
    print(f"wrote {stem}.npz, .csv, .json and _report.json")
    if args.render:
        results.trajectory_figures(traj, task, out / "figures", stem.name, True, 40, 320, 240)
        print(f"wrote figures to {out / 'figures'}/")
    return 0 if traj.status is qpmp.Status.SUCCESS else 1


def _render(args: argparse.Namespace) -> int:
    traj = Trajectory.load(args.trajectory)
    task = _trajectory_task(traj, args.task)
    width, height = _size(args.size)
    out = args.out or args.trajectory.parent / "figures"
    paths = results.trajectory_figures(
        traj, task, out, args.trajectory.stem, True, args.frames, width, height
    )
    print("\n".join(f"wrote {p}" for p in paths))
    return 0


def _execute(args: argparse.Namespace) -> int:
    traj = Trajectory.load(args.trajectory)
    task = _trajectory_task(traj, args.task)
    if not traj.retimed:
        traj = qpmp.retime(traj, task)
        print(f"retimed the plan: {traj.duration:.2f} s")
    run = qpmp.execute(traj, task)
    out: Path = args.out or args.trajectory.parent
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{args.trajectory.stem}_execution.json"
    path.write_text(json.dumps(run.as_dict(), indent=1))
    print(run.message)
    print(f"wrote {path}")
    return 0 if run.placed else 1


def _view(args: argparse.Namespace) -> int:
    traj = Trajectory.load(args.trajectory)
    task = _trajectory_task(traj, args.task)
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
            for q, step in zip(traj.q, np.diff(traj.t, append=traj.t[-1]), strict=True):
                data.qpos[:] = q
                mujoco.mj_forward(model, data)
                viewer.sync()
                time.sleep(float(step))
                if not viewer.is_running():
                    break
    return 0


# ----------------------------------------------------------------------- helpers


def _trajectory_task(traj: Trajectory, given: str | None) -> Task:
    """The task of ``--task`` if given, else the one saved in the trajectory file."""
    if given is not None:
        return Task.load(given)
    if traj.task_data is not None:
        return Task.from_dict(traj.task_data)
    try:
        return Task.load(traj.task)  # (a file without its task: by the task's name)
    except TaskFileError:
        raise TaskFileError(
            "--task",
            traj.task,
            "the trajectory file holds no task (its robot was built in memory, with no MJCF file "
            "for a task file to name): pass the task file with --task",
        ) from None


def _folder(text: str) -> Path:
    """An argparse type: an output folder, which may not exist yet but may not be a file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file, not a folder")
    return path


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise OptionError("--size", text, "expected WIDTHxHEIGHT, e.g. 320x240") from None
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise OptionError("--size", text, "width and height must be between 16 and 4096")
    return width, height


def _bench(args: argparse.Namespace) -> int:
    if args.plans:
        return bench_plans.run_plans(args.rounds, args.out)
    return bench.run(args)


def _sweep(args: argparse.Namespace) -> int:
    spec = _sweep_spec(args)
    rows = sweep(
        spec, workers=args.workers, ray=args.ray, out=args.out, resume=args.resume, plots=not args.no_plots
    )
    print((args.out / "summary.md").read_text())
    print(f"{len(rows)} rows: {args.out / TABLE_FILE}")
    return 0


def _sweep_spec(args: argparse.Namespace) -> SweepSpec:
    """The spec from --preset, --spec, the part flags, or (resuming with none of them) the folder."""
    part_flags = {
        "robots": args.robots,
        "families": args.families,
        "seeds": args.seeds,
        "infeasible_share": args.infeasible_share,
        "time_limit": args.time_limit,
    }
    given = {k: v for k, v in part_flags.items() if v is not None}
    if args.methods is not None:
        given["variants"] = args.methods
    if args.grid:
        swept = [_swept(word) for word in args.grid]
        given["grid"] = dict(swept)
        if len(given["grid"]) < len(swept):
            twice = next(key for k, (key, _) in enumerate(swept) if key in dict(swept[:k]))
            raise OptionError("--grid", twice, "an option swept twice (give its values in one --grid)")
    if args.options:
        given["options"] = _options(args.options)
    sources = [name for name, used in (("--preset", args.preset), ("--spec", args.spec)) if used is not None]
    if len(sources) > 1 or (sources and given):
        clash = sources[1] if len(sources) > 1 else "--" + next(iter(given)).replace("_", "-")
        raise OptionError(clash, "", f"cannot be combined with {sources[0]}")
    if args.preset is not None:
        spec = as_spec(args.preset)
    elif args.spec is not None:
        spec = as_spec(_read_spec(args.spec))
    elif args.resume and not given:
        if not (args.out / SPEC_FILE).is_file():
            raise OptionError("--resume", str(args.out), f"holds no sweep to resume (no {SPEC_FILE})")
        spec = as_spec(json.loads((args.out / SPEC_FILE).read_text()))
    else:
        spec = as_spec(given)
    return spec.with_n(args.n) if args.n is not None else spec


def _swept(word: str) -> tuple[str, list[Any]]:
    """``option=v1,v2,...`` as (option, values)."""
    key, sep, values = word.partition("=")
    if not sep or not key or not values:
        raise OptionError("--grid", word, "expected option=v1,v2,..., e.g. tau=0.05,0.1")
    return key, [_options([f"{key}={v}"])[key] for v in values.split(",")]


def _read_spec(path: Path) -> SweepSpec:
    """The spec file of ``--spec`` (:meth:`SweepSpec.load`), its errors naming the flag."""
    try:
        return SweepSpec.load(path)
    except OptionError as exc:
        if exc.field != "spec":
            raise
        raise OptionError("--spec", exc.value, exc.problem) from None


def _options(pairs: Sequence[str]) -> dict[str, Any]:
    """``key=value`` words as planner options (numbers, ``nan`` and ``inf``, booleans, also
    ``true``/``false``, and None parsed, else strings)."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise OptionError("option", pair, "expected key=value, e.g. tau=0.02")
        if key in options:
            raise OptionError(key, value, f"given twice (first as {key}={options[key]!r})")
        options[key] = _option_value(value)
    return options


def _option_value(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    try:
        return float(text)  # nan, inf: for the option's check to name
    except ValueError:
        return text


def options_help() -> str:
    """Every option of ``qpmp plan``: the loop's, then each registered method's, with defaults."""

    def lines(entries: list[tuple[str, Any, str]]) -> list[str]:
        return [f"  {name}={default!r}".ljust(30) + f" {text}" for name, default, text in entries]

    loop = [e for e in option_help(LoopOptions) if e[0] != "schedule"] + option_help(Schedule)
    out = ["", "loop options (every method):", *lines(loop)]
    for method in METHODS.values():
        out += ["", f"{method.name} options ({method.summary}):", *lines(method.help())]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())

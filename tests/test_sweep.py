"""Sweeps: specs refused before work, rows independent of the back-end (serial, local processes,
a local Ray instance), faults as rows, a killed sweep resumed without loss or repeat, and the
summary, table and plots written."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

import qpmp
from qpmp import stress
from qpmp.methods import METHODS, Method
from qpmp.planners.bmatrix import BMatrixOptions
from qpmp.sweeps import Part, SweepSpec, Unit, Variant, run_unit, without_timing
from qpmp.sweeps.backends import Processes
from qpmp.sweeps.store import JOURNAL_FILE
from qpmp.task import tomllib

ROOT = Path(__file__).resolve().parents[1]
MINIMAL = ("task_id", "seed", "robot", "family", "method", "status", "valid", "clearance", "compute_time")


SMALL = Part(
    families=("open",), variants=(Variant("bmatrix", "bmatrix"), Variant("qp", "qp")), n=2, seeds=(3,)
)
QUICK = Part(families=("open",), variants=(Variant("bmatrix", "bmatrix"),), grid={"tau": (0.05, 0.1)}, n=4)


@pytest.fixture(scope="module")
def serial_rows() -> list[dict[str, Any]]:
    return qpmp.sweep(SMALL, workers=1, progress=False)


def test_rows_identical_serial_processes_and_ray(serial_rows: list[dict[str, Any]], tmp_path: Path) -> None:
    assert len(serial_rows) == 2 * 2 * 2  # robots x tasks x variants
    assert {r["status"] for r in serial_rows} <= {s.name for s in qpmp.Status}
    assert all(set(MINIMAL) <= set(r) for r in serial_rows)
    processes = qpmp.sweep(SMALL, workers=2, progress=False, out=tmp_path / "p")
    assert without_timing(processes) == without_timing(serial_rows)
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:  # one local instance for both sweeps (a sweep leaves running an instance it did not start)
        on_ray = qpmp.sweep(SMALL, ray="auto", progress=False)
        assert without_timing(on_ray) == without_timing(serial_rows)
        late = Part(robots=("baxter_left",), families=("window",), n=1, time_limit=0.05)
        assert [r["status"] for r in qpmp.sweep(late, ray="auto", progress=False)] == ["TIMEOUT"]
        assert ray.is_initialized()
    finally:
        ray.shutdown()


@pytest.mark.parametrize(
    ("address", "env", "words"),
    [
        ("127.0.0.1:1", None, "no Ray cluster answers there"),
        ("ray://127.0.0.1:1", None, "no Ray cluster answers there"),
        ("no-such-host.invalid:6379", None, "no Ray cluster answers there"),
        ("auto", "127.0.0.1:1", "no Ray cluster answers there"),  # RAY_ADDRESS is where auto looks first
        ("justahost", None, "host:port"),
    ],
)
def test_a_ray_address_where_nothing_answers_is_refused_at_once(
    address: str, env: str | None, words: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """ray.init retries such an address for minutes (still retrying after 3 min here): the sweep
    refuses it within a few seconds instead, naming the field."""
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()
    if env is None:
        monkeypatch.delenv("RAY_ADDRESS", raising=False)
    else:
        monkeypatch.setenv("RAY_ADDRESS", env)
    t0 = time.perf_counter()
    with pytest.raises(qpmp.OptionError, match=words) as info:
        qpmp.sweep(SMALL, ray=address, out=tmp_path / "o", progress=False)
    assert info.value.field == "ray" and time.perf_counter() - t0 < 30.0
    assert not ray.is_initialized()
    assert not (tmp_path / "o").exists()  # no sweep left in the folder to refuse the next attempt


def test_rows_do_not_depend_on_what_ran_before() -> None:
    unit = Unit(0, "elbow6", "open", 3, 1)
    alone = run_unit(SMALL, unit)
    run_unit(SMALL, Unit(0, "elbow6", "open", 3, 0))  # another task in the same process
    assert without_timing(run_unit(SMALL, unit)) == without_timing(alone)


def test_rows_match_a_direct_plan(serial_rows: list[dict[str, Any]]) -> None:
    from qpmp.sweeps.work import generate

    unit = Unit(0, "elbow6", "open", 3, 0)
    task = generate(SMALL, unit).task
    traj = qpmp.plan(task, method="qp")
    report = qpmp.evaluate(traj, task)
    row = next(r for r in serial_rows if r["task_id"] == unit.task_id and r["label"] == "qp")
    assert row["status"] == traj.status.name and row["steps"] == traj.steps
    assert row["clearance"] == report.clearance and row["valid"] == report.valid
    assert row["obstacles"] == len(task.obstacles) and row["waypoints"] == len(task.waypoints)


def test_outputs_written(tmp_path: Path) -> None:
    rows = qpmp.sweep(QUICK, workers=1, progress=False, out=tmp_path)
    table = pq.read_table(tmp_path / "rows.parquet").to_pylist()
    assert without_timing(table) == without_timing(rows) and len(rows) == 2 * 4 * 2
    assert {r["option_tau"] for r in rows} == {0.05, 0.1}
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert sum(e["tasks"] for e in summary) == len(rows)
    by_key = {(e["robot"], e["options"]["tau"]): e for e in summary}
    mine = [r for r in rows if r["robot"] == "elbow6" and r["option_tau"] == 0.1]
    assert by_key["elbow6", 0.1]["success_rate"] == sum(r["status"] == "SUCCESS" for r in mine) / len(mine)
    assert "valid success" in (tmp_path / "summary.md").read_text()
    for name in ("success_vs_clutter.png", "success_vs_tau.png", "planning_time_cdf.png"):
        assert (tmp_path / name).stat().st_size > 1000


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        (Part(n=0), "parts[0].n"),
        (Part(n=-2), "parts[0].n"),
        (Part(grid={"tau": ()}), "parts[0].grid.tau"),
        (Part(grid={"no_such_option": (1, 2)}), "parts[0].qp.no_such_option"),
        (Part(options={"tau": -1.0}), "parts[0].qp.tau"),
        (Part(families=("moon",)), "parts[0].families"),
        (Part(robots=("r2d2",)), "parts[0].robots"),
        (Part(variants=(Variant("x", "nope"),)), "parts[0].x.method"),
        (Part(families=()), "parts[0].families"),
        (SweepSpec(()), "parts"),
        ({"parts": [{"n": 2, "colour": "red"}]}, "parts[0].colour"),
        ({"parts": [{"variants": [{"method": "qp", "options": 3}]}]}, "parts[0].variants[0].options"),
        ({"infeasible_share": "half"}, "parts[0].infeasible_share"),
        ({"time_limit": [60]}, "parts[0].time_limit"),
    ],
)
def test_bad_specs_refused_naming_the_field(spec: Any, field: str, tmp_path: Path) -> None:
    with pytest.raises(qpmp.OptionError) as info:
        qpmp.sweep(spec, workers=1, out=tmp_path / "out", progress=False)
    assert info.value.field == field
    assert not (tmp_path / "out").exists()  # refused before any work


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_bad_workers_leave_the_output_folder_unwritten(workers: Any, tmp_path: Path) -> None:
    """(The folder got the spec and an empty journal before the back-end refused, so the same
    command with the worker count mended said the folder held a sweep already.)"""
    with pytest.raises(qpmp.OptionError) as info:
        qpmp.sweep(Part(n=1), workers=workers, out=tmp_path / "out", progress=False)
    assert info.value.field == "workers" and not (tmp_path / "out").exists()


def test_an_output_that_is_a_file_is_refused(tmp_path: Path) -> None:
    """(It raised FileExistsError from mkdir.)"""
    taken = tmp_path / "notes.txt"
    taken.write_text("mine")
    with pytest.raises(qpmp.OptionError, match="is a file, not a folder") as info:
        qpmp.sweep(Part(n=1), workers=1, out=taken, progress=False)
    assert info.value.field == "out" and taken.read_text() == "mine"


@pytest.mark.parametrize(
    ("argument", "value"), [("out", 3), ("resume", "yes"), ("plots", 1), ("progress", "no")]
)
def test_sweep_arguments_of_the_wrong_kind_are_refused(argument: str, value: Any, tmp_path: Path) -> None:
    """An ``out`` that is not a path raised TypeError from pathlib; a switch given as text or a
    number was read by its truth (``progress="no"`` showed the bar)."""
    with pytest.raises(qpmp.OptionError) as info:
        qpmp.sweep(Part(n=1), workers=1, **{"out": tmp_path / "out", "progress": False, argument: value})
    assert info.value.field == argument and not (tmp_path / "out").exists()


def test_sweep_switches_take_numpy_bools_as_options_do(tmp_path: Path) -> None:
    """``plots=np.False_`` (a value from an array of settings) is a switch, as option switches are."""
    part = Part(robots=("elbow6",), variants=(Variant("bmatrix", "bmatrix"),), n=1)
    rows = qpmp.sweep(part, workers=1, out=tmp_path, plots=np.False_, progress=np.False_)
    assert len(rows) == 1 and (tmp_path / "summary.md").is_file()
    assert not list(tmp_path.glob("*.png"))


def test_cli_refuses_bad_spec_with_exit_2(tmp_path: Path) -> None:
    for args in (
        ["--n", "0"],
        ["--grid", "tau="],
        ["--grid", "tau=0.1", "--grid", "tau=0.2"],  # (the last one was taken)
        ["--families", "moon"],
        ["--preset", "nope"],
        ["--resume"],
    ):
        result = subprocess.run(
            [sys.executable, "-m", "qpmp", "sweep", *args, "--out", str(tmp_path / "o")],
            capture_output=True,
            text=True,
        )
        assert result.returncode == 2, (args, result.stderr)
        assert "Traceback" not in result.stderr and result.stderr.startswith("qpmp: error:")
        assert not (tmp_path / "o").exists()


def test_cli_grid_flags_add_up(tmp_path: Path) -> None:
    """Each --grid adds its options to the grid (a second --grid replaced the first)."""
    one_cell = ["--robots", "elbow6", "--methods", "bmatrix", "--n", "1", "--no-plots"]
    grids = ["--grid", "tau=0.05", "--grid", "beta=0.5,1.0"]
    result = subprocess.run(
        [sys.executable, "-m", "qpmp", "sweep", *one_cell, *grids, "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    rows = pq.read_table(tmp_path / "o" / "rows.parquet").to_pylist()
    assert sorted((r["option_tau"], r["option_beta"]) for r in rows) == [(0.05, 0.5), (0.05, 1.0)]


def test_faults_become_rows(monkeypatch: pytest.MonkeyPatch) -> None:
    def explode(task: Any, options: Any, loop: Any) -> Any:
        raise RuntimeError("kaboom")

    monkeypatch.setitem(METHODS, "explode", Method("explode", "raises", BMatrixOptions, explode))
    part = Part(
        robots=("baxter_left",),
        families=("window",),
        variants=(Variant("qp", "qp"), Variant("explode", "explode"), Variant("bmatrix", "bmatrix")),
        n=1,
        time_limit=0.05,
    )
    rows = qpmp.sweep(part, workers=1, progress=False)
    by = {r["label"]: r for r in rows}
    assert by["qp"]["status"] == "TIMEOUT" and "time limit" in by["qp"]["message"]
    assert by["explode"]["status"] == "ERROR" and "RuntimeError: kaboom" in by["explode"]["message"]
    went_on = {"SUCCESS", "STALLED", "STEP_BUDGET", "TIMEOUT"}
    assert by["bmatrix"]["status"] in went_on, by["bmatrix"]["message"]  # the sweep went on
    assert not by["qp"]["valid"] and not by["explode"]["valid"]


def test_a_timeout_wrapped_in_another_error_is_still_a_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    """Code that turns the alarm's PlanTimeout into another error (as a library catching broad
    exceptions may) does not make the row an ERROR: the plan did run past its time limit."""

    def wraps_everything(task: Any, options: Any, loop: Any) -> Any:
        try:
            time.sleep(5.0)  # the alarm interrupts the sleep
        except Exception as exc:
            raise RuntimeError("something inside failed") from exc
        raise AssertionError("the time limit did not interrupt the plan")

    monkeypatch.setitem(METHODS, "wraps", Method("wraps", "wraps errors", BMatrixOptions, wraps_everything))
    part = Part(
        robots=("elbow6",), families=("open",), variants=(Variant("wraps", "wraps"),), n=1, time_limit=0.05
    )
    t0 = time.monotonic()
    (row,) = qpmp.sweep(part, workers=1, progress=False)
    assert time.monotonic() - t0 < 4.0
    assert row["status"] == "TIMEOUT" and not row["valid"]
    assert (
        "time limit of 0.05 s" in row["message"] and "RuntimeError: something inside failed" in row["message"]
    )


def crash_on_index_1(part: Part, unit: Unit) -> list[dict[str, Any]]:
    """A unit function whose worker dies on every task of index 1 (run in spawned workers)."""
    if unit.index == 1:
        os._exit(3)
    return run_unit(part, unit)


def test_a_worker_crash_costs_only_its_task() -> None:
    spec = SweepSpec((QUICK,))
    jobs = [(QUICK, u) for u in spec.units()]
    backend = Processes(2, work=crash_on_index_1)
    try:
        results = dict((u.key, rows) for u, rows in backend.run(jobs))
    finally:
        backend.close()
    assert len(results) == len(jobs)
    for unit in spec.units():
        statuses = {r["status"] for r in results[unit.key]}
        assert (statuses == {"CRASHED"}) == (unit.index == 1), (unit, statuses)


def test_killed_sweep_resumes_without_loss_or_repeat(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    args = ["--families", "open", "--methods", "bmatrix", "--n", "8", "--seeds", "5", "--no-plots"]
    command = [sys.executable, "-m", "qpmp", "sweep", *args, "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    journal = out / JOURNAL_FILE
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if journal.exists() and len(journal.read_text().splitlines()) >= 4:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = len(journal.read_text().splitlines())
    assert 4 <= before < 16
    resumed = subprocess.run(
        [
            sys.executable,
            "-m",
            "qpmp",
            "sweep",
            "--resume",
            "--workers",
            "2",
            "--out",
            str(out),
            "--no-plots",
        ],
        capture_output=True,
        text=True,
    )
    assert resumed.returncode == 0, resumed.stderr
    rows = pq.read_table(out / "rows.parquet").to_pylist()
    ids = [r["task_id"] for r in rows]
    assert len(ids) == 16 and len(set(ids)) == 16
    reference = qpmp.sweep(
        Part(families=("open",), variants=(Variant("bmatrix", "bmatrix"),), n=8, seeds=(5,)),
        workers=1,
        progress=False,
    )
    assert without_timing(rows) == without_timing(reference)


def test_resume_drops_torn_and_partial_units(tmp_path: Path) -> None:
    full = qpmp.sweep(QUICK, workers=1, progress=False, out=tmp_path / "a")
    torn = tmp_path / "b"
    shutil.copytree(tmp_path / "a", torn)
    lines = (torn / JOURNAL_FILE).read_text().splitlines()
    # drop the first row of unit 2 (a unit with one of its two rows) and tear the last line
    kept = [*lines[:4], *lines[5:-1], lines[-1][: len(lines[-1]) // 2]]
    (torn / JOURNAL_FILE).write_text("\n".join(kept))
    resumed = qpmp.sweep(QUICK, workers=1, progress=False, out=torn, resume=True)
    assert without_timing(resumed) == without_timing(full)
    journal = [json.loads(line) for line in (torn / JOURNAL_FILE).read_text().splitlines()]
    keys = [(r["task_id"], r["option_tau"]) for r in journal]
    assert len(keys) == len(set(keys)) == len(full)


def test_out_folder_guards(tmp_path: Path) -> None:
    one = Part(families=("open",), variants=(Variant("b", "bmatrix"),), n=1)
    qpmp.sweep(one, out=tmp_path, progress=False)
    with pytest.raises(qpmp.OptionError, match="holds a sweep"):
        qpmp.sweep(QUICK, out=tmp_path, progress=False)
    with pytest.raises(qpmp.OptionError, match="different sweep"):
        qpmp.sweep(QUICK, out=tmp_path, resume=True, progress=False)
    with pytest.raises(qpmp.OptionError, match="output folder"):
        qpmp.sweep(QUICK, resume=True, progress=False)


def test_stress_preset_small(tmp_path: Path) -> None:
    out = tmp_path / "stress"
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "experiments" / "stress.py"),
            "--n",
            "1",
            "--workers",
            "2",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    rows = pq.read_table(out / "rows.parquet").to_pylist()
    easy = [r for r in rows if r["part"] == 0]
    assert sorted({r["label"] for r in easy}) == ["bmatrix", "qp", "qp, no escape"]
    assert len(easy) == 2 * 3 and len(rows) - len(easy) == 2 * 4  # 1 task per robot x family
    assert "elbow6/qp" in result.stdout and "baxter_left/window" in result.stdout
    results = stress.easy_results(rows)
    for robot in ("elbow6", "baxter_left"):
        qp = results[f"{robot}/qp"]
        assert qp["tasks"] == 1 and qp["penetrating_plans"] == 0 and qp["plans_outside_joint_limits"] == 0


def test_spec_file_and_stored_spec_round_trip(tmp_path: Path) -> None:
    spec_file = tmp_path / "sweep.toml"
    spec_file.write_text(
        'name = "tiny"\n'
        "[[parts]]\n"
        'robots = ["elbow6"]\nfamilies = ["open"]\nn = 2\nseeds = [4]\n'
        'variants = ["bmatrix", {label = "slow", method = "bmatrix", options = {beta = 0.5}}]\n'
        "[parts.grid]\ntau = [0.05, 0.1]\n"
    )
    out = tmp_path / "out"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "qpmp",
            "sweep",
            "--spec",
            str(spec_file),
            "--workers",
            "1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    rows = pq.read_table(out / "rows.parquet").to_pylist()
    assert len(rows) == 2 * 2 * 2  # tasks x variants x tau values
    stored = SweepSpec.from_dict(json.loads((out / "spec.json").read_text()))
    assert stored == SweepSpec.load(spec_file)
    assert stored.parts == qpmp.sweeps.as_spec(tomllib.loads(spec_file.read_text())).parts
    assert stored.parts[0].variants[1] == Variant("slow", "bmatrix", {"beta": 0.5})
    assert {r["label"] for r in rows} == {"bmatrix", "slow"}


def test_a_spec_file_reads_its_robot_files_beside_it(tmp_path: Path) -> None:
    """A robot file named by a relative path in a spec file is read from the spec's folder, as a
    task file's is, whatever the working folder; the rows name it as the spec does, a resume from
    a third folder finds it, and the spec and its robot moved elsewhere give the same rows."""
    rows = {}
    for place in ("here", "there"):
        folder = tmp_path / place
        (folder / "arms").mkdir(parents=True)
        shutil.copy(ROOT / "tests" / "data" / "shapes_arm.xml", folder / "arms" / "shapes_arm.xml")
        (folder / "sweep.toml").write_text(
            'robots = ["arms/shapes_arm.xml"]\nfamilies = ["open"]\nn = 1\nvariants = ["bmatrix"]\n'
        )
        elsewhere = tmp_path / f"cwd_{place}"
        elsewhere.mkdir()
        command = [sys.executable, "-m", "qpmp", "sweep", "--workers", "1", "--out", str(folder / "out")]
        run = subprocess.run(
            [*command, "--spec", str(folder / "sweep.toml")], cwd=elsewhere, capture_output=True, text=True
        )
        assert run.returncode == 0, run.stderr
        rows[place] = pq.read_table(folder / "out" / "rows.parquet").to_pylist()
        assert [r["robot"] for r in rows[place]] == ["arms/shapes_arm.xml"]
        assert rows[place][0]["status"] != "ERROR", rows[place][0]["message"]
        resumed = subprocess.run([*command, "--resume"], cwd=tmp_path, capture_output=True, text=True)
        assert resumed.returncode == 0, resumed.stderr
    assert without_timing(rows["here"]) == without_timing(rows["there"])
    relative = Part(robots=("arms/shapes_arm.xml",), families=("open",), n=1)
    with pytest.raises(qpmp.OptionError, match="robots"):
        qpmp.sweeps.as_spec(relative)  # from Python: relative to the working folder, where it is not
    loaded = SweepSpec.load(tmp_path / "here" / "sweep.toml")
    assert loaded.base == str((tmp_path / "here").resolve())
    assert next(loaded.units()).model == str((tmp_path / "here").resolve() / "arms" / "shapes_arm.xml")


def test_a_spec_files_base_is_read_from_its_folder(tmp_path: Path) -> None:
    """A ``base`` written in a spec file is a folder relative to the file; a missing or broken
    file is refused naming it."""
    (tmp_path / "arms").mkdir()
    shutil.copy(ROOT / "tests" / "data" / "shapes_arm.xml", tmp_path / "arms" / "shapes_arm.xml")
    (tmp_path / "sweep.toml").write_text('base = "arms"\nrobots = ["shapes_arm.xml", "elbow6"]\nn = 1\n')
    spec = qpmp.sweeps.as_spec(SweepSpec.load(tmp_path / "sweep.toml"))
    assert spec.base == str(tmp_path.resolve() / "arms")
    assert [u.model for u in spec.units()] == [str(tmp_path.resolve() / "arms" / "shapes_arm.xml"), None]
    with pytest.raises(qpmp.OptionError, match="no such file"):
        SweepSpec.load(tmp_path / "missing.toml")
    (tmp_path / "broken.toml").write_text("robots = [\n")
    with pytest.raises(qpmp.OptionError, match="not valid TOML"):
        SweepSpec.load(tmp_path / "broken.toml")

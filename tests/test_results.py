"""Results generation (qpmp.results): the README's headline table is the one docs/results.json gives."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

import qpmp
from qpmp import results, summary
from qpmp.errors import TaskFileError

ROOT = Path(__file__).resolve().parents[1]


def test_readme_headline_is_the_table_regenerated_from_results_json() -> None:
    data = json.loads((ROOT / "docs" / "results.json").read_text())
    table = results.headline_table(data)
    readme = (ROOT / "README.md").read_text()
    block = readme.split(results.HEADLINE_START, 1)[1].split(results.HEADLINE_END, 1)[0]
    assert block.strip() == table
    assert table in (ROOT / "docs" / "results.md").read_text()
    columns = len(results.HEADLINE_COLUMNS)
    assert all(line.count("|") == columns + 1 for line in table.splitlines())  # one header for all rows
    assert len(table.splitlines()) == 2 + len(data["runs"])


def test_update_readme_replaces_only_the_block(tmp_path: Path) -> None:
    data = json.loads((ROOT / "docs" / "results.json").read_text())
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{results.HEADLINE_START}\nold\n{results.HEADLINE_END}\n\nafter\n")
    results.update_readme(readme, data)
    text = readme.read_text()
    assert "old" not in text and text.startswith("# title") and text.endswith("after\n")
    assert results.headline_table(data) in text
    plain = tmp_path / "plain.md"
    plain.write_text("no markers\n")
    with pytest.raises(TaskFileError, match="readme"):
        results.update_readme(plain, data)


def test_headline_rows_carry_the_reports_figures() -> None:
    data = {
        "runs": [
            {
                "task": "report_elbow",
                "method": "bmatrix",
                "median_time": 0.2,
                "d_safe": None,
                "report": {
                    "status": "SUCCESS",
                    "steps": 920,
                    "clearance": 0.2,
                    "joint_limit_violations": 0,
                    "joint_limit_worst": 0.0,
                    "speed_ratio": 30.8,
                    "valid": False,
                    "escapes": 0,
                    "body_clearance": 0.44,
                    "self_clearance": 0.256,
                },
            }
        ]
    }
    (row,) = results.headline_rows(data)
    assert row[2] == "SUCCESS" and row[3] == "no"
    assert row[4] == "920 (920)" and row[5] == "0.200 (0.543)" and row[6] == "+200 mm"
    assert row[7] == "+440 / +256 mm"


def test_every_timed_plan_starts_from_scratch_in_rounds(monkeypatch: pytest.MonkeyPatch) -> None:
    """``run_all`` plans each (task, method) once per round, in turn, and every plan computes its
    IK posture targets afresh (the QP's planning time includes them): the last of two QP plans of
    report_baxter still spent time on IK, where a second plan in one process would reuse them."""
    planned: list[tuple[str, str]] = []
    plan = results.plan

    def recorded(task: qpmp.Task, method: str = "bmatrix", **options: Any) -> qpmp.Trajectory:
        planned.append((task.name, method))
        return plan(task, method, **options)

    monkeypatch.setattr(results, "plan", recorded)
    task = qpmp.Task.load("report_baxter")
    runs = results.run_all([task], ["bmatrix", "qp"], repeat=2)
    assert planned == [("report_baxter", "bmatrix"), ("report_baxter", "qp")] * 2
    qp = runs[1]
    assert qp.traj.method == "qp" and qp.traj.ik_time > 0.01
    assert qp.median_time >= qp.traj.ik_time


def test_a_scene_without_obstacles_reads_as_such_in_the_tables() -> None:
    """No obstacle: the clearance is "—", not the 10 m sentinel with no pair; one waypoint: no switch."""
    task = qpmp.Task.load("report_elbow")
    bare = qpmp.Task(task.robot, task.start, task.waypoints[:1], [], "bare")
    report = qpmp.evaluate(qpmp.plan(bare, "qp"), bare)
    row = dict(zip(summary.COLUMNS, summary.row(report), strict=True))
    assert row["whole-arm clearance"] == "— (no obstacles)"
    assert row["switch jump / median"] == "— (no switch)"
    with_boxes = dict(
        zip(summary.COLUMNS, summary.row(qpmp.evaluate(qpmp.plan(task, "qp"), task)), strict=True)
    )
    assert with_boxes["whole-arm clearance"].endswith("mm (wrist1)") and with_boxes[
        "switch jump / median"
    ].endswith("×")


def test_compare_refuses_two_tasks_of_one_name(tmp_path: Path) -> None:
    task = qpmp.Task.load("report_elbow")
    with pytest.raises(qpmp.OptionError, match="two tasks named 'report_elbow'"):
        results.compare([task, task], ["qp"], tmp_path, render=False)
    assert not (tmp_path / "results.json").exists()


@pytest.mark.parametrize(
    ("removed", "expected"),
    [
        ("acceleration_limit", "not retimed: the robot model has no acceleration_limit"),
        ("effort_limit", "not executed: the robot model has no effort_limit"),
    ],
)
def test_compare_on_a_robot_without_motion_limits_says_what_it_skipped(
    tmp_path: Path, removed: str, expected: str
) -> None:
    """A user's model need not have the limits that retiming (acceleration) and physics (effort)
    need: the comparison still writes its tables and says in the motion table what it skipped.
    (It failed after planning, writing nothing.)"""
    text = (ROOT / "robots" / "elbow6.xml").read_text()
    xml = tmp_path / "arm.xml"
    xml.write_text(re.sub(rf'<numeric name="{removed}"[^>]*/>', "", text))
    base = qpmp.Task.load("report_elbow")
    task = qpmp.Task(xml, base.start, base.waypoints, base.obstacles, "mine", product=base.product)
    results.compare([task], ["qp"], tmp_path / "out", render=False)
    run = json.loads((tmp_path / "out" / "results.json").read_text())["runs"][0]
    assert run["report"]["valid"] and run["motion"]["skipped"] == expected
    assert ("retimed_duration" in run["motion"]) == (removed == "effort_limit")
    assert "execution" not in run["motion"]
    table = (tmp_path / "out" / "results.md").read_text().splitlines()
    assert any(line.startswith("| mine | qp |") and expected in line for line in table)

"""Trajectory: the joint path a planner produced, with poses, time axis, segments and status.

Saved as ``.npz`` (lossless, :meth:`Trajectory.load` reads it back), exported to CSV (one row per
configuration) and JSON (everything, for other tools).
"""

from __future__ import annotations

import csv
import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qpmp._options import is_number
from qpmp._paths import as_path
from qpmp._typing import Array
from qpmp.dualquat import rotation_angle
from qpmp.errors import JointError, OptionError, TaskFileError
from qpmp.planners.bmatrix import DAMPING_CONVENTION
from qpmp.planners.loop import LoopResult, Status
from qpmp.robot import Robot, check_robot
from qpmp.task import Task, check_task


@dataclass(eq=False)
class Trajectory:
    """A planned path: ``q`` (m+1, n), ``poses`` (m+1, 4, 4), ``t`` (m+1,), ``segment`` (m+1,).

    ``segment[i]`` is the index of the waypoint being approached at row ``i``; the row that
    reaches waypoint k already belongs to segment k + 1. Per-row records ``d``, ``phi`` (distance
    to that waypoint) and ``tau``, ``beta`` (of the step leaving the row, NaN on the last row and
    on the rows an escape planned). ``escapes`` lists the (first, last) rows of every escape
    (:mod:`qpmp.planners.escape`). A retimed trajectory (:func:`qpmp.retime`) has a non-uniform
    ``t`` and the joint velocities ``qd`` and accelerations ``qdd`` (m+1, n) at its rows; a plan
    has neither (None).
    """

    q: Array
    poses: Array
    t: Array
    segment: NDArray[np.intp]
    status: Status
    message: str
    compute_time: float
    method: str
    robot: str
    task: str
    d: Array
    phi: Array
    tau: Array
    beta: Array
    options: dict[str, Any] = field(default_factory=dict)
    task_data: dict[str, Any] | None = None  # the task as Task.to_dict(), so files are self-contained
    escapes: list[tuple[int, int]] = field(default_factory=list)  # (first, last) rows of each escape
    escape_time: float = 0.0  # seconds of compute_time spent planning escapes
    setup_time: float = 0.0  # seconds of compute_time spent building the step rule (before step 1)
    ik_time: float = 0.0  # of setup_time: the IK posture targets
    qd: Array | None = None  # rad/s at each row (retimed trajectories)
    qdd: Array | None = None  # rad/s^2 at each row (retimed trajectories)

    @classmethod
    def from_loop(
        cls,
        result: LoopResult,
        dt: float,
        method: str,
        robot: str,
        task: str,
        options: dict[str, Any],
        task_data: dict[str, Any] | None = None,
        setup_time: float = 0.0,
        ik_time: float = 0.0,
    ) -> Trajectory:
        """Wrap the raw output of algorithm M with a uniform time axis of step ``dt``."""
        return cls(
            q=result.q,
            poses=result.poses,
            t=np.arange(len(result.q), dtype=float) * dt,
            segment=result.segment,
            status=result.status,
            message=result.message,
            compute_time=result.compute_time,
            method=method,
            robot=robot,
            task=task,
            d=result.d,
            phi=result.phi,
            tau=result.tau,
            beta=result.beta,
            options=options,
            task_data=task_data,
            escapes=[(int(a), int(b)) for a, b in result.escapes],
            escape_time=result.escape_time,
            setup_time=setup_time,
            ik_time=ik_time,
        )

    @classmethod
    def from_joint_path(
        cls,
        robot: Robot,
        q: ArrayLike,
        dt: float = 0.01,
        segment: ArrayLike | None = None,
        task: str = "",
        method: str = "external",
    ) -> Trajectory:
        """A trajectory from a joint path made elsewhere (for evaluation and pictures).

        ``d``, ``phi``, ``tau`` and ``beta`` are NaN: no waypoints are known here.
        """
        check_robot(robot)
        for name, text in (("task", task), ("method", method)):
            if not isinstance(text, str):
                raise OptionError(name, text, "expected a string")
        try:
            path = np.array(q, dtype=float)
        except (TypeError, ValueError):
            raise JointError("q", q, f"expected an (m+1, {robot.n}) joint path of numbers") from None
        if path.ndim != 2 or path.shape[1] != robot.n or len(path) < 1:
            raise JointError("q", q, f"expected an (m+1, {robot.n}) joint path")
        if not np.all(np.isfinite(path)):
            raise JointError("q", q, "joint values must be finite")
        rows = len(path)
        if not is_number(dt) or not (dt > 0.0 and np.isfinite(dt * rows)):
            raise OptionError("dt", dt, "expected a positive time step (s), finite over the path's rows")
        dt = float(dt)
        seg = np.zeros(rows, dtype=np.intp) if segment is None else _segments(segment, rows)
        nan = np.full(rows, np.nan)
        return cls(
            q=path,
            poses=np.array([robot.fk(row) for row in path]),
            t=np.arange(rows, dtype=float) * dt,
            segment=seg,
            status=Status.SUCCESS,
            message="joint path given",
            compute_time=0.0,
            method=method,
            robot=robot.name,
            task=task,
            d=nan,
            phi=nan.copy(),
            tau=nan.copy(),
            beta=nan.copy(),
            options={"dt": dt},
        )

    @property
    def steps(self) -> int:
        """Number of steps m (one fewer than the configurations)."""
        return len(self.q) - 1

    @property
    def escape_rows(self) -> NDArray[np.bool_]:
        """For every row: was it planned by an escape?"""
        mask = np.zeros(len(self.q), dtype=bool)
        for first, last in self.escapes:
            mask[first : last + 1] = True
        return mask

    @property
    def theta(self) -> Array:
        """The report's n × (m+1) view of the joint path."""
        return self.q.T

    @property
    def dt(self) -> float:
        """Time step of a plan's uniform time axis (the first step of a retimed one's)."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float(self.options.get("dt", 0.0))

    @property
    def retimed(self) -> bool:
        """Whether this trajectory carries a time law (``qd``, ``qdd``) from :func:`qpmp.retime`."""
        return self.qd is not None

    @property
    def duration(self) -> float:
        """Seconds from the first row to the last."""
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def segment_ends(self) -> list[int]:
        """Row index that ends each attempted segment (reaches its waypoint, or where the plan stopped)."""
        ends = []
        for k in range(int(self.segment.max()) + 1):
            later = np.flatnonzero(self.segment > k)
            ends.append(int(later[0]) if later.size else len(self.q) - 1)
        return ends

    # ------------------------------------------------------------------ files

    _ARRAYS = ("q", "poses", "t", "segment", "d", "phi", "tau", "beta")
    _RATES = ("qd", "qdd")  # only in retimed trajectories

    def save(self, path: str | Path) -> Path:
        """Write an ``.npz`` file that :meth:`load` reads back exactly."""
        p = as_path(path)
        meta = {
            "status": self.status.value,
            "message": self.message,
            "compute_time": self.compute_time,
            "method": self.method,
            "robot": self.robot,
            "task": self.task,
            "options": _jsonable(self.options),
            "task_data": self.task_data,
            "escapes": [list(e) for e in self.escapes],
            "escape_time": self.escape_time,
            "setup_time": self.setup_time,
            "ik_time": self.ik_time,
        }
        with p.open("wb") as fh:
            arrays = {
                k: getattr(self, k) for k in (*self._ARRAYS, *self._RATES) if getattr(self, k) is not None
            }
            np.savez_compressed(fh, meta=np.array(json.dumps(meta)), **arrays)
        return p

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a trajectory written by :meth:`save`."""
        p = as_path(path)
        if not p.is_file():
            raise TaskFileError("path", str(path), "no such trajectory file")
        if not zipfile.is_zipfile(p):
            raise TaskFileError("path", str(p), "not a qpmp trajectory file (an .npz that save writes)")
        try:
            with np.load(p, allow_pickle=False) as data:
                arrays = {k: data[k] for k in cls._ARRAYS}
                qd, qdd = (data[k] if k in data.files else None for k in cls._RATES)
                meta = json.loads(str(data["meta"]))
        except (OSError, ValueError, KeyError) as exc:
            raise TaskFileError("path", str(p), f"not a qpmp trajectory file: {exc}") from exc
        problem = _rows_problem(arrays, qd, qdd) or _meta_problem(meta)
        if problem is None:
            try:
                arrays["segment"] = _segments(arrays["segment"], len(arrays["q"]))
            except JointError as exc:
                problem = f"segment: {exc.problem}"
        if problem is not None:
            raise TaskFileError("path", str(p), f"a damaged trajectory file: {problem}")
        return cls(
            status=Status(meta["status"]),
            message=meta["message"],
            compute_time=float(meta["compute_time"]),
            method=meta["method"],
            robot=meta["robot"],
            task=meta["task"],
            options=_current_damping(meta["method"], meta["options"]),
            task_data=meta.get("task_data"),
            escapes=[(int(a), int(b)) for a, b in meta.get("escapes", [])],
            escape_time=float(meta.get("escape_time", 0.0)),
            setup_time=float(meta.get("setup_time", 0.0)),
            ik_time=float(meta.get("ik_time", 0.0)),
            qd=qd,
            qdd=qdd,
            **arrays,
        )

    def to_csv(self, path: str | Path, joint_names: list[str] | None = None) -> Path:
        """One row per configuration: t, segment, joints, tool position and quaternion, d, φ,
        whether an escape planned the row, and for a retimed trajectory the joint velocities and
        accelerations (``<joint>_qd``, ``<joint>_qdd``)."""
        from qpmp.dualquat import quat_from_matrix

        p = as_path(path)
        n = self.q.shape[1]
        if joint_names is not None and (
            not isinstance(joint_names, (list, tuple))
            or len(joint_names) != n
            or not all(isinstance(name, str) for name in joint_names)
        ):
            raise OptionError("joint_names", joint_names, f"expected {n} names (strings), one per joint")
        names = list(joint_names) if joint_names is not None else [f"q{i}" for i in range(n)]
        quats = quat_from_matrix(self.poses[:, :3, :3])
        with p.open("w", newline="") as fh:
            writer = csv.writer(fh)
            rates = [(suffix, a) for suffix, a in (("_qd", self.qd), ("_qdd", self.qdd)) if a is not None]
            writer.writerow(
                ["t", "segment", *names, "x", "y", "z", "qw", "qx", "qy", "qz", "d", "phi", "escape"]
                + [name + suffix for suffix, _ in rates for name in names]
            )
            escape = self.escape_rows
            for i in range(len(self.q)):
                writer.writerow(
                    [repr(float(self.t[i])), int(self.segment[i])]
                    + [repr(float(v)) for v in self.q[i]]
                    + [repr(float(v)) for v in self.poses[i, :3, 3]]
                    + [repr(float(v)) for v in quats[i]]
                    + [repr(float(self.d[i])), repr(float(self.phi[i])), int(escape[i])]
                    + [repr(float(v)) for _, a in rates for v in a[i]]
                )
        return p

    def to_dict(self) -> dict[str, Any]:
        """Everything as JSON-ready lists."""
        out: dict[str, Any] = {k: _jsonable(getattr(self, k)) for k in (*self._ARRAYS, *self._RATES)}
        out.update(
            status=self.status.value,
            message=self.message,
            steps=self.steps,
            compute_time=self.compute_time,
            method=self.method,
            robot=self.robot,
            task=self.task,
            options=_jsonable(self.options),
            task_data=self.task_data,
            escapes=[list(e) for e in self.escapes],
            escape_time=self.escape_time,
            setup_time=self.setup_time,
            ik_time=self.ik_time,
        )
        return out

    def to_json(self, path: str | Path) -> Path:
        """Write :meth:`to_dict` as JSON."""
        p = as_path(path)
        p.write_text(json.dumps(self.to_dict()))
        return p

    def __repr__(self) -> str:
        return (
            f"Trajectory({self.task!r}, method={self.method!r}, status={self.status.name}, "
            f"steps={self.steps}, compute_time={self.compute_time:.3f}s"
            + (f", retimed to {self.duration:.3f}s)" if self.retimed else ")")
        )


def _current_damping(method: str, options: dict[str, Any]) -> dict[str, Any]:
    """Options of a file written before ``damping`` had one meaning: the B-matrix rule's λ was
    squared there, so the value the rule used, λ², is what ``damping`` means now."""
    if "damping_convention" in options or method != "bmatrix" or not options.get("damping"):
        return options
    return {**options, "damping": float(options["damping"]) ** 2, "damping_convention": DAMPING_CONVENTION}


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value] if value.ndim else _jsonable(value.item())
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return f if np.isfinite(f) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    return repr(value)


def _segments(segment: ArrayLike, rows: int) -> NDArray[np.intp]:
    """``segment`` as ``rows`` whole, non-negative, non-decreasing segment indices, or a JointError."""
    try:
        values = np.asarray(segment, dtype=float)
    except (TypeError, ValueError):
        values = np.zeros(0)
    if values.shape != (rows,) or not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
        raise JointError("segment", segment, f"expected {rows} whole segment indices")
    if np.any(values < 0) or np.any(np.diff(values) < 0):
        raise JointError("segment", segment, "segment indices start at 0 or more and never decrease")
    return values.astype(np.intp)


def _non_finite_row(q: Array) -> int | None:
    """The first row of the joint path ``q`` (rows, n) with a value that is not finite, or None."""
    bad = np.flatnonzero(~np.isfinite(q).all(axis=1))
    return int(bad[0]) if bad.size else None


def _rows_problem(arrays: dict[str, Array], qd: Array | None, qdd: Array | None) -> str | None:
    """What is wrong with a trajectory's per-row arrays, or None: ``q`` (rows, n) with rows >= 1 and
    finite values, every other array one entry (or row) per row of ``q``."""
    q = arrays["q"]
    if q.ndim != 2 or len(q) < 1:
        return f"q has shape {q.shape}, not (rows, joints)"
    row = _non_finite_row(q)
    if row is not None:
        return f"q is not finite in row {row}"
    for name, a in (*arrays.items(), ("qd", qd), ("qdd", qdd)):
        if a is not None and not (a.ndim and np.issubdtype(a.dtype, np.number)):
            return f"{name} is not an array of numbers"
        if a is not None and len(a) != len(q):
            return f"{name} has {len(a)} rows, q has {len(q)}"
    return None


_META_KINDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "status": (lambda v: v in [s.value for s in Status], f"one of {[s.value for s in Status]}"),
    "message": (lambda v: isinstance(v, str), "a string"),
    "compute_time": (is_number, "a number"),
    "method": (lambda v: isinstance(v, str), "a string"),
    "robot": (lambda v: isinstance(v, str), "a string"),
    "task": (lambda v: isinstance(v, str), "a string"),
    "options": (lambda v: isinstance(v, dict), "a mapping"),
}
_OPTIONAL_META_KINDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "task_data": (lambda v: v is None or isinstance(v, dict), "a mapping or null"),
    "escapes": (
        lambda v: (
            isinstance(v, list)
            and all(isinstance(e, list) and len(e) == 2 and all(_is_int(i) for i in e) for e in v)
        ),
        "a list of [first, last] rows",
    ),
    "escape_time": (is_number, "a number"),
    "setup_time": (is_number, "a number"),
    "ik_time": (is_number, "a number"),
}


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _meta_problem(meta: Any) -> str | None:
    """What is wrong with a trajectory file's metadata (what :meth:`Trajectory.save` writes), or None."""
    if not isinstance(meta, dict):
        return "its metadata is not a mapping"
    for name, (ok, kind) in _META_KINDS.items():
        if name not in meta:
            return f"its metadata has no {name!r}"
        if not ok(meta[name]):
            return f"its metadata's {name!r} is {meta[name]!r}, not {kind}"
    for name, (ok, kind) in _OPTIONAL_META_KINDS.items():
        if name in meta and not ok(meta[name]):
            return f"its metadata's {name!r} is {meta[name]!r}, not {kind}"
    return None


def check_pair(traj: Trajectory, task: Task) -> None:
    """Refuse anything but a trajectory and a task of the same robot (its name, and the model's
    forward kinematics reproducing the first and last poses) whose waypoints the trajectory's
    segments can refer to (:class:`OptionError`), and joint angles that are not finite
    (:class:`JointError`). The task may differ otherwise (a plan measured against a scene with
    one more box)."""
    if not isinstance(traj, Trajectory):
        raise OptionError("traj", traj, "expected a qpmp.Trajectory")
    check_task(task)
    if traj.robot != task.robot.name:
        raise OptionError(
            "traj", traj.robot, f"a trajectory of robot {traj.robot!r}, the task is for {task.robot.name!r}"
        )
    q = np.asarray(traj.q)
    if q.ndim != 2 or len(q) < 1 or q.shape[1] != task.robot.n:
        raise OptionError("traj.q", q.shape, f"expected (rows, {task.robot.n}) joint angles")
    row = _non_finite_row(q)
    if row is not None:
        raise JointError(f"traj.q[{row}]", q[row], "joint values must be finite")
    _check_same_kinematics(traj, task)
    segments = int(traj.segment.max()) + 1
    if segments > len(task.waypoints):
        raise OptionError(
            "traj",
            traj.task,
            f"a trajectory of {segments} segments; task {task.name!r} has {len(task.waypoints)} waypoints",
        )


POSE_TOL = 1e-9  # m (and rotation entries): a trajectory's poses against the model's FK of its rows


def _check_same_kinematics(traj: Trajectory, task: Task) -> None:
    """Refuse a trajectory whose first and last poses are not ``task.robot``'s forward kinematics
    of its joints: it was planned on another model of the robot's name (an edited file, or another
    file of that name), and every measure of it on this model would be wrong."""
    poses, q = np.asarray(traj.poses), np.asarray(traj.q)
    if poses.shape != (len(q), 4, 4):
        raise OptionError("traj.poses", poses.shape, f"expected ({len(q)}, 4, 4) tool poses, one per row")
    for row in (0, len(q) - 1):
        fk = task.robot.fk(q[row])
        if not np.abs(fk - poses[row]).max() <= POSE_TOL:  # (a NaN pose too)
            moved = np.linalg.norm(fk[:3, 3] - poses[row][:3, 3])
            turned = rotation_angle(fk[:3, :3], poses[row][:3, :3])
            raise OptionError(
                "traj",
                traj.robot,
                f"planned on another model of robot {traj.robot!r}: at row {row} its tool pose is "
                f"{moved * 1e3:.1f} mm and {np.degrees(turned):.2f}° from this model's forward "
                "kinematics of its joints",
            )

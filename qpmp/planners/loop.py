r"""Algorithm M (report Section 3.1, Fig. 3.1), shared by every step rule.

For each waypoint :math:`B` in order, repeat until the stop criteria of Table 3.1 hold:

1. :math:`A` = DQ of :math:`\mathrm{fk}(\Theta)`; :math:`(d, \phi)` = pose distance to :math:`B`
   (Eq. 3.7, 3.8); stop the segment when :math:`d < d_{tol}` and :math:`\phi < \phi_{tol}`;
2. :math:`(\tau, \beta)` from the schedule (Section 3.3);
3. :math:`C = A \otimes (A^* \otimes B)^\tau` (Eq. 3.1) and
   :math:`\Delta\gamma = \gamma(C) - \gamma(A)`, :math:`C`'s quaternion taken in :math:`A`'s
   hemisphere;
4. :math:`\Theta \leftarrow \Theta + \text{rule}(\Theta, \Delta\gamma, \beta)` (Eq. 3.3 for the
   B-matrix rule).

The loop knows nothing of B matrices or QPs: a step rule is an object with one method,
``step(request) -> dtheta``. Every segment has a step budget and stall detection, so every plan
ends with a :class:`Status`.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from qpmp._options import check_kinds, is_count, option
from qpmp._typing import Array
from qpmp.errors import OptionError, QpmpError
from qpmp.planners.target import ScrewTarget
from qpmp.planners.via import ViaPass
from qpmp.robot import Robot

MAX_DT = 1.0  # s: the longest step (a control period; the velocity rows allow v_max dt a step)


class Status(enum.Enum):
    """How a plan ended."""

    SUCCESS = "success"  # every waypoint reached within the tolerances
    STALLED = "stalled"  # no progress towards the current waypoint over the stall window
    STEP_BUDGET = "step_budget"  # the segment's step budget ran out
    INFEASIBLE = "infeasible"  # no admissible step, or a waypoint with no valid IK solution
    ESCAPE_TIMEOUT = "escape_timeout"  # the global escape found no path within its budget


class StepFailed(QpmpError):
    """Raised by a step rule that cannot produce a step; ends the plan with ``status``."""

    def __init__(self, status: Status, message: str) -> None:
        self.status = status
        super().__init__(message)


@dataclass(frozen=True)
class StepRequest:
    """What a step rule sees at one step of algorithm M (made by :meth:`toward`)."""

    q: Array  # current joints Θ
    gamma: Array  # γ(A) = [p, Q] of the current pose
    delta_gamma: Array  # γ(C) − γ(A), C's quaternion in A's hemisphere
    target: Array  # C(τ) as a 4×4 pose
    tau: float
    beta: float
    segment: int  # index of the waypoint being approached
    dt: float = 0.01  # seconds per step (velocity limits: |Δθ| ≤ v_max dt)
    blend: float = 1.0  # weight of this step's posture pull against the last step's (a via pass)

    @classmethod
    def toward(
        cls,
        q: Array,
        pose: Array,
        goal: Array | ScrewTarget,
        tau: float,
        beta: float,
        segment: int,
        dt: float = 0.01,
    ) -> StepRequest:
        r"""The request at joints ``q`` with tool pose ``pose`` (4×4) towards ``goal`` (the waypoint's
        4×4 pose or DQ, or its :class:`ScrewTarget`): :math:`C = A (A^* B)^\tau` and
        :math:`\Delta\gamma = \gamma(C) - \gamma(A)` with C's quaternion in A's hemisphere."""
        target = goal if isinstance(goal, ScrewTarget) else ScrewTarget(goal)
        gamma_a, delta, C = target.step_target(pose, tau)
        return cls._made(
            q=q,
            gamma=gamma_a,
            delta_gamma=delta,
            target=C,
            tau=tau,
            beta=beta,
            segment=segment,
            dt=dt,
            blend=1.0,
        )

    def replace(self, **changes: Any) -> StepRequest:
        """This request with ``changes`` to its fields (as :func:`dataclasses.replace`)."""
        unknown = changes.keys() - self.__dict__.keys()
        if unknown:
            raise TypeError(f"StepRequest has no field {sorted(unknown)}")
        return self._made(**{**self.__dict__, **changes})

    @classmethod
    def _made(cls, **fields: Any) -> StepRequest:
        """The request with ``fields`` (every one), as ``cls(**fields)`` makes it, but faster: a frozen
        dataclass's ``__init__`` sets each field through ``object.__setattr__``, most of a
        microsecond on every step of the loop."""
        request = object.__new__(cls)
        request.__dict__.update(fields)
        return request


class StepRule(Protocol):
    """Turns one ScLERP target into a joint step.

    A rule may also expose ``binding: str``, the constraints that limited its last step (the loop
    names them when a segment stalls), and ``escape``: an object with ``check_waypoints()``, called
    before the first step (raises :class:`StepFailed` for a waypoint it cannot reach), and
    ``escape(rows, segment, dt, reason, history) -> path`` (:class:`qpmp.planners.escape.OmplEscape`),
    which the loop calls instead of ending a segment STALLED or STEP_BUDGET, or with the failure of
    a step, with the segment's rows and the rows before them; it returns how many of the segment's
    rows to keep and the configurations to append (``path.keep``, ``path.q``), or raises
    :class:`StepFailed`.
    """

    def step(self, request: StepRequest) -> Array:
        """Joint step Δθ (length n) for ``request``; raise :class:`StepFailed` when there is none."""
        ...


@dataclass(frozen=True)
class Schedule:
    r"""The τ/β schedule of Section 3.3.

    Far from the waypoint (:math:`d \ge` ``near_distance``) the step uses ``tau``, ``beta``; near it,
    ``near_tau``, ``near_beta``. The report's "When d < 0.1, τ = 5 × tau, β = 0.9" is read as a
    constant near-goal :math:`\tau = 5 \times 0.01 = 0.05`: the sentence is there to stop the steps
    from growing ever finer near the goal, and compounding (τ ← 5τ every step) would pass τ = 1
    after three steps. ``Schedule.constant(tau, beta)`` disables the switch.
    """

    tau: float = option(0.01, "τ: ScLERP fraction of each step far from the waypoint")
    beta: float = option(1.0, "β: step scale far from the waypoint (report Eq. 3.6)")
    near_distance: float = option(0.1, "m: the near-goal schedule applies below this distance")
    near_tau: float = option(0.05, "τ near the waypoint (the report's 5 × tau)")
    near_beta: float = option(0.9, "β near the waypoint")

    def __post_init__(self) -> None:
        check_kinds(self)
        for name in ("tau", "near_tau"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 < value <= 1.0):
                raise OptionError(name, value, "must be in (0, 1]")
        for name in ("beta", "near_beta"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.0 < value <= 1.0):
                raise OptionError(name, value, "must be in (0, 1] (report Eq. 3.6)")
        if not (np.isfinite(self.near_distance) and self.near_distance >= 0.0):
            raise OptionError("near_distance", self.near_distance, "must be a non-negative distance")

    @classmethod
    def constant(cls, tau: float = 0.01, beta: float = 1.0) -> Schedule:
        """The same τ and β everywhere."""
        return cls(tau=tau, beta=beta, near_distance=0.0, near_tau=tau, near_beta=beta)

    def __call__(self, d: float) -> tuple[float, float]:
        """(τ, β) at distance ``d`` from the waypoint."""
        if d < self.near_distance:
            return self.near_tau, self.near_beta
        return self.tau, self.beta


@dataclass(frozen=True)
class LoopOptions:
    """Options of algorithm M that do not depend on the step rule."""

    schedule: Schedule = field(default_factory=Schedule)
    tol_d: float = option(0.01, "m: position tolerance at a waypoint (Table 3.1)")
    tol_phi: float = option(0.01, "quaternion distance tolerance at a waypoint (Table 3.1, Eq. 3.8)")
    max_steps: int = option(3000, "step budget of each segment")
    stall_time: float = option(1.0, "s without progress before STALLED")
    stall_rtol: float = option(1e-3, "progress: relative drop of d + φ below the best so far ...")
    stall_motion: float = option(0.05, "rad: ... or any joint moving this far (reconfiguring)")
    dt: float = option(0.01, "s per step (at most 1): the time axis and the velocity limits")
    via_steps: int = option(
        10, "steps that carry the last step across a via point (0: the report's plain switch)"
    )
    via_growth: float = option(1.2, "per-step growth cap of the step size after a via point")

    def __post_init__(self) -> None:
        check_kinds(self)
        for name in ("tol_d", "tol_phi", "dt", "stall_rtol", "stall_time", "stall_motion"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0.0):
                raise OptionError(name, value, "must be a positive number")
        if self.dt > MAX_DT:
            raise OptionError("dt", self.dt, f"must be at most {MAX_DT:g} s: the time of one step")
        if not is_count(self.max_steps, 1):
            raise OptionError("max_steps", self.max_steps, "must be a positive integer")
        if not is_count(self.via_steps, 0):
            raise OptionError("via_steps", self.via_steps, "must be a non-negative integer")
        if not (
            isinstance(self.via_growth, (int, float))
            and np.isfinite(self.via_growth)
            and self.via_growth > 1.0
        ):
            raise OptionError("via_growth", self.via_growth, "must be a number above 1")

    @property
    def stall_window(self) -> int:
        """Steps without progress before STALLED (at most ``max_steps + 1``: a segment's budget ends
        it first, however long ``stall_time`` is)."""
        return max(1, int(np.ceil(min(self.stall_time / self.dt - 1e-9, self.max_steps + 1.0))))

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> LoopOptions:
        """Take this class's options (and the schedule's: tau, beta, near_*) out of ``options``."""
        schedule_keys = {f.name for f in fields(Schedule)}
        own = {f.name for f in fields(cls)} - {"schedule"}
        sched_args = {k: options.pop(k) for k in list(options) if k in schedule_keys}
        if "schedule" in options:
            schedule = options.pop("schedule")
            if not isinstance(schedule, Schedule):
                raise OptionError("schedule", schedule, "expected a qpmp.Schedule")
            if sched_args:
                raise OptionError("schedule", schedule, f"give either schedule or {sorted(sched_args)}")
        else:
            schedule = Schedule(**sched_args)
        return cls(schedule=schedule, **{k: options.pop(k) for k in list(options) if k in own})

    @classmethod
    def names(cls) -> set[str]:
        """Every option name this class accepts (``schedule`` or its fields)."""
        return {f.name for f in fields(cls)} | {f.name for f in fields(Schedule)}


@dataclass
class LoopResult:
    """Raw output of algorithm M: one row per configuration (m + 1 rows for m steps)."""

    q: Array
    poses: Array
    segment: NDArray[np.intp]
    d: Array  # distance to the row's waypoint (Eq. 3.7)
    phi: Array  # quaternion distance to the row's waypoint (Eq. 3.8)
    tau: Array  # τ of the step leaving the row (NaN on the last row)
    beta: Array  # β of the step leaving the row (NaN on the last row)
    status: Status
    message: str
    compute_time: float  # seconds, planning only
    escapes: list[tuple[int, int]] = field(default_factory=list)  # (first, last) rows of each escape
    escape_time: float = 0.0  # seconds of compute_time spent in escapes


def run(
    robot: Robot,
    start: Array,
    waypoints: list[Array],
    rule: StepRule,
    options: LoopOptions,
    on_step: Callable[[int], None] | None = None,
    stops: Collection[int] = (),
    tolerances: Sequence[float] = (),
) -> LoopResult:
    """Run algorithm M from ``start`` through ``waypoints`` with ``rule`` (and its ``escape``, if any).

    The switch after every waypoint not in ``stops`` (where the robot comes to rest: the pick and
    place waypoints) is a via point's, blended over ``options.via_steps`` steps
    (:class:`qpmp.planners.via.ViaPass`). A waypoint is reached within its position tolerance,
    ``tolerances[k]`` (``options.tol_d`` for every waypoint when none are given), and
    ``options.tol_phi``."""
    t0 = time.perf_counter()
    escape = getattr(rule, "escape", None)
    q = np.array(start, dtype=float)
    rows_q: list[Array] = []
    rows_pose: list[Array] = []
    rows_seg: list[int] = []
    rows_d: list[float] = []
    rows_phi: list[float] = []
    rows_tau: list[float] = []
    rows_beta: list[float] = []
    escapes: list[tuple[int, int]] = []
    escape_time = 0.0
    status, message = Status.SUCCESS, "every waypoint reached"

    def record(q: Array, pose: Array, seg: int, d: float, phi: float) -> None:
        rows_q.append(q.copy())
        rows_pose.append(pose)
        rows_seg.append(seg)
        rows_d.append(d)
        rows_phi.append(phi)

    pose = robot.fk(q)
    if escape is not None:  # every waypoint needs a valid IK solution: say so before the first step
        t_escape = time.perf_counter()
        try:
            escape.check_waypoints()
        except StepFailed as exc:
            status, message = exc.status, str(exc)
            d, phi = ScrewTarget(waypoints[0]).distance(pose)
            record(q, pose, 0, d, phi)
        escape_time += time.perf_counter() - t_escape
    last_request: StepRequest | None = None
    window = options.stall_window
    schedule, tol_phi, max_steps, stall_rtol, dt = (
        options.schedule,
        options.tol_phi,
        options.max_steps,
        options.stall_rtol,
        options.dt,
    )
    toward, tool_frame, step = StepRequest.toward, robot.tool_frame, rule.step
    for seg, W in enumerate(waypoints if status is Status.SUCCESS else []):
        target = ScrewTarget(W)
        via = None
        if seg > 0 and seg - 1 not in stops and options.via_steps > 0 and last_request is not None:
            via = ViaPass(last_request, options.via_steps, options.via_growth)
        best, since_best, q_best = np.inf, 0, q
        d, phi = target.distance(pose)
        if seg == 0:
            record(q, pose, seg, d, phi)
        else:  # the configuration that ended the last segment starts this one
            rows_seg[-1], rows_d[-1], rows_phi[-1] = seg, d, phi
        first = len(rows_q) - 1  # this segment's first row
        steps = 0
        tol_d = tolerances[seg] if tolerances else options.tol_d
        failed: StepFailed | None = None  # the last step's failure, for the escape
        while not (d < tol_d and phi < tol_phi):
            failure: StepFailed | None = None
            error = d + phi
            if failed is not None:  # no step from here: the escape's to mend, as a stall
                failure, failed = failed, None
            elif steps >= max_steps:
                failure = StepFailed(
                    Status.STEP_BUDGET,
                    f"step budget of {max_steps} steps used up (d = {d:.4g} m, φ = {phi:.4g})",
                )
            elif error < best * (1.0 - stall_rtol):
                best, since_best, q_best = error, 0, q
            else:
                since_best += 1
                if since_best >= window and np.abs(q - q_best).max() > options.stall_motion:
                    best, since_best, q_best = error, 0, q  # not stuck: the arm is moving
                elif since_best >= window:
                    binding = getattr(rule, "binding", "")
                    failure = StepFailed(
                        Status.STALLED,
                        f"no progress in {window} steps ({options.stall_time} s) "
                        f"(d = {d:.4g} m, φ = {phi:.4g})" + (f"; binding: {binding}" if binding else ""),
                    )
            if failure is not None:
                if escape is None:
                    status, message = failure.status, f"segment {seg}: {failure}"
                    break
                t_escape = time.perf_counter()
                try:
                    path = escape.escape(np.array(rows_q[first:]), seg, dt, failure, np.array(rows_q[:first]))
                except StepFailed as exc:
                    status, message = exc.status, f"segment {seg}: {exc}"
                    break
                finally:
                    escape_time += time.perf_counter() - t_escape
                keep = first + path.keep
                for rows in (rows_q, rows_pose, rows_seg, rows_d, rows_phi):
                    del rows[keep:]
                del rows_tau[keep - 1 :], rows_beta[keep - 1 :]
                escapes = [(a, min(b, keep - 1)) for a, b in escapes if a < keep]
                for q_next in path.q:
                    rows_tau.append(np.nan)
                    rows_beta.append(np.nan)
                    pose = robot.fk(q_next)
                    d, phi = target.distance(pose)
                    record(q_next, pose, seg, d, phi)
                escapes.append((keep, len(rows_q) - 1))
                q = rows_q[-1].copy()
                pose = rows_pose[-1]
                best, since_best, q_best, steps = np.inf, 0, q, 0
                via = None
                if on_step is not None:
                    on_step(len(rows_q) - 1)
                continue
            tau, beta = schedule(d)
            request = toward(q, pose, target, tau, beta, seg, dt)
            if via is not None:
                request = via.shape(request)
            last_request = request
            try:
                dtheta = step(request)
                q_next = q + dtheta
                pose_next, quat, position = tool_frame(q_next)
                target.see(pose_next, quat, position)
                d_next, phi_next = target.distance(pose_next)
                if d_next != d_next or phi_next != phi_next:  # NaN: the step was not finite
                    raise StepFailed(
                        Status.INFEASIBLE, f"the step rule returned a step that is not finite: {dtheta}"
                    )
            except StepFailed as exc:
                if escape is None:
                    status, message = exc.status, f"segment {seg}: {exc}"
                    break
                failed = exc
                continue
            rows_tau.append(tau)
            rows_beta.append(beta)
            q, pose, d, phi = q_next, pose_next, d_next, phi_next
            record(q, pose, seg, d, phi)
            steps += 1
            if on_step is not None:
                on_step(len(rows_q) - 1)
        if status is not Status.SUCCESS:
            break
    if status is Status.SUCCESS and escapes:
        message += f" ({len(escapes)} escape{'s' if len(escapes) > 1 else ''})"
    rows_tau.append(np.nan)
    rows_beta.append(np.nan)
    return LoopResult(
        q=np.array(rows_q),
        poses=np.array(rows_pose),
        segment=np.array(rows_seg, dtype=np.intp),
        d=np.array(rows_d),
        phi=np.array(rows_phi),
        tau=np.array(rows_tau),
        beta=np.array(rows_beta),
        status=status,
        message=message,
        compute_time=time.perf_counter() - t0,
        escapes=escapes,
        escape_time=escape_time,
    )

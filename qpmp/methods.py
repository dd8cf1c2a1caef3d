"""The registry of planning methods: one entry (name, options class, builder) per step rule.

``qpmp.plan``, the ``qpmp`` command (``plan --help``, ``compare``), ``qpmp bench`` and the figures
read this registry and the options it names; none of them tests method names. A new method is one
:func:`register` call::

    register(Method("mine", "my step rule", MyOptions, build_mine))

with ``build_mine(task, options, loop) -> (rule, recorded)``: ``options`` an instance of ``MyOptions`` (a
frozen dataclass whose fields are the method's options, with :func:`qpmp._options.option` help
texts and a ``record()`` method), ``rule`` an object with ``step(request) -> dtheta`` and
``recorded`` extra JSON-able values to keep with the trajectory. A rule's optional ``ik_time``
(seconds of the build spent on IK) goes to the trajectory's ``ik_time``.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any

import numpy as np

from qpmp._options import option_help
from qpmp._typing import Array
from qpmp.allowed_collisions import adjacent
from qpmp.collision import CollisionChecker
from qpmp.errors import JointError, OptionError, PoseError
from qpmp.planners.bmatrix import DAMPING_CONVENTION, BMatrixOptions, BMatrixStep
from qpmp.planners.escape import OmplEscape, StateValidity
from qpmp.planners.ik import posture_targets
from qpmp.planners.loop import LoopOptions, StepRule
from qpmp.planners.qp import QpOptions, QpStep, default_blocks
from qpmp.task import Task

Builder = Callable[[Task, Any, LoopOptions], tuple[StepRule, dict[str, Any]]]


@dataclass(frozen=True)
class Method:
    """A planning method: algorithm M with one step rule.

    ``bench_variants``: label -> options of other configurations that ``qpmp bench`` times beside
    the default (variants whose options are not available here are skipped).
    """

    name: str
    summary: str
    options: type
    build: Builder
    bench_variants: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def option_names(self) -> set[str]:
        """Every option the method accepts: the loop's and its step rule's."""
        return LoopOptions.names() | {f.name for f in fields(self.options)}

    def parse(self, options: Mapping[str, Any]) -> tuple[LoopOptions, Any]:
        """``options`` as (loop options, rule options); an unknown name is refused with the valid ones."""
        unknown = sorted(set(options) - self.option_names())
        if unknown:
            raise OptionError(
                unknown[0],
                options[unknown[0]],
                f"unknown option for method {self.name!r}; valid: {sorted(self.option_names())}",
            )
        remaining = dict(options)
        loop = LoopOptions.from_options(remaining)
        return loop, self.options(**remaining)

    def help(self) -> list[tuple[str, Any, str]]:
        """``(name, default, help)`` of the step rule's options."""
        return option_help(self.options)


METHODS: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add ``method`` to the registry (its name must be new)."""
    if not isinstance(method, Method):
        raise OptionError("method", method, "expected a qpmp.Method")
    if not isinstance(method.name, str) or not method.name:
        raise OptionError("method.name", method.name, "expected a non-empty string")
    if not is_dataclass(method.options) or not callable(method.build):
        raise OptionError(
            f"method {method.name!r}", method.options, "needs an options dataclass and a build function"
        )
    if method.name in METHODS:
        raise OptionError("method", method.name, "a method of that name is registered already")
    METHODS[method.name] = method
    return method


def get(name: str) -> Method:
    """The registered method ``name``, or an :class:`OptionError` listing the registered ones."""
    if not isinstance(name, str) or name not in METHODS:
        raise OptionError("method", name, f"unknown method; choose one of {sorted(METHODS)}")
    return METHODS[name]


def recorded_options(loop: LoopOptions, rule_options: Any, extra: Mapping[str, Any]) -> dict[str, Any]:
    """What a trajectory keeps of its options (JSON-able)."""
    return {**asdict(loop), **rule_options.record(), **extra, "damping_convention": DAMPING_CONVENTION}


def build_bmatrix(
    task: Task, options: BMatrixOptions, loop: LoopOptions
) -> tuple[BMatrixStep, dict[str, Any]]:
    """The B-matrix step rule for ``task``; a singular start raises."""
    rule = BMatrixStep(task.robot, options)
    rule.check(task.start)  # a singular start is bad input: raise, with the report's remedy
    return rule, {}


class PostureCache:
    """The IK posture targets of the last ``size`` tasks, by what they depend on (:func:`_posture_key`):
    a second plan of one task (another variant in a sweep, a benchmark round, the escape switched
    on or off) reuses them. They are a deterministic function of that key, so plans are the same
    with or without the cache; ``get`` returns copies (an escape replaces a segment's target)."""

    def __init__(self, size: int = 32) -> None:
        self.size = size
        self._entries: collections.OrderedDict[tuple[Any, ...], list[Array | None]] = (
            collections.OrderedDict()
        )
        self.hits = 0
        self._lock = threading.Lock()  # plans in several threads share the cache

    def get(self, key: tuple[Any, ...]) -> list[Array | None] | None:
        """The cached targets for ``key`` (copies), or None."""
        with self._lock:
            found = self._entries.get(key)
            if found is None:
                return None
            self._entries.move_to_end(key)
            self.hits += 1
        return [None if t is None else t.copy() for t in found]

    def put(self, key: tuple[Any, ...], targets: list[Array | None]) -> None:
        """Keep (copies of) ``targets`` for ``key``, dropping the least recently used beyond ``size``."""
        kept = [None if t is None else t.copy() for t in targets]
        with self._lock:
            self._entries[key] = kept
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)

    def clear(self) -> None:
        """Forget every entry."""
        with self._lock:
            self._entries.clear()


POSTURE_CACHE = PostureCache()


def _posture_key(task: Task, options: QpOptions) -> tuple[Any, ...] | None:
    """What the posture targets depend on: the robot's model (:attr:`Robot.fingerprint`: its
    kinematics, limits, collision geoms and allowed collisions, whatever its file or name), start,
    waypoints, obstacles, product and the distances and margin they keep; None (no caching) with
    user constraint blocks, which may judge states in ways a key cannot see."""
    if options.constraints:
        return None
    product = task.product
    return (
        task.robot.fingerprint,
        task.start.tobytes(),
        np.asarray(task.waypoints).tobytes(),
        tuple((b.center.tobytes(), b.size.tobytes()) for b in task.obstacles),
        None if product is None else (product.pick, product.place, product.size),
        options.d_safe,
        options.d_safe_self if options.self_collision else None,
        options.limit_margin,
    )


def build_qp(task: Task, options: QpOptions, loop: LoopOptions) -> tuple[QpStep, dict[str, Any]]:
    """The QP step rule for ``task``: refuses a start in collision (obstacles, own body, self) and
    waypoints inside obstacles, computes the IK posture targets when the options ask for them, and
    attaches the OMPL escape unless ``escape="none"``."""
    robot, product = task.robot, task.product
    checker = CollisionChecker(robot, task.obstacles, product)
    carrying = bool(product and product.carried(0))
    # exact only where the pre-filter allows an overlap (a pair it bounds at 0 or more does not overlap)
    start = checker.distances(task.start, max_distance=0.0, carrying=carrying)
    worst = int(np.argmin(start.distance)) if start.distance.size else -1
    if worst >= 0 and start.distance[worst] < 0.0:
        geom = checker.geoms[start.geom[worst]].name
        raise JointError(
            "start",
            task.start.tolist(),
            f"in collision: {geom} penetrates {task.obstacle_names[start.obstacle[worst]]} "
            f"by {-start.distance[worst]:.4f} m",
        )
    validity = StateValidity(
        robot,
        task.obstacles,
        product,
        options.d_safe,
        options.d_safe_self if options.self_collision else -np.inf,
        options.limit_margin,
        options.constraints,
    )
    own_checker = validity.own  # (the escape's, the IK targets' clearance and the rows')
    own = own_checker.distances(task.start, max_distance=0.0, carrying=carrying)
    if own.distance.size and own.distance.min() < 0.0:
        k = int(np.argmin(own.distance))
        a, b = (own_checker.geoms[int(g)].body_id for g in (own_checker.a[k], own_checker.b[k]))
        hint = (
            "; the two links are adjacent: does the model list its allowed collisions (MJCF "
            "<contact><exclude>, written by qpmp.allowed_collisions.with_contact_section)?"
            if adjacent(robot.model, a, b)
            else ""
        )
        raise JointError(
            "start",
            task.start.tolist(),
            f"in collision with the robot itself: {own_checker.kind[k]} pair {own_checker.pair_names[k]} "
            f"overlaps by {-own.distance[k]:.4f} m{hint}",
        )
    for k, W in enumerate(task.waypoints):
        for b, box in enumerate(task.obstacles):
            if box.contains(W[:3, 3]):
                raise PoseError(
                    f"waypoints[{k}]",
                    W[:3, 3].tolist(),
                    f"the tool point lies inside obstacle {task.obstacle_names[b]}",
                )
    targets, t_ik = None, time.perf_counter()
    if options.wants_posture(robot):
        key = _posture_key(task, options)
        targets = POSTURE_CACHE.get(key) if key is not None else None
        if targets is None:
            near = [
                bool(product and (product.carried(k) or product.carried(k + 1)))
                for k in range(len(task.waypoints))
            ]
            targets = posture_targets(
                robot,
                task.start,
                task.waypoints,
                validity.clear,
                near,
                options.limit_margin,
            )
            if key is not None:
                POSTURE_CACHE.put(key, targets)
    ik_time = time.perf_counter() - t_ik
    blocks = default_blocks(robot, task.obstacles, options, product, own_checker)
    rule = QpStep(robot, blocks, options, targets)
    rule.ik_time = ik_time
    recorded = {"posture_targets": [None if t is None else t.tolist() for t in targets] if targets else None}
    if options.escape == "ompl":
        rule.escape = OmplEscape(
            robot,
            task.waypoints,
            validity,
            options.escape_settings(loop.schedule.near_distance, loop.tol_d, loop.tol_phi),
            product,
            rule.objective.posture,
            [b.label for b in options.constraints if not callable(getattr(b, "valid", None))],
        )
    return rule, recorded


register(Method("bmatrix", "the report's update Δθ = β B(Θ) Δγ (algorithm M)", BMatrixOptions, build_bmatrix))
register(
    Method(
        "qp",
        "a QP step: joint position and velocity limits, FCL collision rows, user constraint blocks",
        QpOptions,
        build_qp,
        bench_variants={
            "persistent OSQP every step": {"fast_path": False},
            "qpsolvers osqp every step": {"fast_path": False, "solver": "qpsolvers:osqp"},
            "qpsolvers daqp every step": {"fast_path": False, "solver": "daqp"},
            "qpsolvers proxqp every step": {"fast_path": False, "solver": "proxqp"},
        },
    )
)

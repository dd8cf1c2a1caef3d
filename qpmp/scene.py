"""Obstacles and the report's workbench, and a MuJoCo model of a robot placed in a scene.

Obstacles are axis-aligned boxes given by their centre and full extents (metres).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from qpmp._options import is_number
from qpmp._typing import Array
from qpmp.errors import InputError, ModelError, ObstacleError, OptionError
from qpmp.robot import Robot, check_robot

# The report's Table 1.2: (width, length, height) of the bottom, middle and top block, metres.
WORKBENCH_BLOCKS = ((0.35, 0.35, 0.3), (0.3, 0.3, 0.1), (0.2, 0.2, 0.1))

OBSTACLE_GROUP = 4


@dataclass(frozen=True, eq=False)
class Box:
    """An axis-aligned box obstacle: ``center`` (x, y, z) and ``size`` = full extents (x, y, z)."""

    center: Array
    size: Array
    name: str = ""

    def __init__(self, center: ArrayLike, size: ArrayLike, name: str = "") -> None:
        if not isinstance(name, str):
            raise ObstacleError("obstacle.name", name, "expected a string")
        label = f"obstacle {name!r}" if name else "obstacle"
        c = _vector3(center, f"{label}.center")
        s = _vector3(size, f"{label}.size")
        if np.any(s <= 0.0):
            raise ObstacleError(f"{label}.size", size, "every extent must be positive")
        c.setflags(write=False)
        s.setflags(write=False)
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "size", s)
        object.__setattr__(self, "name", name)

    @property
    def half(self) -> Array:
        """Half extents."""
        return self.size / 2.0

    @property
    def lower(self) -> Array:
        """Lowest corner."""
        return self.center - self.half

    @property
    def upper(self) -> Array:
        """Highest corner."""
        return self.center + self.half

    def contains(self, point: ArrayLike, margin: float = 0.0) -> bool:
        """True when ``point`` lies inside the box grown by ``margin`` (m; a negative one shrinks it)."""
        p = _vector3(point, "point", InputError)
        if not is_number(margin) or not np.isfinite(margin):
            raise OptionError("margin", margin, "expected a finite number of metres")
        return bool(np.all(np.abs(p - self.center) <= self.half + margin))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Box):
            return NotImplemented
        return (
            bool(np.array_equal(self.center, other.center))
            and bool(np.array_equal(self.size, other.size))
            and self.name == other.name
        )

    def __hash__(self) -> int:
        return hash((tuple(self.center), tuple(self.size), self.name))

    def __repr__(self) -> str:
        return f"Box(center={self.center.tolist()}, size={self.size.tolist()}, name={self.name!r})"


def _vector3(value: ArrayLike, field: str, error: type[InputError] = ObstacleError) -> Array:
    """``value`` as three finite floats (a new array), or an ``error`` naming ``field``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(field, value, "expected three numbers") from exc
    if arr.shape != (3,):
        raise error(field, value, "expected three numbers")
    if not np.all(np.isfinite(arr)):
        raise error(field, value, "values must be finite")
    return arr


@dataclass(frozen=True)
class Product:
    """The carried product: a box held at the tool from the ``pick`` waypoint to the ``place`` one.

    ``size`` is the full extents; the box sits just beyond the tool point along the tool's approach
    (y) axis, its centre at ``(0, size_y / 2, 0)`` in the tool frame. It is carried on segments
    ``pick + 1 … place`` (after reaching the pick waypoint, until reaching the place waypoint).
    """

    pick: int
    place: int
    size: tuple[float, float, float] = (0.06, 0.06, 0.06)

    def __post_init__(self) -> None:
        size = _vector3(self.size, "product.size")
        if np.any(size <= 0.0):
            raise ObstacleError("product.size", self.size, "every extent must be positive")
        object.__setattr__(self, "size", tuple(float(v) for v in size))
        if not (isinstance(self.pick, int) and isinstance(self.place, int) and 0 <= self.pick < self.place):
            raise ObstacleError("product", (self.pick, self.place), "needs waypoint indices pick < place")

    @functools.cached_property
    def offset(self) -> Array:
        """Centre of the box in the tool frame (read-only: the collision checks read it every step)."""
        offset = np.array([0.0, self.size[1] / 2.0, 0.0])
        offset.flags.writeable = False
        return offset

    def up_axis(self, waypoints: Sequence[Array]) -> Array:
        """The product's up axis in the tool frame: world z at the pick waypoint, where it rests on
        a horizontal line (``R_pickᵀ ẑ``). Its tilt is the angle between this axis, turned into the
        world, and world z."""
        return np.asarray(waypoints[self.pick])[:3, :3].T @ np.array([0.0, 0.0, 1.0])

    def carried(self, segment: int | NDArray[np.intp]) -> NDArray[np.bool_]:
        """Whether the product is held while approaching waypoint ``segment`` (elementwise)."""
        seg = np.asarray(segment)
        return np.asarray((seg > self.pick) & (seg <= self.place))

    def carried_on(self, segment: int) -> bool:
        """:meth:`carried` for one segment, as a Python bool (the planners ask at every step)."""
        return bool(self.pick < segment <= self.place)


def workbench(base_center: ArrayLike = (0.0, 0.5, 0.0)) -> list[Box]:
    """The report's three stacked blocks (Table 1.2), the bottom one's base centred at ``base_center``."""
    base = _vector3(base_center, "workbench.base_center")
    boxes = []
    z = base[2]
    for label, (width, length, height) in zip(("bottom", "middle", "top"), WORKBENCH_BLOCKS, strict=True):
        centre = (base[0], base[1], z + height / 2)
        boxes.append(Box(center=centre, size=(width, length, height), name=f"workbench_{label}"))
        z += height
    return boxes


PRODUCT_GEOM = "product"


def scene_model(
    robot: Robot, obstacles: Sequence[Box], product: Product | None = None
) -> tuple[mujoco.MjModel, list[int]]:
    """The robot's MJCF with every obstacle added as a static box geom (group 4).

    With a ``product``, a box geom named ``"product"`` (group 5) is attached to the tool's body at
    the product's pose. Returns the compiled model and the geom id of each obstacle, in order.
    Used for MuJoCo's own distance queries and for rendering.
    """
    spec, names = scene_spec(robot, obstacles, product)
    model = spec.compile()
    return model, [model.geom(name).id for name in names]


def check_boxes(obstacles: object, field: str = "obstacles") -> list[Box]:
    """``obstacles`` as a list of :class:`Box`, or an :class:`ObstacleError` naming ``field``."""
    if isinstance(obstacles, (str, bytes, Box)) or not isinstance(obstacles, Iterable):
        raise ObstacleError(field, obstacles, "expected a sequence of qpmp.Box (empty for none)")
    boxes = list(obstacles)
    for k, box in enumerate(boxes):
        if not isinstance(box, Box):
            raise ObstacleError(f"{field}[{k}]", box, "expected a qpmp.Box")
    return boxes


def obstacle_names(obstacles: Sequence[Box]) -> list[str]:
    """Each obstacle's name, ``obstacle{k}`` for an unnamed one (the one place these defaults live)."""
    return [box.name or f"obstacle{k}" for k, box in enumerate(obstacles)]


def scene_spec(
    robot: Robot, obstacles: Sequence[Box], product: Product | None = None
) -> tuple[mujoco.MjSpec, list[str]]:
    """The uncompiled :func:`scene_model` (an ``MjSpec``) and the obstacles' geom names."""
    check_robot(robot)
    obstacles = check_boxes(obstacles)
    if robot.path is not None:
        spec = mujoco.MjSpec.from_file(str(robot.path))
    elif robot.xml is not None:
        spec = mujoco.MjSpec.from_string(robot.xml)
    else:
        raise ModelError(
            "robot",
            robot.name,
            "a scene model needs the robot's MJCF: load it from a file (Robot.load) or from its "
            "text (Robot.from_xml), not from a compiled model",
        )
    names = []
    for k, box in enumerate(obstacles):
        name = f"obstacle{k}_{box.name}" if box.name else f"obstacle{k}"
        spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=box.center.tolist(),
            size=box.half.tolist(),
            group=OBSTACLE_GROUP,
            contype=0,
            conaffinity=0,
            rgba=[0.55, 0.45, 0.3, 1.0],
        )
        names.append(name)
    if product is not None:
        tool = robot.model.site("tool")
        body = spec.body(robot.model.body(int(tool.bodyid[0])).name)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, tool.quat)
        body.add_geom(
            name=PRODUCT_GEOM,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(tool.pos + R.reshape(3, 3) @ product.offset).tolist(),
            quat=tool.quat.tolist(),
            size=(np.array(product.size) / 2).tolist(),
            group=OBSTACLE_GROUP + 1,
            contype=0,
            conaffinity=0,
            rgba=[0.2, 0.5, 0.9, 1.0],
        )
    return spec, names

"""qpmp: pick-and-place motion planning for 6- and 7-DOF arms.

Dual-quaternion ScLERP targets (``qpmp.dualquat``), robots as MuJoCo models (``Robot``), box
obstacles and FCL distances (``Box``, ``CollisionChecker``) and tasks read from TOML (``Task``).
"""

from qpmp import dualquat
from qpmp.collision import CollisionChecker, Distances
from qpmp.errors import (
    InputError,
    JointError,
    ModelError,
    ObstacleError,
    OptionError,
    PoseError,
    QpmpError,
    RobotNotFoundError,
    TaskFileError,
)
from qpmp.robot import CollisionGeom, Robot
from qpmp.scene import Box, scene_model, workbench
from qpmp.task import Task

__version__ = "0.1.0"

__all__ = [
    "Box",
    "CollisionChecker",
    "CollisionGeom",
    "Distances",
    "InputError",
    "JointError",
    "ModelError",
    "ObstacleError",
    "OptionError",
    "PoseError",
    "QpmpError",
    "Robot",
    "RobotNotFoundError",
    "Task",
    "TaskFileError",
    "__version__",
    "dualquat",
    "scene_model",
    "workbench",
]

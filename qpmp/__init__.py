"""qpmp: pick-and-place motion planning for 6- and 7-DOF arms.

Dual-quaternion ScLERP targets (``qpmp.dualquat``), robots as MuJoCo models (``Robot``), box
obstacles and FCL distances (``Box``, ``CollisionChecker``), tasks read from TOML (``Task``),
algorithm M with a registered step rule (``plan`` -> ``Trajectory``; ``METHODS``), the QP's
constraint blocks (``RowBlock``, ``BoundBlock``) and an independent evaluation (``evaluate`` ->
``Report``).
"""

from qpmp._gl import choose_backend

choose_backend()  # before anything imports mujoco: offscreen rendering needs the backend chosen

from qpmp import dualquat
from qpmp.collision import CollisionChecker, Distances
from qpmp.errors import (
    ConstraintError,
    InputError,
    JointError,
    ModelError,
    ObstacleError,
    OptionError,
    PoseError,
    QpmpError,
    RenderError,
    RobotNotFoundError,
    TaskFileError,
)
from qpmp.evaluate import Report, evaluate
from qpmp.execute import Execution, execute
from qpmp.methods import METHODS, Method, register
from qpmp.planners import Schedule, SingularityError, Status, StepFailed, StepRequest
from qpmp.planners.blocks import BoundBlock, RowBlock
from qpmp.planning import plan
from qpmp.retime import RetimeError, retime
from qpmp.robot import CollisionGeom, Robot
from qpmp.scene import Box, Product, scene_model, workbench
from qpmp.sweeps import SweepSpec, sweep
from qpmp.task import Task
from qpmp.trajectory import Trajectory

__version__ = "0.1.0"

__all__ = [
    "METHODS",
    "BoundBlock",
    "Box",
    "CollisionChecker",
    "CollisionGeom",
    "ConstraintError",
    "Distances",
    "Execution",
    "InputError",
    "JointError",
    "Method",
    "ModelError",
    "ObstacleError",
    "OptionError",
    "PoseError",
    "Product",
    "QpmpError",
    "RenderError",
    "Report",
    "RetimeError",
    "Robot",
    "RobotNotFoundError",
    "RowBlock",
    "Schedule",
    "SingularityError",
    "Status",
    "StepFailed",
    "StepRequest",
    "SweepSpec",
    "Task",
    "TaskFileError",
    "Trajectory",
    "__version__",
    "dualquat",
    "evaluate",
    "execute",
    "plan",
    "register",
    "retime",
    "scene_model",
    "sweep",
    "workbench",
]

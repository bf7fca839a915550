"""Task library: each task turns a reference into one weighted least-squares term on qdd."""

from controllers.tasks.base import Task, TaskTerm
from controllers.tasks.com import CoMTask
from controllers.tasks.dcm import DCMTask
from controllers.tasks.frame import FrameTask
from controllers.tasks.momentum import AngularMomentumTask
from controllers.tasks.orientation import OrientationTask
from controllers.tasks.posture import PostureTask

__all__ = [
    "AngularMomentumTask",
    "CoMTask",
    "DCMTask",
    "FrameTask",
    "OrientationTask",
    "PostureTask",
    "Task",
    "TaskTerm",
]

"""Whole-body control of the Unitree G1 23-DOF: Pinocchio model, tasks, QP, gait (no mujoco, no gymnasium).

The names below are imported lazily, so that the pure subpackages (``controllers.gait``, ``controllers.expert``)
can be used without loading Pinocchio.
"""

import importlib

_EXPORTS = {
    "G1WholeBodyModel": "controllers.robot_model",
    "QPConfig": "controllers.qp",
    "RobotState": "controllers.state",
    "TaskGains": "controllers.wbc",
    "WbcConfig": "controllers.wbc",
    "WbcSolution": "controllers.qp",
    "WholeBodyController": "controllers.wbc",
    "WholeBodyQP": "controllers.qp",
    "contact_frame_names": "controllers.robot_description",
    "sole_frame_name": "controllers.robot_description",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'controllers' has no attribute {name!r}")

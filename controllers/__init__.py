"""Whole-body control of the Unitree G1 23-DOF: Pinocchio model, tasks, QP, gait (no mujoco, no gymnasium)."""

from controllers.qp import QPConfig, WbcSolution, WholeBodyQP
from controllers.robot_description import contact_frame_names, sole_frame_name
from controllers.robot_model import G1WholeBodyModel
from controllers.state import RobotState
from controllers.wbc import TaskGains, WbcConfig, WholeBodyController

__all__ = [
    "G1WholeBodyModel",
    "QPConfig",
    "RobotState",
    "TaskGains",
    "WbcConfig",
    "WbcSolution",
    "WholeBodyController",
    "WholeBodyQP",
    "contact_frame_names",
    "sole_frame_name",
]

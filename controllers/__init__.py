"""Whole-body control of the Unitree G1 23-DOF: Pinocchio model, tasks, QP. Imports neither mujoco nor gymnasium."""

from controllers.robot_description import contact_frame_names, sole_frame_name
from controllers.robot_model import G1WholeBodyModel
from controllers.state import RobotState

__all__ = ["G1WholeBodyModel", "RobotState", "contact_frame_names", "sole_frame_name"]

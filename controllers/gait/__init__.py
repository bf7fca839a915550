"""Gait generation (pure numpy): footsteps, ZMP preview control of the LIPM, swing feet, contact schedule."""

from controllers.gait.footsteps import Footstep, FootstepConfig, Pose2D, midpoint, plan_footsteps
from controllers.gait.pattern import FootState, GaitConfig, GaitSample, WalkingPattern
from controllers.gait.preview import PreviewController, PreviewResult
from controllers.gait.swing import SwingTrajectory

__all__ = [
    "FootState",
    "Footstep",
    "FootstepConfig",
    "GaitConfig",
    "GaitSample",
    "Pose2D",
    "PreviewController",
    "PreviewResult",
    "SwingTrajectory",
    "WalkingPattern",
    "midpoint",
    "plan_footsteps",
]

"""Planar frames on the floor: yaw rotations, points to and from a planar frame, and the robot's two planar frames
(the pelvis, the frame of walking-frame hand commands; the feet midpoint, the frame of walking goals).

A planar frame is a :class:`~controllers.gait.Pose2D` ``(x, y, yaw)``: its axes are the world's turned by ``yaw``
about z, its origin ``(x, y, 0)``; heights stay absolute (a point's z is the same in the world and in the frame).

Pure numpy: the functions that take a robot only read its frame placements (``robot.placement``), so the state
machine, which uses the point transforms, stays free of the rigid-body library.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.gait.footsteps import Pose2D, midpoint
from controllers.robot_description import FEET, sole_frame_name

__all__ = ["feet_midpoint", "from_frame", "heading", "pelvis_frame", "planar_pose", "rz", "to_frame"]


def rz(yaw: float) -> NDArray[np.float64]:
    """Rotation (3, 3) by ``yaw`` (rad) about the world z axis."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def heading(R: NDArray[np.float64]) -> float:
    """Yaw (rad) of a rotation matrix: the angle of its x axis projected on the floor, ``atan2(R10, R00)`` (the
    same angle as Pinocchio's roll-pitch-yaw yaw, to the last bit or two)."""
    return math.atan2(R[1, 0], R[0, 0])


def planar_pose(T: Any) -> Pose2D:
    """The floor frame of a pose with ``.translation`` (3,) and ``.rotation`` (3, 3): its xy and heading."""
    return Pose2D(float(T.translation[0]), float(T.translation[1]), heading(T.rotation))


def to_frame(frame: Pose2D, p_world: ArrayLike) -> NDArray[np.float64]:
    """World point ``p_world`` (3,) in the planar ``frame`` (xy rotated and shifted; z kept)."""
    dx, dy, _ = frame.relative(Pose2D(p_world[0], p_world[1], frame.yaw))
    return np.array([dx, dy, p_world[2]])


def from_frame(frame: Pose2D, p: NDArray[np.float64]) -> NDArray[np.float64]:
    """A point (3,) of the planar ``frame`` in the world: the inverse of :func:`to_frame`."""
    return np.array([frame.x, frame.y, 0.0]) + rz(frame.yaw) @ p


def pelvis_frame(robot: Any) -> Pose2D:
    """The pelvis on the floor (xy and heading) at the robot model's present state: the frame of walking-frame
    hand commands, so that what the hand holds while walking is held relative to the body."""
    return planar_pose(robot.placement(robot.frame_id("pelvis")))


def feet_midpoint(robot: Any) -> Pose2D:
    """Mid-point and mean heading of the soles at the robot model's present state: where the robot stands."""
    return midpoint(*(planar_pose(robot.placement(robot.frame_id(sole_frame_name(foot)))) for foot in FEET))

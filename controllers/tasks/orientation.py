"""Orientation task (3) of a frame, e.g. the pelvis or torso: e = log3(R_ref R^T) in world axes."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from controllers.robot_model import G1WholeBodyModel
from controllers.tasks.base import Task

__all__ = ["OrientationTask"]

_I3 = np.eye(3)


class OrientationTask(Task):
    """Track a world orientation (3x3 rotation) of ``frame`` with angular velocity/acceleration feed-forward."""

    def __init__(
        self,
        frame: str,
        *,
        kp: ArrayLike = 100.0,
        kd: ArrayLike | None = None,
        weight: ArrayLike = 10.0,
        name: str | None = None,
    ) -> None:
        super().__init__(name=name or f"{frame}_orientation", dim=3, kp=kp, kd=kd, weight=weight)
        self.frame = frame
        self.rotation_ref = np.eye(3)

    def set_reference(
        self,
        rotation: NDArray[np.float64],
        angular_velocity: ArrayLike | None = None,
        angular_acceleration: ArrayLike | None = None,
        *,
        check: bool = True,
    ) -> None:
        """World rotation (3, 3), angular velocity and acceleration (3,); ``check=False``: no checks, no copies."""
        if not check:
            self.rotation_ref = rotation
            self._set_feedforward(angular_velocity, angular_acceleration, check=False)
            return
        R = np.array(rotation, dtype=float)
        if R.shape != (3, 3) or not np.isfinite(R).all() or np.abs(R.T @ R - _I3).max() > 1e-6:
            raise ValueError(f"{self.name}: reference must be a 3x3 rotation matrix")
        self.rotation_ref = R
        self._set_feedforward(angular_velocity, angular_acceleration)

    def error_terms(self, robot: G1WholeBodyModel):
        fid = robot.frame_id(self.frame)
        J = robot.jacobian_lwa(fid)[3:]
        e = pin.log3(self.rotation_ref @ robot.placement(fid).rotation.T)
        e_dot = self._ref_vel - J @ robot.v
        return e, e_dot, J, robot.drift_lwa(fid)[3:]

    def add_rows(self, core, robot: G1WholeBodyModel) -> None:
        fid = robot.frame_id(self.frame)
        core.add_orientation(robot.placement(fid).rotation, robot.jacobian_lwa(fid), robot.drift_lwa(fid),
                             self.rotation_ref, self._ref_vel, self._ref_acc, self.kp, self.kd, self.weights)

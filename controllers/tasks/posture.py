"""Posture task (23): e = q_ref - q over the actuated joints, J = S (selection), no drift."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from controllers.robot_model import G1WholeBodyModel
from controllers.tasks.base import Task

__all__ = ["PostureTask"]


class PostureTask(Task):
    """Regularise the joint configuration towards ``q_ref`` (na,): keeps the null space from drifting."""

    def __init__(
        self,
        na: int,
        *,
        kp: ArrayLike = 20.0,
        kd: ArrayLike | None = None,
        weight: ArrayLike = 1.0,
        name: str = "posture",
    ) -> None:
        super().__init__(name=name, dim=na, kp=kp, kd=kd, weight=weight)
        self.joints_ref = np.zeros(na)
        self._drift = np.zeros(na)

    def set_reference(
        self, joints: ArrayLike, velocity: ArrayLike | None = None, acceleration: ArrayLike | None = None, *,
        check: bool = True,
    ) -> None:
        """Joint positions, velocities, accelerations (na,); ``check=False``: no checks, no copies."""
        self.joints_ref = self._vector("joints", joints, self.dim) if check else joints
        self._set_feedforward(velocity, acceleration, check)

    def error_terms(self, robot: G1WholeBodyModel):
        q, v = robot.q, robot.v
        e = self.joints_ref - q[7:]
        e_dot = self._ref_vel - v[6:]
        return e, e_dot, robot.S, self._drift

    def add_rows(self, core, robot: G1WholeBodyModel) -> None:
        core.add_posture(self.joints_ref, self._ref_vel, self._ref_acc, self.kp, self.kd, self.weights)

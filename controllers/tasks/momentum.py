"""Angular momentum task (3): damp the centroidal angular momentum L = A_G[3:] v (world axes, about the CoM).

``L_dot_des = L_dot_ref + kd (L_ref - L)``, with ``J = A_G[3:]`` and drift ``(A_G_dot v)[3:]``; there is no
position error (kp is 0). Penalising L keeps the QP from balancing with the arms and torso when the feet can do
it, at a weight that says how much it may.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from controllers.robot_model import G1WholeBodyModel
from controllers.tasks.base import Task

__all__ = ["AngularMomentumTask"]


class AngularMomentumTask(Task):
    def __init__(self, *, kd: ArrayLike = 10.0, weight: ArrayLike = 1.0, name: str = "angular_momentum") -> None:
        super().__init__(name=name, dim=3, kp=0.0, kd=kd, weight=weight)
        self.momentum_ref = np.zeros(3)
        self._zero = np.zeros(3)

    def set_reference(self, momentum: ArrayLike, rate: ArrayLike | None = None) -> None:
        """Angular momentum (kg m^2/s) and its rate, world axes, about the CoM."""
        self.momentum_ref = self._vector("momentum", momentum, 3)
        self._set_feedforward(None, rate)

    def error_terms(self, robot: G1WholeBodyModel):
        Ag, dAg = robot.centroidal_map()
        J = Ag[3:]
        return self._zero, self.momentum_ref - J @ robot.v, J, (dAg @ robot.v)[3:]

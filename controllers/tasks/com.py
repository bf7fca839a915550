"""Centre-of-mass task (3): e = c_ref (+ offset) - c, J = J_com (world axes)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.robot_model import G1WholeBodyModel
from controllers.tasks.base import Task

__all__ = ["CoMTask"]


class CoMTask(Task):
    """Track a CoM position (m, world) with velocity and acceleration feed-forward."""

    def __init__(
        self, *, kp: ArrayLike = 100.0, kd: ArrayLike | None = None, weight: ArrayLike = 1000.0, name: str = "com"
    ) -> None:
        super().__init__(name=name, dim=3, kp=kp, kd=kd, weight=weight)
        self.position_ref = np.zeros(3)
        #: Added to the reference when set (e.g. a policy's residual); None leaves the reference as it is.
        self.offset: NDArray[np.float64] | None = None

    def set_offset(self, offset: ArrayLike | None) -> None:
        """A shift (m, world) of the tracked position on top of the reference; ``None`` for none."""
        self.offset = None if offset is None else self._vector("offset", offset, 3)

    def set_reference(
        self, position: ArrayLike, velocity: ArrayLike | None = None, acceleration: ArrayLike | None = None, *,
        check: bool = True,
    ) -> None:
        """Position, velocity, acceleration (3,) in the world; ``check=False``: no checks, no copies."""
        self.position_ref = self._vector("position", position, 3) if check else position
        self._set_feedforward(velocity, acceleration, check)

    def error_terms(self, robot: G1WholeBodyModel):
        d = robot.data
        J = d.Jcom
        ref = self.position_ref if self.offset is None else self.position_ref + self.offset
        e = ref - d.com[0]
        e_dot = self._ref_vel - d.vcom[0]
        return e, e_dot, J, d.acom[0]

    def add_rows(self, core, robot: G1WholeBodyModel) -> None:
        d = robot.data
        ref = self.position_ref if self.offset is None else self.position_ref + self.offset
        core.add_com(d.com[0], d.vcom[0], d.acom[0], d.Jcom, ref, self._ref_vel, self._ref_acc, self.kp, self.kd,
                     self.weights)

    def current(self, robot: G1WholeBodyModel) -> NDArray[np.float64]:
        return robot.com(robot.q)

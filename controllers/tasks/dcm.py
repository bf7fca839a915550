"""CoM task driven by divergent-component-of-motion (DCM) feedback on the linear inverted pendulum.

With ``omega = sqrt(g / z_c)``, the DCM ``xi = c + c_dot / omega`` obeys ``xi_dot = omega (xi - p)`` for ZMP ``p``.
The commanded ZMP is the planned one plus DCM feedback, kept inside the support polygon (shrunk by a margin):

    p_cmd = clamp(p_ref + k (xi - xi_ref)),     c_ddot_xy = omega^2 (c_xy - p_cmd)

so the horizontal CoM acceleration asked of the QP is always one the feet can produce through their centre of
pressure alone (no arm or torso swinging needed); ``k > 1`` makes the DCM error decay at ``omega (k - 1)``. The
height keeps a PD law on the reference.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.gait.support import clamp_into
from controllers.robot_model import G1WholeBodyModel
from controllers.tasks.base import Task, TaskTerm
from controllers.tasks.com import CoMTask

__all__ = ["DCMTask"]


class DCMTask(CoMTask):
    def __init__(
        self,
        *,
        com_height_m: float,
        gravity: float = 9.81,
        dcm_gain: float = 2.0,
        kp_z: float = 100.0,
        weight: ArrayLike = 1000.0,
        margin_m: float = 0.01,
        name: str = "com",
    ) -> None:
        super().__init__(kp=[0.0, 0.0, kp_z], weight=weight, name=name)
        if not (math.isfinite(dcm_gain) and dcm_gain > 1.0):
            raise ValueError(f"dcm_gain must be finite and > 1, got {dcm_gain}")
        self.omega = math.sqrt(gravity / com_height_m)
        self.dcm_gain, self.margin_m = dcm_gain, margin_m
        self.zmp_ref = np.zeros(2)
        self.support = np.zeros((0, 2))
        self.zmp_cmd = np.zeros(2)

    def set_plan(
        self,
        com: ArrayLike,
        com_vel: ArrayLike,
        com_acc: ArrayLike,
        zmp: ArrayLike,
        support_polygon: NDArray[np.float64],
    ) -> None:
        """The plan at this tick: CoM reference (with feed-forward), planned ZMP (2,), support polygon (k, 2)."""
        self.set_reference(com, com_vel, com_acc)
        self.zmp_ref = self._vector("zmp", zmp, 2)
        self.support = np.asarray(support_polygon, dtype=float)

    def compute(self, robot: G1WholeBodyModel) -> TaskTerm:
        d = robot.data
        c, c_dot = d.com[0], d.vcom[0]
        e = self.position_ref - c
        xi = c[:2] + c_dot[:2] / self.omega
        xi_ref = self.position_ref[:2] + self._ref_vel[:2] / self.omega
        p_cmd = self.zmp_ref + self.dcm_gain * (xi - xi_ref)
        self.zmp_cmd = clamp_into(p_cmd, self.support, self.margin_m) if len(self.support) >= 3 else p_cmd
        a_des = np.empty(3)
        a_des[:2] = self.omega**2 * (c[:2] - self.zmp_cmd)
        a_des[2] = self._ref_acc[2] + self.kp[2] * e[2] + self.kd[2] * (self._ref_vel[2] - c_dot[2])
        return TaskTerm(self.name, d.Jcom, a_des - d.acom[0], self.weights, e)

    add_rows = Task.add_rows  # its own compute (not the CoM task's rows)

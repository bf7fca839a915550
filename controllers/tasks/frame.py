"""SE(3) frame task (6) for feet and hands.

Error, in world axes: ``e = [p_ref - p; log3(R_ref R^T)]``, the logarithm on R^3 x SO(3). Translation and
rotation are decoupled (unlike the coupled ``log6`` of SE(3)), so per-axis weights mean what they say: a hand
task with weights ``[w, w, w, 0, 0, 0]`` is a pure position task. For small errors the two logs agree.
Jacobian and drift are Pinocchio's ``LOCAL_WORLD_ALIGNED`` ones, rows ``[linear; angular]``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from controllers.robot_model import G1WholeBodyModel
from controllers.tasks.base import Task

__all__ = ["FrameTask"]


class FrameTask(Task):
    """Track the pose of frame ``frame`` (a ``pin.SE3`` reference) with twist/acceleration feed-forward."""

    def __init__(
        self,
        frame: str,
        *,
        kp: ArrayLike = 100.0,
        kd: ArrayLike | None = None,
        weight: ArrayLike = 100.0,
        name: str | None = None,
    ) -> None:
        super().__init__(name=name or frame, dim=6, kp=kp, kd=kd, weight=weight)
        self.frame = frame
        self.pose_ref = pin.SE3.Identity()
        #: Added to the reference's translation (e.g. a policy's residual); None leaves the reference as it is.
        self.offset: NDArray[np.float64] | None = None

    def set_offset(self, offset: ArrayLike | None) -> None:
        """A shift (m, world) of the tracked position on top of the reference; ``None`` for none."""
        self.offset = None if offset is None else self._vector("offset", offset, 3)

    def set_reference(
        self, pose: pin.SE3, velocity: ArrayLike | None = None, acceleration: ArrayLike | None = None, *,
        check: bool = True,
    ) -> None:
        """Pose in the world; velocity ``[p_dot; omega]`` and acceleration in world axes (6,). ``check=False``:
        the per-tick path (module :mod:`controllers.tasks.base`): no checks, no copies."""
        if not check:
            self.pose_ref = pose
            self._set_feedforward(velocity, acceleration, check=False)
            return
        if not isinstance(pose, pin.SE3):
            raise ValueError(f"{self.name}: reference pose must be a pinocchio.SE3, got {type(pose).__name__}")
        if not (np.isfinite(pose.translation).all() and np.isfinite(pose.rotation).all()):
            raise ValueError(f"{self.name}: reference pose must be finite")
        self.pose_ref = pin.SE3(pose)
        self._set_feedforward(velocity, acceleration)

    def error_terms(self, robot: G1WholeBodyModel):
        fid = robot.frame_id(self.frame)
        T = robot.placement(fid)
        J = robot.jacobian_lwa(fid)
        e = np.empty(6)
        e[:3] = self.pose_ref.translation - T.translation
        if self.offset is not None:
            e[:3] += self.offset
        e[3:] = pin.log3(self.pose_ref.rotation @ T.rotation.T)
        e_dot = self._ref_vel - J @ robot.v
        return e, e_dot, J, robot.drift_lwa(fid)

    def add_rows(self, core, robot: G1WholeBodyModel) -> None:
        fid = robot.frame_id(self.frame)
        T, ref = robot.placement(fid), self.pose_ref
        p_ref = ref.translation if self.offset is None else ref.translation + self.offset
        core.add_frame(T.translation, T.rotation, robot.jacobian_lwa(fid), robot.drift_lwa(fid), p_ref, ref.rotation,
                       self._ref_vel, self._ref_acc, self.kp, self.kd, self.weights)

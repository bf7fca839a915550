"""Drives the whole-body controller from a walking pattern: CoM, feet, stance, pelvis yaw, per tick.

The stance foot holds its planned footprint (with the controller's stance weight); the swing foot tracks its
trajectory (the feet's weight scaled by ``swing_weight_scale``: 1 by default; a stiffer swing foot makes the QP fight
the stance foot and the CoM for it)
with its contact forces bounded to zero; the CoM follows the preview-control reference (or DCM feedback on it, with
``dcm_gain``); the pelvis stays upright with the feet's mean yaw; the waist and arms get stiffer posture gains. A new
goal is taken at the next step boundary.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.frames import rz
from controllers.gait import GaitConfig, GaitSample, Pose2D, WalkingPattern, midpoint
from controllers.gait.support import convex_hull
from controllers.robot_description import ACTUATED_JOINTS, FEET, foot_contact_points, sole_frame_name, sole_offset
from controllers.tasks import DCMTask
from controllers.wbc import TaskGains, WholeBodyController

__all__ = ["GaitTracker", "sole_pose4"]

#: Posture gains of the waist and arms while walking (the QP's default posture gains are for standing).
UPPER_BODY_WALKING_POSTURE = TaskGains(kp=50.0, weight=10.0)

_SIDE_TO_FOOT = {foot.split("_")[0]: foot for foot in FEET}
_XYZ_YAW = np.array([0, 1, 2, 5])  # where a sole's [x, y, z, yaw] rates go in a frame task's [v; omega]


def sole_pose4(controller: WholeBodyController, side: str) -> NDArray[np.float64]:
    """A sole's present ``[x, y, z, yaw]`` from the controller's model state."""
    robot = controller.robot
    T = robot.placement(robot.frame_id(sole_frame_name(_SIDE_TO_FOOT[side])))
    return np.array([*T.translation, pin.rpy.matrixToRpy(T.rotation)[2]])


class GaitTracker:
    """Owns the current :class:`WalkingPattern` and writes its references into the controller each tick."""

    def __init__(
        self,
        controller: WholeBodyController,
        config: GaitConfig | None = None,
        *,
        swing_weight_scale: float = 1.0,
        dcm_gain: float | None = None,
        upper_body_posture: TaskGains | None = UPPER_BODY_WALKING_POSTURE,
    ) -> None:
        self.controller = controller
        self.config = config or GaitConfig(dt=controller.config.dt)
        self.swing_weight_scale = swing_weight_scale
        self.dcm_gain = dcm_gain
        self.upper_body_posture = upper_body_posture
        self.pattern: WalkingPattern | None = None
        self._pending: WalkingPattern | None = None
        self._last_replan_t = -math.inf
        controller.swing_weight_scale = swing_weight_scale  # the controller weighs the feet by stance
        # sole corners in the sole frame (xy), per side
        self._corners = {foot.split("_")[0]: (foot_contact_points(foot) - sole_offset(foot))[:, :2] for foot in FEET}

    def start(self, t: float, goal: Pose2D) -> WalkingPattern:
        """Plan from the present stance and CoM (at rest) to ``goal``."""
        robot = self.controller.robot
        self.pattern = WalkingPattern(
            self.config,
            sole_pose4(self.controller, "left"),
            sole_pose4(self.controller, "right"),
            robot.com(robot.q),
            goal,
            t0=t,
        )
        self._pending = None
        if self.upper_body_posture is not None:
            self._stiffen_upper_body(self.upper_body_posture)
        if self.dcm_gain is not None and not isinstance(self.controller.com, DCMTask):
            old = self.controller.com
            dcm = DCMTask(
                com_height_m=self.pattern.com_height, dcm_gain=self.dcm_gain, kp_z=float(old.kp[2]), weight=old.weights
            )
            self.controller.replace_task(dcm)
        return self.pattern

    def set_goal(self, t: float, goal: Pose2D) -> float:
        """Replan to ``goal``; returns the time (the next step boundary) from which the new plan applies."""
        if self.pattern is None:
            self.start(t, goal)
            return t
        self._pending = self.pattern.replan(t, goal)
        self._last_replan_t = t
        return self._pending.t0

    def can_replan(self, t: float) -> bool:
        """A walk is on with steps still to lift off, no replan waits for its step boundary, and the last replan is
        at least one step period (single + double support) ago: however often a goal changes, the walk is replanned
        at most once a step, and a walk whose last step is under way ends (no stepping in place after it)."""
        period = self.config.single_support_s + self.config.double_support_s
        return (self.pattern is not None and self._pending is None and self.pattern.steps_ahead(t)
                and t - self._last_replan_t >= period - 1e-9)

    def _stiffen_upper_body(self, gains: TaskGains) -> None:
        """Posture gains of the waist and arms while walking: nothing else holds them, and a soft upper body is
        what the QP would otherwise swing to help the CoM."""
        kp, kd, w = self.controller.posture_gains
        upper = [i for i, name in enumerate(ACTUATED_JOINTS) if not any(k in name for k in ("hip", "knee", "ankle"))]
        kp[upper] = gains.kp
        kd[upper] = 2.0 * np.sqrt(gains.kp) if gains.kd is None else gains.kd
        w[upper] = gains.weight
        self.controller.set_posture_gains(kp, kd, w)

    def support_polygon(self, sample: GaitSample):
        """Hull (k, 2) of the sole corners of the feet the plan has in contact."""
        points = []
        for side, state in sample.feet.items():
            if state.in_contact:
                x, y, _, yaw = state.pose
                points.append(self._corners[side] @ rz(yaw)[:2, :2].T + [x, y])
        return convex_hull(np.vstack(points))

    @property
    def replan_pending(self) -> bool:
        """A replan waits for the next step boundary (:meth:`set_goal`)."""
        return self._pending is not None

    def done(self, t: float) -> bool:
        return self.pattern is not None and self._pending is None and self.pattern.done(t)

    def update(self, t: float) -> GaitSample:
        """Set the controller's references for time ``t`` and return the gait sample used."""
        if self._pending is not None and t >= self._pending.t0:
            self.pattern, self._pending = self._pending, None
        s = self.pattern.sample(t)
        c = self.controller
        if isinstance(c.com, DCMTask):
            c.com.set_plan(s.com, s.com_vel, s.com_acc, s.zmp_ref, self.support_polygon(s))
        else:
            c.com.set_reference(s.com, s.com_vel, s.com_acc, check=False)
        soles = []
        for side, state in s.feet.items():
            task = c.feet[_SIDE_TO_FOOT[side]]
            pose = state.pose
            yaw = float(pose[3])
            vel, acc = np.zeros(6), np.zeros(6)  # [x y z yaw] rates -> twist [v; omega], omega about z
            vel[_XYZ_YAW] = state.vel
            acc[_XYZ_YAW] = state.acc
            task.set_reference(pin.SE3(rz(yaw), pose[:3].copy()), vel, acc, check=False)
            soles.append(Pose2D(float(pose[0]), float(pose[1]), yaw))
        c.pelvis.set_reference(rz(midpoint(*soles).yaw), check=False)  # the feet's mean heading
        c.set_stance(*s.stance)
        return s

"""Drives the whole-body controller from a walking pattern: CoM, feet, stance, pelvis yaw, per tick.

The stance foot holds its planned footprint (with the controller's stance weight); the swing foot tracks its
trajectory (the feet's weight scaled by ``swing_weight_scale``: 1 by default; a stiffer swing foot makes the QP fight
the stance foot and the CoM for it)
with its contact forces bounded to zero; the CoM follows the preview-control reference (or DCM feedback on it, with
``dcm_gain``); the pelvis stays upright with the feet's mean yaw; the waist and arms get stiffer posture gains. A new
goal is taken at the next step boundary.

Capture-point step adjustment (:class:`StepAdjustment`): during single support the measured divergent component of
motion (DCM, ``xi = c + c_dot / omega``, ``omega = sqrt(g / z_c)``) is compared with the plan's. With the stance
foot's ZMP where the plan has it, an error ``e`` grows as ``e exp(omega t)``: at touchdown it is
``e exp(omega (t_td - t))``. The stance ankle can stop an error as large as the room its centre of pressure has
around the planned ZMP; when the error leaves that region (``ankle_lateral_m``, ``ankle_forward_m`` in the stance
sole's axes), the swing foot lands the predicted error further (the landing shift kept inside the step limits):
the next ZMP then sits where the plan had it relative to the DCM, and the walk from the landing on is replanned to
the same goal from the plan's CoM state moved by the DCM error (its DCM the measured one), its footsteps carrying
the shift away over the following steps. A push the stance ankle cannot absorb becomes a longer or wider step.
Measured (``run_walk`` 1.5 m forward, one push of 0.1 s at 8 directions x 4 times in the step cycle): 40 N, 2/32
falls without it, 0/32 with it; 60 N, 7/32 and 2/32 (the two left: pushes towards the stance foot, which the
swing foot cannot cross over to catch); the same with the step timing below.
Step timing: after a shifted landing the replanned walk holds both feet down for ``landing_double_support_s``
(0.8 s; the gait's 0.2 s otherwise) before its next liftoff, while the CoM settles over the feet; walking on
0.2 s after catching a push, the robot met the next push (or the rest of this one) still off its plan. Measured
on the capstone's sideways carry pushed 40 N x 0.1 s every 2.5 s (``capstone_sweep.py --push-newtons 40
--push-seconds 0.1 --push-every 2.5``, seeds 1-80): 57/80 (23 falls) with the gait's double support, 71/80
(4 falls) with 0.8 s; on a sideways walk pushed once (8 onsets x 4 directions) it costs 3 falls in 32 where there
were none (README, Pushes while walking). The fast walk (:func:`gait_for_speed`) keeps its own double support.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.frames import rz
from controllers.gait import GaitConfig, GaitSample, Pose2D, WalkingPattern, midpoint
from controllers.gait.footsteps import Footstep, plan_footsteps
from controllers.gait.support import convex_hull
from controllers.robot_description import ACTUATED_JOINTS, FEET, foot_contact_points, sole_frame_name, sole_offset
from controllers.tasks import DCMTask
from controllers.trajectory import QuinticSegment
from controllers.wbc import TaskGains, WholeBodyController

__all__ = [
    "MAX_WALKING_SPEED_MPS",
    "STEP_ADJUSTMENT",
    "GaitTracker",
    "SpeedGait",
    "StepAdjustment",
    "gait_for_speed",
    "sole_pose4",
    "swing_joint_accelerations",
    "swing_zmp_gain",
]

#: Posture gains of the waist and arms while walking (the QP's default posture gains are for standing).
UPPER_BODY_WALKING_POSTURE = TaskGains(kp=50.0, weight=10.0)

_SIDE_TO_FOOT = {foot.split("_")[0]: foot for foot in FEET}
_XYZ_YAW = np.array([0, 1, 2, 5])  # where a sole's [x, y, z, yaw] rates go in a frame task's [v; omega]


@dataclass(frozen=True, kw_only=True)
class StepAdjustment:
    """Capture-point step adjustment (see the module docstring). ``ankle_lateral_m`` / ``ankle_forward_m``: the
    DCM error (m, stance sole axes) the ankle is left to recover alone (the sole's half-width less the CoP margin
    sideways; a good part of its half-length forward). Shifts (m) are of the landing relative to the planned
    footstep, in the stance sole's axes: forward/backward, and sideways away from (outward) or towards (inward:
    the feet must not cross) the stance foot. Once adjusting, the prediction is refreshed every ``period_s``
    until ``freeze_s`` before touchdown; the shift the foot is on its way to is a quintic from where it is.
    ``landing_double_support_s``: the double support before the next liftoff after a shifted landing (step
    timing: the CoM settles over the feet before the walk goes on; the gait's own double support when that is
    longer)."""

    ankle_lateral_m: float = 0.015
    ankle_forward_m: float = 0.04
    max_forward_m: float = 0.15
    max_backward_m: float = 0.12
    max_outward_m: float = 0.15
    max_inward_m: float = 0.10
    period_s: float = 0.02
    freeze_s: float = 0.06
    landing_double_support_s: float = 0.8

    def __post_init__(self) -> None:
        for name in ("ankle_lateral_m", "ankle_forward_m", "max_forward_m", "max_backward_m", "max_outward_m",
                     "period_s", "freeze_s", "landing_double_support_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"StepAdjustment.{name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.max_inward_m) and self.max_inward_m >= 0):
            raise ValueError(f"StepAdjustment.max_inward_m must be finite and >= 0, got {self.max_inward_m}")

    def beyond_ankle(self, error: NDArray[np.float64], stance_yaw: float) -> bool:
        """The DCM ``error`` (world xy) is outside what the stance ankle recovers."""
        c, s = math.cos(stance_yaw), math.sin(stance_yaw)
        fwd, lat = c * error[0] + s * error[1], -s * error[0] + c * error[1]
        return abs(fwd) > self.ankle_forward_m or abs(lat) > self.ankle_lateral_m

    def clip(self, shift: NDArray[np.float64], stance_yaw: float, side: str) -> NDArray[np.float64]:
        """``shift`` (world xy) inside the limits, for the ``side`` foot landing beside a stance sole of yaw
        ``stance_yaw``."""
        c, s = math.cos(stance_yaw), math.sin(stance_yaw)
        fwd, lat = c * shift[0] + s * shift[1], -s * shift[0] + c * shift[1]
        out = 1.0 if side == "left" else -1.0  # the left foot lands to the stance foot's left
        fwd = min(max(fwd, -self.max_backward_m), self.max_forward_m)
        lat_out = min(max(out * lat, -self.max_inward_m), self.max_outward_m)
        lat = out * lat_out
        return np.array([c * fwd - s * lat, s * fwd + c * lat])


#: The walking controllers' default step adjustment.
STEP_ADJUSTMENT = StepAdjustment()

#: The fastest forward walk :func:`gait_for_speed` plans (m/s).
MAX_WALKING_SPEED_MPS = 0.5


@dataclass(frozen=True)
class SpeedGait:
    """What a walk at a commanded speed runs with: the gait, the upper body's posture gains while walking, and the
    step adjustment (the arguments of :class:`GaitTracker`)."""

    gait: GaitConfig
    upper_body_posture: TaskGains
    step_adjustment: StepAdjustment


def gait_for_speed(speed_mps: float, dt: float = 0.002) -> SpeedGait:
    """A forward walk at ``speed_mps`` (0 < speed <= :data:`MAX_WALKING_SPEED_MPS`): steps of ``speed * 0.54`` m at
    a 0.54 s cadence (0.45 s single support, 0.09 s double support), against the default gait's 0.16 m per 0.7 s
    (0.23 m/s). What a faster cadence needs, each measured on the G1 (``run_walk``, 12.7 m forward at 0.47 m/s):

    * the swinging leg's inertia in the plan (``swing_inertia_compensation``): a 0.5 m swing in 0.45 s accelerates
      the sole at up to 14 m/s^2, which moves the ZMP ~9 cm towards the toe, past the sole's 8.5 cm half-length;
    * ``touchdown_velocity_mps = 0.3``: the swing sole trails its path by 2-9 mm and landed 26-62 ms late (median
      52 ms of a 90 ms double support); arriving moving down, -24 to +46 ms (median 14 ms);
    * the waist and arms held with posture kp 200 (the default walk's 50): arm drift 2.1 -> 1.0 cm;
    * ``ankle_lateral_m = 0.025``: with no push the walk's lateral DCM error swings by +-2.0-2.4 cm each step (the
      CoM's sway lags the plan's) and the stance ankle absorbs it (the ZMP stayed >= 2 mm inside the soles without
      any step adjusted); at the default's 1.5 cm every third landing was shifted ~3.5 cm and the walk fell behind;
    * after a shifted landing, the walk goes on after its own 0.09 s of double support (the default walk holds
      ``landing_double_support_s``).
    """
    if not (math.isfinite(speed_mps) and 0 < speed_mps <= MAX_WALKING_SPEED_MPS):
        raise ValueError(f"speed_mps must be in (0, {MAX_WALKING_SPEED_MPS}] m/s, got {speed_mps}")
    single, double = 0.45, 0.09
    base = GaitConfig(dt=dt)
    gait = replace(base, single_support_s=single, double_support_s=double, touchdown_velocity_mps=0.3,
                   swing_inertia_compensation=True,
                   footsteps=replace(base.footsteps, step_length=speed_mps * (single + double)))
    return SpeedGait(gait, TaskGains(kp=200.0, weight=UPPER_BODY_WALKING_POSTURE.weight),
                     replace(STEP_ADJUSTMENT, ankle_lateral_m=0.025, landing_double_support_s=double))


class _Adjusted:
    """The landing shift of the present swing: a quintic (xy) towards ``target`` ending at touchdown."""

    def __init__(self, step: int, t: float, t_touchdown: float, target, start=None) -> None:
        p0, v0, a0 = (np.zeros(2),) * 3 if start is None else start.sample(t)
        self.step, self.t0, self.target = step, t, np.asarray(target, dtype=float)
        self.path = QuinticSegment.between(p0, self.target, max(t_touchdown - t, 1e-3), v0=v0, a0=a0)

    def sample(self, t: float):
        return self.path.sample(t - self.t0)


def sole_pose4(controller: WholeBodyController, side: str) -> NDArray[np.float64]:
    """A sole's present ``[x, y, z, yaw]`` from the controller's model state."""
    robot = controller.robot
    T = robot.placement(robot.frame_id(sole_frame_name(_SIDE_TO_FOOT[side])))
    return np.array([*T.translation, pin.rpy.matrixToRpy(T.rotation)[2]])


def _upper_body_joints() -> list[int]:
    """Indices (into the actuated joints) of the waist and arms."""
    return [i for i, name in enumerate(ACTUATED_JOINTS) if not any(k in name for k in ("hip", "knee", "ankle"))]


def swing_joint_accelerations(
    controller: WholeBodyController, swing: str, sole_acc_xy: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The joint accelerations (nv,) that give the ``swing`` sole the horizontal acceleration ``sole_acc_xy``
    (world, m/s^2) with what the walking QP holds while a leg swings: the stance sole still, the pelvis upright, the
    waist and arms held, the CoM on its plan (unaccelerated), the swing sole not turning nor moving vertically.
    Those 23 rows and the swing sole's 6 fix the 29 accelerations (velocity terms aside), at the controller's model
    configuration. A separate ``pin.Data``: the controller's is left as it is."""
    if swing not in _SIDE_TO_FOOT:
        raise ValueError(f"swing must be one of {sorted(_SIDE_TO_FOOT)}, got {swing!r}")
    robot = controller.robot
    model, q = robot.model, robot.q
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    stance = "right" if swing == "left" else "left"

    def sole_jacobian(side: str) -> NDArray[np.float64]:
        fid = model.getFrameId(sole_frame_name(_SIDE_TO_FOOT[side]))
        return pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)

    pelvis = pin.getFrameJacobian(model, data, model.getFrameId("pelvis"), pin.LOCAL_WORLD_ALIGNED)[3:]
    upper = [6 + i for i in _upper_body_joints()]
    held = np.zeros((len(upper), model.nv))
    held[np.arange(len(upper)), upper] = 1.0
    com = pin.jacobianCenterOfMass(model, data, q)
    rows = np.vstack([sole_jacobian(swing), sole_jacobian(stance), pelvis, held, com])
    rhs = np.zeros(rows.shape[0])
    rhs[:2] = sole_acc_xy
    return np.linalg.solve(rows, rhs)


def swing_zmp_gain(controller: WholeBodyController, swing: str) -> NDArray[np.float64]:
    """The 2x2 gain from the ``swing`` sole's horizontal acceleration to the shift of the whole robot's ZMP (m per
    m/s^2, in the stance sole's axes), at the controller's model configuration.

    For a unit acceleration of the swing sole (:func:`swing_joint_accelerations`) the centroidal map gives the rate
    of angular momentum about the CoM, and the ZMP moves by ``(-Ldot_y, Ldot_x) / (m g)`` (the CoM's acceleration,
    and with it the LIPM's part of the ZMP, unchanged). On the G1 at the stand pose: 5.9 mm per m/s^2 forward, 5.0
    sideways; a least-squares fit of the measured ZMP error against the swing sole's acceleration over a walk gives
    5.7-6.2 mm (R^2 0.89-0.93)."""
    robot = controller.robot
    model = robot.model
    data = model.createData()
    centroidal = pin.computeCentroidalMap(model, data, robot.q)
    mg = pin.computeTotalMass(model) * float(np.linalg.norm(robot.gravity))
    stance = "right" if swing == "left" else "left"
    pin.updateFramePlacements(model, data)
    yaw = pin.rpy.matrixToRpy(data.oMf[model.getFrameId(sole_frame_name(_SIDE_TO_FOOT[stance]))].rotation)[2]
    R = rz(yaw)[:2, :2]
    gain = np.zeros((2, 2))
    for j in range(2):  # unit acceleration along the stance sole's x, then y
        ang = (centroidal @ swing_joint_accelerations(controller, swing, R[:, j]))[3:]
        gain[:, j] = R.T @ np.array([-ang[1], ang[0]]) / mg
    return gain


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
        step_adjustment: StepAdjustment | None = STEP_ADJUSTMENT,
        shift_rest: bool = False,
    ) -> None:
        self.controller = controller
        #: After a shifted landing: False, replan to the walk's goal; True, keep the footsteps still to come, moved by
        #: the same shift (a recovery's capture steps: there is no goal to walk back to).
        self.shift_rest = shift_rest
        self.config = config or GaitConfig(dt=controller.config.dt)
        self.swing_weight_scale = swing_weight_scale
        self.dcm_gain = dcm_gain
        self.step_adjustment = step_adjustment
        self._adjusted: _Adjusted | None = None  # the present swing's landing shift
        self._next_check = -math.inf
        #: Landings shifted by the step adjustment over this tracker's walks: ``(time, step index, shift xy)``.
        self.adjustments: list[tuple[float, int, NDArray[np.float64]]] = []
        self.upper_body_posture = upper_body_posture
        self.pattern: WalkingPattern | None = None
        self._pending: WalkingPattern | None = None
        self._last_replan_t = -math.inf
        self._swing_gain: dict[str, NDArray[np.float64]] | None = None
        controller.swing_weight_scale = swing_weight_scale  # the controller weighs the feet by stance
        # sole corners in the sole frame (xy), per side
        self._corners = {foot.split("_")[0]: (foot_contact_points(foot) - sole_offset(foot))[:, :2] for foot in FEET}

    def start(self, t: float, goal: Pose2D, *, square_up: bool = False) -> WalkingPattern:
        """Plan from the present stance and CoM (at rest) to ``goal``. ``square_up``: where the footstep planner
        finds no plan from this stance (the feet wider, narrower or more turned than it steps from, as a policy's
        walking residual or a caught push can leave them), one foot first steps beside the other at the step
        width (:meth:`_square_up`; the right foot's stance tried first, then the left's), then the plan from
        there; ValueError if neither gives one."""
        robot = self.controller.robot
        feet = {side: sole_pose4(self.controller, side) for side in ("left", "right")}
        args = (self.config, feet["left"], feet["right"], robot.com(robot.q), goal)
        try:
            return self.follow(WalkingPattern(*args, t0=t, swing_zmp_gain=self.swing_zmp_gain()))
        except ValueError:
            if not square_up:
                raise
        for keep in ("right", "left"):
            try:
                return self.follow(WalkingPattern(*args, t0=t, swing_zmp_gain=self.swing_zmp_gain(),
                                                  footsteps=self._square_up(feet, keep, goal)))
            except ValueError:
                continue
        raise ValueError(f"no walk to {goal} from the feet at {feet['left']} and {feet['right']}, even squared up")

    def swing_zmp_gain(self) -> dict[str, NDArray[np.float64]] | None:
        """Per swinging side, :func:`swing_zmp_gain` at the configuration of this tracker's first walk (None without
        ``GaitConfig.swing_inertia_compensation``)."""
        if not self.config.swing_inertia_compensation:
            return None
        if self._swing_gain is None:
            self._swing_gain = {side: swing_zmp_gain(self.controller, side) for side in ("left", "right")}
        return self._swing_gain

    def follow(self, pattern: WalkingPattern) -> WalkingPattern:
        """Walk ``pattern`` (planned by the caller, from the present stance) from now on."""
        self.pattern = pattern
        self.controller.swing_weight_scale = self.swing_weight_scale  # this tracker's, whoever walked before
        self._pending = None
        if self.upper_body_posture is not None:
            self._stiffen_upper_body(self.upper_body_posture)
        if self.dcm_gain is not None and not isinstance(self.controller.com, DCMTask):
            old = self.controller.com
            dcm = DCMTask(
                com_height_m=self.pattern.com_height, dcm_gain=self.dcm_gain, kp_z=float(old.kp[2]), weight=old.weights
            )
            self.controller.replace_task(dcm)
        self._adjusted = None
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
        upper = _upper_body_joints()
        kp[upper] = gains.kp
        kd[upper] = 2.0 * np.sqrt(gains.kp) if gains.kd is None else gains.kd
        w[upper] = gains.weight
        self.controller.set_posture_gains(kp, kd, w)

    def feet_polygon(self, feet: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """Hull (k, 2) of both soles' corners at ``feet`` ``{side: [x, y, z, yaw]}``."""
        return convex_hull(np.vstack([self._corners[side] @ rz(f[3])[:2, :2].T + f[:2] for side, f in feet.items()]))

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

    # ------------------------------------------------------------------ capture-point step adjustment
    @property
    def omega(self) -> float:
        """The present pattern's pendulum frequency sqrt(g / z_c) (1/s)."""
        return math.sqrt(float(np.linalg.norm(self.controller.robot.gravity)) / self.pattern.com_height)

    def dcm_error(self, s: GaitSample) -> NDArray[np.float64]:
        """Measured minus planned DCM (xy, m) at the controller's model state, against the sample ``s``."""
        robot, omega = self.controller.robot, self.omega
        c, cd = robot.com(robot.q), robot.com_velocity(robot.q, robot.v)
        return c[:2] + cd[:2] / omega - (s.com[:2] + s.com_vel[:2] / omega)

    def _adjust_landing(self, t: float, s: GaitSample) -> None:
        """Refresh the swing foot's landing shift from the DCM error predicted at its touchdown."""
        adj, p = self.step_adjustment, self.pattern
        self._next_check = t + adj.period_s
        i = next(k for k, st in enumerate(p.steps) if st.t_liftoff <= t < st.t_touchdown)
        step = p.steps[i]
        remaining = step.t_touchdown - t
        active = self._adjusted is not None and self._adjusted.step == i
        if remaining < adj.freeze_s:
            return
        side = step.footstep.side
        stance_yaw = float(s.feet["right" if side == "left" else "left"].pose[3])
        error = self.dcm_error(s)
        if not active and not adj.beyond_ankle(error, stance_yaw):
            return
        target = adj.clip(error * math.exp(self.omega * remaining), stance_yaw, side)
        self._adjusted = _Adjusted(i, t, step.t_touchdown, target, start=self._adjusted if active else None)

    def _replan_after_adjusted_landing(self, t: float) -> None:
        """The shifted foot has landed: the walk from here, replanned from the measured CoM state to the goal."""
        p, adj = self.pattern, self._adjusted
        self._adjusted = None
        step = p.steps[adj.step]
        s = p.sample(t)
        feet = {side: s.feet[side].pose.copy() for side in ("left", "right")}
        feet[step.footstep.side][:2] += adj.target
        goal = self._pending.goal if self._pending is not None else p.goal
        self._pending = None
        c3, vel, acc = self._shifted_plan_state(s, self.dcm_error(s))
        first = "right" if step.footstep.side == "left" else "left"
        kwargs = dict(com_vel=vel, com_acc=acc, zmp0=s.zmp_ref, first=first, t0=t, initial_hold=0.0,
                      initial_ds=self._landing_double_support(), preview=p.preview,
                      steps_before=p.steps_before + adj.step + 1, swing_zmp_gain=p.swing_zmp_gain)
        if self.shift_rest:  # the footsteps still to come, moved by the same shift (no goal to walk back to)
            dx, dy = (float(v) for v in adj.target)
            rest = [Footstep(st.footstep.side, Pose2D(st.footstep.pose.x + dx, st.footstep.pose.y + dy,
                                                        st.footstep.pose.yaw)) for st in p.steps[adj.step + 1:]]
            zmps = p.zmp_points
            zmps = None if zmps is None else [None if z is None else z + adj.target for z in zmps[adj.step + 1:]]
            final = {side: feet[side].copy() for side in ("left", "right")}
            for fs in rest:
                final[fs.side][:2] = (fs.pose.x, fs.pose.y)
            goal = midpoint(*(Pose2D(float(f[0]), float(f[1]), float(f[3])) for f in (final["left"], final["right"])))
            hull = self.feet_polygon(final) if p.lipm else None
            if p.lipm:  # the LIPM from the measured state (see WalkingPattern), not the plan's shifted one
                robot = self.controller.robot
                c3[:2] = robot.com(robot.q)[:2]
                kwargs["com_vel"] = robot.com_velocity(robot.q, robot.v)[:2]
            self.pattern = WalkingPattern(self.config, feet["left"], feet["right"], c3, goal, footsteps=rest,
                                          zmp_points=zmps, lipm_hull=hull, **kwargs)
        else:
            try:
                self.pattern = WalkingPattern(self.config, feet["left"], feet["right"], c3, goal, **kwargs)
            except ValueError:  # no admissible plan from this (wide or narrow) stance: first square the feet up
                self.pattern = WalkingPattern(self.config, feet["left"], feet["right"], c3, goal,
                                              footsteps=self._square_up(feet, step.footstep.side, goal), **kwargs)
        self.adjustments.append((t, p.steps_before + adj.step, adj.target.copy()))

    def _landing_double_support(self) -> float:
        """The double support after a shifted landing (s): the step adjustment's ``landing_double_support_s``, or
        the gait's if longer (a walk to a goal; a recovery's capture steps keep the gait's)."""
        ds = self.config.double_support_s
        if self.shift_rest or self.step_adjustment is None:
            return ds
        return max(ds, self.step_adjustment.landing_double_support_s)

    def _shifted_plan_state(self, s: GaitSample, error: NDArray[np.float64]):
        """The CoM state a replan starts from: the plan's, moved by the DCM error (its velocity and acceleration
        kept): its DCM is the measured one, and the new reference starts without a jump in velocity."""
        c3 = s.com.copy()
        c3[:2] += error
        c3[2] = self.pattern.com_height
        return c3, s.com_vel[:2].copy(), s.com_acc[:2].copy()

    def _square_up(self, feet: dict[str, NDArray[np.float64]], landed: str, goal: Pose2D) -> list[Footstep]:
        """One step of the other foot to stand beside the ``landed`` one at the step width, then the plan from
        there to ``goal`` (none if it has none)."""
        width = self.config.footsteps.step_width
        other = "right" if landed == "left" else "left"
        f = feet[landed]
        stance = Pose2D(float(f[0]), float(f[1]), float(f[3]))
        beside = Footstep(other, stance.compose(0.0, -width if landed == "left" else width))
        pair = {landed: stance, other: beside.pose}
        try:
            rest = plan_footsteps(pair["left"], pair["right"], goal, self.config.footsteps, first=landed)
        except ValueError:
            rest = []
        return [beside, *rest]

    def update(self, t: float) -> GaitSample:
        """Set the controller's references for time ``t`` and return the gait sample used."""
        if self._adjusted is not None and t >= self.pattern.steps[self._adjusted.step].t_touchdown:
            self._replan_after_adjusted_landing(t)
        if self._pending is not None and t >= self._pending.t0:
            self.pattern, self._pending = self._pending, None
        s = self.pattern.sample(t)
        if self.step_adjustment is not None and s.phase == "single" and t >= self._next_check:
            self._adjust_landing(t, s)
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
            if self._adjusted is not None and not state.in_contact:  # the swing foot, landing shifted
                dp, dv, da = self._adjusted.sample(t)
                pose = pose.copy()
                pose[:2] += dp
                vel[:2] += dv
                acc[:2] += da
            task.set_reference(pin.SE3(rz(yaw), pose[:3].copy()), vel, acc, check=False)
            soles.append(Pose2D(float(pose[0]), float(pose[1]), yaw))
        c.pelvis.set_reference(rz(midpoint(*soles).yaw), check=False)  # the feet's mean heading
        c.set_stance(*s.stance)
        return s

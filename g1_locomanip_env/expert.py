"""The privileged scripted expert on the simulator: state machine + gait + whole-body QP, one tick per 2 ms.

Each :meth:`LocoManipExpert.tick`: read the state (:meth:`G1Sim.read_state`: the robot model updated at it); every
``FsmConfig.check_period_s`` (20 ms) measure what the state machine needs (hand pose and speed, CoM speed, stance,
object pose and its contact with the target surface, weld, fall) and step it (its transitions), on the other ticks
take its present command; turn the command into task references (gait, CoM, hand, stance, posture) and the grasp,
solve the QP and write the torques to ``ctrl``. It is privileged: it reads the object's
pose, mass and inertia from the simulator (:mod:`g1_locomanip_env.measure`, :mod:`g1_locomanip_env.grasp`).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.expert import FsmCommand, FsmConfig, FsmInputs, LocoManipStateMachine, Phase
from controllers.frames import from_frame, pelvis_frame, rz
from controllers.gait import GaitConfig, Pose2D
from controllers.ik import IKWeights, whole_body_ik
from controllers.locomotion import GaitTracker
from controllers.qp import WbcSolution
from controllers.recovery import RecoveryConfig, StepRecovery
from controllers.robot_model import PAYLOAD_FRAME, PAYLOAD_HAND
from controllers.timing import MEASURE, REFERENCES, STATE_MACHINE
from controllers.trajectory import QuinticSegment, SO3Path, TimedSegment
from controllers.wbc import TaskGains, WbcConfig, WholeBodyController
from g1_locomanip_env.grasp import switch_grasp
from g1_locomanip_env.measure import measure_fsm_inputs, task_geometry
from g1_locomanip_env.sim import G1Sim
from g1_locomanip_env.wbc_loop import WbcLoop

__all__ = ["EXPERT_WBC_CONFIG", "GRASP_HAND", "LocoManipExpert"]

_ZERO3 = np.zeros(3)

GRASP_HAND = PAYLOAD_HAND
#: The capstone's controller: the default weights, a stiffer hand (kp 400: the reach error at the grasp is the
#: hand task's steady-state error against posture and balance).
EXPERT_WBC_CONFIG = WbcConfig(hands=TaskGains(kp=400.0, weight=10.0))


class LocoManipExpert:
    """Runs one capstone episode on ``sim`` (already reset). ``tick()`` once per physics step.

    Args:
        sim: the simulator (an env's is ``env.unwrapped.sim``).
        solver: the QP backend.
        fsm_config, wbc_config, gait_config: the state machine's, controller's and gait's settings.
        com_shift_s: how long the CoM reference takes from the combined CoM back over the stance after a grasp
            or a release.
        step_recovery: while it stands, step when a push moves the capture point out of the feet
            (:class:`~controllers.recovery.StepRecovery`; True: the default config, False: never); the task then
            ends as FAILED ("pushed off balance ..."), standing, instead of in a fall.
        place_max_tilt_deg: while it places the object (PLACE), the hand task's orientation rows about the world's
            horizontal axes (weight ``tilt_weight``; the hand's position rows weigh 10) turn the held object back
            to within this tilt from upright (None: position only, as in the rest of the task). The 5-DOF arm
            leaves the held object's orientation to the QP's choice: it was carried 20-30 deg tilted, and
            pushed, 32-46 deg, past the 27 deg at which the 6 x 8 x 12 cm box falls over its short edge; released
            on its edge it fell off the table (README: the capstone's design points).
    """

    def __init__(
        self,
        sim: G1Sim,
        *,
        solver: str = "proxsuite",
        fsm_config: FsmConfig | None = None,
        wbc_config: WbcConfig | None = None,
        gait_config: GaitConfig | None = None,
        com_shift_s: float = 1.0,
        step_recovery: RecoveryConfig | bool = True,
        place_max_tilt_deg: float | None = 15.0,
        tilt_weight: float = 2.0,
    ) -> None:
        if not isinstance(sim, G1Sim):
            raise ValueError(f"LocoManipExpert runs on a G1Sim (an env's: env.unwrapped.sim), got {type(sim).__name__}")
        self.sim = sim
        base = wbc_config or EXPERT_WBC_CONFIG
        self.wbc_config = replace(base, qp=replace(base.qp, solver=solver), dt=sim.timestep)
        self.fsm_config = fsm_config or FsmConfig()
        self.gait_config = gait_config or GaitConfig(dt=sim.timestep)
        self.com_shift_s = com_shift_s
        if place_max_tilt_deg is not None and not (math.isfinite(place_max_tilt_deg) and 0 <= place_max_tilt_deg < 90):
            raise ValueError(f"place_max_tilt_deg must be None or in [0, 90) deg, got {place_max_tilt_deg}")
        if not (math.isfinite(tilt_weight) and tilt_weight > 0):
            raise ValueError(f"tilt_weight must be finite and > 0, got {tilt_weight}")
        self.place_max_tilt = None if place_max_tilt_deg is None else math.radians(place_max_tilt_deg)
        self.tilt_weight = float(tilt_weight)
        self.recovery_config = None if step_recovery is False else (
            RecoveryConfig() if step_recovery is True else step_recovery)
        self.reset()

    def reset(self) -> None:
        """Start over on the sim's present (freshly reset) episode."""
        sim = self.sim
        sim.robot.detach_payload()
        self.robot = sim.robot
        self.controller = WholeBodyController(self.robot, self.wbc_config)
        hand_weights = self.controller.hands[GRASP_HAND].weights
        self._hand_weights = hand_weights.copy()  # position only (WbcConfig.hand_orientation_scale)
        self._level_weights = hand_weights.copy()
        self._level_weights[3:] = (self.tilt_weight, self.tilt_weight, 0.0)  # about world x and y: the tilt
        self.controller.hold_current(sim.read_state())
        self.tracker = GaitTracker(self.controller, self.gait_config)
        self.recovery = None if self.recovery_config is None else StepRecovery(
            self.controller, self.recovery_config, self.gait_config)
        self.loop = WbcLoop(sim, self.controller)
        self.geometry = task_geometry(sim)
        self.fsm = LocoManipStateMachine(self.geometry, self.fsm_config)
        self._check_every = max(1, round(self.fsm_config.check_period_s / sim.timestep))
        self._ticks = 0
        self._pelvis_fid = self.robot.frame_id("pelvis")
        self._com_plan: TimedSegment | None = None
        self._posture_plan: TimedSegment | None = None
        self._pelvis_plan: TimedSegment | None = None
        self._plans_seen = 0
        self.stand_posture = self.controller.posture.joints_ref.copy()
        self._stand_com_z = float(self.controller.com.position_ref[2])
        self._crouched = False  # PLACE lowered the CoM (RETREAT raises it again)
        self._steps_before = 0  # steps of the walks finished before the present one
        self.grasp_com_shift_m: NDArray[np.float64] | None = None  # combined - robot CoM at the weld
        self.command: FsmCommand | None = None
        self.inputs: FsmInputs | None = None
        self.solution: WbcSolution | None = None
        self.walk_goal: Pose2D | None = None  # the goal the state machine gave the present (or last) walk
        self._goal_shift = np.zeros(3)  # (dx, dy, dyaw) of the walk goal asked by set_residual

    # ------------------------------------------------------------------ tick
    def tick(self) -> WbcSolution:
        """Measure and step the state machine (every ``check_period_s``; else its command), set the references,
        solve; torques are written to ``ctrl``."""
        sim = self.sim
        t = sim.time
        t0 = time.perf_counter()  # the state read and model update belong to the QP tick's recorded time
        state = sim.read_state()
        t1 = time.perf_counter()
        read_ms = (t1 - t0) * 1e3
        timer = sim.timer
        if self._recovery_step(t):  # stepping to catch a push: the recovery owns the references
            self._ticks += 1
            timer.add(REFERENCES, t1)
            self.solution = self.loop.tick(state, read_ms=read_ms)
            return self.solution
        if self._ticks % self._check_every == 0:  # measure and check the transitions (FsmConfig.check_period_s)
            self.inputs = measure_fsm_inputs(sim, gait_done=self.gait_done)
            t1 = timer.add(MEASURE, t1)
            self.command = self.fsm.step(self.inputs)
        else:  # in between: the present phase's command at this time
            self.command = self.fsm.command(t, sim.grasp_active)
        self._ticks += 1
        t1 = timer.add(STATE_MACHINE, t1)
        self._apply(self.command, t)  # leaves the model at this state (payload changes and plans re-update it)
        timer.add(REFERENCES, t1)
        self.solution = self.loop.tick(state, read_ms=read_ms)  # its tick time: state read + update + QP + ctrl
        return self.solution

    def _recovery_step(self, t: float) -> bool:
        """While the robot stands (no walk under way), the stepping recovery watches the capture point; it steps
        when a push calls for it (:mod:`controllers.recovery`), the hand task off (a held object stays welded), and
        once it stands again the task ends as FAILED with the reason: the stance it planned from is gone."""
        rec = self.recovery
        if rec is None or self.fsm.phase in (Phase.DONE, Phase.FAILED):
            return False
        if not rec.active and (self.command is None or self.command.walking):
            return False
        was_active = rec.active
        if rec.update(t):
            if not was_active:
                c = self.controller
                c.set_hand_active(GRASP_HAND, False)
                self._com_plan = self._pelvis_plan = self._posture_plan = None
            return True
        if was_active:
            n = len(rec.touchdowns)
            self.fsm.abort(t, f"pushed off balance: caught by {n} recovery step(s), standing again")
            self.command = self.fsm.command(t, self.sim.grasp_active)
        return False

    @property
    def recovery_steps(self) -> int:
        """Recovery steps taken this episode (standing pushes caught by stepping)."""
        return 0 if self.recovery is None else len(self.recovery.touchdowns)

    @property
    def phase(self) -> Phase:
        return self.fsm.phase

    @property
    def steps_taken(self) -> int:
        p = self.tracker.pattern
        now = 0 if p is None else p.sample(self.sim.time).step_index
        return self._steps_before + now

    @property
    def step_adjustments(self) -> list:
        """Landings the capture-point step adjustment shifted, over the episode's walks: ``(t, step, shift)``."""
        return self.tracker.adjustments

    @property
    def gait_done(self) -> bool:
        return self.tracker.pattern is not None and self.tracker.done(self.sim.time)

    # ------------------------------------------------------------------ residuals (the env's residual mode)
    def set_residual(
        self,
        hand_offset: NDArray[np.float64] | None = None,
        com_offset: NDArray[np.float64] | None = None,
        goal_shift: NDArray[np.float64] | None = None,
        *,
        replan: tuple[float, float] = (5e-3, 0.01),
    ) -> None:
        """Residuals on the references this expert sets, held until changed: a shift (m, world) of the hand's
        target (whatever point it tracks, while its task is on) and of the CoM target, and a shift
        ``(dx, dy, dyaw)`` (m, m, rad; world) of the present walk's goal. ``None`` (or zeros) for none: the
        references are then exactly the expert's. A goal shift takes effect at the walk's next step boundary;
        it is replanned at most once per step, when it differs from the planned one by more than ``replan``
        (m, rad). A shift the footstep planner finds no admissible plan for leaves the present plan."""
        c = self.controller
        c.hands[GRASP_HAND].set_offset(hand_offset if hand_offset is not None and np.asarray(hand_offset).any()
                                       else None)
        c.com.set_offset(com_offset if com_offset is not None and np.asarray(com_offset).any() else None)
        if goal_shift is None:
            return
        goal_shift = np.asarray(goal_shift, dtype=float)
        d = goal_shift - self._goal_shift
        if max(abs(d[0]), abs(d[1])) <= replan[0] and abs(d[2]) <= replan[1]:
            return
        t, tracker = self.sim.time, self.tracker
        walking = self.command is not None and self.command.walking and self.walk_goal is not None
        if walking and tracker.can_replan(t):
            g = self.walk_goal
            try:
                tracker.set_goal(t, Pose2D(g.x + goal_shift[0], g.y + goal_shift[1], g.yaw + goal_shift[2]))
            except ValueError:  # no admissible footstep plan to that goal: keep walking the present one
                return
            self._goal_shift = goal_shift.copy()

    # ------------------------------------------------------------------ command -> references
    def _apply(self, cmd: FsmCommand, t: float) -> None:
        sim, c = self.sim, self.controller
        if cmd.weld != sim.grasp_active:
            self._switch_grasp(cmd.weld, t)
        if cmd.walk_goal is not None:
            p = self.tracker.pattern
            done_steps = 0 if p is None else p.steps_before + p.n_steps
            try:  # from wherever the last walk (its residual, a caught push) left the feet
                self.tracker.start(t, cmd.walk_goal, square_up=True)
            except ValueError as err:  # no walk there: the task ends, standing
                self.fsm.abort(t, f"no footstep plan to the walk goal ({err})")
                cmd = self.command = self.fsm.command(t, sim.grasp_active)
            else:
                self._steps_before += done_steps
                self.walk_goal, self._goal_shift = cmd.walk_goal, np.zeros(3)
                self._com_plan = self._pelvis_plan = None  # the gait owns the CoM and the pelvis from here
        if not cmd.walking and cmd.hand is not None and self.fsm.plan_count != self._plans_seen:
            self._plan_body(t)
        self._plans_seen = self.fsm.plan_count
        if self._posture_plan is not None:
            c.posture.set_reference(*self._posture_plan.sample(t), check=False)
        if cmd.walking:
            self.tracker.update(t)
        else:
            c.set_stance(True, True)
            if self._com_plan is not None:
                c.com.set_reference(*self._com_plan.sample(t), check=False)
            if self._pelvis_plan is not None:
                c.pelvis.set_reference(*self._pelvis_plan.sample(t), check=False)
        task = c.hands[GRASP_HAND]
        if cmd.hand is None:
            if task.enabled:
                c.set_hand_active(GRASP_HAND, False)
                # the posture takes the arm (and the rest of the body) back to the stand pose
                now = c.posture.joints_ref.copy()
                self._posture_plan = TimedSegment(t, QuinticSegment.between(now, self.stand_posture, self.com_shift_s))
                self._pelvis_plan = None
            return
        if not task.enabled:
            c.set_hand_active(GRASP_HAND, True)
        h = cmd.hand
        task.frame = PAYLOAD_FRAME if h.point == "object" else GRASP_HAND
        p, R, v, a = h.position, h.rotation, h.velocity, h.acceleration
        if h.frame == "walk":
            p, R, v, a = self._from_walk_frame(p, R, v, a)
        w, wa = h.angular_velocity, h.angular_acceleration
        if self.place_max_tilt is not None and cmd.phase is Phase.PLACE and self.sim.grasp_active:
            R, w, wa = self._leveled(task.frame), _ZERO3, _ZERO3
            task.weights = self._level_weights
        elif task.weights is self._level_weights:
            task.weights = self._hand_weights
        task.set_reference(pin.SE3(R, p), np.concatenate([v, w]), np.concatenate([a, wa]), check=False)

    def _leveled(self, frame: str, max_tilt: float | None = None) -> NDArray[np.float64]:
        """The rotation of ``frame`` (the hand's, holding the object) that would bring the held object's up axis to
        within ``place_max_tilt`` of the vertical: its present rotation turned about the horizontal axis
        ``up x z`` by the tilt beyond that (the orientation error is then horizontal: the tilt rows only).
        ``max_tilt`` (rad) replaces ``place_max_tilt`` (0: upright, as PLACE's body plan asks)."""
        up = self.sim.data.xmat[self.sim.handles.object_body].reshape(3, 3)[:, 2]  # privileged, as its pose
        axis = np.cross(up, (0.0, 0.0, 1.0))
        sin = float(np.linalg.norm(axis))
        excess = math.atan2(sin, float(up[2])) - (self.place_max_tilt if max_tilt is None else max_tilt)
        R = self.robot.placement(self.robot.frame_id(frame)).rotation
        if excess <= 0.0 or sin < 1e-9:
            return R
        return pin.exp3(axis * (excess / sin)) @ R

    def _switch_grasp(self, active: bool, t: float) -> None:
        """Weld and payload on (off), the CoM reference from the combined CoM back over the stance."""
        target = self.controller.com.position_ref.copy()  # over the stance
        self._com_plan, shift = switch_grasp(self.sim, active, t, target, self.com_shift_s)
        if active:
            self.grasp_com_shift_m = shift

    def _plan_body(self, t: float) -> None:
        """Whole-body plan for the hand path the state machine just planned: an IK configuration with the hand at
        the path's end (feet and CoM where their references are) gives the posture and pelvis orientation the
        posture and pelvis tasks move to over the same duration, so that no task fights the hand at the end.

        PLACE with the leveling on plans for the press's end instead (the object resting on the surface), with the
        object upright (the QP's tilt rows then allow ``place_max_tilt``) and the CoM's height weighted like its
        horizontal position instead of held: planned for the hand's position alone, the body left the 5-DOF arm
        unable to get the object lower upright (the heavy 1.2 kg box on a 0.685 m table: the press stalled 2.4 cm
        above the surface for 8 s, a PLACE timeout). The CoM reference follows the plan's height down (never up);
        RETREAT takes it back to the stand height."""
        frame, point, goal, duration = self.fsm.hand_path
        c, robot = self.controller, self.robot
        if frame == "walk":
            goal = from_frame(pelvis_frame(robot), goal)
        target_frame = PAYLOAD_FRAME if point == "object" else GRASP_HAND
        phase = self.fsm.phase
        rotations = None
        if self.place_max_tilt is not None and phase is Phase.PLACE and self.sim.grasp_active:
            goal = goal - np.array([0.0, 0.0, self.fsm_config.place_clearance_m])
            w = IKWeights().hands * self.tilt_weight / float(self._hand_weights[0])  # the QP's tilt:position ratio
            rotations = {target_frame: (self._leveled(target_frame, 0.0), np.array([w, w, 0.0]))}
        com_now = c.com.position_ref.copy()
        q, v = robot.q.copy(), robot.v.copy()
        # PLACE: the CoM height weighted as its horizontal position, so the plan crouches only as far as the hand needs
        weights = None if rotations is None else replace(IKWeights(), com_z=IKWeights().com_xy)
        plan = whole_body_ik(robot, q, {target_frame: goal}, hand_rotations=rotations, com_target=com_now,
                             weights=weights)
        self._posture_plan = TimedSegment(t, QuinticSegment.between(c.posture.joints_ref.copy(), plan.q[7:], duration))
        pelvis = robot.fk_frame(plan.q, "pelvis").rotation  # moves the model to plan.q ...
        self._pelvis_plan = TimedSegment(t, SO3Path(c.pelvis.rotation_ref.copy(), pelvis, duration))
        robot.update(q, v)  # ... and back to the present state
        height = None
        if rotations is not None and plan.com[2] < com_now[2]:
            height, self._crouched = float(plan.com[2]), True
        elif phase is Phase.RETREAT and self._crouched:
            height, self._crouched = self._stand_com_z, False
        if height is not None:
            end = np.array([com_now[0], com_now[1], height])
            self._com_plan = TimedSegment(t, QuinticSegment.between(com_now, end, duration))

    def _from_walk_frame(self, p, R_rel, v, a):
        """Walk-frame (pelvis xy and heading; z absolute) pose/velocity/acceleration in the world. The frame's
        own velocity is the pelvis's measured one (its turning rate and acceleration are neglected)."""
        f = pelvis_frame(self.robot)
        R = rz(f.yaw)
        v_pelvis = self.robot.jacobian_lwa(self._pelvis_fid)[:3] @ self.robot.v
        v_pelvis[2] = 0.0
        return from_frame(f, p), R @ R_rel, R @ v + v_pelvis, R @ a

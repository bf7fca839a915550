"""The env's action layers: how one policy action becomes torques over the ``n`` physics steps (2 ms) of an env step.

* :class:`ResidualLayer` (``"residual"``): the scripted expert (state machine + gait + QP) runs every tick; the
  action, scaled by :class:`ResidualScales`, shifts the expert's hand and CoM targets and moves its walking goal.
  A zero action leaves the expert's references untouched (the same code path, bit for bit).
* :class:`TaskLayer` (``"task"``): the action is the task-space command itself (:class:`TaskRanges`): where the
  hand's grasp point goes, a walking velocity for the gait generator, grasp on/off; the QP makes the torques.
* :class:`TorqueLayer` (``"torque"``): normalised joint torques held over the env step, and grasp on/off.

Every layer runs on a :class:`~g1_locomanip_env.sim.G1Sim` (it knows nothing of Gymnasium), keeps the same per-step
record (:class:`StepRecord`: QP times and failures, torque effort) and a state-machine *monitor*: in residual mode
it is the expert's own state machine; in the other modes the same state machine runs on the measured state once per
env step (it only observes: its phase goes into the observation and its command, encoded by
:func:`encode_task_action`, is the expert's action in ``info``).

Grasp: the weld engages only with the hand within ``grasp_gate_m`` of the expert's grasp pose over the object
(:func:`g1_locomanip_env.grasp.at_grasp_pose`), otherwise the command is ignored (the weld would hold the object
wherever it is, at any distance).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.expert import FsmCommand, FsmConfig, LocoManipStateMachine, Phase
from controllers.frames import feet_midpoint, from_frame, pelvis_frame, rz, to_frame
from controllers.gait import GaitConfig, Pose2D
from controllers.locomotion import GaitTracker
from controllers.qp import FALLBACKS, WbcSolution
from controllers.robot_model import PAYLOAD_FRAME
from controllers.timing import REFERENCES, STATE_MACHINE
from controllers.trajectory import TimedSegment
from controllers.wbc import WbcConfig, WholeBodyController
from g1_locomanip_env.expert import EXPERT_WBC_CONFIG, GRASP_HAND, LocoManipExpert
from g1_locomanip_env.governor import (
    CriticallyDamped,
    GovernorConfig,
    clamp_com_offset,
    clamp_hand_target,
    clamp_walk_goal,
)
from g1_locomanip_env.grasp import at_grasp_pose, switch_grasp
from g1_locomanip_env.measure import measure_fsm_inputs, task_geometry
from g1_locomanip_env.sim import G1Sim
from g1_locomanip_env.wbc_loop import WbcLoop

__all__ = [
    "RESIDUAL_ACTIONS",
    "TASK_ACTIONS",
    "ResidualLayer",
    "ResidualScales",
    "StepRecord",
    "TaskLayer",
    "TaskRanges",
    "TorqueLayer",
    "encode_task_action",
]

#: Residual action layout: hand target shift (walking-frame axes), CoM target shift (walking-frame axes), rate of
#: the walking goal's shift (heading axes, and turning).
RESIDUAL_ACTIONS: tuple[str, ...] = ("hand_dx", "hand_dy", "hand_dz", "com_dx", "com_dy", "com_dz",
                                     "walk_vx", "walk_vy", "walk_wz")
#: Task action layout: the hand's grasp point in the walking frame (x, y; z absolute), a walking velocity command
#: (heading axes, and turning), grasp (> 0: on).
TASK_ACTIONS: tuple[str, ...] = ("hand_x", "hand_y", "hand_z", "walk_vx", "walk_vy", "walk_wz", "grasp")


@dataclass(frozen=True, kw_only=True)
class ResidualScales:
    """What an action of 1 means in residual mode, once the governor's filters have settled (then clamped where
    the governor allows: :mod:`g1_locomanip_env.governor`)."""

    hand_m: float = 0.05
    com_m: float = 0.03
    walk_mps: float = 0.10  # the walking goal moves at up to this speed (heading axes), 10 cm at most
    turn_rps: float = 0.20

    def __post_init__(self) -> None:
        for name in ("hand_m", "com_m", "walk_mps", "turn_rps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"ResidualScales.{name} must be finite and >= 0, got {value}")

    def scale(self) -> NDArray[np.float64]:
        return np.array([*3 * [self.hand_m], *3 * [self.com_m], self.walk_mps, self.walk_mps, self.turn_rps])


@dataclass(frozen=True, kw_only=True)
class TaskRanges:
    """What the task actions in [-1, 1] map to."""

    #: Box of the hand's grasp point: walking frame (pelvis xy and heading) in x, y; z absolute (m).
    hand_low: tuple[float, float, float] = (-0.10, -0.20, 0.50)
    hand_high: tuple[float, float, float] = (0.50, 0.50, 1.20)
    hand_speed_mps: float = 0.5  # the hand's reference moves towards the commanded point at most this fast
    walk_mps: tuple[float, float] = (0.3, 0.2)  # forward, sideways
    turn_rps: float = 0.4
    #: The gait walks to the feet midpoint composed with ``velocity * lookahead_s`` (replanned when the command
    #: moves that goal by > 5 cm or 0.1 rad; a command below 5% of the range starts no walk).
    lookahead_s: float = 4.0
    grasp_gate_m: float = 0.03

    def __post_init__(self) -> None:
        if not all(lo < hi for lo, hi in zip(self.hand_low, self.hand_high, strict=True)):
            raise ValueError(f"TaskRanges: hand_low {self.hand_low} must be below hand_high {self.hand_high}")
        for name in ("hand_speed_mps", "turn_rps", "lookahead_s", "grasp_gate_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TaskRanges.{name} must be finite and > 0, got {value}")
        if not all(math.isfinite(v) and v > 0 for v in self.walk_mps):
            raise ValueError(f"TaskRanges.walk_mps must be finite and > 0, got {self.walk_mps}")

    @property
    def walk_scale(self) -> NDArray[np.float64]:
        return np.array([*self.walk_mps, self.turn_rps])

    def hand_point(self, a: NDArray[np.float64]) -> NDArray[np.float64]:
        lo, hi = np.array(self.hand_low), np.array(self.hand_high)
        return lo + 0.5 * (a + 1.0) * (hi - lo)

    def hand_action(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        lo, hi = np.array(self.hand_low), np.array(self.hand_high)
        return np.clip(2.0 * (p - lo) / (hi - lo) - 1.0, -1.0, 1.0)


@dataclass
class StepRecord:
    """What one env step's ticks did."""

    solve_ms: list[float] = field(default_factory=list)
    iterations: int = 0  # solver iterations, summed over the ticks
    failures: int = 0
    status: str = "none"  # the last tick's solver status ("none": no QP in this mode)
    fallback: str = "none"  # the last failed tick's fallback
    #: ticks answered by each fallback level (controllers.qp.FALLBACKS)
    fallbacks: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FALLBACKS, 0))
    effort: float = 0.0  # mean over ticks of mean((tau / tau_max)^2)
    ticks: int = 0

    def add(self, tau_normalised: NDArray[np.float64], sol: WbcSolution | None) -> None:
        # np.mean's sum and division without its per-call overhead (the same bits: a pairwise sum, then / n)
        mean_sq = float(np.add.reduce(tau_normalised * tau_normalised)) / tau_normalised.size
        self.effort += (mean_sq - self.effort) / (self.ticks + 1)
        self.ticks += 1
        if sol is not None:
            self.solve_ms.append(sol.solve_time_ms)
            self.iterations += sol.iterations
            self.status = sol.status
            if sol.failed:
                self.failures += 1
                self.fallback = sol.fallback
                self.fallbacks[sol.fallback] += 1


def encode_task_action(
    sim: G1Sim, cmd: FsmCommand | None, walk_goal: Pose2D | None, ranges: TaskRanges
) -> NDArray[np.float32]:
    """The state machine's command ``cmd`` as a task-mode action, at the present state (``sim.robot`` updated at
    it): the hand's target as the grasp point the task mode tracks (the hand, or the held object's centre), the
    walking velocity that makes the task mode's gait walk to ``walk_goal``, and the weld."""
    robot = sim.robot
    frame = pelvis_frame(robot)
    held = sim.grasp_active
    tracked = robot.placement(robot.frame_id(PAYLOAD_FRAME if held and robot.payload_mass > 0 else GRASP_HAND))
    if cmd is None or cmd.hand is None:
        hand = tracked.translation.copy()  # hold where it is
    else:
        h = cmd.hand
        p = from_frame(frame, h.position) if h.frame == "walk" else np.asarray(h.position, dtype=float)
        if (h.point == "object") != held:  # the command is for the other point: carry over their present offset
            other = robot.placement(robot.frame_id(GRASP_HAND if held else PAYLOAD_FRAME)).translation
            p = p + (tracked.translation - other)
        hand = p
    a = np.zeros(len(TASK_ACTIONS))
    a[0:3] = ranges.hand_action(to_frame(frame, hand))
    if cmd is not None and cmd.walking and walk_goal is not None:
        rel = np.array(feet_midpoint(robot).relative(walk_goal))
        a[3:6] = np.clip(rel / ranges.lookahead_s / ranges.walk_scale, -1.0, 1.0)
    a[6] = 1.0 if (cmd is not None and cmd.weld) else -1.0
    return a.astype(np.float32)


class _Monitor:
    """The state machine run as an observer once per env step (task and torque modes)."""

    def __init__(self, sim: G1Sim, config: FsmConfig) -> None:
        self.sim = sim
        self.fsm = LocoManipStateMachine(task_geometry(sim), config)
        self.command: FsmCommand | None = None
        self.walk_goal: Pose2D | None = None

    def step(self, gait_done: bool | None) -> None:
        """``gait_done=None``: a walk counts as done when the robot stands still (no gait: torque mode)."""
        sim = self.sim
        sim.read_state()
        if gait_done is None:
            gait_done = float(np.linalg.norm(sim.robot.data.vcom[0])) < self.fsm.config.settle_speed_mps
        self.command = self.fsm.step(measure_fsm_inputs(sim, gait_done=gait_done))
        if self.command.walk_goal is not None:
            self.walk_goal = self.command.walk_goal


class _Layer:
    """What every layer reports: the state machine (:attr:`_source`'s: the expert, or the observing monitor), its
    command and walking goal, and the expert's action in task-mode encoding."""

    sim: G1Sim
    ranges: TaskRanges

    @property
    def _source(self) -> LocoManipExpert | _Monitor:
        return self.monitor

    @property
    def command(self) -> FsmCommand | None:
        return self._source.command

    @property
    def walk_goal(self) -> Pose2D | None:
        return self._source.walk_goal

    @property
    def fsm(self) -> LocoManipStateMachine:
        return self._source.fsm

    @property
    def phase(self) -> Phase:
        return self.fsm.phase

    def expert_action(self) -> NDArray[np.float32]:
        """The scripted expert's present command as a task-mode action (the model updated at the present state)."""
        return encode_task_action(self.sim, self.command, self.walk_goal, self.ranges)

    def expert_goal_action(self) -> NDArray[np.float32]:
        """:meth:`expert_action` with the hand's target at the end of its present path segment instead of the
        timed sample along it (:meth:`LocoManipStateMachine.hand_goal`): a function of the state, for learners."""
        cmd = self.command
        if cmd is not None and cmd.hand is not None:
            cmd = replace(cmd, hand=self.fsm.hand_goal(self.sim.time))
        return encode_task_action(self.sim, cmd, self.walk_goal, self.ranges)


class ResidualLayer(_Layer):
    """The expert ticks every physics step; the action shifts its references through the governor (module
    docstring; :mod:`g1_locomanip_env.governor`)."""

    name = "residual"

    def __init__(self, sim: G1Sim, control_dt: float, scales: ResidualScales, ranges: TaskRanges,
                 fsm: FsmConfig, governor: GovernorConfig) -> None:
        self.sim, self.control_dt, self.scales, self.ranges, self.fsm_config = sim, control_dt, scales, ranges, fsm
        self.governor = g = governor
        self.size = len(RESIDUAL_ACTIONS)
        self.expert: LocoManipExpert | None = None
        self._hand = CriticallyDamped(3, g.hand_tau_s)
        self._com = CriticallyDamped(3, g.com_tau_s)
        self._walk = CriticallyDamped(3, g.walk_tau_s)

    def reset(self) -> None:
        self.expert = LocoManipExpert(self.sim, fsm_config=self.fsm_config)
        for f in (self._hand, self._com, self._walk):
            f.reset()
        self._goal_shift = np.zeros(3)
        self._goal_of: Pose2D | None = None  # the walk goal _goal_shift belongs to

    def run(self, a: NDArray[np.float64], n: int) -> StepRecord:
        sim, ex, g = self.sim, self.expert, self.governor
        t0 = time.perf_counter()
        r = a * self.scales.scale()
        R = rz(pelvis_frame(sim.robot).yaw)
        walking = ex.command is not None and ex.command.walking
        c = ex.controller
        hand_cmd = R @ r[0:3]
        com_cmd = R @ r[3:6]
        if com_cmd.any():
            com_cmd = clamp_com_offset(sim, c.com.position_ref, com_cmd, walking, g.com_margin_m)
        goal_shift = self._walk_goal_shift(r, R, walking)
        rec = StepRecord()
        limit = sim.bridge.tau_limit
        timer = sim.timer
        for k in range(n):
            hand = self._hand.step(hand_cmd, sim.timestep)
            com = self._com.step(com_cmd, sim.timestep)
            ex.set_residual(self._hand_offset(hand), com if com.any() else None,
                            goal_shift if k == 0 else None, replan=(g.replan_m, g.replan_rad))
            timer.add(REFERENCES, t0)  # the governor's part of this tick's references
            sol = ex.tick()
            sim.step_physics()
            rec.add(sol.tau / limit, sol)
            if sim.unstable():
                break
            t0 = time.perf_counter()
        return rec

    def _hand_offset(self, offset: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The smoothed hand residual made feasible against the expert's present target (None: no residual)."""
        if not offset.any():
            return None
        task = self.expert.controller.hands[GRASP_HAND]
        if not task.enabled:
            return offset
        ref = task.pose_ref.translation
        point = "object" if task.frame == PAYLOAD_FRAME else "hand"
        return clamp_hand_target(self.sim, ref + offset, point, self.governor, expert=ref) - ref

    def _walk_goal_shift(self, r: NDArray[np.float64], R: NDArray[np.float64], walking: bool):
        """The present walk's goal shift: the smoothed walking command (heading axes) integrated, bounded, and cut
        short of the tables; None while not walking. A new walk starts from no shift."""
        ex, g = self.expert, self.governor
        vel = self._walk.step(np.array([*(R[:2, :2] @ r[6:8]), r[8]]), self.control_dt)
        if not walking or ex.walk_goal is None:
            self._goal_of = ex.walk_goal
            return None
        if ex.walk_goal is not self._goal_of:
            self._goal_shift, self._goal_of = np.zeros(3), ex.walk_goal
        if not (vel.any() or self._goal_shift.any()):
            return self._goal_shift
        s = self._goal_shift + vel * self.control_dt
        norm = math.hypot(s[0], s[1])
        if norm > g.goal_shift_max_m:
            s[:2] *= g.goal_shift_max_m / norm
        s[2] = min(max(s[2], -g.goal_shift_max_rad), g.goal_shift_max_rad)
        w = ex.walk_goal
        goal = clamp_walk_goal(self.sim, feet_midpoint(self.sim.robot), Pose2D(w.x + s[0], w.y + s[1], w.yaw + s[2]),
                               g.table_standoff_m)
        self._goal_shift = np.array([goal.x - w.x, goal.y - w.y, s[2]])
        return self._goal_shift

    @property
    def _source(self) -> LocoManipExpert:
        return self.expert


class TaskLayer(_Layer):
    """The action is the task-space command; the layer's own controller and gait track it through the governor
    (module docstring; :mod:`g1_locomanip_env.governor`)."""

    name = "task"

    def __init__(self, sim: G1Sim, control_dt: float, ranges: TaskRanges, fsm: FsmConfig, governor: GovernorConfig,
                 wbc_config: WbcConfig | None = None, com_shift_s: float = 1.0) -> None:
        self.sim, self.control_dt, self.ranges, self.fsm_config = sim, control_dt, ranges, fsm
        self.governor = governor
        base = wbc_config or EXPERT_WBC_CONFIG
        self.wbc_config = replace(base, dt=sim.timestep)
        self.gait_config = GaitConfig(dt=sim.timestep)
        self.com_shift_s = com_shift_s
        self.size = len(TASK_ACTIONS)
        self._hand = CriticallyDamped(3, governor.hand_tau_s)

    def reset(self) -> None:
        sim, robot = self.sim, self.sim.robot
        robot.detach_payload()
        self.controller = c = WholeBodyController(robot, self.wbc_config)
        c.hold_current(sim.read_state())
        c.set_hand_active(GRASP_HAND, True)
        self.tracker = GaitTracker(c, self.gait_config)
        self.loop = WbcLoop(sim, c)
        hand = robot.placement(robot.frame_id(GRASP_HAND))
        self._hand_rotation = hand.rotation.copy()  # (the expert's hand task is position-only)
        self._hand_ref = hand.translation.copy()  # the rate-limited target the filter follows
        self._hand.reset(self._hand_ref)
        self._goal: Pose2D | None = None
        self._com_plan: TimedSegment | None = None
        self.monitor = _Monitor(sim, self.fsm_config)
        self.monitor.step(gait_done=False)

    @property
    def gait_done(self) -> bool:
        return self.tracker.pattern is not None and self.tracker.done(self.sim.time)

    def run(self, a: NDArray[np.float64], n: int) -> StepRecord:
        sim, robot, c, rg, g = self.sim, self.sim.robot, self.controller, self.ranges, self.governor
        dt = self.control_dt
        t = sim.time
        sim.read_state()
        timer = sim.timer
        t0 = time.perf_counter()
        # grasp: weld and payload, and the CoM reference from the combined CoM back over the stance
        engage = a[6] > 0 and not sim.grasp_active and at_grasp_pose(sim, self.fsm_config, rg.grasp_gate_m)
        if engage or (a[6] <= 0 and sim.grasp_active):
            self._com_plan, _ = switch_grasp(sim, engage, t, c.com.position_ref.copy(), self.com_shift_s)
        task = c.hands[GRASP_HAND]
        point = PAYLOAD_FRAME if sim.grasp_active else GRASP_HAND
        if task.frame != point:  # the tracked point changed: the filter restarts where the new point is
            task.frame = point
            self._hand_ref = robot.placement(robot.frame_id(point)).translation.copy()
            self._hand.reset(self._hand_ref)
        # hand: the commanded point made feasible, approached at a bounded speed; the reference follows that through
        # the filter
        target = clamp_hand_target(sim, from_frame(pelvis_frame(robot), rg.hand_point(a[0:3])),
                                   "object" if point == PAYLOAD_FRAME else "hand", g)
        delta = target - self._hand_ref
        step = rg.hand_speed_mps * dt
        dist = float(np.linalg.norm(delta))
        if dist > step:
            delta *= step / dist
        self._hand_ref = self._hand_ref + delta
        # walking: a goal ahead of the feet midpoint (the walk follows a changing command by replanning, at most
        # once a step: no filter here, so that a walk starts on the step it is commanded)
        v = a[3:6]
        if np.max(np.abs(v)) > 0.05:
            self._walk_to(feet_midpoint(robot).compose(*(v * rg.walk_scale * rg.lookahead_s)), t)
        rec = StepRecord()
        limit = sim.bridge.tau_limit
        for _ in range(n):
            tk = sim.time
            if self.tracker.pattern is not None:
                self.tracker.update(tk)
            if self._com_plan is not None:
                c.com.set_reference(*self._com_plan.sample(tk), check=False)
            p = self._hand.step(self._hand_ref, sim.timestep)
            task.set_reference(pin.SE3(self._hand_rotation, p.copy()), np.concatenate([self._hand.v, np.zeros(3)]))
            timer.add(REFERENCES, t0)
            sol = self.loop.tick()
            sim.step_physics()
            rec.add(sol.tau / limit, sol)
            if sim.unstable():
                return rec
            t0 = time.perf_counter()
        self.monitor.step(self.gait_done)
        timer.add(STATE_MACHINE, t0)
        return rec

    def _walk_to(self, goal: Pose2D, t: float) -> None:
        """Walk to ``goal`` (cut short of the tables): start a walk, or replan the present one at its next step
        boundary if the goal moved by more than the governor's hysteresis (an inadmissible plan keeps the present
        one)."""
        g, tr = self.governor, self.tracker
        goal = clamp_walk_goal(self.sim, feet_midpoint(self.sim.robot), goal, g.table_standoff_m)
        try:
            if tr.pattern is None or tr.done(t):
                tr.start(t, goal)
                self._goal, self._com_plan = goal, None
            elif tr.can_replan(t) and self._goal is not None:
                dx, dy, dyaw = self._goal.relative(goal)
                if math.hypot(dx, dy) > g.replan_m or abs(dyaw) > g.replan_rad:
                    tr.set_goal(t, goal)
                    self._goal = goal
        except ValueError:  # no admissible footstep plan to that goal
            pass


class TorqueLayer(_Layer):
    """The action is the torques, held over the env step, and the grasp (module docstring)."""

    name = "torque"

    def __init__(self, sim: G1Sim, ranges: TaskRanges, fsm: FsmConfig) -> None:
        self.sim, self.ranges, self.fsm_config = sim, ranges, fsm
        self.size = sim.robot.na + 1

    def reset(self) -> None:
        self.monitor = _Monitor(self.sim, self.fsm_config)
        self.monitor.step(gait_done=None)

    def run(self, a: NDArray[np.float64], n: int) -> StepRecord:
        sim = self.sim
        if a[-1] > 0 and not sim.grasp_active:
            sim.read_state()
            if at_grasp_pose(sim, self.fsm_config, self.ranges.grasp_gate_m):
                sim.set_grasp(True)
        elif a[-1] <= 0 and sim.grasp_active:
            sim.set_grasp(False)
        sim.bridge.write_torques(sim.data, a[:-1] * sim.bridge.tau_limit)
        sim.step_physics(n)
        rec = StepRecord()
        rec.effort, rec.ticks = float(np.mean(a[:-1] ** 2)), n
        if not sim.unstable():
            self.monitor.step(gait_done=None)  # no gait in this mode: walks end when the robot stands still
        return rec

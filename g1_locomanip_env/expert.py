"""The privileged scripted expert on the simulator: state machine + gait + whole-body QP, one tick per 2 ms.

Each :meth:`LocoManipExpert.tick`: read the MuJoCo state, update the Pinocchio model, measure what the state
machine needs (hand pose and speed, CoM speed, stance, object pose and its contact with the target surface,
weld, fall), step the state machine, turn its command into task references (gait, CoM, hand, stance) and the
weld, solve the QP and write the torques to ``ctrl``. It is privileged: it reads the object's pose, mass and
inertia from the simulator.

Payload: when the weld engages, the object's mass and inertia (from the MuJoCo model, at the relative pose the
weld captured) are added to the Pinocchio link that holds it (:meth:`G1WholeBodyModel.attach_payload`), so the
QP's M, h and CoM include it. The CoM task's target moves to the combined robot + object CoM at that instant
(no jump) and then, over ``com_shift_s``, back over the stance; at release the reverse.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.expert import FsmCommand, FsmConfig, FsmInputs, LocoManipStateMachine, Phase, TaskGeometry
from controllers.gait import GaitConfig, Pose2D, midpoint
from controllers.ik import whole_body_ik
from controllers.locomotion import GaitTracker
from controllers.qp import WbcSolution
from controllers.robot_description import FEET, sole_frame_name
from controllers.robot_model import PAYLOAD_FRAME, PAYLOAD_HAND
from controllers.trajectory import QuinticSegment, SO3Path
from controllers.wbc import TaskGains, WbcConfig, WholeBodyController
from g1_locomanip_env.wbc_loop import WbcLoop

if TYPE_CHECKING:
    from controllers.robot_model import G1WholeBodyModel
    from g1_locomanip_env.env import G1LocoManipEnv

__all__ = [
    "EXPERT_WBC_CONFIG",
    "LocoManipExpert",
    "engage_grasp",
    "feet_midpoint",
    "measure_fsm_inputs",
    "object_surface_force",
    "pelvis_frame",
    "release_grasp",
    "task_geometry",
]

GRASP_HAND = PAYLOAD_HAND
#: The capstone's controller: the default weights, a stiffer hand (kp 400: the reach error at the grasp is the
#: hand task's steady-state error against posture and balance).
EXPERT_WBC_CONFIG = WbcConfig(hands=TaskGains(kp=400.0, weight=10.0))


def task_geometry(env: G1LocoManipEnv) -> TaskGeometry:
    """The episode's geometry from the simulator (privileged): object pose and size, target, surface heights."""
    scene, data, h = env.scene_config, env.data, env.handles
    return TaskGeometry(
        object_position=tuple(float(v) for v in data.xpos[h.object_body]),
        object_half_size=tuple(float(v) for v in scene.object_half_size_m),
        place_target_xy=tuple(float(v) for v in scene.place_target_xy_m),
        place_surface_z=float(scene.place_table.height_m),
        pick_surface_z=float(scene.pick_table.height_m),
    )


def object_surface_force(env: G1LocoManipEnv, surface_geom: int) -> float:
    """Normal force (N) between the object and ``surface_geom`` this instant."""
    m, d, obj = env.model, env.data, env.handles.object_geom
    if d.ncon == 0:
        return 0.0
    g = d.contact.geom  # (ncon, 2)
    pair = ((g[:, 0] == obj) & (g[:, 1] == surface_geom)) | ((g[:, 0] == surface_geom) & (g[:, 1] == obj))
    force, total = np.zeros(6), 0.0
    for i in np.flatnonzero(pair):
        mujoco.mj_contactForce(m, d, int(i), force)
        total += max(force[0], 0.0)
    return total


def pelvis_frame(robot: G1WholeBodyModel) -> Pose2D:
    """The pelvis as measured (xy and heading) at the model's present state: the frame of "walk" hand commands,
    so that what the hand holds while walking is held relative to the body."""
    T = robot.placement(robot.frame_id("pelvis"))
    return Pose2D(float(T.translation[0]), float(T.translation[1]), math.atan2(T.rotation[1, 0], T.rotation[0, 0]))


def feet_midpoint(robot: G1WholeBodyModel) -> Pose2D:
    """Feet midpoint and mean heading, from the soles at the model's present state."""
    soles = []
    for foot in FEET:
        T = robot.placement(robot.frame_id(sole_frame_name(foot)))
        soles.append(Pose2D(T.translation[0], T.translation[1], math.atan2(T.rotation[1, 0], T.rotation[0, 0])))
    return midpoint(*soles)


def object_weight_n(env: G1LocoManipEnv) -> float:
    return float(env.model.body_mass[env.handles.object_body]) * float(np.linalg.norm(env.model.opt.gravity))


def measure_fsm_inputs(env: G1LocoManipEnv, robot: G1WholeBodyModel, *, gait_done: bool) -> FsmInputs:
    """What the state machine needs, measured now (``robot`` updated at the simulator's present state)."""
    hand_fid = robot.frame_id(GRASP_HAND)
    hand = robot.placement(hand_fid)
    hand_speed = float(np.linalg.norm(robot.jacobian_lwa(hand_fid)[:3] @ robot.v))
    believed_weight = env.believed_object_mass_kg * float(np.linalg.norm(env.model.opt.gravity))
    on_surface = object_surface_force(env, env.handles.place_table_top) >= 0.2 * believed_weight
    return FsmInputs(
        t=float(env.data.time),
        hand_position=hand.translation.copy(),
        hand_rotation=hand.rotation.copy(),
        hand_speed_mps=hand_speed,
        com_speed_mps=float(np.linalg.norm(robot.data.vcom[0])),
        robot_pose=feet_midpoint(robot),
        walk_frame=pelvis_frame(robot),
        gait_done=bool(gait_done),
        weld_engaged=env.grasp_active,
        object_position=env.data.xpos[env.handles.object_body].copy(),
        object_on_target_surface=bool(on_surface),
        fallen=env.fallen(),
    )


def _object_inertia_in_hand(env: G1LocoManipEnv) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Mass, CoM (hand frame) and rotational inertia about the CoM (hand axes) of the object, from MuJoCo; the mass
    (and the inertia with it) as the controller believes it, ``env.believed_object_mass_kg`` (the scene's mass,
    unless a :class:`Perturbation` made the object heavier without telling the controller)."""
    m, d, obj = env.model, env.data, env.handles.object_body
    scale = env.believed_object_mass_kg / float(m.body_mass[obj])
    hand = m.body(GRASP_HAND).id
    R_hand = d.xmat[hand].reshape(3, 3)
    R_inertial = d.ximat[obj].reshape(3, 3)  # principal axes of the object's inertia, world
    offset = R_hand.T @ (d.xipos[obj] - d.xpos[hand])
    R = R_hand.T @ R_inertial
    inertia = R @ np.diag(m.body_inertia[obj]) @ R.T
    return float(m.body_mass[obj]) * scale, offset, inertia * scale


def engage_grasp(env: G1LocoManipEnv, robot: G1WholeBodyModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weld the object to the hand where it is and add it to the model's hand link (privileged: its mass and
    inertia from MuJoCo). Returns the model's CoM before and after (the model stays at its present state)."""
    env.set_grasp(True)
    mass, offset, inertia = _object_inertia_in_hand(env)
    q, v = robot.q.copy(), robot.v.copy()
    before = robot.com(q)
    robot.attach_payload(mass, offset, inertia)
    robot.update(q, v)
    return before, robot.com(q)


def release_grasp(env: G1LocoManipEnv, robot: G1WholeBodyModel) -> NDArray[np.float64]:
    """Release the weld and take the object out of the model; returns the model's CoM after."""
    env.set_grasp(False)
    q, v = robot.q.copy(), robot.v.copy()
    robot.detach_payload()
    robot.update(q, v)
    return robot.com(q)


@dataclass
class _Plan:
    """A reference path started at ``t0``: ``segment.sample(t - t0)`` (a quintic or an SO(3) path)."""

    t0: float
    segment: QuinticSegment | SO3Path

    def sample(self, t: float):
        return self.segment.sample(t - self.t0)


class LocoManipExpert:
    """Runs one capstone episode on ``env`` (already reset). ``tick()`` once per physics step."""

    def __init__(
        self,
        env: G1LocoManipEnv,
        *,
        solver: str = "proxsuite",
        fsm_config: FsmConfig | None = None,
        wbc_config: WbcConfig | None = None,
        gait_config: GaitConfig | None = None,
        com_shift_s: float = 1.0,
    ) -> None:
        self.env = env
        base = wbc_config or EXPERT_WBC_CONFIG
        self.wbc_config = replace(base, qp=replace(base.qp, solver=solver), dt=env.model.opt.timestep)
        self.fsm_config = fsm_config or FsmConfig()
        self.gait_config = gait_config or GaitConfig(dt=env.model.opt.timestep)
        self.com_shift_s = com_shift_s
        self.reset()

    def reset(self) -> None:
        """Start over on the env's present (freshly reset) episode."""
        env = self.env
        env.robot.detach_payload()
        self.controller = WholeBodyController(env.robot, self.wbc_config)
        self.controller.hold_current(env.bridge.state(env.data))
        self.tracker = GaitTracker(self.controller, self.gait_config)
        self.loop = WbcLoop(env.model, env.data, env.bridge, self.controller)
        self.geometry = task_geometry(env)
        self.fsm = LocoManipStateMachine(self.geometry, self.fsm_config)
        self.robot = env.robot
        self._pelvis_fid = self.robot.frame_id("pelvis")
        self._com_plan: _Plan | None = None
        self._posture_plan: _Plan | None = None
        self._pelvis_plan: _Plan | None = None
        self._plans_seen = 0
        self.stand_posture = self.controller.posture.joints_ref.copy()
        self._steps_before = 0  # steps of the walks finished before the present one
        self.grasp_com_shift_m: NDArray[np.float64] | None = None  # combined - robot CoM at the weld
        self.command: FsmCommand | None = None
        self.inputs: FsmInputs | None = None
        self.solution: WbcSolution | None = None
        self.object_weight_n = env.believed_object_mass_kg * float(np.linalg.norm(env.model.opt.gravity))
        self.walk_goal: Pose2D | None = None  # the goal the state machine gave the present (or last) walk
        self._goal_shift = np.zeros(3)  # (dx, dy, dyaw) of the walk goal asked by set_residual

    # ------------------------------------------------------------------ tick
    def tick(self) -> WbcSolution:
        """Measure, step the state machine, set the references, solve; torques are written to ``ctrl``."""
        env, robot = self.env, self.robot
        t = float(env.data.time)
        t0 = time.perf_counter()  # the state read and model update belong to the QP tick's recorded time
        state = env.bridge.state(env.data)
        robot.update(state.q, state.v)
        read_ms = (time.perf_counter() - t0) * 1e3
        self.inputs = self._measure(t)
        self.command = self.fsm.step(self.inputs)
        self._apply(self.command, t)  # leaves the model at this state (payload changes and plans re-update it)
        self.solution = self.loop.tick(state, read_ms=read_ms)  # its tick time: state read + update + QP + ctrl
        return self.solution

    @property
    def phase(self) -> Phase:
        return self.fsm.phase

    @property
    def steps_taken(self) -> int:
        p = self.tracker.pattern
        now = 0 if p is None else p.sample(float(self.env.data.time)).step_index
        return self._steps_before + now

    # ------------------------------------------------------------------ measurement
    def walk_frame(self) -> Pose2D:
        """Frame of "walk" hand commands (:func:`pelvis_frame`): the arm does not take part in the gait's sway."""
        return pelvis_frame(self.robot)

    def robot_pose(self) -> Pose2D:
        return feet_midpoint(self.robot)

    @property
    def gait_done(self) -> bool:
        return self.tracker.pattern is not None and self.tracker.done(float(self.env.data.time))

    def _measure(self, t: float) -> FsmInputs:
        return measure_fsm_inputs(self.env, self.robot, gait_done=self.gait_done)

    # ------------------------------------------------------------------ residuals (the env's residual mode)
    def set_residual(
        self,
        hand_offset: NDArray[np.float64] | None = None,
        com_offset: NDArray[np.float64] | None = None,
        goal_shift: NDArray[np.float64] | None = None,
    ) -> None:
        """Residuals on the references this expert sets, held until changed: a shift (m, world) of the hand's
        target (whatever point it tracks, while its task is on) and of the CoM target, and a shift
        ``(dx, dy, dyaw)`` (m, m, rad; world) of the present walk's goal. ``None`` (or zeros) for none: the
        references are then exactly the expert's. A goal shift takes effect at the walk's next step boundary;
        it is replanned at most once per step, when it differs from the planned one by > 5 mm or 0.01 rad."""
        c = self.controller
        c.hands[GRASP_HAND].set_offset(hand_offset if hand_offset is not None and np.any(hand_offset) else None)
        c.com.set_offset(com_offset if com_offset is not None and np.any(com_offset) else None)
        if goal_shift is None:
            return
        goal_shift = np.asarray(goal_shift, dtype=float)
        d = goal_shift - self._goal_shift
        if max(abs(d[0]), abs(d[1])) <= 5e-3 and abs(d[2]) <= 0.01:
            return
        t, tracker = float(self.env.data.time), self.tracker
        walking = self.command is not None and self.command.walking and self.walk_goal is not None
        if walking and tracker.pattern is not None and not tracker.done(t) and not tracker.replan_pending:
            g = self.walk_goal
            tracker.set_goal(t, Pose2D(g.x + goal_shift[0], g.y + goal_shift[1], g.yaw + goal_shift[2]))
            self._goal_shift = goal_shift.copy()

    # ------------------------------------------------------------------ command -> references
    def _apply(self, cmd: FsmCommand, t: float) -> None:
        env, c = self.env, self.controller
        if cmd.weld and not env.grasp_active:
            self._engage(t)
        elif not cmd.weld and env.grasp_active:
            self._release(t)
        if cmd.walk_goal is not None:
            if self.tracker.pattern is not None:
                self._steps_before += self.tracker.pattern.n_steps
            self.tracker.start(t, cmd.walk_goal)
            self.walk_goal, self._goal_shift = cmd.walk_goal, np.zeros(3)
            self._com_plan = self._pelvis_plan = None  # the gait owns the CoM and the pelvis from here
        if not cmd.walking and cmd.hand is not None and self.fsm.plan_count != self._plans_seen:
            self._plan_body(t)
        self._plans_seen = self.fsm.plan_count
        if self._posture_plan is not None:
            c.posture.set_reference(*self._posture_plan.sample(t))
        if cmd.walking:
            self.tracker.update(t)
        else:
            c.set_stance(True, True)
            if self._com_plan is not None:
                c.com.set_reference(*self._com_plan.sample(t))
            if self._pelvis_plan is not None:
                c.pelvis.set_reference(*self._pelvis_plan.sample(t))
        task = c.hands[GRASP_HAND]
        if cmd.hand is None:
            if task.enabled:
                c.set_hand_active(GRASP_HAND, False)
                # the posture takes the arm (and the rest of the body) back to the stand pose
                now = c.posture.joints_ref.copy()
                self._posture_plan = _Plan(t, QuinticSegment.between(now, self.stand_posture, self.com_shift_s))
                self._pelvis_plan = None
            return
        if not task.enabled:
            c.set_hand_active(GRASP_HAND, True)
        h = cmd.hand
        task.frame = PAYLOAD_FRAME if h.point == "object" else GRASP_HAND
        p, R, v, a = h.position, h.rotation, h.velocity, h.acceleration
        if h.frame == "walk":
            p, R, v, a = self._from_walk_frame(p, R, v, a)
        task.set_reference(
            pin.SE3(R, p), np.concatenate([v, h.angular_velocity]), np.concatenate([a, h.angular_acceleration])
        )

    def _plan_body(self, t: float) -> None:
        """Whole-body plan for the hand path the state machine just planned: an IK configuration with the hand at
        the path's end (feet and CoM where their references are) gives the posture and pelvis orientation the
        posture and pelvis tasks move to over the same duration, so that no task fights the hand at the end."""
        frame, point, goal, duration = self.fsm.hand_path
        c, robot = self.controller, self.robot
        if frame == "walk":
            goal = self._from_walk_frame(goal, np.eye(3), np.zeros(3), np.zeros(3))[0]
        target_frame = PAYLOAD_FRAME if point == "object" else GRASP_HAND
        q, v = robot.q.copy(), robot.v.copy()
        plan = whole_body_ik(robot, q, {target_frame: goal}, com_target=c.com.position_ref.copy())
        self._posture_plan = _Plan(t, QuinticSegment.between(c.posture.joints_ref.copy(), plan.q[7:], duration))
        pelvis = robot.fk_frame(plan.q, "pelvis").rotation  # moves the model to plan.q ...
        self._pelvis_plan = _Plan(t, SO3Path(c.pelvis.rotation_ref.copy(), pelvis, duration))
        robot.update(q, v)  # ... and back to the present state

    def _from_walk_frame(self, p, R_rel, v, a):
        """Walk-frame (pelvis xy and heading; z absolute) pose/velocity/acceleration in the world. The frame's
        own velocity is the pelvis's measured one (its turning rate and acceleration are neglected)."""
        f = self.walk_frame()
        cy, sy = math.cos(f.yaw), math.sin(f.yaw)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        origin = np.array([f.x, f.y, 0.0])
        v_pelvis = self.robot.jacobian_lwa(self._pelvis_fid)[:3] @ self.robot.v
        v_pelvis[2] = 0.0
        return origin + R @ p, R @ R_rel, R @ v + v_pelvis, R @ a

    def _engage(self, t: float) -> None:
        before, after = engage_grasp(self.env, self.robot)
        self.grasp_com_shift_m = after - before
        target = self.controller.com.position_ref.copy()  # over the stance
        self._com_plan = _Plan(t, QuinticSegment.between(after, target, self.com_shift_s))

    def _release(self, t: float) -> None:
        after = release_grasp(self.env, self.robot)
        target = self.controller.com.position_ref.copy()
        self._com_plan = _Plan(t, QuinticSegment.between(after, target, self.com_shift_s))

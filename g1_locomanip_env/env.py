"""``G1LocoManip-v0``: the Unitree G1 23-DOF at two tables with a box to carry, simulated by MuJoCo under torque
control, with the whole-body QP as the action-space layer.

Task: walk to the pick table, grasp the box (a weld: the G1's rubber hands have no fingers), lift it, carry it to
the place table, put it down on the target, release it, step back.

## Action spaces (``action_mode``; every action is a float32 ``Box(-1, 1)``)
The policy acts every ``control_dt`` (default 0.02 s: 50 Hz); inside ``step`` the physics runs in 2 ms steps and,
in the QP modes, the whole-body QP runs once per physics step (:mod:`g1_locomanip_env.layers`).

* ``"residual"`` (default), 9: the scripted expert (state machine + gait + QP) runs every tick; the action shifts
  its references: ``hand_dx/dy/dz`` (x ``ResidualScales.hand_m``, walking-frame axes: pelvis heading, z up) the
  left hand's target (the hand, or the held object's centre), ``com_dx/dy/dz`` (x ``com_m``) the CoM target,
  ``walk_vx/vy/wz`` (x ``walk_mps``, ``turn_rps``) the rate at which the present walk's goal moves (replanned
  at the next step boundary). A zero action is the expert exactly. (The expert's hand task is position-only:
  the 5-joint arm cannot hold the hand's orientation while it positions it, so there is no orientation residual.)
* ``"task"``, 7: ``hand_x/y/z`` the left hand's grasp point (the hand, or the held object's centre) in the box
  ``TaskRanges.hand_low..hand_high`` (walking frame in x, y; z absolute), approached at up to ``hand_speed_mps``;
  ``walk_vx/vy/wz`` a walking velocity command (x ``walk_mps``, ``turn_rps``; the gait walks to the feet midpoint
  composed with velocity x ``lookahead_s``); ``grasp`` (> 0: weld on, < = 0: off).
* ``"torque"``, 24: 23 joint torques in ``ACTUATED_JOINTS`` order, scaled by each joint's effort limit and held
  over the env step, then ``grasp``.

Grasp: the weld engages only with the hand within ``TaskRanges.grasp_gate_m`` of the expert's grasp pose over the
object (otherwise the command is ignored). Finite actions outside ``[-1, 1]`` are clipped to it; a non-finite or
wrongly shaped action raises ``ValueError`` and leaves the simulation untouched.

## Observation space
``Box(low, high, (88,), float32)``, positions and velocities of the base, hand, object and target in the pelvis
frame (bounds far past anything physical; values are clipped to them):

=====  ===========================  ===============================================
slice  name                         meaning
=====  ===========================  ===============================================
0:23   ``joint_pos``                joint angles (rad), ``ACTUATED_JOINTS`` order
23:46  ``joint_vel``                joint rates (rad/s)
46     ``base_height``              pelvis height above the floor (m)
47:50  ``gravity_base``             unit gravity direction in the pelvis frame
50:53  ``base_lin_vel``             pelvis linear velocity, pelvis axes (m/s)
53:56  ``base_ang_vel``             pelvis angular velocity, pelvis axes (rad/s)
56:59  ``object_pos``               object centre relative to the pelvis, pelvis axes (m)
59:65  ``object_rot6``              first two columns of R_pelvis_object
65:68  ``hand_pos``                 left hand frame relative to the pelvis (m)
68:71  ``target_pos``               placement target on the place table's top, relative to the pelvis (m)
71:84  ``phase``                    state machine phase, one-hot (``Phase`` order)
84:88  ``contacts``                 left foot, right foot on the floor; weld engaged; object on the place table
=====  ===========================  ===============================================

The phase is the scripted expert's state machine: in residual mode the expert's own; in task and torque modes
the same state machine observing the measured state once per step (in torque mode a walk counts as done when
the robot stands still).

## Rewards
Dense stage terms ``approach``, ``grasp``, ``lift``, ``carry``, ``place`` (each the step's change of that stage's
weighted progress: potential-based shaping, so an episode's stage rewards add up to the progress it made and
lingering gains nothing), plus ``success``, minus ``fall``, ``drop`` and ``effort`` (:class:`RewardConfig`); each
is in ``info["reward_<term>"]`` and the reward is their sum.

## Episode end
Terminated on a fall (pelvis below ``fall_height_m``, or the simulation became unstable: ``info["unstable"]``), a
drop (object not held, below ``drop_height_m``), success (object resting on the place table within
``place_tolerance_m`` of the target, released, and the robot standing ``retreat_distance_m`` away from it), and in
residual mode when the expert's state machine has FAILED (a phase timed out: ``info["expert_failed"]``; nothing
would move the task on); truncated by ``TimeLimit`` (3000 steps: 60 s at 50 Hz).

## Info (plain Python / numpy values)
``time_s``, ``phase`` (name), ``phase_index``, ``success``, ``fallen``, ``dropped``, ``unstable``,
``expert_failed``, ``grasp_active``,
``placement_error_m``, ``qp_status`` (last tick's solver status, "none" in torque mode), ``qp_iterations`` (summed
over the step's ticks), ``qp_failures`` (this step), ``qp_failures_total`` (episode), ``qp_fallback`` (last failed
tick's fallback, or "none"), ``expert_action`` (the scripted expert's command as a task-mode action, float32
(7,)), ``reward_<term>``. With ``qp_timing=True`` also ``qp_solve_ms`` (mean of the step's solver times; 0 in
torque mode) and ``qp_solve_ms_max``: off by default, because wall-clock times differ from run to run and the
info of a step must be a function of the seed and the actions (Gymnasium's checker tests exactly that).

## Start state
The ``stand`` keyframe: knees slightly bent, feet on the floor, the box on the pick table, the grasp weld off.
With ``randomize_scene``, ``reset(seed=s)`` draws the scene (:class:`SceneRandomization`; seed 0 is nominal);
``options={"object_mass_kg": m}`` overrides the object's mass; ``perturbation`` (:class:`Perturbation`) makes the
task harder on every reset.

## Arguments
``render_mode`` (None or "rgb_array"), ``action_mode``, ``control_dt`` (s, a multiple of the 2 ms physics
timestep), ``scene``, ``sim``, ``randomize_scene``, ``randomization``, ``perturbation``, ``residual_scales``,
``task_ranges``, ``fsm_config``, ``rewards``, ``width``/``height``/``camera`` of rendered frames,
``fall_height_m``, ``drop_height_m``, ``qp_timing``.

## Version history
* v0: residual, task and torque action modes; proprioception, object, target, phase, contacts.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.expert import FsmConfig, Phase
from controllers.robot_model import PAYLOAD_HAND, G1WholeBodyModel
from g1_locomanip_env.bridge import MujocoPinocchioBridge
from g1_locomanip_env.config import Perturbation, RewardConfig, SceneConfig, SceneRandomization, SimConfig
from g1_locomanip_env.scene import STAND_KEY, build_model

__all__ = ["ACTION_MODES", "G1LocoManipEnv"]

ACTION_MODES: tuple[str, ...] = ("residual", "task", "torque")

#: name -> (size, bound): each entry lies in [-bound, bound] (base height in [0, bound]); the bounds are far past
#: anything physical and observations are clipped to them, so the space always contains what it reports.
_OBS_LAYOUT: dict[str, tuple[int, float]] = {
    "joint_pos": (23, 2 * np.pi),
    "joint_vel": (23, 100.0),
    "base_height": (1, 10.0),
    "gravity_base": (3, 1.0),
    "base_lin_vel": (3, 50.0),
    "base_ang_vel": (3, 100.0),
    "object_pos": (3, 50.0),
    "object_rot6": (6, 1.0),
    "hand_pos": (3, 50.0),
    "target_pos": (3, 50.0),
    "phase": (len(Phase), 1.0),
    "contacts": (4, 1.0),
}
_ZERO_BASED = ("base_height", "phase", "contacts")
REWARD_TERMS: tuple[str, ...] = ("approach", "grasp", "lift", "carry", "place", "success", "fall", "drop", "effort")


def _obs_slices() -> dict[str, slice]:
    slices, start = {}, 0
    for name, (size, _) in _OBS_LAYOUT.items():
        slices[name] = slice(start, start + size)
        start += size
    return slices


def _obs_bounds() -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    high = np.concatenate([np.full(size, bound) for size, bound in _OBS_LAYOUT.values()]).astype(np.float32)
    low = -high
    for name in _ZERO_BASED:
        low[_obs_slices()[name]] = 0.0
    return low, high


class G1LocoManipEnv(gym.Env):
    """See the module docstring for the action modes, observation layout, rewards and episode end."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    OBS_SLICES: dict[str, slice] = _obs_slices()

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        action_mode: str = "residual",
        control_dt: float = 0.02,
        scene: SceneConfig | None = None,
        sim: SimConfig | None = None,
        width: int = 640,
        height: int = 480,
        camera: str = "track",
        fall_height_m: float = 0.5,
        drop_height_m: float = 0.4,
        randomize_scene: bool = False,
        randomization: SceneRandomization | None = None,
        perturbation: Perturbation | None = None,
        residual_scales=None,
        task_ranges=None,
        fsm_config: FsmConfig | None = None,
        rewards: RewardConfig | None = None,
        qp_timing: bool = False,
    ) -> None:
        from g1_locomanip_env.layers import ResidualLayer, ResidualScales, TaskLayer, TaskRanges, TorqueLayer

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}")
        for name, value, cls in (
            ("scene", scene, SceneConfig),
            ("sim", sim, SimConfig),
            ("randomization", randomization, SceneRandomization),
            ("perturbation", perturbation, Perturbation),
            ("residual_scales", residual_scales, ResidualScales),
            ("task_ranges", task_ranges, TaskRanges),
            ("fsm_config", fsm_config, FsmConfig),
            ("rewards", rewards, RewardConfig),
        ):
            if value is not None and not isinstance(value, cls):
                raise ValueError(f"{name} must be a {cls.__name__} or None, got {type(value).__name__}")
        for name, value in (("width", width), ("height", height)):
            if not isinstance(value, int) or isinstance(value, bool) or not 16 <= value <= 4096:
                raise ValueError(f"{name} must be an int in [16, 4096], got {value!r}")
        for name, value in (("fall_height_m", fall_height_m), ("drop_height_m", drop_height_m)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.nominal_scene = scene or SceneConfig()
        self.sim_config = sim or SimConfig()
        self.randomize_scene = bool(randomize_scene)
        self.randomization = randomization or SceneRandomization()
        self.perturbation = perturbation or Perturbation()
        self.reward_config = rewards or RewardConfig()
        self.fsm_config = fsm_config or FsmConfig()
        timestep = self.sim_config.timestep_s
        n_substeps = round(control_dt / timestep) if math.isfinite(control_dt) and control_dt > 0 else 0
        if n_substeps < 1 or abs(n_substeps * timestep - control_dt) > 1e-9:
            raise ValueError(
                f"control_dt must be a positive multiple of the physics timestep {timestep} s, got {control_dt!r}"
            )

        self._build(self.perturbation.apply(self.nominal_scene))
        self.believed_object_mass_kg = float(self.nominal_scene.object_mass_kg)
        if camera not in [self.model.camera(i).name for i in range(self.model.ncam)]:
            raise ValueError(
                f"camera must be one of {[self.model.camera(i).name for i in range(self.model.ncam)]}, got {camera!r}"
            )
        self.robot = G1WholeBodyModel(armature=self.sim_config.armature)
        self.render_mode = render_mode
        self.action_mode = action_mode
        self.control_dt = n_substeps * timestep
        self.n_substeps = n_substeps
        self.fall_height_m = float(fall_height_m)
        self.drop_height_m = float(drop_height_m)
        self.qp_timing = bool(qp_timing)
        self._width, self._height, self._camera = width, height, camera
        self._renderer: mujoco.Renderer | None = None
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.control_dt)}

        ranges = task_ranges or TaskRanges()
        if action_mode == "residual":
            self.layer = ResidualLayer(self, residual_scales or ResidualScales(), ranges, self.fsm_config)
        elif action_mode == "task":
            self.layer = TaskLayer(self, ranges, self.fsm_config)
        else:
            self.layer = TorqueLayer(self, ranges, self.fsm_config)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.layer.size,), dtype=np.float32)
        low, high = _obs_bounds()
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self._push_rng = np.random.default_rng(0)
        self._reset_sim()
        self._ready = False  # reset() must run before step()

    def _build(self, scene: SceneConfig) -> None:
        """Compile the MuJoCo model of ``scene`` (the Pinocchio model does not depend on it)."""
        self.scene_config = scene
        self.model, self.handles = build_model(scene, self.sim_config)
        self.data = mujoco.MjData(self.model)
        self.bridge = MujocoPinocchioBridge(self.model)
        self._stand_key = self.model.key(STAND_KEY).id
        self._pelvis = self.model.body("pelvis").id
        self._object_conaffinity = int(self.model.geom_conaffinity[self.handles.object_geom])
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Back to the ``stand`` keyframe. With ``randomize_scene``, a ``seed`` also draws the episode's scene
        (:class:`SceneRandomization`; seed 0: the nominal scene); without one, the scene comes from the env's
        generator (seeded by the last seeded reset). The model is rebuilt if the scene changed.
        ``options={"object_mass_kg": m}`` overrides the object's mass."""
        options = options or {}
        unknown = set(options) - {"object_mass_kg"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: ['object_mass_kg']")
        mass = options.get("object_mass_kg")
        if mass is not None and not (
            isinstance(mass, (int, float)) and not isinstance(mass, bool) and math.isfinite(mass) and mass > 0
        ):
            raise ValueError(f"options['object_mass_kg'] must be a finite number > 0, got {mass!r}")
        super().reset(seed=seed)
        if self.randomize_scene:
            # an unseeded reset (a vector env's auto-reset) draws the next scene from the env's own generator
            scene_seed = seed if seed is not None else int(self.np_random.integers(1, 2**31))
            scene = self.randomization.sample(self.nominal_scene, scene_seed)
        else:
            scene = self.nominal_scene
        if mass is not None:
            scene = replace(scene, object_mass_kg=float(mass))
        #: The object's mass as the controllers know it: the scene's, not a perturbation's (see Perturbation).
        self.believed_object_mass_kg = float(scene.object_mass_kg)
        scene = self.perturbation.apply(scene)
        if scene != self.scene_config:
            self._build(scene)
        self.robot.detach_payload()
        self._reset_sim()
        self._push_rng = np.random.default_rng(self.np_random.integers(2**63))
        self._push_until, self._next_push = -1.0, None
        self.layer.reset()
        self._episode = {"failures": 0, "object_z0": float(self.data.xpos[self.handles.object_body, 2]),
                         "stage": 0, "done": False}
        self._ready = True
        from g1_locomanip_env.layers import StepRecord

        measured = self._measure()
        self._episode["progress"] = self._progress(measured)
        info = self._info(measured, StepRecord(), dict.fromkeys(REWARD_TERMS, 0.0))
        return self._observe(measured), info

    def step(self, action: NDArray[np.floating]):
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        a = self._check_action(action)
        self._apply_push()
        record = self.layer.run(a, self.n_substeps)
        self._episode["failures"] += record.failures
        measured = self._measure()
        terms = self._reward_terms(measured, record)
        terminated = (measured["fallen"] or measured["dropped"] or measured["success"] or measured["unstable"]
                      or measured["expert_failed"])
        info = self._info(measured, record, terms)
        return self._observe(measured), float(sum(terms.values())), bool(terminated), False, info

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self._height, width=self._width)
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ state access
    def pinocchio_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(q, v)`` of the robot in Pinocchio's convention (see ``g1_locomanip_env.bridge``)."""
        state = self.bridge.state(self.data)
        return state.q, state.v

    def set_grasp(self, active: bool) -> None:
        """Engage or release the left-hand weld. On engaging, the weld holds the hand-object pose it finds; while
        it holds, the hands and the object do not collide (the weld is the grasp: a contact between the two welded
        bodies would only fight it and push the object out of the hand)."""
        weld = self.handles.grasp_weld
        self.model.geom_conaffinity[self.handles.object_geom] = 0 if active else self._object_conaffinity
        if active:
            hand, obj = self.model.eq_obj1id[weld], self.model.eq_obj2id[weld]
            T_w_hand = pin.XYZQUATToSE3(_xyzquat(self.data.xpos[hand], self.data.xquat[hand]))
            T_w_obj = pin.XYZQUATToSE3(_xyzquat(self.data.xpos[obj], self.data.xquat[obj]))
            T_hand_obj = T_w_hand.actInv(T_w_obj)
            xyzw = pin.Quaternion(T_hand_obj.rotation).coeffs()
            # eq_data of a weld: anchor (3), relpose position (3), relpose quaternion (w, x, y, z), torquescale.
            self.model.eq_data[weld, 0:3] = 0.0
            self.model.eq_data[weld, 3:6] = T_hand_obj.translation
            self.model.eq_data[weld, 6:10] = [xyzw[3], *xyzw[:3]]
        self.data.eq_active[weld] = bool(active)

    def step_physics(self, n: int = 1) -> None:
        """Advance MuJoCo by ``n`` timesteps with the current ``ctrl`` (for controllers that run per timestep)."""
        mujoco.mj_step(self.model, self.data, nstep=n)

    @property
    def grasp_active(self) -> bool:
        return bool(self.data.eq_active[self.handles.grasp_weld])

    @property
    def phase(self) -> Phase:
        """The state machine's phase (the expert's in residual mode, the observing one otherwise)."""
        return self.layer.phase

    def expert_task_action(self) -> NDArray[np.float32]:
        """The scripted expert's present command as a task-mode action (privileged: from the simulator state)."""
        return self.layer.expert_action()

    def fallen(self) -> bool:
        """The pelvis is below ``fall_height_m``."""
        return bool(self.data.xpos[self._pelvis, 2] < self.fall_height_m)

    def unstable(self) -> bool:
        """MuJoCo met a non-finite or huge acceleration in this episode (it then resets its state to the model's
        defaults and warns): the episode is over."""
        return int(self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number) > 0

    # ------------------------------------------------------------------ step pipeline
    def _reset_sim(self) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._stand_key)
        self.data.eq_active[:] = self.model.eq_active0
        self.model.geom_conaffinity[self.handles.object_geom] = self._object_conaffinity
        mujoco.mj_forward(self.model, self.data)

    def _check_action(self, action: NDArray[np.floating]) -> NDArray[np.float64]:
        a = np.asarray(action, dtype=float)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape} in {self.action_mode!r} mode, "
                             f"got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action has non-finite entries (NaN or inf); allowed: finite values, clipped to [-1, 1]")
        return np.clip(a, -1.0, 1.0)

    def _apply_push(self) -> None:
        """Pushes while the object is held (:class:`Perturbation`): on the pelvis, horizontal."""
        p, d, t = self.perturbation, self.data, float(self.data.time)
        d.xfrc_applied[self._pelvis, :] = 0.0
        if p.push_n <= 0:
            return
        if not self.grasp_active:
            self._next_push = None
            return
        if self._next_push is None:
            self._next_push = t + p.push_every_s * self._push_rng.uniform(0.5, 1.0)
        if t >= self._next_push:
            angle = self._push_rng.uniform(0.0, 2.0 * np.pi)  # drawn always: the same stream either way
            if p.push_direction_deg is not None:
                angle = math.radians(p.push_direction_deg)
            self._push_dir = np.array([np.cos(angle), np.sin(angle), 0.0])
            self._push_until, self._next_push = t + p.push_s, t + p.push_every_s
        if t < self._push_until:
            d.xfrc_applied[self._pelvis, 0:3] = p.push_n * self._push_dir

    def _measure(self) -> dict[str, Any]:
        """Task progress at the present state (the reward, termination, observation and info read it)."""
        from g1_locomanip_env.expert import feet_midpoint, object_surface_force, object_weight_n

        d, h, rc, ep = self.data, self.handles, self.reward_config, self._episode
        state = self.bridge.state(d)
        self.robot.update(state.q, state.v)
        obj = d.xpos[h.object_body].copy()
        weight = object_weight_n(self)
        held = self.grasp_active
        on_place = object_surface_force(self, h.place_table_top) >= 0.5 * weight
        target = np.array(self.scene_config.place_target_xy_m)
        placement_error = float(np.linalg.norm(obj[:2] - target))
        placed = bool(on_place and not held and placement_error <= rc.place_tolerance_m)
        unstable = self.unstable()
        fallen = self.fallen() or unstable
        dropped = bool(not held and obj[2] < self.drop_height_m) and not unstable
        lift = float(obj[2] - ep["object_z0"]) if held else 0.0
        lifted = held and lift >= self.fsm_config.lift_check_m
        if held:
            ep["stage"] = max(ep["stage"], 2 if lifted else 1)
        if placed and ep["stage"] >= 2:
            ep["stage"] = 3
        mid = feet_midpoint(self.robot)
        away = float(np.hypot(obj[0] - mid.x, obj[1] - mid.y))
        still = float(np.linalg.norm(self.robot.data.vcom[0])) < rc.still_speed_mps
        success = bool(ep["stage"] == 3 and placed and away >= rc.retreat_distance_m and still and not fallen)
        hand = self.robot.placement(self.robot.frame_id(PAYLOAD_HAND)).translation.copy()
        return {
            "state": state, "object": obj, "held": held, "on_place": bool(on_place), "placed": placed,
            "placement_error": placement_error, "fallen": fallen, "dropped": dropped, "lift": lift,
            "lifted": lifted, "success": success, "hand": hand, "stage": ep["stage"], "unstable": unstable,
            # residual mode: the expert gave up (its state machine FAILED: a timeout, a fall or a drop)
            "expert_failed": self.action_mode == "residual" and self.layer.phase is Phase.FAILED,
        }

    def _progress(self, m: dict[str, Any]) -> dict[str, float]:
        """The stages' progress, each in [0, 1] (a stage passed counts in full): the reward's potential."""
        rc, stage = self.reward_config, m["stage"]
        fsm = self.layer.fsm
        grasp_point = fsm.grasp_position() + (m["object"] - np.asarray(fsm.geometry.object_position))
        if stage == 0:
            approach = 1.0 - math.tanh(float(np.linalg.norm(m["hand"] - grasp_point)) / rc.approach_scale_m)
        else:
            approach = 1.0
        if stage == 3:
            carry = 1.0
        elif m["lifted"]:
            carry = 1.0 - math.tanh(m["placement_error"] / rc.carry_scale_m)
        else:
            carry = 0.0
        return {
            "approach": approach,
            "grasp": 1.0 if (m["held"] or stage == 3) else 0.0,
            "lift": 1.0 if stage == 3 else min(max(m["lift"] / rc.lift_m, 0.0), 1.0),
            "carry": carry,
            "place": 1.0 if (m["placed"] and stage == 3) else 0.0,
        }

    def _reward_terms(self, m: dict[str, Any], record) -> dict[str, float]:
        """Stage terms: the change of each stage's weighted progress over the step (potential-based shaping: their
        sum over an episode is the progress made, so no policy gains by lingering), then success, fall, drop,
        effort."""
        rc = self.reward_config
        progress = self._progress(m)
        before, self._episode["progress"] = self._episode["progress"], progress
        terms = {name: getattr(rc, name) * (progress[name] - before[name]) for name in progress}
        return terms | {
            "success": rc.success if m["success"] else 0.0,
            "fall": -rc.fall if m["fallen"] else 0.0,
            "drop": -rc.drop if m["dropped"] else 0.0,
            "effort": -rc.effort * record.effort,
        }

    def _observe(self, m: dict[str, Any]) -> NDArray[np.float32]:
        from g1_locomanip_env.measure import read_foot_contacts

        state = m["state"]
        R_w_base = self.bridge.base_rotation(self.data)
        base = state.q[0:3]
        R_w_obj = self.data.xmat[self.handles.object_body].reshape(3, 3)
        target = np.array([*self.scene_config.place_target_xy_m, self.scene_config.place_table.height_m])
        phase = np.zeros(len(Phase))
        phase[int(self.layer.phase)] = 1.0
        feet = read_foot_contacts(self.model, self.data, self.handles).feet_in_contact
        parts = {
            "joint_pos": state.q[7:],
            "joint_vel": state.v[6:],
            "base_height": state.q[2:3],
            "gravity_base": R_w_base.T @ np.array([0.0, 0.0, -1.0]),
            "base_lin_vel": state.v[0:3],
            "base_ang_vel": state.v[3:6],
            "object_pos": R_w_base.T @ (m["object"] - base),
            "object_rot6": (R_w_base.T @ R_w_obj)[:, :2].T.ravel(),
            "hand_pos": R_w_base.T @ (m["hand"] - base),
            "target_pos": R_w_base.T @ (target - base),
            "phase": phase,
            "contacts": np.array([feet[0], feet[1], m["held"], m["on_place"]], dtype=float),
        }
        obs = np.concatenate([parts[name] for name in _OBS_LAYOUT]).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _info(self, m: dict[str, Any], record, terms: dict[str, float]) -> dict[str, Any]:
        solve = record.solve_ms
        phase = self.layer.phase
        info = {
            "time_s": float(self.data.time),
            "phase": phase.name,
            "phase_index": int(phase),
            "success": m["success"],
            "fallen": m["fallen"],
            "dropped": m["dropped"],
            "unstable": m["unstable"],
            "expert_failed": m["expert_failed"],
            "grasp_active": m["held"],
            "placement_error_m": m["placement_error"],
            "qp_status": record.status,
            "qp_iterations": int(record.iterations),
            "qp_failures": int(record.failures),
            "qp_failures_total": int(self._episode["failures"]),
            "qp_fallback": record.fallback,
            "expert_action": self.layer.expert_action(),
            **{f"reward_{name}": float(value) for name, value in terms.items()},
        }
        if self.qp_timing:
            info["qp_solve_ms"] = float(np.mean(solve)) if solve else 0.0
            info["qp_solve_ms_max"] = float(np.max(solve)) if solve else 0.0
        return info


def _xyzquat(pos: NDArray[np.float64], quat_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate([pos, quat_wxyz[1:], quat_wxyz[:1]])

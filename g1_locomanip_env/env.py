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
  over the env step, then ``grasp``. Raw torques: nothing between them and the motors protects the robot.

In the residual and task modes the commands reach the QP through the reference governor
(:mod:`g1_locomanip_env.governor`, :class:`GovernorConfig`): critically damped filters per channel (a constant
action reaches its full scale in ~1 s: hand 0.15 s, CoM 0.4 s, walking 0.5 s time constants), the CoM target in the
feet's support polygon (4 cm inside; its horizontal residual 0 while walking: the gait's ZMP plan owns it), hand
targets in reach (0.40 m from the shoulder) and above the tables, walking goals at most 10 cm / 0.2 rad from the
expert's (residual) and never closer to a table than 0.15 m (or than the walk starts), replanned at most once a
step and only before the walk's last step. No action sequence in the box has knocked the robot over in the stress
tests (``scripts/stress_actions.py``; README).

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
lingering gains nothing), plus ``success``, minus ``fall``, ``drop`` and ``effort`` (:mod:`g1_locomanip_env.rewards`,
weights in :class:`RewardConfig`); each is in ``info["reward_<term>"]`` and the reward is their sum.

## Episode end
The task status (:func:`g1_locomanip_env.status.task_status`, criteria in :class:`TaskCriteria`) decides. Terminated
on a fall (pelvis below ``fall_height_m``, or the simulation became unstable: ``info["unstable"]``), a drop (object
not held, below ``TaskCriteria.drop_height_m``), success (the object lifted, then resting on the place table within
``place_tolerance_m`` of the target, released, and the robot standing still ``retreat_distance_m`` away from it),
and in residual mode when the expert's state machine has FAILED (a phase timed out: ``info["expert_failed"]``;
nothing would move the task on); truncated by ``TimeLimit`` (3000 steps: 60 s at 50 Hz).

## Info (plain Python / numpy values)
``time_s``, ``phase`` (name), ``phase_index``, ``success``, ``fallen``, ``dropped``, ``unstable``,
``expert_failed``, ``grasp_active``, ``stage`` (the task status's furthest stage, 0-3: approach, held, lifted,
placed), ``placement_error_m``, ``qp_status`` (last tick's solver status, "none" in torque mode),
``qp_iterations`` (summed over the step's ticks), ``qp_failures`` (this step), ``qp_failures_total`` (episode),
``qp_fallback`` (last failed tick's fallback, or "none"), ``qp_cold_resolve_total``, ``qp_balance_only_total``,
``qp_hold_last_tau_total`` (episode: the ticks each fallback level answered, :data:`controllers.qp.FALLBACKS`),
``expert_action`` (the scripted expert's command as a task-mode action, float32 (7,)), ``expert_goal_action``
(the same with the hand's target at the end of the expert's present path segment rather than the timed sample
along it: what a learner can tell from the state; behaviour cloning's label), ``reward_<term>``. With
``qp_timing=True`` also ``qp_solve_ms`` (mean of the step's solver times; 0 in torque mode) and
``qp_solve_ms_max``: off by default, because wall-clock times differ from run to run and the info of a step must
be a function of the seed and the actions (Gymnasium's checker tests exactly that).

## Start state
The ``stand`` keyframe: knees slightly bent, feet on the floor, the box on the pick table, the grasp weld off.
With ``randomize_scene``, ``reset(seed=s)`` draws the scene (:class:`SceneRandomization`; seed 0 is nominal);
``options={"object_mass_kg": m}`` overrides the object's mass; ``perturbation`` (:class:`Perturbation`) makes the
task harder on every reset. ``layout`` puts the place table beside the pick table (``"side"``, the default),
behind the robot's start (``"backward"``: the expert backs away from the pick table with the object and turns
round to place it) or draws one of the two per reset (``"random"``: from the scene seed; seed 0 is ``side``).

## Rendering
``render_mode="rgb_array"``: ``render()`` returns the present frame, (height, width, 3) uint8, from ``camera``
(off-screen; without a display ``MUJOCO_GL=egl``). ``render_mode="human"``: a live window, MuJoCo's passive viewer
(:class:`~g1_locomanip_env.viewer.LiveViewer`), opened at the first ``reset``, starting from ``camera`` and updated
at the end of every ``reset`` and ``step`` (Gymnasium's convention; ``render()`` does the same and returns None); a
reset to another scene opens a new window on the rebuilt model; ``close()`` closes it, and
``viewer_closed`` says whether the user closed it. The env does not wait for the wall clock (``scripts/view.py``
paces its loop at real time). A human env needs a display: without one (``DISPLAY`` and ``WAYLAND_DISPLAY``
unset) the constructor raises ``ValueError``, on one GLFW cannot open ``RuntimeError`` (before any window or
simulation is made; run under ``xvfb-run`` or use ``"rgb_array"``).

## Arguments
``render_mode`` (None, "rgb_array" or "human"), ``action_mode``, ``control_dt`` (s, a multiple of the 2 ms physics
timestep), ``scene``, ``sim`` (:class:`SimConfig`), ``layout``, ``randomize_scene``, ``randomization``,
``perturbation``,
``residual_scales``, ``task_ranges``, ``fsm_config``, ``rewards``, ``criteria`` (:class:`TaskCriteria`),
``width``/``height``/``camera`` of rendered frames, ``fall_height_m``, ``drop_height_m`` (replaces
``criteria.drop_height_m`` when given), ``qp_timing``.

## The simulator
``env.unwrapped.sim`` is the :class:`~g1_locomanip_env.sim.G1Sim` under the env (MuJoCo model and data, the
bridge, the robot's Pinocchio model); ``env.unwrapped.model``, ``.data``, ``.robot``, ``.scene_config`` and
``.pinocchio_state()`` are its.

## Registered tasks
Importing the package registers the nominal task and four perturbed variants (``g1_locomanip_env.TASKS``; each is
this env with a ``perturbation`` kwarg, which a ``perturbation=`` given to ``gym.make`` replaces). The expert's
success (residual mode, held-out scenes from seed 5000, ``scripts/evaluate.py --env ID --policy expert --episodes N
--seed 5000``; with the expert's leveling and upright body plan while placing; every task re-run on 2026-12-21 with
the floor's friction reaching the feet; see the README):

==========================  ==============================================================  =================
id                          perturbation (not known to the controllers)                      expert
==========================  ==============================================================  =================
``G1LocoManip-v0``          none                                                             40/40
``G1LocoManip-Heavy-v0``    a 1.2 kg object (the scenes' 0.3-1.0 kg is what the controllers   39/100
                            believe)
``G1LocoManip-Push-v0``     40 N x 0.1 s on the pelvis every 2.5 s while the object is held,  10/10
                            each from its own direction
``G1LocoManip-Slippery-v0`` floor, table and object friction x 0.5                            20/20
``G1LocoManip-Hard-v0``     all three                                                        34/100
==========================  ==============================================================  =================

A residual PPO policy trained for 30 minutes on Heavy (``scripts/train_residual.py`` defaults, README "The
benchmark"), on the same scenes: Heavy 85/100, Hard 74/100 (14 falls, the expert's 3), nominal 40/40.

## Version history
* v0: residual, task and torque action modes; proprioception, object, target, phase, contacts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from numpy.typing import NDArray

from controllers.expert import FsmConfig, Phase
from controllers.qp import FALLBACKS
from controllers.robot_model import G1WholeBodyModel
from controllers.timing import ENV
from g1_locomanip_env.config import (
    LAYOUT_CHOICES,
    Perturbation,
    RewardConfig,
    SceneConfig,
    SceneRandomization,
    SimConfig,
    TaskCriteria,
    choose_layout,
    episode_scene,
)
from g1_locomanip_env.governor import GovernorConfig
from g1_locomanip_env.layers import ResidualLayer, ResidualScales, StepRecord, TaskLayer, TaskRanges, TorqueLayer
from g1_locomanip_env.observation import OBS_SLICES, observation_space, observe
from g1_locomanip_env.pushes import PelvisPushes
from g1_locomanip_env.rewards import REWARD_TERMS, reward_terms
from g1_locomanip_env.sim import G1Sim
from g1_locomanip_env.status import TaskStatus, task_status
from g1_locomanip_env.viewer import LiveViewer, require_display

__all__ = ["ACTION_MODES", "G1LocoManipEnv"]

ACTION_MODES: tuple[str, ...] = ("residual", "task", "torque")


class G1LocoManipEnv(gym.Env):
    """See the module docstring for the action modes, observation layout, rewards and episode end."""

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    OBS_SLICES: dict[str, slice] = OBS_SLICES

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
        drop_height_m: float | None = None,
        layout: str = "side",
        randomize_scene: bool = False,
        randomization: SceneRandomization | None = None,
        perturbation: Perturbation | Mapping[str, Any] | None = None,
        residual_scales: ResidualScales | None = None,
        task_ranges: TaskRanges | None = None,
        fsm_config: FsmConfig | None = None,
        rewards: RewardConfig | None = None,
        criteria: TaskCriteria | None = None,
        governor: GovernorConfig | None = None,
        qp_timing: bool = False,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}")
        if layout not in LAYOUT_CHOICES:
            raise ValueError(f"layout must be one of {list(LAYOUT_CHOICES)}, got {layout!r}")
        if isinstance(perturbation, Mapping):  # as a registered task gives it: JSON, so that specs serialise
            perturbation = Perturbation.from_dict(perturbation)
        for name, value, cls in (
            ("scene", scene, SceneConfig),
            ("sim", sim, SimConfig),
            ("randomization", randomization, SceneRandomization),
            ("perturbation", perturbation, Perturbation),
            ("residual_scales", residual_scales, ResidualScales),
            ("task_ranges", task_ranges, TaskRanges),
            ("fsm_config", fsm_config, FsmConfig),
            ("rewards", rewards, RewardConfig),
            ("criteria", criteria, TaskCriteria),
            ("governor", governor, GovernorConfig),
        ):
            if value is not None and not isinstance(value, cls):
                allowed = f"a {cls.__name__}, a dict of its fields" if cls is Perturbation else f"a {cls.__name__}"
                raise ValueError(f"{name} must be {allowed} or None, got {type(value).__name__}")
        for name, value in (("width", width), ("height", height)):
            if not isinstance(value, int) or isinstance(value, bool) or not 16 <= value <= 4096:
                raise ValueError(f"{name} must be an int in [16, 4096], got {value!r}")
        for name, value in (("fall_height_m", fall_height_m), ("drop_height_m", drop_height_m)):
            if value is None and name == "drop_height_m":
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if render_mode == "human":
            require_display()  # before anything is built: no display, no window (and no hang in the viewer)
        self.nominal_scene = scene or SceneConfig()
        self.layout = layout
        self.layout_name = choose_layout(layout, 0)  # the present episode's
        self.randomize_scene = bool(randomize_scene)
        self.randomization = randomization or SceneRandomization()
        self.perturbation = perturbation or Perturbation()
        self.reward_config = rewards or RewardConfig()
        self.criteria = criteria or TaskCriteria()
        if drop_height_m is not None:
            self.criteria = replace(self.criteria, drop_height_m=float(drop_height_m))
        self.fsm_config = fsm_config or FsmConfig()
        timestep = (sim or SimConfig()).timestep_s
        n_substeps = round(control_dt / timestep) if math.isfinite(control_dt) and control_dt > 0 else 0
        if n_substeps < 1 or abs(n_substeps * timestep - control_dt) > 1e-9:
            raise ValueError(
                f"control_dt must be a positive multiple of the physics timestep {timestep} s, got {control_dt!r}"
            )
        scene0, _ = episode_scene(self.nominal_scene, perturbation=self.perturbation, layout=self.layout_name)
        self.sim = G1Sim(scene0, sim, fall_height_m=fall_height_m)
        if camera not in self.sim.cameras:
            raise ValueError(f"camera must be one of {self.sim.cameras}, got {camera!r}")
        self.render_mode = render_mode
        self.action_mode = action_mode
        self.control_dt = n_substeps * timestep
        self.n_substeps = n_substeps
        self.fall_height_m = self.sim.fall_height_m
        self.qp_timing = bool(qp_timing)
        self._width, self._height, self._camera = width, height, camera
        self._viewer = LiveViewer(camera) if render_mode == "human" else None
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.control_dt)}

        ranges = task_ranges or TaskRanges()
        self.governor = governor or GovernorConfig()
        if action_mode == "residual":
            self.layer = ResidualLayer(self.sim, self.control_dt, residual_scales or ResidualScales(), ranges,
                                       self.fsm_config, self.governor)
        elif action_mode == "task":
            self.layer = TaskLayer(self.sim, self.control_dt, ranges, self.fsm_config, self.governor)
        else:
            self.layer = TorqueLayer(self.sim, ranges, self.fsm_config)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.layer.size,), dtype=np.float32)
        self.observation_space = observation_space()
        self._pushes = PelvisPushes(self.perturbation)
        self._status: TaskStatus | None = None
        self._qp_failures = 0
        self._qp_fallbacks = dict.fromkeys(FALLBACKS, 0)
        self._ready = False  # reset() must run before step()

    # ------------------------------------------------------------------ the simulator's
    @property
    def model(self) -> mujoco.MjModel:
        return self.sim.model

    @property
    def data(self) -> mujoco.MjData:
        return self.sim.data

    @property
    def robot(self) -> G1WholeBodyModel:
        """The controllers' Pinocchio model of the robot."""
        return self.sim.robot

    @property
    def scene_config(self) -> SceneConfig:
        """The present episode's scene (perturbation included)."""
        return self.sim.scene

    def pinocchio_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(q, v)`` of the robot in Pinocchio's convention (see ``g1_locomanip_env.bridge``)."""
        return self.sim.pinocchio_state()

    @property
    def phase(self) -> Phase:
        """The state machine's phase (the expert's in residual mode, the observing one otherwise)."""
        return self.layer.phase

    @property
    def status(self) -> TaskStatus | None:
        """The task status after the last reset or step."""
        return self._status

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
        scene_seed = None
        if self.randomize_scene:
            # an unseeded reset (a vector env's auto-reset) draws the next scene from the env's own generator
            scene_seed = seed if seed is not None else int(self.np_random.integers(1, 2**31))
        layout_seed = scene_seed
        if self.layout == "random" and layout_seed is None:  # a fixed scene: the layout from the env's generator
            layout_seed = int(self.np_random.integers(1, 2**31))
        self.layout_name = choose_layout(self.layout, layout_seed)
        scene, believed = episode_scene(
            self.nominal_scene,
            scene_seed,
            randomization=self.randomization if self.randomize_scene else None,
            object_mass_kg=mass,
            perturbation=self.perturbation,
            layout=self.layout_name,
        )
        self.sim.reset(scene, believed_object_mass_kg=believed)
        self._pushes.reset(np.random.default_rng(self.np_random.integers(2**63)))
        self.layer.reset()
        self._qp_failures = 0
        self._qp_fallbacks = dict.fromkeys(FALLBACKS, 0)
        self._ready = True
        self._status = task_status(self.sim, self.criteria, self.fsm_config)
        info = self._info(self._status, StepRecord(), dict.fromkeys(REWARD_TERMS, 0.0))
        obs = self._observe(self._status)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action: NDArray[np.floating]):
        """Apply the action through the action layer over ``n_substeps`` physics steps, then measure, observe,
        reward and decide whether the episode ended."""
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        t0 = time.perf_counter()
        a = self._check_action(action)
        self._pushes.apply(self.sim)
        self.sim.timer.add(ENV, t0)
        record = self.layer.run(a, self.n_substeps)
        t0 = time.perf_counter()
        self._qp_failures += record.failures
        for level, n in record.fallbacks.items():
            self._qp_fallbacks[level] += n
        before = self._status
        after = self._status = task_status(self.sim, self.criteria, self.fsm_config, before)
        obs = self._observe(after)
        terms = reward_terms(before, after, record.effort, self.reward_config)
        terminated = after.ended or self._expert_failed()
        info = self._info(after, record, terms)
        self.sim.timer.add(ENV, t0)
        if self.render_mode == "human":
            self.render()
        return obs, float(sum(terms.values())), bool(terminated), False, info

    def render(self) -> NDArray[np.uint8] | None:
        """``"rgb_array"``: the present frame (height, width, 3) uint8 from ``camera``. ``"human"``: shows the
        present state in the viewer window (opening it the first time) and returns None. No render mode: None."""
        if self.render_mode == "human":
            self._viewer.sync(self.sim.model, self.sim.data)
            return None
        if self.render_mode != "rgb_array":
            return None
        return self.sim.render(self._camera, self._width, self._height)

    @property
    def viewer_closed(self) -> bool:
        """``render_mode="human"``: the user closed the viewer window (it is not reopened). Otherwise False."""
        return self._viewer is not None and self._viewer.window_closed

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
        self.sim.close()

    def expert_task_action(self, goal: bool = False) -> NDArray[np.float32]:
        """The scripted expert's present command as a task-mode action (privileged: from the simulator state);
        ``goal``: the info's ``expert_goal_action`` (the hand's target at its path segment's end)."""
        return self.layer.expert_goal_action() if goal else self.layer.expert_action()

    # ------------------------------------------------------------------ step pipeline
    def _check_action(self, action: NDArray[np.floating]) -> NDArray[np.float64]:
        a = np.asarray(action, dtype=float)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape} in {self.action_mode!r} mode, "
                             f"got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action has non-finite entries (NaN or inf); allowed: finite values, clipped to [-1, 1]")
        return np.clip(a, -1.0, 1.0)

    def _expert_failed(self) -> bool:
        """Residual mode: the expert gave up (its state machine FAILED: a timeout, a fall or a drop)."""
        return self.action_mode == "residual" and self.layer.phase is Phase.FAILED

    def _observe(self, status: TaskStatus) -> NDArray[np.float32]:
        return observe(self.sim, status, self.layer.phase, self.observation_space)

    def _info(self, s: TaskStatus, record: StepRecord, terms: dict[str, float]) -> dict[str, Any]:
        solve = record.solve_ms
        phase = self.layer.phase
        info = {
            "time_s": self.sim.time,
            "phase": phase.name,
            "phase_index": int(phase),
            "success": s.success,
            "fallen": s.fallen,
            "dropped": s.dropped,
            "unstable": s.unstable,
            "expert_failed": self._expert_failed(),
            "grasp_active": s.held,
            "stage": s.stage,
            "placement_error_m": s.placement_error_m,
            "qp_status": record.status,
            "qp_iterations": int(record.iterations),
            "qp_failures": int(record.failures),
            "qp_failures_total": int(self._qp_failures),
            "qp_fallback": record.fallback,
            **{f"qp_{level}_total": int(n) for level, n in self._qp_fallbacks.items()},
            "expert_action": self.layer.expert_action(),
            "expert_goal_action": self.layer.expert_goal_action(),
            **{f"reward_{name}": float(value) for name, value in terms.items()},
        }
        if self.qp_timing:
            info["qp_solve_ms"] = float(np.mean(solve)) if solve else 0.0
            info["qp_solve_ms_max"] = float(np.max(solve)) if solve else 0.0
        return info

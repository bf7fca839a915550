"""``G1LocoManip-v0``: the Unitree G1 23-DOF at a table with a 0.5 kg box, simulated by MuJoCo under torque control.

## Action space
``action_mode="torque"``: ``Box(-1, 1, (23,), float32)``, normalised joint torques in
``ACTUATED_JOINTS`` order, scaled by each joint's URDF effort limit (``tau = a * tau_max``) and held for the
``control_dt / timestep`` physics steps of one env step. Finite actions outside ``[-1, 1]`` are clipped to it;
a non-finite or wrongly shaped action raises ``ValueError`` and leaves the simulation untouched.
(The whole-body-QP action modes are added on top of this interface by later versions.)

## Observation space
``Box(low, high, (65,), float32)``, everything about the base and the object in the pelvis frame (bounds far
past anything physical: joint angles 2 pi, rates 100 rad/s, speeds 50 m/s; values are clipped to them):

=====  ===========================  ===============================================
slice  name                         meaning
=====  ===========================  ===============================================
0:23   ``joint_pos``                joint angles (rad), ``ACTUATED_JOINTS`` order
23:46  ``joint_vel``                joint rates (rad/s)
46     ``base_height``              pelvis height above the floor (m)
47:50  ``gravity_base``             unit gravity direction in the pelvis frame
50:53  ``base_lin_vel``             pelvis linear velocity, pelvis axes (m/s)
53:56  ``base_ang_vel``             pelvis angular velocity, pelvis axes (rad/s)
56:59  ``object_pos``               object position relative to the pelvis, pelvis axes (m)
59:65  ``object_rot6``              first two columns of R_pelvis_object
=====  ===========================  ===============================================

## Rewards
``alive`` (1 per step while standing) and ``effort`` (``-effort_weight * mean(a^2)``); each term is in
``info["reward_<term>"]`` and the reward is their sum.

## Start state
The ``stand`` keyframe: knees slightly bent, feet on the floor, the box on the pick table, the grasp weld off.

## Episode end
Terminated when the pelvis drops below ``fall_height_m`` (a fall); truncated by ``TimeLimit``
(``max_episode_steps`` of the registration).

## Arguments
``render_mode`` (None or "rgb_array"), ``action_mode`` ("torque"), ``control_dt`` (s, a multiple of the
physics timestep), ``scene`` (:class:`SceneConfig`), ``sim`` (:class:`SimConfig`), ``width``/``height`` and
``camera`` of rendered frames, ``fall_height_m``, ``effort_weight``.

## Version history
* v0: torque action mode, proprioception + object pose observation.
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

from controllers.robot_description import ACTUATED_JOINTS
from controllers.robot_model import G1WholeBodyModel
from g1_locomanip_env.bridge import MujocoPinocchioBridge
from g1_locomanip_env.config import SceneConfig, SceneRandomization, SimConfig
from g1_locomanip_env.scene import STAND_KEY, build_model

__all__ = ["ACTION_MODES", "G1LocoManipEnv"]

ACTION_MODES: tuple[str, ...] = ("torque",)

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
}


def _obs_slices() -> dict[str, slice]:
    slices, start = {}, 0
    for name, (size, _) in _OBS_LAYOUT.items():
        slices[name] = slice(start, start + size)
        start += size
    return slices


def _obs_bounds() -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    high = np.concatenate([np.full(size, bound) for size, bound in _OBS_LAYOUT.values()]).astype(np.float32)
    low = -high
    low[_obs_slices()["base_height"]] = 0.0
    return low, high


class G1LocoManipEnv(gym.Env):
    """See the module docstring for the action table, observation layout, rewards and episode end."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    OBS_SLICES: dict[str, slice] = _obs_slices()

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        action_mode: str = "torque",
        control_dt: float = 0.02,
        scene: SceneConfig | None = None,
        sim: SimConfig | None = None,
        width: int = 640,
        height: int = 480,
        camera: str = "track",
        fall_height_m: float = 0.5,
        effort_weight: float = 1e-3,
        randomize_scene: bool = False,
        randomization: SceneRandomization | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}")
        if scene is not None and not isinstance(scene, SceneConfig):
            raise ValueError(f"scene must be a SceneConfig, got {type(scene).__name__}")
        if sim is not None and not isinstance(sim, SimConfig):
            raise ValueError(f"sim must be a SimConfig, got {type(sim).__name__}")
        for name, value in (("width", width), ("height", height)):
            if not isinstance(value, int) or isinstance(value, bool) or not 16 <= value <= 4096:
                raise ValueError(f"{name} must be an int in [16, 4096], got {value!r}")
        for name, value in (("fall_height_m", fall_height_m), ("effort_weight", effort_weight)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.nominal_scene = scene or SceneConfig()
        self.scene_config = self.nominal_scene
        self.sim_config = sim or SimConfig()
        self.randomize_scene = bool(randomize_scene)
        self.randomization = randomization or SceneRandomization()
        timestep = self.sim_config.timestep_s
        n_substeps = round(control_dt / timestep) if math.isfinite(control_dt) and control_dt > 0 else 0
        if n_substeps < 1 or abs(n_substeps * timestep - control_dt) > 1e-9:
            raise ValueError(
                f"control_dt must be a positive multiple of the physics timestep {timestep} s, got {control_dt!r}"
            )

        self._build(self.scene_config)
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
        self.effort_weight = float(effort_weight)
        self._width, self._height, self._camera = width, height, camera
        self._renderer: mujoco.Renderer | None = None
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.control_dt)}

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(len(ACTUATED_JOINTS),), dtype=np.float32)
        low, high = _obs_bounds()
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self._reset_sim()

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
        (:class:`SceneRandomization`; seed 0: the nominal scene) and the model is rebuilt if it changed.
        ``options={"object_mass_kg": m}`` overrides the object's mass."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"object_mass_kg"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; valid: ['object_mass_kg']")
        mass = options.get("object_mass_kg")
        if mass is not None and not (isinstance(mass, (int, float)) and math.isfinite(mass) and mass > 0):
            raise ValueError(f"options['object_mass_kg'] must be a finite number > 0, got {mass!r}")
        if self.randomize_scene and seed is not None:
            scene = self.randomization.sample(self.nominal_scene, seed, object_mass_kg=mass)
        elif mass is not None:
            scene = replace(self.scene_config, object_mass_kg=float(mass))
        else:
            scene = self.scene_config
        if scene != self.scene_config:
            self._build(scene)
        self.robot.detach_payload()
        self._reset_sim()
        return self._observe(), self._info()

    def step(self, action: NDArray[np.floating]):
        action = self._check_action(action)
        tau = self._torques_from_action(action)
        self._simulate(tau)
        obs = self._observe()
        terms = self._reward_terms(action)
        terminated = self.fallen()
        info = self._info() | {f"reward_{name}": value for name, value in terms.items()}
        return obs, float(sum(terms.values())), terminated, False, info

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

    # ------------------------------------------------------------------ step pipeline
    def _reset_sim(self) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._stand_key)
        self.data.eq_active[:] = self.model.eq_active0
        self.model.geom_conaffinity[self.handles.object_geom] = self._object_conaffinity
        mujoco.mj_forward(self.model, self.data)

    def _check_action(self, action: NDArray[np.floating]) -> NDArray[np.float64]:
        a = np.asarray(action, dtype=float)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action has non-finite entries (NaN or inf); allowed: finite values, clipped to [-1, 1]")
        return np.clip(a, -1.0, 1.0)

    def _torques_from_action(self, action: NDArray[np.float64]) -> NDArray[np.float64]:
        return action * self.bridge.tau_limit

    def _simulate(self, tau: NDArray[np.float64]) -> None:
        self.bridge.write_torques(self.data, tau)
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)

    def _observe(self) -> NDArray[np.float32]:
        state = self.bridge.state(self.data)
        R_w_base = self.bridge.base_rotation(self.data)
        obj = self.handles.object_body
        R_w_obj = self.data.xmat[obj].reshape(3, 3)
        parts = {
            "joint_pos": state.q[7:],
            "joint_vel": state.v[6:],
            "base_height": state.q[2:3],
            "gravity_base": R_w_base.T @ np.array([0.0, 0.0, -1.0]),
            "base_lin_vel": state.v[0:3],
            "base_ang_vel": state.v[3:6],
            "object_pos": R_w_base.T @ (self.data.xpos[obj] - state.q[0:3]),
            "object_rot6": (R_w_base.T @ R_w_obj)[:, :2].T.ravel(),
        }
        obs = np.concatenate([parts[name] for name in _OBS_LAYOUT]).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _reward_terms(self, action: NDArray[np.float64]) -> dict[str, float]:
        return {
            "alive": 0.0 if self.fallen() else 1.0,
            "effort": -self.effort_weight * float(np.mean(action**2)),
        }

    def fallen(self) -> bool:
        """The pelvis is below ``fall_height_m``."""
        return bool(self.data.xpos[self._pelvis, 2] < self.fall_height_m)

    def _info(self) -> dict[str, Any]:
        return {"time_s": float(self.data.time), "grasp_active": self.grasp_active, "fallen": self.fallen()}


def _xyzquat(pos: NDArray[np.float64], quat_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate([pos, quat_wxyz[1:], quat_wxyz[:1]])

"""``G1Sim``: the one owner of the simulated world (MuJoCo model and data, the bridge, the robot's Pinocchio model).

Everything that runs on the simulator takes a ``G1Sim``: the scripted expert, the env's action layers, the
scenarios, the measurements and the task status; the Gymnasium env wraps one. Its pieces:

* ``model``, ``data`` (MuJoCo), ``handles`` (ids of the scene's bodies and geoms), ``scene`` (the
  :class:`~g1_locomanip_env.config.SceneConfig` the model was built from), ``bridge`` (MuJoCo <-> Pinocchio
  conventions), ``robot`` (the controllers' :class:`~controllers.robot_model.G1WholeBodyModel`);
* ``reset(scene)`` (the ``stand`` keyframe; the model is rebuilt when the scene changes), ``step_physics(n)``;
* the grasp weld (``set_grasp``, ``grasp_active``), ``fallen()``, ``unstable()``, the object mass the controllers
  believe (``believed_object_mass_kg``: a perturbation may make the object heavier without telling them);
* ``read_state()``: the robot's state in Pinocchio's convention with the robot model updated at it, read once per
  physics step and shared by every consumer of that step;
* ``timer``: the :class:`~controllers.timing.StageTimer` of the loop running on it (state read, model update and
  physics are charged here, the other stages by the expert, the controller and the env; cleared at reset).

NOTE: ``read_state`` caches per physics step. Code that writes ``data.qpos`` / ``data.qvel`` itself calls
:meth:`G1Sim.forward` (or :meth:`G1Sim.set_state`) afterwards, so the next read sees the new state.
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.robot_model import G1WholeBodyModel
from controllers.state import RobotState
from controllers.timing import MODEL_UPDATE, PHYSICS, STATE_READ, StageTimer
from g1_locomanip_env.bridge import MujocoPinocchioBridge
from g1_locomanip_env.config import SceneConfig, SimConfig
from g1_locomanip_env.scene import STAND_KEY, build_model

__all__ = ["RENDER_QUALITIES", "G1Sim"]

#: How frames are drawn: ``"full"``, the floor's reflection, the sun's shadow and 4x multisample anti-aliasing (the
#: scene's ``offsamples``; MuJoCo's defaults); ``"fast"``, none of them. Software GL (llvmpipe) spends its time on
#: the geometry, the robot's 290k mesh triangles, drawn once per pass (the shadow map and the reflection are two
#: more passes), and on the multisampled framebuffer. Measured at 768 x 576 (``scripts/benchmark_render.py``):
#: ``"fast"`` costs about an eighth of ``"full"`` (CPU 59 against 478 ms per frame on 2026-12-18).
RENDER_QUALITIES = ("full", "fast")

#: MuJoCo's warnings that it reset the simulation.
_UNSTABLE = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                   mujoco.mjtWarning.mjWARN_BADQACC))


class G1Sim:
    """The G1 at its tables in MuJoCo, and the robot's Pinocchio model (see the module docstring).

    Args:
        scene: the scene to build (default: the nominal :class:`SceneConfig`).
        config: MuJoCo settings and the stand pose (:class:`SimConfig`); its armature is mirrored into ``robot``.
        fall_height_m: the robot has fallen when its pelvis is below this height.
    """

    def __init__(
        self, scene: SceneConfig | None = None, config: SimConfig | None = None, *, fall_height_m: float = 0.5
    ) -> None:
        if scene is not None and not isinstance(scene, SceneConfig):
            raise ValueError(f"scene must be a SceneConfig or None, got {type(scene).__name__}")
        if config is not None and not isinstance(config, SimConfig):
            raise ValueError(f"config must be a SimConfig or None, got {type(config).__name__}")
        if not (isinstance(fall_height_m, (int, float)) and math.isfinite(fall_height_m) and fall_height_m >= 0):
            raise ValueError(f"fall_height_m must be a finite number >= 0, got {fall_height_m!r}")
        self.config = config or SimConfig()
        self.fall_height_m = float(fall_height_m)
        self.robot = G1WholeBodyModel(armature=self.config.armature)
        self._renderers: dict[tuple[int, int, str], mujoco.Renderer] = {}
        # read_state's cache: the state of physics step (epoch, time), and the robot revision it was updated at
        self._epoch = 0
        self._state: RobotState | None = None
        self._state_key: tuple[int, float] | None = None
        self._revision: int | None = None
        #: Per-stage times of each physics step (cleared at reset).
        self.timer = StageTimer()
        #: When set (> 0), every this many physics steps a few bare ``mj_step`` s are timed (see bare_step_ms).
        self.yardstick_every = 0
        self._bare_samples: list[float] = []
        self._scratch: mujoco.MjData | None = None
        self._build(scene or SceneConfig())
        #: Episodes started (resets); a controller built for one episode can tell when another has begun.
        self.reset_count = 0
        self._reset_data()

    def _build(self, scene: SceneConfig) -> None:
        """Compile the MuJoCo model of ``scene`` (the Pinocchio model does not depend on it)."""
        self.close()
        self.scene = scene
        self.model, self.handles = build_model(scene, self.config)
        self.data = mujoco.MjData(self.model)
        self._warnings = self.data.warning.number  # a view of the counters (read every tick by unstable)
        self._scratch = None
        self.bridge = MujocoPinocchioBridge(self.model)
        self._stand_key = self.model.key(STAND_KEY).id
        self._pelvis = self.model.body("pelvis").id
        self._object_conaffinity = int(self.model.geom_conaffinity[self.handles.object_geom])
        #: geom id -> the foot (0 left, 1 right) whose contact sphere it is, -1 for every other geom.
        self.foot_of_geom = [-1] * self.model.ngeom
        for foot, geoms in enumerate(self.handles.foot_geoms):
            for g in geoms:
                self.foot_of_geom[g] = foot
        #: The object's mass as the controllers know it (see reset).
        self.believed_object_mass_kg = float(scene.object_mass_kg)

    # ------------------------------------------------------------------ episode
    def reset(self, scene: SceneConfig | None = None, *, believed_object_mass_kg: float | None = None) -> None:
        """Back to the ``stand`` keyframe (robot on the floor, object on the pick table, weld off, no payload in the
        robot model), in ``scene`` if given (the MuJoCo model is rebuilt when it differs from the present one).
        ``believed_object_mass_kg``: the object's mass as the controllers are told it (default: the scene's)."""
        if scene is not None:
            if not isinstance(scene, SceneConfig):
                raise ValueError(f"scene must be a SceneConfig or None, got {type(scene).__name__}")
            if scene != self.scene:
                self._build(scene)
        mass = self.scene.object_mass_kg if believed_object_mass_kg is None else believed_object_mass_kg
        if not (math.isfinite(mass) and mass > 0):
            raise ValueError(f"believed_object_mass_kg must be finite and > 0, got {mass!r}")
        self.believed_object_mass_kg = float(mass)
        self.robot.detach_payload()
        self.timer.clear()
        self._bare_samples = []
        self._reset_data()
        self.reset_count += 1

    def _reset_data(self) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._stand_key)
        self.data.eq_active[:] = self.model.eq_active0
        self.model.geom_conaffinity[self.handles.object_geom] = self._object_conaffinity
        self.forward()

    # ------------------------------------------------------------------ physics
    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        """The physics step (s): one whole-body-control tick."""
        return float(self.model.opt.timestep)

    def step_physics(self, n: int = 1) -> None:
        """Advance MuJoCo by ``n`` timesteps with the present ``ctrl`` and applied forces."""
        t0 = time.perf_counter()
        mujoco.mj_step(self.model, self.data, nstep=n)
        self._epoch += 1
        self.timer.end_ticks(n, PHYSICS, t0)
        if self.yardstick_every and self._epoch % self.yardstick_every == 0:
            self.sample_bare_step()

    def sample_bare_step(self, steps: int = 25) -> None:
        """Time ``steps`` bare ``mj_step`` s of this scene from the present state (with the present ``ctrl``), on a
        scratch copy (the simulation is not touched); the per-step time is kept for :meth:`bare_step_ms`."""
        if self._scratch is None:
            self._scratch = mujoco.MjData(self.model)
        mujoco.mj_copyData(self._scratch, self.model, self.data)
        t0 = time.perf_counter()
        mujoco.mj_step(self.model, self._scratch, nstep=steps)
        self._bare_samples.append((time.perf_counter() - t0) / steps)

    def bare_step_ms(self, min_samples: int = 40) -> float:
        """The cost of a bare ``mj_step`` of this scene (ms): the median of the samples taken during the episode
        (:meth:`sample_bare_step`, every ``yardstick_every`` physics steps when that is set) and, if there are
        fewer than ``min_samples``, of fresh ones taken now. The yardstick of the loop's overhead (all-in ms per
        physics step / this), measured across the run so that the machine's own speed changes cancel out."""
        while len(self._bare_samples) < min_samples:
            self.sample_bare_step()
        return float(np.median(self._bare_samples) * 1e3)

    def forward(self) -> None:
        """Recompute MuJoCo's derived quantities at the present ``qpos`` / ``qvel`` (after writing them)."""
        mujoco.mj_forward(self.model, self.data)
        self._epoch += 1

    def set_state(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        """Put the robot at Pinocchio ``(q, v)`` (the rest of the world unchanged) and recompute."""
        self.bridge.set_state(self.data, q, v)
        self.forward()

    # ------------------------------------------------------------------ robot state
    def read_state(self) -> RobotState:
        """The robot's state now (Pinocchio convention), with ``robot`` updated at it.

        One bridge read and one Pinocchio pass per physics step: later calls in the same step return the same
        state and only run the pass again if the model was moved meanwhile (another state, a payload change).
        """
        t = time.perf_counter()
        key = (self._epoch, self.data.time)
        if self._state is None or self._state_key != key:
            self._state, self._state_key = self.bridge.state(self.data), key
            self._revision = None
            t = self.timer.add(STATE_READ, t)
        if self._revision != self.robot.revision:
            self.robot.update(self._state.q, self._state.v)
            self._revision = self.robot.revision
            self.timer.add(MODEL_UPDATE, t)
        return self._state

    def pinocchio_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(q, v)`` of the robot in Pinocchio's convention, read from ``data`` now (no model update)."""
        state = self.bridge.state(self.data)
        return state.q, state.v

    # ------------------------------------------------------------------ world
    @property
    def grasp_active(self) -> bool:
        """The grasp weld (left hand - object) is engaged."""
        return bool(self.data.eq_active[self.handles.grasp_weld])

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

    def fallen(self) -> bool:
        """The pelvis is below ``fall_height_m``."""
        return bool(self.data.xpos[self._pelvis, 2] < self.fall_height_m)

    def unstable(self) -> bool:
        """MuJoCo met a non-finite or huge position, velocity or acceleration since the reset (it then resets its
        state to the model's defaults and warns): nothing after that is physics."""
        w = self._warnings
        return bool(w[_UNSTABLE[0]] > 0 or w[_UNSTABLE[1]] > 0 or w[_UNSTABLE[2]] > 0)

    @property
    def object_mass_kg(self) -> float:
        """The object's simulated mass (kg)."""
        return float(self.model.body_mass[self.handles.object_body])

    @property
    def pelvis_body(self) -> int:
        """MuJoCo id of the pelvis (where pushes are applied)."""
        return self._pelvis

    # ------------------------------------------------------------------ rendering
    @property
    def cameras(self) -> list[str]:
        """Names of the scene's cameras."""
        return [self.model.camera(i).name for i in range(self.model.ncam)]

    def render(self, camera: str = "track", width: int = 640, height: int = 480, *,
               quality: str = "full") -> NDArray[np.uint8]:
        """An RGB frame (height, width, 3) of the present state from ``camera`` (off-screen: ``MUJOCO_GL=egl``),
        drawn with or without reflection, shadow and anti-aliasing (``quality``, :data:`RENDER_QUALITIES`): one cached
        renderer per size and quality."""
        if camera not in self.cameras:
            raise ValueError(f"camera must be one of {self.cameras}, got {camera!r}")
        if quality not in RENDER_QUALITIES:
            raise ValueError(f"quality must be one of {list(RENDER_QUALITIES)}, got {quality!r}")
        renderer = self._renderers.get((width, height, quality))
        if renderer is None:
            renderer = self._renderers[(width, height, quality)] = self._renderer(width, height, quality, camera)
        renderer.update_scene(self.data, camera=camera)
        return renderer.render()

    def _renderer(self, width: int, height: int, quality: str, camera: str) -> mujoco.Renderer:
        """A renderer of ``quality``, past its first frame: the first frame a new renderer draws is not quite the
        frame it draws of the same state afterwards (up to 4 grey levels in ~2-5% of the pixels: MuJoCo's /
        llvmpipe's first-draw set-up), so it draws one and throws it away; every frame returned is a steady one."""
        full = quality == "full"
        samples = self.model.vis.quality.offsamples
        self.model.vis.quality.offsamples = samples if full else 0  # read once, when the GL context is made
        try:
            renderer = mujoco.Renderer(self.model, height=height, width=width)
        finally:
            self.model.vis.quality.offsamples = samples
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = full
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = full
        renderer.update_scene(self.data, camera=camera)
        renderer.render()
        return renderer

    def close(self) -> None:
        """Release the renderers (the simulation itself needs no closing)."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


def _xyzquat(pos: NDArray[np.float64], quat_wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate([pos, quat_wxyz[1:], quat_wxyz[:1]])

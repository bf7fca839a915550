"""The env's observation: its layout, its space, and the function that builds it from the simulator and the task
status (positions and velocities of the base, hand, object and target in the pelvis frame; the state machine's
phase; contact flags). The table of the layout is in the env's docstring."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from controllers.expert import Phase
from g1_locomanip_env.measure import feet_touching
from g1_locomanip_env.sim import G1Sim
from g1_locomanip_env.status import TaskStatus

__all__ = ["OBS_LAYOUT", "OBS_SLICES", "observation_space", "observe"]

#: name -> (size, bound): each entry lies in [-bound, bound] (base height, phase and contacts in [0, bound]); the
#: bounds are far past anything physical and observations are clipped to them, so the space always contains what it
#: reports.
OBS_LAYOUT: dict[str, tuple[int, float]] = {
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


def _slices() -> dict[str, slice]:
    slices, start = {}, 0
    for name, (size, _) in OBS_LAYOUT.items():
        slices[name] = slice(start, start + size)
        start += size
    return slices


#: name -> slice of the observation vector.
OBS_SLICES: dict[str, slice] = _slices()


def observation_space() -> gym.spaces.Box:
    """``Box(low, high, (88,), float32)`` of :data:`OBS_LAYOUT`."""
    high = np.concatenate([np.full(size, bound) for size, bound in OBS_LAYOUT.values()]).astype(np.float32)
    low = -high
    for name in _ZERO_BASED:
        low[OBS_SLICES[name]] = 0.0
    return gym.spaces.Box(low, high, dtype=np.float32)


def observe(sim: G1Sim, status: TaskStatus, phase: Phase, space: gym.spaces.Box) -> NDArray[np.float32]:
    """The observation at the present state (``status`` measured now), clipped to ``space``."""
    state = sim.read_state()
    data, scene = sim.data, sim.scene
    R_w_base = sim.bridge.base_rotation(data)
    base = state.q[0:3]
    R_w_obj = data.xmat[sim.handles.object_body].reshape(3, 3)
    target = np.array([*scene.place_target_xy_m, scene.place_table.height_m])
    phase_onehot = np.zeros(len(Phase))
    phase_onehot[int(phase)] = 1.0
    feet = feet_touching(sim)
    parts = {
        "joint_pos": state.q[7:],
        "joint_vel": state.v[6:],
        "base_height": state.q[2:3],
        "gravity_base": R_w_base.T @ np.array([0.0, 0.0, -1.0]),
        "base_lin_vel": state.v[0:3],
        "base_ang_vel": state.v[3:6],
        "object_pos": R_w_base.T @ (status.object_position - base),
        "object_rot6": (R_w_base.T @ R_w_obj)[:, :2].T.ravel(),
        "hand_pos": R_w_base.T @ (status.hand_position - base),
        "target_pos": R_w_base.T @ (target - base),
        "phase": phase_onehot,
        "contacts": np.array([feet[0], feet[1], status.held, status.on_place_table], dtype=float),
    }
    obs = np.concatenate([parts[name] for name in OBS_LAYOUT]).astype(np.float32)
    return np.clip(obs, space.low, space.high)

"""Env factories for reinforcement learning and evaluation: a picklable factory of the wrapped env.

* :func:`make_env`: an :class:`EnvFactory` (a picklable callable, for ``SubprocVecEnv`` / ``AsyncVectorEnv`` /
  process pools) that builds ``G1LocoManip-v0`` with scene randomisation, wrapped in :class:`SceneSeeds` (which
  scene each episode gets), :class:`SuccessInfo` (``info["is_success"]``, what stable-baselines3's loggers and
  ``EvalCallback`` count) and, optionally, stable-baselines3's ``Monitor`` (episode return and length).

Scene seeds (:class:`SceneSeeds`): with ``randomize_scene`` the env draws its scene from the seed passed to
``reset`` and keeps the previous scene on a ``reset()`` without one, which is what vectorised envs do on every
auto-reset. The wrapper gives every episode its own seed: in ``"consecutive"`` mode (evaluation) episode k after
``reset(seed=s)`` gets ``s + k``, the convention of ``scripts/evaluate.py``; in ``"random"`` mode (training) the
seeds are drawn from a stream seeded by ``s``, all in ``[TRAIN_SEED_LOW, 2**31)``, so training never sees the
small seeds evaluation uses (0 is the nominal scene). The episode's seed is ``info["scene_seed"]`` after reset.

The command-line flags of the perturbation and the residual scales moved to :mod:`g1_locomanip_env.cli`; they are
importable from here as before.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

# NOTE: re-exported for compatibility (they were defined here); the one definition is in g1_locomanip_env.cli.
from g1_locomanip_env.cli import (  # noqa: F401
    PERTURB_PRESETS,
    add_perturbation_args,
    add_residual_args,
    perturbation_dict,
    perturbation_from_args,
    residual_scales_from_args,
)
from g1_locomanip_env.config import NOMINAL_TASK, Perturbation, task_perturbation

__all__ = [
    "TRAIN_SEED_LOW",
    "EnvFactory",
    "SceneSeeds",
    "SuccessInfo",
    "make_env",
]

#: Training scene seeds are drawn from ``[TRAIN_SEED_LOW, 2**31)``; evaluation uses small seeds.
TRAIN_SEED_LOW = 1_000_000
SEED_MODES = ("consecutive", "random")

class SceneSeeds(gym.Wrapper):
    """Gives every episode its own scene seed (module docstring): ``mode`` ``"consecutive"`` or ``"random"``;
    ``seed`` starts the sequence when the first reset has none (None: fresh OS entropy)."""

    def __init__(self, env: gym.Env, mode: str = "consecutive", seed: int | None = None) -> None:
        if mode not in SEED_MODES:
            raise ValueError(f"SceneSeeds mode must be one of {list(SEED_MODES)}, got {mode!r}")
        super().__init__(env)
        self.mode = mode
        self._default_seed = seed
        self._next: int | None = None
        self._stream: np.random.Generator | None = None

    def _start(self, seed: int | None) -> None:
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0] >> 1)
        self._next = int(seed)
        self._stream = np.random.default_rng(int(seed))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None or self._next is None:
            self._start(seed if seed is not None else self._default_seed)
        if self.mode == "consecutive":
            scene_seed = self._next
            self._next += 1
        else:
            scene_seed = int(self._stream.integers(TRAIN_SEED_LOW, 2**31))
        obs, info = self.env.reset(seed=scene_seed, options=options)
        info["scene_seed"] = scene_seed
        return obs, info


class SuccessInfo(gym.Wrapper):
    """``info["is_success"] = info["success"]``: the key stable-baselines3 counts for ``rollout/success_rate`` and
    ``EvalCallback``'s success rate."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["is_success"] = bool(info["success"])
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True)
class EnvFactory:
    """Builds one wrapped registered task (see :func:`make_env`); picklable."""

    action_mode: str = "residual"
    perturbation: Perturbation | None = None
    seed: int | None = None
    randomize_scene: bool = True
    seeds: str = "consecutive"
    max_episode_steps: int | None = None
    monitor: bool = True
    kwargs: dict[str, Any] = field(default_factory=dict)
    env_id: str = NOMINAL_TASK

    def __call__(self) -> gym.Env:
        import g1_locomanip_env  # noqa: F401  (registers the env in this process)

        if "torch" in sys.modules:  # an env worker needs no torch threads
            sys.modules["torch"].set_num_threads(1)
        make_kwargs = dict(self.kwargs)
        if self.max_episode_steps is not None:
            make_kwargs["max_episode_steps"] = int(self.max_episode_steps)
        if self.perturbation is not None:  # else the task's own
            make_kwargs["perturbation"] = self.perturbation
        env = gym.make(self.env_id, action_mode=self.action_mode, randomize_scene=self.randomize_scene, **make_kwargs)
        env = SuccessInfo(SceneSeeds(env, mode=self.seeds, seed=self.seed))
        if self.monitor:
            from stable_baselines3.common.monitor import Monitor

            env = Monitor(env, info_keywords=("is_success",))
        return env


def make_env(
    action_mode: str = "residual",
    perturbation: Perturbation | None = None,
    seed: int | None = None,
    randomize_scene: bool = True,
    *,
    seeds: str = "consecutive",
    max_episode_steps: int | None = None,
    monitor: bool = True,
    env_id: str = NOMINAL_TASK,
    **kwargs: Any,
) -> EnvFactory:
    """A picklable factory of the registered task ``env_id`` (:data:`~g1_locomanip_env.config.TASKS`) in
    ``action_mode`` under ``perturbation`` (None: the task's own).

    ``seed``: the first scene seed when the first ``reset`` has none; ``seeds``: ``"consecutive"`` or ``"random"``
    (:class:`SceneSeeds`); ``max_episode_steps`` replaces the 3000-step ``TimeLimit``; ``monitor`` wraps the env in
    stable-baselines3's ``Monitor``; other keyword arguments go to the env's constructor."""
    if seeds not in SEED_MODES:
        raise ValueError(f"seeds must be one of {list(SEED_MODES)}, got {seeds!r}")
    task_perturbation(env_id)  # a clear error for an id that is not a task
    if perturbation is not None and not isinstance(perturbation, Perturbation):
        raise ValueError(f"perturbation must be a Perturbation or None, got {type(perturbation).__name__}")
    if max_episode_steps is not None and int(max_episode_steps) < 1:
        raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps!r}")
    return EnvFactory(action_mode=action_mode, perturbation=perturbation, seed=seed,
                      randomize_scene=randomize_scene, seeds=seeds, max_episode_steps=max_episode_steps,
                      monitor=monitor, kwargs=dict(kwargs), env_id=env_id)

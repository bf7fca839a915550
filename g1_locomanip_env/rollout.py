"""The rollout loop: one episode of a policy on an env, from ``reset(seed=seed)`` until it terminates or truncates.

    episode = rollout(env, policy, seed, record=True)
    episode.summary.success, episode.trajectory.observations        # (T+1, 88)

Every consumer runs episodes through :func:`rollout`: evaluation (the summary), demonstration datasets (the
recorded :class:`Trajectory`), the throughput benchmark (``time_steps``: the wall time of each ``env.step`` call,
not of the policy). A policy is anything with ``reset(env, seed)`` (called after ``env.reset``) and
``act(obs, info) -> action`` (:mod:`g1_locomanip_env.policies`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from controllers.qp import FALLBACKS

__all__ = ["PROGRESS_EVERY", "Episode", "EpisodeSummary", "Policy", "Trajectory", "rollout"]

#: :func:`rollout` reports its steps to ``progress`` every this many steps (and the rest at the end)
PROGRESS_EVERY = 25


class Policy(Protocol):
    """What :func:`rollout` runs: ``reset(env, seed)`` at the start of an episode (after ``env.reset``), then
    ``act(obs, info)`` for the action of every step."""

    def reset(self, env: gym.Env, seed: int) -> None: ...

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]: ...


@dataclass(frozen=True, kw_only=True)
class EpisodeSummary:
    """How an episode went, from its last ``info``.

    ``truncated`` is Gymnasium's flag of the last step (it can be set together with ``terminated``);
    ``episode_return`` is the rewards summed in step order; ``fell`` includes an unstable simulation.
    """

    seed: int
    steps: int
    terminated: bool
    truncated: bool
    success: bool
    episode_return: float
    fell: bool
    dropped: bool
    unstable: bool  # the simulation blew up (counted as a fall)
    expert_failed: bool  # residual mode: the expert's state machine gave up
    qp_failures: int
    qp_fallbacks: dict[str, int]  # ticks answered by each QP fallback level (controllers.qp.FALLBACKS)
    final_phase: str
    placement_error_m: float
    sim_time_s: float
    wall_time_s: float


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The arrays of an episode of T steps, as a dataset stores them.

    ``observations`` (T+1, ...) in the observation space's dtype, ``actions`` (T, ...) what was passed to
    ``step`` in the action space's dtype, ``rewards`` (T,) float64, ``terminations`` and ``truncations`` (T,)
    bool; ``infos``: every info key, T+1 entries each (entry 0 is ``reset``'s info, entry t+1 that of step t);
    string infos as numpy unicode arrays.
    """

    observations: NDArray[Any]
    actions: NDArray[Any]
    rewards: NDArray[np.float64]
    terminations: NDArray[np.bool_]
    truncations: NDArray[np.bool_]
    infos: dict[str, NDArray[Any]]


@dataclass(frozen=True, eq=False)
class Episode:
    """:func:`rollout`'s result: the summary; the trajectory if recorded; each ``env.step``'s wall time (s) if
    timed."""

    summary: EpisodeSummary
    trajectory: Trajectory | None = None
    step_times_s: NDArray[np.float64] | None = None


def _stack(values: list[Any]) -> NDArray[Any]:
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=str)
    if all(isinstance(v, np.ndarray) for v in values):
        return np.stack(values)
    return np.asarray(values)


def rollout(
    env: gym.Env,
    policy: Policy,
    seed: int,
    *,
    record: bool = False,
    time_steps: bool = False,
    progress: Callable[[int], None] | None = None,
    progress_every: int = PROGRESS_EVERY,
) -> Episode:
    """One episode: ``env.reset(seed=seed)``, ``policy.reset(env, seed)``, then ``policy.act`` and ``env.step``
    until the env terminates or truncates it.

    Args:
        env: a Gymnasium env (its ``TimeLimit`` ends long episodes).
        policy: a :class:`Policy`.
        seed: the reset seed.
        record: keep the :class:`Trajectory`; then the info keys must be the same in every step and at reset
            (a dataset needs them so), else ``RuntimeError``.
        time_steps: keep the wall time of every ``env.step`` call.
        progress: called with the number of steps done since its last call, every ``progress_every`` steps and
            at the end.
        progress_every: see ``progress`` (>= 1).
    """
    if progress_every < 1:
        raise ValueError(f"progress_every must be >= 1, got {progress_every}")
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    policy.reset(env, seed)
    observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
    infos: dict[str, list[Any]] = {k: [v] for k, v in info.items()}
    step_times: list[float] = []
    episode_return, steps, unreported = 0.0, 0, 0
    while True:
        action = policy.act(obs, info)
        t_step = time.perf_counter()
        obs, reward, terminated, truncated, info = env.step(action)
        if time_steps:
            step_times.append(time.perf_counter() - t_step)
        episode_return += float(reward)
        if record:
            if info.keys() != infos.keys():
                raise RuntimeError(f"seed {seed}, step {steps}: the info keys changed from {sorted(infos)} to "
                                   f"{sorted(info)}; a dataset needs the same keys every step")
            observations.append(obs)
            actions.append(np.array(action))  # a copy: the policy may reuse its array
            rewards.append(reward)
            terminations.append(terminated)
            truncations.append(truncated)
            for k, v in info.items():
                infos[k].append(v)
        steps += 1
        unreported += 1
        if progress is not None and unreported >= progress_every:
            progress(unreported)
            unreported = 0
        if terminated or truncated:
            break
    if progress is not None and unreported:
        progress(unreported)
    trajectory = None
    if record:
        trajectory = Trajectory(
            observations=np.stack(observations).astype(env.observation_space.dtype, copy=False),
            actions=np.stack(actions).astype(env.action_space.dtype, copy=False),
            rewards=np.asarray(rewards, dtype=np.float64),
            terminations=np.asarray(terminations, dtype=bool),
            truncations=np.asarray(truncations, dtype=bool),
            infos={k: _stack(v) for k, v in infos.items()},
        )
    summary = EpisodeSummary(
        seed=int(seed),
        steps=steps,
        terminated=bool(terminated),
        truncated=bool(truncated),
        success=bool(info["success"]),
        episode_return=episode_return,
        fell=bool(info["fallen"]),
        dropped=bool(info["dropped"]),
        unstable=bool(info.get("unstable", False)),
        expert_failed=bool(info.get("expert_failed", False)),
        qp_failures=int(info["qp_failures_total"]),
        qp_fallbacks={level: int(info.get(f"qp_{level}_total", 0)) for level in FALLBACKS},
        final_phase=str(info["phase"]),
        placement_error_m=float(info["placement_error_m"]),
        sim_time_s=float(info["time_s"]),
        wall_time_s=time.perf_counter() - t0,
    )
    return Episode(summary=summary, trajectory=trajectory,
                   step_times_s=np.asarray(step_times, dtype=np.float64) if time_steps else None)

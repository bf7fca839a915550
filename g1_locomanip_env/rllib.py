"""Residual PPO on RLlib (its current API stack: env runners, learners, RLModules): the multi-node training path.

    summary = train_rllib(RllibConfig(iterations=50, num_env_runners=4), Path("out/rllib"))
    # out/rllib/checkpoint: the algorithm (evaluate.py --policy out/rllib/checkpoint), summary.json, curves

stable-baselines3 (:mod:`g1_locomanip_env.training`) stays the one-machine path; RLlib is the one that scales past
it: each env runner is a Ray actor (on any node of the cluster this process is connected to), the learner
updates the policy from what they sample.

* The env: ``register_env(ENV_NAME, env_creator)`` with the project's env factory
  (:func:`~g1_locomanip_env.rl.make_env`: ``G1LocoManip-v0`` with scene randomisation, :class:`SceneSeeds` in
  ``"random"`` mode, ``info["is_success"]``). Each env gets its own seed stream from the run's seed and its env
  runner's and vector indices (``seed + 1000 * worker_index + vector_index``): no two envs draw the same scenes,
  and a run is reproducible from its seed (to RLlib's own sampling order).
* The policy starts as the expert: the mean head of the policy network is zero-initialised (a zero residual is
  the expert, bit for bit) and its free log-std starts at ``log(init_std)``, as in the SB3 recipe.
* Success: the fraction of the episodes finished in an iteration with ``info["is_success"]``, logged by a callback
  on every env runner (``env_runners/success``; null when none finished), next to RLlib's return and length.
* Checkpoints: ``OUT/checkpoint`` (``Algorithm.save_to_path``; also every ``checkpoint_every`` iterations), whose
  policy module ``evaluate.py`` loads (:func:`load_rl_module`; deterministic: the Gaussian's mean, clipped to the
  action box). Observations are not normalised (no connector filter): the module acts on the env's observations.

Needs ``ray[rllib]`` (``pip install 'g1-locomanip[rllib]'``), which pins its own Gymnasium (1.2.2 for Ray 2.61):
the package works from that version to the newest (CI tests both ends).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from g1_locomanip_env.cli import perturbation_dict
from g1_locomanip_env.config import Perturbation

__all__ = ["ENV_NAME", "RllibConfig", "env_creator", "load_rl_module", "module_path", "train_rllib"]

#: The name the env is registered under with RLlib.
ENV_NAME = "g1_locomanip"
#: Seeds of different env runners (and of the vector envs within one) start this far apart.
RUNNER_SEED_STRIDE = 1000


@dataclass(frozen=True, kw_only=True)
class RllibConfig:
    """A residual PPO run: stop after ``iterations`` training iterations or ``time_limit_minutes`` (the first to
    come), ``num_env_runners`` Ray actors sampling (0: in this process), the PPO hyperparameters, the env's
    ``action_mode``, ``perturbation`` and ``max_episode_steps`` (None: the env's 3000)."""

    iterations: int = 1000
    time_limit_minutes: float | None = None
    num_env_runners: int = 1
    seed: int = 0
    action_mode: str = "residual"
    perturbation: Perturbation = field(default_factory=Perturbation)
    max_episode_steps: int | None = None
    # the SB3 recipe's (g1_locomanip_env.training): the expert tolerates little residual, so small steps from it
    rollout_fragment_length: int = 512
    train_batch_size: int = 2048
    minibatch_size: int = 256
    num_epochs: int = 10
    lr: float = 3e-5
    gamma: float = 0.99
    lambda_: float = 0.95
    hidden: tuple[int, ...] = (64, 64)
    init_std: float = math.exp(-4.0)  # 0.018: residual noise of std 0.05 already makes the robot fall
    checkpoint_every: int = 10

    def __post_init__(self) -> None:
        for name, low in (("iterations", 1), ("num_env_runners", 0), ("seed", 0), ("rollout_fragment_length", 1),
                          ("train_batch_size", 2), ("minibatch_size", 1), ("num_epochs", 1),
                          ("checkpoint_every", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"RllibConfig.{name} must be an integer >= {low}, got {value!r}")
        if self.minibatch_size > self.train_batch_size:
            raise ValueError(f"RllibConfig.minibatch_size ({self.minibatch_size}) must be <= train_batch_size "
                             f"({self.train_batch_size})")
        if self.time_limit_minutes is not None and not (math.isfinite(self.time_limit_minutes)
                                                        and self.time_limit_minutes > 0):
            raise ValueError(f"RllibConfig.time_limit_minutes must be > 0 or None, got {self.time_limit_minutes!r}")
        for name in ("lr", "init_std"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"RllibConfig.{name} must be finite and > 0, got {getattr(self, name)!r}")
        for name in ("gamma", "lambda_"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"RllibConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not self.hidden or any(not isinstance(h, int) or h < 1 for h in self.hidden):
            raise ValueError(f"RllibConfig.hidden must be positive layer sizes, got {self.hidden!r}")

    def env_config(self) -> dict[str, Any]:
        """What every env runner's :func:`env_creator` is given (JSON-able)."""
        return {"action_mode": self.action_mode, "perturbation": perturbation_dict(self.perturbation),
                "max_episode_steps": self.max_episode_steps, "seed": self.seed}

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["perturbation"] = perturbation_dict(self.perturbation)
        out["hidden"] = list(self.hidden)
        return out


def env_creator(env_config: Any) -> Any:
    """The env of one env-runner slot (RLlib's ``EnvContext``: the dict of :meth:`RllibConfig.env_config` and the
    runner's ``worker_index`` and ``vector_index``): the project's factory, its scene seeds drawn from a stream of
    its own."""
    from g1_locomanip_env.rl import make_env

    worker = int(getattr(env_config, "worker_index", 0))
    vector = int(getattr(env_config, "vector_index", 0))
    seed = int(env_config["seed"]) + RUNNER_SEED_STRIDE * worker + vector
    perturbation = Perturbation(**env_config["perturbation"])
    return make_env(env_config["action_mode"], perturbation, seed=seed, seeds="random",
                    max_episode_steps=env_config["max_episode_steps"], monitor=False)()


def _success_callback():
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class SuccessCallback(RLlibCallback):
        """``env_runners/success``: the mean over finished episodes of the last step's ``info["is_success"]``."""

        def on_episode_end(self, *, episode, metrics_logger=None, **kwargs) -> None:
            infos = episode.get_infos()
            last = infos[-1] if len(infos) else {}
            if metrics_logger is not None:
                metrics_logger.log_value("success", float(bool(last.get("is_success", False))), reduce="mean",
                                         window=100)

    return SuccessCallback


def _start_as_expert(module: Any, init_std: float) -> None:
    """Zero the policy head's output layer (the mean residual is 0: the expert) and set its free log-std."""
    import torch

    linear = [m for m in module.pi.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        linear[-1].weight.zero_()
        linear[-1].bias.zero_()
        log_std = [p for name, p in module.pi.named_parameters() if "log_std" in name]
        if len(log_std) != 1:
            raise RuntimeError(f"expected one free log-std parameter in the policy head, found {len(log_std)}")
        log_std[0].fill_(math.log(init_std))


def build_algorithm(config: RllibConfig) -> Any:
    """The PPO ``Algorithm`` of ``config`` (Ray must be initialised), its policy started as the expert."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    register_env(ENV_NAME, env_creator)
    ppo = (
        PPOConfig()
        .environment(ENV_NAME, env_config=config.env_config())
        # sample_timeout_s=None: wait for the env runners. An env runner steps ~50 env steps/s here (10 QPs per
        # step), so a train batch can take minutes; RLlib's default 60 s discards a slower runner's samples, and
        # a 20-minute run measured here stopped sampling after 3 iterations ("No samples returned").
        .env_runners(num_env_runners=config.num_env_runners, num_envs_per_env_runner=1,
                     rollout_fragment_length=config.rollout_fragment_length, num_cpus_per_env_runner=1,
                     sample_timeout_s=None)
        .training(lr=config.lr, gamma=config.gamma, lambda_=config.lambda_,
                  train_batch_size_per_learner=config.train_batch_size, minibatch_size=config.minibatch_size,
                  num_epochs=config.num_epochs)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(config.hidden), fcnet_activation="tanh",
                                                   vf_share_layers=False, free_log_std=True))
        .callbacks(_success_callback())
        .debugging(seed=config.seed)
    )
    algo = ppo.build_algo()
    algo.learner_group.foreach_learner(lambda learner: _start_as_expert(learner.module["default_policy"],
                                                                        config.init_std))
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)
    return algo


def _metric(result: dict[str, Any], *keys: str) -> float | None:
    value: Any = result
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
        return None  # absent, or NaN (no episode finished in that iteration): null in the JSON
    return float(value)


def train_rllib(config: RllibConfig, out: Path, *, progress: bool = True) -> dict[str, Any]:
    """Train, checkpoint to ``out / "checkpoint"``, and write ``out / "summary.json"`` (config, the curve per
    iteration: env steps, wall time, return, length, success; the final checkpoint); the summary is returned.
    Ray is started locally (``num_env_runners + 1`` CPUs) unless this process is connected to a cluster."""
    import ray

    from g1_locomanip_env.parallel import connect_ray

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    owned = not ray.is_initialized()
    if owned:
        connect_ray(None, num_cpus=config.num_env_runners + 1)
    algo = build_algorithm(config)
    checkpoint = out / "checkpoint"
    curve: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    try:
        for it in range(1, config.iterations + 1):
            result = algo.train()
            row = {
                "iteration": it,
                "env_steps": _metric(result, "num_env_steps_sampled_lifetime"),
                "wall_s": time.perf_counter() - t0,
                "episode_return_mean": _metric(result, "env_runners", "episode_return_mean"),
                "episode_len_mean": _metric(result, "env_runners", "episode_len_mean"),
                "success": _metric(result, "env_runners", "success"),
            }
            curve.append(row)
            if progress:
                print(f"iteration {it}: {row['env_steps'] or 0:.0f} env steps, {row['wall_s']:.0f} s, return "
                      f"{row['episode_return_mean']}, success {row['success']}", flush=True)
            if it % config.checkpoint_every == 0:
                algo.save_to_path(str(checkpoint.resolve()))
            if config.time_limit_minutes is not None and time.perf_counter() - t0 >= 60 * config.time_limit_minutes:
                break
        algo.save_to_path(str(checkpoint.resolve()))
    finally:
        algo.stop()
        if owned:
            ray.shutdown()
    summary = {"config": config.to_json(), "iterations": len(curve), "wall_s": time.perf_counter() - t0,
               "checkpoint": str(checkpoint), "curve": curve, "ray": ray.__version__}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


# ---------------------------------------------------------------------------------------------------- loading
def module_path(checkpoint: str | Path) -> Path:
    """The policy module inside an algorithm checkpoint (``learner_group/learner/rl_module/default_policy``), or
    the path itself if it is a module checkpoint. ``ValueError`` if neither."""
    path = Path(checkpoint)
    for candidate in (path / "learner_group" / "learner" / "rl_module" / "default_policy", path):
        if (candidate / "module_state.pkl").is_file() or (candidate / "module_state.pt").is_file() or \
                (candidate / "class_and_ctor_args.pkl").is_file():
            return candidate
    raise ValueError(f"{checkpoint}: not an RLlib algorithm checkpoint (no learner_group/learner/rl_module/"
                     "default_policy in it) nor an RLModule checkpoint")


def load_rl_module(checkpoint: str | Path) -> Any:
    """The policy ``RLModule`` of an RLlib checkpoint (on the CPU, torch on one thread)."""
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    torch.set_num_threads(1)
    return RLModule.from_checkpoint(str(module_path(checkpoint).resolve()))


def act_deterministic(module: Any, obs: Any, low: Any, high: Any) -> Any:
    """The module's deterministic action for one observation: its Gaussian's mean, clipped to ``[low, high]``."""
    import torch

    with torch.no_grad():
        out = module.forward_inference({"obs": torch.as_tensor(np.asarray(obs, dtype=np.float32)[None])})
    inputs = out["action_dist_inputs"][0].numpy()
    mean = inputs[: len(low)]
    return np.clip(mean, low, high).astype(np.float32)

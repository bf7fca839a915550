"""Residual RL on top of the scripted expert (``G1LocoManip-v0``, residual mode) with stable-baselines3: a run's
validated config, the callbacks, the action head's initialisation, the final evaluation and the run itself
(``scripts/train_residual.py`` is its command line and documents the choices).

    summary = train(TrainConfig(algo="ppo", total_timesteps=200_000, out=Path("out/residual_ppo")))

A run writes in ``out``: ``model.zip``, ``vecnormalize.pkl`` (the observation statistics evaluation applies),
``checkpoints/`` (``rl_model_<N>_steps.zip`` and ``rl_model_vecnormalize_<N>_steps.pkl`` every
``checkpoint_freq`` steps), ``eval/evaluations.npz`` and ``summary.json`` (what :func:`train` returns).

torch and stable-baselines3 are imported only by :func:`train` and what it calls.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import time
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from g1_locomanip_env.cli import perturbation_dict, write_json
from g1_locomanip_env.config import NOMINAL_TASK, TASKS, Perturbation
from g1_locomanip_env.layers import ResidualScales
from g1_locomanip_env.rl import make_env
from g1_locomanip_env.stats import wilson_interval

__all__ = [
    "ACTION_HEADS",
    "ALGOS",
    "DEFAULTS",
    "LEARN_ACTIONS",
    "MEAN_GAINS",
    "SDE_FEATURE_NORM",
    "freeze_actions",
    "START_METHODS",
    "TrainConfig",
    "final_eval",
    "init_action_head",
    "plot_curve",
    "train",
]

ALGOS = ("ppo", "sac")
ACTION_HEADS = ("zero", "ortho")
#: PPO's action mean gain per channel (``g1_locomanip_env.sb3_residual``): "unit" (stable-baselines3's ``MlpPolicy``)
#: or "std" (each channel's gain its initial std over the largest, so its mean moves at its noise's scale)
MEAN_GAINS = ("unit", "std")
#: which residual channels PPO learns (RESIDUAL_ACTIONS indices)
LEARN_ACTIONS: dict[str, tuple[int, ...]] = {"hand": (0, 1, 2), "all": tuple(range(9))}
#: per algorithm, where they differ: what a field left at None means
DEFAULTS: dict[str, dict[str, Any]] = {
    "ppo": {"batch_size": 256, "learning_rate": 2e-4, "ent_coef": "0.0", "use_sde": True,
            "learn_actions": "all", "mean_gain": "std"},
    "sac": {"batch_size": 256, "learning_rate": 3e-4, "ent_coef": "auto_0.01", "use_sde": False,
            "learn_actions": "all", "mean_gain": "unit"},
}


#: ``SubprocVecEnv`` start methods on this platform; the default is fork where available (starts in ~1 s;
#: forkserver re-imports torch in every env process)
START_METHODS = tuple(multiprocessing.get_all_start_methods())


def _bad(name: str, allowed: str, value: Any) -> ValueError:
    """The error of field ``name``, named also as its flag of ``scripts/train_residual.py``."""
    return ValueError(f"--{name.replace('_', '-')} ({name}) must be {allowed}, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """A training run; one field per flag of ``scripts/train_residual.py`` (its ``--help`` explains them).

    ``batch_size``, ``learning_rate``, ``ent_coef``, ``use_sde`` and ``learn_actions`` left at None take the algorithm's
    :data:`DEFAULTS`, ``out`` ``out/residual_<algo>`` (:meth:`resolved`); ``time_limit_minutes`` None: no
    wall-clock limit; ``stop_at_step`` None: none; ``eval_max_steps`` None: the env's 3000-step limit;
    ``target_kl`` 0: no limit; ``eval_episodes`` 0: no evaluation; ``eval_freq`` 0: only the final one;
    ``checkpoint_freq`` 0: no checkpoints. Errors name the field and its flag.
    """

    algo: str = "ppo"
    total_timesteps: int = 1_000_000
    time_limit_minutes: float | None = None
    #: stop at the first env step at which the run has taken this many steps, exactly where a time limit that ran
    #: out there stops: a time-limited run is a function of its seed and the step count it reached (its summary's
    #: ``timesteps``), so this replays it bit for bit on any machine
    stop_at_step: int | None = None
    n_envs: int = 2
    seed: int = 0
    out: Path | None = None
    start_method: str = "fork" if "fork" in START_METHODS else START_METHODS[0]
    # hyperparameters
    n_steps: int = 1024
    batch_size: int | None = None
    n_epochs: int = 10
    learning_rate: float | None = None
    gamma: float = 0.999
    #: PPO: GAE's lambda, the horizon over which an action's advantage is credited (1 / (1 - gamma * lambda) steps)
    gae_lambda: float = 0.95
    log_std_init: float = -4.0
    #: the hand residual's own initial log-std (None: ``log_std_init``): exploration where the perturbations are met
    hand_log_std_init: float | None = -2.0
    #: PPO: generalised state-dependent exploration (Raffin et al. 2022): the noise is a linear function of the
    #: policy's last features whose weights are drawn every ``sde_sample_freq`` steps, so it is held for that long
    #: and passes the governor's low-pass filters (white noise is averaged away by them)
    use_sde: bool | None = None
    sde_sample_freq: int = 100
    #: the action channels the residual learns ("all": all nine; PPO "hand": the three hand channels, the CoM and
    #: walking ones stay exactly the expert's, so that PPO's trust region is spent where the perturbed tasks are lost)
    learn_actions: str | None = None
    action_head: str = "zero"
    #: PPO: the action mean's fixed gain per channel (:data:`MEAN_GAINS`; None: PPO "std", SAC "unit"): "std"
    #: spends the trust region evenly over channels whose noise differs 7x (``g1_locomanip_env.sb3_residual``)
    mean_gain: str | None = None
    target_kl: float = 0.15
    ent_coef: float | str | None = None
    net_arch: tuple[int, ...] = (64, 64)
    buffer_size: int = 200_000
    #: the actor is frozen for this many environment steps while the critic learns the expert's values
    critic_warmup_steps: int = 16_384
    # evaluation and checkpoints
    eval_freq: int = 50_000
    #: 0: none (the held-out evaluation is ``scripts/evaluate.py``'s; one inside a time-limited run spends its budget)
    eval_episodes: int = 0
    eval_seed: int = 0
    eval_max_steps: int | None = None
    checkpoint_freq: int = 50_000
    verbose: int = 1
    # the task (perturbation None: the registered task's own)
    env_id: str = NOMINAL_TASK
    perturbation: Perturbation | None = None
    residual_scales: ResidualScales = field(default_factory=ResidualScales)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise _bad("algo", f"one of {list(ALGOS)}", self.algo)
        if self.action_head not in ACTION_HEADS:
            raise _bad("action_head", f"one of {list(ACTION_HEADS)}", self.action_head)
        if self.mean_gain is not None and self.mean_gain not in MEAN_GAINS:
            raise _bad("mean_gain", f"one of {list(MEAN_GAINS)}", self.mean_gain)
        if self.mean_gain not in (None, "unit") and self.algo != "ppo":
            raise ValueError(f"--mean-gain {self.mean_gain} is implemented for ppo only; pass --mean-gain unit with "
                             f"--algo {self.algo}")
        if self.start_method not in START_METHODS:
            raise _bad("start_method", f"one of {list(START_METHODS)}", self.start_method)
        for name, low in (("total_timesteps", 1), ("n_envs", 1), ("n_steps", 1), ("n_epochs", 1),
                          ("buffer_size", 1), ("critic_warmup_steps", 0), ("eval_freq", 0), ("eval_episodes", 0),
                          ("eval_seed", 0), ("checkpoint_freq", 0), ("seed", 0), ("sde_sample_freq", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise _bad(name, f"an integer >= {low}", value)
        if self.learn_actions is not None and self.learn_actions not in LEARN_ACTIONS:
            raise _bad("learn_actions", f"one of {list(LEARN_ACTIONS)}", self.learn_actions)
        if self.learn_actions not in (None, "all") and self.algo != "ppo":
            raise ValueError(f"--learn-actions {self.learn_actions} is implemented for ppo only; pass --learn-actions "
                             f"all with --algo {self.algo}")
        if self.use_sde is not None and not isinstance(self.use_sde, bool):
            raise _bad("use_sde", "True, False or None", self.use_sde)
        if self.use_sde and self.algo != "ppo":
            raise ValueError(f"--use-sde (use_sde) is implemented for ppo only, got --algo {self.algo}")
        if isinstance(self.verbose, bool) or not isinstance(self.verbose, int):
            raise _bad("verbose", "an integer", self.verbose)
        if self.eval_max_steps is not None and (not isinstance(self.eval_max_steps, int) or self.eval_max_steps < 1):
            raise _bad("eval_max_steps", "an integer >= 1 or None", self.eval_max_steps)
        if self.stop_at_step is not None and (isinstance(self.stop_at_step, bool) or not isinstance(
                self.stop_at_step, int) or self.stop_at_step < 1):
            raise _bad("stop_at_step", "an integer >= 1 or None", self.stop_at_step)
        if self.time_limit_minutes is not None and not (math.isfinite(self.time_limit_minutes)
                                                        and self.time_limit_minutes > 0):
            raise _bad("time_limit_minutes", "a finite number > 0 or None", self.time_limit_minutes)
        if not 0 < self.gamma <= 1:
            raise _bad("gamma", "in (0, 1]", self.gamma)
        if not 0 <= self.gae_lambda <= 1:
            raise _bad("gae_lambda", "in [0, 1]", self.gae_lambda)
        if not self.net_arch or any(isinstance(n, bool) or not isinstance(n, int) or n < 1 for n in self.net_arch):
            raise _bad("net_arch", "one or more layer sizes >= 1", self.net_arch)
        object.__setattr__(self, "net_arch", tuple(self.net_arch))
        if not (math.isfinite(self.target_kl) and self.target_kl >= 0):
            raise _bad("target_kl", "a finite number >= 0", self.target_kl)
        if not math.isfinite(self.log_std_init):
            raise _bad("log_std_init", "a finite number", self.log_std_init)
        if self.hand_log_std_init is not None and not math.isfinite(self.hand_log_std_init):
            raise _bad("hand_log_std_init", "a finite number or None", self.hand_log_std_init)
        if self.env_id not in TASKS:
            raise _bad("env", f"one of {list(TASKS)}", self.env_id)
        if self.perturbation is None:
            object.__setattr__(self, "perturbation", TASKS[self.env_id])
        if not isinstance(self.perturbation, Perturbation):
            raise _bad("perturbation", "a Perturbation", self.perturbation)
        if not isinstance(self.residual_scales, ResidualScales):
            raise _bad("residual_scales", "a ResidualScales", self.residual_scales)
        batch_size = self.batch_size if self.batch_size is not None else DEFAULTS[self.algo]["batch_size"]
        rollout = self.n_steps * self.n_envs
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 2 or (
                self.algo == "ppo" and rollout % batch_size):
            allowed = f"an integer >= 2{f' dividing n-steps * n-envs = {rollout}' if self.algo == 'ppo' else ''}"
            raise _bad("batch_size", allowed, batch_size)
        learning_rate = self.learning_rate if self.learning_rate is not None else DEFAULTS[self.algo]["learning_rate"]
        if not (math.isfinite(learning_rate) and learning_rate > 0):
            raise _bad("learning_rate", "a finite number > 0", learning_rate)
        self._ent_coef()  # validates it

    def _ent_coef(self) -> float | str:
        value = self.ent_coef if self.ent_coef is not None else DEFAULTS[self.algo]["ent_coef"]
        if self.algo == "sac" and isinstance(value, str) and (value == "auto" or value.startswith("auto_")):
            return value
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = math.nan
        if not (math.isfinite(number) and number >= 0):
            raise _bad("ent_coef", f"a number >= 0{' or auto[_INIT]' if self.algo == 'sac' else ''}", value)
        return number

    def resolved(self) -> TrainConfig:
        """This config with the algorithm's defaults in place of None (``ent_coef`` a float or ``auto...``)."""
        d = DEFAULTS[self.algo]
        return dataclasses.replace(
            self,
            out=Path(self.out) if self.out is not None else Path("out") / f"residual_{self.algo}",
            batch_size=self.batch_size if self.batch_size is not None else d["batch_size"],
            learning_rate=self.learning_rate if self.learning_rate is not None else d["learning_rate"],
            ent_coef=self._ent_coef(),
            use_sde=self.use_sde if self.use_sde is not None else d["use_sde"],
            learn_actions=self.learn_actions if self.learn_actions is not None else d["learn_actions"],
            mean_gain=self.mean_gain if self.mean_gain is not None else d["mean_gain"],
        )


# ---------------------------------------------------------------------------------------------------- callbacks
@cache
def _callbacks():
    """The callback classes (defined on first use, so that stable-baselines3 is imported only when training)."""
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

    class WallClockLimit(BaseCallback):
        """Stops training once ``seconds`` have passed since ``t0``."""

        def __init__(self, seconds: float, t0: float) -> None:
            super().__init__()
            self.seconds, self.t0, self.reached = seconds, t0, False

        def _on_step(self) -> bool:
            if time.perf_counter() - self.t0 >= self.seconds:
                self.reached = True
                return False
            return True

    class StepLimit(BaseCallback):
        """Stops training at the first step at which ``steps`` env steps have been taken: where a
        :class:`WallClockLimit` that ran out at that step stops (the same callback slot, the same return)."""

        def __init__(self, steps: int) -> None:
            super().__init__()
            self.steps, self.reached = steps, False

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.steps:
                self.reached = True
                return False
            return True

    class SeededEvalCallback(EvalCallback):
        """``EvalCallback`` on the same scenes every time (seeds ``eval_seed``, ``eval_seed`` + 1, ...); keeps the
        history of success rates."""

        def __init__(self, *args: Any, eval_seed: int, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.eval_seed = eval_seed
            self.history: list[dict[str, float]] = []

        def _on_step(self) -> bool:
            evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
            if evaluating:
                self.eval_env.seed(self.eval_seed)
            t0 = time.perf_counter()
            result = super()._on_step()
            if evaluating:
                rate = float(np.mean(self._is_success_buffer)) if self._is_success_buffer else math.nan
                self.history.append({"timesteps": int(self.num_timesteps), "success_rate": rate,
                                     "mean_return": float(self.last_mean_reward),
                                     "wall_time_s": time.perf_counter() - t0})
            return result

    class CriticWarmup(BaseCallback):
        """The actor's parameters (policy network, action mean, log-std) take no gradient until ``steps``
        environment steps have passed: the critic first learns the values of the policy as it starts (the
        expert), so that the first policy updates follow advantages of a trained critic, not of a random one."""

        def __init__(self, steps: int, algo: str) -> None:
            super().__init__()
            self.steps, self.algo, self.frozen, self.released_at = steps, algo, False, None

        def _actor_parameters(self) -> list[Any]:
            if self.algo == "ppo":
                p = self.model.policy
                return [*p.mlp_extractor.policy_net.parameters(), *p.action_net.parameters(), p.log_std]
            return list(self.model.actor.parameters())

        def _set(self, frozen: bool) -> None:
            for param in self._actor_parameters():
                param.requires_grad_(not frozen)
            self.frozen = frozen

        def _on_training_start(self) -> None:
            if self.steps > 0:
                self._set(True)

        def _on_step(self) -> bool:
            if self.frozen and self.num_timesteps >= self.steps:
                self._set(False)
                self.released_at = int(self.num_timesteps)
            return True

    class EpisodeCurve(BaseCallback):
        """Every finished training episode: environment steps and wall time when it ended, return, length, success
        (stable-baselines3's ``Monitor`` info)."""

        def __init__(self, t0: float) -> None:
            super().__init__()
            self.t0, self.rows = t0, []

        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep is not None:
                    self.rows.append({"timesteps": int(self.num_timesteps),
                                      "wall_time_s": time.perf_counter() - self.t0,
                                      "return": float(ep["r"]), "length": int(ep["l"]),
                                      "success": bool(info.get("is_success", False))})
            return True

    return WallClockLimit, StepLimit, SeededEvalCallback, CriticWarmup, EpisodeCurve


def plot_curve(curve: list[dict[str, Any]], evaluations: list[dict[str, Any]], path: Path, title: str,
               window: int = 20) -> None:
    """Training curves (PNG): success (rolling over ``window`` episodes; the evaluations as points) and return
    against environment steps, and success against wall time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    if curve:
        steps = np.array([r["timesteps"] for r in curve])
        wall = np.array([r["wall_time_s"] for r in curve]) / 60.0
        ok = np.array([r["success"] for r in curve], float)
        ret = np.array([r["return"] for r in curve])
        k = np.ones(min(window, len(ok))) / min(window, len(ok))
        roll = np.convolve(ok, k, mode="valid")
        axes[0].plot(steps[len(steps) - len(roll):], 100 * roll, label=f"training, last {len(k)} episodes")
        axes[1].plot(steps, ret, ".", alpha=0.4)
        axes[1].plot(steps[len(steps) - len(roll):], np.convolve(ret, k, mode="valid"))
        axes[2].plot(wall[len(wall) - len(roll):], 100 * roll)
    if evaluations:
        axes[0].plot([e["timesteps"] for e in evaluations], [100 * e["success_rate"] for e in evaluations], "o",
                     label="evaluation (deterministic)")
    for ax in axes[:2]:
        ax.xaxis.set_major_formatter(lambda x, _pos: f"{x / 1000:g}k")
    axes[0].set(xlabel="environment steps", ylabel="success, %", ylim=(0, 100))
    if curve or evaluations:
        axes[0].legend(fontsize=7)
    axes[1].set(xlabel="environment steps", ylabel="episode return")
    axes[2].set(xlabel="wall time, min", ylabel="success, %", ylim=(0, 100))
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: gSDE: the norm of the initial (64, 64) tanh policy's last features on this task's normalised observations, median
#: over the first 400 steps of ``G1LocoManip-Heavy-v0`` (5th-95th percentile 3.1-5.6). An action's noise std is
#: that norm times the std of its noise weights, so the weights start at ``exp(log_std_init) / SDE_FEATURE_NORM``
#: and ``log_std_init`` keeps meaning the initial action std.
SDE_FEATURE_NORM = 5.0


def initial_log_std(config: TrainConfig, n_actions: int) -> list[float]:
    """Each action's initial log std: ``log_std_init``, the hand's three ``hand_log_std_init`` (if set)."""
    hand = config.hand_log_std_init if config.hand_log_std_init is not None else config.log_std_init
    return [hand if i in LEARN_ACTIONS["hand"] else config.log_std_init for i in range(n_actions)]


def init_action_head(model: Any, algo: str, log_std_init: float, head: str,
                     hand_log_std_init: float | None = None) -> None:
    """The initial residual near zero (``scripts/train_residual.py``'s docstring): ``head`` ``"zero"`` zeroes the
    action mean layer (the initial deterministic policy is the expert exactly), ``"ortho"`` keeps (PPO) or sets
    (SAC) stable-baselines3's orthogonal init with gain 0.01; the action noise std starts at ``exp(log_std_init)``,
    on the three hand channels at ``exp(hand_log_std_init)`` (None: the same); with gSDE (PPO ``use_sde``) the
    log-std is a (features, actions) matrix whose columns start ``log(SDE_FEATURE_NORM)`` lower."""
    import torch

    zero = head == "zero"
    hand = list(LEARN_ACTIONS["hand"])  # RESIDUAL_ACTIONS: hand_dx, hand_dy, hand_dz first
    with torch.no_grad():
        if algo == "ppo":
            action_net = model.policy.action_net
            if zero:
                action_net.weight.zero_()
                action_net.bias.zero_()
            log_std = model.policy.log_std  # (actions,) or, with gSDE, (features, actions)
            shift = math.log(SDE_FEATURE_NORM) if log_std.dim() == 2 else 0.0
            log_std.fill_(log_std_init - shift)
            if hand_log_std_init is not None:
                log_std[..., hand] = hand_log_std_init - shift
        else:
            actor = model.actor
            if zero:
                actor.mu.weight.zero_()
            else:
                torch.nn.init.orthogonal_(actor.mu.weight, gain=0.01)
            actor.mu.bias.zero_()
            actor.log_std.weight.zero_()
            actor.log_std.bias.fill_(log_std_init)
            if hand_log_std_init is not None:
                actor.log_std.bias[hand] = hand_log_std_init


def freeze_actions(model: Any, learned: tuple[int, ...]) -> None:
    """PPO: the action mean's rows and the log-std's entries of the channels not in ``learned`` take no gradient
    (hooks zero it; Adam then leaves them as they are: with a zero action head their residual stays exactly 0)."""
    import torch

    policy = model.policy
    keep = torch.zeros(policy.action_net.out_features)
    keep[list(learned)] = 1.0
    policy.action_net.weight.register_hook(lambda g: g * keep[:, None])
    policy.action_net.bias.register_hook(lambda g: g * keep)
    policy.log_std.register_hook(lambda g: g * keep)  # (actions,) or gSDE's (features, actions): broadcast


def final_eval(model: Any, eval_env: Any, n: int, seed: int) -> dict[str, Any]:
    """``n`` deterministic episodes on seeds ``seed``, ``seed`` + 1, ... (the training's observation statistics):
    successes with a 95% Wilson interval, mean return and length."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import sync_envs_normalization

    sync_envs_normalization(model.get_env(), eval_env)
    eval_env.seed(seed)
    successes: list[bool] = []

    def collect(local: dict[str, Any], _globals: dict[str, Any]) -> None:
        if local["done"]:
            successes.append(bool(local["info"].get("is_success", False)))

    rewards, lengths = evaluate_policy(model, eval_env, n_eval_episodes=n, deterministic=True,
                                       return_episode_rewards=True, callback=collect)
    ok = sum(successes)
    lo, hi = wilson_interval(ok, len(successes))
    return {"episodes": len(successes), "seeds": list(range(seed, seed + n)), "successes": ok,
            "success_rate": ok / max(len(successes), 1), "success_ci95": [lo, hi],
            "mean_return": float(np.mean(rewards)), "mean_episode_length": float(np.mean(lengths))}


# ---------------------------------------------------------------------------------------------------- the run
def train(config: TrainConfig, *, started_at: float | None = None) -> dict[str, Any]:
    """Train, save the model and statistics, evaluate, write ``summary.json``; returns the summary.

    ``started_at`` (``time.perf_counter()``, default now) is when the run began: the time limit counts from it.
    Ctrl-C stops training and still saves. Prints progress lines to stdout.
    """
    t_start = time.perf_counter() if started_at is None else started_at
    c = config.resolved()
    out = c.out
    out.mkdir(parents=True, exist_ok=True)

    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    torch.set_num_threads(1)
    WallClockLimit, StepLimit, SeededEvalCallback, CriticWarmup, EpisodeCurve = _callbacks()
    perturbation, scales = c.perturbation, c.residual_scales
    factory = make_env("residual", perturbation, seed=c.seed, seeds="random", residual_scales=scales,
                       env_id=c.env_id)
    if c.n_envs > 1:
        venv = SubprocVecEnv([factory] * c.n_envs, start_method=c.start_method)
    else:
        venv = DummyVecEnv([factory])
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=c.gamma)
    eval_env = None
    if c.eval_episodes > 0:
        eval_factory = make_env("residual", perturbation, seed=c.eval_seed, seeds="consecutive",
                                max_episode_steps=c.eval_max_steps, residual_scales=scales, env_id=c.env_id)
        eval_env = VecNormalize(DummyVecEnv([eval_factory]), training=False, norm_obs=True, norm_reward=False,
                                clip_obs=10.0, gamma=c.gamma)

    net = list(c.net_arch)
    if c.algo == "ppo":
        hyper = dict(n_steps=c.n_steps, batch_size=c.batch_size, n_epochs=c.n_epochs, learning_rate=c.learning_rate,
                     gamma=c.gamma, gae_lambda=c.gae_lambda, clip_range=0.2, ent_coef=c.ent_coef, vf_coef=0.5,
                     max_grad_norm=0.5, target_kl=c.target_kl if c.target_kl > 0 else None,
                     use_sde=c.use_sde, sde_sample_freq=c.sde_sample_freq if c.use_sde else -1,
                     policy_kwargs=dict(net_arch=dict(pi=net, vf=net), log_std_init=c.log_std_init,
                                        ortho_init=True, activation_fn=torch.nn.Tanh))
        policy: Any = "MlpPolicy"
        if c.mean_gain == "std":
            from g1_locomanip_env.sb3_residual import ResidualActorCriticPolicy, gains_from_log_std

            policy = ResidualActorCriticPolicy
            hyper["policy_kwargs"]["action_gain"] = gains_from_log_std(initial_log_std(c, venv.action_space.shape[0]))
        model = PPO(policy, venv, seed=c.seed, device="cpu", verbose=c.verbose, **hyper)
    else:
        act_dim = venv.action_space.shape[0]
        # the entropy of the initial Gaussian (the tanh squash is ~identity near zero)
        target_entropy = float(act_dim * (c.log_std_init + 0.5 * math.log(2 * math.pi * math.e)))
        hyper = dict(buffer_size=c.buffer_size, batch_size=c.batch_size, learning_rate=c.learning_rate,
                     gamma=c.gamma, tau=0.005, train_freq=1, gradient_steps=1, learning_starts=0,
                     ent_coef=c.ent_coef, target_entropy=target_entropy, policy_kwargs=dict(net_arch=net))
        model = SAC("MlpPolicy", venv, seed=c.seed, device="cpu", verbose=c.verbose, **hyper)
    init_action_head(model, c.algo, c.log_std_init, c.action_head, c.hand_log_std_init)
    if c.algo == "ppo" and c.learn_actions != "all":
        freeze_actions(model, LEARN_ACTIONS[c.learn_actions])

    warmup, curve = CriticWarmup(c.critic_warmup_steps, c.algo), EpisodeCurve(t_start)
    callbacks = [warmup, curve]
    if c.checkpoint_freq > 0:
        callbacks.append(CheckpointCallback(save_freq=max(c.checkpoint_freq // c.n_envs, 1),
                                            save_path=str(out / "checkpoints"), name_prefix="rl_model",
                                            save_vecnormalize=True))
    eval_cb = None
    if eval_env is not None and c.eval_freq > 0:
        eval_cb = SeededEvalCallback(eval_env, eval_seed=c.eval_seed, n_eval_episodes=c.eval_episodes,
                                     eval_freq=max(c.eval_freq // c.n_envs, 1), log_path=str(out / "eval"),
                                     deterministic=True, verbose=c.verbose)
        callbacks.append(eval_cb)
    clock = None
    if c.time_limit_minutes is not None:
        clock = WallClockLimit(60.0 * c.time_limit_minutes, t_start)
        callbacks.append(clock)
    step_limit = None
    if c.stop_at_step is not None:
        step_limit = StepLimit(c.stop_at_step)
        callbacks.append(step_limit)

    print(f"training {c.algo.upper()} on {c.env_id}, residual mode: {c.n_envs} envs, up to "
          f"{c.total_timesteps if step_limit is None else min(c.total_timesteps, c.stop_at_step)} steps"
          f"{f' or {c.time_limit_minutes:g} min' if clock else ''}, perturbation "
          f"{perturbation_dict(perturbation) if perturbation.active else 'none'}, out {out}", flush=True)
    stopped_by = "total_timesteps"
    t_train = time.perf_counter()
    try:
        model.learn(total_timesteps=c.total_timesteps, callback=CallbackList(callbacks), progress_bar=False)
    except KeyboardInterrupt:
        stopped_by = "interrupt"
    if clock is not None and clock.reached:
        stopped_by = "time_limit"
    elif step_limit is not None and step_limit.reached:
        stopped_by = "stop_at_step"
    train_wall = time.perf_counter() - t_train
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    print(f"stopped by {stopped_by} after {model.num_timesteps} steps, {train_wall:.1f} s of training; "
          f"saved {out / 'model.zip'} and {out / 'vecnormalize.pkl'}", flush=True)

    final = None
    if eval_env is not None:
        final = final_eval(model, eval_env, c.eval_episodes, c.eval_seed)
        print(f"final evaluation: {final['successes']}/{final['episodes']} successes, "
              f"return {final['mean_return']:.2f}, length {final['mean_episode_length']:.0f}", flush=True)
    summary = {
        "algo": c.algo,
        "env_id": c.env_id,
        "action_mode": "residual",
        "seed": c.seed,
        "n_envs": c.n_envs,
        "total_timesteps_requested": c.total_timesteps,
        "timesteps": int(model.num_timesteps),
        "stopped_by": stopped_by,
        "time_limit_minutes": c.time_limit_minutes,
        "stop_at_step": c.stop_at_step,
        "train_wall_time_s": train_wall,
        "wall_time_s": time.perf_counter() - t_start,
        "steps_per_s": model.num_timesteps / train_wall if train_wall > 0 else math.nan,
        "hyperparameters": {k: v for k, v in hyper.items() if k != "policy_kwargs"}
        | {"net_arch": net, "log_std_init": c.log_std_init, "hand_log_std_init": c.hand_log_std_init,
           "sde_feature_norm": SDE_FEATURE_NORM if c.use_sde else None, "learn_actions": c.learn_actions,
           "action_head": c.action_head, "mean_gain": c.mean_gain,
           "action_gain": hyper.get("policy_kwargs", {}).get("action_gain"),
           "critic_warmup_steps": c.critic_warmup_steps},
        "actor_released_at": warmup.released_at,
        "perturbation": perturbation_dict(perturbation),
        "residual_scales": dataclasses.asdict(scales),
        "eval_seed": c.eval_seed,
        "evaluations": eval_cb.history if eval_cb is not None else [],
        "curve": curve.rows,
        "final_eval": final,
        "model": str(out / "model.zip"),
        "vecnormalize": str(out / "vecnormalize.pkl"),
    }
    write_json(out / "summary.json", summary)
    write_json(out / "curve.json", {"episodes": curve.rows, "evaluations": summary["evaluations"]})
    plot_curve(curve.rows, summary["evaluations"], out / "curve.png",
               f"{c.algo.upper()} on {c.env_id}, residual mode, seed {c.seed}: {model.num_timesteps} steps in "
               f"{train_wall / 60:.1f} min")
    venv.close()
    if eval_env is not None:
        eval_env.close()
    return summary

"""Train a residual policy on top of the scripted expert (G1LocoManip-v0, residual mode) with stable-baselines3.

    python scripts/train_residual.py --total-timesteps 200000 --time-limit-minutes 60 --n-envs 2 --seed 0 \\
        --out out/residual_ppo
    python scripts/evaluate.py --policy expert out/residual_ppo/model.zip --episodes 20 --seed 100

PPO (default) or SAC (``--algo sac``); ``--n-envs`` environments in ``SubprocVecEnv`` processes (one core each;
torch runs one thread); ``VecNormalize`` on observations and rewards. Every training episode draws its own scene
(seeds >= 1e6, ``g1_locomanip_env.rl.SceneSeeds``); the perturbation flags make every scene harder.

The residual starts at the expert: a zero action is the expert exactly, and the expert tolerates very little
residual, so the initial policy acts at zero. The action mean layer starts at zero (``--action-head zero``: the
initial deterministic policy is the expert bit for bit, and its gradient is not zero, so it learns);
stable-baselines3's orthogonal init with gain 0.01 (``--action-head ortho``) gives residuals up to ~0.03 that
already make the robot fall on seeds 1 and 2. The exploration noise starts small, ``--log-std-init -4`` (std
0.018): white residual noise of std 0.02 on all nine actions succeeds on seed 1, std 0.05 makes the robot fall on
seeds 1 and 2 (its hand meets the box at the end of the walk to the table). The std is learned. PPO: 2048 steps
per env and rollout (two envs: about two episodes), minibatches of 256, 10 epochs, ``--target-kl`` 0.02 (the KL
counts the mean's shift in stds: 0.1 std on all nine actions is a KL of 0.045, with std 0.018 a residual of only
0.002) and a learning rate of 3e-5 that stays under it (at 1e-4 the KL stop ends every update within its first
epochs, which also stops the value function's training), gamma 0.99, GAE 0.95, nets (64, 64), no entropy bonus.
SAC (not tuned):
the same start (mean layer, log-std layer at ``--log-std-init``), target entropy that of the initial noise so
entropy tuning does not widen it, and no uniform-random warm-up (``learning_starts`` 0).

Output in ``--out``: ``model.zip``, ``vecnormalize.pkl`` (the observation statistics ``evaluate.py`` applies),
``checkpoints/`` (model and statistics every ``--checkpoint-freq`` steps), ``eval/evaluations.npz`` and
``summary.json`` (timesteps, wall time, stop reason, hyperparameters, evaluation history, final evaluation).
``--time-limit-minutes`` stops training cleanly when the wall-clock budget is reached (checked every step; an
evaluation under way finishes first) and saves the model; the final evaluation (``--eval-episodes`` episodes on
seeds ``--eval-seed``, ``--eval-seed`` + 1, ...) runs after it. Ctrl-C also stops and saves.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy / torch: one core per process

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import multiprocessing  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from g1_locomanip_env.rl import (  # noqa: E402
    add_perturbation_args,
    add_residual_args,
    make_env,
    perturbation_dict,
    perturbation_from_args,
    residual_scales_from_args,
)
from g1_locomanip_env.stats import wilson_interval  # noqa: E402

ALGOS = ("ppo", "sac")
DEFAULTS = {  # per algorithm, where they differ
    "ppo": {"batch_size": 256, "learning_rate": 3e-5, "ent_coef": "0.0"},
    "sac": {"batch_size": 256, "learning_rate": 3e-4, "ent_coef": "auto_0.01"},
}


def _callbacks():
    """Callback classes (defined here so that stable-baselines3 is imported only when training)."""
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

    return WallClockLimit, SeededEvalCallback


def _init_action_head(model, algo: str, log_std_init: float, head: str) -> None:
    """The initial residual near zero: see the module docstring."""
    import torch

    zero = head == "zero"
    with torch.no_grad():
        if algo == "ppo":
            head = model.policy.action_net
            if zero:
                head.weight.zero_()
                head.bias.zero_()
        else:
            actor = model.actor
            if zero:
                actor.mu.weight.zero_()
            else:
                torch.nn.init.orthogonal_(actor.mu.weight, gain=0.01)
            actor.mu.bias.zero_()
            actor.log_std.weight.zero_()
            actor.log_std.bias.fill_(log_std_init)


def _final_eval(model, eval_env, n: int, seed: int) -> dict[str, Any]:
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


def _ent_coef(text: str, algo: str) -> float | str:
    if algo == "sac" and (text == "auto" or text.startswith("auto_")):
        return text
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"--ent-coef must be a number >= 0{' or auto[_INIT]' if algo == 'sac' else ''}, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=ALGOS, default="ppo", help="default ppo")
    parser.add_argument("--total-timesteps", type=int, default=1_000_000, help="env steps in all (default 1e6)")
    parser.add_argument("--time-limit-minutes", type=float, default=None,
                        help="stop cleanly after this much wall time (default: none)")
    parser.add_argument("--n-envs", type=int, default=2, help="parallel envs, SubprocVecEnv if > 1 (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="seeds torch, the policy's noise and the scene streams")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default out/residual_ALGO)")
    methods = multiprocessing.get_all_start_methods()
    parser.add_argument("--start-method", choices=methods, default="fork" if "fork" in methods else methods[0],
                        help="SubprocVecEnv start method (default fork where available: starts in ~1 s; forkserver "
                             "re-imports torch in every env process)")
    hp = parser.add_argument_group("hyperparameters")
    hp.add_argument("--n-steps", type=int, default=2048,
                    help="PPO: steps per env per rollout (default 2048: with 2 envs about two episodes)")
    hp.add_argument("--batch-size", type=int, default=None, help="minibatch (default 256; PPO: divides n-steps*n-envs)")
    hp.add_argument("--n-epochs", type=int, default=10, help="PPO: epochs per rollout (default 10)")
    hp.add_argument("--learning-rate", type=float, default=None, help="default PPO 3e-5, SAC 3e-4")
    hp.add_argument("--gamma", type=float, default=0.99, help="discount (default 0.99; also VecNormalize's)")
    hp.add_argument("--log-std-init", type=float, default=-4.0, help="initial log std of the actions (default -4)")
    hp.add_argument("--action-head", choices=("zero", "ortho"), default="zero",
                    help="initial action mean layer: zero (the initial deterministic policy is the expert exactly; "
                         "default) or stable-baselines3's orthogonal init with gain 0.01")
    hp.add_argument("--target-kl", type=float, default=0.02,
                    help="PPO: stop a rollout's epochs past this KL (default 0.02; 0: no limit)")
    hp.add_argument("--ent-coef", default=None, help="entropy coefficient (default PPO 0, SAC auto_0.01)")
    hp.add_argument("--net-arch", type=int, nargs="+", default=[64, 64], help="hidden layers (default 64 64)")
    hp.add_argument("--buffer-size", type=int, default=200_000, help="SAC: replay buffer (default 2e5)")
    ev = parser.add_argument_group("evaluation and checkpoints")
    ev.add_argument("--eval-freq", type=int, default=20_000, help="evaluate every N env steps (0: only at the end)")
    ev.add_argument("--eval-episodes", type=int, default=2, help="episodes per evaluation (0: none; default 2)")
    ev.add_argument("--eval-seed", type=int, default=0, help="evaluation scenes: seeds EVAL_SEED, +1, ... (default 0)")
    ev.add_argument("--eval-max-steps", type=int, default=None, help="truncate evaluation episodes (default: 3000)")
    ev.add_argument("--checkpoint-freq", type=int, default=50_000, help="checkpoint every N env steps (0: none)")
    ev.add_argument("--verbose", type=int, default=1, help="stable-baselines3 verbosity (default 1)")
    add_perturbation_args(parser)
    add_residual_args(parser)
    args = parser.parse_args(argv)

    algo = args.algo
    for name in ("total_timesteps", "n_envs", "n_steps", "n_epochs", "buffer_size"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("eval_freq", "eval_episodes", "checkpoint_freq", "eval_seed"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if args.eval_max_steps is not None and args.eval_max_steps < 1:
        parser.error(f"--eval-max-steps must be >= 1, got {args.eval_max_steps}")
    if args.time_limit_minutes is not None and not (math.isfinite(args.time_limit_minutes)
                                                    and args.time_limit_minutes > 0):
        parser.error(f"--time-limit-minutes must be > 0, got {args.time_limit_minutes}")
    if not 0 < args.gamma <= 1:
        parser.error(f"--gamma must be in (0, 1], got {args.gamma}")
    if any(n < 1 for n in args.net_arch):
        parser.error(f"--net-arch sizes must be >= 1, got {args.net_arch}")
    batch_size = args.batch_size if args.batch_size is not None else DEFAULTS[algo]["batch_size"]
    learning_rate = args.learning_rate if args.learning_rate is not None else DEFAULTS[algo]["learning_rate"]
    if not (math.isfinite(learning_rate) and learning_rate > 0):
        parser.error(f"--learning-rate must be > 0, got {learning_rate}")
    rollout = args.n_steps * args.n_envs
    if batch_size < 2 or (algo == "ppo" and rollout % batch_size):
        parser.error(f"--batch-size must be >= 2{f' and divide n-steps * n-envs = {rollout}' if algo == 'ppo' else ''}"
                     f", got {batch_size}")
    if not (math.isfinite(args.target_kl) and args.target_kl >= 0):
        parser.error(f"--target-kl must be >= 0, got {args.target_kl}")
    if not math.isfinite(args.log_std_init):
        parser.error(f"--log-std-init must be finite, got {args.log_std_init}")
    try:
        ent_coef = _ent_coef(args.ent_coef if args.ent_coef is not None else DEFAULTS[algo]["ent_coef"], algo)
        perturbation = perturbation_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    out: Path = args.out if args.out is not None else Path("out") / f"residual_{algo}"
    out.mkdir(parents=True, exist_ok=True)

    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    torch.set_num_threads(1)
    WallClockLimit, SeededEvalCallback = _callbacks()
    scales = residual_scales_from_args(args)
    factory = make_env("residual", perturbation, seed=args.seed, seeds="random", residual_scales=scales)
    if args.n_envs > 1:
        venv = SubprocVecEnv([factory] * args.n_envs, start_method=args.start_method)
    else:
        venv = DummyVecEnv([factory])
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=args.gamma)
    eval_env = None
    if args.eval_episodes > 0:
        eval_factory = make_env("residual", perturbation, seed=args.eval_seed, seeds="consecutive",
                                max_episode_steps=args.eval_max_steps, residual_scales=scales)
        eval_env = VecNormalize(DummyVecEnv([eval_factory]), training=False, norm_obs=True, norm_reward=False,
                                clip_obs=10.0, gamma=args.gamma)

    net = list(args.net_arch)
    if algo == "ppo":
        hyper = dict(n_steps=args.n_steps, batch_size=batch_size, n_epochs=args.n_epochs, learning_rate=learning_rate,
                     gamma=args.gamma, gae_lambda=0.95, clip_range=0.2, ent_coef=ent_coef, vf_coef=0.5,
                     max_grad_norm=0.5, target_kl=args.target_kl if args.target_kl > 0 else None,
                     policy_kwargs=dict(net_arch=dict(pi=net, vf=net), log_std_init=args.log_std_init,
                                        ortho_init=True, activation_fn=torch.nn.Tanh))
        model = PPO("MlpPolicy", venv, seed=args.seed, device="cpu", verbose=args.verbose, **hyper)
    else:
        act_dim = venv.action_space.shape[0]
        # the entropy of the initial Gaussian (the tanh squash is ~identity near zero)
        target_entropy = float(act_dim * (args.log_std_init + 0.5 * math.log(2 * math.pi * math.e)))
        hyper = dict(buffer_size=args.buffer_size, batch_size=batch_size, learning_rate=learning_rate,
                     gamma=args.gamma, tau=0.005, train_freq=1, gradient_steps=1, learning_starts=0,
                     ent_coef=ent_coef, target_entropy=target_entropy, policy_kwargs=dict(net_arch=net))
        model = SAC("MlpPolicy", venv, seed=args.seed, device="cpu", verbose=args.verbose, **hyper)
    _init_action_head(model, algo, args.log_std_init, args.action_head)

    callbacks = []
    if args.checkpoint_freq > 0:
        callbacks.append(CheckpointCallback(save_freq=max(args.checkpoint_freq // args.n_envs, 1),
                                            save_path=str(out / "checkpoints"), name_prefix="rl_model",
                                            save_vecnormalize=True))
    eval_cb = None
    if eval_env is not None and args.eval_freq > 0:
        eval_cb = SeededEvalCallback(eval_env, eval_seed=args.eval_seed, n_eval_episodes=args.eval_episodes,
                                     eval_freq=max(args.eval_freq // args.n_envs, 1), log_path=str(out / "eval"),
                                     deterministic=True, verbose=args.verbose)
        callbacks.append(eval_cb)
    clock = None
    if args.time_limit_minutes is not None:
        clock = WallClockLimit(60.0 * args.time_limit_minutes, t_start)
        callbacks.append(clock)

    print(f"training {algo.upper()} on residual mode: {args.n_envs} envs, up to {args.total_timesteps} steps"
          f"{f' or {args.time_limit_minutes:g} min' if clock else ''}, perturbation "
          f"{perturbation_dict(perturbation) if perturbation.active else 'none'}, out {out}", flush=True)
    stopped_by = "total_timesteps"
    t_train = time.perf_counter()
    try:
        model.learn(total_timesteps=args.total_timesteps, callback=CallbackList(callbacks), progress_bar=False)
    except KeyboardInterrupt:
        stopped_by = "interrupt"
    if clock is not None and clock.reached:
        stopped_by = "time_limit"
    train_wall = time.perf_counter() - t_train
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    print(f"stopped by {stopped_by} after {model.num_timesteps} steps, {train_wall:.1f} s of training; "
          f"saved {out / 'model.zip'} and {out / 'vecnormalize.pkl'}", flush=True)

    final = None
    if eval_env is not None:
        final = _final_eval(model, eval_env, args.eval_episodes, args.eval_seed)
        print(f"final evaluation: {final['successes']}/{final['episodes']} successes, "
              f"return {final['mean_return']:.2f}, length {final['mean_episode_length']:.0f}", flush=True)
    summary = {
        "algo": algo,
        "action_mode": "residual",
        "seed": args.seed,
        "n_envs": args.n_envs,
        "total_timesteps_requested": args.total_timesteps,
        "timesteps": int(model.num_timesteps),
        "stopped_by": stopped_by,
        "time_limit_minutes": args.time_limit_minutes,
        "train_wall_time_s": train_wall,
        "wall_time_s": time.perf_counter() - t_start,
        "steps_per_s": model.num_timesteps / train_wall if train_wall > 0 else math.nan,
        "hyperparameters": {k: v for k, v in hyper.items() if k != "policy_kwargs"}
        | {"net_arch": net, "log_std_init": args.log_std_init, "action_head": args.action_head},
        "perturbation": perturbation_dict(perturbation),
        "residual_scales": dataclasses.asdict(scales),
        "eval_seed": args.eval_seed,
        "evaluations": eval_cb.history if eval_cb is not None else [],
        "final_eval": final,
        "model": str(out / "model.zip"),
        "vecnormalize": str(out / "vecnormalize.pkl"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    venv.close()
    if eval_env is not None:
        eval_env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

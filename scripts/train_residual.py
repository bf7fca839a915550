"""Train a residual policy on top of the scripted expert (a registered task, residual mode) with stable-baselines3.

    python scripts/train_residual.py --env G1LocoManip-Heavy-v0 --time-limit-minutes 30 --seed 0 --out runs/heavy
    python scripts/evaluate.py --env G1LocoManip-Heavy-v0 --policy expert runs/heavy/model.zip --episodes 100 \\
        --seed 5000 --workers 2 --json out/eval_heavy.json

PPO (default) or SAC (``--algo sac``); ``--n-envs`` environments in ``SubprocVecEnv`` processes (one core each;
torch runs one thread); ``VecNormalize`` on observations and rewards. Every training episode draws its own scene
(seeds >= 1e6, ``g1_locomanip_env.rl.SceneSeeds``); the perturbation flags make every scene harder.

The residual starts at the expert (the recipe of residual policy learning: Silver et al. 2018, Johannink et al.
2019): a zero action is the expert exactly, and the expert tolerates very little residual, so the initial policy
acts at zero. The action mean layer starts at zero (``--action-head zero``: the initial deterministic policy is the
expert bit for bit, and its gradient is not zero, so it learns); stable-baselines3's orthogonal init with gain 0.01
(``--action-head ortho``) gives residuals up to ~0.03 that already make the robot fall on seeds 1 and 2. The
exploration noise starts small, ``--log-std-init -4`` (std 0.018): white residual noise of std 0.02 on all nine
actions succeeds on seed 1, std 0.05 makes the robot fall on seeds 1 and 2 (its hand meets the box at the end of
the walk to the table), except on the three hand channels, ``--hand-log-std-init -2`` (std 0.135, 7 mm of hand
target): the perturbed tasks are lost at the hand (a heavier box sags out of the lift, a placement lands just
outside its tolerance), and a constant hand residual of +0.6 (3 cm up) during the lift alone rescued each of the
heavy task's scenes 5000-5004. The noise is state-dependent (gSDE, ``--use-sde``, Raffin et al. 2022): a linear
function of the policy's last features whose weights are drawn anew every ``--sde-sample-freq`` 100 steps (2 s),
so each draw is a residual held for two seconds, which passes the governor's filters (time constant 0.15 s on the
hand): white noise comes out of the hand filter at 0.19 of its std, noise held for 1 s at 0.86 (measured). The std
is learned. All nine channels are learned by default; ``--learn-actions hand`` learns the hand's three only (the
CoM and walking residuals stay exactly zero), since PPO's trust region (``--target-kl``) is otherwise spent on
them: their std is 7x smaller, so the same shift of their mean costs 50x the KL, and with all nine learned every
update stopped at the KL limit after one or two epochs while the lift's mean residual moved +0.04 in 180k steps.
With the hand alone the updates ran 3-6 epochs and the hand's means moved 5x as far in 50k steps, but not up in
the lift (-1 cm in the reach instead), and the rollout success fell from 0.78 to 0.55: not the default.
The action mean has a fixed gain per channel (``--mean-gain std``, the default), its initial std over the hand's
(1 on the hand, 0.135 on the six others; ``g1_locomanip_env.sb3_residual``): Adam moves every weight at about its
learning rate, so with a gain of 1 (``--mean-gain unit``, stable-baselines3's ``MlpPolicy``, the recipe before) every
channel's mean moves at the same rate in action units, 7x faster than the small channels' noise; with the gain every
mean moves at its own noise's scale and the KL is spent evenly. The same policy at the start (a zero mean, the same
noise), another parametrisation for the optimiser. Measured on the heavy task (the README): the KL limit stopped 41
of 146 updates early (seed 0) against all of them with a gain of 1; the mean policy after 200k steps succeeded in 94
of 100 held-out scenes against 58 with a gain of 1 after 186k (seed 0), and after 30 minutes in 74 and 96 (seeds 0
and 1) against 58, 55 and 37 (seeds 0-2). For the
first ``--critic-warmup-steps`` (16,384: eight rollouts) the actor is frozen and only the critic learns, so the
first policy updates follow advantages of a critic trained on the expert's own returns (Silver et al.'s burn-in).
Observations and rewards are normalised (``VecNormalize``). PPO: 1024 steps per env and rollout (two envs: about
one episode), minibatches of 256, 10 epochs, a learning rate of 2e-4 with ``--target-kl`` 0.15, ``--gamma`` 0.999
(a 20 s horizon at 50 Hz: the lift's payoff, the carry, the placement and the success, comes 5-15 s after it; at
0.99 it is out of sight), GAE 0.95 (``--gae-lambda``; 0.99, to credit the lift's payoff over 2 s instead of 0.4 s,
tried with the reward's earlier 8 cm lift term: rollout success 0.51 at 100k steps, and no lift residual), nets
(64, 64), no entropy bonus. The reward's lift term counts up to the expert's 10 cm lift (``RewardConfig.lift_m``),
past the 8 cm that counts as lifted: a heavier box that sags short of it still has progress to make, paid as it
rises (with it the same recipe went from 54/100 to 85/100 on the heavy task: README).
SAC (not tuned):
the same start (mean layer, log-std layer at ``--log-std-init``), target entropy that of the initial noise so
entropy tuning does not widen it, and no uniform-random warm-up (``learning_starts`` 0).

Output in ``--out``: ``model.zip``, ``vecnormalize.pkl`` (the observation statistics ``evaluate.py`` applies),
``checkpoints/`` (model and statistics every ``--checkpoint-freq`` steps), ``eval/evaluations.npz`` and
``summary.json`` (timesteps, wall time, stop reason, hyperparameters, evaluation history, final evaluation).
``--time-limit-minutes`` stops training cleanly when the wall-clock budget is reached (checked every step; an
evaluation under way finishes first) and saves the model; the final evaluation (``--eval-episodes`` episodes on
seeds ``--eval-seed``, ``--eval-seed`` + 1, ...) runs after it. Ctrl-C also stops and saves. A time-limited run
stops at whatever step count the machine reached by then; it is a function of its seed and that count
(``timesteps`` in ``summary.json``), and ``--stop-at-step`` that count with the same seed and flags replays it bit for
bit on any machine, however fast. The library behind it is ``g1_locomanip_env.training``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy / torch: one core per process

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from g1_locomanip_env.cli import (  # noqa: E402
    add_env_arg,
    add_perturbation_args,
    add_residual_args,
    finite_float,
    non_negative_float,
    non_negative_int,
    perturbation_from_args,
    positive_float,
    positive_int,
    residual_scales_from_args,
)
from g1_locomanip_env.training import (  # noqa: E402
    ACTION_HEADS,
    ALGOS,
    LEARN_ACTIONS,
    MEAN_GAINS,
    START_METHODS,
    TrainConfig,
    train,
)


def main(argv: list[str] | None = None) -> int:
    t_start = time.perf_counter()  # the time limit counts from here
    d = TrainConfig()  # the defaults
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=ALGOS, default=d.algo, help="default ppo")
    parser.add_argument("--total-timesteps", type=positive_int("--total-timesteps"), default=d.total_timesteps,
                        help="env steps in all (default 1e6)")
    parser.add_argument("--time-limit-minutes", type=positive_float("--time-limit-minutes"),
                        default=d.time_limit_minutes, help="stop cleanly after this much wall time (default: none)")
    parser.add_argument("--stop-at-step", type=positive_int("--stop-at-step"), default=d.stop_at_step, metavar="N",
                        help="stop at env step N, where a time limit that ran out there stops: with a time-limited "
                             "run's seed and the timesteps of its summary.json, replays it bit for bit")
    parser.add_argument("--n-envs", type=positive_int("--n-envs"), default=d.n_envs,
                        help="parallel envs, SubprocVecEnv if > 1 (default 2)")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=d.seed,
                        help="seeds torch, the policy's noise and the scene streams")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default out/residual_ALGO)")
    parser.add_argument("--start-method", choices=START_METHODS, default=d.start_method,
                        help="SubprocVecEnv start method (default fork where available: starts in ~1 s; forkserver "
                             "re-imports torch in every env process)")
    hp = parser.add_argument_group("hyperparameters")
    hp.add_argument("--n-steps", type=positive_int("--n-steps"), default=d.n_steps,
                    help="PPO: steps per env per rollout (default 1024: with 2 envs about one episode)")
    hp.add_argument("--batch-size", type=positive_int("--batch-size"), default=d.batch_size,
                    help="minibatch (default 256; PPO: divides n-steps*n-envs)")
    hp.add_argument("--n-epochs", type=positive_int("--n-epochs"), default=d.n_epochs,
                    help="PPO: epochs per rollout (default 10)")
    hp.add_argument("--learning-rate", type=positive_float("--learning-rate"), default=d.learning_rate,
                    help="default PPO 2e-4, SAC 3e-4")
    hp.add_argument("--gamma", type=positive_float("--gamma"), default=d.gamma,
                    help="discount, in (0, 1] (default 0.999: a 20 s horizon at 50 Hz; also VecNormalize's)")
    hp.add_argument("--gae-lambda", type=finite_float("--gae-lambda"), default=d.gae_lambda,
                    help=f"PPO: GAE's lambda, in [0, 1] (default {d.gae_lambda})")
    hp.add_argument("--log-std-init", type=finite_float("--log-std-init"), default=d.log_std_init,
                    help="initial log std of the actions (default -4)")
    hp.add_argument("--hand-log-std-init", type=finite_float("--hand-log-std-init"), default=d.hand_log_std_init,
                    help=f"initial log-std of the three hand channels (default {d.hand_log_std_init})")
    hp.add_argument("--use-sde", action=argparse.BooleanOptionalAction, default=d.use_sde,
                    help="PPO: state-dependent exploration, noise held for --sde-sample-freq steps (default on; "
                         "SAC: off, not implemented)")
    hp.add_argument("--sde-sample-freq", type=positive_int("--sde-sample-freq"), default=d.sde_sample_freq,
                    help=f"PPO with --use-sde: draw new noise weights every N steps (default {d.sde_sample_freq}: "
                         f"{d.sde_sample_freq / 50:g} s)")
    hp.add_argument("--learn-actions", choices=tuple(LEARN_ACTIONS), default=None,
                    help="the residual channels learned: all nine (default) or, PPO, the hand's three (the CoM and "
                         "walking residuals stay 0)")
    hp.add_argument("--action-head", choices=ACTION_HEADS, default=d.action_head,
                    help="initial action mean layer: zero (the initial deterministic policy is the expert exactly; "
                         "default) or stable-baselines3's orthogonal init with gain 0.01")
    hp.add_argument("--mean-gain", choices=MEAN_GAINS, default=d.mean_gain,
                    help="the action mean's fixed gain per channel: std (PPO's default: each channel's initial std "
                         "over the largest, so its mean moves at its noise's scale and the trust region is spent "
                         "evenly over the channels) or unit (stable-baselines3's MlpPolicy; SAC's default and only)")
    hp.add_argument("--target-kl", type=non_negative_float("--target-kl"), default=d.target_kl,
                    help="PPO: stop a rollout's epochs past 1.5 x this KL (default 0.15; 0: no limit)")
    hp.add_argument("--ent-coef", default=d.ent_coef,
                    help="entropy coefficient, >= 0 (SAC also auto or auto_INIT; default PPO 0, SAC auto_0.01)")
    hp.add_argument("--net-arch", type=positive_int("--net-arch"), nargs="+", default=list(d.net_arch),
                    help="hidden layers (default 64 64)")
    hp.add_argument("--critic-warmup-steps", type=non_negative_int("--critic-warmup-steps"),
                    default=d.critic_warmup_steps,
                    help=f"steps with the actor frozen while the critic learns (default {d.critic_warmup_steps})")
    hp.add_argument("--buffer-size", type=positive_int("--buffer-size"), default=d.buffer_size,
                    help="SAC: replay buffer (default 2e5)")
    ev = parser.add_argument_group("evaluation and checkpoints")
    ev.add_argument("--eval-freq", type=non_negative_int("--eval-freq"), default=d.eval_freq,
                    help="evaluate every N env steps (0: only at the end)")
    ev.add_argument("--eval-episodes", type=non_negative_int("--eval-episodes"), default=d.eval_episodes,
                    help="episodes per evaluation (default 0: none; the held-out evaluation is evaluate.py's, "
                         "and an evaluation inside a --time-limit-minutes run spends its budget)")
    ev.add_argument("--eval-seed", type=non_negative_int("--eval-seed"), default=d.eval_seed,
                    help="evaluation scenes: seeds EVAL_SEED, +1, ... (default 0)")
    ev.add_argument("--eval-max-steps", type=positive_int("--eval-max-steps"), default=d.eval_max_steps,
                    help="truncate evaluation episodes (default: 3000)")
    ev.add_argument("--checkpoint-freq", type=non_negative_int("--checkpoint-freq"), default=d.checkpoint_freq,
                    help="checkpoint every N env steps (0: none)")
    ev.add_argument("--verbose", type=int, default=d.verbose, help="stable-baselines3 verbosity (default 1)")
    add_env_arg(parser)
    add_perturbation_args(parser)
    add_residual_args(parser)
    args = parser.parse_args(argv)
    try:
        config = TrainConfig(
            algo=args.algo, total_timesteps=args.total_timesteps, time_limit_minutes=args.time_limit_minutes,
            stop_at_step=args.stop_at_step,
            n_envs=args.n_envs, seed=args.seed, out=args.out, start_method=args.start_method, n_steps=args.n_steps,
            batch_size=args.batch_size, n_epochs=args.n_epochs, learning_rate=args.learning_rate, gamma=args.gamma,
            gae_lambda=args.gae_lambda,
            log_std_init=args.log_std_init, hand_log_std_init=args.hand_log_std_init, use_sde=args.use_sde,
            sde_sample_freq=args.sde_sample_freq, learn_actions=args.learn_actions,
            action_head=args.action_head, mean_gain=args.mean_gain, target_kl=args.target_kl,
            ent_coef=args.ent_coef, net_arch=tuple(args.net_arch), buffer_size=args.buffer_size,
            critic_warmup_steps=args.critic_warmup_steps,
            eval_freq=args.eval_freq, eval_episodes=args.eval_episodes, eval_seed=args.eval_seed,
            eval_max_steps=args.eval_max_steps, checkpoint_freq=args.checkpoint_freq, verbose=args.verbose,
            env_id=args.env, perturbation=perturbation_from_args(args), residual_scales=residual_scales_from_args(args),
        )
    except ValueError as exc:
        parser.error(str(exc))
    train(config, started_at=t_start)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Residual PPO on RLlib (the multi-node path; stable-baselines3's scripts/train_residual.py is the one-machine one).

    python scripts/train_rllib.py --iterations 50 --num-env-runners 2 --time-limit-minutes 20 --out out/rllib
    python scripts/evaluate.py --policy expert out/rllib/checkpoint --episodes 40 --seed 100 --workers 2
    python scripts/train_rllib.py --ray-address auto --num-env-runners 32 ...   # on a Ray cluster (README)

PPO on RLlib's current API stack: ``--num-env-runners`` env runners (Ray actors, one CPU each; 0: sampling in this
process), one learner in this process. The env is the project's (``register_env`` with its factory): residual
mode, a scene per episode from seeds drawn per env runner (the run's ``--seed`` and the runner's index), the
perturbation flags as in train_residual.py. The policy starts as the expert (zero mean head, std ``--init-std``).
Stops after ``--iterations`` or ``--time-limit-minutes``. Output in ``--out``: ``checkpoint/`` (the algorithm; its
policy module is what evaluate.py loads) and ``summary.json`` (config and the curve per iteration: env steps, wall
time, return, episode length, success). Needs ``pip install -e ".[rllib]"`` (RLlib pins Gymnasium 1.2.2). The
library behind it is ``g1_locomanip_env.rllib``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy / torch: one core per process

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from g1_locomanip_env.cli import (  # noqa: E402
    add_perturbation_args,
    argtype,
    non_negative_int,
    perturbation_from_args,
    positive_float,
    positive_int,
    ray_address,
)


def main(argv: list[str] | None = None) -> int:
    from g1_locomanip_env.rllib import RllibConfig

    d = RllibConfig()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--iterations", type=positive_int("--iterations"), default=d.iterations,
                        help=f"training iterations at most (default {d.iterations})")
    parser.add_argument("--time-limit-minutes", type=positive_float("--time-limit-minutes"), default=None,
                        help="stop after this much wall time (checked after each iteration)")
    parser.add_argument("--num-env-runners", type=non_negative_int("--num-env-runners"), default=d.num_env_runners,
                        help=f"env runners, one CPU each (default {d.num_env_runners}; 0: in this process)")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=d.seed)
    parser.add_argument("--rollout-fragment-length", type=positive_int("--rollout-fragment-length"),
                        default=d.rollout_fragment_length)
    parser.add_argument("--train-batch-size", type=positive_int("--train-batch-size"), default=d.train_batch_size)
    parser.add_argument("--minibatch-size", type=positive_int("--minibatch-size"), default=d.minibatch_size)
    parser.add_argument("--num-epochs", type=positive_int("--num-epochs"), default=d.num_epochs)
    parser.add_argument("--lr", type=positive_float("--lr"), default=d.lr)
    parser.add_argument("--init-std", type=positive_float("--init-std"), default=d.init_std,
                        help=f"the policy's initial action std (default {d.init_std:.3f})")
    parser.add_argument("--max-episode-steps", type=positive_int("--max-episode-steps"), default=None,
                        help="cut episodes after this many steps (default: the env's 3000)")
    parser.add_argument("--checkpoint-every", type=positive_int("--checkpoint-every"), default=d.checkpoint_every,
                        help=f"iterations between checkpoints (default {d.checkpoint_every})")
    parser.add_argument("--ray-address", type=argtype(ray_address, "--ray-address"), default=None,
                        metavar="auto|HOST:PORT", help="train on this Ray cluster (default: a local instance)")
    add_perturbation_args(parser)
    args = parser.parse_args(argv)
    try:
        config = RllibConfig(iterations=args.iterations, time_limit_minutes=args.time_limit_minutes,
                             num_env_runners=args.num_env_runners, seed=args.seed,
                             perturbation=perturbation_from_args(args), max_episode_steps=args.max_episode_steps,
                             rollout_fragment_length=args.rollout_fragment_length,
                             train_batch_size=args.train_batch_size, minibatch_size=args.minibatch_size,
                             num_epochs=args.num_epochs, lr=args.lr, init_std=args.init_std,
                             checkpoint_every=args.checkpoint_every)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        import ray.rllib  # noqa: F401

        from g1_locomanip_env.rllib import train_rllib
    except ImportError as exc:
        parser.error(f"RLlib is not installed ({exc}): pip install -e '.[rllib]'")
    if args.ray_address is not None:
        from g1_locomanip_env.parallel import connect_ray

        connect_ray(args.ray_address)
    summary = train_rllib(config, args.out)
    last = summary["curve"][-1] if summary["curve"] else {}
    print(f"{summary['iterations']} iterations in {summary['wall_s']:.0f} s, {last.get('env_steps') or 0:.0f} env "
          f"steps; last return {last.get('episode_return_mean')}, success {last.get('success')}; checkpoint "
          f"{summary['checkpoint']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

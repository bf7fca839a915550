"""Stress the action layer: adversarial action sequences in the action box, and what they do to the robot.

    python scripts/stress_actions.py --mode residual --policy random --episodes 20 --seed 1000 --workers 2 \\
        --json out/stress_random.json
    python scripts/stress_actions.py --mode task --policy bangbang --switch-every 5 --episodes 20 --max-steps 1500
    python scripts/stress_actions.py --mode residual --policy noise --noise-std 0.3 --episodes 20

Policies (seeded by the episode's seed): ``random`` (uniform in [-1, 1] every step), ``bangbang`` (every channel at
-1 or +1, random signs, all switching every ``--switch-every`` steps), ``ou`` (Ornstein-Uhlenbeck noise: stationary
std ``--ou-sigma``, rate ``--ou-theta`` 1/s), ``noise`` (the scripted expert plus Gaussian noise of
``--noise-std``). Episode i is ``reset(seed=SEED + i)`` with scene randomisation; it runs until the env ends it
(success, fall, drop, in residual mode the expert's state machine giving up) or ``--max-steps``.

Reports falls, MuJoCo instabilities, QP failures by fallback level (cold re-solve, balance-only QP, held torques),
falls after a balance-only fallback, and the success rate with its 95% Wilson interval, per episode and in total.
Torque mode is raw torques, which the action layer does not protect; it is not offered here.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy: one core per process

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from controllers.qp import FALLBACKS  # noqa: E402
from g1_locomanip_env.cli import (  # noqa: E402
    add_backend_args,
    backend_from_args,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
    write_json,
)
from g1_locomanip_env.evaluation import EvalConfig, evaluate, format_episode, summarize  # noqa: E402
from g1_locomanip_env.parallel import echo  # noqa: E402
from g1_locomanip_env.policies import STRESS_POLICIES, PolicySpec  # noqa: E402

POLICIES = ("random", *STRESS_POLICIES)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mode", choices=("residual", "task"), default="residual",
                        help="action mode (default residual)")
    parser.add_argument("--policy", choices=POLICIES, required=True)
    parser.add_argument("--episodes", type=positive_int("--episodes"), default=20, help="default 20")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=1000,
                        help="episode i uses reset seed SEED + i (default 1000: held out from the evaluations' seeds)")
    parser.add_argument("--workers", type=positive_int("--workers"), default=2, help="parallel processes (default 2)")
    parser.add_argument("--max-steps", type=positive_int("--max-steps"), default=None,
                        help="truncate episodes after this many steps (default: the env's 3000)")
    parser.add_argument("--switch-every", type=positive_int("--switch-every"), default=5,
                        help="bangbang: steps between switches (default 5)")
    parser.add_argument("--ou-theta", type=positive_float("--ou-theta"), default=2.0, help="ou: rate, 1/s (default 2)")
    parser.add_argument("--ou-sigma", type=non_negative_float("--ou-sigma"), default=0.5,
                        help="ou: stationary std (default 0.5)")
    parser.add_argument("--noise-std", type=non_negative_float("--noise-std"), default=0.3,
                        help="noise: std of the Gaussian noise on the expert's action (default 0.3)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    add_backend_args(parser)
    args = parser.parse_args(argv)
    backend = backend_from_args(parser, args)

    params = {"bangbang": (("switch_every", args.switch_every),),
              "ou": (("theta", args.ou_theta), ("sigma", args.ou_sigma)),
              "noise": (("std", args.noise_std),)}.get(args.policy, ())
    spec = PolicySpec(kind=args.policy, params=params)
    config = EvalConfig(action_mode=args.mode, max_steps=args.max_steps)
    seeds = [args.seed + i for i in range(args.episodes)]
    t0 = time.perf_counter()
    episodes = evaluate({spec.label: spec}, seeds, config, workers=args.workers, backend=backend,
                        on_episode=lambda label, e, done, total: echo(format_episode(label, e, done, total)))
    wall = time.perf_counter() - t0
    block = summarize(spec.label, spec, episodes[spec.label])
    lo, hi = block["success_ci95"]
    fallbacks = ", ".join(f"{level} {block['qp_fallbacks'][level]}" for level in FALLBACKS)
    print(f"\n{spec.label}, {args.mode} mode, {args.episodes} episodes from seed {args.seed}"
          f"{f', cut at {args.max_steps} steps' if args.max_steps else ''}:\n"
          f"  falls {block['falls']} (unstable {block['unstable']}), drops {block['drops']}, "
          f"expert gave up {block['expert_failed']}, cut {block['truncations']}\n"
          f"  QP failures {block['qp_failures']} ({fallbacks}); falls after a balance-only fallback "
          f"{block['falls_after_balance_only']}\n"
          f"  success {block['successes']}/{block['episodes']} = {100 * block['success_rate']:.1f}% "
          f"(95% CI {100 * lo:.0f}-{100 * hi:.0f}%); mean length {block['mean_episode_length']:.0f} steps; "
          f"wall {wall:.0f} s")
    if args.json is not None:
        write_json(args.json, {"mode": args.mode, "policy": args.policy, "params": dict(params), "seed": args.seed,
                               "seeds": seeds, "max_steps": args.max_steps, "workers": args.workers,
                               "backend": args.backend,
                               "wall_time_s": wall, **block})
    return 0


if __name__ == "__main__":
    sys.exit(main())

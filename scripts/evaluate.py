"""Evaluate policies on a registered task (``--env``, default G1LocoManip-v0) over randomised scenes: success rate
(95% Wilson interval), falls, drops, return, episode length, QP failures; each policy against the expert of the
same run (the difference of the success rates and the pooled two-proportion z-test's two-sided p-value); one
comparison table, one JSON block per policy, the markdown table (``--markdown``) and a bar chart (``--plot``).

    python scripts/evaluate.py --env G1LocoManip-Heavy-v0 --policy expert runs/heavy/model.zip --episodes 100 \\
        --seed 5000 --workers 2 --json out/eval_heavy.json --markdown out/eval_heavy.md
    python scripts/evaluate.py --action-mode task --policy expert out/bc/bc_policy.pt --episodes 50 --seed 5000

Policies: ``expert`` (the scripted expert, ``ScriptedExpert``; in residual mode the zero residual), ``expert_goal``
(task mode: the expert commanding the ends of its hand path segments, behaviour cloning's labels), ``zero`` (the
zero action), ``random`` (uniform actions in [-1, 1], seeded by the episode's seed) or the path of a
stable-baselines3 model saved by ``scripts/train_residual.py`` (``model.zip``, a checkpoint ``*_N_steps.zip``, or
the run directory holding ``model.zip``; PPO or SAC, read from the zip unless ``--algo`` says; deterministic
actions, the mean of its action distribution; ``--stochastic``: actions sampled from it as in training, seeded by the
episode's seed, with gSDE's noise drawn every ``sde_sample_freq`` steps, named ``MODEL (stochastic)`` in the
results). A model's observation normalisation is the ``VecNormalize`` statistics saved next to it
(``vecnormalize.pkl``, or ``<prefix>_vecnormalize_N_steps.pkl`` for a checkpoint), applied as in training. Also an
RLlib checkpoint (``scripts/train_rllib.py``) or a behaviour-cloned policy (``bc_policy.pt`` of
``scripts/train_bc.py``, or its directory; task mode).

Episode i of every policy uses reset seed S + i with scene randomisation (seed 0 is the nominal scene; training
draws its scenes from seeds >= 1e6), so all policies meet the same scenes. Episodes end as the env ends them
(success, a fall, a drop, in residual mode the expert's state machine giving up) or at the 3000-step time limit
(60 s); ``--max-steps N`` truncates them after N steps instead (for quick checks: a truncated episode is not a
success). Episodes run in parallel worker processes, one core each (``--workers 1``: in this process); results
depend only on the arguments. The library behind it is ``g1_locomanip_env.evaluation``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy / torch: one core per process

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from g1_locomanip_env import ACTION_MODES  # noqa: E402
from g1_locomanip_env.cli import (  # noqa: E402
    add_backend_args,
    add_env_arg,
    add_perturbation_args,
    add_residual_args,
    argtype,
    backend_from_args,
    non_negative_int,
    perturbation_from_args,
    positive_int,
    residual_scales_from_args,
    write_json,
)
from g1_locomanip_env.config import LAYOUT_CHOICES  # noqa: E402
from g1_locomanip_env.evaluation import (  # noqa: E402
    EvalConfig,
    add_comparisons,
    evaluate,
    format_episode,
    format_table,
    markdown_table,
    plot_success,
    plot_title,
    summarize,
)
from g1_locomanip_env.parallel import echo  # noqa: E402
from g1_locomanip_env.policies import (  # noqa: E402
    ALGOS,
    BUILTIN_POLICIES,
    PolicySpec,
    bc_spec,
    is_bc_policy,
    is_rllib_checkpoint,
    model_spec,
    resolve_policy,
    rllib_spec,
)


def main(argv: list[str] | None = None) -> int:
    d = EvalConfig()  # the defaults
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", nargs="+", type=argtype(resolve_policy, "--policy"), required=True,
                        metavar="POLICY", help="one or more of expert, expert_goal (task mode), zero, random, or a "
                                               "model zip / run directory, an RLlib checkpoint, a BC policy")
    parser.add_argument("--episodes", type=positive_int("--episodes"), default=10,
                        help="episodes per policy (default 10)")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=0,
                        help="episode i uses reset seed SEED + i (default 0)")
    parser.add_argument("--action-mode", choices=list(ACTION_MODES), default=d.action_mode, help="default residual")
    parser.add_argument("--algo", choices=("auto", *ALGOS), default="auto",
                        help="algorithm of model policies (default: read from the zip)")
    parser.add_argument("--stochastic", action="store_true",
                        help="stable-baselines3 models sample their action distribution (seeded by the episode's "
                             "seed; as in training) instead of acting at its mean; named 'MODEL (stochastic)'")
    parser.add_argument("--max-steps", type=positive_int("--max-steps"), default=d.max_steps, metavar="N",
                        help="truncate episodes after N steps (default: the env's 3000-step time limit)")
    parser.add_argument("--workers", type=positive_int("--workers"), default=2,
                        help="parallel processes, one core each (default 2; 1: in this process)")
    parser.add_argument("--layout", choices=list(LAYOUT_CHOICES), default=d.layout,
                        help="the place table beside the pick table (default), behind the start, or either drawn "
                             "from the episode's seed")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--plot", type=Path, default=None, help="bar chart of the success rates (PNG)")
    parser.add_argument("--markdown", type=Path, default=None,
                        help="the results table in markdown (scripts/benchmark_report.py joins several runs')")
    add_env_arg(parser)
    add_perturbation_args(parser)
    add_residual_args(parser)
    add_backend_args(parser)
    args = parser.parse_args(argv)
    try:
        config = EvalConfig(env_id=args.env, action_mode=args.action_mode, perturbation=perturbation_from_args(args),
                            residual_scales=residual_scales_from_args(args), max_steps=args.max_steps,
                            layout=args.layout)
    except ValueError as exc:
        parser.error(str(exc))
    labels = list(dict.fromkeys(args.policy))  # a policy named twice is evaluated once
    specs: dict[str, PolicySpec] = {}
    for label in labels:
        if label == "expert_goal" and args.action_mode != "task":
            parser.error("--policy expert_goal: the expert's goal commands are task actions (--action-mode task)")
        if label in BUILTIN_POLICIES:
            specs[label] = PolicySpec(kind=label)
            continue
        try:
            if is_bc_policy(label):
                specs[label] = bc_spec(label, args.action_mode)
                print(f"{label}: behaviour-cloned policy (task mode, deterministic)")
                continue
            if is_rllib_checkpoint(label):
                specs[label] = rllib_spec(label, args.action_mode)
                print(f"{label}: RLlib PPO checkpoint (its policy module, deterministic)")
                continue
            spec = model_spec(label, args.action_mode, args.algo, stochastic=args.stochastic)
        except ValueError as exc:
            parser.error(f"--policy {label}: {exc}")
        if args.stochastic:
            label = f"{label} (stochastic)"
        specs[label] = spec
        print(f"{label}: {spec.algo.upper()}, {'sampled' if spec.stochastic else 'deterministic'} actions, "
              "observation normalisation "
              f"{spec.vecnormalize or 'none (no VecNormalize statistics found)'}")

    seeds = [args.seed + i for i in range(args.episodes)]
    workers = min(args.workers, len(labels) * len(seeds))
    backend = backend_from_args(parser, args)
    t0 = time.perf_counter()
    episodes = evaluate(specs, seeds, config, workers=workers, backend=backend,
                        on_episode=lambda label, e, done, total: echo(format_episode(label, e, done, total)))
    wall = time.perf_counter() - t0

    blocks = [summarize(label, spec, episodes[label]) for label, spec in specs.items()]
    add_comparisons(blocks)
    print()
    print(format_table(blocks))
    print(f"\n{args.env}: {args.episodes} episodes per policy from seed {args.seed}, {args.action_mode} mode"
          f"{', perturbed' if config.perturbation.active else ''}"
          f"{f', cut at {args.max_steps} steps' if args.max_steps else ''}; wall {wall:.1f} s on {workers} workers"
          f"{' (Ray)' if backend == 'ray' else ''}")
    results = {
        "episodes": args.episodes,
        "seed": args.seed,
        "seeds": seeds,
        "action_mode": args.action_mode,
        **config.to_json(),
        "max_steps": args.max_steps,
        "workers": workers,
        "backend": args.backend,
        "wall_time_s": wall,
        "policies": {b["policy"]: b for b in blocks},
    }
    if args.json is not None:
        write_json(args.json, results)
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown_table([results]))
    if args.plot is not None:
        plot_success(blocks, args.plot, f"{args.env}: " + plot_title(args.episodes, args.seed, config))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Behaviour cloning from the scripted expert's task-mode demonstrations: an MLP from the observation to the task
action, fitted to a Minari dataset of ``scripts/collect_demos.py --action-mode task``, saved as ``OUT/bc_policy.pt``.

    python scripts/collect_demos.py --episodes 200 --action-mode task --seed 1000000 --out out/demos_task
    python scripts/train_bc.py --dataset out/demos_task --time-limit-minutes 20 --out out/bc
    python scripts/evaluate.py --action-mode task --policy expert out/bc/bc_policy.pt --episodes 50 --seed 500

Trains on the dataset's successful episodes (``--all-episodes``: every one), a tenth of them held out for the
validation loss (the weights kept are the best epoch's), for ``--epochs``, on one CPU thread. Then DAgger (Ross,
Gordon and Bagnell 2011): ``--dagger-rounds`` times the policy runs ``--dagger-episodes`` episodes (on
``--workers`` processes), every state it visits is labelled with the scripted expert's command there (the state
machine observes the task-mode episode), the states join the data and the fit goes on for ``--dagger-epochs``.
Plain cloning drifts off the demonstrated states; DAgger's labels are on the states the policy itself reaches.
The labels (``--labels``): by default the expert's goals (the info's ``expert_goal_action``: the hand's target at
the end of its present path segment, a function of the state); ``action``, the commands it sent, whose hand
target is a timed sample along the segment (a policy fitted to those stalled the hand short of the grasp, README).
Everything, rollouts included, stops at ``--time-limit-minutes``.
Writes ``OUT/bc_policy.pt``, ``OUT/summary.json`` (data, config, the loss per epoch) and ``OUT/loss.png``. The
library behind it is ``g1_locomanip_env.bc`` (its docstring: the losses, the file's contents).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy / torch

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from g1_locomanip_env.bc import LABELS, BCConfig, train_bc  # noqa: E402
from g1_locomanip_env.cli import non_negative_int, positive_float, positive_int, write_json  # noqa: E402


def plot_loss(summary: dict, path: Path) -> None:
    """Training and validation loss against epochs (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = summary["curve"]
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    epochs = range(1, len(curve) + 1)  # counted across the DAgger rounds (each row's "epoch" restarts per round)
    ax.semilogy(epochs, [r["train_loss"] for r in curve], label="train")
    if "val_loss" in curve[0]:
        ax.semilogy(epochs, [r["val_loss"] for r in curve], label="validation")
    for r in curve:
        if r.get("round", 0) > 0 and r["epoch"] == 1:
            ax.axvline(epochs[curve.index(r)], color="0.8", lw=0.8)  # a DAgger round's data joins here
    ax.set_xlabel("epoch (grey: a DAgger round's states join the data)")
    ax.set_ylabel("loss (MSE + 0.1 grasp BCE)")
    d = summary["data"]
    dagger = f" + {d['dagger_episodes']} DAgger episodes" if d.get("dagger_episodes") else ""
    ax.set_title(f"BC on {d['episodes']} demos ({d['pairs']} pairs){dagger}, {summary['wall_time_s'] / 60:.1f} min",
                 fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    d = BCConfig(dataset=Path("."), out=Path("."))  # the defaults
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, required=True,
                        help="the --out directory of collect_demos.py --action-mode task (or a dataset directory)")
    parser.add_argument("--dataset-id", default=None, help="which dataset, if the directory holds several")
    parser.add_argument("--out", type=Path, required=True, help="output directory (bc_policy.pt, summary.json)")
    parser.add_argument("--time-limit-minutes", type=positive_float("--time-limit-minutes"),
                        default=d.time_limit_minutes, help=f"stop after this long (default {d.time_limit_minutes:g})")
    parser.add_argument("--epochs", type=positive_int("--epochs"), default=d.epochs,
                        help=f"at most this many epochs (default {d.epochs})")
    parser.add_argument("--hidden", type=positive_int("--hidden"), nargs="+", default=list(d.hidden),
                        help=f"hidden layer sizes (default {' '.join(map(str, d.hidden))})")
    parser.add_argument("--batch-size", type=positive_int("--batch-size"), default=d.batch_size,
                        help=f"default {d.batch_size}")
    parser.add_argument("--learning-rate", type=positive_float("--learning-rate"), default=d.learning_rate,
                        help=f"Adam's (default {d.learning_rate:g})")
    parser.add_argument("--max-episodes", type=positive_int("--max-episodes"), default=None,
                        help="use at most this many (successful) episodes, in dataset order (default: all)")
    parser.add_argument("--all-episodes", action="store_true", help="train on failed episodes too")
    parser.add_argument("--phase-balance", action="store_true",
                        help="weigh each pair by the inverse frequency of its state-machine phase (default: all the "
                             "same; measured worse: README)")
    parser.add_argument("--labels", choices=list(LABELS), default=d.labels,
                        help="goal (default): the expert's command with the hand's target at the end of its present "
                             "path segment (info expert_goal_action: a function of the state); action: the command "
                             "it sent (a timed sample along the segment)")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=d.seed, help="default 0")
    parser.add_argument("--env", default=None, metavar="ID",
                        help="the task the dataset must have been collected on (default: any; evaluate with "
                             "scripts/evaluate.py --env ID)")
    dg = parser.add_argument_group("DAgger (after the fit on the demos; --dagger-rounds 0: plain behaviour cloning)")
    dg.add_argument("--dagger-rounds", type=non_negative_int("--dagger-rounds"), default=d.dagger_rounds,
                    help=f"rounds of running the policy and labelling its states with the expert's command "
                         f"(default {d.dagger_rounds})")
    dg.add_argument("--dagger-episodes", type=positive_int("--dagger-episodes"), default=d.dagger_episodes,
                    help=f"episodes per round (default {d.dagger_episodes})")
    dg.add_argument("--dagger-epochs", type=positive_int("--dagger-epochs"), default=d.dagger_epochs,
                    help=f"epochs of fitting after each round (default {d.dagger_epochs})")
    dg.add_argument("--dagger-seed", type=non_negative_int("--dagger-seed"), default=d.dagger_seed,
                    help=f"scene seeds of the rounds: DAGGER_SEED, +1, ... (default {d.dagger_seed}; keep them "
                         "apart from the demos' and the evaluation's)")
    dg.add_argument("--workers", type=positive_int("--workers"), default=d.workers,
                    help=f"processes for the DAgger episodes (default {d.workers})")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary here")
    args = parser.parse_args(argv)
    try:
        config = BCConfig(dataset=args.dataset, out=args.out, dataset_id=args.dataset_id,
                          time_limit_minutes=args.time_limit_minutes, epochs=args.epochs, hidden=tuple(args.hidden),
                          batch_size=args.batch_size, learning_rate=args.learning_rate,
                          successful_only=not args.all_episodes, max_episodes=args.max_episodes, seed=args.seed,
                          env_id=args.env, dagger_rounds=args.dagger_rounds, dagger_episodes=args.dagger_episodes,
                          dagger_epochs=args.dagger_epochs, dagger_seed=args.dagger_seed, workers=args.workers,
                          labels=args.labels, phase_balanced=args.phase_balance)
        summary = train_bc(config)
    except ValueError as exc:
        parser.error(str(exc))
    plot_loss(summary, args.out / "loss.png")
    data = summary["data"]
    dagger = "".join(f"; DAgger round {r['round']}: {r['successes']}/{r['episodes']} successes, {r['pairs']} states"
                     for r in summary["dagger"])
    print(f"trained on {data['episodes']} episodes ({data['pairs']} pairs; {data['skipped']} skipped){dagger}; "
          f"{summary['epochs']} epochs in {summary['wall_time_s']:.0f} s; best loss {summary['best_loss']:.5f}; "
          f"wrote {summary['policy']}, {args.out / 'summary.json'}, {args.out / 'loss.png'}")
    if args.json is not None:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())

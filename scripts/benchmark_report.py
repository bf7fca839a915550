"""The benchmark's results table and plot from evaluation JSONs (``scripts/evaluate.py --json``, one per task or
run): a markdown row per policy with its success, 95% Wilson interval, the difference to the expert of the same run
and the two-proportion test's p-value; a bar chart of the success rates with their intervals, grouped by task.
JSONs of the same episodes (the same task, mode, seeds and config) are joined first, so a policy evaluated on its
own (``evaluate.py --policy MODEL``) is compared with the expert of an earlier run on those scenes.

    python scripts/evaluate.py --env G1LocoManip-Heavy-v0 --policy expert runs/heavy/model.zip --episodes 100 \\
        --seed 5000 --workers 2 --json out/eval_heavy.json
    python scripts/benchmark_report.py out/eval_*.json --markdown out/benchmark.md --plot out/benchmark.png

The README's benchmark table is this script's output.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from g1_locomanip_env.evaluation import REFERENCE_POLICY, add_comparisons, markdown_table, merge_results, scales_note


def plot(results: list[dict], path: Path) -> None:
    """Success rate per policy and task with its 95% interval (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2.0 + 1.2 * sum(len(r["policies"]) for r in results), 3.8))
    x, ticks, labels = 0.0, [], []
    for r in results:
        for b in r["policies"].values():
            rate = 100 * b["success_rate"]
            lo, hi = (100 * v for v in b["success_ci95"])
            ax.bar(x, rate, yerr=[[rate - lo], [hi - rate]], capsize=5,
                   color="tab:gray" if b["policy"] == "expert" else "tab:blue")
            ax.text(x, 2, f"{b['successes']}/{b['episodes']}", ha="center", color="white", fontsize=8)
            ticks.append(x)
            name = _run_name(Path(b.get("model_path") or b["policy"])) if b["kind"] in ("model", "bc", "rllib") \
                else b["policy"]
            name += "\nsampled" if b.get("stochastic") else ""
            note = "" if b["policy"] == REFERENCE_POLICY else scales_note(r).replace(", ", "\n")
            labels.append(f"{name}{note}\n{r.get('env_id', '').replace('G1LocoManip-', '')}")
            x += 1.0
        x += 0.6
    ax.set_xticks(ticks, labels, fontsize=8)
    ax.set_ylim(0, 100)
    ax.set_ylabel("success rate, % (95% Wilson interval)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _run_name(path: Path) -> str:
    """A trained policy's name in the plot: its run directory; a checkpoint's (``RUN/checkpoints/rl_model_N_steps.zip``)
    that and its step count."""
    if path.parent.name == "checkpoints":
        steps = path.stem.removeprefix("rl_model_").removesuffix("_steps")
        return f"{path.parent.parent.name}\nat {int(steps):,} steps" if steps.isdigit() else path.parent.parent.name
    return path.parent.name


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", type=Path, nargs="+", help="evaluation JSONs (scripts/evaluate.py --json)")
    parser.add_argument("--markdown", type=Path, default=None, help="write the table here (default: print it)")
    parser.add_argument("--plot", type=Path, default=None, help="bar chart (PNG)")
    args = parser.parse_args(argv)
    loaded = []
    for path in args.results:
        try:
            r = json.loads(path.read_text())
            r["policies"].values()
        except (OSError, json.JSONDecodeError, KeyError, AttributeError, TypeError) as exc:
            parser.error(f"{path}: not an evaluation JSON of scripts/evaluate.py ({exc})")
        loaded.append(r)
    try:
        results = merge_results(loaded)
    except ValueError as exc:
        parser.error(str(exc))
    for r in results:
        add_comparisons(list(r["policies"].values()))
    table = markdown_table(results)
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(table)
    print(table, end="")
    if args.plot is not None:
        plot(results, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Evaluation of policies over the same randomised scenes: episodes on the runner, summary blocks with a Wilson
interval, the comparison table and the success plot.

    specs = {"expert": PolicySpec(kind="expert"), "ppo": policy_spec("out/residual_ppo")}
    episodes = evaluate(specs, seeds=range(100, 120), config=EvalConfig(action_mode="residual"), workers=2)
    blocks = [summarize(label, spec, episodes[label]) for label, spec in specs.items()]
    print(format_table(blocks))

Episode ``seed`` of every policy is ``reset(seed=seed)`` with scene randomisation (seed 0 is the nominal scene;
training draws its scenes from seeds >= 1e6), so all policies meet the same scenes. An episode record (one dict,
:func:`episode_record`) is a function of the policy, the seed and the config alone (its ``wall_time_s`` aside):
the number of workers does not change it.
"""

from __future__ import annotations

import json
import textwrap
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.qp import FALLBACKS
from g1_locomanip_env.cli import perturbation_dict
from g1_locomanip_env.config import LAYOUT_CHOICES, NOMINAL_TASK, TASKS, Perturbation
from g1_locomanip_env.env import ACTION_MODES
from g1_locomanip_env.layers import ResidualScales
from g1_locomanip_env.parallel import run_parallel
from g1_locomanip_env.policies import PolicySpec, make_policy
from g1_locomanip_env.rl import make_env
from g1_locomanip_env.rollout import EpisodeSummary, rollout
from g1_locomanip_env.stats import mcnemar_exact, two_proportion_test, wilson_interval

#: the policy the others are compared with
REFERENCE_POLICY = "expert"

__all__ = [
    "REFERENCE_POLICY",
    "EvalConfig",
    "add_comparisons",
    "compare",
    "episode_record",
    "evaluate",
    "format_episode",
    "format_table",
    "markdown_table",
    "merge_results",
    "plot_success",
    "plot_title",
    "scales_note",
    "summarize",
]


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """The env every policy is evaluated on: the registered task ``env_id``, ``action_mode``, ``perturbation``
    (None: the task's own), ``residual_scales`` (residual mode), ``max_steps`` (truncate episodes after this many
    steps; None: the env's 3000-step limit) and the scenes' ``layout``
    (:data:`~g1_locomanip_env.config.LAYOUT_CHOICES`)."""

    env_id: str = NOMINAL_TASK
    action_mode: str = "residual"
    perturbation: Perturbation | None = None
    residual_scales: ResidualScales = field(default_factory=ResidualScales)
    max_steps: int | None = None
    layout: str = "side"

    def __post_init__(self) -> None:
        if self.env_id not in TASKS:
            raise ValueError(f"EvalConfig.env_id must be one of {list(TASKS)}, got {self.env_id!r}")
        if self.perturbation is None:
            object.__setattr__(self, "perturbation", TASKS[self.env_id])
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"EvalConfig.action_mode must be one of {list(ACTION_MODES)}, got {self.action_mode!r}")
        if not isinstance(self.perturbation, Perturbation):
            raise ValueError(f"EvalConfig.perturbation must be a Perturbation, got {self.perturbation!r}")
        if not isinstance(self.residual_scales, ResidualScales):
            raise ValueError(f"EvalConfig.residual_scales must be a ResidualScales, got {self.residual_scales!r}")
        if self.max_steps is not None and (isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int)
                                           or self.max_steps < 1):
            raise ValueError(f"EvalConfig.max_steps must be an integer >= 1 or None, got {self.max_steps!r}")
        if self.layout not in LAYOUT_CHOICES:
            raise ValueError(f"EvalConfig.layout must be one of {list(LAYOUT_CHOICES)}, got {self.layout!r}")

    def to_json(self) -> dict[str, Any]:
        """The JSON fields of the evaluation output: env id, perturbation, residual scales, layout."""
        return {"env_id": self.env_id, "perturbation": perturbation_dict(self.perturbation),
                "residual_scales": asdict(self.residual_scales),
                "layout": self.layout}


def episode_record(s: EpisodeSummary) -> dict[str, Any]:
    """An episode as the evaluation reports it (``truncated``: cut by the time limit, not ended by the env)."""
    return {
        "seed": s.seed,
        "success": s.success,
        "return": s.episode_return,
        "length": s.steps,
        "fell": s.fell,
        "dropped": s.dropped,
        "qp_failures": s.qp_failures,
        "qp_fallbacks": s.qp_fallbacks,
        "unstable": s.unstable,
        "expert_failed": s.expert_failed,
        "truncated": s.truncated and not s.terminated,
        "final_phase": s.final_phase,
        "placement_error_m": s.placement_error_m,
        "sim_time_s": s.sim_time_s,
        "wall_time_s": s.wall_time_s,
    }


# ---------------------------------------------------------------------------------------------------- workers
#: a worker's envs (one per config) and loaded models (one per spec), kept across its jobs
_CACHE: dict[Any, Any] = {}


def _close_cache() -> None:
    """Close the envs this process keeps (it ran the jobs inline)."""
    for key, value in _CACHE.items():
        if key[0] == "env":
            value.close()
    _CACHE.clear()


def _env(config: EvalConfig):
    key = ("env", config)
    if key not in _CACHE:
        extra = {"residual_scales": config.residual_scales} if config.action_mode == "residual" else {}
        if config.layout != "side":
            extra["layout"] = config.layout
        factory = make_env(config.action_mode, config.perturbation, seeds="consecutive", env_id=config.env_id,
                           max_episode_steps=config.max_steps, monitor=False, **extra)
        _CACHE[key] = factory()
    return _CACHE[key]


def _policy(spec: PolicySpec):
    if spec.kind != "model":
        return make_policy(spec)
    key = ("model", spec)
    if key not in _CACHE:
        _CACHE[key] = make_policy(spec)
    return _CACHE[key]


def _episode_job(job: tuple[str, PolicySpec, int, EvalConfig], report: Callable[[int], None]) -> dict[str, Any]:
    """In a worker: the episode record of policy ``spec`` (named ``label``) from reset seed ``seed``."""
    _label, spec, seed, config = job
    return episode_record(rollout(_env(config), _policy(spec), seed, progress=report).summary)


def evaluate(
    specs: Mapping[str, PolicySpec],
    seeds: Iterable[int],
    config: EvalConfig,
    *,
    workers: int = 1,
    on_episode: Callable[[str, dict[str, Any], int, int], None] | None = None,
    progress: bool = True,
    backend: str = "auto",
) -> dict[str, list[dict[str, Any]]]:
    """The episodes of every policy on every seed: ``{label: [episode_record, ...]}`` in seed order.

    Args:
        specs: label -> policy.
        seeds: the reset seeds, the same for every policy.
        config: the env.
        workers: parallel workers (:func:`~g1_locomanip_env.parallel.run_parallel`).
        on_episode: ``on_episode(label, record, done, total)`` as each episode finishes (any order).
        progress: show progress bars.
        backend: the runner's backend (``"auto"``: local processes; ``"ray"``: Ray tasks): the same records.
    """
    seeds = [int(s) for s in seeds]
    jobs = [(label, spec, seed, config) for label, spec in specs.items() for seed in seeds]

    def on_result(job, record, done) -> None:
        if on_episode is not None:
            on_episode(job[0], record, done, len(jobs))

    try:
        records = run_parallel(_episode_job, jobs, workers=workers, on_result=on_result, desc="episodes", unit="ep",
                               label=lambda job: f"{job[0]} seed {job[2]}", progress=progress,
                               backend=backend)
    finally:
        _close_cache()
    out: dict[str, list[dict[str, Any]]] = {label: [] for label in specs}
    for job, record in zip(jobs, records, strict=True):
        out[job[0]].append(record)
    return out


# ---------------------------------------------------------------------------------------------------- report
def summarize(label: str, spec: PolicySpec, episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """A policy's block: success rate with its 95% Wilson interval, falls, drops, ..., and the episodes."""
    n = len(episodes)
    ok = sum(e["success"] for e in episodes)
    lo, hi = wilson_interval(ok, n)
    block = {
        "policy": label,
        "kind": spec.kind,
        "episodes": n,
        "successes": ok,
        "success_rate": ok / n,
        "success_ci95": [lo, hi],
        "falls": sum(e["fell"] for e in episodes),
        "drops": sum(e["dropped"] for e in episodes),
        "unstable": sum(e["unstable"] for e in episodes),
        "expert_failed": sum(e["expert_failed"] for e in episodes),
        "truncations": sum(e["truncated"] for e in episodes),
        "mean_return": float(np.mean([e["return"] for e in episodes])),
        "mean_episode_length": float(np.mean([e["length"] for e in episodes])),
        "qp_failures": sum(e["qp_failures"] for e in episodes),
        "qp_fallbacks": {level: sum(e["qp_fallbacks"][level] for e in episodes) for level in FALLBACKS},
        # falls of episodes in which the balance-only QP had to answer (it did not keep the robot up)
        "falls_after_balance_only": sum(e["fell"] and e["qp_fallbacks"]["balance_only"] > 0 for e in episodes),
        "per_episode": episodes,
    }
    if spec.kind == "model":
        block.update(model_path=spec.path, algo=spec.algo, vecnormalize=spec.vecnormalize, stochastic=spec.stochastic)
    return block


def format_table(blocks: list[dict[str, Any]]) -> str:
    """The comparison table of :func:`summarize` blocks, one line per policy."""
    width = max(len("policy"), *(len(b["policy"]) for b in blocks))
    header = (f"{'policy':<{width}}  {'success [95% CI]':<24} {'vs expert (p)':<18} {'falls':>5} {'drops':>5} "
              f"{'return':>9} {'length':>7} {'QP fail':>7}")
    lines = [header, "-" * len(header)]
    for b in blocks:
        lo, hi = b["success_ci95"]
        success = f"{b['successes']}/{b['episodes']} {100 * b['success_rate']:5.1f}% [{100 * lo:.0f}-{100 * hi:.0f}%]"
        vs = b.get("vs_reference")
        versus = "" if vs is None else f"{100 * vs['difference']:+.1f} pts ({vs['p_value']:.2g})"
        lines.append(f"{b['policy']:<{width}}  {success:<24} {versus:<18} {b['falls']:>5} {b['drops']:>5} "
                     f"{b['mean_return']:>9.2f} {b['mean_episode_length']:>7.1f} {b['qp_failures']:>7}")
    return "\n".join(lines)


def compare(block: dict[str, Any], reference: dict[str, Any]) -> dict[str, Any]:
    """``block``'s success against ``reference``'s (two :func:`summarize` blocks on the same scenes): the
    difference of the rates, the two-proportion z-test (z, two-sided p) and whether the 95% intervals overlap; with
    the per-episode records of the same seeds also the paired comparison: ``rescued`` (scenes only ``block`` won),
    ``lost`` (only the reference) and McNemar's exact ``mcnemar_p``."""
    z, p = two_proportion_test(block["successes"], block["episodes"], reference["successes"], reference["episodes"])
    (lo, hi), (ref_lo, ref_hi) = block["success_ci95"], reference["success_ci95"]
    out = {"reference": reference["policy"], "difference": block["success_rate"] - reference["success_rate"],
           "z": z, "p_value": p, "intervals_overlap": not (lo > ref_hi or ref_lo > hi)}
    mine = {e["seed"]: bool(e["success"]) for e in block.get("per_episode", [])}
    theirs = {e["seed"]: bool(e["success"]) for e in reference.get("per_episode", [])}
    if mine and mine.keys() == theirs.keys():  # the same scenes: the paired test too
        wins = sum(mine[s] and not theirs[s] for s in mine)
        losses = sum(theirs[s] and not mine[s] for s in mine)
        out.update(rescued=wins, lost=losses, mcnemar_p=mcnemar_exact(wins, losses))
    return out


def add_comparisons(blocks: list[dict[str, Any]], reference: str = REFERENCE_POLICY) -> None:
    """Each block other than ``reference``'s gets ``vs_reference`` (:func:`compare`); nothing without it."""
    ref = next((b for b in blocks if b["policy"] == reference), None)
    for b in blocks:
        if ref is not None and b is not ref:
            b["vs_reference"] = compare(b, ref)


#: what makes two evaluation JSONs runs of the same episodes: every policy met the same scenes in the same env
SAME_EPISODES_KEYS = ("env_id", "action_mode", "episodes", "seed", "seeds", "perturbation", "residual_scales", "layout",
                      "max_steps")


def merge_results(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Evaluation JSONs of the same episodes (equal :data:`SAME_EPISODES_KEYS`) joined into one each, in first-seen
    order: a policy evaluated on its own later (``evaluate.py --policy MODEL``) meets the expert of an earlier run
    on the same scenes (an episode is a function of the policy, the seed and the config). ``ValueError`` for a policy
    present twice in one group."""
    groups: dict[str, dict[str, Any]] = {}
    for r in results:
        key = json.dumps({k: r.get(k) for k in SAME_EPISODES_KEYS}, sort_keys=True)
        if key not in groups:
            groups[key] = {**r, "policies": dict(r["policies"])}
            continue
        merged = groups[key]
        for name, block in r["policies"].items():
            if name in merged["policies"]:
                raise ValueError(f"policy {name!r} is in two evaluations of the same episodes "
                                 f"({r.get('env_id')}, {r.get('episodes')} scenes from seed {r.get('seed')})")
            merged["policies"][name] = block
        merged["wall_time_s"] = merged.get("wall_time_s", 0.0) + r.get("wall_time_s", 0.0)
    _share_the_reference(list(groups.values()))
    for merged in groups.values():  # the reference first, as evaluate.py puts it
        blocks = merged["policies"]
        merged["policies"] = {k: blocks[k] for k in sorted(blocks, key=lambda k: k != REFERENCE_POLICY)}
    return list(groups.values())


def _share_the_reference(groups: list[dict[str, Any]]) -> None:
    """A residual-mode group without the expert takes the expert of a group of the same episodes but for the
    residual scales: the expert's residual is zero, and zero at any scale is the same episode (a policy evaluated
    with some of its channels scaled down, ``--residual-walk-mps 0``, meets the expert of the default run)."""
    def scale_free(r: dict[str, Any]) -> str:
        return json.dumps({k: r.get(k) for k in SAME_EPISODES_KEYS if k != "residual_scales"}, sort_keys=True)

    for g in groups:
        if REFERENCE_POLICY in g["policies"] or g.get("action_mode") != "residual":
            continue
        donor = next((h for h in groups if REFERENCE_POLICY in h["policies"] and scale_free(h) == scale_free(g)),
                     None)
        if donor is not None:
            g["policies"] = {REFERENCE_POLICY: donor["policies"][REFERENCE_POLICY], **g["policies"]}


def scales_note(r: dict[str, Any]) -> str:
    """The residual scales of an evaluation where they are not the defaults, e.g. ``" (walk_mps 0, turn_rps 0)"``
    (empty otherwise): what tells two runs of one policy apart in a table."""
    scales = r.get("residual_scales")
    if r.get("action_mode") != "residual" or not scales:
        return ""
    default = asdict(ResidualScales())
    changed = [f"{k} {v:g}" for k, v in scales.items() if default.get(k) != v]
    return f" ({', '.join(changed)})" if changed else ""


def _policy_name(label: str) -> str:
    path = Path(label)
    return f"{path.parent.name}/{path.name}" if len(path.parts) > 1 else label


def markdown_table(results: list[dict[str, Any]]) -> str:
    """One markdown table of evaluation results (the JSONs ``scripts/evaluate.py --json`` writes, one per task
    or run): a row per policy with its success and 95% Wilson interval, the difference to the expert of the same
    run and the two-proportion test's p-value, falls, drops, QP failures, and the paired comparison on the same
    scenes (won / lost against the expert, McNemar's exact p)."""
    lines = ["| task | mode | scenes (seeds) | policy | success | 95% CI | vs expert | p | falls | drops "
             "| QP failures | scenes won/lost (McNemar p) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        blocks = list(r["policies"].values())
        seeds = f"{r['episodes']} ({r['seed']}-{r['seed'] + r['episodes'] - 1})"
        for b in blocks:
            lo, hi = b["success_ci95"]
            vs = b.get("vs_reference")
            diff = "—" if vs is None else f"{100 * vs['difference']:+.1f} pts"
            pval = "—" if vs is None else f"{vs['p_value']:.3g}"
            paired = "—" if vs is None or "mcnemar_p" not in vs else (
                f"{vs['rescued']}/{vs['lost']} ({vs['mcnemar_p']:.3g})")
            lines.append(f"| {r.get('env_id', NOMINAL_TASK)} | {r['action_mode']} | {seeds} "
                         f"| {_policy_name(b['policy'])}{'' if b['policy'] == REFERENCE_POLICY else scales_note(r)} "
                         f"| {b['successes']}/{b['episodes']} = {100 * b['success_rate']:.1f}% "
                         f"| {100 * lo:.0f}-{100 * hi:.0f}% | {diff} | {pval} | {b['falls']} | {b['drops']} "
                         f"| {b['qp_failures']} | {paired} |")
    return "\n".join(lines) + "\n"


def format_episode(label: str, e: dict[str, Any], done: int, total: int) -> str:
    """The progress line of a finished episode record."""
    status = next((name for key, name in (("success", "ok  "), ("fell", "fell"), ("dropped", "drop"),
                                          ("expert_failed", "FSM "), ("truncated", "cut ")) if e[key]), "----")
    return (f"[{done:3d}/{total}] {label} seed {e['seed']:4d} {status} return {e['return']:8.2f} "
            f"steps {e['length']:4d} phase {e['final_phase']} QP failures {e['qp_failures']} "
            f"({e['wall_time_s']:.1f} s)")


def plot_success(blocks: list[dict[str, Any]], path: Path, title: str) -> None:
    """Success rate per policy with its 95% interval, as a bar chart (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = [100 * b["success_rate"] for b in blocks]
    lo = [r - 100 * b["success_ci95"][0] for r, b in zip(rates, blocks, strict=True)]
    hi = [100 * b["success_ci95"][1] - r for r, b in zip(rates, blocks, strict=True)]
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(blocks), 3.6))
    ax.bar(range(len(blocks)), rates, yerr=[lo, hi], capsize=6, color="tab:blue", alpha=0.8)
    names = [Path(b["model_path"]).parent.name + (" (stochastic)" if b.get("stochastic") else "")
             if b["kind"] == "model" else b["policy"] for b in blocks]
    ax.set_xticks(range(len(blocks)), names)
    for i, b in enumerate(blocks):
        ax.text(i, 2, f"{b['successes']}/{b['episodes']}", ha="center", color="white")
    ax.set_ylim(0, 100)
    ax.set_ylabel("success rate, % (95% Wilson interval)")
    ax.set_title(textwrap.fill(title, 48), fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_title(episodes: int, seed: int, config: EvalConfig) -> str:
    """The success plot's title: the episodes, the mode and what the perturbation changes."""
    title = f"{episodes} episodes from seed {seed}, {config.action_mode} mode"
    if config.perturbation.active:
        default = perturbation_dict(Perturbation())
        title += ", " + ", ".join(f"{k}={v}" for k, v in perturbation_dict(config.perturbation).items()
                                  if v is not None and v != default[k])
    return title

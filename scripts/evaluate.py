"""Evaluate policies on G1LocoManip-v0 over randomised scenes: success rate (95% Wilson interval), falls, drops,
return, episode length, QP failures; one comparison table, one JSON block per policy.

    python scripts/evaluate.py --policy expert zero random out/residual_ppo/model.zip --episodes 20 --seed 100 \\
        --workers 2 --json out/eval.json

Policies: ``expert`` (the scripted expert, ``ScriptedExpert``; in residual mode the zero residual), ``zero`` (the
zero action), ``random`` (uniform actions in [-1, 1], seeded by the episode's seed) or the path of a
stable-baselines3 model saved by ``scripts/train_residual.py`` (``model.zip``, a checkpoint ``*_N_steps.zip``, or
the run directory holding ``model.zip``; PPO or SAC, read from the zip unless ``--algo`` says; deterministic
actions). A model's observation normalisation is the ``VecNormalize`` statistics saved next to it
(``vecnormalize.pkl``, or ``<prefix>_vecnormalize_N_steps.pkl`` for a checkpoint), applied as in training.

Episode i of every policy uses reset seed S + i with scene randomisation (seed 0 is the nominal scene; training
draws its scenes from seeds >= 1e6), so all policies meet the same scenes. Episodes end as the env ends them
(success, a fall, a drop, in residual mode the expert's state machine giving up) or at the 3000-step time limit
(60 s); ``--max-steps N`` truncates them after N steps instead (for quick checks: a truncated episode is not a
success). Episodes run in parallel worker processes, one core each;
results depend only on the arguments.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy / torch: one core per process

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import textwrap  # noqa: E402
import time  # noqa: E402
import zipfile  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402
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

BUILTIN_POLICIES = ("expert", "zero", "random")
ACTION_MODES = ("residual", "task", "torque")
ALGOS = ("ppo", "sac")


# ---------------------------------------------------------------------------------------------------- policies
def resolve_policy(text: str) -> str:
    """``expert`` / ``zero`` / ``random``, or the resolved path of a model zip (argparse type)."""
    if text in BUILTIN_POLICIES:
        return text
    path = Path(text)
    for candidate in (path, path.with_name(path.name + ".zip"), path / "model.zip"):
        if candidate.is_file() and candidate.suffix == ".zip":
            return str(candidate)
    raise argparse.ArgumentTypeError(
        f"{text!r} is neither one of {', '.join(BUILTIN_POLICIES)} nor a model zip (or a directory holding model.zip)"
    )


def vecnormalize_for(model_path: str | Path) -> Path | None:
    """The ``VecNormalize`` statistics saved next to a model: ``vecnormalize.pkl`` beside ``model.zip``, or
    ``<prefix>_vecnormalize_<N>_steps.pkl`` beside a ``CheckpointCallback`` checkpoint ``<prefix>_<N>_steps.zip``."""
    path = Path(model_path)
    stem = path.stem
    candidates = []
    if stem.endswith("_steps"):
        prefix, _, rest = stem[: -len("_steps")].rpartition("_")
        if prefix and rest.isdigit():
            candidates.append(path.with_name(f"{prefix}_vecnormalize_{rest}_steps.pkl"))
    candidates.append(path.with_name("vecnormalize.pkl"))
    return next((c for c in candidates if c.is_file()), None)


def detect_algo(model_path: str | Path) -> str:
    """``"ppo"`` or ``"sac"`` from a stable-baselines3 zip (its policy class and hyperparameters)."""
    try:
        with zipfile.ZipFile(model_path) as zf:
            data = json.loads(zf.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise ValueError(f"{model_path}: not a stable-baselines3 model zip ({exc})") from exc
    module = str(data.get("policy_class", {}).get("__module__", ""))
    if ".sac." in module or "ent_coef_optimizer" in data or "target_entropy" in data:
        return "sac"
    if ".ppo." in module or "n_steps" in data or "clip_range" in data:
        return "ppo"
    raise ValueError(f"{model_path}: cannot tell PPO from SAC (policy class {module!r}); pass --algo")


def load_model(model_path: str, algo: str):
    import torch
    from stable_baselines3 import PPO, SAC

    torch.set_num_threads(1)
    return {"ppo": PPO, "sac": SAC}[algo].load(model_path, device="cpu")


def load_vecnormalize(path: Path | None):
    """The saved ``VecNormalize`` (without its venv), frozen: only :meth:`normalize_obs` is used."""
    if path is None:
        return None
    import pickle

    with open(path, "rb") as f:
        vn = pickle.load(f)
    vn.training = False
    vn.norm_reward = False
    return vn


class _ModelPolicy:
    def __init__(self, model_path: str, algo: str, vecnormalize: str | None) -> None:
        self.model = load_model(model_path, algo)
        self.vn = load_vecnormalize(Path(vecnormalize) if vecnormalize else None)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.vn is not None:
            obs = self.vn.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)


# ---------------------------------------------------------------------------------------------------- workers
_WORKER: dict[Any, Any] = {}


def _init_worker() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _episode(spec: dict[str, Any], seed: int, config: dict[str, Any]) -> dict[str, Any]:
    """One episode of ``spec`` (``{"kind": builtin name or "model", ...}``) from reset seed ``seed``."""
    from g1_locomanip_env import Perturbation, ScriptedExpert
    from g1_locomanip_env.layers import ResidualScales

    env_key = ("env", config["action_mode"], repr(config["perturbation"]), config["max_steps"],
               repr(config["residual_scales"]))
    if env_key not in _WORKER:
        extra = {}
        if config["action_mode"] == "residual":
            extra["residual_scales"] = ResidualScales(**config["residual_scales"])
        factory = make_env(config["action_mode"], Perturbation(**config["perturbation"]), seeds="consecutive",
                           max_episode_steps=config["max_steps"], monitor=False, **extra)
        _WORKER[env_key] = factory()
    env = _WORKER[env_key]
    kind = spec["kind"]
    if kind == "model":
        key = ("model", spec["path"], spec["algo"], spec["vecnormalize"])
        if key not in _WORKER:
            _WORKER[key] = _ModelPolicy(spec["path"], spec["algo"], spec["vecnormalize"])
        policy = _WORKER[key]

    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    expert = ScriptedExpert(env) if kind == "expert" else None
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    ret, length, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        if kind == "expert":
            action = expert.act(obs, info)
        elif kind == "zero":
            action = np.zeros(shape, dtype=np.float32)
        elif kind == "random":
            action = rng.uniform(-1.0, 1.0, shape).astype(np.float32)
        else:
            action = policy.act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        ret += float(reward)
        length += 1
    return {
        "seed": seed,
        "success": bool(info["success"]),
        "return": ret,
        "length": length,
        "fell": bool(info["fallen"]),
        "dropped": bool(info["dropped"]),
        "qp_failures": int(info["qp_failures_total"]),
        "unstable": bool(info.get("unstable", False)),  # the simulation blew up (counted as a fall)
        "expert_failed": bool(info.get("expert_failed", False)),  # residual mode: the expert's FSM gave up
        "truncated": bool(truncated and not terminated),
        "final_phase": str(info["phase"]),
        "placement_error_m": float(info["placement_error_m"]),
        "sim_time_s": float(info["time_s"]),
        "wall_time_s": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------------------------------------- report
def summarize(label: str, spec: dict[str, Any], episodes: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(episodes)
    ok = sum(e["success"] for e in episodes)
    lo, hi = wilson_interval(ok, n)
    block = {
        "policy": label,
        "kind": spec["kind"],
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
        "per_episode": episodes,
    }
    if spec["kind"] == "model":
        block.update(model_path=spec["path"], algo=spec["algo"], vecnormalize=spec["vecnormalize"])
    return block


def plot_success(blocks: list[dict[str, Any]], path: Path, title: str) -> None:
    """Success rate per policy with its 95% interval, as a bar chart."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = [100 * b["success_rate"] for b in blocks]
    lo = [r - 100 * b["success_ci95"][0] for r, b in zip(rates, blocks, strict=True)]
    hi = [100 * b["success_ci95"][1] - r for r, b in zip(rates, blocks, strict=True)]
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(blocks), 3.6))
    ax.bar(range(len(blocks)), rates, yerr=[lo, hi], capsize=6, color="tab:blue", alpha=0.8)
    ax.set_xticks(range(len(blocks)), [Path(b["policy"]).parent.name if b["kind"] == "model" else b["policy"]
                                       for b in blocks])
    for i, b in enumerate(blocks):
        ax.text(i, 2, f"{b['successes']}/{b['episodes']}", ha="center", color="white")
    ax.set_ylim(0, 100)
    ax.set_ylabel("success rate, % (95% Wilson interval)")
    ax.set_title(textwrap.fill(title, 48), fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_table(blocks: list[dict[str, Any]]) -> str:
    width = max(len("policy"), *(len(b["policy"]) for b in blocks))
    header = (f"{'policy':<{width}}  {'success [95% CI]':<24} {'falls':>5} {'drops':>5} {'return':>9} {'length':>7} "
              f"{'QP fail':>7}")
    lines = [header, "-" * len(header)]
    for b in blocks:
        lo, hi = b["success_ci95"]
        success = f"{b['successes']}/{b['episodes']} {100 * b['success_rate']:5.1f}% [{100 * lo:.0f}-{100 * hi:.0f}%]"
        lines.append(f"{b['policy']:<{width}}  {success:<24} {b['falls']:>5} {b['drops']:>5} "
                     f"{b['mean_return']:>9.2f} {b['mean_episode_length']:>7.1f} {b['qp_failures']:>7}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", nargs="+", type=resolve_policy, required=True, metavar="POLICY",
                        help="one or more of expert, zero, random, or a model zip / run directory")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per policy (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="episode i uses reset seed SEED + i (default 0)")
    parser.add_argument("--action-mode", choices=ACTION_MODES, default="residual", help="default residual")
    parser.add_argument("--algo", choices=("auto", *ALGOS), default="auto",
                        help="algorithm of model policies (default: read from the zip)")
    parser.add_argument("--max-steps", type=int, default=None, metavar="N",
                        help="truncate episodes after N steps (default: the env's 3000-step time limit)")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes, one core each (default 2)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--plot", type=Path, default=None, help="bar chart of the success rates (PNG)")
    add_perturbation_args(parser)
    add_residual_args(parser)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps must be >= 1, got {args.max_steps}")
    try:
        perturbation = perturbation_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    labels = list(dict.fromkeys(args.policy))  # a policy named twice is evaluated once

    specs: dict[str, dict[str, Any]] = {}
    for label in labels:
        if label in BUILTIN_POLICIES:
            specs[label] = {"kind": label}
            continue
        try:
            algo = detect_algo(label) if args.algo == "auto" else args.algo
            model = load_model(label, algo)
        except (ValueError, KeyError, RuntimeError, zipfile.BadZipFile) as exc:
            parser.error(f"--policy {label}: cannot load it ({exc})")
        vn = vecnormalize_for(label)
        expected = {"residual": 9, "task": 7, "torque": 24}[args.action_mode]
        if model.action_space.shape != (expected,) or model.observation_space.shape != (88,):
            parser.error(f"--policy {label}: the model acts in {model.action_space.shape} from "
                         f"{model.observation_space.shape}; the env in {args.action_mode!r} mode needs ({expected},) "
                         f"from (88,) (see --action-mode)")
        print(f"{label}: {algo.upper()}, observation normalisation {vn or 'none (no VecNormalize statistics found)'}")
        specs[label] = {"kind": "model", "path": label, "algo": algo, "vecnormalize": str(vn) if vn else None}
        del model

    config = {"action_mode": args.action_mode, "perturbation": perturbation_dict(perturbation),
              "residual_scales": dataclasses.asdict(residual_scales_from_args(args)),
              "max_steps": args.max_steps}
    seeds = [args.seed + i for i in range(args.episodes)]
    tasks = [(label, seed) for label in labels for seed in seeds]
    results: dict[str, dict[int, dict[str, Any]]] = {label: {} for label in labels}
    t0 = time.perf_counter()
    workers = min(args.workers, len(tasks))
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker) as pool:
        futures = {pool.submit(_episode, specs[label], seed, config): (label, seed) for label, seed in tasks}
        for i, fut in enumerate(as_completed(futures), 1):
            label, seed = futures[fut]
            e = fut.result()
            results[label][seed] = e
            status = next((name for key, name in (("success", "ok  "), ("fell", "fell"), ("dropped", "drop"),
                                                  ("expert_failed", "FSM "), ("truncated", "cut ")) if e[key]), "----")
            print(f"[{i:3d}/{len(tasks)}] {label} seed {seed:4d} {status} return {e['return']:8.2f} "
                  f"steps {e['length']:4d} phase {e['final_phase']} QP failures {e['qp_failures']} "
                  f"({e['wall_time_s']:.1f} s)", flush=True)
    wall = time.perf_counter() - t0

    blocks = [summarize(label, specs[label], [results[label][s] for s in seeds]) for label in labels]
    print()
    print(format_table(blocks))
    print(f"\n{args.episodes} episodes per policy from seed {args.seed}, {args.action_mode} mode"
          f"{', perturbed' if perturbation.active else ''}"
          f"{f', cut at {args.max_steps} steps' if args.max_steps else ''}; wall {wall:.1f} s on {workers} workers")
    if args.json is not None:
        out = {
            "episodes": args.episodes,
            "seed": args.seed,
            "seeds": seeds,
            "action_mode": args.action_mode,
            "perturbation": config["perturbation"],
            "residual_scales": config["residual_scales"],
            "max_steps": args.max_steps,
            "workers": workers,
            "wall_time_s": wall,
            "policies": {b["policy"]: b for b in blocks},
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))
    if args.plot is not None:
        title = f"{args.episodes} episodes from seed {args.seed}, {args.action_mode} mode"
        if perturbation.active:
            title += ", " + ", ".join(f"{k}={v}" for k, v in config["perturbation"].items()
                                      if v is not None and v != dataclasses.asdict(type(perturbation)())[k])
        plot_success(blocks, args.plot, title)
    return 0


if __name__ == "__main__":
    sys.exit(main())

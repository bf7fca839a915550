"""Throughput of ``G1LocoManip-v0``: policy steps per second on one core, in each action mode.

    python scripts/benchmark_env.py [--modes residual task torque] [--episodes 1] [--seed 0] [--json out.json]

Each mode runs the scripted expert (``ScriptedExpert``; residual: the zero action) for whole episodes from
``--seed`` (scene randomisation on) and times every ``env.step`` (the policy's own time is not counted: the
expert's action is computed outside the timed call, except in torque mode where the expert's QP is the action).
Reports steps per second over the episodes (total steps / total step time), the median step time, the
simulated-to-wall-clock ratio and the episode outcome. At the default 50 Hz, 100 steps/s is 2x real time.
Run it on a quiet machine, one process: it measures one core.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import g1_locomanip_env  # noqa: E402, F401
from g1_locomanip_env import ACTION_MODES, ENV_ID, ScriptedExpert  # noqa: E402


def run_mode(mode: str, episodes: int, seed: int, max_steps: int | None) -> dict:
    env = gym.make(ENV_ID, action_mode=mode, randomize_scene=True)
    step_s: list[float] = []
    outcomes = []
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        expert = ScriptedExpert(env)
        n = 0
        while True:
            action = expert.act(obs, info)
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            step_s.append(time.perf_counter() - t0)
            n += 1
            if terminated or truncated or (max_steps is not None and n >= max_steps):
                break
        outcomes.append({"seed": seed + i, "steps": n, "success": bool(info["success"]),
                         "fallen": bool(info["fallen"]), "phase": info["phase"]})
    env.close()
    dt = env.unwrapped.control_dt
    total = float(np.sum(step_s))
    return {
        "steps": len(step_s),
        "steps_per_s": len(step_s) / total,
        "step_ms_median": float(np.median(step_s) * 1e3),
        "step_ms_p99": float(np.percentile(step_s, 99) * 1e3),
        "real_time_factor": len(step_s) * dt / total,
        "control_dt_s": dt,
        "episodes": outcomes,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modes", nargs="+", choices=ACTION_MODES, default=list(ACTION_MODES))
    parser.add_argument("--episodes", type=int, default=1, help="whole episodes per mode (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="first reset seed (default 0: the nominal scene)")
    parser.add_argument("--max-steps", type=int, default=None, help="cut each episode at this many steps")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps must be >= 1, got {args.max_steps}")

    results = {}
    print(f"{'mode':<10}{'steps':>7}{'steps/s':>10}{'median ms':>11}{'p99 ms':>9}{'x real':>8}  outcome")
    for mode in args.modes:
        r = run_mode(mode, args.episodes, args.seed, args.max_steps)
        results[mode] = r
        outcome = ", ".join("success" if e["success"] else ("fell" if e["fallen"] else e["phase"])
                            for e in r["episodes"])
        print(f"{mode:<10}{r['steps']:>7}{r['steps_per_s']:>10.1f}{r['step_ms_median']:>11.2f}"
              f"{r['step_ms_p99']:>9.2f}{r['real_time_factor']:>8.2f}  {outcome}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"env_id": ENV_ID, "modes": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

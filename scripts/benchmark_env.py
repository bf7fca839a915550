"""Throughput of ``G1LocoManip-v0``: policy steps per second on one core, in each action mode.

    python scripts/benchmark_env.py [--modes residual task torque] [--episodes 1] [--seed 0] [--json out.json]

Each mode runs the scripted expert (``ScriptedExpert``; residual: the zero action) for whole episodes from
``--seed`` (scene randomisation on; episode i is ``reset(seed=SEED + i)``, run by
``g1_locomanip_env.rollout.rollout``) and times every ``env.step`` (the policy's own time is not counted: the
expert's action is computed outside the timed call, except in torque mode where the expert's QP is the action).
Reports steps per second over the episodes (total steps / total step time), the median step time, the
simulated-to-wall-clock ratio, the Pinocchio passes per physics step (robot model updates by anyone), the
episode outcome, and the time of each stage of a physics step (``stages``, medians / p99 / means over the
episodes' physics steps; ``env``: the env's own work per step) with the all-in time per physics step in bare
``mj_step`` s of the scene. At the default 50 Hz, 100 steps/s is 2x real time.
Run it on a quiet machine, one process: it measures one core.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from controllers.timing import format_stage_table, summarize_stage_times  # noqa: E402
from g1_locomanip_env import ACTION_MODES, ENV_ID  # noqa: E402
from g1_locomanip_env.cli import non_negative_int, positive_int, write_json  # noqa: E402
from g1_locomanip_env.policies import PolicySpec, make_policy  # noqa: E402
from g1_locomanip_env.rollout import rollout  # noqa: E402


def run_mode(mode: str, episodes: int, seed: int, max_steps: int | None) -> dict:
    """Steps per second of the scripted expert's episodes in ``mode`` (only ``env.step`` is timed)."""
    limit = gym.spec(ENV_ID).max_episode_steps
    env = gym.make(ENV_ID, action_mode=mode, randomize_scene=True,
                   max_episode_steps=limit if max_steps is None else min(max_steps, limit))
    expert = make_policy(PolicySpec(kind="expert"))
    robot = env.unwrapped.robot
    passes0 = robot.update_count
    sim = env.unwrapped.sim
    sim.yardstick_every = 500  # bare mj_step samples across each episode
    runs, stage_ms, bare = [], [], []
    for i in range(episodes):
        runs.append(rollout(env, expert, seed + i, time_steps=True))
        stage_ms.append(sim.timer.times_ms())  # (the timer and the samples restart at each reset)
        bare.append(sim.bare_step_ms())
    passes = robot.update_count - passes0
    bare_ms = float(np.median(bare))
    env.close()
    step_s = np.concatenate([r.step_times_s for r in runs])
    dt = env.unwrapped.control_dt
    total = float(np.sum(step_s))
    return {
        "steps": len(step_s),
        "steps_per_s": len(step_s) / total,
        # robot model updates (resets and the expert's own included) per 2 ms physics step
        "pinocchio_passes_per_physics_step": passes / (len(step_s) * env.unwrapped.n_substeps),
        "step_ms_median": float(np.median(step_s) * 1e3),
        "step_ms_p99": float(np.percentile(step_s, 99) * 1e3),
        "real_time_factor": len(step_s) * dt / total,
        "control_dt_s": dt,
        "ms_per_physics_step": total / (len(step_s) * env.unwrapped.n_substeps) * 1e3,
        "bare_mj_step_ms": bare_ms,
        "bare_mj_steps_per_physics_step": total / (len(step_s) * env.unwrapped.n_substeps) * 1e3 / bare_ms,
        "stages": summarize_stage_times(np.concatenate(stage_ms)),
        "episodes": [{"seed": r.summary.seed, "steps": r.summary.steps, "success": r.summary.success,
                      "fallen": r.summary.fell, "phase": r.summary.final_phase} for r in runs],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modes", nargs="+", choices=ACTION_MODES, default=list(ACTION_MODES))
    parser.add_argument("--episodes", type=positive_int("--episodes"), default=1,
                        help="whole episodes per mode (default 1)")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=0,
                        help="first reset seed (default 0: the nominal scene)")
    parser.add_argument("--max-steps", type=positive_int("--max-steps"), default=None,
                        help="cut each episode at this many steps")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    results = {}
    print(f"{'mode':<10}{'steps':>7}{'steps/s':>10}{'median ms':>11}{'p99 ms':>9}{'x real':>8}{'passes':>8}  outcome")
    for mode in args.modes:
        r = run_mode(mode, args.episodes, args.seed, args.max_steps)
        results[mode] = r
        outcome = ", ".join("success" if e["success"] else ("fell" if e["fallen"] else e["phase"])
                            for e in r["episodes"])
        print(f"{mode:<10}{r['steps']:>7}{r['steps_per_s']:>10.1f}{r['step_ms_median']:>11.2f}"
              f"{r['step_ms_p99']:>9.2f}{r['real_time_factor']:>8.2f}"
              f"{r['pinocchio_passes_per_physics_step']:>8.3f}  {outcome}")
    for mode, r in results.items():
        print(f"\n{mode}: {r['ms_per_physics_step']:.3f} ms per physics step all in = "
              f"{r['bare_mj_steps_per_physics_step']:.1f} bare mj_steps ({r['bare_mj_step_ms']:.4f} ms)")
        print(format_stage_table(r["stages"]))
    if args.json:
        write_json(args.json, {"env_id": ENV_ID, "modes": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())

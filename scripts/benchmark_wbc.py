"""Benchmark the whole-body QP backends on the same closed-loop stand-and-reach episode, in one run.

    python scripts/benchmark_wbc.py [--json out.json] [--seconds 4.0] [--solvers proxsuite proxsuite-python osqp]

The backends: ``proxsuite`` (the default: the compiled core, controllers/_core/wbc_qp.cpp), ``proxsuite-python``
(the same QP built, solved and checked through numpy and proxsuite's Python bindings: the reference
implementation) and ``osqp`` (Python).

The episode: stand 1 s, then reach with the left hand 10 cm forward, 5 cm out, 10 cm up (pelvis frame) in 1.5 s
and hold. Prints solve and tick times (median / p99 / max), iterations, failures and constraint violations per
solver, the ratios of each solver's times to proxsuite's, and per solver the time of each stage of a physics
step (``stages``: state read, model update, tasks, QP build, solve, check, torque write, mj_step; medians,
p99) with the all-in time per physics step in bare ``mj_step`` s of the scene
(``bare_mj_steps_per_physics_step``). Times from one run on a shared machine: compare
ratios, not absolute numbers across runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from controllers.timing import format_stage_table
from g1_locomanip_env.scenarios import run_reach

#: Backend name -> (QPConfig.solver, QPConfig.core).
BACKENDS = {"proxsuite": ("proxsuite", "compiled"), "proxsuite-python": ("proxsuite", "python"),
            "osqp": ("osqp", "python")}
EPISODE = {"hand": "left", "target_offset": (0.10, 0.05, 0.10), "start_s": 1.0, "reach_seconds": 1.5}
COLUMNS = ("solve_ms_median", "solve_ms_p99", "solve_ms_max", "tick_ms_median", "tick_ms_p99", "iterations_max",
           "failures")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--solvers", nargs="+", choices=list(BACKENDS), default=list(BACKENDS))
    args = parser.parse_args()

    results = {}
    for solver in args.solvers:
        backend, core = BACKENDS[solver]
        r = run_reach(solver=backend, core=core, seconds=args.seconds, **EPISODE)
        results[solver] = {**r["qp"], "eom_residual_max": r["eom_residual_max"],
                           "friction_violation_max_n": r["friction_violation_max_n"],
                           "torque_limit_violation_max_nm": r["torque_limit_violation_max_nm"],
                           "hand_error_m": r["metrics"]["hand_error_m"], "success": r["success"], "fell": r["fell"],
                           "sim_time_s": r["sim_time_s"], "wall_time_s": r["wall_time_s"],
                           "ms_per_physics_step": r["ms_per_physics_step"], "bare_mj_step_ms": r["bare_mj_step_ms"],
                           "bare_mj_steps_per_physics_step": r["bare_mj_steps_per_physics_step"],
                           "stages": r["stages"]}
    base = results.get("proxsuite") or next(iter(results.values()))
    ratios = {s: {k: v[k] / base[k] for k in ("solve_ms_median", "solve_ms_p99", "tick_ms_median") if base[k] > 0}
              for s, v in results.items()}

    header = f"{'solver':16s} " + " ".join(f"{c:>16s}" for c in COLUMNS) + f" {'eom_res_max':>12s} {'fric_viol_N':>12s}"
    print(header)
    for solver, r in results.items():
        print(f"{solver:16s} " + " ".join(f"{r[c]:16.4g}" for c in COLUMNS)
              + f" {r['eom_residual_max']:12.2e} {r['friction_violation_max_n']:12.2e}")
    for solver, ratio in ratios.items():
        print(f"{solver} / proxsuite: " + ", ".join(f"{k} x{v:.2f}" for k, v in ratio.items()))
    for solver, r in results.items():
        print(f"\n{solver}: {r['ms_per_physics_step']:.3f} ms per physics step all in = "
              f"{r['bare_mj_steps_per_physics_step']:.1f} bare mj_steps ({r['bare_mj_step_ms']:.4f} ms)")
        print(format_stage_table(r["stages"]))
    out = {"episode": {**EPISODE, "seconds": args.seconds}, "solvers": results, "ratios_to_proxsuite": ratios}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()

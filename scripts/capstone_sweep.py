"""Run the capstone on many randomised seeds (in parallel processes) and report the success rate and failures.

    python scripts/capstone_sweep.py --seeds 1-40 --workers 2 --json out/capstone_sweep.json

Seed 0 is the nominal scene; other seeds randomise the object position, table heights, object mass, target
and friction (``g1_locomanip_env.config.SceneRandomization``). Each seed's full result is in the JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from g1_locomanip_env.stats import wilson_interval


def parse_seeds(text: str) -> list[int]:
    """``"1-40"``, ``"0,3,7"`` or a mix (``"0,10-12"``)."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            lo, hi = (int(v) for v in part.split("-", 1))
            if hi < lo:
                raise argparse.ArgumentTypeError(f"empty seed range {part!r}")
            seeds.extend(range(lo, hi + 1))
        elif part:
            seeds.append(int(part))
    if not seeds or any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"seeds must be non-negative integers, got {text!r}")
    return seeds


def _run(seed: int, solver: str) -> dict:
    from g1_locomanip_env.scenarios import run_capstone

    return run_capstone(seed=seed, solver=solver)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("1-40"), help="e.g. 1-40 or 0,5,9")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    parser.add_argument("--solver", choices=["proxsuite", "osqp"], default="proxsuite")
    parser.add_argument("--json", type=Path, default=None, help="write all results here")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("--workers must be >= 1")

    results: dict[int, dict] = {}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = {pool.submit(_run, s, args.solver): s for s in args.seeds}
        for i, fut in enumerate(as_completed(futures), 1):
            seed = futures[fut]
            r = fut.result()
            results[seed] = r
            m = r["metrics"]
            status = "ok  " if r["success"] else "FAIL"
            print(
                f"[{i:3d}/{len(args.seeds)}] seed {seed:3d} {status} place {m['placement_error_m'] * 100:5.1f} cm "
                f"reach {(m['hand_reach_error_m'] or math.nan) * 1000:4.1f} mm mass {m['object_mass_kg']:.2f} kg "
                f"QP failures {r['qp']['failures']} {m['failure_reason'] or ''}",
                flush=True,
            )
    wall = time.perf_counter() - t0
    seeds = sorted(results)
    ok = sum(results[s]["success"] for s in seeds)
    lo, hi = wilson_interval(ok, len(seeds))
    reasons = Counter(results[s]["metrics"]["failure_reason"] for s in seeds if not results[s]["success"])
    summary = {
        "seeds": seeds,
        "n": len(seeds),
        "successes": ok,
        "success_rate": ok / len(seeds),
        "success_rate_ci95": [lo, hi],
        "failures_by_reason": dict(reasons),
        "failed_seeds": [s for s in seeds if not results[s]["success"]],
        "qp_failures_total": sum(results[s]["qp"]["failures"] for s in seeds),
        "solve_ms_median_max": max(results[s]["qp"]["solve_ms_median"] for s in seeds),
        "solve_ms_p99_max": max(results[s]["qp"]["solve_ms_p99"] for s in seeds),
        "tick_ms_median_max": max(results[s]["qp"]["tick_ms_median"] for s in seeds),
        "hand_reach_error_max_m": max((results[s]["metrics"]["hand_reach_error_m"] or math.nan) for s in seeds),
        "placement_error_max_m": max(results[s]["metrics"]["placement_error_m"] for s in seeds),
        "real_time_factor_min": min(results[s]["metrics"]["real_time_factor"] for s in seeds),
        "wall_time_s": wall,
        "workers": args.workers,
    }
    print(
        f"\nsuccess {ok}/{len(seeds)} = {100 * ok / len(seeds):.1f}% (95% CI {100 * lo:.1f}-{100 * hi:.1f}%), "
        f"QP failures {summary['qp_failures_total']}, wall {wall:.0f} s"
    )
    for reason, count in reasons.most_common():
        print(f"  {count:3d} x {reason}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": summary, "runs": [results[s] for s in seeds]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

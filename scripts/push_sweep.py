"""Find the largest pelvis push the standing controller recovers from, per direction, by bisection.

    python scripts/push_sweep.py [--directions 0 45 ... 315 | lateral sagittal DEG ...] [--push-seconds 0.1]
        [--max-newtons 400] [--tolerance 5] [--json out.json]
    python scripts/push_sweep.py --step-recovery --forces 100 160 200 [--directions ...] [--workers 2] --json out.json

With ``--step-recovery`` the robot may step (:class:`controllers.recovery.StepRecovery`), and a trial counts as
recovered when it does not fall and stands again within 3 s of the push onset (or recovers without a step).
``--forces`` tries these forces from every direction (a grid, on ``--workers`` processes) instead of bisecting:
stepping recovery is not monotonic in the force.

Directions: names (``lateral`` = 90, ``sagittal`` = 0) or degrees from the robot's forward axis towards its left,
in its start frame; by default every 45 degrees.

Each trial is ``run_scenario.py stand`` with the push at t = 1 s and 3 s of settling; "recovered" as there (CoM
back within 1 cm within 2 s of the push onset, no step, no fall). Bisection assumes that a robot which recovers
from a push also recovers from any smaller one in the same direction.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy: one core per worker

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
from pathlib import Path  # noqa: E402

from g1_locomanip_env.cli import push_direction  # noqa: E402
from g1_locomanip_env.parallel import run_parallel  # noqa: E402
from g1_locomanip_env.scenarios import EIGHT_DIRECTIONS, run_stand  # noqa: E402


def _trial(force: float, direction: str, push_seconds: float, step_recovery: bool = False) -> dict:
    r = run_stand(seconds=5.0 if step_recovery else 4.0, push_newtons=force, push_seconds=push_seconds, push_at=1.0,
                  push_direction=direction, step_recovery=step_recovery)
    m = r["metrics"]
    out = {"push_newtons": force, "recovered": m["recovered"], "fell": r["fell"], "stepped": m["stepped"],
           "com_error_max_m": m["com_error_max_m"], "recovery_time_s": m["recovery_time_s"],
           "qp_failures": r["qp"]["failures"]}
    if step_recovery:
        out.update({k: m[k] for k in ("recovered_with_steps", "recovery_steps", "back_to_standing_s", "footsteps")})
        out["recovered"] = m["recovered_with_steps"]
    return out


def _grid_job(job, report) -> dict:
    force, direction, push_seconds = job
    return _trial(force, direction, push_seconds, step_recovery=True)


def _grid(args) -> dict:
    jobs = [(f, d, args.push_seconds) for d in args.directions for f in args.forces]
    results = run_parallel(_grid_job, jobs, workers=args.workers, desc="pushes", unit="push")
    out = {"push_seconds": args.push_seconds, "step_recovery": True, "forces": list(args.forces), "directions": {}}
    for (_, direction, _), r in zip(jobs, results, strict=True):
        out["directions"].setdefault(direction, {"trials": []})["trials"].append(r)
    print(f"{'direction':>9s} " + " ".join(f"{f:>16.0f}N" for f in args.forces))
    for direction, d in out["directions"].items():
        cells = []
        for r in d["trials"]:
            what = "fell" if r["fell"] else (f"{r['recovery_steps']} step(s) {r['back_to_standing_s']:.2f}s"
                                             if r["recovery_steps"] else "no step")
            cells.append(f"{('ok ' if r['recovered'] else 'NO ') + what:>17s}")
        print(f"{direction:>9s} " + " ".join(cells))
    for f in args.forces:
        n = sum(r["recovered"] for d in out["directions"].values() for r in d["trials"] if r["push_newtons"] == f)
        out.setdefault("recovered_per_force", {})[str(f)] = n
        print(f"{f:.0f} N: recovered from {n}/{len(out['directions'])} directions")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--directions", nargs="+", type=push_direction, default=list(EIGHT_DIRECTIONS),
                        metavar="lateral|sagittal|DEG")
    parser.add_argument("--push-seconds", type=float, default=0.1)
    parser.add_argument("--max-newtons", type=float, default=400.0)
    parser.add_argument("--tolerance", type=float, default=5.0, help="bisection stops at this bracket width (N)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--step-recovery", action="store_true", help="let the robot step (see above)")
    parser.add_argument("--forces", nargs="+", type=float, metavar="N",
                        help="with --step-recovery: try these forces from every direction instead of bisecting")
    parser.add_argument("--workers", type=int, default=1, help="processes for --forces")
    args = parser.parse_args()
    if args.forces is not None:
        if not args.step_recovery:
            parser.error("--forces goes with --step-recovery (without it, bisection finds the largest push)")
        if any(not (math.isfinite(f) and f > 0) for f in args.forces):
            parser.error(f"--forces must be finite and > 0 N, got {args.forces}")
        if args.workers < 1:
            parser.error(f"--workers must be >= 1, got {args.workers}")
        out = _grid(args)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=2) + "\n")
        return

    out = {"push_seconds": args.push_seconds, "step_recovery": args.step_recovery, "directions": {}}
    for direction in args.directions:
        lo, hi, trials = 0.0, args.max_newtons, []
        top = _trial(hi, direction, args.push_seconds, args.step_recovery)
        trials.append(top)
        if top["recovered"]:
            lo = hi
        while hi - lo > args.tolerance and not top["recovered"]:
            mid = 0.5 * (lo + hi)
            trial = _trial(mid, direction, args.push_seconds, args.step_recovery)
            trials.append(trial)
            print(f"{direction:9s} {mid:7.1f} N: {'recovered' if trial['recovered'] else 'not recovered'}", flush=True)
            lo, hi = (mid, hi) if trial["recovered"] else (lo, mid)
        out["directions"][direction] = {"max_recovered_newtons": lo, "first_failure_newtons": None if lo == hi else hi,
                                        "impulse_ns": lo * args.push_seconds, "trials": trials}
        print(f"{direction}: largest push recovered {lo:.1f} N for {args.push_seconds} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()

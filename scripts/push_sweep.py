"""Find the largest pelvis push the standing controller recovers from, per direction, by bisection.

    python scripts/push_sweep.py [--directions 0 45 ... 315 | lateral sagittal DEG ...] [--push-seconds 0.1]
        [--max-newtons 400] [--tolerance 5] [--json out.json]

Directions: names (``lateral`` = 90, ``sagittal`` = 0) or degrees from the robot's forward axis towards its left,
in its start frame; by default every 45 degrees.

Each trial is ``run_scenario.py stand`` with the push at t = 1 s and 3 s of settling; "recovered" as there (CoM
back within 1 cm within 2 s of the push onset, no step, no fall). Bisection assumes that a robot which recovers
from a push also recovers from any smaller one in the same direction.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from g1_locomanip_env.cli import push_direction
from g1_locomanip_env.scenarios import EIGHT_DIRECTIONS, run_stand


def _trial(force: float, direction: str, push_seconds: float) -> dict:
    r = run_stand(seconds=4.0, push_newtons=force, push_seconds=push_seconds, push_at=1.0, push_direction=direction)
    m = r["metrics"]
    return {"push_newtons": force, "recovered": m["recovered"], "fell": r["fell"], "stepped": m["stepped"],
            "com_error_max_m": m["com_error_max_m"], "recovery_time_s": m["recovery_time_s"],
            "qp_failures": r["qp"]["failures"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--directions", nargs="+", type=push_direction, default=list(EIGHT_DIRECTIONS),
                        metavar="lateral|sagittal|DEG")
    parser.add_argument("--push-seconds", type=float, default=0.1)
    parser.add_argument("--max-newtons", type=float, default=400.0)
    parser.add_argument("--tolerance", type=float, default=5.0, help="bisection stops at this bracket width (N)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    out = {"push_seconds": args.push_seconds, "directions": {}}
    for direction in args.directions:
        lo, hi, trials = 0.0, args.max_newtons, []
        top = _trial(hi, direction, args.push_seconds)
        trials.append(top)
        if top["recovered"]:
            lo = hi
        while hi - lo > args.tolerance and not top["recovered"]:
            mid = 0.5 * (lo + hi)
            trial = _trial(mid, direction, args.push_seconds)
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

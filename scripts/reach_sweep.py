"""Reach, in double support, to every point of a grid around the nominal hand position and report the errors.

    python scripts/reach_sweep.py [--hands left right] [--half-width 0.15] [--points 3] [--json out.json]

The grid has ``points`` values per axis in [-half_width, +half_width] (pelvis frame, m), 27 targets per hand by
default: the corners, edge midpoints, face centres and centre of the +-15 cm box. Each target is one
``run_scenario.py reach`` episode (4 s).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from g1_locomanip_env.scenarios import run_reach


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hands", nargs="+", choices=["left", "right"], default=["left", "right"])
    parser.add_argument("--half-width", type=float, default=0.15)
    parser.add_argument("--points", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.points < 2 or not args.half_width > 0:
        parser.error("--points must be >= 2 and --half-width > 0")

    values = np.linspace(-args.half_width, args.half_width, args.points)
    out = {"half_width_m": args.half_width, "hands": {}}
    for hand in args.hands:
        trials = []
        for offset in itertools.product(values, repeat=3):
            r = run_reach(hand=hand, target_offset=offset)
            trials.append({"target_offset_m": [round(float(x), 6) for x in offset], "success": r["success"],
                           "fell": r["fell"], "hand_error_m": r["metrics"]["hand_error_m"],
                           "com_error_max_m": r["metrics"]["com_error_max_m"], "qp_failures": r["qp"]["failures"]})
            print(f"{hand:5s} {np.round(offset, 3)}: error {trials[-1]['hand_error_m'] * 1000:6.2f} mm", flush=True)
        errors = np.array([t["hand_error_m"] for t in trials])
        out["hands"][hand] = {"targets": len(trials), "successes": sum(t["success"] for t in trials),
                              "hand_error_max_m": float(errors.max()), "hand_error_median_m": float(np.median(errors)),
                              "qp_failures": sum(t["qp_failures"] for t in trials), "trials": trials}
        print(f"{hand}: {out['hands'][hand]['successes']}/{len(trials)} within 1 cm, max error "
              f"{errors.max() * 1000:.2f} mm, median {np.median(errors) * 1000:.2f} mm")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()

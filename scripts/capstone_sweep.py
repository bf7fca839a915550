"""Run the capstone on many randomised seeds (in parallel processes) and report the success rate and failures.

    python scripts/capstone_sweep.py --seeds 1-40 --workers 2 --json out/capstone_sweep.json
    python scripts/capstone_sweep.py --seeds 1-40 --layout backward|random --json out/backward.json
    python scripts/capstone_sweep.py --seeds 1-40 --push-newtons 40 --push-seconds 0.1 --push-every 2.5 \
        --json out/pushed.json     # pushes at random times and directions while carrying

Seed 0 is the nominal scene; other seeds randomise the object position, table heights, object mass, target
and friction (``g1_locomanip_env.config.SceneRandomization``). Each seed's full result is in the JSON. Seeds run
in parallel worker processes, one core each (``--workers 1``: in this process); the library behind it is
``g1_locomanip_env.sweep``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy: one core per process

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from g1_locomanip_env.cli import (  # noqa: E402
    add_backend_args,
    add_push_schedule_args,
    backend_from_args,
    positive_int,
    push_schedule_dict,
    push_schedule_from_args,
    seed_list,
    write_json,
)
from g1_locomanip_env.config import LAYOUT_CHOICES  # noqa: E402
from g1_locomanip_env.parallel import echo  # noqa: E402
from g1_locomanip_env.sweep import SOLVERS, format_run, format_sweep, run_sweep, summarize_sweep  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=seed_list("--seeds"), default=list(range(1, 41)),
                        help="e.g. 1-40 or 0,5,9 (default 1-40)")
    parser.add_argument("--workers", type=positive_int("--workers"), default=2, help="parallel processes (default 2)")
    parser.add_argument("--solver", choices=list(SOLVERS), default="proxsuite")
    parser.add_argument("--layout", choices=list(LAYOUT_CHOICES), default="side",
                        help="the place table beside the pick table (default), behind the start (carry backward "
                             "and turn), or either drawn from each seed")
    parser.add_argument("--json", type=Path, default=None, help="write all results here")
    add_push_schedule_args(parser, carrying=True)
    add_backend_args(parser)
    args = parser.parse_args(argv)
    pushes = push_schedule_from_args(args)
    backend = backend_from_args(parser, args)

    t0 = time.perf_counter()
    runs = run_sweep(args.seeds, args.solver, workers=args.workers, layout=args.layout, pushes=pushes, backend=backend,
                     on_run=lambda seed, r, done: echo(format_run(seed, r, done, len(args.seeds))))
    summary = summarize_sweep(runs, wall_time_s=time.perf_counter() - t0, workers=args.workers)
    print(format_sweep(summary))
    if args.json is not None:
        write_json(args.json, {"summary": summary, "layout": args.layout, "pushes": push_schedule_dict(pushes),
                               "backend": args.backend,
                               "runs": list(runs.values())})
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Collect scripted-expert demonstrations of ``G1LocoManip-v0`` into a Minari dataset, in parallel processes.

    python scripts/collect_demos.py --episodes 100 --workers 2 --seed 0 --out out/demos --json out/demos.json
    python scripts/collect_demos.py --episodes 2 --action-mode task --nominal --max-steps 50 --out /tmp/demos

Episode i is ``reset(seed=S + i)`` (the scene drawn from that seed; ``--nominal``: the nominal scene in every
episode), then ``ScriptedExpert`` until the episode ends: terminated on success, a fall or a drop; truncated by the
3000-step TimeLimit, or by ``--max-steps`` (the env is made with ``max_episode_steps`` set to it). Each worker is
one process (one core: OMP_NUM_THREADS=1) that keeps its env across episodes; ``--workers 1`` collects in this
process. The library behind it is ``g1_locomanip_env.demos``.

Output, in DIR (``--out``), which is a Minari datasets root:

    DIR/episodes/seed_000123.npz    one finished episode per file: the staging area
    DIR/<dataset-id>/data/          the Minari dataset (HDF5), built from the staged episodes of seeds S..S+N-1

Load it:

    MINARI_DATASETS_PATH=DIR python -c "import minari; ds = minari.load_dataset('g1/locomanip-expert-v0')"
    ds = minari.MinariDataset("DIR/g1/locomanip-expert-v0/data")   # the same, by path
    env = ds.recover_environment()                                  # the env it was collected with

Contents of an episode of T steps (``ep = ds[i]``, episodes in seed order):

* ``observations`` (T+1, 88) float32; ``actions`` (T, A) float32, what was passed to ``step`` (residual mode: zeros,
  the env runs the expert itself; task and torque modes: the expert's actions); ``rewards`` (T,) float64 (the
  sum of the ``reward_*`` infos); ``terminations``, ``truncations`` (T,) bool.
* ``infos``: every key of the env's info, T+1 entries each (entry 0 is ``reset``'s info, entry t+1 that of step
  t): ``expert_action`` (T+1, 7) float32 (the expert's command as a task-mode action), ``expert_goal_action``
  (T+1, 7) (the same with the hand's target at its path segment's end: behaviour cloning's label), the QP diagnostics
  (``qp_status``, ``qp_iterations``, ``qp_failures``, ``qp_failures_total``, ``qp_fallback``; and ``qp_solve_ms``,
  ``qp_solve_ms_max``: the env is made with ``qp_timing=True`` where it has that argument, so these wall-clock
  times differ from run to run), ``phase``, ``phase_index``, ``reward_*``, ...
* Strings: the string infos (``phase``, ``qp_status``, ``qp_fallback``) are stored as they are, as HDF5 UTF-8
  strings; Minari reads them back as object arrays of ``bytes``: ``ep.infos["phase"].astype(str)`` decodes them.
  ``phase_index`` is the same phase as an int (``controllers.expert.Phase``).
* Episode metadata (``next(ds.storage.get_episode_metadata([i]))``): ``seed``, ``success``, ``final_phase``,
  ``terminated``, ``truncated``, ``steps``, ``episode_return``, ``code_version`` (the code that collected it),
  ``scene`` (the episode's ``SceneConfig`` as JSON: ``json.loads`` it) and ``object_mass_kg``, to filter by.
* Dataset metadata (``ds.storage.metadata``, partly printed by ``minari show``): ``author`` (the project,
  "g1-locomanip contributors": no personal data), ``code_permalink`` (package, version and git commit at
  collection time; the repository URL is not known), ``description``, ``algorithm_name``, ``requirements``,
  ``env_spec`` (with the env's kwargs), ``action_mode``, ``env_config``, ``scene_randomization`` (the ranges, or
  null with ``--nominal``), ``perturbation``, ``layout``, ``episode_seeds``, ``code``.

A staged episode (``numpy.load``, no pickle) holds the same arrays (infos as ``infos/<key>``, strings as numpy
unicode) and ``meta``, a JSON string: seed, how the env was made, success, final phase, steps, return, wall time.

Interruption: every finished episode is written to the staging area atomically (a ``*.tmp`` file, then
``os.replace``), so Ctrl-C keeps all finished episodes (the ones in progress are lost), leaves no partial file
(leftover ``*.tmp`` files are removed at start and end) and builds no dataset (an older one stays as it was);
rerunning the same command collects only the missing seeds, then builds the dataset. The dataset is built in a
hidden directory in DIR and moved into place, replacing an older one. One run at a time per DIR (a lock file). The
staged episodes record how they were collected: a rerun in the same DIR with another --action-mode, --nominal or
--max-steps stops with an error. Staged episodes of seeds outside S..S+N-1 stay in the staging area but are not in
the dataset.

Exit code 0 when the dataset was written (whether or not the expert succeeded), 2 on a bad request or output
directory, 130 on Ctrl-C, 1 on any other error (a failed episode: its worker's traceback).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy: one core per process (the one worker is this one)

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from g1_locomanip_env import ACTION_MODES  # noqa: E402
from g1_locomanip_env.cli import (  # noqa: E402
    add_backend_args,
    add_env_arg,
    backend_from_args,
    dataset_id,
    non_negative_int,
    positive_int,
    write_json,
)
from g1_locomanip_env.demos import (  # noqa: E402
    DEFAULT_DATASET_ID,
    CollectError,
    CollectRequest,
    collect,
    count_staged,
    format_summary,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=positive_int("--episodes"), required=True, help="episodes to collect (>= 1)")
    parser.add_argument("--workers", type=positive_int("--workers"), default=2,
                        help="parallel processes, one core each (>= 1; default 2; 1: in this process)")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=0,
                        help="episode i uses reset seed SEED + i (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (a Minari datasets root)")
    parser.add_argument("--action-mode", choices=list(ACTION_MODES), default="residual",
                        help="the env's action mode (default residual)")
    parser.add_argument("--dataset-id", type=dataset_id("--dataset-id", example=DEFAULT_DATASET_ID),
                        default=DEFAULT_DATASET_ID,
                        help=f"Minari dataset id, [namespace/]name-vN (default {DEFAULT_DATASET_ID})")
    parser.add_argument("--nominal", action="store_true", help="the nominal scene in every episode (no randomisation)")
    parser.add_argument("--max-steps", type=positive_int("--max-steps"), default=None,
                        help="cut episodes after this many steps (truncated; default: the env's 3000-step limit)")
    parser.add_argument("--json", type=Path, default=None, help="write the summary here")
    add_env_arg(parser)
    add_backend_args(parser)
    args = parser.parse_args(argv)
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out must be a directory, {args.out} is a file")
    backend = backend_from_args(parser, args)
    if backend == "auto" and args.workers > (os.cpu_count() or 1):
        print(f"note: --workers {args.workers} > {os.cpu_count()} cores: workers will share cores", file=sys.stderr)

    request = CollectRequest(out=args.out, episodes=args.episodes, seed=args.seed, action_mode=args.action_mode,
                             nominal=args.nominal, max_steps=args.max_steps, dataset_id=args.dataset_id,
                             workers=args.workers, backend=backend, env_id=args.env)
    try:
        summary = collect(request)
    except KeyboardInterrupt:
        print(f"\ninterrupted: {count_staged(request)} of {args.episodes} episodes are staged in {request.staging}; "
              "no dataset was built. Run the same command again to collect the rest and build it.", file=sys.stderr)
        return 130
    except CollectError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_summary(request, summary))
    if args.json is not None:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Export a Minari dataset of ``scripts/collect_demos.py`` as a LeRobot dataset, written by lerobot's own writer.

    python scripts/collect_demos.py --episodes 20 --out out/demos            # the main venv
    .venv-lerobot/bin/python scripts/export_lerobot.py out/demos out/demos_lerobot [--dataset-id ID]
        [--repo-id NAMESPACE/NAME] [--task TEXT] [--successful-only] [--overwrite] [--json summary.json]

DATASET is the ``--out`` directory of ``collect_demos.py`` (or a dataset's own directory); OUT, the LeRobot
dataset's root, must not exist (``--overwrite``: replaced). Load the result with lerobot's dataset class:

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    ds = LeRobotDataset("g1/locomanip-expert-v0", root="out/demos_lerobot")

Features: ``observation.state``, ``action``, ``next.reward``, ``next.done``, ``next.success`` per frame (one frame
per env step, at the env's policy rate, 50 fps by default), one task string; the Minari metadata and each
episode's seed and success in ``OUT/meta/g1_locomanip.json``. lerobot pins ``torch<2.11``: run this in a venv of
its own (``pip install -e ".[lerobot]"``, README). The library behind it is ``g1_locomanip_env.lerobot_export``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from g1_locomanip_env.cli import write_json
from g1_locomanip_env.lerobot_export import TASK_TEXT, export_lerobot


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path, help="the --out directory of collect_demos.py (or a dataset directory)")
    parser.add_argument("out", type=Path, help="the LeRobot dataset's root directory (must not exist)")
    parser.add_argument("--dataset-id", default=None, help="which Minari dataset, if DATASET holds several")
    parser.add_argument("--repo-id", default=None, help="the LeRobot repo id (default: the Minari dataset id)")
    parser.add_argument("--task", default=TASK_TEXT, help="the task string of every frame")
    parser.add_argument("--successful-only", action="store_true", help="export only the successful episodes")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary here")
    args = parser.parse_args(argv)
    try:
        summary = export_lerobot(args.dataset, args.out, dataset_id=args.dataset_id, repo_id=args.repo_id,
                                 task=args.task, successful_only=args.successful_only, overwrite=args.overwrite)
    except (ValueError, FileExistsError, ImportError) as exc:
        parser.error(str(exc))
    print(f"wrote {summary['episodes']} episodes, {summary['frames']} frames at {summary['fps']} fps as LeRobot "
          f"dataset {summary['repo_id']} in {summary['out']}")
    if args.json is not None:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())

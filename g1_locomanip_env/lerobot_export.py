"""A Minari dataset of ``collect_demos.py`` written as a LeRobot dataset by ``lerobot``'s own writer
(``LeRobotDataset.create``, ``add_frame``, ``save_episode``, ``finalize``); ``scripts/export_lerobot.py`` is its
command line.

    summary = export_lerobot(Path("out/demos"), Path("out/demos_lerobot"))
    LeRobotDataset(summary["repo_id"], root="out/demos_lerobot")   # lerobot's dataset class reads it

Features, state only (the env has no camera observation), besides LeRobot's own ``index``, ``episode_index``,
``frame_index``, ``timestamp`` and ``task_index``:

    observation.state  float32 (88,)  the observation before step t (Minari's ``observations[t]``)
    action             float32 (A,)   the action of step t (A by the action mode: task 7, residual 21, torque 23)
    next.reward        float32 (1,)   the reward of step t
    next.done          bool (1,)      the episode ended with step t (terminated or truncated): its last frame
    next.success       bool (1,)      the task is done after step t (the info ``success`` of step t)

Frame t of an episode is Minari's step t, so an episode of T steps has T frames; Minari's last observation (after
the last step) has no frame. ``fps`` is the env's policy rate (``1 / control_dt``: 50 by default), so a frame's
``timestamp`` is the time of its step from the episode's start. One task string for the dataset (``task``; by
default :data:`TASK_TEXT`). Episodes in dataset order, all of them or only the successful ones.

What LeRobot's metadata has no place for goes to ``meta/g1_locomanip.json`` beside it (LeRobot reads only its own
files): the source dataset's id and Minari metadata (env spec with kwargs, action mode, scene randomisation,
perturbation, code version) and per exported episode its LeRobot index, Minari index, seed, success, steps and
return.

lerobot 0.4 pins ``torch<2.11`` and this project's main venv has torch 2.13, so the export runs in a venv of its
own (``pip install -e ".[lerobot]"``; README). lerobot is imported only here, when an export starts.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from g1_locomanip_env.bc import find_dataset

__all__ = ["PROVENANCE_FILE", "TASK_TEXT", "export_lerobot", "lerobot_features"]

#: The default task string of an exported dataset (LeRobot's per-frame ``task``).
TASK_TEXT = ("Unitree G1: walk to the table, grasp the box, lift it, carry it to the place table, place it, release it "
             "and step back")
#: Provenance written beside LeRobot's metadata, relative to the dataset root.
PROVENANCE_FILE = Path("meta") / "g1_locomanip.json"
#: The robot type recorded in LeRobot's ``info.json``.
ROBOT_TYPE = "unitree_g1_23dof"


def _import_lerobot():
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as err:
        raise ImportError("the LeRobot export needs lerobot, which pins torch<2.11: install it in a venv of its own, "
                          "python3 -m venv .venv-lerobot && .venv-lerobot/bin/pip install -e '.[lerobot]' "
                          f"(README); the import failed with: {err}") from err
    return LeRobotDataset


def lerobot_features(obs_size: int, action_size: int) -> dict[str, dict[str, Any]]:
    """The LeRobot feature spec of an export (module docstring)."""
    return {
        "observation.state": {"dtype": "float32", "shape": (obs_size,), "names": None},
        "action": {"dtype": "float32", "shape": (action_size,), "names": None},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }


def _fps(source) -> int:
    """The policy rate (frames per second) of the env the dataset was collected on: that env, rebuilt from the
    dataset's spec (``recover_environment``), and its ``control_dt``."""
    env = source.recover_environment()
    try:
        control_dt = float(env.unwrapped.control_dt)
    finally:
        env.close()
    fps = round(1.0 / control_dt)
    if not math.isclose(fps * control_dt, 1.0, rel_tol=1e-9):
        raise ValueError(f"the dataset's control_dt {control_dt} s is not 1 / an integer fps: LeRobot needs an "
                         f"integer fps")
    return fps


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (set, frozenset)):
        return sorted(_jsonable(v) for v in value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, gym.spaces.Space):
        from minari.serialization import serialize_space

        return serialize_space(value)  # the JSON string Minari stores it as
    return value


def export_lerobot(dataset: Path, out: Path, *, dataset_id: str | None = None, repo_id: str | None = None,
                   task: str = TASK_TEXT, successful_only: bool = False, overwrite: bool = False,
                   log=print) -> dict[str, Any]:
    """Write the Minari dataset at ``dataset`` (``collect_demos.py --out`` directory, or the dataset's own; the
    one named ``dataset_id`` if it holds several) as a LeRobot dataset in ``out`` (module docstring), under
    LeRobot's ``repo_id`` (default: the Minari dataset id). ``out`` must not exist (``overwrite``: it is replaced);
    the dataset is written to a hidden sibling directory first and moved into place once LeRobot has finalised
    it, so an interrupted export leaves no partial dataset at ``out``. Returns a summary: ``out``, ``repo_id``,
    ``fps``, ``episodes``, ``frames``, ``source_dataset_id``, ``action_mode``."""
    out = Path(out)
    if not isinstance(task, str) or not task.strip():
        raise ValueError(f"task must be a non-empty string, got {task!r}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists: choose another directory or pass overwrite=True (--overwrite)")
    source = find_dataset(Path(dataset), dataset_id)
    LeRobotDataset = _import_lerobot()
    meta = dict(source.storage.metadata)
    n = source.total_episodes
    episode_meta = [dict(m) for m in source.storage.get_episode_metadata(range(n))]
    keep = [i for i in range(n) if episode_meta[i].get("success", False) or not successful_only]
    if not keep:
        raise ValueError(f"the dataset has no {'successful ' if successful_only else ''}episode out of {n}")
    obs_space, act_space = source.observation_space, source.action_space
    if len(obs_space.shape) != 1 or len(act_space.shape) != 1:
        raise ValueError(f"expected flat Box observations and actions, got {obs_space} and {act_space}")
    fps = _fps(source)
    repo_id = repo_id or meta.get("dataset_id") or source.spec.dataset_id
    if "/" not in repo_id:
        repo_id = f"g1/{repo_id}"

    build = out.parent / f".{out.name}.build"
    if build.exists():
        shutil.rmtree(build)
    out.parent.mkdir(parents=True, exist_ok=True)
    episodes = []
    try:
        writer = LeRobotDataset.create(repo_id=repo_id, fps=fps, root=build, robot_type=ROBOT_TYPE,
                                       features=lerobot_features(obs_space.shape[0], act_space.shape[0]),
                                       use_videos=False)
        frames = 0
        for lerobot_index, (minari_index, episode) in enumerate(zip(keep, source.iterate_episodes(keep),
                                                                    strict=True)):
            obs = np.asarray(episode.observations, dtype=np.float32)
            actions = np.asarray(episode.actions, dtype=np.float32)
            rewards = np.asarray(episode.rewards, dtype=np.float32)
            done = np.logical_or(episode.terminations, episode.truncations)
            done[-1] = True  # a Minari episode ends with its last step (a truncation by max_steps included)
            success = np.asarray(episode.infos["success"], dtype=bool)[1:]  # entry t + 1: after step t
            steps = len(actions)
            if obs.shape != (steps + 1, obs_space.shape[0]) or success.shape != (steps,):
                raise ValueError(f"episode {minari_index}: {obs.shape[0]} observations and {success.shape[0]} "
                                 f"step infos for {steps} actions (expected {steps + 1} and {steps})")
            for t in range(steps):
                writer.add_frame({"observation.state": obs[t], "action": actions[t],
                                  "next.reward": rewards[t : t + 1], "next.done": done[t : t + 1],
                                  "next.success": success[t : t + 1], "task": task})
            writer.save_episode()
            frames += steps
            m = episode_meta[minari_index]
            episodes.append({"episode_index": lerobot_index, "minari_episode": minari_index, "seed": m.get("seed"),
                             "success": bool(m.get("success", False)), "steps": steps,
                             "episode_return": float(rewards.sum())})
            log(f"episode {lerobot_index + 1}/{len(keep)}: seed {m.get('seed')}, {steps} frames, "
                f"{'success' if m.get('success') else 'no success'}")
        writer.finalize()
        summary = {"repo_id": repo_id, "fps": fps, "episodes": len(episodes), "frames": frames,
                   "source_dataset_id": source.spec.dataset_id, "action_mode": meta.get("action_mode"),
                   "task": task, "successful_only": successful_only}
        provenance = {**summary, "source_metadata": _jsonable(meta), "episodes": episodes}
        (build / PROVENANCE_FILE).write_text(json.dumps(provenance, indent=2))
        if out.exists():
            shutil.rmtree(out)
        build.rename(out)
    finally:
        if build.exists():
            shutil.rmtree(build)
    return {"out": str(out), **summary}

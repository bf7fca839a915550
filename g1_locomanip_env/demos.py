"""Scripted-expert demonstrations of ``G1LocoManip-v0`` as a Minari dataset: collected on the runner, staged
episode by episode, resumable, built atomically (``scripts/collect_demos.py`` is its command line).

    summary = collect(CollectRequest(out=Path("out/demos"), episodes=100, seed=0, workers=2))

Episode i is ``reset(seed=S + i)`` (``nominal``: the nominal scene in every episode), then ``ScriptedExpert``
until the episode ends (terminated on success, a fall or a drop; truncated by the env's 3000-step limit or
``max_steps``: the env is made with ``max_episode_steps`` set to it). A worker keeps its env across episodes.

Layout of the output directory ``out`` (a Minari datasets root):

    out/episodes/seed_000123.npz    one finished episode per file: the staging area
    out/<dataset-id>/data/          the Minari dataset (HDF5), built from the staged episodes of seeds S..S+N-1

A staged episode (``numpy.load``, no pickle) holds the arrays of
:class:`~g1_locomanip_env.rollout.Trajectory` (``observations``, ``actions``, ``rewards``, ``terminations``,
``truncations``, infos as ``infos/<key>``, strings as numpy unicode) and ``meta``, a JSON string: the staging
format, how the env was made (:func:`env_config`), seed, steps, success, final phase, terminated, truncated,
return, wall time.

Every finished episode is written atomically (a ``*.tmp`` file, then ``os.replace``), so an interruption keeps all
finished episodes and leaves no partial file (leftover temporaries are removed at start and end); a rerun collects
only the missing seeds, then builds the dataset, in a hidden directory moved into place (replacing an older one).
One run at a time per directory (a lock file). Staged episodes made with another env config stop the run
(:class:`CollectError`); staged episodes of other seeds stay in the staging area, out of the dataset.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from g1_locomanip_env import ENV_ID
from g1_locomanip_env.env import ACTION_MODES
from g1_locomanip_env.parallel import echo, run_parallel
from g1_locomanip_env.policies import PolicySpec, make_policy
from g1_locomanip_env.rollout import Trajectory, rollout

__all__ = [
    "ALGORITHM",
    "DEFAULT_DATASET_ID",
    "STAGING_DIR",
    "STAGING_FORMAT",
    "CollectError",
    "CollectRequest",
    "build_dataset",
    "collect",
    "count_staged",
    "env_config",
    "format_summary",
    "read_episode",
    "read_meta",
    "staged_path",
    "write_episode",
]

DEFAULT_DATASET_ID = "g1/locomanip-expert-v0"
STAGING_DIR = "episodes"
#: version of the staged-episode file layout (bump on an incompatible change)
STAGING_FORMAT = 1
ALGORITHM = "ScriptedExpert (g1_locomanip_env.scripted): state machine + gait + whole-body QP, privileged"
_EXPERT = PolicySpec(kind="expert")


class CollectError(Exception):
    """A problem with the request or the output directory (a script reports it without a traceback)."""


@dataclass(frozen=True, kw_only=True)
class CollectRequest:
    """What to collect: ``episodes`` episodes from reset seed ``seed`` into ``out`` (a Minari datasets root) as
    ``dataset_id``, in ``action_mode``, on the nominal scene if ``nominal``, cut at ``max_steps`` steps (None:
    the env's limit), on ``workers`` parallel workers."""

    out: Path
    episodes: int
    seed: int = 0
    action_mode: str = "residual"
    nominal: bool = False
    max_steps: int | None = None
    dataset_id: str = DEFAULT_DATASET_ID
    workers: int = 2

    def __post_init__(self) -> None:
        for name, low in (("episodes", 1), ("seed", 0), ("workers", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"CollectRequest.{name} must be an integer >= {low}, got {value!r}")
        if self.max_steps is not None and (isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int)
                                           or self.max_steps < 1):
            raise ValueError(f"CollectRequest.max_steps must be an integer >= 1 or None, got {self.max_steps!r}")
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"CollectRequest.action_mode must be one of {list(ACTION_MODES)}, "
                             f"got {self.action_mode!r}")
        object.__setattr__(self, "out", Path(self.out))

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))

    @property
    def staging(self) -> Path:
        return self.out / STAGING_DIR


# ---------------------------------------------------------------------------------------------------- episodes
def env_config(action_mode: str, nominal: bool, max_steps: int | None) -> dict[str, Any]:
    """How the env is made: ``gym.make(env_id, max_episode_steps=..., **env_kwargs)`` (JSON, stored per episode)."""
    # qp_timing: qp_solve_ms / qp_solve_ms_max in the infos
    kwargs: dict[str, Any] = {"action_mode": action_mode, "randomize_scene": not nominal, "qp_timing": True}
    max_episode_steps = max_steps if max_steps is not None else gym.spec(ENV_ID).max_episode_steps
    return {"env_id": ENV_ID, "max_episode_steps": max_episode_steps, "env_kwargs": kwargs}


def _make_env(config: dict[str, Any]) -> gym.Env:
    return gym.make(config["env_id"], max_episode_steps=config["max_episode_steps"], **config["env_kwargs"])


def staged_path(staging: Path, seed: int) -> Path:
    """The staged file of ``seed``'s episode."""
    return staging / f"seed_{seed:06d}.npz"


def _arrays(t: Trajectory) -> dict[str, np.ndarray]:
    return {"observations": t.observations, "actions": t.actions, "rewards": t.rewards,
            "terminations": t.terminations, "truncations": t.truncations,
            **{f"infos/{k}": v for k, v in t.infos.items()}}


def write_episode(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Atomically: a ``*.tmp`` file in the same directory, flushed to disk, then renamed over ``path``."""
    for key, value in arrays.items():
        if value.dtype.kind == "O":
            raise TypeError(f"{key}: object arrays cannot be staged without pickle")
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def read_meta(path: Path) -> dict[str, Any]:
    """The ``meta`` of a staged episode."""
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta"]))


def read_episode(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any]]:
    """``(arrays, infos, meta)`` of a staged episode."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        arrays = {k: z[k] for k in z.files if k != "meta" and not k.startswith("infos/")}
        infos = {k.removeprefix("infos/"): z[k] for k in z.files if k.startswith("infos/")}
    return arrays, infos, meta


#: a worker's env and the config it was made with, kept across its episodes
_WORKER: dict[str, Any] = {}


def _close_worker_env() -> None:
    """Close the env this process keeps (it ran the jobs inline)."""
    if "env" in _WORKER:
        _WORKER["env"].close()
    _WORKER.clear()


def _collect_job(job: tuple[int, dict[str, Any], str], report: Callable[[int], None]) -> dict[str, Any]:
    """In a worker: the expert's episode of ``seed`` (on the worker's env, made once per config), staged at
    ``path``; returns its summary."""
    seed, config, path = job
    key = json.dumps(config, sort_keys=True)
    if _WORKER.get("key") != key:
        _close_worker_env()
        _WORKER.update(key=key, env=_make_env(config))
    episode = rollout(_WORKER["env"], make_policy(_EXPERT), seed, record=True, progress=report)
    s, t = episode.summary, episode.trajectory
    summary = {
        "seed": s.seed,
        "steps": s.steps,
        "success": s.success,
        "final_phase": s.final_phase,
        "terminated": s.terminated,
        "truncated": s.truncated,
        "return": s.episode_return,
        "wall_s": s.wall_time_s,
    }
    write_episode(Path(path), _arrays(t), {"format": STAGING_FORMAT, "config": config, **summary})
    return summary


# ---------------------------------------------------------------------------------------------------- dataset
@contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _git_commit() -> str:
    repo = Path(__file__).resolve().parents[1]
    try:
        sha = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha + (" (with uncommitted changes)" if dirty else "")


def _requirements() -> list[str]:
    reqs = []
    for name in ("g1-locomanip", "mujoco", "pin", "proxsuite", "gymnasium", "numpy"):
        try:
            reqs.append(f"{name}=={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            pass
    return reqs


def build_dataset(out: Path, dataset_id: str, seeds: list[int], config: dict[str, Any]) -> Path:
    """The Minari dataset of the staged episodes of ``seeds`` (in that order), built in a hidden directory of
    ``out`` and moved to ``out/<dataset_id>`` (replacing an older one). Returns its directory."""
    import minari
    from minari.data_collector import EpisodeBuffer

    staging = out / STAGING_DIR
    build_root = out / f".build-{os.getpid()}"
    shutil.rmtree(build_root, ignore_errors=True)
    kwargs = config["env_kwargs"]
    description = (
        f"Scripted-expert demonstrations of {config['env_id']} (Unitree G1 loco-manipulation: walk to a table, "
        f"grasp a box, carry it, place it), action_mode={kwargs['action_mode']!r}, "
        f"{'randomised scenes (reset seed = episode seed)' if kwargs['randomize_scene'] else 'nominal scene'}, "
        f"seeds {seeds[0]}..{seeds[-1]}, max_episode_steps={config['max_episode_steps']}. Infos have T+1 entries "
        f"(reset's first); string infos (phase, qp_status, qp_fallback) are UTF-8 strings. "
        f"Collected by scripts/collect_demos.py at g1-locomanip commit {_git_commit()}."
    )
    episode_metadata: list[dict[str, Any]] = []

    def buffers() -> Iterator[EpisodeBuffer]:
        for i, seed in enumerate(seeds):
            arrays, infos, meta = read_episode(staged_path(staging, seed))
            if meta["config"] != config or meta["seed"] != seed:
                raise CollectError(f"{staged_path(staging, seed)} changed while the dataset was built")
            episode_metadata.append({k: meta[k] for k in ("success", "final_phase", "terminated")})
            yield EpisodeBuffer(
                id=i, seed=seed, observations=arrays["observations"], actions=arrays["actions"],
                rewards=arrays["rewards"], terminations=arrays["terminations"], truncations=arrays["truncations"],
                infos={k: (v.tolist() if v.dtype.kind == "U" else v) for k, v in infos.items()},
            )

    try:
        with _minari_root(build_root):
            env = _make_env(config)
            try:
                with warnings.catch_warnings():  # no author, e-mail or permalink to give
                    warnings.filterwarnings("ignore", message=r"`(author|author_email|code_permalink)` is set to None")
                    dataset = minari.create_dataset_from_buffers(
                        dataset_id, buffer=[], env=env, eval_env=env.spec, algorithm_name=ALGORITHM,
                        description=description, data_format="hdf5", requirements=_requirements(),
                    )
            finally:
                env.close()
            dataset.storage.update_episodes(buffers())
            dataset.storage.update_episode_metadata(episode_metadata, range(len(seeds)))
        built = build_root / dataset_id
        check = minari.MinariDataset(built / "data")
        if check.total_episodes != len(seeds):
            raise RuntimeError(f"built {check.total_episodes} episodes, expected {len(seeds)}")
        # namespace metadata (minari's namespaces are directories with a namespace_metadata.json)
        for parent in reversed(Path(dataset_id).parents[:-1]):
            src, dst = build_root / parent / "namespace_metadata.json", out / parent / "namespace_metadata.json"
            dst.parent.mkdir(parents=True, exist_ok=True)
            if src.exists() and not dst.exists():
                shutil.copyfile(src, dst)
        final = out / dataset_id
        if final.exists():
            old = out / f".old-{os.getpid()}"
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
            os.replace(built, final)
            shutil.rmtree(old)
        else:
            os.replace(built, final)
    finally:
        shutil.rmtree(build_root, ignore_errors=True)
    return final


# ---------------------------------------------------------------------------------------------------- a run
@contextmanager
def _locked(out: Path) -> Iterator[None]:
    """One run per output directory (a second one would delete the first one's temporary files)."""
    import fcntl

    lock = out / ".collect_demos.lock"
    with open(lock, "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CollectError(f"{out} is in use by another collect_demos.py run (lock: {lock})") from None
        yield


def _clean_temporaries(out: Path) -> None:
    for tmp in (out / STAGING_DIR).glob("*.tmp"):
        tmp.unlink(missing_ok=True)
    for leftover in [*out.glob(".build-*"), *out.glob(".old-*")]:
        shutil.rmtree(leftover, ignore_errors=True)


def _staged(staging: Path, seeds: list[int], config: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """The summaries of the seeds already staged with this config; unreadable files are recollected."""
    done = {}
    for seed in seeds:
        path = staged_path(staging, seed)
        if not path.exists():
            continue
        try:
            meta = read_meta(path)
            usable = meta.get("format") == STAGING_FORMAT and meta.get("seed") == seed
        except Exception as e:  # a damaged file (atomic writes make this unlikely): collect it again
            usable, meta = False, {"error": repr(e)}
        if not usable:
            print(f"warning: {path} is not a usable staged episode ({meta.get('error', 'wrong format or seed')}); "
                  "collecting it again", file=sys.stderr)
            continue
        if meta["config"] != config:
            raise CollectError(
                f"{path} was collected with {json.dumps(meta['config'])}, this run asks for {json.dumps(config)}; "
                f"use another --out, or the same --action-mode / --nominal / --max-steps as before"
            )
        done[seed] = {k: v for k, v in meta.items() if k not in ("format", "config")}
    return done


def count_staged(request: CollectRequest) -> int:
    """How many of the request's episodes are staged (after an interruption, say)."""
    return sum(staged_path(request.staging, s).exists() for s in request.seeds)


def _format_episode(summary: dict[str, Any]) -> str:
    end = "success" if summary["success"] else f"no success ({summary['final_phase']})"
    return f"seed {summary['seed']}: {end}, {summary['steps']} steps, {summary['wall_s']:.1f} s"


def collect(request: CollectRequest, *, progress: bool = True) -> dict[str, Any]:
    """Collect the request's missing episodes, then build its dataset; the run's summary (JSON-ready).

    Prints a line per finished episode (and a note when resuming) to stdout, above the progress bars.

    Raises:
        CollectError: the output directory is in use, or holds episodes staged with another env config.
        KeyboardInterrupt: finished episodes stay staged, no dataset is built (an older one stays as it was).
    """
    t_start = time.perf_counter()
    out, staging, seeds = request.out, request.staging, request.seeds
    staging.mkdir(parents=True, exist_ok=True)
    config = env_config(request.action_mode, request.nominal, request.max_steps)
    with _locked(out):
        _clean_temporaries(out)
        try:
            done = _staged(staging, seeds, config)
            resumed = len(done)
            missing = [s for s in seeds if s not in done]
            workers = min(request.workers, len(missing))
            if done:
                echo(f"resuming: {len(done)} of {len(seeds)} episodes already staged in {staging}")
            collected: list[dict[str, Any]] = []

            def on_result(job, summary: dict[str, Any], n_done: int) -> None:
                done[summary["seed"]] = summary
                collected.append(summary)
                echo(_format_episode(summary))

            t_collect = time.perf_counter()
            if missing:
                jobs = [(s, config, str(staged_path(staging, s))) for s in missing]
                try:
                    run_parallel(_collect_job, jobs, workers=workers, on_result=on_result, desc="episodes",
                                 unit="ep", label=lambda job: f"seed {job[0]}", already_done=len(done),
                                 progress=progress)
                finally:
                    _close_worker_env()
            collect_wall = time.perf_counter() - t_collect
            t_build = time.perf_counter()
            path = build_dataset(out, request.dataset_id, seeds, config)
            build_wall = time.perf_counter() - t_build
        finally:
            _clean_temporaries(out)

    wall = time.perf_counter() - t_start
    summaries = [done[s] for s in seeds]
    steps = sum(s["steps"] for s in summaries)
    successes = sum(s["success"] for s in summaries)
    collected_steps = sum(s["steps"] for s in collected)
    return {
        "dataset_id": request.dataset_id,
        "dataset_path": str(path),
        "datasets_root": str(out),
        "staging_dir": str(staging),
        "env_config": config,
        "seeds": [seeds[0], seeds[-1]],
        "episodes": len(seeds),
        "steps": steps,
        "successes": successes,
        "success_rate": successes / len(seeds),
        "failed_seeds": [s["seed"] for s in summaries if not s["success"]],
        "collected_episodes": len(collected),
        "collected_steps": collected_steps,
        "resumed_episodes": resumed,
        "workers": workers,
        "wall_s": wall,
        "collect_wall_s": collect_wall,
        "build_wall_s": build_wall,
        "steps_per_s": collected_steps / collect_wall if collected else None,
        "episodes_per_s": len(collected) / collect_wall if collected else None,
        "episodes_detail": summaries,
    }


def format_summary(request: CollectRequest, summary: dict[str, Any]) -> str:
    """The text report of a :func:`collect` run: totals, staged episodes of other seeds, the dataset and how to
    load it."""
    n, collected, resumed = summary["episodes"], summary["collected_episodes"], summary["resumed_episodes"]
    successes, workers, out = summary["successes"], summary["workers"], summary["datasets_root"]
    path = Path(summary["dataset_path"])
    staging = request.staging
    others = {p.name for p in staging.glob("seed_*.npz")} - {staged_path(staging, s).name for s in request.seeds}
    rate = f", {summary['steps_per_s']:.0f} steps/s" if collected else ""
    lines = [f"\n{n} episodes ({collected} collected now, {resumed} resumed), {summary['steps']} steps, "
             f"success {successes}/{n} = {100 * successes / n:.0f}%, wall {summary['wall_s']:.1f} s "
             f"(collect {summary['collect_wall_s']:.1f} s, {workers} worker{'s' if workers != 1 else ''}{rate}; "
             f"build {summary['build_wall_s']:.1f} s)"]
    if others:
        lines.append(f"note: {len(others)} other staged episodes in {staging} are not in this dataset")
    dataset_id = summary["dataset_id"]
    load = f"import minari; ds = minari.load_dataset('{dataset_id}')"
    lines.append(f"dataset {dataset_id}: {path}\nload it with:\n"
                 f"    MINARI_DATASETS_PATH={out} python -c \"{load}\"\n"
                 f"    or minari.MinariDataset('{path / 'data'}')")
    return "\n".join(lines)

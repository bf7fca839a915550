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
return, wall time and the code version that collected it (:func:`code_version`).

The dataset's metadata (``minari.load_dataset(id).storage.metadata``; ``minari show`` prints part of it):
``author`` (:data:`DATASET_AUTHOR`, a project identity: no personal data; no ``author_email``, which Minari does
not require: the project has no shared contact address), ``algorithm_name``, ``description``, ``code_permalink``
(the repository's URL is not known, so the package, its version and the git commit at collection time:
:func:`code_permalink`), ``requirements``, ``env_spec`` (Minari's: id, ``max_episode_steps`` and the ``kwargs``
the env was made with), and this module's keys (:func:`collection_metadata`): ``action_mode``, ``env_config``,
``scene_randomization`` (the ranges, or None on the nominal scene), ``perturbation``, ``layout``,
``episode_seeds``, ``code`` (package, version, git commit, uncommitted changes). Per episode
(``ds.storage.get_episode_metadata([i])``): ``seed``, ``success``, ``final_phase``, ``terminated``,
``truncated``, ``steps``, ``episode_return``, ``code_version``, ``scene`` (the episode's
:class:`~g1_locomanip_env.config.SceneConfig` as JSON: tables, object, target, friction, perturbation applied) and
``object_mass_kg``, to filter episodes by.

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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from g1_locomanip_env import ENV_ID
from g1_locomanip_env.config import TASKS, task_perturbation
from g1_locomanip_env.env import ACTION_MODES
from g1_locomanip_env.parallel import BACKENDS, echo, run_parallel
from g1_locomanip_env.policies import PolicySpec, make_policy
from g1_locomanip_env.rollout import Trajectory, rollout

__all__ = [
    "ALGORITHM",
    "DATASET_AUTHOR",
    "DEFAULT_DATASET_ID",
    "PACKAGE",
    "STAGING_DIR",
    "STAGING_FORMAT",
    "CollectError",
    "CollectRequest",
    "build_dataset",
    "code_permalink",
    "code_version",
    "collect",
    "collection_metadata",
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
#: the datasets' author: the project, not a person (no personal data goes into a dataset)
DATASET_AUTHOR = "g1-locomanip contributors"
#: the distribution name of this project (``pyproject.toml``)
PACKAGE = "g1-locomanip"
_EXPERT = PolicySpec(kind="expert")


class CollectError(Exception):
    """A problem with the request or the output directory (a script reports it without a traceback)."""


@dataclass(frozen=True, kw_only=True)
class CollectRequest:
    """What to collect: ``episodes`` episodes from reset seed ``seed`` into ``out`` (a Minari datasets root) as
    ``dataset_id``, in ``action_mode``, on the nominal scene if ``nominal``, cut at ``max_steps`` steps (None:
    the env's limit), on ``workers`` parallel workers of the runner's ``backend`` (``"auto"``: local processes,
    ``"ray"``: Ray tasks; :func:`~g1_locomanip_env.parallel.run_parallel`): the dataset is the same whatever the
    backend and the number of workers."""

    out: Path
    episodes: int
    seed: int = 0
    action_mode: str = "residual"
    nominal: bool = False
    max_steps: int | None = None
    dataset_id: str = DEFAULT_DATASET_ID
    workers: int = 2
    backend: str = "auto"
    env_id: str = ENV_ID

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
        if self.backend != "auto" and self.backend not in BACKENDS:
            raise ValueError(f"CollectRequest.backend must be 'auto' or one of {sorted(BACKENDS)}, "
                             f"got {self.backend!r}")
        if self.env_id not in TASKS:
            raise ValueError(f"CollectRequest.env_id must be one of {list(TASKS)}, got {self.env_id!r}")
        object.__setattr__(self, "out", Path(self.out))

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))

    @property
    def staging(self) -> Path:
        return self.out / STAGING_DIR


# ---------------------------------------------------------------------------------------------------- episodes
def env_config(action_mode: str, nominal: bool, max_steps: int | None, env_id: str = ENV_ID) -> dict[str, Any]:
    """How the env is made: ``gym.make(env_id, max_episode_steps=..., **env_kwargs)`` (JSON, stored per episode;
    a perturbed task's perturbation is its registered kwarg, so it is in the dataset's env spec)."""
    task_perturbation(env_id)  # a clear error for an id that is not a task
    # qp_timing: qp_solve_ms / qp_solve_ms_max in the infos
    kwargs: dict[str, Any] = {"action_mode": action_mode, "randomize_scene": not nominal, "qp_timing": True}
    max_episode_steps = max_steps if max_steps is not None else gym.spec(env_id).max_episode_steps
    return {"env_id": env_id, "max_episode_steps": max_episode_steps, "env_kwargs": kwargs}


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


def _collect_job(job: tuple[int, dict[str, Any], str, str], report: Callable[[int], None]) -> dict[str, Any]:
    """In a worker: the expert's episode of ``seed`` (on the worker's env, made once per config), staged at
    ``path`` with the collecting run's ``code`` version (:func:`code_permalink`); returns its summary."""
    seed, config, path, code = job
    key = json.dumps(config, sort_keys=True)
    if _WORKER.get("key") != key:
        _close_worker_env()
        _WORKER.update(key=key, env=_make_env(config))
    episode = rollout(_WORKER["env"], make_policy(_EXPERT), seed, record=True, progress=report)
    s, t = episode.summary, episode.trajectory
    scene = _WORKER["env"].unwrapped.scene_config  # the episode's scene, perturbation applied
    summary = {
        "seed": s.seed,
        "steps": s.steps,
        "success": s.success,
        "final_phase": s.final_phase,
        "terminated": s.terminated,
        "truncated": s.truncated,
        "return": s.episode_return,
        "wall_s": s.wall_time_s,
        "code_version": code,
        "scene": json.dumps(asdict(scene)),
        "object_mass_kg": float(scene.object_mass_kg),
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


def code_version() -> dict[str, Any]:
    """The code collecting now: ``{"package", "version", "git_commit", "git_dirty"}``.

    ``version`` is the installed distribution's (None if it is not installed); ``git_commit`` is ``git rev-parse
    HEAD`` of the checkout this module runs from and ``git_dirty`` whether tracked files differ from it, both None
    when that is not a git checkout of this project (an installed wheel, no ``git`` on the PATH, a timeout).
    """
    try:
        version: str | None = importlib.metadata.version(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        version = None
    repo = Path(__file__).resolve().parents[1]
    commit, dirty = None, None
    if (repo / "pyproject.toml").is_file():  # a source checkout, not site-packages inside some other repository

        def git(*args: str) -> str:
            return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10,
                                  check=True).stdout.strip()

        try:
            if Path(git("rev-parse", "--show-toplevel")).resolve() == repo:
                commit = git("rev-parse", "HEAD")
                dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
        except (OSError, subprocess.SubprocessError):
            commit, dirty = None, None
    return {"package": PACKAGE, "version": version, "git_commit": commit, "git_dirty": dirty}


def code_permalink(code: dict[str, Any]) -> str:
    """A :func:`code_version` as one line, the datasets' ``code_permalink`` (the repository's URL is not known):
    ``"g1-locomanip 0.1.0, git commit <sha>"``, with ``" (with uncommitted changes)"`` when the checkout had them,
    or ``"..., git commit unknown (not a git checkout)"``."""
    text = f"{code['package']} {code['version'] or '(version unknown: not installed)'}"
    if code["git_commit"] is None:
        return f"{text}, git commit unknown (not a git checkout)"
    return f"{text}, git commit {code['git_commit']}" + (" (with uncommitted changes)" if code["git_dirty"] else "")


def _requirements() -> list[str]:
    reqs = []
    for name in ("g1-locomanip", "mujoco", "pin", "proxsuite", "gymnasium", "numpy"):
        try:
            reqs.append(f"{name}=={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            pass
    return reqs


#: the code version of a staged episode that has none (staged before versions were recorded)
_UNRECORDED = "unknown (not recorded when the episode was staged)"


def collection_metadata(env: gym.Env, config: dict[str, Any], seeds: list[int], code: dict[str, Any]) -> dict[str, Any]:
    """The dataset metadata this project adds to Minari's (JSON-ready), read from the ``env`` the episodes were
    collected on (made from ``config``: :func:`env_config`), so the defaults the env filled in are there too:

    * ``action_mode``; ``env_config``: ``{"env_id", "max_episode_steps", "env_kwargs"}`` (``gym.make`` arguments);
    * ``scene_randomization``: the :class:`~g1_locomanip_env.config.SceneRandomization` ranges the reset seed
      draws each scene from, or None (the nominal scene in every episode);
    * ``perturbation``: the :class:`~g1_locomanip_env.config.Perturbation` (heavier object, pushes, friction);
    * ``layout``: the task layout (:data:`~g1_locomanip_env.config.LAYOUT_CHOICES`);
    * ``episode_seeds``: the reset seed of each episode, in dataset order;
    * ``code``: :func:`code_version` of the collecting run.
    """
    u = env.unwrapped
    return {
        "action_mode": u.action_mode,
        "env_config": config,
        "scene_randomization": asdict(u.randomization) if u.randomize_scene else None,
        "perturbation": asdict(u.perturbation),
        "layout": u.layout,
        "episode_seeds": [int(s) for s in seeds],
        "code": code,
    }


def build_dataset(out: Path, dataset_id: str, seeds: list[int], config: dict[str, Any], *,
                  code: dict[str, Any] | None = None) -> Path:
    """The Minari dataset of the staged episodes of ``seeds`` (in that order), built in a hidden directory of
    ``out`` and moved to ``out/<dataset_id>`` (replacing an older one). Returns its directory.

    ``code``: the collecting run's :func:`code_version` (default: the present one), the dataset's
    ``code_permalink``; when staged episodes were collected by other code versions (a resumed run after a new
    commit), it says so, and each episode's metadata ``code_version`` tells which. The metadata is in the module
    docstring.
    """
    import minari
    from minari.data_collector import EpisodeBuffer

    staging = out / STAGING_DIR
    code = code_version() if code is None else code
    metas = [read_meta(staged_path(staging, seed)) for seed in seeds]
    for seed, meta in zip(seeds, metas, strict=True):
        if meta["config"] != config or meta["seed"] != seed:
            raise CollectError(f"{staged_path(staging, seed)} holds seed {meta['seed']} collected with "
                               f"{json.dumps(meta['config'])}; expected seed {seed} with {json.dumps(config)}")
    permalink = code_permalink(code)
    versions = {m.get("code_version", _UNRECORDED) for m in metas}
    if versions != {permalink}:
        permalink += (f"; its {len(seeds)} episodes were collected by {len(versions)} code version(s) "
                      f"(episode metadata code_version): {', '.join(sorted(versions))}")
    # NOTE: absolute: Minari (0.5.4) sizes a dataset by joining its root with the paths its glob of that root
    # returns, which for a relative root doubles it (--out demos: "demos/.build/.../demos/.build/...": not found)
    build_root = out.resolve() / f".build-{os.getpid()}"
    shutil.rmtree(build_root, ignore_errors=True)
    kwargs = config["env_kwargs"]
    description = (
        f"Scripted-expert demonstrations of {config['env_id']} (Unitree G1 loco-manipulation: walk to a table, "
        f"grasp a box, carry it, place it), action_mode={kwargs['action_mode']!r}, "
        f"{'randomised scenes (reset seed = episode seed)' if kwargs['randomize_scene'] else 'nominal scene'}, "
        f"seeds {seeds[0]}..{seeds[-1]}, max_episode_steps={config['max_episode_steps']}. Infos have T+1 entries "
        f"(reset's first); string infos (phase, qp_status, qp_fallback) are UTF-8 strings. "
        f"Collected by scripts/collect_demos.py ({code_permalink(code)}). Metadata keys action_mode, env_config, "
        f"scene_randomization, perturbation, layout, episode_seeds and code say how; episode metadata: seed, "
        f"success, final_phase, terminated, truncated, steps, episode_return, code_version, scene (JSON of the "
        f"episode's SceneConfig), object_mass_kg."
    )
    episode_metadata = [
        {"success": bool(m["success"]), "final_phase": str(m["final_phase"]), "terminated": bool(m["terminated"]),
         "truncated": bool(m["truncated"]), "steps": int(m["steps"]), "episode_return": float(m["return"]),
         "code_version": str(m.get("code_version", _UNRECORDED)),
         # the scene, to filter episodes by (JSON of SceneConfig; staged before scenes were recorded: "unknown")
         "scene": str(m.get("scene", "unknown")), "object_mass_kg": float(m.get("object_mass_kg", float("nan")))}
        for m in metas
    ]

    def buffers() -> Iterator[EpisodeBuffer]:
        for i, seed in enumerate(seeds):
            arrays, infos, meta = read_episode(staged_path(staging, seed))
            if meta != metas[i]:
                raise CollectError(f"{staged_path(staging, seed)} changed while the dataset was built")
            yield EpisodeBuffer(
                id=i, seed=seed, observations=arrays["observations"], actions=arrays["actions"],
                rewards=arrays["rewards"], terminations=arrays["terminations"], truncations=arrays["truncations"],
                infos={k: (v.tolist() if v.dtype.kind == "U" else v) for k, v in infos.items()},
            )

    try:
        with _minari_root(build_root):
            env = _make_env(config)
            try:
                with warnings.catch_warnings():
                    # Minari asks for an e-mail but does not need one; the project has no shared contact address
                    # and a dataset carries no personal data (DATASET_AUTHOR is the project)
                    warnings.filterwarnings("ignore", message=r"`author_email` is set to None")
                    dataset = minari.create_dataset_from_buffers(
                        dataset_id, buffer=[], env=env, eval_env=env.spec, algorithm_name=ALGORITHM,
                        author=DATASET_AUTHOR, code_permalink=permalink, description=description,
                        data_format="hdf5", requirements=_requirements(),
                    )
                extra = collection_metadata(env, config, seeds, code)
            finally:
                env.close()
            dataset.storage.update_metadata(extra)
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
    config = env_config(request.action_mode, request.nominal, request.max_steps, request.env_id)
    code = code_version()  # at collection time: the dataset's code_permalink and each new episode's code_version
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
                jobs = [(s, config, str(staged_path(staging, s)), code_permalink(code)) for s in missing]
                try:
                    run_parallel(_collect_job, jobs, workers=workers, on_result=on_result, desc="episodes",
                                 unit="ep", label=lambda job: f"seed {job[0]}", already_done=len(done),
                                 progress=progress, backend=request.backend)
                finally:
                    _close_worker_env()
            collect_wall = time.perf_counter() - t_collect
            t_build = time.perf_counter()
            path = build_dataset(out, request.dataset_id, seeds, config, code=code)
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
        "code": code,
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
        "backend": request.backend,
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

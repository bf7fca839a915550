"""Collect scripted-expert demonstrations of ``G1LocoManip-v0`` into a Minari dataset, in parallel processes.

    python scripts/collect_demos.py --episodes 100 --workers 2 --seed 0 --out out/demos --json out/demos.json
    python scripts/collect_demos.py --episodes 2 --action-mode task --nominal --max-steps 50 --out /tmp/demos

Episode i is ``reset(seed=S + i)`` (the scene drawn from that seed; ``--nominal``: the nominal scene in every
episode), then ``ScriptedExpert`` until the episode ends: terminated on success, a fall or a drop; truncated by the
3000-step TimeLimit, or by ``--max-steps`` (the env is made with ``max_episode_steps`` set to it). Each worker is
one process (one core: OMP_NUM_THREADS=1) that keeps its env across episodes.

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
  t): ``expert_action`` (T+1, 7) float32 (the expert's command as a task-mode action), the QP diagnostics
  (``qp_status``, ``qp_iterations``, ``qp_failures``, ``qp_failures_total``, ``qp_fallback``; and ``qp_solve_ms``,
  ``qp_solve_ms_max``: the env is made with ``qp_timing=True`` where it has that argument, so these wall-clock
  times differ from run to run), ``phase``, ``phase_index``, ``reward_*``, ...
* Strings: the string infos (``phase``, ``qp_status``, ``qp_fallback``) are stored as they are, as HDF5 UTF-8
  strings; Minari reads them back as object arrays of ``bytes``: ``ep.infos["phase"].astype(str)`` decodes them.
  ``phase_index`` is the same phase as an int (``controllers.expert.Phase``).
* Episode metadata (``next(ds.storage.get_episode_metadata([i]))``): ``seed``, ``success``, ``final_phase``,
  ``terminated``.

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

Exit code 0 when the dataset was written (whether or not the expert succeeded), 130 on Ctrl-C, non-zero on an
error.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import inspect
import json
import multiprocessing as mp
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from g1_locomanip_env import ACTION_MODES, ENV_ID, G1LocoManipEnv, ScriptedExpert

DEFAULT_DATASET_ID = "g1/locomanip-expert-v0"
STAGING_DIR = "episodes"
#: version of the staged-episode file layout (bump on an incompatible change)
STAGING_FORMAT = 1
#: a worker reports its step count to the progress bar every this many steps
PROGRESS_EVERY = 25
ALGORITHM = "ScriptedExpert (g1_locomanip_env.scripted): state machine + gait + whole-body QP, privileged"


class CollectError(Exception):
    """A problem with the request or the output directory, reported without a traceback."""


# ---------------------------------------------------------------------------------------------------- episodes
def env_config(action_mode: str, nominal: bool, max_steps: int | None) -> dict[str, Any]:
    """How the env is made: ``gym.make(env_id, max_episode_steps=..., **env_kwargs)`` (JSON, stored per episode)."""
    kwargs: dict[str, Any] = {"action_mode": action_mode, "randomize_scene": not nominal}
    if "qp_timing" in inspect.signature(G1LocoManipEnv.__init__).parameters:
        kwargs["qp_timing"] = True  # qp_solve_ms / qp_solve_ms_max in the infos
    max_episode_steps = max_steps if max_steps is not None else gym.spec(ENV_ID).max_episode_steps
    return {"env_id": ENV_ID, "max_episode_steps": max_episode_steps, "env_kwargs": kwargs}


def make_env(config: dict[str, Any]) -> gym.Env:
    return gym.make(config["env_id"], max_episode_steps=config["max_episode_steps"], **config["env_kwargs"])


def _stack(values: list[Any]) -> np.ndarray:
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=str)
    if all(isinstance(v, np.ndarray) for v in values):
        return np.stack(values)
    return np.asarray(values)


def run_episode(
    env: gym.Env, expert: ScriptedExpert, seed: int, progress: Callable[[int], None] | None = None
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One expert episode from ``reset(seed=seed)``: its arrays (``infos/<key>`` for the infos) and a summary."""
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
    infos: dict[str, list[Any]] = {k: [v] for k, v in info.items()}
    unreported = 0
    while True:
        action = expert.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        if info.keys() != infos.keys():
            raise RuntimeError(f"seed {seed}, step {len(actions)}: the info keys changed from {sorted(infos)} to "
                               f"{sorted(info)}; the dataset needs the same keys every step")
        observations.append(obs)
        actions.append(action)
        rewards.append(reward)
        terminations.append(terminated)
        truncations.append(truncated)
        for k, v in info.items():
            infos[k].append(v)
        unreported += 1
        if progress is not None and unreported >= PROGRESS_EVERY:
            progress(unreported)
            unreported = 0
        if terminated or truncated:
            break
    if progress is not None and unreported:
        progress(unreported)
    arrays = {
        "observations": np.stack(observations).astype(env.observation_space.dtype, copy=False),
        "actions": np.stack(actions).astype(env.action_space.dtype, copy=False),
        "rewards": np.asarray(rewards, dtype=np.float64),
        "terminations": np.asarray(terminations, dtype=bool),
        "truncations": np.asarray(truncations, dtype=bool),
        **{f"infos/{k}": _stack(v) for k, v in infos.items()},
    }
    summary = {
        "seed": int(seed),
        "steps": len(actions),
        "success": bool(info["success"]),
        "final_phase": str(info["phase"]),
        "terminated": bool(terminations[-1]),
        "truncated": bool(truncations[-1]),
        "return": float(np.sum(arrays["rewards"])),
        "wall_s": time.perf_counter() - t0,
    }
    return arrays, summary


def staged_path(staging: Path, seed: int) -> Path:
    return staging / f"seed_{seed:06d}.npz"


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
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta"]))


def read_episode(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any]]:
    """``(arrays, infos, meta)`` of a staged episode."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        arrays = {k: z[k] for k in z.files if k != "meta" and not k.startswith("infos/")}
        infos = {k.removeprefix("infos/"): z[k] for k in z.files if k.startswith("infos/")}
    return arrays, infos, meta


# ---------------------------------------------------------------------------------------------------- workers
_WORKER: dict[str, Any] = {}


def _collect_one(job: tuple[int, dict[str, Any], str], progress: Callable[[int], None] | None = None) -> dict:
    """In a worker: run the episode of ``seed`` (on the worker's env, made once per config) and stage it."""
    seed, config, path = job
    key = json.dumps(config, sort_keys=True)
    if _WORKER.get("key") != key:
        if "env" in _WORKER:
            _WORKER["env"].close()
        env = make_env(config)
        _WORKER.update(key=key, env=env, expert=ScriptedExpert(env))
    arrays, summary = run_episode(_WORKER["env"], _WORKER["expert"], seed, progress=progress)
    write_episode(Path(path), arrays, {"format": STAGING_FORMAT, "config": config, **summary})
    return summary


def _worker_main(tasks: Any, results: Any) -> None:
    """A worker process: jobs from ``tasks`` until ``None``; messages ``("start", seed, pid)``, ``("steps", n)``,
    ``("done", seed, summary)``, ``("error", seed, traceback)`` to ``results``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C belongs to the parent, which terminates the workers
    os.environ["OMP_NUM_THREADS"] = "1"
    while (job := tasks.get()) is not None:
        seed = job[0]
        results.put(("start", seed, os.getpid()))
        try:
            summary = _collect_one(job, progress=lambda n: results.put(("steps", n)))
        except Exception:
            results.put(("error", seed, traceback.format_exc()))
            return
        results.put(("done", seed, summary))


@contextmanager
def _spawn_settings() -> Iterator[None]:
    """While the workers start: OMP_NUM_THREADS=1 for them (set before they import numpy) and SIGINT ignored (they
    inherit SIG_IGN, so Python installs no Ctrl-C handler in them: Ctrl-C in a terminal reaches the parent only)."""
    old_omp = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    in_main = threading.current_thread() is threading.main_thread()
    old_sigint = signal.signal(signal.SIGINT, signal.SIG_IGN) if in_main else None
    try:
        yield
    finally:
        if in_main:
            signal.signal(signal.SIGINT, old_sigint)
        if old_omp is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = old_omp


def collect(jobs: list[tuple[int, dict[str, Any], str]], workers: int, on_steps: Callable[[int], None],
            on_episode: Callable[[dict[str, Any]], None]) -> None:
    """Run ``jobs`` (seed, config, staged path) on ``workers`` spawned processes. On any exception (Ctrl-C's
    KeyboardInterrupt, a worker's error, a worker that died) the workers are terminated before it propagates, so
    none of them writes afterwards; their episodes in progress are lost, the staged ones stay."""
    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    tasks.cancel_join_thread()  # unsent jobs are dropped when interrupted
    for job in jobs:
        tasks.put(job)
    for _ in range(workers):
        tasks.put(None)
    procs = [ctx.Process(target=_worker_main, args=(tasks, results), name=f"collect_demos-{i}", daemon=True)
             for i in range(workers)]
    running: dict[int, int] = {}  # pid -> seed
    remaining = len(jobs)
    finished = False
    try:
        with _spawn_settings():
            for p in procs:
                p.start()
        while remaining:
            try:
                kind, *msg = results.get(timeout=0.2)
            except queue.Empty:
                kind, msg = None, []
            if kind == "steps":
                on_steps(msg[0])
            elif kind == "start":
                running[msg[1]] = msg[0]
            elif kind == "done":
                remaining -= 1
                on_episode(msg[1])
            elif kind == "error":
                raise RuntimeError(f"seed {msg[0]} failed in a worker:\n{msg[1]}")
            for p in procs:
                if p.exitcode not in (None, 0):  # killed (out of memory, a signal) or crashed
                    seed = running.get(p.pid)
                    raise RuntimeError(f"worker {p.name} (pid {p.pid}) died with exit code {p.exitcode}"
                                       + (f" while collecting seed {seed}" if seed is not None else ""))
            if kind is None and not any(p.is_alive() for p in procs):
                raise RuntimeError(f"the workers exited with {remaining} episodes not collected")
        finished = True
    finally:
        if not finished:
            for p in procs:
                if p.is_alive():
                    p.terminate()
        for p in procs:
            if p.pid is not None:
                p.join()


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
            env = make_env(config)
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


# ---------------------------------------------------------------------------------------------------- command line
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


def _positive(flag: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a positive integer (1, 2, ...), got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{flag} must be a positive integer (1, 2, ...), got {value}")
        return value

    return parse


def _non_negative(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be a non-negative integer (0, 1, ...), got {text!r}")
    return value


def _dataset_id(text: str) -> str:
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(text)
    except (ValueError, TypeError):
        raise argparse.ArgumentTypeError(
            f"--dataset-id must look like [namespace/]name-vN (e.g. {DEFAULT_DATASET_ID}), got {text!r}"
        ) from None
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=_positive("--episodes"), required=True, help="episodes to collect (>= 1)")
    parser.add_argument("--workers", type=_positive("--workers"), default=2,
                        help="parallel processes, one core each (>= 1; default 2)")
    parser.add_argument("--seed", type=_non_negative, default=0, help="episode i uses reset seed SEED + i (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (a Minari datasets root)")
    parser.add_argument("--action-mode", choices=list(ACTION_MODES), default="residual",
                        help="the env's action mode (default residual)")
    parser.add_argument("--dataset-id", type=_dataset_id, default=DEFAULT_DATASET_ID,
                        help=f"Minari dataset id, [namespace/]name-vN (default {DEFAULT_DATASET_ID})")
    parser.add_argument("--nominal", action="store_true", help="the nominal scene in every episode (no randomisation)")
    parser.add_argument("--max-steps", type=_positive("--max-steps"), default=None,
                        help="cut episodes after this many steps (truncated; default: the env's 3000-step limit)")
    parser.add_argument("--json", type=Path, default=None, help="write the summary here")
    args = parser.parse_args(argv)
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out must be a directory, {args.out} is a file")
    if args.workers > (os.cpu_count() or 1):
        print(f"note: --workers {args.workers} > {os.cpu_count()} cores: workers will share cores", file=sys.stderr)

    t_start = time.perf_counter()
    out = args.out
    staging = out / STAGING_DIR
    staging.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seed, args.seed + args.episodes))
    config = env_config(args.action_mode, args.nominal, args.max_steps)
    interrupted = False
    try:
        with _locked(out):
            _clean_temporaries(out)
            try:
                done = _staged(staging, seeds, config)
                resumed = len(done)
                missing = [s for s in seeds if s not in done]
                workers = min(args.workers, len(missing))
                if done:
                    print(f"resuming: {len(done)} of {len(seeds)} episodes already staged in {staging}")
                collected: list[dict[str, Any]] = []
                t_collect = time.perf_counter()
                if missing:
                    episode_bar = tqdm(total=len(seeds), initial=len(done), desc="episodes", unit="ep", position=0)
                    step_bar = tqdm(desc="steps", unit="step", position=1)

                    def on_episode(summary: dict[str, Any]) -> None:
                        done[summary["seed"]] = summary
                        collected.append(summary)
                        end = "success" if summary["success"] else f"no success ({summary['final_phase']})"
                        episode_bar.write(f"seed {summary['seed']}: {end}, {summary['steps']} steps, "
                                          f"{summary['wall_s']:.1f} s")
                        episode_bar.update(1)

                    try:
                        jobs = [(s, config, str(staged_path(staging, s))) for s in missing]
                        collect(jobs, workers, step_bar.update, on_episode)
                    finally:
                        step_bar.close()
                        episode_bar.close()
                collect_wall = time.perf_counter() - t_collect
                t_build = time.perf_counter()
                path = build_dataset(out, args.dataset_id, seeds, config)
                build_wall = time.perf_counter() - t_build
            finally:
                _clean_temporaries(out)
    except KeyboardInterrupt:
        interrupted = True
    except CollectError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if interrupted:
        n = sum(staged_path(staging, s).exists() for s in seeds)
        print(f"\ninterrupted: {n} of {len(seeds)} episodes are staged in {staging}; no dataset was built. "
              "Run the same command again to collect the rest and build it.", file=sys.stderr)
        return 130

    wall = time.perf_counter() - t_start
    summaries = [done[s] for s in seeds]
    steps = sum(s["steps"] for s in summaries)
    successes = sum(s["success"] for s in summaries)
    collected_steps = sum(s["steps"] for s in collected)
    others = sorted({p.name for p in staging.glob("seed_*.npz")} - {staged_path(staging, s).name for s in seeds})
    summary = {
        "dataset_id": args.dataset_id,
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
    rate = f", {summary['steps_per_s']:.0f} steps/s" if collected else ""
    print(f"\n{len(seeds)} episodes ({len(collected)} collected now, {resumed} resumed), {steps} steps, "
          f"success {successes}/{len(seeds)} = {100 * successes / len(seeds):.0f}%, wall {wall:.1f} s "
          f"(collect {collect_wall:.1f} s, {workers} worker{'s' if workers != 1 else ''}{rate}; "
          f"build {build_wall:.1f} s)")
    if others:
        print(f"note: {len(others)} other staged episodes in {staging} are not in this dataset")
    print(f"dataset {args.dataset_id}: {path}\nload it with:\n"
          f"    MINARI_DATASETS_PATH={out} python -c \"import minari; ds = minari.load_dataset('{args.dataset_id}')\"\n"
          f"    or minari.MinariDataset('{path / 'data'}')")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""g1_locomanip_env.demos (behind scripts/collect_demos.py): scripted-expert episodes into a Minari dataset, in
parallel workers, resumable after an interruption. Tiny collections (a few 15-step episodes) so the whole file
stays fast."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest

from controllers.expert import Phase
from g1_locomanip_env import ENV_ID, Perturbation, SceneRandomization
from g1_locomanip_env.demos import (
    DATASET_AUTHOR,
    DEFAULT_DATASET_ID,
    CollectError,
    CollectRequest,
    build_dataset,
    code_permalink,
    code_version,
    collect,
    env_config,
    read_episode,
    write_episode,
)

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "collect_demos.py"
DATASET_ID = DEFAULT_DATASET_ID
MAX_STEPS = 15
SEED = 3
REWARD_TERMS = ("approach", "grasp", "lift", "carry", "place", "success", "fall", "drop", "effort")
TIMING = ("qp_solve_ms", "qp_solve_ms_max")  # wall-clock: differ between runs


def _collect(out: Path, episodes: int = 2, workers: int = 1, max_steps: int = MAX_STEPS, **request) -> dict:
    return collect(CollectRequest(out=out, episodes=episodes, seed=SEED, max_steps=max_steps, workers=workers,
                                  **request), progress=False)


def _dataset(out: Path) -> minari.MinariDataset:
    return minari.MinariDataset(out / DATASET_ID / "data")


def _seeds(ds: minari.MinariDataset) -> list[int]:
    return [m["seed"] for m in ds.storage.get_episode_metadata(range(ds.total_episodes))]


def _assert_same_episodes(ds_a, ds_b, exact=True, skip=()):
    """Same episodes; floats bitwise equal (exact) or to 1e-9."""
    assert ds_a.total_episodes == ds_b.total_episodes and _seeds(ds_a) == _seeds(ds_b)

    def same(x, y):
        if exact or not np.issubdtype(x.dtype, np.floating):
            np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)

    for a, b in zip(ds_a.iterate_episodes(), ds_b.iterate_episodes(), strict=True):
        for field in ("observations", "actions", "rewards", "terminations", "truncations"):
            same(getattr(a, field), getattr(b, field))
        assert a.infos.keys() == b.infos.keys()
        for key in a.infos.keys() - set(skip):
            same(a.infos[key], b.infos[key])


@pytest.fixture(scope="module")
def residual(tmp_path_factory):
    """Seeds 3 and 4 in residual mode, cut at 15 steps, one worker (this process)."""
    out = tmp_path_factory.mktemp("demos") / "residual"
    return out, _collect(out)


def test_round_trip(residual, monkeypatch):
    out, summary = residual
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    ds = minari.load_dataset(DATASET_ID)
    assert ds.total_episodes == 2 and ds.total_steps == 2 * MAX_STEPS and _seeds(ds) == [SEED, SEED + 1]
    assert summary["episodes"] == 2 and summary["steps"] == 2 * MAX_STEPS and summary["collected_episodes"] == 2
    assert summary["dataset_path"] == str(out / DATASET_ID) and summary["workers"] == 1
    assert {"successes", "success_rate", "wall_s", "steps_per_s", "episodes_per_s"} <= set(summary)
    assert not list((out / "episodes").glob("*.tmp")) and not list(out.glob(".build-*"))

    spec = ds.env_spec
    assert spec.id == ENV_ID and spec.max_episode_steps == MAX_STEPS
    assert spec.kwargs["action_mode"] == "residual" and spec.kwargs["randomize_scene"] is True
    env = gym.make(ENV_ID, action_mode="residual", randomize_scene=True)
    assert ds.observation_space == env.observation_space and ds.action_space == env.action_space
    first_obs, _ = env.reset(seed=SEED)

    for i, ep in enumerate(ds.iterate_episodes()):
        T = MAX_STEPS
        assert ep.observations.shape == (T + 1, 88) and ep.observations.dtype == np.float32
        assert ep.actions.shape == (T, 9) and ep.actions.dtype == np.float32
        assert ep.rewards.shape == (T,) and ep.rewards.dtype == np.float64
        assert ep.terminations.dtype == bool and ep.truncations.dtype == bool
        np.testing.assert_array_equal(ep.actions, 0.0)  # residual mode: the expert is the zero action
        assert not ep.terminations.any() and ep.truncations[-1] and not ep.truncations[:-1].any()  # cut at 15
        if i == 0:
            np.testing.assert_array_equal(ep.observations[0], first_obs)  # episode 0 is reset(seed=SEED)

        infos = ep.infos
        assert all(len(v) == T + 1 for v in infos.values())  # reset's info, then one per step
        terms = sum(infos[f"reward_{t}"][1:] for t in REWARD_TERMS)
        np.testing.assert_allclose(ep.rewards, terms, rtol=0, atol=1e-12)
        assert infos["expert_action"].shape == (T + 1, 7) and infos["expert_action"].dtype == np.float32
        assert infos["qp_solve_ms"].dtype == np.float64 and (infos["qp_solve_ms"][1:] > 0).all()
        assert (infos["qp_solve_ms_max"] >= infos["qp_solve_ms"]).all()
        assert {"qp_status", "qp_failures", "qp_failures_total", "qp_fallback"} <= infos.keys()
        phases = infos["phase"].astype(str)  # HDF5 strings come back as bytes
        assert [Phase(k).name for k in infos["phase_index"]] == phases.tolist()
        assert "none" not in infos["qp_status"][1:].astype(str)  # a QP ran in every step
        np.testing.assert_allclose(infos["time_s"], 0.02 * np.arange(T + 1), atol=1e-9)
    meta = list(ds.storage.get_episode_metadata([0, 1]))
    assert [bool(m["success"]) for m in meta] == [False, False] and meta[0]["final_phase"] == phases[-1]
    # the scenes, to filter by: each episode's own, as the env drew it from its seed
    for m, seed in zip(meta, (SEED, SEED + 1), strict=True):
        env.reset(seed=seed)
        scene = env.unwrapped.scene_config
        assert json.loads(m["scene"]) == _json(asdict(scene)) and m["object_mass_kg"] == scene.object_mass_kg


def _json(value):
    return json.loads(json.dumps(value))


def _git_head() -> str | None:
    try:
        return subprocess.run(["git", "-C", str(SCRIPT.parents[1]), "rev-parse", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def test_dataset_metadata_says_who_what_and_how(residual, monkeypatch):
    """Author (the project), code reference, env spec with its kwargs, action mode, randomisation and
    perturbation settings, and per-episode seed, success and length: what ``minari show`` / ``list`` print."""
    out, summary = residual
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    ds = minari.load_dataset(DATASET_ID)
    md = ds.storage.metadata
    assert md["author"] == {DATASET_AUTHOR} == {"g1-locomanip contributors"} and "author_email" not in md
    from minari.utils import get_dataset_spec_dict

    shown = get_dataset_spec_dict(md)  # the table of `minari show`
    assert shown["Author"] == "g1-locomanip contributors" and shown["Algorithm"].startswith("ScriptedExpert")
    assert minari.list_local_datasets()[DATASET_ID]["author"] == [DATASET_AUTHOR]
    cli = shutil.which("minari", path=str(Path(sys.executable).parent))
    if cli is not None:  # `minari list local` prints the author, not "Unknown"
        listed = subprocess.run([cli, "list", "local"], capture_output=True, text=True, timeout=60,
                                env={**os.environ, "COLUMNS": "200"})
        assert listed.returncode == 0 and DATASET_AUTHOR in listed.stdout and "Unknown" not in listed.stdout

    # the code: package, version and the commit checked out when the episodes were collected
    import importlib.metadata

    code = summary["code"]
    assert code["package"] == "g1-locomanip" and code["version"] == importlib.metadata.version("g1-locomanip")
    assert code["git_commit"] == _git_head() and md["code"] == code
    assert md["code_permalink"] == code_permalink(code)
    assert md["code_permalink"].startswith(f"g1-locomanip {code['version']}, git commit ")
    if code["git_commit"] is not None:
        assert code["git_commit"] in md["code_permalink"] and len(code["git_commit"]) == 40
    assert code_permalink(code) in md["description"] and ENV_ID in md["description"]

    # how the env was made: Minari's spec with the kwargs, and the settings behind the defaults
    spec = json.loads(md["env_spec"])
    assert spec["id"] == ENV_ID and spec["max_episode_steps"] == MAX_STEPS
    assert spec["kwargs"] == {"action_mode": "residual", "randomize_scene": True, "qp_timing": True}
    assert md["env_config"] == env_config("residual", False, MAX_STEPS) and md["action_mode"] == "residual"
    assert md["scene_randomization"] == _json(asdict(SceneRandomization()))
    assert md["scene_randomization"]["object_mass_kg"] == [0.3, 1.0]
    assert md["perturbation"] == _json(asdict(Perturbation())) and md["layout"] == "side"
    assert md["episode_seeds"] == [SEED, SEED + 1]

    episodes = list(ds.storage.get_episode_metadata(range(ds.total_episodes)))
    assert [m["seed"] for m in episodes] == [SEED, SEED + 1]
    for m, ep, detail in zip(episodes, ds.iterate_episodes(), summary["episodes_detail"], strict=True):
        assert not m["success"] and not m["terminated"] and m["truncated"] and m["steps"] == MAX_STEPS
        assert m["episode_return"] == pytest.approx(float(ep.rewards.sum()), abs=1e-9)
        assert m["episode_return"] == detail["return"] and m["final_phase"] == detail["final_phase"]
        assert m["code_version"] == md["code_permalink"] == detail["code_version"]


def test_no_unknown_author_warning_and_mixed_code_versions_are_named(residual, tmp_path):
    """Building gives Minari no reason to warn about a missing author or permalink; a dataset whose staged
    episodes come from two code versions says so, and each episode names its own."""
    out = tmp_path / "mixed"
    shutil.copytree(residual[0] / "episodes", out / "episodes")
    path = out / "episodes" / f"seed_{SEED + 1:06d}.npz"
    arrays, infos, meta = read_episode(path)
    write_episode(path, {**arrays, **{f"infos/{k}": v for k, v in infos.items()}},
                  {**meta, "code_version": "g1-locomanip 0.0.1, git commit 0123abc"})
    config = env_config("residual", False, MAX_STEPS)
    code = {"package": "g1-locomanip", "version": "0.1.0", "git_commit": None, "git_dirty": None}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built = build_dataset(out, DATASET_ID, [SEED, SEED + 1], config, code=code)
    assert not [w for w in caught if "is set to None" in str(w.message)], [str(w.message) for w in caught]
    ds = minari.MinariDataset(built / "data")
    md = ds.storage.metadata
    assert md["code_permalink"].startswith("g1-locomanip 0.1.0, git commit unknown (not a git checkout); its 2 "
                                           "episodes were collected by 2 code version(s)")
    assert "g1-locomanip 0.0.1, git commit 0123abc" in md["code_permalink"] and md["code"] == code
    versions = [m["code_version"] for m in ds.storage.get_episode_metadata([0, 1])]
    assert versions == [code_permalink(residual[1]["code"]), "g1-locomanip 0.0.1, git commit 0123abc"]

    # a staged episode of another config is refused before anything is built
    write_episode(path, {**arrays, **{f"infos/{k}": v for k, v in infos.items()}},
                  {**meta, "config": env_config("task", False, MAX_STEPS)})
    with pytest.raises(CollectError, match=r"seed_000004.npz holds seed 4 collected with .*\"task\""):
        build_dataset(out, DATASET_ID, [SEED, SEED + 1], config, code=code)


def test_code_version_without_git_falls_back(monkeypatch):
    import g1_locomanip_env.demos as demos

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(demos.subprocess, "run", no_git)
    code = code_version()
    assert code["git_commit"] is None and code["git_dirty"] is None and code["package"] == "g1-locomanip"
    assert code_permalink(code) == f"g1-locomanip {code['version']}, git commit unknown (not a git checkout)"
    assert code_permalink({**code, "version": None}).startswith("g1-locomanip (version unknown: not installed)")
    dirty = {**code, "git_commit": "f" * 40, "git_dirty": True}
    assert code_permalink(dirty) == f"g1-locomanip {code['version']}, git commit {'f' * 40} (with uncommitted changes)"


def test_two_workers_collect_the_same_episodes(residual, tmp_path):
    """Two worker processes, each with a fresh env, give bit for bit the episodes of this process reusing its env
    (but for the wall-clock QP times)."""
    summary = _collect(tmp_path / "two", workers=2)
    assert summary["workers"] == 2 and summary["collected_episodes"] == 2
    _assert_same_episodes(_dataset(residual[0]), _dataset(tmp_path / "two"), skip=TIMING)
    strip = lambda s: [{k: v for k, v in e.items() if k != "wall_s"} for e in s["episodes_detail"]]  # noqa: E731
    assert strip(summary) == strip(residual[1])


def test_ray_collects_the_same_dataset(residual, ray_local, tmp_path):
    """Ray tasks (a local instance of 2 CPUs) give bit for bit the episodes of this process."""
    summary = _collect(tmp_path / "ray", workers=2, backend="ray")
    assert summary["backend"] == "ray" and summary["collected_episodes"] == 2
    _assert_same_episodes(_dataset(residual[0]), _dataset(tmp_path / "ray"), skip=TIMING)
    strip = lambda s: [{k: v for k, v in e.items() if k != "wall_s"} for e in s["episodes_detail"]]  # noqa: E731
    assert strip(summary) == strip(residual[1])


def test_task_mode_actions_are_the_experts_commands(tmp_path):
    _collect(tmp_path / "task", action_mode="task", nominal=True, episodes=1)
    ds = _dataset(tmp_path / "task")
    assert ds.env_spec.kwargs["action_mode"] == "task" and ds.env_spec.kwargs["randomize_scene"] is False
    md = ds.storage.metadata
    assert md["action_mode"] == "task" and md["scene_randomization"] is None  # --nominal: no randomisation
    ep = ds[0]
    assert ep.actions.shape == (MAX_STEPS, 7) and ep.actions.dtype == np.float32
    # the action of step t is the expert's command at the state of info t (reset's info for t = 0)
    np.testing.assert_array_equal(ep.actions, ep.infos["expert_action"][:-1])


def test_rerun_resumes_and_ignores_leftover_temporaries(residual, tmp_path):
    out = tmp_path / "resume"
    shutil.copytree(residual[0], out)
    staged = out / "episodes"
    first = (staged / f"seed_{SEED:06d}.npz").read_bytes()

    # the same request again: nothing to collect, the same dataset
    summary = _collect(out)
    assert summary["collected_episodes"] == 0 and summary["resumed_episodes"] == 2
    _assert_same_episodes(_dataset(residual[0]), _dataset(out))

    # as after an interruption: one episode missing, half-written temporaries (one of the finished seed)
    (staged / f"seed_{SEED + 1:06d}.npz").unlink()
    (staged / f"seed_{SEED + 1:06d}.npz.4242.tmp").write_bytes(b"PK\x03\x04 partial")
    (staged / f"seed_{SEED:06d}.npz.4243.tmp").write_bytes(b"")
    (out / ".build-4244" / "g1").mkdir(parents=True)
    summary = _collect(out)
    assert summary["collected_episodes"] == 1 and summary["resumed_episodes"] == 1
    assert summary["episodes_detail"][1]["seed"] == SEED + 1
    assert (staged / f"seed_{SEED:06d}.npz").read_bytes() == first
    assert sorted(p.name for p in staged.iterdir()) == [f"seed_{SEED:06d}.npz", f"seed_{SEED + 1:06d}.npz"]
    assert not list(out.glob(".build-*"))
    _assert_same_episodes(_dataset(residual[0]), _dataset(out), exact=False, skip=TIMING)

    # another configuration in the same directory is refused, naming the difference
    with pytest.raises(CollectError, match=r"collected with .*\"action_mode\": \"residual\".* asks for .*\"task\""):
        _collect(out, action_mode="task")
    _assert_same_episodes(_dataset(residual[0]), _dataset(out), exact=False, skip=TIMING)


def test_a_relative_output_directory_builds(residual, tmp_path, monkeypatch):
    """``--out demos`` (relative to the working directory) builds the dataset: Minari 0.5.4 sized a dataset with a
    relative root by a path that doubled it, so the build failed after the whole collection."""
    shutil.copytree(residual[0] / "episodes", tmp_path / "rel" / "episodes")
    monkeypatch.chdir(tmp_path)
    summary = _collect(Path("rel"))
    assert summary["collected_episodes"] == 0 and summary["resumed_episodes"] == 2
    _assert_same_episodes(_dataset(residual[0]), _dataset(tmp_path / "rel"))
    assert not list((tmp_path / "rel").glob(".build-*"))


def _group_exits(pgid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_ctrl_c_keeps_finished_episodes_and_a_rerun_completes(tmp_path):
    """The script in a terminal's process group, two worker processes: Ctrl-C reaches all of them. The script
    starts with SIGINT at its default, as from a terminal: a test run started in the background of a shell without
    job control inherits SIGINT ignored, and Python then never raises KeyboardInterrupt (the run went on to its end)."""
    out = tmp_path / "interrupted"
    args = ["--episodes", "3", "--workers", "2", "--seed", str(SEED), "--max-steps", "60", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *args], start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while not list((out / "episodes").glob("*.npz")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole process group, workers included
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert _group_exits(proc.pid, timeout_s=10)  # the workers are gone too (the resource tracker a moment later)
    assert f"of 3 episodes are staged in {out / 'episodes'}" in err
    staged = sorted((out / "episodes").iterdir())
    assert 1 <= len(staged) <= 2 and all(p.suffix == ".npz" for p in staged)  # no *.tmp
    for path in staged:
        arrays, infos, _ = read_episode(path)
        assert arrays["actions"].shape == (60, 9) and infos["phase"].shape == (61,)
    assert not (out / DATASET_ID).exists()

    summary = _collect(out, episodes=3, max_steps=60)
    assert summary["resumed_episodes"] == len(staged) and summary["collected_episodes"] == 3 - len(staged)
    assert _dataset(out).total_episodes == 3 and _seeds(_dataset(out)) == [SEED, SEED + 1, SEED + 2]


@pytest.mark.parametrize("field, value", [
    ("episodes", 0), ("workers", 0), ("workers", "two"), ("backend", "dask"), ("max_steps", -5), ("seed", -1),
    ("action_mode", "joystick"),
])
def test_a_bad_request_is_a_clear_error(tmp_path, field, value):
    request = {"out": tmp_path / "out", "episodes": 1, field: value}
    with pytest.raises(ValueError, match=f"CollectRequest.{field} must be"):
        CollectRequest(**request)
    assert not (tmp_path / "out").exists()


def test_a_second_run_in_the_same_directory_is_refused(tmp_path):
    import fcntl

    out = tmp_path / "busy"
    out.mkdir()
    with open(out / ".collect_demos.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(CollectError, match="is in use by another collect_demos.py run"):
            _collect(out, episodes=1)
    assert not list((out / "episodes").iterdir())

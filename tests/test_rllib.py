"""g1_locomanip_env.rllib (behind scripts/train_rllib.py): residual PPO on RLlib's current API stack. A one-iteration
smoke run with one env runner (checkpoint, curve, the checkpoint evaluated like any policy), the policy's start at
the expert (zero residual), the env runners' seed streams, and the config's checks. Skipped where RLlib is not
installed (CI runs this file in a second venv with the ``rllib`` extra, at RLlib's pinned Gymnasium)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")
gym = pytest.importorskip("gymnasium")

from g1_locomanip_env.evaluation import EvalConfig, evaluate  # noqa: E402
from g1_locomanip_env.policies import PolicySpec, is_rllib_checkpoint, policy_spec, resolve_policy  # noqa: E402
from g1_locomanip_env.rllib import (  # noqa: E402
    RUNNER_SEED_STRIDE,
    RllibConfig,
    act_deterministic,
    build_algorithm,
    env_creator,
    load_rl_module,
)

ROOT = Path(__file__).resolve().parents[1]
TINY = {"iterations": 1, "num_env_runners": 1, "rollout_fragment_length": 40, "train_batch_size": 40,
        "minibatch_size": 20, "num_epochs": 1, "max_episode_steps": 20}


class _Context(dict):
    """What RLlib passes an env creator: the env config dict with the runner's indices as attributes."""

    def __init__(self, config, worker_index, vector_index=0):
        super().__init__(config)
        self.worker_index, self.vector_index = worker_index, vector_index


@pytest.fixture(scope="module")
def trained(tmp_path_factory, ray_local):
    """scripts/train_rllib.py for one iteration of 40 steps on one env runner."""
    out = tmp_path_factory.mktemp("rllib") / "run"
    args = [f"--{k.replace('_', '-')}={v}" for k, v in TINY.items()]
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "train_rllib.py"), "--out", str(out), *args,
                           "--ray-address", ray_local.get_runtime_context().gcs_address], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_a_smoke_run_writes_a_checkpoint_and_its_curve(trained):
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["iterations"] == 1 and summary["config"]["num_env_runners"] == 1
    (row,) = summary["curve"]
    assert row["iteration"] == 1 and row["env_steps"] >= TINY["train_batch_size"] and row["wall_s"] > 0
    assert is_rllib_checkpoint(trained / "checkpoint")
    assert resolve_policy(str(trained)) == str(trained / "checkpoint")  # the run's directory names it too


def test_the_checkpoint_is_evaluated_like_any_policy(trained):
    spec = policy_spec(str(trained))
    assert spec == PolicySpec(kind="rllib", path=str(trained / "checkpoint"))
    episodes = evaluate({"rllib": spec}, [3], EvalConfig(max_steps=10), workers=1, progress=False)
    (record,) = episodes["rllib"]
    assert record["length"] == 10 and not record["fell"] and record["qp_failures"] == 0
    with pytest.raises(ValueError, match=r"acts in \(9,\) from \(88,\); the env in 'task' mode needs \(7,\)"):
        policy_spec(str(trained), action_mode="task")


def test_the_policy_starts_as_the_expert(ray_local):
    """Before any update: the deterministic residual is exactly zero on any observation; the std is init_std."""
    config = RllibConfig(num_env_runners=0, init_std=0.02, **{k: v for k, v in TINY.items()
                                                             if k not in ("num_env_runners",)})
    algo = build_algorithm(config)
    try:
        module = algo.get_module("default_policy")
        env = env_creator(_Context(config.env_config(), 0))
        rng = np.random.default_rng(0)
        for _ in range(5):
            obs = rng.normal(size=env.observation_space.shape).astype(np.float32) * 3
            a = act_deterministic(module, obs, env.action_space.low, env.action_space.high)
            np.testing.assert_array_equal(a, np.zeros(env.action_space.shape, dtype=np.float32))
        log_std = dict(module.pi.named_parameters())["log_std"].detach().numpy()
        np.testing.assert_allclose(log_std, np.log(0.02), rtol=1e-6)
        env.close()
    finally:
        algo.stop()


def test_each_env_runner_draws_its_own_scenes():
    config = RllibConfig().env_config()
    seeds = {}
    for worker, vector in [(0, 0), (1, 0), (2, 0), (1, 1)]:
        env = env_creator(_Context(config, worker, vector))
        seeds[(worker, vector)] = [env.reset()[1]["scene_seed"] for _ in range(3)]
        env.close()
    again = env_creator(_Context(config, 1, 0))
    assert [again.reset()[1]["scene_seed"] for _ in range(3)] == seeds[(1, 0)]  # reproducible from the index
    again.close()
    streams = [tuple(s) for s in seeds.values()]
    assert len(set(streams)) == len(streams)  # no two slots share a stream
    assert RUNNER_SEED_STRIDE >= 1000


@pytest.mark.parametrize("kwargs, match", [
    ({"iterations": 0}, "iterations must be an integer >= 1"),
    ({"num_env_runners": -1}, "num_env_runners must be an integer >= 0"),
    ({"minibatch_size": 4096}, "minibatch_size .* must be <= train_batch_size"),
    ({"lr": 0.0}, "lr must be finite and > 0"),
    ({"gamma": 1.5}, r"gamma must be in \[0, 1\]"),
    ({"time_limit_minutes": -1.0}, "time_limit_minutes must be > 0 or None"),
    ({"hidden": ()}, "hidden must be positive layer sizes"),
])
def test_bad_config_is_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RllibConfig(**kwargs)


def test_the_script_refuses_bad_flags(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "train_rllib.py"), "--out", str(tmp_path / "o"),
                           "--minibatch-size", "999", "--train-batch-size", "64"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "minibatch_size (999) must be <= train_batch_size (64)" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_loading_a_module_from_a_non_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not an RLlib algorithm checkpoint"):
        load_rl_module(tmp_path)

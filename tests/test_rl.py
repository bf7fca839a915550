"""scripts/train_residual.py, scripts/evaluate.py and g1_locomanip_env.rl, tiny: a PPO run of 128 steps in two
SubprocVecEnv processes, evaluations of a few episodes cut at 20-40 steps."""

import json
import pickle
import sys
from argparse import ArgumentParser
from pathlib import Path

import numpy as np
import pytest

from g1_locomanip_env import Perturbation
from g1_locomanip_env.rl import TRAIN_SEED_LOW, add_perturbation_args, make_env, perturbation_from_args

ROOT = Path(__file__).resolve().parents[1]
# importable by name in this process and in the evaluation workers
sys.path.insert(0, str(ROOT / "scripts"))
import evaluate  # noqa: E402
import train_residual  # noqa: E402

BLOCK_KEYS = {"policy", "episodes", "successes", "success_rate", "success_ci95", "falls", "drops", "mean_return",
              "mean_episode_length", "qp_failures", "per_episode"}
EPISODE_KEYS = {"seed", "success", "return", "length", "fell", "dropped", "qp_failures"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ppo")
    rc = train_residual.main([
        "--total-timesteps", "128", "--n-steps", "32", "--batch-size", "32", "--n-envs", "2", "--seed", "0",
        "--eval-freq", "64", "--eval-episodes", "1", "--eval-max-steps", "20", "--checkpoint-freq", "64",
        "--verbose", "0", "--out", str(out),
    ])
    assert rc == 0
    return out


def _evaluate(tmp_path: Path, *args: str) -> dict:
    out = tmp_path / "eval.json"
    assert evaluate.main([*args, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_train_writes_model_statistics_checkpoints_and_summary(trained):
    assert (trained / "model.zip").is_file() and (trained / "vecnormalize.pkl").is_file()
    assert {p.name for p in (trained / "checkpoints").iterdir()} == {
        "rl_model_64_steps.zip", "rl_model_128_steps.zip",
        "rl_model_vecnormalize_64_steps.pkl", "rl_model_vecnormalize_128_steps.pkl"}
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["algo"] == "ppo" and summary["timesteps"] == 128 and summary["stopped_by"] == "total_timesteps"
    assert summary["wall_time_s"] > 0 and summary["hyperparameters"]["log_std_init"] == -4.0
    assert [e["timesteps"] for e in summary["evaluations"]] == [64, 128]
    final = summary["final_eval"]
    assert final["episodes"] == 1 and final["mean_episode_length"] == 20 and final["success_rate"] == 0.0
    with open(trained / "vecnormalize.pkl", "rb") as f:
        vn = pickle.load(f)
    assert vn.obs_rms.mean.shape == (88,) and vn.obs_rms.count > 100  # statistics of the 128 training steps
    assert evaluate.detect_algo(trained / "model.zip") == "ppo"


def test_evaluate_a_trained_model_and_its_checkpoint(trained, tmp_path):
    checkpoint = trained / "checkpoints" / "rl_model_64_steps.zip"
    assert evaluate.vecnormalize_for(checkpoint) == trained / "checkpoints" / "rl_model_vecnormalize_64_steps.pkl"
    result = _evaluate(tmp_path, "--policy", str(trained), str(checkpoint), "--episodes", "2", "--seed", "3",
                       "--max-steps", "20", "--workers", "2")
    assert result["seeds"] == [3, 4] and result["max_steps"] == 20 and result["action_mode"] == "residual"
    assert list(result["policies"]) == [str(trained / "model.zip"), str(checkpoint)]
    for block in result["policies"].values():
        assert BLOCK_KEYS <= set(block) and block["algo"] == "ppo" and block["vecnormalize"].endswith(".pkl")
        episodes = block["per_episode"]
        assert [e["seed"] for e in episodes] == [3, 4] and all(EPISODE_KEYS <= set(e) for e in episodes)
        assert all(e["length"] == 20 and e["truncated"] and not e["success"] for e in episodes)
        assert block["episodes"] == 2 and block["success_rate"] == 0.0 and block["success_ci95"][0] == 0.0
        assert block["falls"] == sum(e["fell"] for e in episodes)
        assert block["drops"] == sum(e["dropped"] for e in episodes)
        assert block["qp_failures"] == sum(e["qp_failures"] for e in episodes)
        assert block["mean_return"] == pytest.approx(np.mean([e["return"] for e in episodes]))
        assert block["mean_episode_length"] == 20


def test_zero_residual_is_the_expert(tmp_path, capsys):
    result = _evaluate(tmp_path, "--policy", "zero", "expert", "random", "--episodes", "1", "--seed", "1",
                       "--max-steps", "40", "--workers", "2")
    strip = lambda block: [{k: v for k, v in e.items() if k != "wall_time_s"} for e in block["per_episode"]]  # noqa: E731
    zero, expert, rand = (result["policies"][p] for p in ("zero", "expert", "random"))
    assert strip(zero) == strip(expert)
    assert rand["per_episode"][0]["return"] != zero["per_episode"][0]["return"]
    table = capsys.readouterr().out
    assert all(f"\n{p} " in table for p in ("zero", "expert", "random")) and "success [95% CI]" in table


@pytest.mark.parametrize("args, flag", [
    (["--policy", "nonsense"], "--policy"),
    (["--policy", "zero", "--object-mass", "-1"], "--object-mass"),
    (["--policy", "zero", "--friction-scale", "0"], "--friction-scale"),
    (["--policy", "zero", "--push-newtons", "nan"], "--push-newtons"),
    (["--policy", "zero", "--episodes", "0"], "--episodes"),
])
def test_evaluate_bad_input_is_a_clear_error(args, flag, capsys):
    with pytest.raises(SystemExit) as exc:
        evaluate.main(args)
    assert exc.value.code == 2 and flag in capsys.readouterr().err


def test_evaluate_rejects_a_file_that_is_not_a_model(tmp_path, capsys):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(SystemExit) as exc:
        evaluate.main(["--policy", str(bad)])
    assert exc.value.code == 2 and "not a stable-baselines3 model" in capsys.readouterr().err


@pytest.mark.parametrize("args, flag", [
    (["--push-newtons", "-5"], "--push-newtons"),
    (["--n-steps", "30", "--batch-size", "32"], "--batch-size"),
    (["--algo", "td3"], "--algo"),
])
def test_train_bad_input_is_a_clear_error(args, flag, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        train_residual.main([*args, "--out", str(tmp_path / "run")])
    assert exc.value.code == 2 and flag in capsys.readouterr().err and not (tmp_path / "run").exists()


def test_train_stops_at_the_time_limit_and_saves(tmp_path):
    out = tmp_path / "run"
    rc = train_residual.main(["--time-limit-minutes", "0.0001", "--n-envs", "1", "--n-steps", "16", "--batch-size",
                              "16", "--eval-episodes", "0", "--checkpoint-freq", "0", "--verbose", "0",
                              "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert rc == 0 and summary["stopped_by"] == "time_limit" and summary["timesteps"] < 16
    assert (out / "model.zip").is_file() and (out / "vecnormalize.pkl").is_file() and summary["final_eval"] is None


def test_perturbation_flags():
    parser = ArgumentParser()
    add_perturbation_args(parser)
    assert perturbation_from_args(parser.parse_args([])) == Perturbation()
    args = parser.parse_args(["--object-mass", "1.5", "--push-newtons", "30", "--push-every", "3", "--push-seconds",
                              "0.1", "--push-direction", "90", "--friction-scale", "0.5"])
    assert perturbation_from_args(args) == Perturbation(object_mass_kg=1.5, push_n=30.0, push_every_s=3.0, push_s=0.1,
                                                        push_direction_deg=90.0, friction_scale=0.5)


def test_make_env_is_picklable_and_gives_every_episode_a_scene_seed():
    factory = pickle.loads(pickle.dumps(make_env("residual", Perturbation(object_mass_kg=0.8), seeds="consecutive",
                                                 max_episode_steps=3, monitor=False)))
    env = factory()
    assert env.unwrapped.perturbation.object_mass_kg == 0.8 and env.action_space.shape == (9,)
    seeds = [env.reset(seed=5)[1]["scene_seed"], env.reset()[1]["scene_seed"], env.reset()[1]["scene_seed"]]
    assert seeds == [5, 6, 7]
    assert env.unwrapped.scene_config.object_mass_kg == 0.8
    for i in range(3):
        _, _, terminated, truncated, info = env.step(np.zeros(9, dtype=np.float32))
        assert info["is_success"] is False and truncated == (i == 2) and not terminated
    env.close()

    train = make_env("task", seed=11, seeds="random")()  # with stable-baselines3's Monitor
    assert type(train).__name__ == "Monitor" and train.action_space.shape == (7,)
    first = [train.reset()[1]["scene_seed"] for _ in range(3)]
    again = [train.reset(seed=11)[1]["scene_seed"], train.reset()[1]["scene_seed"], train.reset()[1]["scene_seed"]]
    assert first == again and len(set(first)) == 3 and min(first) >= TRAIN_SEED_LOW
    train.close()
    with pytest.raises(ValueError, match="seeds"):
        make_env(seeds="sequential")


def test_sac_trains_and_evaluates(tmp_path):
    out = tmp_path / "sac"
    rc = train_residual.main(["--algo", "sac", "--total-timesteps", "40", "--n-envs", "1", "--batch-size", "16",
                              "--eval-episodes", "0", "--checkpoint-freq", "0", "--verbose", "0", "--out", str(out)])
    assert rc == 0 and evaluate.detect_algo(out / "model.zip") == "sac"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algo"] == "sac" and summary["timesteps"] == 40
    assert summary["hyperparameters"]["learning_starts"] == 0  # no uniform-random warm-up around the expert
    result = _evaluate(tmp_path, "--policy", str(out), "--episodes", "1", "--max-steps", "5", "--workers", "1")
    block = result["policies"][str(out / "model.zip")]
    assert block["algo"] == "sac" and block["mean_episode_length"] == 5


def test_perturb_presets_combine_and_flags_override():
    import argparse

    from g1_locomanip_env.rl import add_perturbation_args, perturbation_from_args

    parser = argparse.ArgumentParser()
    add_perturbation_args(parser)
    p = perturbation_from_args(parser.parse_args(["--perturb", "heavy,push", "--push-newtons", "40"]))
    assert p.object_mass_kg == 1.2 and p.push_n == 40.0 and p.friction_scale == 1.0
    assert not perturbation_from_args(parser.parse_args([])).active
    with pytest.raises(SystemExit):
        parser.parse_args(["--perturb", "windy"])

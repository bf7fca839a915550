"""scripts/rl_zoo3_ppo.yml: rl_zoo3's hyperparameter file for the env is the project's PPO recipe, and
stable-baselines3's PPO takes it (rl_zoo3 itself is an optional extra: `pip install -e ".[zoo]"`)."""

import math
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")
ROOT = Path(__file__).resolve().parents[1]
ZOO_ONLY = {"n_envs", "n_timesteps", "policy", "normalize"}  # rl_zoo3's keys, not PPO arguments


def _hyper() -> dict:
    with open(ROOT / "scripts" / "rl_zoo3_ppo.yml") as f:
        return yaml.safe_load(f)["G1LocoManip-v0"]


def test_the_zoo_file_is_the_training_recipe():
    from g1_locomanip_env.training import DEFAULTS, SDE_FEATURE_NORM, TrainConfig

    h, c = _hyper(), TrainConfig(out=Path("unused"))
    assert h["policy"] == "MlpPolicy"
    assert h["n_steps"] == c.n_steps and h["n_epochs"] == c.n_epochs and h["gamma"] == c.gamma
    assert h["batch_size"] == DEFAULTS["ppo"]["batch_size"]
    assert h["learning_rate"] == DEFAULTS["ppo"]["learning_rate"] and h["target_kl"] == c.target_kl
    assert float(h["ent_coef"]) == float(DEFAULTS["ppo"]["ent_coef"])
    assert h["use_sde"] is DEFAULTS["ppo"]["use_sde"] is True and h["sde_sample_freq"] == c.sde_sample_freq
    kwargs = _policy_kwargs(h)
    assert kwargs["log_std_init"] == pytest.approx(c.log_std_init - math.log(SDE_FEATURE_NORM), abs=0.005)
    assert tuple(kwargs["net_arch"]["pi"]) == tuple(kwargs["net_arch"]["vf"]) == c.net_arch


def _policy_kwargs(h: dict) -> dict:
    import torch.nn as nn  # rl_zoo3 evaluates policy_kwargs with torch.nn as ``nn``

    return eval(h["policy_kwargs"], {"nn": nn, "dict": dict})  # noqa: S307 (the project's own file)


def test_ppo_takes_the_zoo_hyperparameters():
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3 import PPO

    import g1_locomanip_env  # noqa: F401 (registers the env)

    h = _hyper()
    kwargs = {k: v for k, v in h.items() if k not in ZOO_ONLY}
    kwargs["policy_kwargs"] = _policy_kwargs(h)
    env = gym.make("G1LocoManip-v0")
    model = PPO(h["policy"], env, device="cpu", **kwargs)
    assert model.n_steps == h["n_steps"] and model.batch_size == h["batch_size"]
    env.close()

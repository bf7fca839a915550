"""g1_locomanip_env.training, .evaluation, .policies, .rollout and .rl (behind scripts/train_residual.py and
scripts/evaluate.py), tiny: a PPO run of 128 steps in two SubprocVecEnv processes, evaluations of a few episodes
cut at 5-40 steps."""

import dataclasses
import json
import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from g1_locomanip_env import ENV_ID, Perturbation
from g1_locomanip_env.evaluation import EvalConfig, episode_record, evaluate, format_table, summarize
from g1_locomanip_env.policies import PolicySpec, detect_algo, make_policy, policy_spec, vecnormalize_for
from g1_locomanip_env.rl import TRAIN_SEED_LOW, make_env
from g1_locomanip_env.rollout import rollout
from g1_locomanip_env.training import SDE_FEATURE_NORM, TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]
BLOCK_KEYS = {"policy", "episodes", "successes", "success_rate", "success_ci95", "falls", "drops", "mean_return",
              "mean_episode_length", "qp_failures", "per_episode"}
EPISODE_KEYS = {"seed", "success", "return", "length", "fell", "dropped", "qp_failures"}


def _no_wall(episodes: list[dict]) -> list[dict]:
    return [{k: v for k, v in e.items() if k != "wall_time_s"} for e in episodes]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ppo")
    summary = train(TrainConfig(total_timesteps=128, n_steps=32, batch_size=32, n_envs=2, seed=0, eval_freq=64,
                                eval_episodes=1, eval_max_steps=20, checkpoint_freq=64, verbose=0, out=out))
    assert summary == json.loads((out / "summary.json").read_text())
    return out


def test_train_writes_model_statistics_checkpoints_and_summary(trained):
    assert (trained / "model.zip").is_file() and (trained / "vecnormalize.pkl").is_file()
    assert {p.name for p in (trained / "checkpoints").iterdir()} == {
        "rl_model_64_steps.zip", "rl_model_128_steps.zip",
        "rl_model_vecnormalize_64_steps.pkl", "rl_model_vecnormalize_128_steps.pkl"}
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["algo"] == "ppo" and summary["timesteps"] == 128 and summary["stopped_by"] == "total_timesteps"
    assert summary["wall_time_s"] > 0 and summary["hyperparameters"]["log_std_init"] == -4.0
    assert summary["hyperparameters"]["mean_gain"] == "std"  # PPO's default (g1_locomanip_env.sb3_residual)
    assert summary["hyperparameters"]["learning_rate"] == 2e-4 and summary["hyperparameters"]["ent_coef"] == 0.0
    assert [e["timesteps"] for e in summary["evaluations"]] == [64, 128]
    final = summary["final_eval"]
    assert final["episodes"] == 1 and final["mean_episode_length"] == 20 and final["success_rate"] == 0.0
    with open(trained / "vecnormalize.pkl", "rb") as f:
        vn = pickle.load(f)
    assert vn.obs_rms.mean.shape == (88,) and vn.obs_rms.count > 100  # statistics of the 128 training steps
    assert detect_algo(trained / "model.zip") == "ppo"


def test_evaluate_a_trained_model_and_its_checkpoint(trained):
    checkpoint = trained / "checkpoints" / "rl_model_64_steps.zip"
    assert vecnormalize_for(checkpoint) == trained / "checkpoints" / "rl_model_vecnormalize_64_steps.pkl"
    specs = {str(trained / "model.zip"): policy_spec(str(trained)), str(checkpoint): policy_spec(str(checkpoint))}
    assert all(s.kind == "model" and s.algo == "ppo" for s in specs.values())
    episodes = evaluate(specs, [3, 4], EvalConfig(max_steps=20), workers=1, progress=False)
    assert list(episodes) == list(specs)
    for label, spec in specs.items():
        block = summarize(label, spec, episodes[label])
        assert BLOCK_KEYS <= set(block) and block["algo"] == "ppo" and block["vecnormalize"].endswith(".pkl")
        records = block["per_episode"]
        assert [e["seed"] for e in records] == [3, 4] and all(EPISODE_KEYS <= set(e) for e in records)
        assert all(e["length"] == 20 and e["truncated"] and not e["success"] for e in records)
        assert block["episodes"] == 2 and block["success_rate"] == 0.0 and block["success_ci95"][0] == 0.0
        assert block["falls"] == sum(e["fell"] for e in records)
        assert block["drops"] == sum(e["dropped"] for e in records)
        assert block["qp_failures"] == sum(e["qp_failures"] for e in records)
        assert block["mean_return"] == pytest.approx(np.mean([e["return"] for e in records]))
        assert block["mean_episode_length"] == 20


@pytest.mark.slow  # ~5 s: the two worker processes import torch
def test_model_episodes_do_not_depend_on_the_workers(trained):
    checkpoint = trained / "checkpoints" / "rl_model_64_steps.zip"
    specs = {"model": policy_spec(str(trained)), "checkpoint": policy_spec(str(checkpoint)),
             "stochastic": dataclasses.replace(policy_spec(str(trained)), stochastic=True)}
    in_workers = evaluate(specs, [3, 4], EvalConfig(max_steps=20), workers=2, progress=False)
    in_process = evaluate(specs, [3, 4], EvalConfig(max_steps=20), workers=1, progress=False)
    assert all(_no_wall(in_workers[label]) == _no_wall(in_process[label]) for label in specs)


def test_ray_evaluates_the_same_episodes(trained, ray_local):
    """Ray tasks (a local instance of 2 CPUs) give the records of this process, a saved model's included."""
    specs = {"zero": PolicySpec(kind="zero"), "model": policy_spec(str(trained))}
    on_ray = evaluate(specs, [3, 4], EvalConfig(max_steps=20), workers=2, progress=False, backend="ray")
    in_process = evaluate(specs, [3, 4], EvalConfig(max_steps=20), workers=1, progress=False)
    assert all(_no_wall(on_ray[label]) == _no_wall(in_process[label]) for label in specs)


def test_a_model_policy_acts_on_normalised_observations(trained):
    """The model's deterministic action on the statistics' normalised observation, in an in-process rollout."""
    spec = policy_spec(str(trained))
    policy = make_policy(spec)
    env = make_env("residual", seeds="consecutive", max_episode_steps=3, monitor=False)()
    obs, _ = env.reset(seed=3)
    expected, _ = policy.model.predict(policy.vn.normalize_obs(obs), deterministic=True)
    np.testing.assert_array_equal(policy.act(obs, {}), expected)
    assert not np.array_equal(policy.vn.normalize_obs(obs), obs)
    episode = rollout(env, policy, 3)
    env.close()
    assert episode.summary.steps == 3 and episode.summary.truncated


def test_zero_residual_episodes_are_those_of_a_plain_rollout():
    """The evaluation's zero policy (two workers, wrapped envs reused across seeds) gives bit for bit the episodes
    of the library's rollout on a fresh, unwrapped env; the random policy does not."""
    specs = {"zero": PolicySpec(kind="zero"), "random": PolicySpec(kind="random")}
    episodes = evaluate(specs, [1, 2], EvalConfig(max_steps=20), workers=2, progress=False)
    env = gym.make(ENV_ID, action_mode="residual", randomize_scene=True, max_episode_steps=20)
    reference = [episode_record(rollout(env, make_policy(specs["zero"]), seed).summary) for seed in (1, 2)]
    env.close()
    assert _no_wall(episodes["zero"]) == _no_wall(reference)
    assert all(e["length"] == 20 and e["truncated"] for e in reference)
    assert [e["return"] for e in episodes["random"]] != [e["return"] for e in reference]
    table = format_table([summarize(label, specs[label], episodes[label]) for label in specs])
    assert table.splitlines()[0].startswith("policy") and "success [95% CI]" in table
    assert [line.split()[0] for line in table.splitlines()[2:]] == ["zero", "random"]


def test_task_mode_expert_and_zero_differ():
    """In task mode the expert's command is its own (``info["expert_action"]``), the zero action commands the hand
    to the middle of its box: different actions, a different hand, a different return."""
    env = gym.make(ENV_ID, action_mode="task", randomize_scene=True, max_episode_steps=40)
    runs = {k: rollout(env, make_policy(PolicySpec(kind=k)), 1, record=True) for k in ("expert", "zero")}
    env.close()
    expert, zero = runs["expert"].trajectory, runs["zero"].trajectory
    np.testing.assert_array_equal(expert.actions, expert.infos["expert_action"][:-1])
    np.testing.assert_array_equal(zero.actions, 0.0)
    assert np.abs(expert.actions[:, :3]).max() > 0.2  # it commands the hand away from the box's middle
    hand_expert, hand_zero = expert.observations[-1, 65:68], zero.observations[-1, 65:68]  # pelvis frame (m)
    assert np.linalg.norm(hand_expert - hand_zero) > 0.05
    assert runs["expert"].summary.episode_return != runs["zero"].summary.episode_return


def test_a_stochastic_model_samples_its_distribution_seeded_by_the_episode(trained):
    """``stochastic``: actions sampled as in training (gSDE's noise drawn at the episode's start and every
    ``sde_sample_freq`` steps), the same for the same episode seed, in the action box, not the mean."""
    spec = policy_spec(str(trained))
    noisy = make_policy(dataclasses.replace(spec, stochastic=True))
    mean = make_policy(spec)
    env = make_env("residual", seeds="consecutive", max_episode_steps=8, monitor=False)()
    obs, _ = env.reset(seed=3)

    def actions(seed: int, n: int = 4) -> tuple[np.ndarray, list[np.ndarray]]:
        noisy.reset(env, seed)
        mats = []
        out = []
        for _ in range(n):
            out.append(noisy.act(obs, {}))
            mats.append(noisy.model.policy.action_dist.exploration_mat.detach().clone().numpy())
        return np.array(out), mats

    noisy._sde_every = 2  # redraw every two steps (the trained model's 100, shortened to see it)
    a, mats = actions(5)
    b, _ = actions(5)
    c, _ = actions(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.array_equal(mats[0], mats[1]) and not np.array_equal(mats[1], mats[2])  # held, then redrawn
    assert np.all(np.abs(a) <= 1.0)
    mean.reset(env, 5)
    assert not np.array_equal(a[0], mean.act(obs, {}))
    assert noisy.model.policy.use_sde and spec.label == "model" and dataclasses.replace(
        spec, stochastic=True).label == "model (stochastic)"
    env.close()
    with pytest.raises(ValueError, match="stochastic"):
        PolicySpec(kind="zero", stochastic=True)


def test_a_file_that_is_not_a_model_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a stable-baselines3 model"):
        policy_spec(str(tmp_path))
    with pytest.raises(ValueError, match="is neither one of expert, expert_goal, zero, random nor a model zip"):
        policy_spec("nonsense")


def test_evaluate_script_json_and_table(tmp_path):
    out = tmp_path / "eval.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", "zero", "--episodes",
                           "1", "--seed", "2", "--max-steps", "5", "--workers", "1", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert {"episodes", "seed", "seeds", "env_id", "action_mode", "perturbation", "residual_scales", "layout",
            "max_steps", "workers", "backend", "wall_time_s", "policies"} == set(result)
    assert result["backend"] == "local"
    assert result["seeds"] == [2] and result["max_steps"] == 5 and list(result["policies"]) == ["zero"]
    assert result["layout"] == "side"
    assert "success [95% CI]" in proc.stdout and "\nzero " in proc.stdout and "[  1/1] zero seed    2" in proc.stdout


@pytest.mark.parametrize("overrides, message", [
    ({"n_steps": 30, "batch_size": 32}, "--batch-size (batch_size) must be an integer >= 2 dividing n-steps"),
    ({"algo": "td3"}, "--algo (algo) must be one of"),
    ({"ent_coef": "auto"}, "--ent-coef (ent_coef) must be a number >= 0"),
    ({"gamma": 1.5}, "--gamma (gamma) must be in"),
    ({"gae_lambda": -0.1}, "--gae-lambda (gae_lambda) must be in"),
    ({"eval_episodes": -1}, "--eval-episodes (eval_episodes) must be an integer >= 0"),
    ({"algo": "sac", "use_sde": True}, "--use-sde (use_sde) is implemented for ppo only"),
    ({"sde_sample_freq": 0}, "--sde-sample-freq (sde_sample_freq) must be an integer >= 1"),
    ({"learn_actions": "arms"}, "--learn-actions (learn_actions) must be one of"),
    ({"algo": "sac", "learn_actions": "hand"}, "--learn-actions hand is implemented for ppo only"),
    ({"mean_gain": "half"}, "--mean-gain (mean_gain) must be one of"),
    ({"algo": "sac", "mean_gain": "std"}, "--mean-gain std is implemented for ppo only"),
])
def test_a_bad_training_config_is_a_clear_error(overrides, message, tmp_path):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        TrainConfig(out=tmp_path / "run", **overrides)
    assert not (tmp_path / "run").exists()


def test_the_policy_starts_as_the_expert_and_the_actor_waits_for_the_critic(trained):
    """Zero-initialised action mean: the first deterministic actions are exactly zero (the expert); the run's 128
    steps are inside the critic warm-up, so the actor's parameters are still the initial ones, the critic's not."""
    from stable_baselines3 import PPO

    model = PPO.load(trained / "model.zip", device="cpu")
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["hyperparameters"]["critic_warmup_steps"] == 16_384 and summary["actor_released_at"] is None
    assert not model.policy.action_net.weight.any() and not model.policy.action_net.bias.any()
    # gSDE: the noise weights' log-std is a (features, actions) matrix, SDE_FEATURE_NORM below the action's
    log_std = model.policy.log_std.detach().numpy()
    shift = np.log(SDE_FEATURE_NORM)
    assert log_std.shape == (64, 9) and summary["hyperparameters"]["use_sde"] is True
    assert np.allclose(log_std[:, :3], -2.0 - shift) and np.allclose(log_std[:, 3:], -4.0 - shift)
    policy = make_policy(policy_spec(str(trained)))
    with open(trained / "vecnormalize.pkl", "rb") as f:
        vn = pickle.load(f)
    env = make_env("residual", seeds="consecutive", max_episode_steps=4, monitor=False)()
    obs, _ = env.reset(seed=3)
    for _ in range(4):
        action = policy.act(obs, {})
        assert action.shape == (9,) and not action.any()
        # the calibration: on the task's observations the action noise's std is near exp(log_std_init)
        dist = model.policy.get_distribution(model.policy.obs_to_tensor(vn.normalize_obs(obs))[0])
        ratio = dist.distribution.stddev.detach().numpy()[0] / np.exp([-2.0] * 3 + [-4.0] * 6)
        assert np.all((0.5 < ratio) & (ratio < 1.5)), ratio
        obs, *_ = env.step(action)
    env.close()
    # the training curve: one row per finished episode (none in 128 steps) and the plot
    assert json.loads((trained / "curve.json").read_text())["episodes"] == summary["curve"]
    assert (trained / "curve.png").stat().st_size > 0


def test_the_actor_moves_once_the_warmup_is_over(tmp_path):
    summary = train(TrainConfig(total_timesteps=64, n_steps=16, batch_size=16, n_envs=1, critic_warmup_steps=32,
                                learning_rate=1e-3, eval_episodes=0, checkpoint_freq=0, verbose=0,
                                learn_actions="hand", mean_gain="unit", out=tmp_path / "run"))
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    assert summary["actor_released_at"] == 32
    model = PPO.load(tmp_path / "run" / "model.zip", device="cpu")
    assert type(model.policy) is ActorCriticPolicy and summary["hyperparameters"]["action_gain"] is None
    weight, bias = model.policy.action_net.weight.detach().numpy(), model.policy.action_net.bias.detach().numpy()
    assert weight[:3].any()  # the hand's mean rows updated after the release
    # the CoM and walking channels are not learned (--learn-actions hand): their residual stays exactly zero
    assert not weight[3:].any() and not bias[3:].any()
    log_std = model.policy.log_std.detach().numpy()
    assert np.all(log_std[:, 3:] == np.float32(-4.0 - np.log(SDE_FEATURE_NORM))) and summary["hyperparameters"][
        "learn_actions"] == "hand"


def test_training_is_a_function_of_its_seed_and_step_count(tmp_path):
    """The same config and seed train the same weights bit for bit (torch on one thread, seeded scenes and noise);
    another seed does not. A run stopped by its time limit is this, cut at the step count it reached."""
    from stable_baselines3 import PPO

    def weights(seed: int, name: str):
        train(TrainConfig(total_timesteps=64, n_steps=32, batch_size=32, n_envs=2, seed=seed, critic_warmup_steps=0,
                          learning_rate=1e-3, eval_episodes=0, checkpoint_freq=0, verbose=0, out=tmp_path / name))
        params = PPO.load(tmp_path / name / "model.zip", device="cpu").policy.state_dict()
        return {k: v.numpy() for k, v in params.items()}

    a, b, c = weights(0, "a"), weights(0, "b"), weights(1, "c")
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not all(np.array_equal(a[k], c[k]) for k in a)


def test_a_time_limited_run_is_replayed_bit_for_bit_by_its_step_count(tmp_path):
    """``stop_at_step`` at the step count a time-limited run reached gives that run's weights and observation
    statistics bit for bit (the outside check of a README result: its summary's seed and timesteps)."""
    from stable_baselines3 import PPO

    def run(name: str, **limit):
        summary = train(TrainConfig(n_envs=1, n_steps=16, batch_size=16, seed=3, critic_warmup_steps=0,
                                    learning_rate=1e-3, eval_episodes=0, checkpoint_freq=0, verbose=0,
                                    out=tmp_path / name, **limit))
        params = PPO.load(tmp_path / name / "model.zip", device="cpu").policy.state_dict()
        with open(tmp_path / name / "vecnormalize.pkl", "rb") as f:
            rms = pickle.load(f).obs_rms
        return summary, {k: v.numpy() for k, v in params.items()}, rms

    for minutes in (0.15, 0.5, 1.5):  # long enough to get past the first update, however busy the machine
        timed, w_timed, rms_timed = run(f"timed_{minutes}", time_limit_minutes=minutes)
        if timed["timesteps"] > 16:
            break
    assert timed["stopped_by"] == "time_limit" and timed["timesteps"] > 16
    replay, w_replay, rms_replay = run("replay", stop_at_step=timed["timesteps"])
    assert replay["stopped_by"] == "stop_at_step" and replay["timesteps"] == timed["timesteps"]
    assert replay["stop_at_step"] == timed["timesteps"]
    assert all(np.array_equal(w_timed[k], w_replay[k]) for k in w_timed)
    assert np.array_equal(rms_timed.mean, rms_replay.mean) and np.array_equal(rms_timed.var, rms_replay.var)
    assert rms_timed.count == rms_replay.count
    with pytest.raises(ValueError, match="--stop-at-step"):
        TrainConfig(stop_at_step=0)


def test_train_stops_at_the_time_limit_and_saves(tmp_path):
    out = tmp_path / "run"
    summary = train(TrainConfig(time_limit_minutes=0.0001, n_envs=1, n_steps=16, batch_size=16, eval_episodes=0,
                                checkpoint_freq=0, verbose=0, out=out))
    assert summary["stopped_by"] == "time_limit" and summary["timesteps"] < 16
    assert (out / "model.zip").is_file() and (out / "vecnormalize.pkl").is_file() and summary["final_eval"] is None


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

    train_env = make_env("task", seed=11, seeds="random")()  # with stable-baselines3's Monitor
    assert type(train_env).__name__ == "Monitor" and train_env.action_space.shape == (7,)
    first = [train_env.reset()[1]["scene_seed"] for _ in range(3)]
    again = [train_env.reset(seed=11)[1]["scene_seed"], train_env.reset()[1]["scene_seed"],
             train_env.reset()[1]["scene_seed"]]
    assert first == again and len(set(first)) == 3 and min(first) >= TRAIN_SEED_LOW
    train_env.close()
    with pytest.raises(ValueError, match="seeds"):
        make_env(seeds="sequential")


def test_sac_trains_and_evaluates(tmp_path):
    out = tmp_path / "sac"
    summary = train(TrainConfig(algo="sac", total_timesteps=40, n_envs=1, batch_size=16, eval_episodes=0,
                                checkpoint_freq=0, verbose=0, out=out, perturbation=Perturbation(object_mass_kg=1.0)))
    assert detect_algo(out / "model.zip") == "sac"
    assert summary["algo"] == "sac" and summary["timesteps"] == 40 and summary["perturbation"]["object_mass_kg"] == 1
    assert summary["hyperparameters"]["learning_starts"] == 0  # no uniform-random warm-up around the expert
    assert summary["hyperparameters"]["ent_coef"] == "auto_0.01"
    spec = policy_spec(str(out))
    episodes = evaluate({"sac": spec}, [0], EvalConfig(max_steps=5, perturbation=Perturbation(object_mass_kg=1.0)),
                        workers=1, progress=False)
    block = summarize("sac", spec, episodes["sac"])
    assert block["algo"] == "sac" and block["mean_episode_length"] == 5


def test_the_mean_gain_is_a_fixed_per_channel_scale_of_the_action_mean(tmp_path):
    """``ResidualActorCriticPolicy``: gains of 1 are stable-baselines3's policy bit for bit (the same initial weights
    and outputs); gains g give g times the same weights' mean and the same noise; ``PPO.load`` rebuilds it."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    from g1_locomanip_env.sb3_residual import ResidualActorCriticPolicy, gains_from_log_std

    obs_space = gym.spaces.Box(-np.inf, np.inf, (5,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    kwargs = dict(net_arch=[8], use_sde=True, log_std_init=-1.0, lr_schedule=lambda _: 1e-3)

    def build(cls, **extra):
        torch.manual_seed(4)
        return cls(obs_space, act_space, **kwargs, **extra)

    plain, unit = build(ActorCriticPolicy), build(ResidualActorCriticPolicy, action_gain=[1.0, 1.0, 1.0])
    gain = gains_from_log_std([-2.0, -2.0, -4.0])
    assert gain == [1.0, 1.0, np.exp(-2.0)]
    gained = build(ResidualActorCriticPolicy, action_gain=gain)
    assert [n for n, _ in plain.named_parameters()] == [n for n, _ in unit.named_parameters()]
    for a, b in zip(plain.parameters(), gained.parameters(), strict=True):
        assert torch.equal(a, b)  # the same initial weights (the gain is a buffer, not a parameter)
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(6, 5)), dtype=torch.float32)
    with torch.no_grad():
        d_plain, d_unit, d_gained = (p.get_distribution(obs).distribution for p in (plain, unit, gained))
    assert torch.equal(d_plain.mean, d_unit.mean) and torch.equal(d_plain.stddev, d_unit.stddev)
    assert torch.equal(d_gained.mean, d_plain.mean * torch.tensor(gain, dtype=torch.float32))
    assert torch.equal(d_gained.stddev, d_plain.stddev)
    # the optimiser holds the parameters the policy uses
    assert {id(p) for g in gained.optimizer.param_groups for p in g["params"]} == {id(p) for p in gained.parameters()}
    for bad in ([1.0, 0.0, 1.0], [1.0, float("nan"), 1.0]):
        with pytest.raises(ValueError, match="action_gain must be finite and > 0"):
            build(ResidualActorCriticPolicy, action_gain=bad)
    with pytest.raises(ValueError, match=r"one entry per action \(3\), got 2"):
        build(ResidualActorCriticPolicy, action_gain=[1.0, 1.0])
    model = PPO(ResidualActorCriticPolicy, gym.make("Pendulum-v1"), seed=0, use_sde=True, device="cpu",
                policy_kwargs=dict(net_arch=[8], action_gain=[0.5]))
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip", device="cpu")
    assert isinstance(loaded.policy, ResidualActorCriticPolicy) and loaded.policy.action_gain == [0.5]
    assert torch.equal(loaded.policy.action_net.gain, torch.tensor([0.5]))
    o = np.zeros((2, 3), np.float32) + 0.3
    assert np.array_equal(loaded.predict(o, deterministic=True)[0], model.predict(o, deterministic=True)[0])


def test_training_with_the_std_mean_gain_starts_as_the_expert(tmp_path):
    """``mean_gain="std"``: the hand's three channels at gain 1, the six others at their std over the hand's; the
    model loads with it, its first actions are exactly zero, and the summary records it."""
    from stable_baselines3 import PPO

    from g1_locomanip_env.sb3_residual import ResidualActorCriticPolicy

    out = tmp_path / "run"
    summary = train(TrainConfig(total_timesteps=32, n_steps=16, batch_size=16, n_envs=1, eval_episodes=0,
                                checkpoint_freq=0, verbose=0, mean_gain="std", out=out))
    gain = [1.0] * 3 + [float(np.exp(-2.0))] * 6
    assert summary["hyperparameters"]["mean_gain"] == "std"
    assert np.allclose(summary["hyperparameters"]["action_gain"], gain, rtol=1e-12, atol=0)
    model = PPO.load(out / "model.zip", device="cpu")
    assert isinstance(model.policy, ResidualActorCriticPolicy)
    assert np.allclose(model.policy.action_gain, gain, rtol=1e-12, atol=0)
    policy = make_policy(policy_spec(str(out)))
    env = make_env("residual", seeds="consecutive", max_episode_steps=3, monitor=False)()
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        action = policy.act(obs, {})
        assert action.shape == (9,) and not action.any()
        obs, *_ = env.step(action)
    env.close()

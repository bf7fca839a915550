"""The benchmark: the registered perturbed tasks, the evaluation statistics (Wilson interval, two-proportion test)
against known values, the results table from JSON, and behaviour cloning round trips on a tiny dataset."""

import argparse
import json
import math
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from g1_locomanip_env import TASKS, Perturbation
from g1_locomanip_env.bc import (
    BC_FILE,
    BCConfig,
    BCPolicy,
    dagger_episode,
    find_dataset,
    load_demos,
    phase_weights,
    train_bc,
)
from g1_locomanip_env.cli import PERTURB_PRESETS, add_env_arg, add_perturbation_args, perturbation_from_args
from g1_locomanip_env.demos import CollectRequest, collect, env_config
from g1_locomanip_env.evaluation import EvalConfig, add_comparisons, compare, markdown_table, merge_results, summarize
from g1_locomanip_env.policies import PolicySpec, make_policy, policy_spec, resolve_policy
from g1_locomanip_env.rl import make_env
from g1_locomanip_env.rollout import rollout
from g1_locomanip_env.scripted import ScriptedExpert
from g1_locomanip_env.stats import mcnemar_exact, two_proportion_test, wilson_interval

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------------- tasks
@pytest.mark.parametrize("env_id", list(TASKS))
def test_every_registered_task_makes_resets_and_steps(env_id):
    env = gym.make(env_id, randomize_scene=True)
    try:
        assert env.spec.max_episode_steps == 3000
        json.dumps(env.spec.kwargs)  # serialisable: Minari stores the spec
        assert env.unwrapped.perturbation == TASKS[env_id]
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        assert np.isfinite(reward) and not terminated and info["qp_failures"] == 0
        if TASKS[env_id].object_mass_kg is not None:  # heavier than the controllers believe
            sim = env.unwrapped.sim
            assert sim.object_mass_kg == pytest.approx(TASKS[env_id].object_mass_kg)
            assert sim.believed_object_mass_kg != pytest.approx(sim.object_mass_kg)
    finally:
        env.close()


def test_the_tasks_are_what_their_names_say():
    nominal = Perturbation()
    assert TASKS["G1LocoManip-v0"] == nominal and not nominal.active
    assert TASKS["G1LocoManip-Heavy-v0"].object_mass_kg > 0.5
    assert TASKS["G1LocoManip-Push-v0"].push_n > 0
    assert TASKS["G1LocoManip-Slippery-v0"].friction_scale < 1
    hard = TASKS["G1LocoManip-Hard-v0"]
    for part in ("Heavy", "Push", "Slippery"):  # all three
        for name, value in asdict(TASKS[f"G1LocoManip-{part}-v0"]).items():
            if value != getattr(nominal, name):
                assert getattr(hard, name) == value
    assert PERTURB_PRESETS["heavy"] == {"object_mass_kg": TASKS["G1LocoManip-Heavy-v0"].object_mass_kg}


def test_a_perturbation_given_to_make_replaces_the_tasks_and_a_dict_is_checked():
    env = gym.make("G1LocoManip-Heavy-v0", perturbation=Perturbation(friction_scale=0.8))
    assert env.unwrapped.perturbation == Perturbation(friction_scale=0.8)
    env.close()
    env = gym.make("G1LocoManip-v0", perturbation={"push_n": 5.0})
    assert env.unwrapped.perturbation == Perturbation(push_n=5.0)
    env.close()
    with pytest.raises(ValueError, match="unknown field.*push_newtons"):
        gym.make("G1LocoManip-v0", perturbation={"push_newtons": 5.0})
    with pytest.raises(ValueError, match="unknown task 'G1LocoManip-Icy-v0'"):
        make_env(env_id="G1LocoManip-Icy-v0")
    with pytest.raises(ValueError, match="env_id must be one of"):
        EvalConfig(env_id="nope")


def test_env_flag_is_the_base_the_perturbation_flags_change():
    parser = argparse.ArgumentParser()
    add_env_arg(parser)
    add_perturbation_args(parser)
    assert perturbation_from_args(parser.parse_args([])) == Perturbation()
    args = parser.parse_args(["--env", "G1LocoManip-Hard-v0", "--friction-scale", "0.7"])
    assert perturbation_from_args(args) == Perturbation(object_mass_kg=1.2, push_n=40.0, push_s=0.1, push_every_s=2.5,
                                                        friction_scale=0.7)
    args = parser.parse_args(["--env", "G1LocoManip-Heavy-v0", "--perturb", "push"])
    assert perturbation_from_args(args) == Perturbation(object_mass_kg=1.2, push_n=40.0, push_s=0.1, push_every_s=2.5)
    with pytest.raises(SystemExit):
        parser.parse_args(["--env", "G1LocoManip-Icy-v0"])


def test_a_task_factory_builds_that_task_with_its_spec():
    env = make_env("task", env_id="G1LocoManip-Slippery-v0", monitor=False)()
    assert env.spec.id == "G1LocoManip-Slippery-v0"
    assert env.unwrapped.perturbation == TASKS["G1LocoManip-Slippery-v0"]
    env.close()
    assert EvalConfig(env_id="G1LocoManip-Push-v0").perturbation == TASKS["G1LocoManip-Push-v0"]


# ---------------------------------------------------------------------------------------------------- statistics
def test_wilson_interval_known_values():
    # closed forms at 0/10 (upper z^2 / (n + z^2)) and 10/10, 5/10 and 19/40 by hand, 81/263 (Wikipedia's example)
    for (k, n), (lo, hi) in {(0, 10): (0.0, 0.2775), (5, 10): (0.2366, 0.7634), (81, 263): (0.2553, 0.3662),
                             (19, 40): (0.3294, 0.6250), (10, 10): (0.7225, 1.0)}.items():
        got = wilson_interval(k, n)
        assert got == pytest.approx((lo, hi), abs=1e-4), (k, n)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_two_proportion_test_known_values_and_the_chi_square_identity():
    # 30/100 against 50/100: pooled 0.4, z = -0.2 / sqrt(0.4 * 0.6 * 0.02) = -2.8868, p = 0.00389
    z, p = two_proportion_test(30, 100, 50, 100)
    assert z == pytest.approx(-2.886751, abs=1e-6) and p == pytest.approx(0.0038924, rel=1e-4)
    assert two_proportion_test(50, 100, 30, 100) == pytest.approx((-z, p))
    # z^2 is Pearson's chi-square of the 2x2 table (no continuity correction)
    for k1, n1, k2, n2 in ((19, 40, 22, 40), (3, 17, 12, 25), (88, 100, 60, 100)):
        table = np.array([[k1, n1 - k1], [k2, n2 - k2]], float)
        expected = table.sum(1, keepdims=True) * table.sum(0, keepdims=True) / table.sum()
        chi2 = float(((table - expected) ** 2 / expected).sum())
        assert two_proportion_test(k1, n1, k2, n2)[0] ** 2 == pytest.approx(chi2)
    assert two_proportion_test(5, 5, 8, 8) == (0.0, 1.0)
    with pytest.raises(ValueError, match="0 <= k <= n"):
        two_proportion_test(6, 5, 1, 5)


def test_mcnemar_exact_known_values():
    # 9 scenes won against 1 lost: 2 * (C(10,0) + C(10,1)) / 2^10 = 22 / 1024
    assert mcnemar_exact(9, 1) == pytest.approx(22 / 1024) == mcnemar_exact(1, 9)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(6, 0) == pytest.approx(2 / 64)
    with pytest.raises(ValueError, match=">= 0"):
        mcnemar_exact(-1, 2)


def _records(successes: list[bool]) -> list[dict]:
    return [{"seed": i, "success": s, "return": float(s), "length": 100, "fell": False, "dropped": False,
             "unstable": False, "expert_failed": not s, "truncated": False, "qp_failures": 0,
             "qp_fallbacks": {"cold_resolve": 0, "balance_only": 0, "hold_last_tau": 0}}
            for i, s in enumerate(successes)]


def test_the_results_table_is_generated_from_evaluation_json(tmp_path):
    blocks = [summarize("expert", PolicySpec(kind="expert"), _records([True] * 47 + [False] * 53)),
              summarize("runs/heavy/model.zip", PolicySpec(kind="zero"), _records([True] * 70 + [False] * 30))]
    add_comparisons(blocks)
    assert "vs_reference" not in blocks[0]
    vs = blocks[1]["vs_reference"]
    assert vs == compare(blocks[1], blocks[0])
    assert vs["difference"] == pytest.approx(0.23) and vs["p_value"] == pytest.approx(
        two_proportion_test(70, 100, 47, 100)[1])
    assert vs["intervals_overlap"] is False  # 38-57% against 60-78%
    # the same seeds: scenes 47-69 won, none lost
    assert (vs["rescued"], vs["lost"]) == (23, 0) and vs["mcnemar_p"] == pytest.approx(2 / 2**23)
    results = {"env_id": "G1LocoManip-Heavy-v0", "action_mode": "residual", "episodes": 100, "seed": 5000,
               "policies": {b["policy"]: b for b in blocks}}
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(results))
    table = markdown_table([json.loads(path.read_text())])
    rows = table.strip().splitlines()
    assert rows[0].startswith("| task | mode |") and len(rows) == 4
    assert rows[2].split(" | ")[3:6] == ["expert", "47/100 = 47.0%", "38-57%"]
    assert "| heavy/model.zip | 70/100 = 70.0% | 60-78% | +23.0 pts | 0.000964 |" in rows[3]
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark_report.py"), str(path),
                          "--markdown", str(tmp_path / "t.md"), "--plot", str(tmp_path / "t.png")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "t.md").read_text() == table and (tmp_path / "t.png").stat().st_size > 0
    # the policy evaluated on its own later, the expert's run before: joined, they give the same table
    expert_only = {**results, "policies": {"expert": blocks[0]}}
    policy_only = {**results, "policies": {blocks[1]["policy"]: {k: v for k, v in blocks[1].items()
                                                                 if k != "vs_reference"}}}
    for name, r in (("p.json", policy_only), ("e.json", expert_only)):
        (tmp_path / name).write_text(json.dumps(r))
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark_report.py"), str(tmp_path / "p.json"),
                          str(tmp_path / "e.json")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout == table
    assert merge_results([expert_only, {**policy_only, "seed": 6000}])[1]["seed"] == 6000  # other scenes: apart
    with pytest.raises(ValueError, match="in two evaluations of the same episodes"):
        merge_results([expert_only, expert_only])
    # the policy with its walking channels scaled to nothing: the expert's zero residual is the same episode at
    # any scale, so it meets the expert of the default run, and its row says its scales
    scales = {"hand_m": 0.05, "com_m": 0.03, "walk_mps": 0.1, "turn_rps": 0.2}
    walk_off = {**policy_only, "residual_scales": {**scales, "walk_mps": 0.0, "turn_rps": 0.0}}
    joined = merge_results([{**expert_only, "residual_scales": scales}, walk_off])
    assert [list(r["policies"]) for r in joined] == [["expert"], ["expert", blocks[1]["policy"]]]
    add_comparisons(list(joined[1]["policies"].values()))
    rows = markdown_table(joined).strip().splitlines()
    assert "| heavy/model.zip (walk_mps 0, turn_rps 0) | 70/100 = 70.0% | 60-78% | +23.0 pts |" in rows[-1]
    assert "| expert | 47/100" in rows[-2] and "(walk_mps" not in rows[-2]
    task_mode = [{**r, "action_mode": "task"} for r in ({**expert_only, "residual_scales": scales}, walk_off)]
    assert "expert" not in merge_results(task_mode)[1]["policies"]  # a task-mode expert acts: not shared


# ---------------------------------------------------------------------------------------------------- BC
@pytest.fixture(scope="module")
def tiny_task_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demos")
    collect(CollectRequest(out=out, episodes=2, seed=0, action_mode="task", nominal=True, max_steps=30, workers=1),
            progress=False)
    return out


def test_bc_round_trip_on_a_tiny_dataset(tiny_task_dataset, tmp_path):
    with pytest.raises(ValueError, match="no successful episode"):  # 30-step episodes are not successes
        train_bc(BCConfig(dataset=tiny_task_dataset, out=tmp_path, epochs=1))
    summary = train_bc(BCConfig(dataset=tiny_task_dataset, out=tmp_path, epochs=3, successful_only=False,
                                hidden=(32,), val_fraction=0.5, dagger_rounds=0), log=lambda _: None)
    assert summary["data"]["episodes"] == 2 and summary["data"]["pairs"] == 60 and summary["epochs"] == 3
    assert summary["data"]["val_episodes"] == 1 and summary["data"]["env_id"] == "G1LocoManip-v0"
    assert json.loads((tmp_path / "summary.json").read_text())["best_loss"] == summary["best_loss"]
    policy = BCPolicy.load(tmp_path / BC_FILE)
    obs, act, _, _ = load_demos(find_dataset(tiny_task_dataset), successful_only=False)
    a = policy.act_batch(obs)
    assert a.shape == (60, 7) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    assert set(np.unique(a[:, 6])) <= {-1.0, 1.0}
    # the saved network is the one that was trained: its loss on the data is the best epoch's
    assert resolve_policy(str(tmp_path)) == str(tmp_path / BC_FILE)
    spec = policy_spec(str(tmp_path), action_mode="task")
    assert spec == PolicySpec(kind="bc", path=str(tmp_path / BC_FILE))
    env = gym.make("G1LocoManip-v0", action_mode="task", max_episode_steps=5)
    run = rollout(env, make_policy(spec), 0, record=True)
    env.close()
    assert run.summary.steps == 5
    # (a batch and a single row differ in float32 rounding only)
    np.testing.assert_allclose(run.trajectory.actions, policy.act_batch(run.trajectory.observations[:-1]), atol=1e-6)
    with pytest.raises(ValueError, match="pass --action-mode task"):
        policy_spec(str(tmp_path), action_mode="residual")


def test_dagger_labels_the_policys_own_states_with_the_experts_command(tiny_task_dataset, tmp_path):
    """A DAgger round adds the states the policy visits, each labelled with the expert's goal command at that state
    (replayed here step by step), and the fit goes on over demos and those states."""
    summary = train_bc(BCConfig(dataset=tiny_task_dataset, out=tmp_path, epochs=2, successful_only=False,
                                hidden=(32,), val_fraction=0.0, dagger_rounds=1, dagger_episodes=2, dagger_epochs=2,
                                dagger_seed=7, workers=1), log=lambda _: None)
    (row,) = summary["dagger"]
    assert row["seeds"] == [7, 8] and row["episodes"] == 2 and row["pairs"] == 60  # two 30-step episodes
    assert summary["data"]["train_pairs"] == 60 + 60 and summary["epochs"] == 4
    assert summary["data"]["expert_labelled_episodes"] == 2 + 2
    round0 = tmp_path / "dagger" / "policy_round0.pt"
    result = dagger_episode({"policy": str(round0), "env": env_config("task", True, 30), "seed": 7}, lambda n: None)
    policy = BCPolicy.load(round0)
    env = gym.make("G1LocoManip-v0", action_mode="task", randomize_scene=False, max_episode_steps=30)
    obs, _ = env.reset(seed=7)
    for t in range(30):
        np.testing.assert_array_equal(result["obs"][t], obs)
        np.testing.assert_array_equal(result["labels"][t], env.unwrapped.expert_task_action(goal=True))
        obs, *_ = env.step(policy.act_batch(obs[None])[0])
    env.close()
    sent = dagger_episode({"policy": str(round0), "env": env_config("task", True, 30), "seed": 7, "labels": "action"},
                          lambda n: None)
    np.testing.assert_array_equal(sent["obs"], result["obs"])  # the same states, the commands sent as labels
    assert not np.array_equal(sent["labels"], result["labels"])


def test_the_expert_goal_policy_acts_in_task_mode_only(tmp_path):
    env = gym.make("G1LocoManip-v0", action_mode="task", randomize_scene=False, max_episode_steps=40)
    policy = make_policy(policy_spec("expert_goal", action_mode="task"))
    obs, info = env.reset(seed=0)
    policy.reset(env, 0)
    for _ in range(40):
        a = policy.act(obs, info)
        np.testing.assert_array_equal(a, info["expert_goal_action"])
        obs, _, _, _, info = env.step(a)
    env.close()
    with pytest.raises(ValueError, match="expert_goal acts in task mode"):
        policy_spec("expert_goal", action_mode="residual")
    with pytest.raises(ValueError, match="goals=True needs action_mode 'task'"):
        ScriptedExpert(gym.make("G1LocoManip-v0"), goals=True)
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", "expert_goal",
                          "--episodes", "1"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--action-mode task" in out.stderr


def test_bc_stops_before_work_that_would_pass_the_time_limit(tiny_task_dataset, tmp_path):
    """No epoch starts that the last one's pace would take past the limit, and no DAgger round after it."""
    summary = train_bc(BCConfig(dataset=tiny_task_dataset, out=tmp_path, epochs=10_000, successful_only=False,
                                hidden=(16,), time_limit_minutes=3.0 / 60, dagger_rounds=3, workers=1),
                       log=lambda _: None)
    assert summary["stopped_by_time_limit"] and summary["dagger"] == []
    assert summary["epochs"] < 10_000 and summary["wall_time_s"] < 3.0 + 2.0
    if summary["curve"]:  # (none if loading the data took the whole limit)
        last = summary["curve"][-1]
        assert last["wall_time_s"] + 2 * last["epoch_s"] > 3.0  # it stopped for want of time, not early
    assert (tmp_path / BC_FILE).is_file()


def test_phase_weights_give_every_phase_the_same_weight():
    from g1_locomanip_env.observation import OBS_SLICES

    start = OBS_SLICES["phase"].start
    obs = np.zeros((100, 88), dtype=np.float32)
    obs[:80, start + 1] = 1.0  # a long phase
    obs[80:95, start + 4] = 1.0
    obs[95:, start + 6] = 1.0  # a short one
    w = phase_weights(obs)
    assert w.mean() == pytest.approx(1.0)
    for rows in (slice(0, 80), slice(80, 95), slice(95, 100)):
        assert w[rows].sum() == pytest.approx(100 / 3)
    held_out = obs[[0, 90, 99, 99]]
    np.testing.assert_allclose(phase_weights(held_out, reference=obs), w[[0, 90, 99, 99]])
    unseen = np.zeros((1, 88), dtype=np.float32)
    unseen[0, start + 9] = 1.0
    assert phase_weights(unseen, reference=obs)[0] == 1.0


def test_bc_goal_labels_are_the_demos_goal_infos(tiny_task_dataset):
    """``labels="goal"``: each observation's label is the info of the same state (entry t: reset's or the previous
    step's), the expert's command with the hand's target at its path segment's end; the walking and grasp channels
    are the command's."""
    dataset = find_dataset(tiny_task_dataset)
    obs, goal, ep, _ = load_demos(dataset, successful_only=False, labels="goal")
    obs2, sent, _, _ = load_demos(dataset, successful_only=False, labels="action")
    np.testing.assert_array_equal(obs, obs2)
    first = next(dataset.iterate_episodes([0]))
    np.testing.assert_array_equal(goal[ep == 0], first.infos["expert_goal_action"][:-1])
    np.testing.assert_array_equal(sent[ep == 0], first.actions)
    np.testing.assert_array_equal(goal[:, 3:], sent[:, 3:])
    assert np.abs(goal[:, :3] - sent[:, :3]).max() > 0.01  # the hand's path under way: its end is ahead

def test_bc_errors_name_the_problem(tiny_task_dataset, tmp_path):
    residual = tmp_path / "residual"
    collect(CollectRequest(out=residual, episodes=1, action_mode="residual", nominal=True, max_steps=3, workers=1),
            progress=False)
    with pytest.raises(ValueError, match="needs a task-mode dataset"):
        load_demos(find_dataset(residual))
    with pytest.raises(ValueError, match="no Minari dataset here"):
        find_dataset(tmp_path / "empty")
    with pytest.raises(ValueError, match="collected on G1LocoManip-v0"):
        train_bc(BCConfig(dataset=tiny_task_dataset, out=tmp_path / "bc", successful_only=False,
                          env_id="G1LocoManip-Heavy-v0"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a BC policy file"):
        BCPolicy.load(bad)
    with pytest.raises(ValueError, match="val_fraction"):
        BCConfig(dataset=tmp_path, out=tmp_path, val_fraction=1.0)


def test_train_bc_and_evaluate_scripts(tiny_task_dataset, tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "train_bc.py"), "--dataset", str(tiny_task_dataset),
                          "--out", str(tmp_path / "bc"), "--epochs", "2", "--all-episodes", "--hidden", "16",
                          "--dagger-rounds", "1", "--dagger-episodes", "1", "--dagger-epochs", "1", "--workers", "1"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "bc" / BC_FILE).is_file() and (tmp_path / "bc" / "loss.png").is_file()
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--action-mode", "task",
                          "--policy", "expert", str(tmp_path / "bc" / BC_FILE), "--episodes", "1", "--max-steps", "3",
                          "--workers", "1", "--json", str(tmp_path / "e.json"), "--markdown", str(tmp_path / "e.md")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    results = json.loads((tmp_path / "e.json").read_text())
    assert results["env_id"] == "G1LocoManip-v0" and list(results["policies"]) == ["expert", str(
        tmp_path / "bc" / BC_FILE)]
    assert results["policies"][str(tmp_path / "bc" / BC_FILE)]["kind"] == "bc"
    assert "vs_reference" in results["policies"][str(tmp_path / "bc" / BC_FILE)]
    assert (tmp_path / "e.md").read_text() == markdown_table([results])

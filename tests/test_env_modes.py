"""The action modes (the whole-body QP as the action layer), the scripted expert as a policy, rewards, episode end,
info, determinism, vector envs."""

import os
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

from controllers.frames import from_frame, pelvis_frame
from g1_locomanip_env import (
    ACTION_MODES,
    ENV_ID,
    G1LocoManipEnv,
    G1Sim,
    Perturbation,
    SceneConfig,
    SceneRandomization,
    ScriptedExpert,
)
from g1_locomanip_env.expert import LocoManipExpert
from g1_locomanip_env.layers import RESIDUAL_ACTIONS, TASK_ACTIONS
from g1_locomanip_env.pushes import PelvisPushes
from g1_locomanip_env.rewards import progress

SIZES = {"residual": len(RESIDUAL_ACTIONS), "task": len(TASK_ACTIONS), "torque": 24}


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_gymnasium_check_env_no_warnings(mode):
    from gymnasium.utils.env_checker import check_env
    from gymnasium.utils.passive_env_checker import env_render_passive_checker

    env = gym.make(ENV_ID, action_mode=mode).unwrapped
    # check_env makes the env in every declared render mode; "human" needs a display, which CI has not: there the
    # render check is the off-screen mode's alone (the human mode's no-display error is tested in test_view.py)
    display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=not display)
        if not display:
            offscreen = gym.make(ENV_ID, action_mode=mode, render_mode="rgb_array")
            offscreen.reset(seed=0)
            env_render_passive_checker(offscreen.unwrapped)
            offscreen.close()
    assert env.action_space.shape == (SIZES[mode],)


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_sb3_check_env_no_warnings(mode):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    env = G1LocoManipEnv(action_mode=mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)


def test_unknown_mode_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"action_mode must be one of \['residual', 'task', 'torque'\]"):
        gym.make(ENV_ID, action_mode="joystick")


def test_default_mode_is_residual_at_50_hz():
    env = gym.make(ENV_ID)
    assert env.unwrapped.action_mode == "residual" and env.unwrapped.control_dt == pytest.approx(0.02)
    assert env.unwrapped.n_substeps == 10  # ten 2 ms physics steps (and QPs) per policy step


def _rollout(mode, actions, seed=3, **kwargs):
    env = G1LocoManipEnv(action_mode=mode, randomize_scene=True, **kwargs)
    obs, info = env.reset(seed=seed)
    env.progress_at_reset = progress(env.status, env.reward_config)
    obs_list, rewards, infos = [obs], [], [info]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        obs_list.append(obs)
        rewards.append(reward)
        infos.append(info)
        assert not truncated
    return env, np.array(obs_list), np.array(rewards), infos


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_same_seed_and_actions_give_identical_trajectories(mode):
    """Bit for bit, in two env instances (the QP runs proxsuite's baseline build, single-threaded)."""
    rng = np.random.default_rng(0)
    scale = 0.02 if mode == "torque" else 0.5
    n = 150 if mode == "residual" else 40  # residual: 1500 QPs (AVX builds differed after ~1200)
    actions = (scale * rng.uniform(-1, 1, (n, SIZES[mode]))).astype(np.float32)
    if mode == "torque":
        actions[:, -1] = -1.0
    env_a, obs_a, rew_a, _ = _rollout(mode, actions)
    env_b, obs_b, rew_b, _ = _rollout(mode, actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    np.testing.assert_array_equal(env_a.data.qpos, env_b.data.qpos)


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_reward_is_the_sum_of_its_terms_and_info_is_plain(mode):
    rng = np.random.default_rng(1)
    actions = (0.2 * rng.uniform(-1, 1, (10, SIZES[mode]))).astype(np.float32)
    env, _, rewards, infos = _rollout(mode, actions)
    keys = set(infos[0])
    for reward, info in zip(rewards, infos[1:], strict=True):
        terms = [v for k, v in info.items() if k.startswith("reward_")]
        assert len(terms) == 9 and reward == pytest.approx(sum(terms), abs=1e-12)
        assert set(info) == keys  # the same keys at reset and every step (datasets need it)
        pickle.loads(pickle.dumps(info))
        for key, value in info.items():
            assert isinstance(value, (bool, int, float, str, np.ndarray)), (key, type(value))
        assert info["expert_action"].shape == (len(TASK_ACTIONS),) and info["expert_action"].dtype == np.float32
    # stage terms are changes of progress: they add up to the progress made (approach, from the start pose)
    env_progress = progress(env.status, env.reward_config)
    total_approach = sum(i["reward_approach"] for i in infos[1:])
    start = env.progress_at_reset["approach"]
    assert total_approach == pytest.approx(env.reward_config.approach * (env_progress["approach"] - start), abs=1e-12)
    last = infos[-1]
    if mode == "torque":
        assert last["qp_status"] == "none" and last["qp_iterations"] == 0
    else:
        assert last["qp_status"] == "PROXQP_SOLVED" and last["qp_iterations"] >= 10 and last["qp_failures_total"] == 0
    assert "qp_solve_ms" not in last  # wall-clock times only on request (they differ from run to run)
    assert last["phase"] in ("IDLE", "WALK_TO_TABLE") and last["reward_effort"] < 0


def test_qp_timing_on_request():
    env = G1LocoManipEnv(action_mode="task", qp_timing=True)
    env.reset(seed=0)
    info = env.step(np.zeros(len(TASK_ACTIONS), np.float32))[4]
    assert 0 < info["qp_solve_ms"] <= info["qp_solve_ms_max"] < 1000


def test_zero_residual_is_the_expert_exactly():
    """The residual env with zero actions against the expert ticked by hand on a bare simulator of the same scene."""
    n_steps = 60  # 1.2 s: idle, then the walk starts (gait, hand to the ready pose)
    env = G1LocoManipEnv(action_mode="residual", randomize_scene=True)
    env.reset(seed=5)
    for _ in range(n_steps):
        env.step(np.zeros(len(RESIDUAL_ACTIONS), dtype=np.float32))
    sim = G1Sim(SceneRandomization().sample(SceneConfig(), 5))
    expert = LocoManipExpert(sim)
    for _ in range(n_steps * env.n_substeps):
        expert.tick()
        sim.step_physics()
    assert env.phase.name == expert.phase.name == "WALK_TO_TABLE"
    np.testing.assert_array_equal(env.data.qpos, sim.data.qpos)
    np.testing.assert_array_equal(env.data.qvel, sim.data.qvel)


def test_residuals_keep_their_authority_and_fade_back_to_the_expert():
    """A constant residual reaches its full scale through the governor's filters (hand up 5 cm, CoM down 3 cm: the
    vertical CoM shift is allowed while walking); back at zero the offsets decay and snap to none: the expert's own
    references again, exactly."""
    env = G1LocoManipEnv(action_mode="residual")
    env.reset(seed=0)
    a = np.zeros(len(RESIDUAL_ACTIONS), dtype=np.float32)
    a[2], a[5] = 1.0, -1.0
    for _ in range(150):  # 3 s: idle, then walking with the hand at the ready pose (hand task on)
        env.step(a)
    c = env.layer.expert.controller
    hand = c.hands["left_rubber_hand"]
    assert env.layer.expert.command.walking and hand.enabled
    assert 0.045 <= hand.offset[2] <= 0.05 and np.abs(hand.offset[:2]).max() < 1e-9
    np.testing.assert_allclose(c.com.offset, [0, 0, -0.03], atol=5e-4)
    for _ in range(400):  # 8 s of zeros
        env.step(np.zeros_like(a))
    assert hand.offset is None and c.com.offset is None


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_bad_action_is_rejected_and_loses_nothing(mode):
    env = G1LocoManipEnv(action_mode=mode)
    env.reset(seed=0)
    env.step(ScriptedExpert(env).act())
    before = (env.data.qpos.copy(), env.data.qvel.copy(), env.data.time, env.data.ctrl.copy(), env.phase)
    for bad in (np.full(SIZES[mode], np.nan), np.zeros(SIZES[mode] + 1), np.zeros((SIZES[mode], 1))):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    after = (env.data.qpos.copy(), env.data.qvel.copy(), env.data.time, env.data.ctrl.copy(), env.phase)
    for x, y in zip(before, after, strict=True):
        np.testing.assert_array_equal(x, y)


def test_step_before_reset_is_an_error():
    env = G1LocoManipEnv(action_mode="task")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(len(TASK_ACTIONS), dtype=np.float32))


def test_grasp_far_from_the_object_is_ignored():
    env = G1LocoManipEnv(action_mode="task")
    env.reset(seed=0)
    a = np.zeros(len(TASK_ACTIONS), dtype=np.float32)
    a[6] = 1.0
    for _ in range(5):
        env.step(a)
    assert not env.sim.grasp_active


def test_task_mode_hand_goes_to_the_commanded_point():
    env = G1LocoManipEnv(action_mode="task")
    env.reset(seed=0)
    ranges = env.layer.ranges
    target_rel = np.array([0.25, 0.25, 0.95])  # walking frame xy, absolute z
    a = np.zeros(len(TASK_ACTIONS), dtype=np.float32)
    a[0:3] = ranges.hand_action(target_rel)
    for _ in range(100):  # 2 s
        obs, *_ = env.step(a)
    hand = env.robot.placement(env.robot.frame_id("left_rubber_hand")).translation
    target = from_frame(pelvis_frame(env.robot), target_rel)
    assert np.linalg.norm(hand - target) < 0.02
    assert not env.sim.fallen()


def test_scripted_expert_actions_are_in_the_action_space():
    for mode in ACTION_MODES:
        env = gym.make(ENV_ID, action_mode=mode)
        obs, info = env.reset(seed=0)
        expert = ScriptedExpert(env)
        for _ in range(3):
            a = expert.act(obs, info)
            assert env.action_space.contains(a), mode
            obs, _, _, _, info = env.step(a)
    with pytest.raises(ValueError, match="G1LocoManip"):
        ScriptedExpert(gym.make("CartPole-v1"))


def test_pushes_only_while_the_object_is_held():
    sim = G1Sim()
    pushes = PelvisPushes(Perturbation(push_n=50.0, push_every_s=0.1, push_s=0.05))
    pushes.reset(np.random.default_rng(0))
    pelvis = sim.pelvis_body
    for _ in range(10):
        pushes.apply(sim)
        assert not sim.data.xfrc_applied[pelvis].any()
        sim.step_physics(10)
    sim.data.eq_active[sim.handles.grasp_weld] = True  # held: pushes start within push_every_s
    forces = []
    for _ in range(20):
        pushes.apply(sim)
        forces.append(np.linalg.norm(sim.data.xfrc_applied[pelvis, :3]))
        sim.step_physics(10)
    assert max(forces) == pytest.approx(50.0) and min(forces) == 0.0
    assert sim.data.xfrc_applied[pelvis, 2] == 0.0


def test_perturbation_changes_the_scene():
    env = G1LocoManipEnv(action_mode="torque", perturbation=Perturbation(object_mass_kg=2.0, friction_scale=0.5))
    env.reset(seed=0)
    assert env.sim.object_mass_kg == pytest.approx(2.0)
    assert env.sim.believed_object_mass_kg == pytest.approx(SceneConfig().object_mass_kg)  # not told
    assert env.scene_config.floor_friction == pytest.approx(0.5)
    with pytest.raises(ValueError, match="friction_scale"):
        Perturbation(friction_scale=0.0)


def test_async_vector_env_steps():
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make(ENV_ID, action_mode="task")] * 2)
    try:
        obs, infos = envs.reset(seed=[0, 1])
        assert obs.shape == (2, 88)
        for _ in range(3):
            obs, rewards, terminated, truncated, infos = envs.step(np.zeros((2, len(TASK_ACTIONS)), np.float32))
        assert obs.shape == (2, 88) and rewards.shape == (2,) and "phase" in infos
    finally:
        envs.close()


def test_sb3_subproc_vec_env_steps():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # a fresh worker process has not imported the package: "module:id" imports it (and so registers the env)
    envs = SubprocVecEnv([lambda: gym.make(f"g1_locomanip_env:{ENV_ID}")] * 2)
    try:
        obs = envs.reset()
        assert obs.shape == (2, 88)
        obs, rewards, dones, infos = envs.step(np.zeros((2, len(RESIDUAL_ACTIONS)), np.float32))
        assert rewards.shape == (2,) and not dones.any() and infos[0]["qp_status"] == "PROXQP_SOLVED"
    finally:
        envs.close()


@pytest.mark.slow
def test_nominal_capstone_end_to_end():
    """The whole task on the nominal scene, once: the env in residual mode with zero actions (the expert) until it
    ends, with the expert's own account of it (state machine, reach, lift, QP health) and the env's (status,
    termination, return)."""
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    ret, lift = 0.0, 0.0
    sim = env.unwrapped.sim
    for _ in range(3000):
        obs, reward, terminated, truncated, info = env.step(np.zeros(len(RESIDUAL_ACTIONS), np.float32))
        ret += reward
        status = env.unwrapped.status
        lift = max(lift, status.lift_m)
        if terminated or truncated:
            break
    assert terminated and info["success"] and not info["fallen"] and not info["dropped"]
    assert info["placement_error_m"] < 0.05 and info["qp_failures_total"] == 0 and info["stage"] == 3
    assert status.placed and status.stepped_back and status.retreat_m >= 0.4 and not sim.grasp_active
    # every stage's progress (weights 1 + 1 + 2 + 2 + 4) + the success bonus 10, less a little effort
    assert 19.0 < ret < 20.0, ret
    expert = env.unwrapped.layer.expert
    phases = [name for name, _ in expert.fsm.history]
    assert phases[:10] == ["IDLE", "WALK_TO_TABLE", "STOP_AND_STABILIZE", "REACH", "GRASP", "LIFT",
                           "WALK_WITH_OBJECT", "STOP_AND_STABILIZE_2", "PLACE", "RELEASE"]
    assert expert.fsm.grasp_error_m < 0.01 and lift >= 0.08 and expert.steps_taken >= 4 + 4
    assert expert.grasp_com_shift_m[0] > 0.0  # the payload moved the CoM target forward (held in front)
    stats = expert.loop.stats
    assert stats.failures == 0 and stats.eom_residual_max < 1e-6
    assert stats.friction_violation_max_n < 1e-6 and stats.torque_limit_violation_max_nm < 1e-6


@pytest.mark.slow
def test_backward_layout_capstone_end_to_end():
    """The seed document's layout on the nominal scene: the expert walks backward at least 0.5 m with the object,
    turns round, places it on the table behind its start and steps back, with a healthy QP throughout."""
    from g1_locomanip_env.scenarios import run_capstone

    result = run_capstone(seed=0, layout="backward")
    m = result["metrics"]
    assert result["success"] and not result["fell"], m["failure_reason"]
    assert m["layout"] == "backward" and m["carry_backward_m"] >= 0.5
    assert m["placement_error_m"] < 0.05 and m["arm_drift_max_m"] < 0.02
    assert m["object_final_position_m"][0] < -0.4  # on the table behind the start
    assert result["qp"]["failures"] == 0 and result["eom_residual_max"] < 1e-6


def test_unseeded_resets_draw_new_scenes_reproducibly():
    """A vector env's auto-reset has no seed: the next scene comes from the env's generator."""

    def scenes():
        env = G1LocoManipEnv(action_mode="torque", randomize_scene=True)
        env.reset(seed=5)
        out = [env.scene_config]
        for _ in range(2):
            env.reset()
            out.append(env.scene_config)
        return out

    a, b = scenes(), scenes()
    assert a == b and a[0] != a[1] != a[2]

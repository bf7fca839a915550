"""The Gymnasium env around the simulator: registration and the public contract, arguments, the start state and the
seeded scene, the observation layout, clipping, termination on a fall, rendering. The action modes, the expert,
rewards and vector envs: test_env_modes.py; the simulator itself: test_sim.py."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import g1_locomanip_env
from g1_locomanip_env import ENV_ID, G1LocoManipEnv, G1Sim, SceneConfig, SceneRandomization


def _torques(a):
    """A torque-mode action: normalised torques, grasp off."""
    return np.append(np.asarray(a, dtype=np.float32), np.float32(-1.0))


def test_registered_and_contract():
    env = gym.make(ENV_ID)
    base = env.unwrapped
    assert isinstance(base.sim, G1Sim)
    assert isinstance(base.model, mujoco.MjModel) and base.model is base.sim.model
    assert isinstance(base.data, mujoco.MjData) and base.data is base.sim.data
    robot = base.robot
    assert robot is base.sim.robot
    q, v = base.pinocchio_state()
    assert q.shape == (30,) and v.shape == (29,)
    assert robot.total_mass > 30 and robot.mass_matrix(q).shape == (29, 29)
    assert robot.nle(q, v).shape == (29,) and robot.com(q).shape == (3,)
    assert robot.fk_frame(q, "left_rubber_hand").translation.shape == (3,)
    assert env.spec.max_episode_steps == g1_locomanip_env.MAX_EPISODE_STEPS
    env.close()


def test_reset_applies_the_seeded_scene():
    env = G1LocoManipEnv(randomize_scene=True, action_mode="torque")
    env.reset(seed=5)
    expected = SceneRandomization().sample(SceneConfig(), 5)
    assert env.scene_config == expected
    assert env.sim.object_mass_kg == pytest.approx(expected.object_mass_kg)
    np.testing.assert_allclose(env.data.xpos[env.sim.handles.object_body][:2], expected.object_xy_m, atol=1e-9)
    assert env.status.stage == 0 and not env.status.held and not env.status.success
    env.reset(seed=0)
    assert env.scene_config == SceneConfig()
    env.reset(seed=0, options={"object_mass_kg": 0.9})
    assert env.sim.object_mass_kg == pytest.approx(0.9) == env.sim.believed_object_mass_kg
    with pytest.raises(ValueError, match="object_mass_kg"):
        env.reset(options={"object_mass_kg": -1.0})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"gravity": 0.0})
    env.close()


def test_torque_free_robot_falls_and_the_episode_ends():
    env = G1LocoManipEnv(action_mode="torque")
    env.reset(seed=0)
    for _ in range(200):
        *_, terminated, _, info = env.step(_torques(np.zeros(23)))
        if terminated:
            break
    assert terminated and info["fallen"] and not info["success"], "a torque-free robot must fall and terminate"
    assert info["reward_fall"] == -env.reward_config.fall


def test_out_of_range_action_is_clipped():
    env = G1LocoManipEnv(action_mode="torque")
    env.reset(seed=0)
    obs_big = env.step(_torques(np.full(23, 5.0)))[0]
    np.testing.assert_allclose(env.sim.bridge.read_torques(env.data), env.robot.tau_max)
    env.reset(seed=0)
    obs_one = env.step(_torques(np.ones(23)))[0]
    np.testing.assert_array_equal(obs_big, obs_one)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"action_mode": "joystick"}, "action_mode must be one of"),
        ({"render_mode": "ansi"}, "render_mode must be None or one of"),  # human: tests/test_view.py
        ({"control_dt": 0.003}, "control_dt"),
        ({"control_dt": -1.0}, "control_dt"),
        ({"width": 0}, "width"),
        ({"camera": "drone"}, "camera must be one of"),
        ({"fall_height_m": float("nan")}, "fall_height_m"),
        ({"scene": "table"}, "scene must be a SceneConfig"),
        ({"perturbation": 3}, "perturbation must be a Perturbation"),
        ({"criteria": {"lift_m": 0.1}}, "criteria must be a TaskCriteria"),
        ({"drop_height_m": -1.0}, "drop_height_m"),
        ({"layout": "behind"}, "layout must be one of"),
    ],
)
def test_invalid_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        G1LocoManipEnv(**kwargs)


def test_layout_argument_places_the_table_behind_the_start():
    """``layout="backward"``: the place table behind the start in the model, the expert told to place facing -x;
    ``"random"``: the layout follows the reset seed."""
    from g1_locomanip_env.config import choose_layout

    env = G1LocoManipEnv(layout="backward", randomize_scene=True)
    env.reset(seed=4)
    sim = env.sim
    assert env.layout_name == "backward" and env.scene_config.place_heading_deg == 180.0
    top = sim.data.geom_xpos[sim.handles.place_table_top]
    assert top[0] < -0.4 and sim.data.site_xpos[sim.handles.place_target_site][0] < -0.4
    assert env.layer.expert.geometry.place_heading == pytest.approx(np.pi)
    env = G1LocoManipEnv(action_mode="torque", layout="random", randomize_scene=True)
    for seed in (1, 2, 3, 4, 5):
        env.reset(seed=seed)
        assert env.layout_name == choose_layout("random", seed)
        assert (env.scene_config.place_heading_deg == 180.0) == (env.layout_name == "backward")


def test_drop_height_argument_sets_the_criterion():
    env = G1LocoManipEnv(action_mode="torque", drop_height_m=0.3)
    assert env.criteria.drop_height_m == 0.3


def test_observation_layout():
    env = G1LocoManipEnv(action_mode="torque")
    obs, _ = env.reset(seed=0)
    s = env.OBS_SLICES
    q, v = env.pinocchio_state()
    np.testing.assert_allclose(obs[s["joint_pos"]], q[7:], atol=1e-6)
    np.testing.assert_allclose(obs[s["gravity_base"]], [0, 0, -1], atol=1e-6)
    assert obs[s["base_height"]][0] == pytest.approx(q[2], abs=1e-6)
    assert obs[s["phase"]][0] == 1.0 and obs[s["phase"]].sum() == 1.0  # IDLE
    np.testing.assert_array_equal(obs[s["contacts"]], [1.0, 1.0, 0.0, 0.0])  # both feet down, nothing held
    assert env.observation_space.contains(obs)


def test_rendered_frame():
    env = G1LocoManipEnv(render_mode="rgb_array", width=160, height=120, camera="overview")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 10
    env.close()
    assert G1LocoManipEnv().render() is None  # no render mode

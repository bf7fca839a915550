"""The Gymnasium env's simulator layer (torque mode): registration, scene, weld, bad input, determinism, rendering.
The action modes, the expert and the vector envs: test_env_modes.py."""


import gymnasium as gym
import mujoco
import numpy as np
import pytest

import g1_locomanip_env
from controllers.robot_description import FEET, contact_frame_names
from g1_locomanip_env import ENV_ID, G1LocoManipEnv, SceneConfig, TableConfig


def test_registered_and_contract():
    env = gym.make(ENV_ID)
    assert isinstance(env.unwrapped.model, mujoco.MjModel)
    assert isinstance(env.unwrapped.data, mujoco.MjData)
    robot = env.unwrapped.robot
    q, v = env.unwrapped.pinocchio_state()
    assert q.shape == (30,) and v.shape == (29,)
    assert robot.total_mass > 30 and robot.mass_matrix(q).shape == (29, 29)
    assert robot.nle(q, v).shape == (29,) and robot.com(q).shape == (3,)
    assert robot.fk_frame(q, "left_rubber_hand").translation.shape == (3,)
    assert env.spec.max_episode_steps == g1_locomanip_env.MAX_EPISODE_STEPS
    env.close()


def test_scene_matches_config(env):
    cfg = env.scene_config
    env.reset(seed=0)
    m, d = env.model, env.data
    top = m.geom("pick_table_top")
    assert d.geom_xpos[top.id][2] + top.size[2] == pytest.approx(cfg.pick_table.height_m)
    assert d.geom_xpos[top.id][0] - top.size[0] == pytest.approx(cfg.pick_table.near_edge_x_m)
    obj = env.handles.object_body
    assert m.body_mass[obj] == pytest.approx(cfg.object_mass_kg)
    np.testing.assert_allclose(d.xpos[obj][:2], cfg.object_xy_m)
    assert d.xpos[obj][2] == pytest.approx(cfg.pick_table.height_m + cfg.object_half_size_m[2])
    np.testing.assert_allclose(d.site_xpos[env.handles.place_target_site][:2], cfg.place_target_xy_m)
    # stand keyframe: the lowest foot sphere touches the floor, all eight within 1 mm of it
    bottoms = [d.geom_xpos[m.geom(n).id][2] - m.geom(n).size[0] for f in FEET for n in contact_frame_names(f)]
    assert min(bottoms) == pytest.approx(0.0, abs=1e-9) and max(bottoms) < 1e-3


def test_only_meaningful_pairs_collide():
    env = G1LocoManipEnv(action_mode="torque")
    env.reset(seed=0)
    for _ in range(100):  # let the robot fall: limbs hit the floor, only feet/hands may register contacts
        env.step(np.append(env.action_space.sample()[:23] * 0.3, -1.0))
    m, d = env.model, env.data
    feet = {g for geoms in env.handles.foot_geoms for g in geoms}
    allowed_robot = feet | set(env.handles.hand_geoms)
    robot_bodies = {m.body(i).id for i in range(m.nbody) if m.body_rootid[i] == m.body("pelvis").id}
    for c in d.contact[: d.ncon]:
        for g in (c.geom1, c.geom2):
            if m.geom_bodyid[g] in robot_bodies:
                assert g in allowed_robot, m.geom(g).name
        assert not (m.geom_bodyid[c.geom1] in robot_bodies and m.geom_bodyid[c.geom2] in robot_bodies)


def test_robot_rests_on_floor_then_falls_without_torque():
    env = G1LocoManipEnv(action_mode="torque")
    env.reset(seed=0)
    m, d = env.model, env.data
    mujoco.mj_step(m, d, nstep=5)
    floor_contacts = [c for c in d.contact[: d.ncon] if env.handles.floor_geom in (c.geom1, c.geom2)]
    assert len(floor_contacts) == 8  # all foot spheres carry load
    for _ in range(200):
        *_, terminated, _, _ = env.step(_torques(np.zeros(23)))
        if terminated:
            break
    assert terminated, "a torque-free robot must fall and terminate the episode"


def test_weld_toggles_and_holds_found_pose():
    env = G1LocoManipEnv(action_mode="torque")
    env.reset(seed=0)
    m, d = env.model, env.data
    hand, obj = m.body("left_rubber_hand").id, env.handles.object_body
    # put the box just below the hand (not touching it), then engage
    qadr = m.joint("object_joint").qposadr[0]
    d.qpos[qadr : qadr + 3] = d.xpos[hand] + d.xmat[hand].reshape(3, 3) @ np.array([0.06, 0.0, -0.16])
    mujoco.mj_forward(m, d)
    assert not env.grasp_active
    env.set_grasp(True)
    assert env.grasp_active
    mujoco.mj_forward(m, d)
    # engaging does not teleport: the weld's violation is zero at the pose it found
    assert np.abs(d.efc_pos[d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY]).max() < 1e-9
    rel0 = d.xmat[hand].reshape(3, 3).T @ (d.xpos[obj] - d.xpos[hand])
    hand0, obj0 = d.xpos[hand].copy(), d.xpos[obj].copy()
    # without gravity, launch the robot upwards: the welded box follows the hand
    m.opt.gravity[:] = 0.0
    d.qvel[m.joint("floating_base_joint").dofadr[0] + 2] = 0.5
    mujoco.mj_step(m, d, nstep=100)
    rel1 = d.xmat[hand].reshape(3, 3).T @ (d.xpos[obj] - d.xpos[hand])
    assert d.xpos[hand][2] - hand0[2] > 0.05
    assert d.xpos[obj][2] - obj0[2] > 0.04  # lifted off the table with the hand
    assert np.linalg.norm(rel1 - rel0) < 0.002
    env.set_grasp(False)
    assert not env.grasp_active
    env.reset(seed=0)
    assert not env.grasp_active


def _snapshot(env):
    return env.data.qpos.copy(), env.data.qvel.copy(), env.data.time, env.data.ctrl.copy()


def _torques(a):
    """A torque-mode action: normalised torques, grasp off."""
    return np.append(np.asarray(a, dtype=np.float32), np.float32(-1.0))


@pytest.mark.parametrize("bad", [np.full(24, np.nan), np.full(24, np.inf), np.zeros(23), np.zeros((24, 1))])
def test_bad_action_rejected_state_unchanged(env, bad):
    env.reset(seed=0)
    env.step(_torques(np.full(23, 0.05)))
    before = _snapshot(env)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)
    after = _snapshot(env)
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)


def test_out_of_range_action_is_clipped():
    env = G1LocoManipEnv(action_mode="torque")
    env.reset(seed=0)
    big = _torques(np.full(23, 5.0))
    obs_big = env.step(big)[0]
    np.testing.assert_allclose(env.bridge.read_torques(env.data), env.robot.tau_max)
    assert not env.grasp_active  # grasp on, but the hand is nowhere near the object: ignored
    env.reset(seed=0)
    obs_one = env.step(_torques(np.ones(23)))[0]
    np.testing.assert_array_equal(obs_big, obs_one)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"action_mode": "joystick"}, "action_mode must be one of"),
        ({"render_mode": "human"}, "render_mode"),
        ({"control_dt": 0.003}, "control_dt"),
        ({"control_dt": -1.0}, "control_dt"),
        ({"width": 0}, "width"),
        ({"camera": "drone"}, "camera must be one of"),
        ({"fall_height_m": float("nan")}, "fall_height_m"),
        ({"scene": "table"}, "scene must be a SceneConfig"),
        ({"perturbation": 3}, "perturbation must be a Perturbation"),
        ({"drop_height_m": -1.0}, "drop_height_m"),
    ],
)
def test_invalid_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        G1LocoManipEnv(**kwargs)


def test_invalid_scene_config_raises():
    with pytest.raises(ValueError, match="object_xy_m"):
        SceneConfig(object_xy_m=(3.0, 0.0))
    with pytest.raises(ValueError, match="height_m"):
        TableConfig(near_edge_x_m=1.0, center_y_m=0.0, depth_m=0.5, width_m=0.5, height_m=-0.7)


def test_reward_is_sum_of_terms_and_seeded_runs_are_deterministic():
    def rollout():
        env = G1LocoManipEnv(action_mode="torque")
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(3)
        out = [obs]
        for _ in range(20):
            obs, reward, terminated, truncated, info = env.step(_torques(rng.uniform(-0.2, 0.2, 23)))
            terms = sum(v for k, v in info.items() if k.startswith("reward_"))
            assert reward == pytest.approx(terms)
            out.append(obs)
        return np.array(out)

    np.testing.assert_array_equal(rollout(), rollout())


def test_observation_layout(env):
    obs, _ = env.reset(seed=0)
    s = env.OBS_SLICES
    q, v = env.pinocchio_state()
    np.testing.assert_allclose(obs[s["joint_pos"]], q[7:], atol=1e-6)
    np.testing.assert_allclose(obs[s["gravity_base"]], [0, 0, -1], atol=1e-6)
    assert obs[s["base_height"]][0] == pytest.approx(q[2], abs=1e-6)
    assert env.observation_space.contains(obs)


def test_rendered_frame_is_not_blank():
    env = G1LocoManipEnv(render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 10 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 100

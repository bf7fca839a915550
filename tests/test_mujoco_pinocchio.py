"""MuJoCo and Pinocchio describe the same robot: mass, CoM, frame poses, kinetic energy, gravity, mass matrix."""

import mujoco
import numpy as np
import pytest

from controllers.robot_description import ACTUATED_JOINTS, FEET, HANDS, urdf_joint_limits
from controllers.robot_model import G1WholeBodyModel
from g1_locomanip_env import G1LocoManipEnv, SimConfig
from g1_locomanip_env.bridge import MujocoPinocchioBridge
from tests.conftest import random_state

BODIES = ("pelvis", "torso_link", *FEET, *HANDS, "left_elbow_link", "right_knee_link")


def _set(env, q, v):
    env.bridge.set_state(env.data, q, v)
    mujoco.mj_forward(env.model, env.data)


def _mj_mass_matrix(env) -> np.ndarray:
    M = np.zeros((env.model.nv, env.model.nv))
    mujoco.mj_fullM(env.model, env.data, M)  # NOTE: MuJoCo 4 signature (m, d, dst)
    dofs = env.bridge.mj_dofs
    return M[np.ix_(dofs, dofs)]


def _velocity_map(env) -> np.ndarray:
    """T with v_pin = T v_mj (robot dofs)."""
    T = np.eye(env.robot.nv)
    T[0:3, 0:3] = env.bridge.base_rotation(env.data).T
    return T


@pytest.mark.parametrize("seed", range(3))
def test_kinematics_agree_at_random_states(env, seed):
    q, v = random_state(env.robot, np.random.default_rng(seed))
    _set(env, q, v)
    for name in BODIES:
        T = env.robot.fk_frame(q, name)
        body = env.model.body(name).id
        np.testing.assert_allclose(T.translation, env.data.xpos[body], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(T.rotation, env.data.xmat[body].reshape(3, 3), atol=1e-6, err_msg=name)
    for foot in FEET:
        site = env.model.site(foot.split("_")[0] + "_sole").id
        np.testing.assert_allclose(
            env.robot.fk_frame(q, foot.split("_")[0] + "_sole").translation, env.data.site_xpos[site], atol=1e-6
        )
    pelvis = env.model.body("pelvis").id
    np.testing.assert_allclose(env.robot.com(q), env.data.subtree_com[pelvis], atol=1e-6)
    assert env.robot.total_mass == pytest.approx(env.model.body_subtreemass[pelvis], abs=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_dynamics_agree_at_random_states(env, seed):
    q, v = random_state(env.robot, np.random.default_rng(10 + seed))
    _set(env, q, v)
    qvel = env.data.qvel[env.bridge.mj_dofs]
    M_mj = _mj_mass_matrix(env)
    ke_mj = 0.5 * qvel @ M_mj @ qvel
    assert env.robot.kinetic_energy(q, v) == pytest.approx(ke_mj, rel=1e-9)
    T = _velocity_map(env)
    np.testing.assert_allclose(T.T @ env.robot.mass_matrix(q) @ T, M_mj, atol=1e-9)
    # Gravity: at zero velocity MuJoCo's bias force is the gravity force; it maps with T^T.
    _set(env, q, np.zeros_like(v))
    g_mj = env.data.qfrc_bias[env.bridge.mj_dofs]
    g_pin = env.robot.nle(q, np.zeros_like(v))
    np.testing.assert_allclose(env.bridge.generalized_force_to_mujoco(env.data, g_pin), g_mj, atol=1e-8)
    np.testing.assert_allclose(env.bridge.generalized_force_to_pinocchio(env.data, g_mj), g_pin, atol=1e-8)


def test_state_round_trip(env):
    q, v = random_state(env.robot, np.random.default_rng(5))
    env.bridge.set_state(env.data, q, v)
    q2, v2 = env.pinocchio_state()
    np.testing.assert_allclose(q2, q, atol=1e-15)
    np.testing.assert_allclose(v2, v, atol=1e-14)
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    env.bridge.set_state(env.data, q2, v2)
    np.testing.assert_allclose(env.data.qpos, qpos, atol=1e-15)
    np.testing.assert_allclose(env.data.qvel, qvel, atol=1e-14)


def test_joint_maps_and_limits(env):
    limits = urdf_joint_limits()
    for i, name in enumerate(ACTUATED_JOINTS):
        joint = env.model.joint(name)
        np.testing.assert_allclose(joint.range, limits[name][:2])
        np.testing.assert_allclose(joint.range, [env.robot.q_lower[i], env.robot.q_upper[i]])
        act = env.model.actuator(name)
        assert act.trnid[0] == joint.id
        np.testing.assert_allclose(act.ctrlrange, [-limits[name][2], limits[name][2]])
    np.testing.assert_allclose(env.bridge.tau_limit, env.robot.tau_max)


def test_torques_written_by_name(env):
    tau = np.linspace(-1, 1, 23) * env.robot.tau_max * 0.5
    env.bridge.write_torques(env.data, tau)
    for i, name in enumerate(ACTUATED_JOINTS):
        assert env.data.ctrl[env.model.actuator(name).id] == pytest.approx(tau[i])
    np.testing.assert_allclose(env.bridge.read_torques(env.data), tau)
    before = env.data.ctrl.copy()
    with pytest.raises(ValueError, match="non-finite"):
        env.bridge.write_torques(env.data, np.full(23, np.nan))
    with pytest.raises(ValueError, match="shape"):
        env.bridge.write_torques(env.data, np.zeros(22))
    np.testing.assert_array_equal(env.data.ctrl, before)


def test_armature_mirrored_in_both_engines():
    armature = {name: 0.01 for name in ACTUATED_JOINTS}
    env = G1LocoManipEnv(sim=SimConfig(armature=armature), action_mode="torque")
    assert isinstance(env.bridge, MujocoPinocchioBridge)
    q, v = random_state(env.robot, np.random.default_rng(7))
    _set(env, q, v)
    T = _velocity_map(env)
    np.testing.assert_allclose(T.T @ env.robot.mass_matrix(q) @ T, _mj_mass_matrix(env), atol=1e-9)
    assert not np.allclose(G1WholeBodyModel().mass_matrix(q), env.robot.mass_matrix(q))
    for name in ACTUATED_JOINTS:
        assert env.model.dof_armature[env.model.joint(name).dofadr[0]] == pytest.approx(0.01)

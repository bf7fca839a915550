"""MuJoCo and Pinocchio describe the same robot: mass, CoM, frame poses, kinetic energy, gravity, mass matrix."""

import mujoco
import numpy as np
import pytest

from controllers.robot_description import ACTUATED_JOINTS, FEET, HANDS, urdf_joint_limits
from controllers.robot_model import G1WholeBodyModel
from g1_locomanip_env import G1Sim, SimConfig
from g1_locomanip_env.bridge import MujocoPinocchioBridge
from tests.conftest import random_state

BODIES = ("pelvis", "torso_link", *FEET, *HANDS, "left_elbow_link", "right_knee_link")


def _set(sim, q, v):
    sim.set_state(q, v)


def _mj_mass_matrix(sim) -> np.ndarray:
    M = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, sim.data, M)  # NOTE: MuJoCo 4 signature (m, d, dst)
    dofs = sim.bridge.mj_dofs
    return M[np.ix_(dofs, dofs)]


def _velocity_map(sim) -> np.ndarray:
    """T with v_pin = T v_mj (robot dofs)."""
    T = np.eye(sim.robot.nv)
    T[0:3, 0:3] = sim.bridge.base_rotation(sim.data).T
    return T


@pytest.mark.parametrize("seed", range(3))
def test_kinematics_agree_at_random_states(sim, seed):
    q, v = random_state(sim.robot, np.random.default_rng(seed))
    _set(sim, q, v)
    for name in BODIES:
        T = sim.robot.fk_frame(q, name)
        body = sim.model.body(name).id
        np.testing.assert_allclose(T.translation, sim.data.xpos[body], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(T.rotation, sim.data.xmat[body].reshape(3, 3), atol=1e-6, err_msg=name)
    for foot in FEET:
        site = sim.model.site(foot.split("_")[0] + "_sole").id
        np.testing.assert_allclose(
            sim.robot.fk_frame(q, foot.split("_")[0] + "_sole").translation, sim.data.site_xpos[site], atol=1e-6
        )
    pelvis = sim.model.body("pelvis").id
    np.testing.assert_allclose(sim.robot.com(q), sim.data.subtree_com[pelvis], atol=1e-6)
    assert sim.robot.total_mass == pytest.approx(sim.model.body_subtreemass[pelvis], abs=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_dynamics_agree_at_random_states(sim, seed):
    q, v = random_state(sim.robot, np.random.default_rng(10 + seed))
    _set(sim, q, v)
    qvel = sim.data.qvel[sim.bridge.mj_dofs]
    M_mj = _mj_mass_matrix(sim)
    ke_mj = 0.5 * qvel @ M_mj @ qvel
    assert sim.robot.kinetic_energy(q, v) == pytest.approx(ke_mj, rel=1e-9)
    T = _velocity_map(sim)
    np.testing.assert_allclose(T.T @ sim.robot.mass_matrix(q) @ T, M_mj, atol=1e-9)
    # Gravity: at zero velocity MuJoCo's bias force is the gravity force; it maps with T^T.
    _set(sim, q, np.zeros_like(v))
    g_mj = sim.data.qfrc_bias[sim.bridge.mj_dofs]
    g_pin = sim.robot.nle(q, np.zeros_like(v))
    np.testing.assert_allclose(sim.bridge.generalized_force_to_mujoco(sim.data, g_pin), g_mj, atol=1e-8)
    np.testing.assert_allclose(sim.bridge.generalized_force_to_pinocchio(sim.data, g_mj), g_pin, atol=1e-8)


def test_state_round_trip(sim):
    q, v = random_state(sim.robot, np.random.default_rng(5))
    sim.bridge.set_state(sim.data, q, v)
    q2, v2 = sim.pinocchio_state()
    np.testing.assert_allclose(q2, q, atol=1e-15)
    np.testing.assert_allclose(v2, v, atol=1e-14)
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
    sim.bridge.set_state(sim.data, q2, v2)
    np.testing.assert_allclose(sim.data.qpos, qpos, atol=1e-15)
    np.testing.assert_allclose(sim.data.qvel, qvel, atol=1e-14)


def test_joint_maps_and_limits(sim):
    limits = urdf_joint_limits()
    for i, name in enumerate(ACTUATED_JOINTS):
        joint = sim.model.joint(name)
        np.testing.assert_allclose(joint.range, limits[name][:2])
        np.testing.assert_allclose(joint.range, [sim.robot.q_lower[i], sim.robot.q_upper[i]])
        act = sim.model.actuator(name)
        assert act.trnid[0] == joint.id
        np.testing.assert_allclose(act.ctrlrange, [-limits[name][2], limits[name][2]])
    np.testing.assert_allclose(sim.bridge.tau_limit, sim.robot.tau_max)


def test_torques_written_by_name(sim):
    tau = np.linspace(-1, 1, 23) * sim.robot.tau_max * 0.5
    sim.bridge.write_torques(sim.data, tau)
    for i, name in enumerate(ACTUATED_JOINTS):
        assert sim.data.ctrl[sim.model.actuator(name).id] == pytest.approx(tau[i])
    np.testing.assert_allclose(sim.bridge.read_torques(sim.data), tau)
    before = sim.data.ctrl.copy()
    with pytest.raises(ValueError, match="non-finite"):
        sim.bridge.write_torques(sim.data, np.full(23, np.nan))
    with pytest.raises(ValueError, match="shape"):
        sim.bridge.write_torques(sim.data, np.zeros(22))
    np.testing.assert_array_equal(sim.data.ctrl, before)


def test_armature_mirrored_in_both_engines():
    armature = {name: 0.01 for name in ACTUATED_JOINTS}
    sim = G1Sim(config=SimConfig(armature=armature))
    assert isinstance(sim.bridge, MujocoPinocchioBridge)
    q, v = random_state(sim.robot, np.random.default_rng(7))
    _set(sim, q, v)
    T = _velocity_map(sim)
    np.testing.assert_allclose(T.T @ sim.robot.mass_matrix(q) @ T, _mj_mass_matrix(sim), atol=1e-9)
    assert not np.allclose(G1WholeBodyModel().mass_matrix(q), sim.robot.mass_matrix(q))
    for name in ACTUATED_JOINTS:
        assert sim.model.dof_armature[sim.model.joint(name).dofadr[0]] == pytest.approx(0.01)

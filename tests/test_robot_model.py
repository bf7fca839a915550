"""The Pinocchio model on its own: description facts, derivatives against finite differences, payload CoM."""

import numpy as np
import pinocchio as pin
import pytest

from controllers.robot_description import ACTUATED_JOINTS, FEET, HANDS, LOCKED_JOINTS, urdf_joint_limits
from controllers.robot_model import G1WholeBodyModel
from tests.conftest import random_state


def test_description_facts(robot):
    assert len(ACTUATED_JOINTS) == 23 and len(LOCKED_JOINTS) == 6
    assert (robot.nq, robot.nv, robot.na) == (30, 29, 23)
    assert robot.S.shape == (23, 29)
    np.testing.assert_array_equal(robot.S[:, 6:], np.eye(23))
    assert robot.total_mass == pytest.approx(33.34, abs=0.01)
    limits = urdf_joint_limits()
    np.testing.assert_allclose(robot.tau_max, [limits[n][2] for n in ACTUATED_JOINTS])
    np.testing.assert_allclose(robot.q_lower, [limits[n][0] for n in ACTUATED_JOINTS])
    np.testing.assert_allclose(robot.q_upper, [limits[n][1] for n in ACTUATED_JOINTS])
    for name in ("pelvis", "torso_link", *FEET, *HANDS, "left_sole", "right_foot_contact_3"):
        robot.frame_id(name)


def test_unknown_frame_lists_valid_names(robot):
    with pytest.raises(ValueError, match="unknown frame 'nose'.*left_rubber_hand"):
        robot.fk_frame(robot.neutral(), "nose")


def test_mass_matrix_symmetric_positive(robot):
    q, _ = random_state(robot, np.random.default_rng(0))
    M = robot.mass_matrix(q)
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("frame", ["left_rubber_hand", "right_sole", "torso_link", "left_foot_contact_2"])
def test_frame_jacobian_and_drift_match_finite_differences(robot, frame):
    """J v is the frame twist [p_dot; omega] in world axes, and J_dot v its rate of change at qdd = 0."""
    rng = np.random.default_rng(1)
    q, v = random_state(robot, rng)
    eps = 1e-6
    J = robot.jacobian_frame(q, frame)
    drift = robot.frame_drift(q, v, frame)
    T0 = robot.fk_frame(q, frame)
    T1 = robot.fk_frame(pin.integrate(robot.model, q, v * eps), frame)
    p_dot = (T1.translation - T0.translation) / eps
    omega = pin.log3(T1.rotation @ T0.rotation.T) / eps  # world-axes angular velocity
    np.testing.assert_allclose(J @ v, np.concatenate([p_dot, omega]), atol=1e-4)
    q1 = pin.integrate(robot.model, q, v * eps)
    J1 = robot.jacobian_frame(q1, frame)
    # v is constant along the path in Pinocchio's tangent space, so d/dt (J v) = J_dot v.
    np.testing.assert_allclose((J1 @ v - J @ v) / eps, drift, atol=2e-3 * (1 + np.abs(drift).max()))


def test_com_jacobian_and_drift_match_finite_differences(robot):
    q, v = random_state(robot, np.random.default_rng(2))
    eps = 1e-6
    Jc, drift, c0 = robot.jacobian_com(q), robot.com_drift(q, v), robot.com(q)
    q1 = pin.integrate(robot.model, q, v * eps)
    np.testing.assert_allclose(Jc @ v, (robot.com(q1) - c0) / eps, atol=1e-4)
    np.testing.assert_allclose(robot.com_velocity(q, v), Jc @ v, atol=1e-10)
    np.testing.assert_allclose(
        (robot.jacobian_com(q1) @ v - Jc @ v) / eps, drift, atol=2e-3 * (1 + np.abs(drift).max())
    )


def test_nle_is_rnea_at_zero_acceleration(robot):
    q, v = random_state(robot, np.random.default_rng(3))
    tau = pin.rnea(robot.model, robot.model.createData(), q, v, np.zeros(robot.nv))
    np.testing.assert_allclose(robot.nle(q, v), tau, atol=1e-9)


def test_com_with_load(robot):
    q = robot.neutral()
    c = robot.com(q)
    hand = robot.fk_frame(q, "left_rubber_hand")
    offset = np.array([0.05, 0.0, 0.0])
    c_load = robot.compute_com_with_load(q, 0.5, "left_rubber_hand", offset)
    expected = (robot.total_mass * c + 0.5 * hand.act(offset)) / (robot.total_mass + 0.5)
    np.testing.assert_allclose(c_load, expected, atol=1e-12)
    np.testing.assert_allclose(robot.compute_com_with_load(q, 0.0, "left_rubber_hand", offset), c, atol=1e-12)
    with pytest.raises(ValueError, match="mass"):
        robot.compute_com_with_load(q, -1.0, "left_rubber_hand", offset)


def test_armature_validated_and_on_the_diagonal():
    model = G1WholeBodyModel(armature={"left_knee_joint": 0.02})
    bare = G1WholeBodyModel()
    q = bare.neutral()
    diff = model.mass_matrix(q) - bare.mass_matrix(q)
    knee = 6 + ACTUATED_JOINTS.index("left_knee_joint")
    assert diff[knee, knee] == pytest.approx(0.02)
    diff[knee, knee] = 0.0
    assert np.abs(diff).max() < 1e-12
    with pytest.raises(ValueError, match="unknown joint 'elbow'"):
        G1WholeBodyModel(armature={"elbow": 0.1})


def test_controllers_import_no_simulator():
    """controllers/ is numpy + Pinocchio + QP solvers only: importing all of it loads neither mujoco nor gymnasium."""
    import subprocess
    import sys

    code = (
        "import sys, controllers, controllers.gait, controllers.ik, controllers.locomotion, controllers.diagnostics;"
        "bad = [m for m in ('mujoco', 'gymnasium') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_motor_armature_follows_each_joints_motor():
    """The reflected rotor inertia of each joint's motor, told by the URDF's effort limit (88 N m: 7520-14,
    139: 7520-22, 25: 5020, 35: the ankles' two 5020s)."""
    from controllers.robot_description import MOTOR_ARMATURE, MOTOR_REFLECTED_INERTIA

    motor_by_effort = {88.0: MOTOR_REFLECTED_INERTIA["7520-14"], 139.0: MOTOR_REFLECTED_INERTIA["7520-22"],
                       25.0: MOTOR_REFLECTED_INERTIA["5020"], 35.0: 2 * MOTOR_REFLECTED_INERTIA["5020"]}
    limits = urdf_joint_limits()
    for name in ACTUATED_JOINTS:
        assert MOTOR_ARMATURE[name] == pytest.approx(motor_by_effort[limits[name][2]]), name
    # J_rotor (n1 n2)^2 dominates: e.g. the 5020's rotor 0.139e-4 kg m^2 through 16:1
    assert MOTOR_REFLECTED_INERTIA["5020"] == pytest.approx(0.139e-4 * 16.0**2, rel=0.02)

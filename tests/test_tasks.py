"""Tasks: Jacobians and drifts against finite differences, zero error at the reference, PD sign, validation."""

import numpy as np
import pinocchio as pin
import pytest

from controllers.tasks import AngularMomentumTask, CoMTask, FrameTask, OrientationTask, PostureTask
from controllers.trajectory import QuinticSegment, SO3Path
from tests.conftest import random_state


def _value(task, robot, q):
    """The task's measured quantity at q, as a point on its manifold."""
    if isinstance(task, CoMTask):
        return robot.com(q)
    if isinstance(task, FrameTask):
        return robot.fk_frame(q, task.frame)
    if isinstance(task, OrientationTask):
        return robot.fk_frame(q, task.frame).rotation
    return q[7:].copy()


def _rate(task, x0, x1, eps):
    """Finite-difference rate of the task quantity in the task's (world-axes) tangent space."""
    if isinstance(task, FrameTask):
        return np.concatenate([(x1.translation - x0.translation) / eps, pin.log3(x1.rotation @ x0.rotation.T) / eps])
    if isinstance(task, OrientationTask):
        return pin.log3(x1 @ x0.T) / eps
    return (x1 - x0) / eps


def _tasks(robot):
    return [CoMTask(), FrameTask("left_rubber_hand"), FrameTask("right_sole"), OrientationTask("pelvis"),
            OrientationTask("torso_link"), PostureTask(robot.na)]


def test_angular_momentum_task_matches_pinocchio_and_finite_differences(robot):
    """L = A_G[3:] v is Pinocchio's centroidal angular momentum; its rate at qdd = 0 is the task's drift."""
    q, v = random_state(robot, np.random.default_rng(40))
    robot.update(q, v)
    task = AngularMomentumTask()
    _, e_dot, J, drift = task.error_terms(robot)
    J, drift = J.copy(), drift.copy()
    momentum = pin.computeCentroidalMomentum(robot.model, robot.model.createData(), q, v)
    np.testing.assert_allclose(J @ v, momentum.angular, atol=1e-10)
    np.testing.assert_allclose(e_dot, -momentum.angular, atol=1e-10)
    eps = 1e-6
    robot.update(pin.integrate(robot.model, q, v * eps), v)
    J1 = task.error_terms(robot)[2]
    np.testing.assert_allclose((J1 @ v - J @ v) / eps, drift, atol=2e-3 * (1 + np.abs(drift).max()))
    np.testing.assert_allclose(robot.centroidal_drift(robot.q, v)[3:], task.error_terms(robot)[3], atol=1e-12)


@pytest.mark.parametrize("index", range(6))
def test_jacobian_and_drift_match_finite_differences(robot, index):
    task = _tasks(robot)[index]
    q, v = random_state(robot, np.random.default_rng(20 + index))
    eps = 1e-6
    robot.update(q, v)
    _, _, J, drift = task.error_terms(robot)
    J, drift = J.copy(), drift.copy()
    q1 = pin.integrate(robot.model, q, v * eps)
    np.testing.assert_allclose(J @ v, _rate(task, _value(task, robot, q), _value(task, robot, q1), eps), atol=1e-4)
    robot.update(q1, v)
    J1 = task.error_terms(robot)[2]
    np.testing.assert_allclose((J1 @ v - J @ v) / eps, drift, atol=2e-3 * (1 + np.abs(drift).max()))


def test_zero_error_at_reference_and_pd_pulls_towards_it(robot):
    q, v = random_state(robot, np.random.default_rng(3))
    robot.update(q, np.zeros_like(v))
    hand = FrameTask("left_rubber_hand", kp=100.0)
    hand.set_reference(robot.fk_frame(q, "left_rubber_hand"))
    e, e_dot, _, _ = hand.error_terms(robot)
    np.testing.assert_allclose(e, 0, atol=1e-12)
    np.testing.assert_allclose(hand.compute(robot).rhs + robot.frame_drift(q, np.zeros_like(v), "left_rubber_hand"),
                               0, atol=1e-9)
    target = robot.fk_frame(q, "left_rubber_hand")
    target.translation = target.translation + np.array([0.05, 0.0, 0.0])
    hand.set_reference(target)
    e = hand.error_terms(robot)[0]
    np.testing.assert_allclose(e[:3], [0.05, 0, 0], atol=1e-12)
    assert hand.desired_acceleration(e, np.zeros(6))[0] == pytest.approx(100.0 * 0.05)
    com = CoMTask(kp=50.0)
    assert com.kd[0] == pytest.approx(2 * np.sqrt(50.0))


def test_gains_and_references_validated(robot):
    with pytest.raises(ValueError, match="kp must be finite and >= 0"):
        CoMTask(kp=-1.0)
    with pytest.raises(ValueError, match=r"weight must be a scalar or have shape \(6,\)"):
        FrameTask("left_sole", weight=[1.0, 2.0])
    with pytest.raises(ValueError, match="reference position"):
        CoMTask().set_reference([0.0, np.nan, 1.0])
    with pytest.raises(ValueError, match="pinocchio.SE3"):
        FrameTask("left_sole").set_reference(np.eye(4))
    with pytest.raises(ValueError, match="rotation matrix"):
        OrientationTask("pelvis").set_reference(2 * np.eye(3))
    task = FrameTask("not_a_frame")
    with pytest.raises(ValueError, match="unknown frame 'not_a_frame'"):
        robot.update(robot.neutral(), np.zeros(robot.nv))
        task.compute(robot)


def test_reference_setters_store_copies():
    task = CoMTask()
    p = np.array([0.1, 0.2, 0.3])
    task.set_reference(p)
    p[0] = 9.0
    assert task.position_ref[0] == pytest.approx(0.1)


def test_quintic_boundary_conditions():
    p0, p1 = np.array([0.0, 1.0]), np.array([1.0, -1.0])
    seg = QuinticSegment.between(p0, p1, 2.0, v0=[0.5, 0.0], a1=[0.0, 1.0])
    p, v, a = seg.sample(0.0)
    np.testing.assert_allclose(p, p0)
    np.testing.assert_allclose(v, [0.5, 0.0])
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    p, v, a = seg.sample(2.0)
    np.testing.assert_allclose(p, p1, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(a, [0.0, 1.0], atol=1e-12)
    # velocity and acceleration are the derivatives of position
    t, h = 0.7, 1e-6
    np.testing.assert_allclose((seg.sample(t + h)[0] - seg.sample(t - h)[0]) / (2 * h), seg.sample(t)[1], atol=1e-6)
    np.testing.assert_allclose((seg.sample(t + h)[1] - seg.sample(t - h)[1]) / (2 * h), seg.sample(t)[2], atol=1e-5)
    np.testing.assert_allclose(seg.sample(5.0)[0], p1, atol=1e-12)  # clamped after the end


def test_so3_path_ends_and_angular_velocity():
    R0, R1 = pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), pin.rpy.rpyToMatrix(-0.3, 0.2, 1.0)
    path = SO3Path(R0, R1, 1.5)
    np.testing.assert_allclose(path.sample(0.0)[0], R0, atol=1e-12)
    np.testing.assert_allclose(path.sample(1.5)[0], R1, atol=1e-12)
    t, h = 0.6, 1e-6
    omega_fd = pin.log3(path.sample(t + h)[0] @ path.sample(t - h)[0].T) / (2 * h)
    np.testing.assert_allclose(path.sample(t)[1], omega_fd, atol=1e-6)


def test_dcm_task_commands_a_pendulum_acceleration_inside_the_support(robot):
    from controllers.gait.support import clamp_into, convex_hull, signed_distance
    from controllers.tasks import DCMTask

    q, v = random_state(robot, np.random.default_rng(50))
    robot.update(q, v)
    c, c_dot = robot.data.com[0].copy(), robot.data.vcom[0].copy()
    task = DCMTask(com_height_m=0.7, dcm_gain=3.0, margin_m=0.01)
    square = convex_hull(np.array([[c[0] - 0.1, c[1] - 0.1], [c[0] + 0.1, c[1] - 0.1], [c[0] + 0.1, c[1] + 0.1],
                                   [c[0] - 0.1, c[1] + 0.1]]))
    # reference = the present state: no DCM error, the commanded ZMP is the planned one
    zmp = c[:2] + np.array([0.02, -0.03])
    task.set_plan(c, c_dot, np.zeros(3), zmp, square)
    term = task.compute(robot)
    np.testing.assert_allclose(task.zmp_cmd, zmp, atol=1e-12)
    omega2 = 9.81 / 0.7
    np.testing.assert_allclose(term.rhs[:2] + robot.data.acom[0][:2], omega2 * (c[:2] - zmp), atol=1e-9)
    # a large DCM error would ask for a ZMP far outside: it is clamped 1 cm inside the support
    task.set_plan(c + np.array([0.5, 0.0, 0.0]), c_dot, np.zeros(3), zmp, square)
    task.compute(robot)
    assert signed_distance(task.zmp_cmd, square) == pytest.approx(0.01, abs=1e-6)
    np.testing.assert_allclose(clamp_into(zmp, square, 0.01), zmp)
    with pytest.raises(ValueError, match="dcm_gain"):
        DCMTask(com_height_m=0.7, dcm_gain=0.5)

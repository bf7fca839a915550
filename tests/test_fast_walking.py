"""Faster walking (controllers.locomotion.gait_for_speed): the swinging leg's ZMP gain against Pinocchio's RNEA and
against the ZMP MuJoCo measures while walking, the speed preset's validation, and fast walks in closed loop."""

import math

import numpy as np
import pinocchio as pin
import pytest

from controllers.frames import feet_midpoint
from controllers.gait import GaitConfig
from controllers.locomotion import (
    MAX_WALKING_SPEED_MPS,
    GaitTracker,
    gait_for_speed,
    swing_joint_accelerations,
    swing_zmp_gain,
)
from g1_locomanip_env.measure import read_foot_contacts
from g1_locomanip_env.scenarios import open_floor_scene, run_walk, standing_setup


@pytest.fixture(scope="module")
def standing():
    return standing_setup(scene=open_floor_scene())


def _zmp_of_rnea(model, data, q, a):
    """The ZMP (xy on the floor z = 0) of the ground wrench that accelerates the robot at ``a`` from rest: the
    floating base's row of RNEA is the wrench the floor must supply, in the base frame."""
    tau = pin.rnea(model, data, q, np.zeros(model.nv), a)
    base = data.oMi[1]
    f = base.rotation @ tau[:3]
    n = base.rotation @ tau[3:6] + np.cross(base.translation, f)  # about the world origin
    return np.array([-n[1], n[0]]) / f[2]


@pytest.mark.parametrize("swing", ["left", "right"])
def test_swing_zmp_gain_is_the_zmp_shift_that_rnea_gives(standing, swing):
    """The gain comes from the centroidal map; the same joint accelerations through RNEA (Newton-Euler on every
    link, a different algorithm) move the ground wrench's ZMP by the same amount, and they do what they claim: the
    swing sole accelerates as asked, the stance sole and the CoM do not."""
    _, controller, _ = standing
    robot = controller.robot
    model, data, q = robot.model, robot.model.createData(), robot.q
    gain = swing_zmp_gain(controller, swing)
    assert 0.004 < gain[0, 0] < 0.008 and 0.003 < gain[1, 1] < 0.008  # a few mm per m/s^2
    static = _zmp_of_rnea(model, data, q, np.zeros(model.nv))
    for acc in ([1.0, 0.0], [0.0, 1.0], [3.0, -2.0]):
        a = swing_joint_accelerations(controller, swing, np.array(acc))
        np.testing.assert_allclose(_zmp_of_rnea(model, data, q, a) - static, gain @ acc, atol=1e-9)
        pin.forwardKinematics(model, data, q, np.zeros(model.nv), a)
        pin.updateFramePlacements(model, data)
        sole = {side: model.getFrameId(f"{side}_sole") for side in ("left", "right")}
        stance = "right" if swing == "left" else "left"
        swing_acc = pin.getFrameClassicalAcceleration(model, data, sole[swing], pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(swing_acc.linear, [*acc, 0.0], atol=1e-9)
        np.testing.assert_allclose(swing_acc.angular, 0.0, atol=1e-9)
        stance_acc = pin.getFrameClassicalAcceleration(model, data, sole[stance], pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(stance_acc.vector, 0.0, atol=1e-9)
        pin.centerOfMass(model, data, q, np.zeros(model.nv), a)
        np.testing.assert_allclose(data.acom[0], 0.0, atol=1e-9)
    with pytest.raises(ValueError, match="swing must be one of"):
        swing_zmp_gain(controller, "middle")


def test_gait_for_speed_and_its_errors():
    preset = gait_for_speed(0.4)
    g = preset.gait
    assert g.single_support_s + g.double_support_s == pytest.approx(0.54)
    assert g.footsteps.step_length == pytest.approx(0.4 * 0.54)
    assert g.swing_inertia_compensation and g.touchdown_velocity_mps > 0
    assert preset.step_adjustment.ankle_lateral_m > 0.015 and preset.upper_body_posture.kp > 50
    for bad in (0.0, -0.1, MAX_WALKING_SPEED_MPS + 0.01, math.nan):
        with pytest.raises(ValueError, match="speed_mps must be in"):
            gait_for_speed(bad)
    for kwargs in ({"direction": "left"}, {"step_length": 0.2}, {"gait": GaitConfig()},
                   {"upper_body_posture": preset.upper_body_posture}, {"step_adjustment": None}):
        with pytest.raises(ValueError, match="speed is for forward walks"):
            run_walk(distance=1.0, speed=0.3, **kwargs)
    with pytest.raises(ValueError, match="touchdown_velocity_mps"):
        GaitConfig(touchdown_velocity_mps=-0.1)


def _measured_zmp_error_slope(gait: GaitConfig) -> float:
    """A 2.5 m walk: the least-squares slope of the measured (MuJoCo) ZMP's forward error from the plan's reference
    against the swing sole's planned forward acceleration, over the single-support ticks."""
    sim, controller, loop = standing_setup(scene=open_floor_scene())
    tracker = GaitTracker(controller, gait, step_adjustment=None)
    goal = feet_midpoint(controller.robot).compose(2.5, 0.0, 0.0)
    pattern = tracker.start(0.0, goal)
    errors, accelerations = [], []
    for k in range(round(pattern.t_end / gait.dt)):
        s = tracker.update(k * gait.dt)
        loop.tick()
        reading = read_foot_contacts(sim)
        swinging = [side for side, foot in s.feet.items() if not foot.in_contact]
        if len(swinging) == 1 and sum(reading.feet_in_contact) == 1 and reading.zmp is not None:
            errors.append(reading.zmp[0] - s.zmp_ref[0])
            accelerations.append(s.feet[swinging[0]].acc[0])
        sim.step_physics()
        assert not sim.fallen()
    e, a = np.array(errors), np.array(accelerations)
    return float(a @ e / (a @ a))


@pytest.mark.slow
def test_mujoco_measures_the_zmp_shift_the_model_predicts_and_the_plan_removes_it(standing):
    """Without compensation the measured ZMP error follows the swing sole's acceleration with the model's gain
    (Pinocchio's 5.9 mm per m/s^2 against MuJoCo's contact forces); with it in the plan the dependence is gone."""
    gain = swing_zmp_gain(standing[1], "left")[0, 0]
    plain = _measured_zmp_error_slope(GaitConfig())
    compensated = _measured_zmp_error_slope(GaitConfig(swing_inertia_compensation=True))
    assert plain == pytest.approx(gain, rel=0.2)
    assert abs(compensated) < 0.2 * gain


@pytest.mark.slow
def test_a_fast_walk_keeps_the_zmp_inside_the_soles():
    """3 m at 0.47 m/s (steps of 0.254 m every 0.54 s): no fall, every step taken, the measured ZMP inside the
    soles throughout, no landing shifted, arm drift under 2 cm, no QP failure."""
    result = run_walk(distance=3.0, speed=0.47)
    m = result["metrics"]
    assert result["success"] and not result["fell"]
    assert m["zmp_margin_min_m"] > 0.0 and m["step_adjustments"] == []
    assert m["arm_drift_max_m"] < 0.02 and m["average_speed_mps"] > 0.4
    assert result["qp"]["failures"] == 0
    assert m["step_period_s"] == pytest.approx(0.54) and m["speed_command_mps"] == 0.47


"""Closed loop on MuJoCo physics: the QP every 2 ms keeps the G1 standing, reaches, recovers from a push."""

import numpy as np
import pinocchio as pin
import pytest

from controllers.ik import whole_body_ik
from g1_locomanip_env.scenarios import push_direction_deg, run_reach, run_stand, run_walk, standing_setup


def _clean(result):
    assert not result["fell"]
    assert result["qp"]["failures"] == 0
    assert result["eom_residual_max"] < 1e-6
    assert result["friction_violation_max_n"] < 1e-6
    assert result["torque_limit_violation_max_nm"] < 1e-6


def test_stands_two_seconds():
    r = run_stand(seconds=2.0)
    _clean(r)
    assert r["success"] and not r["metrics"]["stepped"]
    assert r["metrics"]["com_error_max_m"] < 0.005
    assert r["control_hz"] == pytest.approx(500.0)
    assert r["qp"]["ticks"] == 1000
    assert 1.0 <= r["pinocchio_passes_per_tick"] <= 1.002  # one state read per tick (and one at the end)


def test_reaches_within_a_centimetre():
    r = run_reach(hand="left", target_offset=(0.12, 0.05, -0.10), seconds=3.0)
    _clean(r)
    assert r["metrics"]["hand_error_m"] < 0.01 and r["success"]


def test_recovers_from_a_lateral_push():
    r = run_stand(seconds=3.0, push_newtons=40.0, push_seconds=0.1, push_at=0.5, push_direction="lateral")
    _clean(r)
    m = r["metrics"]
    assert m["recovered"] and not m["stepped"]
    assert 0.0 <= m["recovery_time_s"] <= 2.0
    assert m["com_error_final_m"] < 0.01


@pytest.mark.slow
def test_recovers_from_a_100_n_push_backward_left_without_a_step():
    """The direction a loaded foot used to roll and slide in (135 deg: backward, to the left; 1.5 cm with the swing
    foot's weight on both feet): with the stance weight both feet stay put."""
    r = run_stand(seconds=3.0, push_newtons=100.0, push_seconds=0.1, push_at=0.5, push_direction="135")
    _clean(r)
    assert r["metrics"]["recovered"] and not r["metrics"]["stepped"] and r["metrics"]["push_direction_deg"] == 135.0


def test_push_directions_by_name_or_degrees():
    assert push_direction_deg("sagittal") == 0.0 and push_direction_deg("lateral") == 90.0
    assert push_direction_deg("225") == 225.0 and push_direction_deg(-45.0) == -45.0
    for bad in ("up", "nan", "inf", None):
        with pytest.raises(ValueError, match="push direction must be one of"):
            push_direction_deg(bad)


def test_bad_scenario_arguments():
    with pytest.raises(ValueError, match="push direction must be one of"):
        run_stand(seconds=1.0, push_direction="up")
    with pytest.raises(ValueError, match="hand"):
        run_reach(hand="middle")
    with pytest.raises(ValueError, match="target_offset"):
        run_reach(target_offset=(0.1, np.nan, 0.0))


@pytest.mark.parametrize(
    ("kwargs", "names"),
    [
        ({"seconds": 0.5}, ("--seconds", "ends at 1.5 s", "got 0.5")),
        ({"seconds": float("nan")}, ("--seconds", "got nan")),
        ({"reach_seconds": 0.0}, ("reach_seconds", "positive", "got 0.0")),
        ({"start_s": -1.0}, ("start_s", ">= 0", "got -1.0")),
    ],
)
def test_a_reach_too_short_is_a_clear_error(kwargs, names):
    with pytest.raises(ValueError) as err:
        run_reach(**kwargs)
    for name in names:
        assert name in str(err.value)


def test_whole_body_ik_reaches_and_keeps_feet():
    _, ctrl, _ = standing_setup()
    robot = ctrl.robot
    q0 = robot.q.copy()
    feet0 = [robot.fk_frame(q0, f).translation for f in ("left_sole", "right_sole")]
    target = robot.fk_frame(q0, "left_rubber_hand").translation + np.array([0.15, 0.1, -0.15])
    plan = whole_body_ik(robot, q0, {"left_rubber_hand": target})
    assert plan.hand_errors_m["left_rubber_hand"] < 2e-3
    for f, p0 in zip(("left_sole", "right_sole"), feet0, strict=True):
        np.testing.assert_allclose(robot.fk_frame(plan.q, f).translation, p0, atol=1e-3)
    np.testing.assert_allclose(plan.com[:2], robot.com(q0)[:2], atol=2e-3)
    assert np.all(plan.q[7:] >= robot.q_lower) and np.all(plan.q[7:] <= robot.q_upper)


def test_whole_body_ik_rotation_rows():
    """``hand_rotations``: zero weights change nothing; weighted tilt rows bring the hand's tilt to the target's
    (world x and y of the rotation error) with the position still reached; a malformed target is refused."""
    _, ctrl, _ = standing_setup()
    robot = ctrl.robot
    q0 = robot.q.copy()
    hand = "left_rubber_hand"
    T0 = robot.fk_frame(q0, hand)
    target = T0.translation + np.array([0.12, 0.05, -0.08])
    R_goal = pin.exp3(np.array([np.radians(20.0), 0.0, 0.0])) @ T0.rotation
    plain = whole_body_ik(robot, q0, {hand: target})
    zero = whole_body_ik(robot, q0, {hand: target}, hand_rotations={hand: (R_goal, np.zeros(3))})
    np.testing.assert_allclose(zero.q, plain.q, atol=1e-9)  # the same solve (BLAS summation order aside)
    tilted = whole_body_ik(robot, q0, {hand: target}, hand_rotations={hand: (R_goal, np.array([1e3, 1e3, 0.0]))})
    assert tilted.hand_errors_m[hand] < 2e-3
    err = pin.log3(R_goal @ robot.fk_frame(tilted.q, hand).rotation.T)
    err_plain = pin.log3(R_goal @ robot.fk_frame(plain.q, hand).rotation.T)
    assert np.linalg.norm(err[:2]) < np.radians(1.0) < np.linalg.norm(err_plain[:2])
    with pytest.raises(ValueError, match="hand_rotations"):
        whole_body_ik(robot, q0, {hand: target}, hand_rotations={hand: (R_goal, np.array([1.0, -1.0, 0.0]))})


def test_walks_five_steps_forward():
    r = run_walk(distance=0.5, direction="forward")
    m = r["metrics"]
    assert not r["fell"]
    assert m["steps_taken"] == m["steps_planned"] == 5
    assert m["final_pose_error_m"] < 0.05
    assert m["zmp_margin_min_m"] is not None and m["zmp_margin_min_m"] > -1e-9  # centre of pressure never outside
    assert r["eom_residual_max"] < 1e-6 and r["torque_limit_violation_max_nm"] < 1e-6
    assert r["qp"]["held_torque_ticks"] == 0

"""Gait generation (pure): footstep plans, LIPM preview control, swing trajectories, walking pattern."""

import math

import numpy as np
import pytest

from controllers.gait import FootstepConfig, GaitConfig, Pose2D, PreviewController, SwingTrajectory, WalkingPattern
from controllers.gait.footsteps import midpoint, plan_footsteps
from controllers.gait.support import clamp_into, convex_hull, signed_distance

LEFT, RIGHT = Pose2D(0.0, 0.115, 0.0), Pose2D(0.0, -0.115, 0.0)


@pytest.mark.parametrize(
    "goal",
    [Pose2D(2.0, 0.0, 0.0), Pose2D(-1.0, 0.0, 0.0), Pose2D(0.0, 0.5, 0.0), Pose2D(0.0, -0.5, 0.0),
     Pose2D(0.0, 0.0, math.pi / 2), Pose2D(1.0, 0.3, -0.8)],
)
def test_footstep_plans_are_valid(goal):
    cfg = FootstepConfig()
    steps = plan_footsteps(LEFT, RIGHT, goal, cfg)
    assert steps
    feet = {"left": LEFT, "right": RIGHT}
    prev_side = None
    for step in steps:
        assert step.side != prev_side  # alternating
        prev_side = step.side
        stance = feet["right" if step.side == "left" else "left"]
        dx, dy, dyaw = stance.relative(step.pose)
        lateral = dy if step.side == "left" else -dy  # the swing foot lands on its own side
        assert cfg.step_width - cfg.side_step_length - 1e-9 <= lateral <= cfg.step_width + cfg.side_step_length + 1e-9
        assert -cfg.back_step_length - 1e-9 <= dx <= cfg.step_length + 1e-9
        assert abs(dyaw) <= cfg.max_yaw_step + 1e-9
        feet[step.side] = step.pose
    end = midpoint(feet["left"], feet["right"])
    assert math.hypot(end.x - goal.x, end.y - goal.y) < 1e-9
    assert abs(math.atan2(math.sin(end.yaw - goal.yaw), math.cos(end.yaw - goal.yaw))) < 1e-9
    # ends in double support with the feet parallel, step width apart
    dx, dy, dyaw = feet["right"].relative(feet["left"])
    assert abs(dx) < 1e-9 and dy == pytest.approx(cfg.step_width) and abs(dyaw) < 1e-9


def test_no_steps_when_at_goal_and_first_foot():
    cfg = FootstepConfig(step_width=0.23)
    assert plan_footsteps(LEFT, RIGHT, Pose2D(0.0, 0.0, 0.0), cfg) == []
    assert plan_footsteps(LEFT, RIGHT, Pose2D(0.0, 0.3, 0.0))[0].side == "left"
    assert plan_footsteps(LEFT, RIGHT, Pose2D(0.0, 0.0, -1.0))[0].side == "right"
    assert plan_footsteps(LEFT, RIGHT, Pose2D(1.0, 0.0, 0.0), first="left")[0].side == "left"
    with pytest.raises(ValueError, match="first"):
        plan_footsteps(LEFT, RIGHT, Pose2D(1.0, 0.0, 0.0), first="middle")
    with pytest.raises(ValueError, match="step_length"):
        FootstepConfig(step_length=-0.1)


def test_preview_control_tracks_a_zmp_staircase():
    dt, zc = 0.005, 0.68
    pc = PreviewController(dt=dt, com_height_m=zc, horizon_s=1.6)
    # ZMP staircase: 0.8 s per stair, 0.1 m forward and alternating +-0.1 m sideways, then hold
    t = np.arange(0, 8.0, dt)
    stair = np.minimum(t // 0.8, 6)
    ref = np.column_stack([0.1 * stair, np.where(stair % 2 == 1, 0.1, -0.1) * (stair < 6)])
    res = pc.track(ref, np.zeros(2))
    # away from the jumps, the pendulum's ZMP tracks the reference within 1 cm
    phase = np.mod(t, 0.8)
    settled = (phase > 0.3) & (phase < 0.7) & (t > 0.8)  # the preview moves the ZMP early, before a jump
    assert np.abs(res.zmp[settled] - ref[settled]).max() < 0.01
    # the CoM ends over the final support, at rest
    np.testing.assert_allclose(res.com[-1], ref[-1], atol=2e-3)
    np.testing.assert_allclose(res.com_vel[-1], 0.0, atol=1e-2)
    # the ZMP reported is c - zc/g c_ddot
    np.testing.assert_allclose(res.zmp, res.com - zc / 9.81 * res.com_acc, atol=1e-12)


def test_swing_trajectory_boundary_conditions():
    start, end = np.array([0.0, 0.1, 0.0, 0.0]), np.array([0.3, 0.12, 0.0, 0.4])
    sw = SwingTrajectory(start, end, 0.5, 0.06)
    p, v, a = sw.sample(0.0)
    np.testing.assert_allclose(p, start)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    p, v, a = sw.sample(0.5)
    np.testing.assert_allclose(p, end, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-10)
    assert sw.sample(0.25)[0][2] == pytest.approx(0.06)  # clearance at mid-swing
    h = 1e-6
    for t in (0.1, 0.33):
        np.testing.assert_allclose((sw.sample(t + h)[0] - sw.sample(t - h)[0]) / (2 * h), sw.sample(t)[1], atol=1e-6)
        np.testing.assert_allclose((sw.sample(t + h)[1] - sw.sample(t - h)[1]) / (2 * h), sw.sample(t)[2], atol=1e-4)


def test_walking_pattern_schedule_and_replan():
    cfg = GaitConfig(dt=0.002)
    left, right = np.array([0.03, 0.118, 0.0, 0.0]), np.array([0.03, -0.118, 0.0, 0.0])
    pattern = WalkingPattern(cfg, left, right, np.array([0.02, 0.0, 0.68]), Pose2D(0.63, 0.0, 0.0))
    assert pattern.n_steps >= 4
    s0 = pattern.sample(0.0)
    assert s0.stance == (True, True) and s0.phase == "double"
    first = pattern.steps[0]
    mid = pattern.sample(0.5 * (first.t_liftoff + first.t_touchdown))
    swing_side = first.footstep.side
    assert mid.phase == "single" and not mid.feet[swing_side].in_contact
    assert mid.feet[swing_side].pose[2] > 0.02  # lifted
    # in single support the ZMP reference is at the stance sole
    stance = "right" if swing_side == "left" else "left"
    np.testing.assert_allclose(mid.zmp_ref, mid.feet[stance].pose[:2], atol=1e-9)
    end = pattern.sample(pattern.t_end)
    assert end.phase == "done" and end.step_index == pattern.n_steps
    np.testing.assert_allclose(end.com[:2], 0.5 * (end.feet["left"].pose[:2] + end.feet["right"].pose[:2]), atol=5e-3)
    # a new goal mid-swing takes effect at the next touchdown, continuously
    t = 0.5 * (first.t_liftoff + first.t_touchdown)
    new = pattern.replan(t, Pose2D(0.3, 0.2, 0.0))
    assert new.t0 == pytest.approx(first.t_touchdown)
    before, after = pattern.sample(new.t0), new.sample(new.t0)
    np.testing.assert_allclose(after.com, before.com, atol=1e-9)
    np.testing.assert_allclose(after.com_vel, before.com_vel, atol=1e-9)
    assert new.steps[0].footstep.side != swing_side  # feet keep alternating
    final = new.sample(new.t_end)
    goal_mid = 0.5 * (final.feet["left"].pose[:2] + final.feet["right"].pose[:2])
    np.testing.assert_allclose(goal_mid, [0.3, 0.2], atol=1e-9)


def test_replans_keep_the_start_and_wait_for_the_end_of_a_walk():
    """A goal that changes before the first step does not restart the walk (same liftoff, same foot); once the last
    step has landed, a new plan starts at the end of the final double support like a walk from rest (hold, then
    double support), and a walk with no step left to lift off cannot be changed."""
    cfg = GaitConfig(dt=0.002)
    left, right = np.array([0.03, 0.118, 0.0, 0.0]), np.array([0.03, -0.118, 0.0, 0.0])
    pattern = WalkingPattern(cfg, left, right, np.array([0.02, 0.0, 0.68]), Pose2D(0.63, 0.0, 0.0))
    first = pattern.steps[0]
    for t in (0.5, cfg.initial_hold_s + 0.3):  # during the hold, then during the initial double support
        early = pattern.replan(t, Pose2D(0.5, 0.05, 0.1))
        assert early.t0 == pytest.approx(t)
        assert early.steps[0].t_liftoff == pytest.approx(first.t_liftoff)
        assert early.steps[0].footstep.side == first.footstep.side
        np.testing.assert_allclose(early.sample(t).zmp_ref, pattern.sample(t).zmp_ref, atol=1e-9)
    last = pattern.steps[-1]
    assert pattern.steps_ahead(last.t_liftoff - 0.01) and not pattern.steps_ahead(last.t_liftoff + 0.01)
    late = pattern.replan(last.t_touchdown + 0.1, Pose2D(0.9, 0.0, 0.0))
    assert late.t0 == pytest.approx(last.t_touchdown + cfg.final_double_support_s)
    assert late.initial_hold == cfg.initial_hold_s
    assert late.steps[0].t_liftoff == pytest.approx(late.t0 + cfg.initial_hold_s + cfg.initial_double_support_s)
    np.testing.assert_allclose(late.sample(late.t0).zmp_ref, pattern.sample(late.t0).zmp_ref, atol=1e-9)


def test_support_polygon_distance():
    square = convex_hull(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]))
    assert len(square) == 4
    assert signed_distance([0.5, 0.5], square) == pytest.approx(0.5)
    assert signed_distance([0.9, 0.5], square) == pytest.approx(0.1)
    assert signed_distance([1.5, 0.5], square) == pytest.approx(-0.5)
    assert signed_distance([2.0, 2.0], square) == pytest.approx(-np.sqrt(2.0))  # nearest: a vertex
    assert signed_distance([0.5, 0.5], square[:2]) == pytest.approx(-0.5)  # a segment has no inside
    assert signed_distance([0.5, 0.5], square[:1]) == pytest.approx(-np.sqrt(0.5))


def _brute_signed_distance(p, hull):
    """The distance to the boundary sampled densely along every edge, signed by the edges' sides."""
    n, s = len(hull), np.linspace(0.0, 1.0, 20001)[:, None]
    boundary = np.concatenate([hull[i] + s * (hull[(i + 1) % n] - hull[i]) for i in range(n)])
    edges, rel = np.roll(hull, -1, axis=0) - hull, p - hull
    inside = bool((edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= 0).all())
    d = np.linalg.norm(boundary - p, axis=1).min()
    return d if inside else -d


def test_support_polygon_distance_and_clamp_on_random_polygons():
    """signed_distance against a dense sampling of the boundary; clamp_into's closed form: the result lies on the
    segment to the centroid, ``margin`` inside, and no point further along that segment is."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        hull = convex_hull(rng.normal(size=(int(rng.integers(3, 9)), 2)) * rng.uniform(0.02, 0.3))
        if len(hull) < 3:
            continue
        p, margin = rng.normal(size=2) * 0.3, rng.uniform(0.0, 0.02)
        assert signed_distance(p, hull) == pytest.approx(_brute_signed_distance(p, hull), abs=1e-4)
        centre = hull.mean(axis=0)
        q = clamp_into(p, hull, margin)
        if signed_distance(p, hull) >= margin:
            assert q is p or np.array_equal(q, p)
        elif signed_distance(centre, hull) < margin:
            np.testing.assert_array_equal(q, centre)
        else:
            s = (q - centre) @ (p - centre) / ((p - centre) @ (p - centre))
            np.testing.assert_allclose(q, centre + s * (p - centre), atol=1e-12)  # on the segment
            assert signed_distance(q, hull) == pytest.approx(margin, abs=1e-12)  # margin inside, exactly
            assert signed_distance(centre + (s + 1e-6) * (p - centre), hull) < margin  # and no further


def test_swing_trajectory_arrives_moving_down_at_the_touchdown_velocity():
    start, end = np.array([0.0, 0.1, 0.0, 0.0]), np.array([0.5, 0.12, 0.0, 0.2])
    sw = SwingTrajectory(start, end, 0.45, 0.05, touchdown_velocity=0.3)
    p, v, a = sw.sample(0.0)  # lift-off at rest
    np.testing.assert_allclose(p, start, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    p, v, a = sw.sample(0.45)  # on the footstep, moving down at 0.3 m/s, no acceleration
    np.testing.assert_allclose(p, end, atol=1e-12)
    np.testing.assert_allclose(v, [0.0, 0.0, -0.3, 0.0], atol=1e-12)
    np.testing.assert_allclose(a, 0.0, atol=1e-9)
    assert min(sw.sample(t)[0][2] for t in np.linspace(0.0, 0.45, 91)) >= -1e-12  # never below the floor
    h = 1e-6
    for t in (0.05, 0.2, 0.4):
        np.testing.assert_allclose((sw.sample(t + h)[0] - sw.sample(t - h)[0]) / (2 * h), sw.sample(t)[1], atol=1e-6)
        np.testing.assert_allclose((sw.sample(t + h)[1] - sw.sample(t - h)[1]) / (2 * h), sw.sample(t)[2], atol=1e-4)
    with pytest.raises(ValueError, match="touchdown_velocity"):
        SwingTrajectory(start, end, 0.45, 0.05, touchdown_velocity=-0.1)


def test_swing_horizontal_acceleration_is_the_samples_vectorised():
    sw = SwingTrajectory(np.array([0.0, 0.1, 0.0, 0.0]), np.array([0.3, 0.05, 0.0, 0.4]), 0.5, 0.06, 0.2)
    t = np.linspace(-0.1, 0.6, 71)  # clamped outside [0, T] like sample
    expected = np.array([sw.sample(tk)[2][:2] for tk in t])
    np.testing.assert_allclose(sw.horizontal_acceleration(t), expected, atol=1e-12)


def test_swing_compensated_plan_puts_the_whole_robots_zmp_on_the_reference():
    """The LIPM's ZMP of the plan's CoM (c - z c''/g) plus the swinging legs' shift G a (a: the swing sole's planned
    horizontal acceleration) is the whole robot's ZMP; with ``swing_zmp_gain`` it follows the reference several
    times closer than the plain LIPM plan, whose whole-robot ZMP is off by the full shift."""
    cfg = GaitConfig(dt=0.002, single_support_s=0.45, double_support_s=0.09,
                     footsteps=FootstepConfig(step_length=0.25))
    left, right = np.array([0.03, 0.118, 0.0, 0.0]), np.array([0.03, -0.118, 0.0, 0.0])
    com, goal, zc = np.array([0.02, 0.0, 0.68]), Pose2D(2.0, 0.0, 0.0), 0.68
    gain = {"left": np.array([[0.0059, 0.0], [0.0002, 0.005]]), "right": np.array([[0.0059, 0.0], [-0.0002, 0.005]])}
    errors = {}
    for name, g in (("plain", None), ("compensated", gain)):
        pattern = WalkingPattern(cfg, left, right, com, goal, swing_zmp_gain=g)
        worst = 0.0
        for t in np.arange(pattern.t0, pattern.t_end, cfg.dt):
            s = pattern.sample(t)
            zmp = s.com[:2] - zc / 9.81 * s.com_acc[:2]
            for side, foot in s.feet.items():
                if not foot.in_contact:
                    zmp = zmp + gain[side] @ foot.acc[:2]  # the stance sole's yaw is 0 on this straight walk
            worst = max(worst, float(np.abs(zmp - s.zmp_ref).max()))
        errors[name] = worst
    assert errors["plain"] > 0.06  # 14 m/s^2 of swing acceleration: ~8 cm
    assert errors["compensated"] < 0.1 * errors["plain"]


def test_a_walk_from_a_stance_the_planner_cannot_step_from_squares_up_first():
    """Feet turned 40 deg apart (toes out: as a walking residual or a caught push can leave them) admit no footstep
    plan; ``GaitTracker.start(..., square_up=True)`` first steps the left foot beside the right at the step width and
    the right's heading, then walks from there to the goal."""
    from controllers.locomotion import GaitTracker, sole_pose4
    from controllers.robot_description import ACTUATED_JOINTS
    from controllers.robot_model import G1WholeBodyModel
    from controllers.wbc import WholeBodyController

    robot = G1WholeBodyModel()  # its own: the session's model is left at its state
    q = robot.neutral()
    q[2] = 0.792  # the soles on the ground
    q[7 + ACTUATED_JOINTS.index("left_hip_yaw_joint")] = 0.35
    q[7 + ACTUATED_JOINTS.index("right_hip_yaw_joint")] = -0.35
    robot.update(q, np.zeros(robot.model.nv))
    c = WholeBodyController(robot)
    tracker = GaitTracker(c, GaitConfig(dt=c.config.dt))
    goal = Pose2D(0.0, -0.3, -0.4)
    with pytest.raises(ValueError, match="no admissible footstep plan"):
        tracker.start(0.0, goal)
    pattern = tracker.start(0.0, goal, square_up=True)
    right = sole_pose4(c, "right")
    first = pattern.steps[0].footstep
    assert first.side == "left" and first.pose.yaw == pytest.approx(right[3])
    width = GaitConfig().footsteps.step_width
    assert math.hypot(first.pose.x - right[0], first.pose.y - right[1]) == pytest.approx(width)
    last = {st.footstep.side: st.footstep.pose for st in pattern.steps}
    end = midpoint(last["left"], last["right"])
    assert (end.x, end.y, end.yaw) == pytest.approx((goal.x, goal.y, goal.yaw), abs=1e-9)

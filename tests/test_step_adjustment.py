"""Capture-point step adjustment while walking (controllers.locomotion.StepAdjustment) and pushes on scripted runs
(g1_locomanip_env.pushes): the DCM prediction against the linear inverted pendulum, the landing limits, pushed
walks in closed loop, push schedules."""

import math

import numpy as np
import pytest

from controllers.locomotion import STEP_ADJUSTMENT, StepAdjustment


def test_predicted_dcm_error_matches_the_inverted_pendulum():
    """With the ZMP where the plan has it, a DCM error grows as e exp(omega t): integrate the LIPM
    (x'' = omega^2 (x - p)) from a planned and a pushed state and compare the DCM difference at touchdown with the
    prediction the landing shift uses."""
    g, z = 9.81, 0.7
    omega = math.sqrt(g / z)
    p = np.array([0.0, -0.1])  # the stance foot's ZMP
    dt, T = 1e-5, 0.4

    def dcm_after(x, v):
        x, v = np.array(x, dtype=float), np.array(v, dtype=float)
        for _ in range(round(T / dt)):  # semi-implicit Euler
            v += omega**2 * (x - p) * dt
            x += v * dt
        return x + v / omega

    plan = dcm_after([0.02, -0.05], [0.1, -0.05])
    pushed = dcm_after([0.02, -0.05], [0.1 + 0.11, -0.05 - 0.08])  # a push's velocity change
    error0 = np.array([0.11, -0.08]) / omega  # the DCM error the push made
    assert pushed - plan == pytest.approx(error0 * math.exp(omega * T), rel=1e-3)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
@pytest.mark.parametrize("side", ["left", "right"])
def test_landing_shifts_stay_inside_the_step_limits(yaw, side):
    adj = StepAdjustment()
    c, s = math.cos(yaw), math.sin(yaw)
    out = 1.0 if side == "left" else -1.0
    rng = np.random.default_rng(3)
    for shift in rng.uniform(-0.5, 0.5, size=(200, 2)):
        clipped = adj.clip(shift, yaw, side)
        fwd, lat = c * clipped[0] + s * clipped[1], -s * clipped[0] + c * clipped[1]
        assert -adj.max_backward_m - 1e-12 <= fwd <= adj.max_forward_m + 1e-12
        assert -adj.max_inward_m - 1e-12 <= out * lat <= adj.max_outward_m + 1e-12
    small = np.array([0.01 * c - 0.02 * s, 0.01 * s + 0.02 * c])  # inside every limit: kept
    assert adj.clip(small, yaw, side) == pytest.approx(small)
    assert not adj.beyond_ankle(np.array([0.01 * c, 0.01 * s]), yaw)
    assert adj.beyond_ankle(np.array([-0.02 * s, 0.02 * c]), yaw)  # 2 cm sideways: beyond the ankle's 1.5


def test_step_adjustment_is_validated():
    for bad in ({"ankle_lateral_m": 0.0}, {"max_outward_m": math.nan}, {"max_inward_m": -0.1},
                {"landing_double_support_s": 0.0}):
        with pytest.raises(ValueError, match="StepAdjustment"):
            StepAdjustment(**bad)


def test_push_schedules():
    """Onsets at the given times or periodic from a seeded random start; directions given or drawn; while_held
    waits for the grasp; the log lists them."""
    from g1_locomanip_env.config import PushSchedule
    from g1_locomanip_env.pushes import PelvisPushes
    from g1_locomanip_env.sim import G1Sim

    sim = G1Sim()
    body = sim.pelvis_body

    def run(schedule, seconds, seed=0):
        pusher = PelvisPushes(schedule)
        pusher.reset(np.random.default_rng(seed))
        sim.reset()
        forces = []
        for _ in range(round(seconds / sim.timestep)):
            pusher.apply(sim)
            forces.append(sim.data.xfrc_applied[body, :3].copy())
            sim.data.time += sim.timestep  # the schedule runs on simulated time (no physics needed here)
        return pusher.log, np.array(forces)

    log, f = run(PushSchedule(force_n=30.0, duration_s=0.1, times_s=(0.2, 0.5), direction_deg=90.0), 1.0)
    assert [t for t, _ in log] == pytest.approx([0.2, 0.5], abs=1e-9) and all(d == 90.0 for _, d in log)
    pushing = np.linalg.norm(f, axis=1) > 0
    assert pushing.sum() == 2 * 50 and f[pushing][:, 1] == pytest.approx(30.0) and abs(f[:, 0]).max() < 1e-12
    log_a, _ = run(PushSchedule(force_n=30.0, every_s=0.3), 1.5, seed=4)
    log_b, _ = run(PushSchedule(force_n=30.0, every_s=0.3), 1.5, seed=4)
    assert log_a == log_b and len(log_a) >= 4
    assert 0.15 <= log_a[0][0] <= 0.3 + 1e-9 and np.diff([t for t, _ in log_a]) == pytest.approx(0.3)
    assert len({round(d, 3) for _, d in log_a}) == len(log_a)  # drawn per push
    log, f = run(PushSchedule(force_n=30.0, every_s=0.3, while_held=True), 1.0)
    assert log == [] and not f.any()  # nothing is held
    for bad in ({"times_s": (0.5, 0.2)}, {"force_n": -1.0}, {"direction_deg": math.inf}):
        with pytest.raises(ValueError, match="PushSchedule"):
            PushSchedule(**bad)


def test_an_unpushed_walk_is_not_adjusted():
    """The adjustment only acts beyond the ankle's region: a nominal walk is the same bit for bit with and
    without it."""
    from g1_locomanip_env.scenarios import run_walk

    a = run_walk(distance=0.3, settle_s=0.2, step_adjustment=None)
    b = run_walk(distance=0.3, settle_s=0.2)
    assert b["metrics"]["step_adjustments"] == []
    for key in ("final_pose_error_m", "com_tracking_error_max_m", "zmp_margin_min_m", "arm_drift_max_m"):
        assert a["metrics"][key] == b["metrics"][key]


@pytest.mark.slow
def test_a_push_while_walking_is_caught_by_a_shifted_step():
    """40 N x 0.1 s to the left, 3.3 s into a 1.5 m walk: without the adjustment the robot falls; with it a
    landing is shifted and the walk reaches its goal."""
    from g1_locomanip_env.config import PushSchedule
    from g1_locomanip_env.scenarios import run_walk

    push = PushSchedule(force_n=40.0, duration_s=0.1, times_s=(3.3,), direction_deg=90.0)
    without = run_walk(distance=1.5, pushes=push, step_adjustment=None)
    assert without["fell"]
    result = run_walk(distance=1.5, pushes=push, step_adjustment=STEP_ADJUSTMENT)
    m = result["metrics"]
    assert result["success"] and not result["fell"] and result["qp"]["failures"] == 0
    assert m["pushes"] == [{"t_s": 3.3, "direction_deg": 90.0, "force_n": 40.0, "duration_s": 0.1}]
    assert m["step_adjustments"] and m["final_pose_error_m"] < 0.05


def test_a_shifted_landing_holds_both_feet_down_before_the_walk_goes_on(robot):
    """Step timing: the walk replanned at a shifted landing starts with landing_double_support_s of double
    support (the gait's own when longer); a recovery's capture steps (shift_rest) and the fast walk keep the gait's."""
    from dataclasses import replace

    from controllers.gait import GaitConfig
    from controllers.locomotion import GaitTracker, gait_for_speed
    from controllers.wbc import WholeBodyController

    c = WholeBodyController(robot)
    gait = GaitConfig(dt=c.config.dt)
    assert GaitTracker(c, gait)._landing_double_support() == STEP_ADJUSTMENT.landing_double_support_s == 0.8
    short = replace(STEP_ADJUSTMENT, landing_double_support_s=0.05)
    assert GaitTracker(c, gait, step_adjustment=short)._landing_double_support() == gait.double_support_s
    assert GaitTracker(c, gait, shift_rest=True)._landing_double_support() == gait.double_support_s
    fast = gait_for_speed(0.4, dt=c.config.dt)
    tracker = GaitTracker(c, fast.gait, step_adjustment=fast.step_adjustment)
    assert tracker._landing_double_support() == fast.gait.double_support_s == 0.09

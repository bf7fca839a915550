"""Stepping recovery from standing (controllers.recovery): capture-point geometry against the LIPM's closed form,
admissible plans, and pushes above the standing limit caught by a step in closed loop."""

import math

import numpy as np
import pytest

from controllers.gait import GaitConfig, Pose2D, WalkingPattern
from controllers.gait.footsteps import Footstep
from controllers.gait.preview import lipm_rollout
from controllers.gait.support import convex_hull, signed_distance
from controllers.recovery import RecoveryConfig, _dcm_after, plan_recovery_step, sole_hull
from controllers.robot_description import FEET, foot_contact_points, sole_offset

OMEGA = math.sqrt(9.81 / 0.684)
DT = 0.002
CORNERS = {foot.split("_")[0]: (foot_contact_points(foot) - sole_offset(foot))[:, :2] for foot in FEET}
SOLES = {"left": np.array([0.036, 0.1185, 0.0, 0.0]), "right": np.array([0.036, -0.1185, 0.0, 0.0])}


def test_dcm_prediction_is_the_lipm_closed_form():
    """Constant ZMP: xi(T) = p + (xi0 - p) exp(omega T); and the DCM of the LIPM rollout under any ZMP path."""
    xi0, p = np.array([0.15, -0.02]), np.array([0.1, 0.05])
    n = 150
    got = _dcm_after(xi0, np.repeat(p[None], n, axis=0), OMEGA, DT)
    np.testing.assert_allclose(got, p + (xi0 - p) * math.exp(OMEGA * n * DT), rtol=1e-12, atol=1e-12)
    rng = np.random.default_rng(3)
    zmp = np.cumsum(rng.normal(0, 2e-3, (200, 2)), axis=0)
    c0, v0 = np.array([0.02, 0.01]), np.array([0.4, -0.1])
    r = lipm_rollout(np.vstack([zmp, zmp[-1:]]), c0, v0, dt=DT, com_height_m=0.684)
    xi_end = r.com[-1] + r.com_vel[-1] / OMEGA
    np.testing.assert_allclose(xi_end, _dcm_after(c0 + v0 / OMEGA, zmp, OMEGA, DT), atol=1e-12)
    np.testing.assert_allclose(r.com_acc, OMEGA**2 * (r.com - r.zmp), atol=1e-9)  # c_ddot = omega^2 (c - p)


@pytest.mark.parametrize("xi", [(0.13, 0.0), (0.14, 0.0), (-0.06, 0.0), (0.16, 0.0), (-0.09, 0.0), (0.13, 0.1),
                                (-0.07, -0.09), (0.2, 0.05), (0.0, 0.16)])
def test_a_capture_plan_brings_the_lipm_to_rest_on_the_landed_foot(xi):
    """Every landing is inside the step limits; run the plan's ZMP path in the LIPM from the DCM it was planned for:
    a plan that captures (residual 0: a DCM just beyond the toes or the heels) ends with the DCM at rest on its last
    ZMP point, inside the last double support's polygon (the landed sole and the stance sole) by the ZMP margin.
    (Further out, the LIPM needs longer steps than the limits: more steps, a residual.)"""
    cfg = RecoveryConfig()
    xi = np.asarray(xi, dtype=float)
    plan = plan_recovery_step(xi, SOLES, CORNERS, OMEGA, cfg, DT)
    feet = {k: v.copy() for k, v in SOLES.items()}
    for f in plan.footsteps:  # admissible: in the stance sole's axes (yaw 0 here), no crossing, swing travel
        other = "right" if f.side == "left" else "left"
        fwd, lat = f.pose.x - feet[other][0], f.pose.y - feet[other][1]
        out = lat if f.side == "left" else -lat
        assert -cfg.max_backward_m - 1e-9 <= fwd <= cfg.max_forward_m + 1e-9
        assert cfg.min_width_m - 1e-9 <= out <= cfg.max_width_m + 1e-9
        assert math.hypot(f.pose.x - feet[f.side][0], f.pose.y - feet[f.side][1]) <= cfg.max_swing_m + 1e-9
        feet[f.side][:2] = (f.pose.x, f.pose.y)
    if tuple(xi) in ((0.13, 0.0), (0.14, 0.0)):
        assert plan.residual_m < 1e-3 and len(plan.footsteps) == 1
    if tuple(xi) == (-0.06, 0.0):  # the first step lands wider than the DCM's rest: a closing step may follow
        assert plan.residual_m < 1e-3 and len(plan.footsteps) <= 2
    if plan.residual_m > 1e-3:
        return
    first_stance = plan.zmp_points[0]
    zmp = [np.repeat(plan.zmp_swing[None], round(plan.hold_s / DT), axis=0)]
    n_ws = round(cfg.weight_shift_s / DT)
    s = (np.arange(n_ws) + 0.5) / n_ws
    zmp.append(plan.zmp_swing + (s**3 * (10 - 15 * s + 6 * s**2))[:, None] * (first_stance - plan.zmp_swing))
    landed_zmp = None
    feet = {k: v.copy() for k, v in SOLES.items()}
    n_ds = round(cfg.double_support_s / DT)
    w = ((np.arange(n_ds) + 0.5) / n_ds)
    blend = (w**3 * (10 - 15 * w + 6 * w**2))[:, None]
    for i, (f, z) in enumerate(zip(plan.footsteps, plan.zmp_points, strict=True)):
        zmp.append(np.repeat(z[None], round(cfg.single_support_s / DT), axis=0))
        feet[f.side][:2] = (f.pose.x, f.pose.y)
        hull = convex_hull(np.vstack([sole_hull(feet[sd], CORNERS[sd]) for sd in ("left", "right")]))
        nxt = plan.zmp_points[i + 1] if i + 1 < len(plan.zmp_points) else None
        if nxt is not None:  # the double support onto the landed sole, where the next single support's ZMP is
            zmp.append(z + blend * (nxt - z))
        else:  # the landing's ZMP: the point on the landed sole or between the feet the plan solved for
            xi_td = _dcm_after(xi, np.vstack(zmp), OMEGA, DT)
            # solve for the end point (the same affine relation as the planner), then check it
            a = _dcm_after(xi_td, z + blend * (np.zeros(2) - z), OMEGA, DT)
            b = _dcm_after(xi_td, z + blend * (np.ones(2) - z), OMEGA, DT)[0] - a[0]
            landed_zmp = a / (1.0 - b)
            assert signed_distance(landed_zmp, hull) >= cfg.zmp_margin_m - 1e-6
            zmp.append(z + blend * (landed_zmp - z))
    xi_end = _dcm_after(xi, np.vstack(zmp), OMEGA, DT)
    np.testing.assert_allclose(xi_end, landed_zmp, atol=1e-9)


def test_recovery_config_and_zmp_points_are_validated():
    with pytest.raises(ValueError, match="single_support_s"):
        RecoveryConfig(single_support_s=0.0)
    with pytest.raises(ValueError, match="min_width_m"):
        RecoveryConfig(min_width_m=0.5, max_width_m=0.4)
    with pytest.raises(ValueError, match="max_steps"):
        RecoveryConfig(max_steps=0)
    with pytest.raises(ValueError, match="lateral_overshoot_m"):
        RecoveryConfig(lateral_overshoot_m=-0.01)
    step = Footstep("left", Pose2D(0.2, 0.1185, 0.0))
    with pytest.raises(ValueError, match="zmp_points: one per footstep"):
        WalkingPattern(GaitConfig(), SOLES["left"], SOLES["right"], np.array([0.02, 0.0, 0.684]), Pose2D(0.1, 0, 0),
                       footsteps=[step], zmp_points=[None, None])


def test_a_lipm_pattern_starts_at_the_measured_state_and_comes_to_rest():
    """The recovery's CoM plan: from a moving CoM, the LIPM under the ZMP reference (not the preview controller's
    pull towards it), then at rest over the feet midpoint."""
    com, vel = np.array([0.04, 0.0, 0.684]), np.array([0.2, 0.0])  # its DCM 1.2 cm behind the toes
    feet = np.vstack([sole_hull(SOLES[s], CORNERS[s]) for s in ("left", "right")])
    p = WalkingPattern(GaitConfig(), SOLES["left"], SOLES["right"], com, Pose2D(0.036, 0.0, 0.0), com_vel=vel,
                       footsteps=[], initial_hold=0.0, initial_ds=0.1, lipm_hull=convex_hull(feet))
    s0 = p.sample(0.0)
    np.testing.assert_allclose(s0.com_vel[:2], vel)
    np.testing.assert_allclose(s0.com, com)
    end = p.sample(p.t_end)
    assert np.linalg.norm(end.com_vel) < 0.02
    assert abs(end.com[0] - 0.036) < 0.02 and abs(end.com[1]) < 0.01


@pytest.mark.slow
def test_a_push_above_the_standing_limit_is_caught_by_a_step():
    """200 N x 0.1 s forward (the no-step limit is ~140 N): without stepping the robot falls; with it, one step and
    standing again within 3 s, no QP failure."""
    from g1_locomanip_env.scenarios import run_stand

    kw = dict(seconds=4.5, push_newtons=200.0, push_at=1.0, push_direction="0")
    assert run_stand(**kw)["fell"]
    r = run_stand(**kw, step_recovery=True)
    m = r["metrics"]
    assert not r["fell"] and m["recovered_with_steps"], m
    assert m["recovery_steps"] >= 1 and m["back_to_standing_s"] <= 3.0
    assert r["qp"]["failures"] == 0
    assert max(f["xy"][0] for f in m["footsteps"]) > 0.25  # a real step forward


@pytest.mark.slow
def test_a_push_below_the_standing_limit_takes_no_step():
    """100 N x 0.1 s backward, the weakest direction: recovered by the ankles and hips, the stepping left idle."""
    from g1_locomanip_env.scenarios import run_stand

    r = run_stand(seconds=4.0, push_newtons=100.0, push_at=1.0, push_direction="180", step_recovery=True)
    m = r["metrics"]
    assert m["recovery_steps"] == 0 and m["recovery_plans"] == 0 and not m["stepped"]
    assert m["recovered"] and m["recovered_with_steps"]

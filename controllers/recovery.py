"""Stepping recovery from standing: when the capture point leaves what the ankles and hips recover, step.

The DCM (instantaneous capture point) ``xi = c + c_dot / omega``, ``omega = sqrt(g / z_c)``, moves as
``xi_dot = omega (xi - p)`` for a ZMP ``p`` (LIPM). With ``p`` inside the support polygon the standing controller
brings ``xi`` back only while it is inside the polygon (or barely outside: the hips add a little).
:class:`StepRecovery` watches ``xi`` every ``check_period_s`` while the robot stands; once it is ``trigger_margin_m``
outside the polygon of both soles, it plans capture steps (:func:`plan_recovery_step`), in the LIPM:

* weight shift: the ZMP on the swing sole (its point nearest ``xi``) for ``hold_s`` (0 to ``max_hold_s``, the best
  for the plan), then blended over ``weight_shift_s`` onto the stance sole's point nearest the DCM, where it stays
  while the foot swings (``single_support_s``), then blended over ``double_support_s`` onto the landed sole;
* the DCM at the end of that is affine in where the ZMP ends, ``alpha + beta z``: the capture point is the ``z``
  with ``z = alpha + beta z`` (the DCM comes to rest on it). The foot lands with its centre there
  (``lateral_overshoot_m`` further out sideways: the DCM then rests between the feet, not on the sole's outer edge,
  from where it crept over in the double support), or short of it by up to its sole's half-length/width (the ZMP
  then at the sole's edge) when the step limits need it; the DCM is captured when it rests inside the landed sole
  or between it and the stance sole (the landing ends in double support), the ZMP margin inside: forward /
  backward (``max_forward_m``, ``max_backward_m``), lateral distance in ``[min_width_m, max_width_m]`` (no
  crossing), swing travel ``max_swing_m`` (a long fast swing carries CoM momentum the LIPM leaves out);
* if the limits leave the DCM outside, the other foot steps next in the plan, up to ``max_steps``; both feet are tried
  as the first swing foot; the plan that captures the DCM (then: fewer steps, shorter) wins.

The steps run as a :class:`~controllers.gait.WalkingPattern` with these footsteps and ZMP points, its CoM reference
the LIPM under that ZMP from the measured CoM state (``lipm_hull``: not the preview controller, which would pull the
CoM back to its reference with accelerations no ZMP in the feet gives), then the DCM brought to rest over the feet
midpoint. The controller's CoM task is swapped for a :class:`~controllers.tasks.DCMTask` meanwhile (DCM feedback with
its ZMP command kept ``zmp_margin_m`` inside the feet), the swing foot weighted ``swing_weight_scale`` times a
walking swing foot, and the :class:`~controllers.locomotion.GaitTracker`'s capture-point step adjustment moves the
landing while the foot swings; the same QP. While the feet are still down, a DCM more than ``replan_dcm_m`` off the
plan's (the push still on) replans the steps (``max_replans``). At every touchdown the measured DCM decides: inside
the feet, the remaining steps are dropped and the DCM is brought to rest over them; outside, the steps are planned
again from there. Standing again: the standing CoM task back, its reference at rest over the feet, the standing
posture gains. The feet stay where the steps put them.

Measured (``push_sweep.py --step-recovery --forces ...``: README): 0.1 s pushes up to 200 N from eight directions
are recovered; forward and forward-diagonal pushes far above the no-step limit are caught in one step. The quick
steps (0.05 s weight shift, 0.2 s swing: the foot lands when the DCM has diverged 1.6x less than with 0.08 and
0.3 s) and the sideways overshoot took three grids of pushes between 100 and 205 N from 77/88, 42/48 and 24/35
recovered to 88, 47 and 30 (README: a 0.25 s swing gave 85, 44 and 33; the third grid's backward diagonals
between the eight directions are what the quicker swing loses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controllers.gait import GaitConfig, Pose2D, WalkingPattern, midpoint
from controllers.gait.footsteps import Footstep
from controllers.gait.preview import PreviewController
from controllers.gait.support import clamp_into, convex_hull, signed_distance
from controllers.locomotion import STEP_ADJUSTMENT, GaitTracker, StepAdjustment, sole_pose4
from controllers.robot_description import FEET, foot_contact_points, sole_offset
from controllers.tasks import DCMTask
from controllers.wbc import WholeBodyController

__all__ = ["RecoveryConfig", "RecoveryPlan", "StepRecovery", "plan_recovery_step", "sole_hull"]

_SIDES = ("left", "right")


@dataclass(frozen=True, kw_only=True)
class RecoveryConfig:
    """When and how :class:`StepRecovery` steps (module docstring). Lengths in m, times in s."""

    trigger_margin_m: float = 0.01
    zmp_margin_m: float = 0.015
    max_hold_s: float = 0.1
    check_period_s: float = 0.004
    weight_shift_s: float = 0.05
    single_support_s: float = 0.2
    double_support_s: float = 0.06
    final_double_support_s: float = 0.5
    final_settle_s: float = 0.5
    max_forward_m: float = 0.4
    max_backward_m: float = 0.35
    max_swing_m: float = 0.5
    min_width_m: float = 0.17
    max_width_m: float = 0.45
    lateral_overshoot_m: float = 0.03
    max_steps: int = 3
    swing_weight_scale: float = 5.0
    replan_dcm_m: float = 0.02
    dcm_gain: float = 3.0
    max_replans: int = 2

    def __post_init__(self) -> None:
        for name in ("trigger_margin_m", "zmp_margin_m", "max_hold_s", "check_period_s", "weight_shift_s",
                     "single_support_s", "double_support_s", "final_double_support_s", "final_settle_s",
                     "max_forward_m", "max_backward_m", "max_swing_m", "min_width_m", "max_width_m",
                     "swing_weight_scale", "replan_dcm_m", "dcm_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"RecoveryConfig.{name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.lateral_overshoot_m) and self.lateral_overshoot_m >= 0):
            raise ValueError("RecoveryConfig.lateral_overshoot_m must be finite and >= 0, "
                             f"got {self.lateral_overshoot_m}")
        if self.min_width_m >= self.max_width_m:
            raise ValueError(f"RecoveryConfig.min_width_m ({self.min_width_m}) must be < max_width_m "
                             f"({self.max_width_m})")
        if self.max_replans < 0:
            raise ValueError(f"RecoveryConfig.max_replans must be >= 0, got {self.max_replans}")
        if self.max_steps < 1:
            raise ValueError(f"RecoveryConfig.max_steps must be >= 1, got {self.max_steps}")

    def gait(self, base: GaitConfig) -> GaitConfig:
        """The gait settings of a recovery step: ``base`` with this config's (shorter) phase durations."""
        return replace(base, single_support_s=self.single_support_s, double_support_s=self.double_support_s,
                       final_double_support_s=self.final_double_support_s, final_settle_s=self.final_settle_s)


@dataclass(frozen=True)
class RecoveryPlan:
    """Capture steps, the first by ``side``: ``footsteps``, the ZMP reference while each swings (``zmp_points``), how
    long the ZMP stays on the swing sole (at ``zmp_swing``) before the weight shift (``hold_s``), the DCM's distance
    from the last ZMP that the LIPM predicts (``residual_m``: 0 if the steps capture it), the total swing length
    and the feet midpoint after the steps (``goal``)."""

    side: str
    footsteps: list[Footstep]
    zmp_points: list[NDArray[np.float64]]
    hold_s: float
    zmp_swing: NDArray[np.float64]
    residual_m: float
    length_m: float
    goal: Pose2D


def _blend(s: NDArray[np.float64]) -> NDArray[np.float64]:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)  # the pattern's double-support ZMP blend


def _ramp(a, b, duration: float, dt: float) -> NDArray[np.float64]:
    """The pattern's ZMP blend from ``a`` to ``b`` over ``duration``, one point per ``dt`` (mid-interval)."""
    n = max(1, round(duration / dt))
    return a + _blend((np.arange(n) + 0.5) / n)[:, None] * (b - a)


def _dcm_after(xi0, zmp: NDArray[np.float64], omega: float, dt: float) -> NDArray[np.float64]:
    """The LIPM's DCM after the ZMP path ``zmp`` (n, 2), piecewise constant over ``dt``:
    ``xi_{k+1} = p_k + (xi_k - p_k) exp(omega dt)``, i.e. ``xi_n = a^n xi_0 + sum_k a^(n-1-k) (1 - a) p_k``."""
    a, n = math.exp(omega * dt), len(zmp)
    if n == 0:
        return np.asarray(xi0, dtype=float)
    return a**n * np.asarray(xi0, dtype=float) + ((1.0 - a) * a ** (n - 1 - np.arange(n))) @ zmp


def sole_hull(pose: NDArray[np.float64], corners: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hull (CCW) of a sole's ``corners`` (k, 2; sole frame) at ``pose`` ``[x, y, z, yaw]``."""
    c, s = math.cos(pose[3]), math.sin(pose[3])
    return convex_hull(corners @ np.array([[c, s], [-s, c]]) + pose[:2])


def _in_box(d: NDArray[np.float64], yaw: float, half: NDArray[np.float64]) -> NDArray[np.float64]:
    """``d`` (world xy) clipped into the box ``[-half, half]`` of a sole of yaw ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.clip([c * d[0] + s * d[1], -s * d[0] + c * d[1]], -half, half)
    return np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])


def _capture_steps(side, xi_lo, z_st, soles, omega, cfg: RecoveryConfig, dt, width, half, corners):
    """From lift-off (DCM ``xi_lo``, ZMP ``z_st`` on the stance sole), the capture steps, alternating feet:
    each lands where the LIPM's DCM comes to rest on its sole (its centre, or up to the sole's edge towards the DCM
    when the step limits allow no more; ``lateral_overshoot_m`` further out sideways), until the DCM is captured
    (at rest on the landed sole, or between the feet: the last step ends in double support) or ``max_steps`` are
    planned. ``corners``: each sole's corners in its frame.
    Returns (footsteps [(side, xy, yaw)], ZMP points per footstep, the last ZMP, residual DCM distance from it)."""
    feet = {k: np.asarray(v, dtype=float) for k, v in soles.items()}
    steps, zmps, residual = [], [], 0.0
    for _ in range(cfg.max_steps):
        other = "right" if side == "left" else "left"
        stance = feet[other]
        yaw = float(stance[3])
        c, s = math.cos(yaw), math.sin(yaw)
        out = 1.0 if side == "left" else -1.0  # the left foot lands to the stance foot's left
        xi_td = _dcm_after(xi_lo, np.repeat(z_st[None], round(cfg.single_support_s / dt), axis=0), omega, dt)
        # the DCM at the end of the landing's double support is affine in the ZMP z it ends on: alpha + beta z
        alpha = _dcm_after(xi_td, _ramp(z_st, np.zeros(2), cfg.double_support_s, dt), omega, dt)
        beta = float((_dcm_after(xi_td, _ramp(z_st, np.ones(2), cfg.double_support_s, dt), omega, dt) - alpha)[0])
        z_capture = alpha / (1.0 - beta)  # the ZMP the DCM comes to rest on
        nominal = stance[:2] + width * out * np.array([-s, c])
        delta = _in_box(z_capture - nominal, yaw, half)  # how far inside its sole the landing's ZMP may sit
        d = z_capture - delta - stance[:2]
        fwd, lat = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        fwd = min(max(fwd, -cfg.max_backward_m), cfg.max_forward_m)
        lat = out * min(max(out * lat + cfg.lateral_overshoot_m, cfg.min_width_m), cfg.max_width_m)
        landing = stance[:2] + np.array([c * fwd - s * lat, s * fwd + c * lat])
        travel = landing - feet[side][:2]  # a long swing's own momentum moves the CoM the LIPM leaves out
        if np.linalg.norm(travel) > cfg.max_swing_m:
            landing = feet[side][:2] + travel * (cfg.max_swing_m / np.linalg.norm(travel))
        # the double support after the landing holds the DCM anywhere between the two soles; else on the sole
        pair = convex_hull(np.vstack([sole_hull(stance, corners[other]),
                                      sole_hull(np.array([*landing, 0.0, yaw]), corners[side])]))
        if signed_distance(z_capture, pair) >= cfg.zmp_margin_m:
            z_next = z_capture
        else:
            z_next = landing + _in_box(z_capture - landing, yaw, half)
        xi_end = alpha + beta * z_next
        steps.append((side, landing, yaw))
        zmps.append(z_st)
        residual = float(np.linalg.norm(xi_end - z_next))
        feet[side] = np.array([landing[0], landing[1], stance[2], yaw])
        if residual < 1e-3:
            break
        side, xi_lo, z_st = other, xi_end, z_next  # not captured: the other foot steps next
    return steps, zmps, z_next, residual


def plan_recovery_step(
    xi: NDArray[np.float64],
    soles: dict[str, NDArray[np.float64]],
    corners: dict[str, NDArray[np.float64]],
    omega: float,
    config: RecoveryConfig,
    dt: float,
    *,
    width: float = 0.23,
    side: str | None = None,
) -> RecoveryPlan:
    """The capture steps (module docstring) from the DCM ``xi`` (xy) and the soles ``{side: [x, y, z, yaw]}``
    (``corners``: each sole's corners in its frame); ``width``: the feet's nominal lateral distance; ``side``: the
    first swing foot (None: the better of the two)."""
    cfg, margin = config, config.zmp_margin_m
    hull = {sd: sole_hull(soles[sd], corners[sd]) for sd in _SIDES}
    half = np.abs(corners["left"]).min(axis=0) - margin  # the largest box inside the (trapezoid) sole
    plans = []
    for first in _SIDES if side is None else (side,):
        other = "right" if first == "left" else "left"
        z_sw = clamp_into(xi, hull[first], margin)  # the weight shift starts with the ZMP on the swing sole ...
        z_st = clamp_into(xi, hull[other], margin)  # ... and ends on the stance sole's point nearest the DCM
        best = None
        for hold in np.arange(0.0, cfg.max_hold_s + 1e-9, dt * 5):
            shift = np.vstack([np.repeat(z_sw[None], round(hold / dt), axis=0),
                               _ramp(z_sw, z_st, cfg.weight_shift_s, dt)])
            xi_lo = _dcm_after(xi, shift, omega, dt)  # at lift-off
            z = clamp_into(xi_lo, hull[other], margin)
            found = _capture_steps(first, xi_lo, z, soles, omega, cfg, dt, width, half, corners)
            steps, _, _, residual = found
            length = sum(float(np.linalg.norm(xy - np.asarray(soles[sd][:2]))) for sd, xy, _ in steps)
            key = (round(residual, 3), len(steps), length)
            if best is None or key < best[0]:
                best = (key, float(hold), found)
        _, hold, (steps, zmps, _, residual) = best
        footsteps = [Footstep(sd, Pose2D(float(xy[0]), float(xy[1]), yw)) for sd, xy, yw in steps]
        length = sum(float(np.linalg.norm(xy - np.asarray(soles[sd][:2]))) for sd, xy, _ in steps)
        final = {sd: Pose2D(float(soles[sd][0]), float(soles[sd][1]), float(soles[sd][3])) for sd in _SIDES}
        final.update({f.side: f.pose for f in footsteps})
        plans.append(RecoveryPlan(first, footsteps, zmps, hold, z_sw, residual, length,
                                  midpoint(final["left"], final["right"])))
    return min(plans, key=lambda p: (round(p.residual_m, 3), len(p.footsteps), p.length_m))


class StepRecovery:
    """Watches the capture point of a standing controller and steps when it must (module docstring).

    Call :meth:`update` once per control tick while the robot stands (before the QP tick, the controller's model at
    the present state). While it steps (``active``), it owns the CoM, feet, stance and pelvis references; when it is
    done, the controller stands at the new stance with the CoM over the feet midpoint. ``step_adjustment``: the
    capture-point landing shift of the tracker (None: the planned landings as they are).
    """

    def __init__(
        self,
        controller: WholeBodyController,
        config: RecoveryConfig | None = None,
        gait_config: GaitConfig | None = None,
        *,
        step_adjustment: StepAdjustment | None = STEP_ADJUSTMENT,
    ) -> None:
        self.controller = controller
        swing_scale = controller.swing_weight_scale  # the walking tracker's: set again when it walks
        self.config = config or RecoveryConfig()
        self.gait_config = self.config.gait(gait_config or GaitConfig(dt=controller.config.dt))
        self.tracker = GaitTracker(controller, self.gait_config, swing_weight_scale=self.config.swing_weight_scale,
                                   step_adjustment=step_adjustment, shift_rest=True)
        controller.swing_weight_scale = swing_scale
        self.dt = controller.config.dt
        self._preview: PreviewController | None = None
        self._pattern: WalkingPattern | None = None  # the recovery's own plan (until the gait replans it)
        self._seen: WalkingPattern | None = None  # the pattern whose touchdowns are counted in _landed
        self._landed = 0
        self._com_task = None  # the controller's CoM task while the DCM task stands in for it
        com = controller.com
        self._dcm = DCMTask(com_height_m=float(com.position_ref[2]), dcm_gain=self.config.dcm_gain,
                            kp_z=float(com.kp[2]), weight=com.weights, margin_m=self.config.zmp_margin_m)
        self._corners = {foot.split("_")[0]: (foot_contact_points(foot) - sole_offset(foot))[:, :2] for foot in FEET}
        self._next_check = -math.inf
        self._hull = None  # (feet key, support polygon, its edges' outward normals and offsets)
        self._saved_gains = None
        self._steps_this_recovery = 0
        self._replans = 0
        self.active = False
        #: The recovery steps planned: ``(time, plan)``.
        self.plans: list[tuple[float, RecoveryPlan]] = []
        #: Recovery steps landed: ``(time, side, measured sole xy)``.
        self.touchdowns: list[tuple[float, str, NDArray[np.float64]]] = []
        #: Times at which a recovery ended (both feet down, the CoM over them).
        self.finished_at: list[float] = []

    # ------------------------------------------------------------------ geometry
    @property
    def omega(self) -> float:
        robot = self.controller.robot
        return math.sqrt(float(np.linalg.norm(robot.gravity)) / float(self.controller.com.position_ref[2]))

    def capture_point(self) -> NDArray[np.float64]:
        """The DCM (xy) at the controller's model state."""
        robot = self.controller.robot
        c, cd = robot.com(robot.q), robot.com_velocity(robot.q, robot.v)
        return c[:2] + cd[:2] / self.omega

    def soles(self) -> dict[str, NDArray[np.float64]]:
        return {side: sole_pose4(self.controller, side) for side in _SIDES}

    def support_polygon(self, soles: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """Hull of both soles at ``soles``; kept while the feet stay within 0.1 mm / 1 mrad of where it was made (the
        standing check's every 4 ms: the hull costs ~0.5 ms in numpy, the check a few tens of microseconds)."""
        key = np.concatenate([soles[side][[0, 1, 3]] for side in _SIDES])
        if self._hull is None or np.max(np.abs(key - self._hull[0])) > 1e-4:
            hull = self.tracker.feet_polygon(soles)
            edges = np.roll(hull, -1, axis=0) - hull
            normals = np.column_stack([edges[:, 1], -edges[:, 0]]) / np.linalg.norm(edges, axis=1)[:, None]
            self._hull = (key, hull, normals, np.einsum("ij,ij->i", normals, hull))
        return self._hull[1]

    def outside_m(self, xi: NDArray[np.float64], soles: dict[str, NDArray[np.float64]]) -> float:
        """How far (m) ``xi`` is outside the support polygon of ``soles``, along the edges' outward normals
        (negative inside: the distance to the nearest edge). Past a corner it is less than the Euclidean distance."""
        self.support_polygon(soles)
        _, _, normals, offsets = self._hull
        return float(np.max(normals @ xi - offsets))

    # ------------------------------------------------------------------ tick
    def update(self, t: float) -> bool:
        """Check the capture point (every ``check_period_s``) and step if it must; while stepping, set the gait's
        references for ``t``. Returns whether a recovery step is under way."""
        if self.active:
            p = self.tracker.pattern
            if (p is self._pattern and p.steps and t >= self._next_check
                    and t < p.steps[0].t_liftoff - self.config.check_period_s):
                # still in the weight shift: a push still on (or a model error) shows as a DCM off the plan's
                self._next_check = t + self.config.check_period_s
                if (self._replans < self.config.max_replans
                        and np.linalg.norm(self.tracker.dcm_error(p.sample(t))) > self.config.replan_dcm_m):
                    self._replans += 1
                    self._start(t, self.capture_point(), self.soles(), side=p.steps[0].footstep.side)
                    return True
            landed = sum(st.t_touchdown <= t for st in p.steps)
            if p is not self._seen:
                self._seen, self._landed = p, landed
            elif landed > self._landed:  # a touchdown: step again from the measured state, or stop stepping
                side = p.steps[landed - 1].footstep.side
                self._landed = landed
                soles = self.soles()
                self.touchdowns.append((t, side, soles[side][:2].copy()))
                xi = self.capture_point()
                if self.outside_m(xi, soles) > self.config.trigger_margin_m:
                    if self._steps_this_recovery < self.config.max_steps:
                        self._start(t, xi, soles, again=True)
                        return True
                elif landed < len(p.steps):
                    self._stop(t, soles)
            elif t >= self._next_check and (not p.steps or t >= p.steps[-1].t_touchdown):
                # both feet down for good: a DCM that leaves them again calls for another step
                self._next_check = t + self.config.check_period_s
                soles = self.soles()
                xi = self.capture_point()
                if (self.outside_m(xi, soles) > self.config.trigger_margin_m
                        and self._steps_this_recovery < self.config.max_steps):
                    self._start(t, xi, soles, again=True)
                    return True
            self.tracker.update(t)
            if self.tracker.done(t):
                self._finish(t)
            return self.active
        if t < self._next_check:
            return False
        self._next_check = t + self.config.check_period_s
        soles = self.soles()
        xi = self.capture_point()
        if self.outside_m(xi, soles) <= self.config.trigger_margin_m:
            self._steps_this_recovery = 0
            return False
        if self._steps_this_recovery >= self.config.max_steps:
            return False
        self._start(t, xi, soles)
        return True

    def _start(self, t: float, xi, soles, side: str | None = None, again: bool = False) -> None:
        """Plan capture steps from the DCM ``xi`` and walk them: a new recovery, ``again`` from a touchdown (both count
        their steps), or a replan during the weight shift (``side`` kept; its steps are those of the plan it
        replaces)."""
        c = self.controller
        robot = c.robot
        omega, cfg = self.omega, self.config
        width = self.gait_config.footsteps.step_width
        plan = plan_recovery_step(xi, soles, self._corners, omega, cfg, self.dt, width=width, side=side)
        replan = self.active and not again
        com = robot.com(robot.q).copy()
        com[2] = float(c.com.position_ref[2])
        com_vel = robot.com_velocity(robot.q, robot.v)[:2]
        com_acc = omega**2 * (com[:2] - plan.zmp_swing)  # the acceleration the weight shift's ZMP gives
        if self._preview is None:
            self._preview = PreviewController(dt=self.gait_config.dt, com_height_m=com[2],
                                              horizon_s=self.gait_config.preview_horizon_s)
        final = {sd: soles[sd].copy() for sd in _SIDES}
        for f in plan.footsteps:
            final[f.side][[0, 1, 3]] = (f.pose.x, f.pose.y, f.pose.yaw)
        pattern = WalkingPattern(
            self.gait_config, soles["left"], soles["right"], com, plan.goal,
            com_vel=com_vel, com_acc=com_acc, zmp0=plan.zmp_swing, first=plan.side, t0=t, initial_hold=plan.hold_s,
            initial_ds=cfg.weight_shift_s, preview=self._preview,
            footsteps=plan.footsteps, zmp_points=plan.zmp_points, lipm_hull=self.tracker.feet_polygon(final),
        )
        if not isinstance(c.com, DCMTask):  # the CoM by DCM feedback, its ZMP inside the feet (restored after)
            self._com_task = c.com
            self._dcm.set_reference(c.com.position_ref)
            c.replace_task(self._dcm)
        if self._saved_gains is None:
            self._saved_gains = c.posture_gains
        self.tracker.follow(pattern)
        self._pattern = pattern
        self.tracker.update(t)
        self.active = True
        if not replan:
            self._steps_this_recovery += len(plan.footsteps)
            self._replans = 0
        self.plans.append((t, plan))

    def _stop(self, t: float, soles) -> None:
        """The DCM is inside the feet: no more steps; bring it to rest over their midpoint."""
        c, robot = self.controller, self.controller.robot
        com = robot.com(robot.q).copy()
        com[2] = float(c.com.position_ref[2])
        goal = midpoint(*(Pose2D(float(f[0]), float(f[1]), float(f[3])) for f in (soles["left"], soles["right"])))
        pattern = WalkingPattern(self.gait_config, soles["left"], soles["right"], com, goal,
                                 com_vel=robot.com_velocity(robot.q, robot.v)[:2], t0=t, initial_hold=0.0,
                                 initial_ds=self.gait_config.double_support_s, preview=self._preview, footsteps=[],
                                 lipm_hull=self.support_polygon(soles))
        self.tracker.follow(pattern)
        self._pattern = pattern

    def _finish(self, t: float) -> None:
        """Standing again: the standing CoM task back, its reference at rest where the pattern ends, both feet
        loaded, the standing posture gains."""
        c = self.controller
        s = self.tracker.pattern.sample(t)
        if self._com_task is not None:
            c.replace_task(self._com_task)
            self._com_task = None
        c.com.set_reference(s.com)
        c.set_stance(True, True)
        if self._saved_gains is not None:
            c.set_posture_gains(*self._saved_gains)
            self._saved_gains = None
        self.active = False
        self._next_check = t
        self.finished_at.append(t)

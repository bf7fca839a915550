"""Walking pattern: footsteps -> timed contact phases -> ZMP reference -> CoM by preview control, swing feet.

Timeline of a walk of n footsteps:

    initial DS (ZMP: start -> first stance sole) | SS_1 | DS | ... | SS_n | final DS (ZMP -> midpoint) | settle

In single support the ZMP reference sits at the stance sole's centre; in double support it moves between the
two soles with a minimum-jerk blend. The CoM reference (xy) comes from :class:`PreviewController` over the whole
reference (its horizon sees the next 1.6 s); the CoM height is held. The LIPM has all the mass at the CoM; a
swinging leg's own acceleration moves the real ZMP by ``G a`` (``a`` the swing sole's horizontal acceleration,
``G`` a 2x2 gain of the robot's inertia, ~6 mm per m/s^2 on the G1): with ``swing_zmp_gain`` the preview tracks
the reference less that shift, so the whole robot's ZMP lands on the reference. :meth:`WalkingPattern.sample` gives, per
control tick, the CoM reference, the stance flags for the QP's contacts and each foot's reference.

A new goal while walking (:meth:`WalkingPattern.replan`) is taken at the next step boundary (the next
touchdown, or now if in double support): the footsteps until then are kept, and a new pattern continues from the
planned state there.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controllers.gait.footsteps import Footstep, FootstepConfig, Pose2D, plan_footsteps
from controllers.gait.preview import PreviewController, lipm_rollout
from controllers.gait.swing import SwingTrajectory

__all__ = ["FootState", "GaitConfig", "GaitSample", "WalkingPattern"]


@dataclass(frozen=True, kw_only=True)
class GaitConfig:
    footsteps: FootstepConfig = field(default_factory=FootstepConfig)
    single_support_s: float = 0.5
    double_support_s: float = 0.2
    initial_hold_s: float = 1.2
    initial_double_support_s: float = 0.8
    final_double_support_s: float = 0.8  # ZMP moves to the feet midpoint
    final_settle_s: float = 1.2  # then held there while the CoM comes to rest over it
    clearance_m: float = 0.05
    #: The swing sole arrives moving down at this speed (:class:`SwingTrajectory`); 0: at rest.
    touchdown_velocity_mps: float = 0.0
    preview_horizon_s: float = 1.6
    dt: float = 0.002
    #: Plan the CoM for the ZMP shift of the swinging leg's inertia (the tracker computes the gain from the robot,
    #: :func:`controllers.locomotion.swing_zmp_gain`; see :class:`WalkingPattern`). Off: the LIPM alone.
    swing_inertia_compensation: bool = False

    def __post_init__(self) -> None:
        for name in (
            "single_support_s",
            "double_support_s",
            "initial_double_support_s",
            "final_double_support_s",
            "final_settle_s",
            "preview_horizon_s",
            "dt",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GaitConfig.{name} must be finite and > 0, got {value}")
        for name in ("clearance_m", "touchdown_velocity_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"GaitConfig.{name} must be finite and >= 0, got {value}")


@dataclass(frozen=True, slots=True)
class FootState:
    """A sole's reference: ``pose`` [x, y, z, yaw], its rate and second derivative (world axes)."""

    pose: NDArray[np.float64]
    vel: NDArray[np.float64]
    acc: NDArray[np.float64]
    in_contact: bool


@dataclass(frozen=True, slots=True)
class GaitSample:
    t: float
    com: NDArray[np.float64]  # (3,)
    com_vel: NDArray[np.float64]
    com_acc: NDArray[np.float64]
    zmp_ref: NDArray[np.float64]  # (2,)
    feet: dict[str, FootState]  # "left", "right"
    phase: str  # "double", "single" or "done"
    step_index: int  # footsteps completed (touched down)

    @property
    def stance(self) -> tuple[bool, bool]:
        return self.feet["left"].in_contact, self.feet["right"].in_contact


@dataclass(frozen=True, slots=True)
class _Step:
    footstep: Footstep
    t_liftoff: float
    t_touchdown: float
    swing: SwingTrajectory


def _blend(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


class WalkingPattern:
    """A planned walk from the present stance to ``goal`` (the feet midpoint's target pose).

    Args:
        left, right: present soles, ``[x, y, z, yaw]``.
        com: present CoM (3,); its height is the pendulum height.
        goal: target midpoint pose.
        com_vel: present CoM velocity (continuing a walk); ``zmp0``: present ZMP reference (default: under the CoM).
        first: force the first swing foot. ``footsteps``: these instead of a plan to ``goal``; ``zmp_points``:
        per footstep, the ZMP reference (xy) while it swings, None for the stance sole's centre. ``lipm_hull``: the
        CoM from the LIPM under the ZMP reference (:func:`lipm_rollout`, from the given state as it is, not by preview
        control), then after the last landing's double support the DCM brought to rest over the feet midpoint with
        the ZMP inside ``lipm_hull`` (the final feet's support polygon). ``t0``: start time
        of the pattern. ``initial_hold``, ``initial_ds``:
        override the initial hold and double support before the first step (a replan continues the old timeline;
        ``initial_ds`` alone means no hold).
    """

    def __init__(
        self,
        config: GaitConfig,
        left: NDArray[np.float64],
        right: NDArray[np.float64],
        com: NDArray[np.float64],
        goal: Pose2D,
        *,
        com_vel: NDArray[np.float64] | None = None,
        com_acc: NDArray[np.float64] | None = None,
        zmp0: NDArray[np.float64] | None = None,
        first: str | None = None,
        t0: float = 0.0,
        initial_hold: float | None = None,
        initial_ds: float | None = None,
        preview: PreviewController | None = None,
        steps_before: int = 0,
        footsteps: list[Footstep] | None = None,
        zmp_points: list[NDArray[np.float64] | None] | None = None,
        lipm_hull: NDArray[np.float64] | None = None,
        swing_zmp_gain: dict[str, NDArray[np.float64]] | None = None,
    ) -> None:
        self.config = cfg = config
        self.swing_zmp_gain = swing_zmp_gain
        self.goal = goal
        self.t0 = t0
        self.steps_before = steps_before
        self.com_height = float(com[2])
        feet = {"left": np.asarray(left, dtype=float).copy(), "right": np.asarray(right, dtype=float).copy()}
        self.start_feet = {k: v.copy() for k, v in feet.items()}
        if footsteps is None:
            footsteps = plan_footsteps(
                Pose2D(feet["left"][0], feet["left"][1], feet["left"][3]),
                Pose2D(feet["right"][0], feet["right"][1], feet["right"][3]),
                goal,
                cfg.footsteps,
                first=first,
            )
        self.footsteps = list(footsteps)
        if zmp_points is not None and len(zmp_points) != len(self.footsteps):
            raise ValueError(f"zmp_points: one per footstep ({len(self.footsteps)}), got {len(zmp_points)}")
        self._zmp_points = zmp_points
        self.preview = preview or PreviewController(
            dt=cfg.dt, com_height_m=self.com_height, horizon_s=cfg.preview_horizon_s
        )

        # timeline. A walk from rest first holds the ZMP where it is for ``initial_hold_s``: the preview sees the
        # coming shift only gradually, instead of answering it with a jerk spike from a standstill.
        if initial_hold is None:
            initial_hold = cfg.initial_hold_s if initial_ds is None else 0.0
        self.initial_hold = initial_hold
        t = t0 + self.initial_hold + (cfg.initial_double_support_s if initial_ds is None else initial_ds)
        self.steps: list[_Step] = []
        stance_yaws = []  # per step, the standing sole's yaw (the axes of swing_zmp_gain)
        z_floor = {k: v[2] for k, v in feet.items()}
        for fs in self.footsteps:
            stance_yaws.append(float(feet["right" if fs.side == "left" else "left"][3]))
            start = feet[fs.side].copy()
            end = np.array([fs.pose.x, fs.pose.y, z_floor[fs.side], fs.pose.yaw])
            swing = SwingTrajectory(start, end, cfg.single_support_s, cfg.clearance_m, cfg.touchdown_velocity_mps)
            self.steps.append(_Step(fs, t, t + cfg.single_support_s, swing))
            feet[fs.side] = swing.end.copy()
            t += cfg.single_support_s + cfg.double_support_s
        if self.steps:
            t -= cfg.double_support_s
        self.final_feet = feet
        self._by_side = {side: [st for st in self.steps if st.footstep.side == side] for side in ("left", "right")}
        self._liftoffs = {side: [st.t_liftoff for st in steps] for side, steps in self._by_side.items()}
        self._touchdowns = [st.t_touchdown for st in self.steps]
        self.t_end = t + cfg.final_double_support_s + cfg.final_settle_s  # after this: standing at the goal

        # ZMP reference at every tick, then the CoM by preview control
        n = max(1, math.ceil((self.t_end - t0) / cfg.dt)) + 1
        self._times = t0 + cfg.dt * np.arange(n)
        zmp_start = np.asarray(com[:2] if zmp0 is None else zmp0, dtype=float)
        self._zmp_ref = np.array([self._zmp_at(tk, zmp_start) for tk in self._times])
        self.lipm = lipm_hull is not None
        if lipm_hull is None:
            preview_zmp = self._zmp_ref
            if swing_zmp_gain is not None:
                preview_zmp = self._zmp_ref - self._swing_zmp_shift(swing_zmp_gain, stance_yaws)
            self._com = self.preview.track(
                preview_zmp,
                np.asarray(com[:2], dtype=float),
                None if com_vel is None else np.asarray(com_vel[:2], dtype=float),
                None if com_acc is None else np.asarray(com_acc[:2], dtype=float),
            )
        else:  # the LIPM under this ZMP, then the DCM brought to rest over the feet midpoint
            t_settle = self.steps[-1].t_touchdown + cfg.double_support_s if self.steps else t0
            self._com = lipm_rollout(
                self._zmp_ref, np.asarray(com[:2], dtype=float),
                np.zeros(2) if com_vel is None else np.asarray(com_vel[:2], dtype=float),
                dt=cfg.dt, com_height_m=self.com_height, settle_from=int(round((t_settle - t0) / cfg.dt)),
                settle_to=0.5 * (feet["left"][:2] + feet["right"][:2]), settle_hull=lipm_hull,
            )
            self._zmp_ref = self._com.zmp
        # the CoM references in 3-d (z at the constant height, its rates 0), read per tick by sample()
        n3 = len(self._times)
        self._com3 = tuple(np.column_stack([xy, np.full(n3, z)]) for xy, z in
                           ((self._com.com, self.com_height), (self._com.com_vel, 0.0), (self._com.com_acc, 0.0)))

    # ------------------------------------------------------------------ reference construction
    def _swing_zmp_shift(self, gain: dict[str, NDArray[np.float64]], stance_yaws: list[float]) -> NDArray[np.float64]:
        """Per tick (n, 2): the ZMP shift of the swinging legs' accelerations, ``R G R^T a`` (R: the stance sole's
        yaw); zero in double support."""
        shift = np.zeros((len(self._times), 2))
        dt, t0 = self.config.dt, self.t0
        for step, yaw in zip(self.steps, stance_yaws, strict=True):
            i0 = max(0, math.ceil((step.t_liftoff - t0) / dt - 1e-9))
            i1 = min(len(self._times), math.ceil((step.t_touchdown - t0) / dt - 1e-9))
            if i1 <= i0:
                continue
            c, s = math.cos(yaw), math.sin(yaw)
            R = np.array([[c, -s], [s, c]])
            G = R @ np.asarray(gain[step.footstep.side], dtype=float) @ R.T
            acc = step.swing.horizontal_acceleration(self._times[i0:i1] - step.t_liftoff)
            shift[i0:i1] = acc @ G.T
        return shift

    def _stance_sole(self, i: int) -> NDArray[np.float64]:
        """The ZMP reference (xy) during step i: the centre of the sole that stands, or ``zmp_points[i]``."""
        if self._zmp_points is not None and self._zmp_points[i] is not None:
            return np.asarray(self._zmp_points[i], dtype=float)
        side = "right" if self.steps[i].footstep.side == "left" else "left"
        for j in range(i - 1, -1, -1):
            if self.steps[j].footstep.side == side:
                return self.steps[j].swing.end[:2]
        return self.start_feet[side][:2]

    def _zmp_at(self, t: float, zmp_start: NDArray[np.float64]) -> NDArray[np.float64]:
        cfg = self.config
        if not self.steps:
            mid = 0.5 * (self.final_feet["left"][:2] + self.final_feet["right"][:2])
            return zmp_start + _blend((t - self.t0) / cfg.final_double_support_s) * (mid - zmp_start)
        first = self.steps[0]
        if t < first.t_liftoff:  # initial double support: hold, then move onto the first stance foot
            t_move = self.t0 + self.initial_hold
            s = (t - t_move) / max(first.t_liftoff - t_move, 1e-9)
            return zmp_start + _blend(s) * (self._stance_sole(0) - zmp_start)
        for i, step in enumerate(self.steps):
            if t < step.t_touchdown:
                return self._stance_sole(i)
            if i + 1 < len(self.steps) and t < self.steps[i + 1].t_liftoff:
                a, b = self._stance_sole(i), self._stance_sole(i + 1)
                return a + _blend((t - step.t_touchdown) / self.config.double_support_s) * (b - a)
        last = self.steps[-1]
        a = self._stance_sole(len(self.steps) - 1)
        mid = 0.5 * (self.final_feet["left"][:2] + self.final_feet["right"][:2])
        return a + _blend((t - last.t_touchdown) / cfg.final_double_support_s) * (mid - a)

    # ------------------------------------------------------------------ queries
    @property
    def zmp_points(self) -> list[NDArray[np.float64] | None] | None:
        """The ZMP references given per footstep (None: each at its stance sole's centre)."""
        return self._zmp_points

    @property
    def n_steps(self) -> int:
        return len(self.steps)




    def done(self, t: float) -> bool:
        return t >= self.t_end

    def sample(self, t: float) -> GaitSample:
        """References at time ``t`` (clamped to the pattern)."""
        k = int(round((min(max(t, self.t0), self._times[-1]) - self.t0) / self.config.dt))
        k = min(k, len(self._times) - 1)
        feet, phase = {}, "double"
        for side in ("left", "right"):
            steps = self._by_side[side]
            i = bisect.bisect_right(self._liftoffs[side], t) - 1  # last step of this foot lifted off by t
            if i < 0:
                feet[side] = FootState(self.start_feet[side].copy(), np.zeros(4), np.zeros(4), True)
            elif t >= steps[i].t_touchdown:
                feet[side] = FootState(steps[i].swing.end.copy(), np.zeros(4), np.zeros(4), True)
            else:
                pose, vel, acc = steps[i].swing.sample(t - steps[i].t_liftoff)
                feet[side] = FootState(pose, vel, acc, False)
        completed = bisect.bisect_right(self._touchdowns, t)
        if not (feet["left"].in_contact and feet["right"].in_contact):
            phase = "single"
        elif self.done(t):
            phase = "done"
        com, com_vel, com_acc = self._com3
        return GaitSample(
            t=t,
            com=com[k].copy(),
            com_vel=com_vel[k].copy(),
            com_acc=com_acc[k].copy(),
            zmp_ref=self._zmp_ref[k].copy(),
            feet=feet,
            phase=phase,
            step_index=self.steps_before + completed,
        )

    def steps_ahead(self, t: float) -> bool:
        """A step of this pattern has yet to lift off at ``t``: a replan can still change where the walk goes."""
        return any(step.t_liftoff > t for step in self.steps)

    def next_boundary(self, t: float) -> float:
        """The next step boundary at or after ``t``: the coming touchdown if a foot swings, the end of the final
        double support if the last step has landed and the ZMP is still on its way to the feet midpoint, else ``t``.
        """
        for step in self.steps:
            if step.t_liftoff <= t < step.t_touchdown:
                return step.t_touchdown
        if self.steps:
            final_ds_end = self.steps[-1].t_touchdown + self.config.final_double_support_s
            if self.steps[-1].t_touchdown <= t < final_ds_end:
                return final_ds_end
        return t

    def replan(self, t: float, goal: Pose2D) -> WalkingPattern:
        """A pattern to ``goal`` that follows this one until the next step boundary and continues from there.

        Mid-walk (steps of this pattern still to come after the boundary) the new steps follow after a normal
        double support. Before this pattern's first step, the new one keeps its timeline (the first step lifts off
        when this one's would, with the same foot): a goal that changes during the start does not restart it. Once
        this pattern's last step has landed, the new one starts at the end of the final double support (the ZMP at
        the feet midpoint, both feet loaded) like a walk from rest (the initial hold and double support): a step
        0.2 s after the last touchdown would make the preview controller throw the CoM onto the new stance foot,
        and a walk started with the ZMP still on the last stance foot leaves the other foot unloaded for seconds.
        """
        tb = self.next_boundary(t)
        s = self.sample(tb)
        k = min(int(round((tb - self.t0) / self.config.dt)), len(self._times) - 1)
        landed = [st for st in self.steps if st.t_touchdown <= tb]
        mid_walk = 0 < len(landed) < len(self.steps)
        first, hold, ds = None, None, None  # from rest
        if mid_walk:
            ds = self.config.double_support_s
        elif not landed and self.steps and tb < self.steps[0].t_liftoff:  # still starting: keep the timeline
            hold_end, liftoff = self.t0 + self.initial_hold, self.steps[0].t_liftoff
            hold = max(hold_end - tb, 0.0)
            ds = liftoff - max(hold_end, tb)
            first = self.steps[0].footstep.side
        if landed:  # keep alternating: the foot that stood during the last step swings next
            first = "right" if landed[-1].footstep.side == "left" else "left"
        return WalkingPattern(
            self.config,
            s.feet["left"].pose,
            s.feet["right"].pose,
            np.concatenate([self._com.com[k], [self.com_height]]),
            goal,
            com_vel=self._com.com_vel[k],
            com_acc=self._com.com_acc[k],
            zmp0=self._zmp_ref[k],
            first=first,
            t0=tb,
            initial_hold=hold,
            initial_ds=ds,
            preview=self.preview,
            steps_before=self.steps_before + len(landed),
            swing_zmp_gain=self.swing_zmp_gain,
        )

"""The reference governor between a policy's actions and the whole-body controller's task references (residual and
task modes): whatever the actions' frequency content, the references that reach the QP are smooth and feasible.

Every channel goes through the same two stages:

1. **feasible**: the command is clamped where it is allowed to go, once per env step:
   * the CoM target (expert's target + residual) into the support polygon of the feet, ``com_margin_m`` inside;
     while walking the residual's horizontal part is 0 (the gait's ZMP plan owns the CoM: a shift of the CoM the
     preview controller does not know of would push the ZMP off the stance foot), its vertical part stays;
   * a hand target (the hand frame, or the held object's centre) within ``hand_reach_m`` of the shoulder (or no
     further than the expert's own target, if that is further) and, over a table, no lower than what keeps the
     hand's box ``table_clearance_m`` above its top, or the held object's bottom ``place_press_m`` below it (the
     press that places it), or no lower than the expert's own target where the expert goes lower;
   * a walking goal within ``goal_shift_max_m`` / ``goal_shift_max_rad`` of the expert's goal (residual mode) or
     of the feet midpoint moved by the commanded velocity (task mode), and never closer to a table than
     ``table_standoff_m`` (feet midpoint to the table top's rectangle) along the straight walk to it, or closer
     than the walk starts if it starts closer; replanned at most once per step, and only when the goal moved by
     more than ``replan_m`` / ``replan_rad`` (no replan storm when the command changes every step);
2. **smooth**: a critically damped second-order filter per channel (time constants ``hand_tau_s``, ``com_tau_s``,
   ``walk_tau_s``), stepped every 2 ms tick for the hand and the CoM, every env step for walking commands. Its
   impulse response is non-negative with unit area, so its output is a weighted mean of past inputs: it stays in
   the (convex) region the inputs were clamped to, and a step of size A moves it at most ``A / (e tau)`` fast.

A zero residual leaves every filter at exactly zero, so the expert's references are untouched, bit for bit. The
governor's state (the filters, the walk goal shift) is plain numpy, reset with the env, deterministic and
picklable. The grasp command is gated separately (:func:`g1_locomanip_env.grasp.at_grasp_pose`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.gait import Pose2D
from controllers.gait.support import clamp_into, convex_hull
from controllers.robot_description import FEET, contact_frame_names
from controllers.robot_model import PAYLOAD_HAND
from g1_locomanip_env.config import TableConfig
from g1_locomanip_env.sim import G1Sim

__all__ = [
    "CriticallyDamped",
    "GovernorConfig",
    "clamp_com_offset",
    "clamp_hand_target",
    "clamp_walk_goal",
    "table_distance",
]

#: The frame the hand's reach is measured from.
SHOULDER_FRAME = "left_shoulder_pitch_joint"


@dataclass(frozen=True, kw_only=True)
class GovernorConfig:
    """Time constants (s) and limits (m, rad) of the governor (module docstring)."""

    hand_tau_s: float = 0.15
    com_tau_s: float = 0.4
    walk_tau_s: float = 0.5
    com_margin_m: float = 0.04
    #: The G1's hand frame is 0.415 m from the shoulder at most (elbow at 1.3 rad).
    hand_reach_m: float = 0.40
    table_clearance_m: float = 0.02
    #: A held object may be pressed this far into a table top (to place it); the hand's box never.
    place_press_m: float = 0.03
    goal_shift_max_m: float = 0.10
    goal_shift_max_rad: float = 0.20
    #: The expert stands 0.16 m from the pick table's top edge (its toes under the top); 0.15 keeps that stance.
    table_standoff_m: float = 0.15
    replan_m: float = 0.02
    replan_rad: float = 0.05

    def __post_init__(self) -> None:
        for name in ("hand_tau_s", "com_tau_s", "walk_tau_s", "hand_reach_m", "replan_m", "replan_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GovernorConfig.{name} must be finite and > 0, got {value}")
        for name in ("com_margin_m", "table_clearance_m", "place_press_m", "goal_shift_max_m", "goal_shift_max_rad",
                     "table_standoff_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"GovernorConfig.{name} must be finite and >= 0, got {value}")


class CriticallyDamped:
    """``x'' = w^2 (u - x) - 2 w x'`` per channel, ``w = 1 / tau``, stepped with ``dt`` (semi-implicit Euler:
    stable and without overshoot for ``dt`` well below ``tau``). ``x`` and ``v`` start at zero."""

    def __init__(self, n: int, tau_s: float) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0):
            raise ValueError(f"tau_s must be finite and > 0, got {tau_s}")
        self.w = 1.0 / tau_s
        self.x = np.zeros(n)
        self.v = np.zeros(n)

    def reset(self, x0: NDArray[np.float64] | None = None) -> None:
        """At rest at ``x0`` (default 0)."""
        self.x[:] = 0.0 if x0 is None else x0
        self.v[:] = 0.0

    @property
    def at_rest_at_zero(self) -> bool:
        """Exactly zero, and not moving: a zero input keeps it so."""
        return not (self.x.any() or self.v.any())

    def step(self, u: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
        """Advance by ``dt`` towards ``u``; returns ``x`` (the filter's own array: copy to keep it). Decayed to
        within 1e-7 of zero (and slower than 1e-6 per s) under a zero input, it snaps to exactly zero: a residual
        that returns to zero gives back the expert's own references, bit for bit."""
        if not u.any():
            if self.at_rest_at_zero:
                return self.x
            if np.abs(self.x).max() < 1e-7 and np.abs(self.v).max() < 1e-6:
                self.reset()
                return self.x
        w = self.w
        self.v += dt * (w * w * (u - self.x) - 2.0 * w * self.v)
        self.x += dt * self.v
        return self.x


# ---------------------------------------------------------------------------------------------------- clamps
def _support_hull(sim: G1Sim) -> NDArray[np.float64]:
    """Hull (k, 2) of both feet's sole points at the robot model's present state."""
    robot = sim.robot
    points = [robot.placement(robot.frame_id(n)).translation[:2] for f in FEET for n in contact_frame_names(f)]
    return convex_hull(np.array(points))


def clamp_com_offset(sim: G1Sim, com_ref: NDArray[np.float64], offset: NDArray[np.float64], walking: bool,
                     margin_m: float) -> NDArray[np.float64]:
    """The CoM residual ``offset`` (3,) made feasible: horizontally 0 while walking, else ``com_ref + offset``
    inside the feet's support polygon by ``margin_m`` (vertical part kept)."""
    out = np.array(offset, dtype=float)
    if walking:
        out[:2] = 0.0
    elif out[:2].any():
        point = com_ref[:2] + out[:2]
        target = clamp_into(point, _support_hull(sim), margin_m)
        if not np.array_equal(target, point):  # (unchanged when inside: no round-off on the offset)
            out[:2] = target - com_ref[:2]
    return out


def table_distance(xy: NDArray[np.float64], table: TableConfig, expand_m: float = 0.0) -> float:
    """Distance (m) from the point ``xy`` to the table top's rectangle grown by ``expand_m`` (0 inside it)."""
    dx = max(abs(xy[0] - table.center_x_m) - 0.5 * table.depth_m - expand_m, 0.0)
    dy = max(abs(xy[1] - table.center_y_m) - 0.5 * table.width_m - expand_m, 0.0)
    return math.hypot(dx, dy)


def _depth_below(sim: G1Sim, geom: int, point_z: float) -> float:
    """How far the geom (a box) reaches below height ``point_z`` at its present pose."""
    R = sim.data.geom_xmat[geom].reshape(3, 3)
    lowest = sim.data.geom_xpos[geom, 2] - float(np.abs(R[2]) @ sim.model.geom_size[geom])
    return point_z - lowest


def _norm(v: NDArray[np.float64]) -> float:
    """``np.linalg.norm`` of a vector, to the bit (its sqrt of ``v . v``), without its per-call overhead."""
    return math.sqrt(v.dot(v))


def clamp_hand_target(sim: G1Sim, target: NDArray[np.float64], point: str, config: GovernorConfig,
                      expert: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """A hand target (3,) made feasible (module docstring): ``point`` is what is tracked, ``"hand"`` (the hand
    frame) or ``"object"`` (the held object's centre); ``expert``: the expert's own target, which is always allowed
    (residual mode; None in task mode)."""
    robot, h = sim.robot, sim.handles
    out = np.array(target, dtype=float)
    hand = robot.placement(robot.frame_id(PAYLOAD_HAND)).translation
    tracked = sim.data.xpos[h.object_body] if point == "object" else hand
    # reach: from the shoulder, as far as the arm goes (plus the held object's lever)
    shoulder = robot.placement(robot.frame_id(SHOULDER_FRAME)).translation
    reach = config.hand_reach_m + (_norm(tracked - hand) if point == "object" else 0.0)
    limit = reach if expert is None else max(reach, _norm(expert - shoulder))
    d = out - shoulder
    dist = _norm(d)
    if dist > limit:
        out = shoulder + d * (limit / dist)
    # tables: the hand's box (or the held object) stays above their tops
    geom = h.object_geom if point == "object" else h.hand_geoms[0]
    depth = _depth_below(sim, geom, float(tracked[2]))
    size = sim.model.geom_size[geom]
    half_xy = float(max(size[0], size[1]))
    above = -config.place_press_m if point == "object" else config.table_clearance_m
    for table in (sim.scene.pick_table, sim.scene.place_table):
        if table_distance(out[:2], table, expand_m=half_xy) == 0.0:
            floor = table.height_m + depth + above
            out[2] = max(out[2], floor if expert is None else min(float(expert[2]), floor))
    return out


def clamp_walk_goal(sim: G1Sim, start: Pose2D, goal: Pose2D, standoff_m: float, samples: int = 20) -> Pose2D:
    """``goal`` cut short along the straight walk from ``start`` where it would bring the feet midpoint within
    ``standoff_m`` of a table top's rectangle (or, if the walk starts closer, closer than it starts)."""
    tables = (sim.scene.pick_table, sim.scene.place_table)
    # in floats: the same IEEE operations as on (2,) arrays, at a fraction of their per-call cost (once per env step)
    x0, y0, x1, y1 = float(start.x), float(start.y), float(goal.x), float(goal.y)
    dx, dy = x1 - x0, y1 - y0
    floors = [min(standoff_m, table_distance((x0, y0), t)) for t in tables]
    last_ok = 0.0
    for k in range(1, samples + 1):
        s = k / samples
        p = (x0 + s * dx, y0 + s * dy)
        if any(table_distance(p, t) < floor - 1e-9 for t, floor in zip(tables, floors, strict=True)):
            break
        last_ok = s
    if last_ok == 1.0:
        return goal
    return Pose2D(x0 + last_ok * dx, y0 + last_ok * dy, goal.yaw)


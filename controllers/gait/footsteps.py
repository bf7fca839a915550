"""Footstep planning: from the current stance to a goal pose of the feet's midpoint (x, y, yaw).

The midpoint frame moves from its start to the goal in ``n`` equal increments; step ``k`` puts the swing foot at
the k-th midpoint frame, offset half the step width to its side, and a last step brings the other foot alongside
(the robot ends in double support with its feet parallel). ``n`` is the smallest number of steps that keeps every
increment inside the limits: forward ``step_length``, backward ``back_step_length``, sideways
``side_step_length``, and ``max_yaw_step`` of turn. Feet alternate; the first swing foot is the one on the side
the robot moves (or turns) towards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Footstep", "FootstepConfig", "Pose2D", "midpoint", "plan_footsteps", "step_admissible"]

SIDES = ("left", "right")


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose on the floor: position (m) and yaw (rad)."""

    x: float
    y: float
    yaw: float

    def compose(self, dx: float, dy: float, dyaw: float = 0.0) -> Pose2D:
        """This pose moved by ``(dx, dy)`` in its own axes and turned by ``dyaw``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(self.x + c * dx - s * dy, self.y + s * dx + c * dy, self.yaw + dyaw)

    def relative(self, other: Pose2D) -> tuple[float, float, float]:
        """``other`` in this pose's axes: (dx, dy, dyaw), dyaw wrapped to (-pi, pi]."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        ex, ey = other.x - self.x, other.y - self.y
        return c * ex + s * ey, -s * ex + c * ey, _wrap(other.yaw - self.yaw)

    @property
    def xy(self) -> NDArray[np.float64]:
        return np.array([self.x, self.y])


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass(frozen=True, slots=True)
class Footstep:
    """Where the ``side`` foot's sole lands."""

    side: str
    pose: Pose2D


@dataclass(frozen=True, kw_only=True)
class FootstepConfig:
    step_length: float = 0.16  # forward advance of the midpoint per step (m)
    back_step_length: float = 0.10
    side_step_length: float = 0.06
    max_yaw_step: float = math.radians(15.0)
    step_width: float = 0.23  # lateral distance between the soles (m); the G1 stands with ~0.236

    def __post_init__(self) -> None:
        for name in ("step_length", "back_step_length", "side_step_length", "max_yaw_step", "step_width"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"FootstepConfig.{name} must be finite and > 0, got {value}")
        if self.side_step_length >= self.step_width:
            raise ValueError("FootstepConfig.side_step_length must be < step_width (the feet must not cross)")


def midpoint(left: Pose2D, right: Pose2D) -> Pose2D:
    """The frame between two soles: mean position, mean yaw."""
    yaw = left.yaw + 0.5 * _wrap(right.yaw - left.yaw)
    return Pose2D(0.5 * (left.x + right.x), 0.5 * (left.y + right.y), yaw)


def plan_footsteps(
    left: Pose2D, right: Pose2D, goal: Pose2D, config: FootstepConfig | None = None, *, first: str | None = None
) -> list[Footstep]:
    """Footsteps that take the feet from ``left``/``right`` to the goal midpoint ``goal``; empty if already there.

    ``first`` forces the first swing foot ("left" or "right").
    """
    cfg = config or FootstepConfig()
    if first is not None and first not in SIDES:
        raise ValueError(f"first must be None, 'left' or 'right', got {first!r}")
    start = midpoint(left, right)
    dx, dy, dyaw = start.relative(goal)
    forward_limit = cfg.step_length if dx >= 0 else cfg.back_step_length
    n = max(
        math.ceil(abs(dx) / forward_limit - 1e-9),
        math.ceil(abs(dy) / cfg.side_step_length - 1e-9),
        math.ceil(abs(dyaw) / cfg.max_yaw_step - 1e-9),
    )
    feet_apart = start.relative(left)[1] - start.relative(right)[1]
    aligned = abs(feet_apart - cfg.step_width) < 1e-3 and abs(_wrap(left.yaw - right.yaw)) < 1e-3
    if n == 0:
        if aligned:
            return []
        n = 1
    if first is None:
        toward = dy if abs(dy) > 1e-9 else dyaw
        first = "left" if toward > 0 else "right"
    # Turning moves the feet about the midpoint too, so the smallest n may still break a limit: take the first
    # n whose every step is admissible.
    for n_try in range(n, n + 100):
        steps = _steps(start, dx, dy, dyaw, n_try, first, cfg)
        if all(step_admissible(prev, step, cfg) for prev, step in _with_stance(left, right, steps)):
            return steps
    raise ValueError(f"no admissible footstep plan to {goal} within {n + 99} steps")


def _steps(start: Pose2D, dx: float, dy: float, dyaw: float, n: int, first: str, cfg: FootstepConfig) -> list[Footstep]:
    steps, side = [], first
    half = 0.5 * cfg.step_width
    for k in range(1, n + 1):
        s = k / n
        # the midpoint frame k/n of the way, interpolated in the start frame's axes
        m = start.compose(s * dx, s * dy, s * dyaw)
        steps.append(Footstep(side, m.compose(0.0, half if side == "left" else -half)))
        side = "right" if side == "left" else "left"
    final = start.compose(dx, dy, dyaw)
    steps.append(Footstep(side, final.compose(0.0, half if side == "left" else -half)))
    return steps


def _with_stance(left: Pose2D, right: Pose2D, steps: list[Footstep]):
    """Pairs (stance foot pose, step) along a plan."""
    feet = {"left": left, "right": right}
    for step in steps:
        yield feet["right" if step.side == "left" else "left"], step
        feet[step.side] = step.pose


def step_admissible(stance: Pose2D, step: Footstep, cfg: FootstepConfig) -> bool:
    """The landing pose, in the stance sole's frame, is inside the step limits: forward in
    [-back_step_length, step_length], lateral (towards the swing foot's side) in
    [step_width - side_step_length, step_width + side_step_length], turn within max_yaw_step."""
    dx, dy, dyaw = stance.relative(step.pose)
    lateral = dy if step.side == "left" else -dy
    eps = 1e-9
    return (
        -cfg.back_step_length - eps <= dx <= cfg.step_length + eps
        and cfg.step_width - cfg.side_step_length - eps <= lateral <= cfg.step_width + cfg.side_step_length + eps
        and abs(dyaw) <= cfg.max_yaw_step + eps
    )

"""Swing-foot trajectory: lift-off and touch-down at rest, a height bump, landing yaw from the footstep.

Over the single-support phase of duration T, with ``s = t / T``:

* horizontal position and yaw follow a quintic from the lift-off pose to the footstep (zero velocity and
  acceleration at both ends);
* height ``z(s) = z0 + (z1 - z0) b(s) + h * 64 s^3 (1 - s)^3 - v_td T w(s)`` with ``b`` the same quintic blend;
  the bump has zero velocity and acceleration at both ends and peaks at ``h`` (the clearance) at mid-swing;
  ``w(s) = -4 s^3 + 7 s^4 - 3 s^5`` (``w(0) = w(1) = 0``, zero velocity and acceleration at lift-off, ``w'(1) = 1``,
  ``w''(1) = 0``) makes the sole arrive moving down at ``v_td`` (``touchdown_velocity``, 0 by default): a foot that
  tracks its path with a lag still lands when the plan loads it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["SwingTrajectory"]


def _blend(s: float) -> tuple[float, float, float]:
    """Minimum-jerk blend 10 s^3 - 15 s^4 + 6 s^5 and its first two derivatives in s."""
    return (s**3 * (10 - 15 * s + 6 * s**2), 30 * s**2 * (1 - s) ** 2, 60 * s * (1 - s) * (1 - 2 * s))


def _landing(s: float) -> tuple[float, float, float]:
    """-4 s^3 + 7 s^4 - 3 s^5 and its first two derivatives in s (0 at both ends, slope 1 at s = 1)."""
    return (s**3 * (-4 + 7 * s - 3 * s**2), s**2 * (-12 + 28 * s - 15 * s**2), s * (-24 + 84 * s - 60 * s**2))


def _bump(s: float) -> tuple[float, float, float]:
    """64 s^3 (1 - s)^3 and its first two derivatives in s (1 at s = 1/2)."""
    a, b = s, 1 - s
    return (64 * a**3 * b**3, 192 * a**2 * b**2 * (b - a), 384 * a * b * (b * b - 3 * a * b + a * a))


class SwingTrajectory:
    """From ``start`` to ``end`` (each ``[x, y, z, yaw]``) in ``duration`` s with ``clearance`` m of lift, arriving
    moving down at ``touchdown_velocity`` m/s."""

    def __init__(self, start: NDArray[np.float64], end: NDArray[np.float64], duration: float, clearance: float,
                 touchdown_velocity: float = 0.0) -> None:
        if not (np.isfinite(duration) and duration > 0 and np.isfinite(clearance) and clearance >= 0):
            raise ValueError(f"need duration > 0 and clearance >= 0, got {duration}, {clearance}")
        if not (np.isfinite(touchdown_velocity) and touchdown_velocity >= 0):
            raise ValueError(f"need touchdown_velocity >= 0 (m/s, downward), got {touchdown_velocity}")
        self.touchdown_velocity = float(touchdown_velocity)
        self.start = np.asarray(start, dtype=float)
        self.end = np.asarray(end, dtype=float).copy()
        # turn the short way round
        self.end[3] = self.start[3] + np.arctan2(
            np.sin(self.end[3] - self.start[3]), np.cos(self.end[3] - self.start[3])
        )
        self.duration, self.clearance = float(duration), float(clearance)

    def sample(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``([x, y, z, yaw], velocity, acceleration)`` at time ``t`` (clamped to [0, duration])."""
        T = self.duration
        s = min(max(t / T, 0.0), 1.0)
        b, bd, bdd = _blend(s)
        h, hd, hdd = _bump(s)
        delta = self.end - self.start
        p = self.start + b * delta
        v = bd * delta / T
        a = bdd * delta / T**2
        p[2] += self.clearance * h
        v[2] += self.clearance * hd / T
        a[2] += self.clearance * hdd / T**2
        if self.touchdown_velocity:
            w, wd, wdd = _landing(s)
            p[2] -= self.touchdown_velocity * T * w
            v[2] -= self.touchdown_velocity * wd
            a[2] -= self.touchdown_velocity * wdd / T
        return p, v, a

    def horizontal_acceleration(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """The xy acceleration (n, 2) at the times ``t`` (n,), clamped to [0, duration]: ``sample``'s, vectorised."""
        T = self.duration
        s = np.clip(np.asarray(t, dtype=float) / T, 0.0, 1.0)
        bdd = 60 * s * (1 - s) * (1 - 2 * s)
        return np.outer(bdd / T**2, self.end[:2] - self.start[:2])

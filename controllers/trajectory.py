"""Quintic (fifth-order) polynomial segments: position, velocity and acceleration given at both ends.

``p(s) = sum_k c_k s^k`` on ``s = t / T`` in [0, 1]; with zero end velocities and accelerations this is the
minimum-jerk profile ``p0 + (p1 - p0)(10 s^3 - 15 s^4 + 6 s^5)``. Time is clamped to [0, T]: before the start
and after the end, ``sample`` returns the boundary conditions there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

__all__ = ["QuinticSegment", "SO3Path"]


@dataclass(frozen=True)
class QuinticSegment:
    """Quintic from ``(p0, v0, a0)`` at t = 0 to ``(p1, v1, a1)`` at t = ``duration`` (any vector shape)."""

    coeffs: NDArray[np.float64]  # (6, *shape), in normalised time s = t / T
    duration: float

    @classmethod
    def between(
        cls,
        p0: ArrayLike,
        p1: ArrayLike,
        duration: float,
        *,
        v0: ArrayLike = 0.0,
        v1: ArrayLike = 0.0,
        a0: ArrayLike = 0.0,
        a1: ArrayLike = 0.0,
    ) -> QuinticSegment:
        if not (np.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be finite and > 0, got {duration}")
        p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
        if p0.shape != p1.shape:
            raise ValueError(f"p0 and p1 must have the same shape, got {p0.shape} and {p1.shape}")
        T = float(duration)
        # end conditions in normalised time: derivatives scale by T and T^2
        v0, v1 = np.broadcast_to(v0, p0.shape) * T, np.broadcast_to(v1, p0.shape) * T
        a0, a1 = np.broadcast_to(a0, p0.shape) * T**2, np.broadcast_to(a1, p0.shape) * T**2
        d = p1 - p0 - v0 - 0.5 * a0
        dv = v1 - v0 - a0
        da = a1 - a0
        c3 = 10 * d - 4 * dv + 0.5 * da
        c4 = -15 * d + 7 * dv - da
        c5 = 6 * d - 3 * dv + 0.5 * da
        coeffs = np.stack([p0, v0, 0.5 * a0, c3, c4, c5])
        if not np.all(np.isfinite(coeffs)):
            raise ValueError("quintic segment end conditions must be finite")
        return cls(coeffs=coeffs, duration=T)

    def sample(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(p, v, a)`` at time ``t`` (s), clamped to the segment."""
        T = self.duration
        s = min(max(t / T, 0.0), 1.0)
        c = self.coeffs
        p = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        v = (c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))) / T
        a = (2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))) / T**2
        return p, v, a



class SO3Path:
    """Rotation from ``R0`` to ``R1`` about one fixed axis, with a quintic (minimum-jerk) time law:
    ``R(t) = R0 exp(s(t) log(R0^T R1))``; angular velocity and acceleration in world axes."""

    def __init__(self, R0: NDArray[np.float64], R1: NDArray[np.float64], duration: float) -> None:
        self.R0 = np.array(R0, dtype=float)
        self.axis_angle = pin.log3(self.R0.T @ np.asarray(R1, dtype=float))  # in R0's axes
        self._s = QuinticSegment.between(np.zeros(1), np.ones(1), duration)

    def sample(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        s, sd, sdd = (x[0] for x in self._s.sample(t))
        w = self.R0 @ self.axis_angle  # the axis is fixed in the world too: R0 exp(s w0) keeps R0 w0 invariant
        return self.R0 @ pin.exp3(s * self.axis_angle), sd * w, sdd * w

"""Quintic (fifth-order) polynomial segments: position, velocity and acceleration given at both ends.

``p(s) = sum_k c_k s^k`` on ``s = t / T`` in [0, 1]; with zero end velocities and accelerations this is the
minimum-jerk profile ``p0 + (p1 - p0)(10 s^3 - 15 s^4 + 6 s^5)``. Time is clamped to [0, T]: before the start
and after the end, ``sample`` returns the boundary conditions there.

Rotations: :class:`SO3Path` turns about one fixed axis with a quintic time law, and :class:`SE3Segment` pairs it
with a quintic in position (the hand references of the state machine). :class:`TimedSegment` starts any of them at
a given time (the planners' reference paths: ``plan.sample(t)`` at the controller's clock). Pure numpy (no
Pinocchio) so the state machine that uses them stays free of the rigid-body library.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["QuinticSegment", "SE3Segment", "SO3Path", "TimedSegment", "so3_exp", "so3_log"]


def _hat(w: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of the rotation vector ``w`` (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    K = _hat(w)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * K @ K


def so3_log(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector of the rotation matrix ``R`` (angle in [0, pi])."""
    R = np.asarray(R, dtype=float)
    cos = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    theta = float(np.arccos(cos))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * v
    if np.pi - theta < 1e-4:  # near pi the antisymmetric part vanishes: axis from the symmetric part
        B = 0.5 * (R + np.eye(3))
        axis = B[np.argmax(np.diag(B))]
        axis = axis / np.linalg.norm(axis)
        if axis @ v < 0:
            axis = -axis
        return theta * axis
    return theta / (2.0 * np.sin(theta)) * v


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

    def __post_init__(self) -> None:
        # p, v, a as one product of the powers of s with fixed coefficient rows (per tick: one small matmul)
        c, T = np.asarray(self.coeffs, dtype=float), self.duration
        flat = c.reshape(6, -1)
        k = np.arange(6.0)[:, None]
        rows = np.zeros((3, 6, flat.shape[1]))
        rows[0] = flat
        rows[1, :5] = k[1:] * flat[1:] / T  # d/dt of c_k s^k = k c_k s^(k-1) / T
        rows[2, :4] = k[2:] * (k[2:] - 1.0) * flat[2:] / T**2
        object.__setattr__(self, "_rows", rows)
        object.__setattr__(self, "_shape", c.shape[1:])
        object.__setattr__(self, "_end", None)  # the sample at the end (read-only), once asked for

    def sample(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(p, v, a)`` at time ``t`` (s), clamped to the segment. At and after the end the same (read-only)
        arrays every time: a finished plan's reference is held for many ticks."""
        s = min(max(t / self.duration, 0.0), 1.0)
        if s == 1.0 and self._end is not None:
            return self._end
        s2 = s * s
        p, v, a = np.array([1.0, s, s2, s2 * s, s2 * s2, s2 * s2 * s]) @ self._rows  # (3, d)
        shape = self._shape
        if not shape:  # a scalar segment gives scalars
            out = p[0], v[0], a[0]
        else:
            out = p.reshape(shape), v.reshape(shape), a.reshape(shape)
        if s == 1.0:
            for x in out:
                if isinstance(x, np.ndarray):
                    x.flags.writeable = False
            object.__setattr__(self, "_end", out)
        return out


class SO3Path:
    """Rotation from ``R0`` to ``R1`` about one fixed axis, with a quintic (minimum-jerk) time law:
    ``R(t) = R0 exp(s(t) log(R0^T R1))``; angular velocity and acceleration in world axes."""

    def __init__(self, R0: NDArray[np.float64], R1: NDArray[np.float64], duration: float) -> None:
        self.R0 = np.array(R0, dtype=float)
        self.axis_angle = so3_log(self.R0.T @ np.asarray(R1, dtype=float))  # in R0's axes
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be finite and > 0, got {duration}")
        self.duration = float(duration)
        self._w = self.R0 @ self.axis_angle  # the axis is fixed in the world too: R0 exp(s w0) keeps R0 w0 invariant
        # R(s) = R0 exp(s K) with K = hat(axis_angle), angle theta: Rodrigues with the products precomputed,
        # R0 + sin(s theta)/theta R0 K + (1 - cos(s theta))/theta^2 R0 K^2
        K = _hat(self.axis_angle)
        self._theta = float(np.linalg.norm(self.axis_angle))
        self._R0K, self._R0K2 = self.R0 @ K, self.R0 @ K @ K
        self._end: tuple | None = None  # the sample at the end (read-only), once asked for

    def sample(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        # the minimum-jerk law s(t) from 0 to 1 (QuinticSegment's, in scalars: this runs every control tick)
        T = self.duration
        x = min(max(t / T, 0.0), 1.0)
        if x == 1.0 and self._end is not None:  # finished: the same (read-only) arrays every time
            return self._end
        s = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
        sd = x * x * (30.0 + x * (-60.0 + 30.0 * x)) / T
        sdd = x * (60.0 + x * (-180.0 + 120.0 * x)) / (T * T)
        theta = self._theta
        if theta * s < 1e-8:  # (so3_exp's small-angle series)
            R = self.R0 + s * self._R0K + 0.5 * s * s * self._R0K2
        else:
            a = s * theta
            R = self.R0 + (math.sin(a) / theta) * self._R0K + ((1.0 - math.cos(a)) / theta**2) * self._R0K2
        out = R, sd * self._w, sdd * self._w
        if x == 1.0:
            for arr in out:
                arr.flags.writeable = False
            self._end = out
        return out


class SE3Segment:
    """A pose path over ``duration``: quintic (minimum-jerk, zero end velocity and acceleration) in position
    from ``p0`` to ``p1`` and :class:`SO3Path` from ``R0`` to ``R1``, on the same time law.

    ``sample(t)`` gives ``(p, R, v, w, a, dw)``: position, rotation, linear and angular velocity and acceleration
    (world axes), clamped to [0, duration]."""

    def __init__(
        self, p0: ArrayLike, R0: ArrayLike, p1: ArrayLike, R1: ArrayLike, duration: float
    ) -> None:
        self.duration = float(duration)
        self.position = QuinticSegment.between(p0, p1, duration)
        self.rotation = SO3Path(np.asarray(R0, dtype=float), np.asarray(R1, dtype=float), duration)

    @property
    def end(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Final ``(p1, R1)``."""
        p, R, *_ = self.sample(self.duration)
        return p, R

    def sample(self, t: float):
        p, v, a = self.position.sample(t)
        R, w, dw = self.rotation.sample(t)
        return p, R, v, w, a, dw


@dataclass(frozen=True)
class TimedSegment:
    """A path started at time ``t0`` (s): ``sample(t)`` is ``segment.sample(t - t0)``, clamped like the segment."""

    t0: float
    segment: QuinticSegment | SO3Path | SE3Segment

    def sample(self, t: float) -> tuple:
        return self.segment.sample(t - self.t0)

"""ZMP preview control of the linear inverted pendulum (Kajita et al. 2003, with Katayama's integral action).

Cart-table model per horizontal axis, state ``x = [c, c_dot, c_ddot]``, input the CoM jerk ``u``, sampled at
``dt``:

    x_{k+1} = A x_k + B u_k,     p_k = C x_k = c_k - (z_c / g) c_ddot_k      (the ZMP)

The controller minimises ``sum Qe (p_k - p_ref,k)^2 + R u_k^2`` with the tracking error integrated, which gives

    u_k = -Gi sum_{i<=k} (p_i - p_ref,i) - Gx x_k - sum_{j=1..N} Gd_j p_ref,{k+j}

with the gains from the discrete Riccati equation of the error-augmented system and a preview of ``N`` samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from controllers.gait.support import clamp_into, signed_distance

__all__ = ["PreviewController", "PreviewResult", "lipm_rollout"]


@dataclass(frozen=True)
class PreviewResult:
    com: NDArray[np.float64]  # (T, 2) CoM position
    com_vel: NDArray[np.float64]  # (T, 2)
    com_acc: NDArray[np.float64]  # (T, 2)
    zmp: NDArray[np.float64]  # (T, 2) ZMP of the pendulum, C x


class PreviewController:
    """Preview gains for CoM height ``com_height_m``, sampling ``dt`` and a preview horizon ``horizon_s``."""

    def __init__(
        self,
        *,
        dt: float,
        com_height_m: float,
        horizon_s: float = 1.6,
        gravity: float = 9.81,
        q_error: float = 1.0,
        r_jerk: float = 1e-6,
    ) -> None:
        for name, value in (
            ("dt", dt),
            ("com_height_m", com_height_m),
            ("horizon_s", horizon_s),
            ("gravity", gravity),
            ("q_error", q_error),
            ("r_jerk", r_jerk),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        self.dt, self.com_height_m = dt, com_height_m
        self.n_preview = round(horizon_s / dt)
        A = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        B = np.array([[dt**3 / 6], [dt**2 / 2], [dt]])
        C = np.array([[1.0, 0.0, -com_height_m / gravity]])
        # error-augmented system: state [sum of ZMP error; x]
        A_t = np.block([[np.eye(1), C @ A], [np.zeros((3, 1)), A]])
        B_t = np.vstack([C @ B, B])
        Q_t = np.zeros((4, 4))
        Q_t[0, 0] = q_error
        P = scipy.linalg.solve_discrete_are(A_t, B_t, Q_t, np.array([[r_jerk]]))
        S = float(r_jerk + (B_t.T @ P @ B_t)[0, 0])
        K = (B_t.T @ P @ A_t) / S  # (1, 4)
        self.Gi, self.Gx = float(K[0, 0]), K[0, 1:].copy()
        # Preview gains: with z_{k+1} = A_t z_k + B_t u_k - e1 p_ref,{k+1}, the optimal feed-forward is
        # Gd_j = -S^-1 B_t^T (Ac^T)^(j-1) P e1 for j = 1..N (so Gd_1 = -Gi).
        Ac = A_t - B_t @ K
        X = -P @ np.array([[1.0], [0.0], [0.0], [0.0]])
        Gd = np.empty(self.n_preview)
        for j in range(self.n_preview):
            Gd[j] = (B_t.T @ X)[0, 0] / S
            X = Ac.T @ X
        self.Gd = Gd  # Gd[j] multiplies p_ref at k + 1 + j
        self.A, self.B, self.C = A, B[:, 0], C[0]

    def track(
        self,
        zmp_ref: NDArray[np.float64],
        com0: NDArray[np.float64],
        com_vel0: NDArray[np.float64] | None = None,
        com_acc0: NDArray[np.float64] | None = None,
    ) -> PreviewResult:
        """CoM trajectory (T, 2) tracking ``zmp_ref`` (T, 2) from ``com0`` (2,) at rest (or moving with
        ``com_vel0`` / ``com_acc0``).

        Beyond the end, the reference is held at its last value for the preview.
        """
        zmp_ref = np.asarray(zmp_ref, dtype=float)
        if zmp_ref.ndim != 2 or zmp_ref.shape[1] != 2 or not np.all(np.isfinite(zmp_ref)):
            raise ValueError(f"zmp_ref must be a finite (T, 2) array, got shape {zmp_ref.shape}")
        T, N = len(zmp_ref), self.n_preview
        padded = np.vstack([zmp_ref, np.repeat(zmp_ref[-1:], N + 1, axis=0)])
        x = np.zeros((3, 2))  # rows: c, c_dot, c_ddot; columns: x, y
        x[0] = com0
        if com_vel0 is not None:
            x[1] = com_vel0
        if com_acc0 is not None:
            x[2] = com_acc0
        err_sum = np.zeros(2)
        com, vel, acc, zmp = (np.empty((T, 2)) for _ in range(4))
        # future reference window as a sliding view: windows[k] = padded[k + 1 : k + 1 + N]
        windows = np.lib.stride_tricks.sliding_window_view(padded[1:], N, axis=0)  # (T + 1, 2, N)
        preview = windows[:T] @ self.Gd  # (T, 2)
        for k in range(T):
            com[k], vel[k], acc[k] = x
            zmp[k] = self.C @ x
            err_sum += zmp[k] - zmp_ref[k]
            u = -self.Gi * err_sum - self.Gx @ x - preview[k]
            x = self.A @ x + np.outer(self.B, u)
        return PreviewResult(com=com, com_vel=vel, com_acc=acc, zmp=zmp)


def lipm_rollout(
    zmp_ref: NDArray[np.float64],
    com0: NDArray[np.float64],
    com_vel0: NDArray[np.float64],
    *,
    dt: float,
    com_height_m: float,
    gravity: float = 9.81,
    settle_from: int | None = None,
    settle_to: NDArray[np.float64] | None = None,
    settle_gain: float = 0.5,
    settle_hull: NDArray[np.float64] | None = None,
    settle_margin_m: float = 0.02,
) -> PreviewResult:
    """The LIPM's CoM (T, 2) from ``com0``, ``com_vel0`` under the ZMP ``zmp_ref`` (T, 2), exact per ``dt`` with
    the ZMP held over each interval: ``c_ddot = omega^2 (c - p)``. It follows the reference as it is (a reference
    that does not capture the DCM lets it diverge): the CoM plan of a step planned for the LIPM from a measured
    state, where a preview controller would pull the CoM towards its reference with accelerations no ZMP in the
    feet can give.

    From index ``settle_from`` on, the ZMP is instead the DCM law ``p = s + (1 + k) (xi - s)`` towards
    ``settle_to`` (``k = settle_gain``; ``settle_margin_m`` inside ``settle_hull`` if given: a ZMP at a sole's edge
    tips the foot; a DCM outside that is held still, ``p = xi``, rather than planned to run away), under which the
    DCM comes to rest on ``s`` as ``exp(-k omega t)``; the returned ``zmp`` is the ZMP used."""
    zmp_ref = np.asarray(zmp_ref, dtype=float)
    omega = math.sqrt(gravity / com_height_m)
    ch, sh = math.cosh(omega * dt), math.sinh(omega * dt)
    T = len(zmp_ref)
    com, vel, acc, zmp = (np.empty((T, 2)) for _ in range(4))
    c, v = np.asarray(com0, dtype=float).copy(), np.asarray(com_vel0, dtype=float).copy()
    for k in range(T):
        if settle_from is not None and k >= settle_from:
            xi = c + v / omega
            p = settle_to + (1.0 + settle_gain) * (xi - settle_to)
            if settle_hull is not None:
                # a DCM the ZMP cannot reach past (outside the hull less the margin) is held where it is
                p = clamp_into(p, settle_hull, settle_margin_m) if signed_distance(xi, settle_hull) > \
                    settle_margin_m else xi
        else:
            p = zmp_ref[k]
        com[k], vel[k], acc[k], zmp[k] = c, v, omega**2 * (c - p), p
        c, v = p + (c - p) * ch + v / omega * sh, (c - p) * omega * sh + v * ch
    return PreviewResult(com=com, com_vel=vel, com_acc=acc, zmp=zmp)

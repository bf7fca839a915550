"""Foot contacts: four sole points per foot, each with a 3D force in world axes and a linearised friction cone.

Ground is flat and horizontal (normal = world z). For a point force ``f = (fx, fy, fz)`` the friction pyramid
with ``n`` faces is the inner approximation of the Coulomb cone ``|f_t| <= mu fz``:

    (cos(theta_k) fx + sin(theta_k) fy) - mu cos(pi / n) fz <= 0,    theta_k = 2 pi k / n,

so any force inside the pyramid is inside the true cone. Normal forces are bounded ``fz_min <= fz <= fz_max`` on
active points; on inactive ones all three components are boxed to zero (and the QP switches their rows off), so
a contact switch changes bounds only, never the QP's dimensions.

Centre of pressure: each foot's CoP ``c = sum_i fz_i p_i / sum_i fz_i`` must stay ``d`` metres inside every edge
of its sole quadrilateral (inward normal ``n_e`` through corner ``a_e``). Multiplied by ``sum_i fz_i >= 0`` that
is linear in the forces:

    sum_i fz_i (n_e . (p_i - a_e) - d) >= 0,

four rows per foot, constant (they depend on distances within the sole only); a lifted foot has fz = 0.
The ZMP of both feet together is a convex combination of the two CoPs, so it keeps the same margin inside the
support polygon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.robot_description import FEET, contact_frame_names, foot_contact_points, sole_frame_name
from controllers.robot_model import G1WholeBodyModel

__all__ = ["ContactConfig", "FootContacts"]


@dataclass(frozen=True, kw_only=True)
class ContactConfig:
    """Friction coefficient the QP assumes (keep it below the simulated one), pyramid faces, normal-force bounds."""

    mu: float = 0.7
    n_faces: int = 4
    fz_min_n: float = 1.0
    fz_max_n: float = 600.0
    cop_margin_m: float = 0.01  # each foot's centre of pressure stays this far inside its sole

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mu) and self.mu > 0):
            raise ValueError(f"ContactConfig.mu must be finite and > 0, got {self.mu}")
        if not (isinstance(self.n_faces, int) and self.n_faces >= 4):
            raise ValueError(f"ContactConfig.n_faces must be an int >= 4, got {self.n_faces}")
        if not (0 <= self.fz_min_n < self.fz_max_n and math.isfinite(self.fz_max_n)):
            raise ValueError(
                f"ContactConfig needs 0 <= fz_min_n < fz_max_n < inf, got {self.fz_min_n}, {self.fz_max_n}"
            )
        if not (math.isfinite(self.cop_margin_m) and 0 <= self.cop_margin_m < 0.025):
            raise ValueError(f"ContactConfig.cop_margin_m must be in [0, 0.025) m (the sole is 5 cm wide), "
                             f"got {self.cop_margin_m}")


class FootContacts:
    """The eight sole points of the G1 (four per foot, in ``FEET`` order) and their friction pyramids."""

    def __init__(self, config: ContactConfig | None = None) -> None:
        self.config = config or ContactConfig()
        self.frames: tuple[str, ...] = tuple(name for foot in FEET for name in contact_frame_names(foot))
        #: Each foot's sole frame (the frame of its foot task), in ``FEET`` order.
        self.sole_frames: tuple[str, ...] = tuple(sole_frame_name(foot) for foot in FEET)
        self.n_points = len(self.frames)
        self.points_per_foot = self.n_points // len(FEET)
        n = self.config.n_faces
        theta = 2.0 * np.pi * np.arange(n) / n
        #: (n_faces, 3) rows of one point's pyramid: F f <= 0.
        self.pyramid = np.column_stack([np.cos(theta), np.sin(theta), np.full(n, -self.config.mu * np.cos(np.pi / n))])
        # Sole corners of one foot, counter-clockwise seen from above (points are back-left, back-right,
        # front-left, front-right: see robot_description.foot_contact_points).
        self._ccw = np.array([1, 3, 2, 0])
        self.n_cop_rows = self.n_points  # one row per sole edge, four edges per foot
        #: (n_cop_rows, n_points) centre-of-pressure rows on the normal forces: cop_rows @ fz >= 0.
        self.cop_rows = self._cop_rows()
        self._masks: dict[tuple[bool, bool], NDArray[np.bool_]] = {}

    def point_mask(self, feet_in_contact: tuple[bool, bool]) -> NDArray[np.bool_]:
        """Which of the eight points are active, from ``(left, right)`` stance flags (one read-only array per
        stance: the QP tells an unchanged contact set by identity)."""
        key = (bool(feet_in_contact[0]), bool(feet_in_contact[1]))
        mask = self._masks.get(key)
        if mask is None:
            mask = self._masks[key] = np.repeat(np.array(key), self.points_per_foot)
            mask.flags.writeable = False
        return mask

    def jacobian(self, robot: G1WholeBodyModel, out: NDArray[np.float64]) -> NDArray[np.float64]:
        """Stacked point Jacobians (3 n_points, nv): linear rows in world axes, written into ``out``. (From each
        sole's Jacobian and the points' lever arms, J_lin - [r]x J_ang, it takes more numpy calls than these eight
        Pinocchio calls: measured 68-79 us against 40 us a tick.)"""
        for i, frame in enumerate(self.frames):
            out[3 * i : 3 * i + 3] = robot.jacobian_lwa(robot.frame_id(frame))[:3]
        return out

    def sole_lever_arms(self, robot: G1WholeBodyModel) -> NDArray[np.float64]:
        """(n_points, 3): each point's position in its foot's sole frame. Constant (each point and its sole frame are
        fixed to the same link); a point's Jacobian is then ``J_lin - [R r]x J_ang`` of its sole's Jacobian (the
        compiled QP core builds them so)."""
        model, arms = robot.model, []
        for foot, sole in zip(FEET, self.sole_frames, strict=True):
            sole_frame = model.frames[robot.frame_id(sole)]
            for name in contact_frame_names(foot):
                point = model.frames[robot.frame_id(name)]
                if point.parentJoint != sole_frame.parentJoint:
                    raise ValueError(f"contact frame {name!r} and sole frame {sole!r} are on different joints")
                arms.append((sole_frame.placement.inverse() * point.placement).translation)
        return np.array(arms)

    def _cop_rows(self) -> NDArray[np.float64]:
        """Coefficients (n_cop_rows, n_points) of the centre-of-pressure rows above on the normal forces (each
        row >= 0). They depend only on distances within the sole, so they are constant: computed once in the
        foot frame (for a flat foot that is the same as in the world)."""
        k, d = self.points_per_foot, self.config.cop_margin_m
        rows = np.zeros((self.n_points, self.n_points))
        for j, foot in enumerate(FEET):
            p = foot_contact_points(foot)[self._ccw, :2]
            edge = np.roll(p, -1, axis=0) - p  # edge e runs from corner e to corner e + 1, counter-clockwise
            normal = np.column_stack([-edge[:, 1], edge[:, 0]]) / np.linalg.norm(edge, axis=1)[:, None]  # inward
            dist = np.einsum("ed,eid->ei", normal, p[None, :, :] - p[:, None, :])  # point i from edge e
            rows[j * k : (j + 1) * k, j * k + self._ccw] = dist - d
        return rows

    def friction_violation(self, forces: NDArray[np.float64], mask: NDArray[np.bool_]) -> float:
        """Largest violation (N) of the true Coulomb cone |f_t| <= mu fz and of fz >= 0 over active points, and
        largest force (N) on an inactive point; 0 when every force is admissible."""
        f = np.asarray(forces).reshape(self.n_points, 3)
        tangential = np.hypot(f[:, 0], f[:, 1])
        cone = np.maximum(tangential - self.config.mu * f[:, 2], -f[:, 2])
        active = np.max(cone[mask], initial=0.0)
        inactive = np.max(np.abs(f[~mask]), initial=0.0)
        return float(max(active, inactive, 0.0))

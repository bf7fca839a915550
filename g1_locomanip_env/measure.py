"""Measurements on the simulated robot that need MuJoCo's contact data: the ZMP and the support polygon."""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from controllers.gait.support import convex_hull, signed_distance
from controllers.robot_description import FEET, contact_frame_names
from g1_locomanip_env.scene import SceneHandles

__all__ = ["FootContactReading", "read_foot_contacts"]


class FootContactReading:
    """Foot-floor contacts of one instant: the centre of pressure (the ZMP on flat ground) and the support
    polygon (hull of the sole points of every foot that touches the floor)."""

    def __init__(
        self,
        zmp: NDArray[np.float64] | None,
        polygon: NDArray[np.float64],
        normal_force_n: float,
        feet_in_contact: tuple[bool, bool],
        foot_normal_forces_n: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.zmp, self.polygon, self.normal_force_n, self.feet_in_contact = (
            zmp,
            polygon,
            normal_force_n,
            feet_in_contact,
        )
        self.foot_normal_forces_n = foot_normal_forces_n  # (left, right)

    @property
    def margin_m(self) -> float | None:
        """Signed distance of the ZMP to the support polygon's edge (negative outside); None without contact."""
        if self.zmp is None:
            return None
        return signed_distance(self.zmp, self.polygon)


def read_foot_contacts(model: mujoco.MjModel, data: mujoco.MjData, handles: SceneHandles) -> FootContactReading:
    foot_of = {g: i for i, geoms in enumerate(handles.foot_geoms) for g in geoms}
    force = np.zeros(6)
    total, moment = 0.0, np.zeros(2)
    touching = [False, False]
    per_foot = [0.0, 0.0]
    for i in range(data.ncon):
        c = data.contact[i]
        g = c.geom2 if c.geom1 == handles.floor_geom else c.geom1 if c.geom2 == handles.floor_geom else None
        if g is None or g not in foot_of:
            continue
        mujoco.mj_contactForce(model, data, i, force)
        fn = force[0]  # normal component (contact frame x = normal, world z for the floor plane)
        if fn <= 0:
            continue
        touching[foot_of[g]] = True
        per_foot[foot_of[g]] += fn
        total += fn
        moment += fn * c.pos[:2]
    corners = [
        data.geom_xpos[model.geom(n).id][:2]
        for i, foot in enumerate(FEET)
        if touching[i]
        for n in contact_frame_names(foot)
    ]
    polygon = convex_hull(np.array(corners)) if corners else np.zeros((0, 2))
    zmp = moment / total if total > 0 else None
    return FootContactReading(zmp, polygon, total, (touching[0], touching[1]), (per_foot[0], per_foot[1]))

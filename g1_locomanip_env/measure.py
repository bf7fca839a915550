"""Measurements on the simulator (privileged: they read MuJoCo's contacts and the object's true pose): foot contacts
and the ZMP, the object's contact with a surface and its weight, the task's geometry, and what the state machine
needs each tick. Each reads the :class:`~g1_locomanip_env.sim.G1Sim` at its present state; those that use the
robot model expect it updated there (:meth:`G1Sim.read_state`)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import NDArray

from controllers.expert import FsmInputs, TaskGeometry
from controllers.frames import feet_midpoint, pelvis_frame
from controllers.gait.support import convex_hull, signed_distance
from controllers.robot_description import FEET, contact_frame_names
from controllers.robot_model import PAYLOAD_HAND
from g1_locomanip_env.sim import G1Sim

__all__ = [
    "FootContactReading",
    "feet_touching",
    "measure_fsm_inputs",
    "object_surface_force",
    "object_weight_n",
    "read_foot_contacts",
    "task_geometry",
]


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


def feet_touching(sim: G1Sim) -> tuple[bool, bool]:
    """``(left, right)``: which feet press on the floor now (a positive normal force at one of their contact
    spheres). The same flags as :func:`read_foot_contacts`' ``feet_in_contact``, without the ZMP and the polygon."""
    model, data, handles = sim.model, sim.data, sim.handles
    if data.ncon == 0:
        return False, False
    foot_of = sim.foot_of_geom  # geom id -> 0 (left), 1 (right), -1
    force = np.zeros(6)
    touching = [False, False]
    floor = handles.floor_geom
    for i, (g1, g2) in enumerate(data.contact.geom.tolist()):
        foot = foot_of[g2] if g1 == floor else foot_of[g1] if g2 == floor else -1
        if foot < 0 or touching[foot]:
            continue
        mujoco.mj_contactForce(model, data, i, force)
        if force[0] > 0:
            touching[foot] = True
    return touching[0], touching[1]


def read_foot_contacts(sim: G1Sim) -> FootContactReading:
    """The feet's contacts with the floor now, from MuJoCo's contact forces."""
    model, data, handles = sim.model, sim.data, sim.handles
    foot_of = sim.foot_of_geom  # geom id -> 0 (left), 1 (right), -1
    force = np.zeros(6)
    total, moment = 0.0, np.zeros(2)
    touching = [False, False]
    per_foot = [0.0, 0.0]
    for i in range(data.ncon):
        c = data.contact[i]
        g = c.geom2 if c.geom1 == handles.floor_geom else c.geom1 if c.geom2 == handles.floor_geom else None
        if g is None or foot_of[g] < 0:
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


def object_surface_force(sim: G1Sim, surface_geom: int) -> float:
    """Normal force (N) between the object and ``surface_geom`` this instant."""
    m, d, obj = sim.model, sim.data, sim.handles.object_geom
    if d.ncon == 0:
        return 0.0
    g = d.contact.geom  # (ncon, 2)
    pair = ((g[:, 0] == obj) & (g[:, 1] == surface_geom)) | ((g[:, 0] == surface_geom) & (g[:, 1] == obj))
    force, total = np.zeros(6), 0.0
    for i in np.flatnonzero(pair):
        mujoco.mj_contactForce(m, d, int(i), force)
        total += max(force[0], 0.0)
    return total


def object_weight_n(sim: G1Sim, *, believed: bool = False) -> float:
    """The object's weight (N): its simulated one, or (``believed``) the one the controllers are told of."""
    mass = sim.believed_object_mass_kg if believed else sim.object_mass_kg
    return mass * float(np.linalg.norm(sim.model.opt.gravity))


def task_geometry(sim: G1Sim) -> TaskGeometry:
    """The episode's geometry from the simulator (privileged): object pose and size, target, the heading to place
    it from, surface heights."""
    scene, data, h = sim.scene, sim.data, sim.handles
    return TaskGeometry(
        object_position=tuple(float(v) for v in data.xpos[h.object_body]),
        object_half_size=tuple(float(v) for v in scene.object_half_size_m),
        place_target_xy=tuple(float(v) for v in scene.place_target_xy_m),
        place_surface_z=float(scene.place_table.height_m),
        pick_surface_z=float(scene.pick_table.height_m),
        place_heading=math.radians(scene.place_heading_deg),
    )


def measure_fsm_inputs(sim: G1Sim, *, gait_done: bool) -> FsmInputs:
    """What the state machine needs, measured now (``sim.robot`` updated at the present state). The object counts
    as on the target surface when that surface carries a fifth of the weight the controllers believe it has."""
    robot = sim.robot
    hand_fid = robot.frame_id(PAYLOAD_HAND)
    hand = robot.placement(hand_fid)
    hand_speed = float(np.linalg.norm(robot.jacobian_lwa(hand_fid)[:3] @ robot.v))
    on_surface = object_surface_force(sim, sim.handles.place_table_top) >= 0.2 * object_weight_n(sim, believed=True)
    return FsmInputs(
        t=sim.time,
        hand_position=hand.translation.copy(),
        hand_rotation=hand.rotation.copy(),
        hand_speed_mps=hand_speed,
        com_speed_mps=float(np.linalg.norm(robot.data.vcom[0])),
        robot_pose=feet_midpoint(robot),
        walk_frame=pelvis_frame(robot),
        gait_done=bool(gait_done),
        weld_engaged=sim.grasp_active,
        object_position=sim.data.xpos[sim.handles.object_body].copy(),
        object_on_target_surface=bool(on_surface),
        fallen=sim.fallen(),
    )

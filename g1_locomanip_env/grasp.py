"""The grasp: engaging and releasing the weld together with the payload in the robot model, the CoM path that goes
with it, and the gate that only lets the weld engage with the hand at the grasp pose.

Engaging welds the object to the left hand where it is (:meth:`G1Sim.set_grasp`) and adds the object's mass and
inertia (privileged: from MuJoCo, at the relative pose the weld captured; the mass as the controllers believe it)
to the robot model's hand link (:meth:`G1WholeBodyModel.attach_payload`), so the QP's M, h and CoM include it.
The CoM task's reference then starts at the combined robot + object CoM (no jump) and moves back over the stance
(:func:`switch_grasp`); releasing does the reverse.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controllers.expert import FsmConfig, grasp_point
from controllers.robot_model import PAYLOAD_HAND
from controllers.trajectory import QuinticSegment, TimedSegment
from g1_locomanip_env.sim import G1Sim

__all__ = ["at_grasp_pose", "engage", "object_inertia_in_hand", "release", "switch_grasp"]


def object_inertia_in_hand(sim: G1Sim) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Mass, CoM (hand frame) and rotational inertia about the CoM (hand axes) of the object, from MuJoCo; the mass
    (and the inertia with it) as the controllers believe it, ``sim.believed_object_mass_kg``."""
    m, d, obj = sim.model, sim.data, sim.handles.object_body
    scale = sim.believed_object_mass_kg / float(m.body_mass[obj])
    hand = m.body(PAYLOAD_HAND).id
    R_hand = d.xmat[hand].reshape(3, 3)
    R_inertial = d.ximat[obj].reshape(3, 3)  # principal axes of the object's inertia, world
    offset = R_hand.T @ (d.xipos[obj] - d.xpos[hand])
    R = R_hand.T @ R_inertial
    inertia = R @ np.diag(m.body_inertia[obj]) @ R.T
    return float(m.body_mass[obj]) * scale, offset, inertia * scale


def engage(sim: G1Sim) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weld the object to the hand where it is and add it to the robot model's hand link. Returns the model's CoM
    before and after (the model stays at its present state)."""
    robot = sim.robot
    sim.set_grasp(True)
    mass, offset, inertia = object_inertia_in_hand(sim)
    q, v = robot.q.copy(), robot.v.copy()
    before = robot.com(q)
    robot.attach_payload(mass, offset, inertia)
    robot.update(q, v)
    return before, robot.com(q)


def release(sim: G1Sim) -> NDArray[np.float64]:
    """Release the weld and take the object out of the robot model; returns the model's CoM after."""
    robot = sim.robot
    sim.set_grasp(False)
    q, v = robot.q.copy(), robot.v.copy()
    robot.detach_payload()
    robot.update(q, v)
    return robot.com(q)


def switch_grasp(
    sim: G1Sim, active: bool, t: float, com_target: NDArray[np.float64], duration_s: float
) -> tuple[TimedSegment, NDArray[np.float64] | None]:
    """Engage (``active``) or release the grasp at time ``t`` (the robot model updated at the present state).
    Returns the CoM reference path that goes with it, from the model's CoM after the change to ``com_target`` over
    ``duration_s``, and, on engaging, the CoM shift the payload made (after - before; None on release)."""
    if active:
        before, after = engage(sim)
        shift = after - before
    else:
        after, shift = release(sim), None
    return TimedSegment(t, QuinticSegment.between(after, com_target, duration_s)), shift


def at_grasp_pose(sim: G1Sim, config: FsmConfig, gate_m: float) -> bool:
    """The hand frame within ``gate_m`` of the grasp pose over the object where it is now (the grasp pose of the
    state machine's ``config``; ``sim.robot`` updated at the present state)."""
    robot = sim.robot
    hand = robot.placement(robot.frame_id(PAYLOAD_HAND)).translation
    target = grasp_point(sim.data.xpos[sim.handles.object_body], sim.scene.object_half_size_m, config)
    return float(np.linalg.norm(hand - target)) <= gate_m

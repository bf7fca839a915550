"""Facts about the Unitree G1 23-DOF: where its description lives, joint order, frames, contact points.

The 23-DOF G1 is example-robot-data's 29-DOF ``g1_29dof_rev_1_0.urdf`` with six joints locked at zero
(waist roll/pitch, wrist pitch/yaw on both arms). MuJoCo and Pinocchio are both built from that one file, so the
two engines simulate and analyse the same robot. Nothing here imports a simulator.
"""

from __future__ import annotations

import functools
import importlib.metadata
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from xml.etree import ElementTree

import numpy as np

__all__ = [
    "ACTUATED_JOINTS",
    "FEET",
    "HANDS",
    "LOCKED_JOINTS",
    "MOTOR_ARMATURE",
    "MOTOR_REFLECTED_INERTIA",
    "NUM_ACTUATED",
    "STAND_POSE",
    "URDF_MESH_PREFIX",
    "contact_frame_names",
    "foot_contact_points",
    "foot_contact_spheres",
    "g1_description_dir",
    "g1_urdf_path",
    "sole_frame_name",
    "sole_offset",
    "urdf_joint_limits",
]

#: The six joints of the 29-DOF description that the 23-DOF G1 does not have (locked at q = 0).
LOCKED_JOINTS: tuple[str, ...] = (
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)

#: The 23 actuated joints, in the order used for actions, torques and the QP's ``tau`` block
#: (the URDF's depth-first order: left leg, right leg, waist, left arm, right arm).
ACTUATED_JOINTS: tuple[str, ...] = (
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
)
NUM_ACTUATED = len(ACTUATED_JOINTS)

#: Joint angles (rad) of the nominal standing posture (unlisted joints 0): knees slightly bent, hip pitch + knee +
#: ankle pitch summing to zero so the soles are level, arms relaxed in front of the body.
STAND_POSE: Mapping[str, float] = MappingProxyType({
    "left_hip_pitch_joint": -0.20,
    "left_knee_joint": 0.42,
    "left_ankle_pitch_joint": -0.22,
    "right_hip_pitch_joint": -0.20,
    "right_knee_joint": 0.42,
    "right_ankle_pitch_joint": -0.22,
    "left_shoulder_pitch_joint": 0.20,
    "left_shoulder_roll_joint": 0.20,
    "left_elbow_joint": 0.90,
    "right_shoulder_pitch_joint": 0.20,
    "right_shoulder_roll_joint": -0.20,
    "right_elbow_joint": 0.90,
})


def _two_stage_planetary(rotor: tuple[float, float, float], ratios: tuple[float, float]) -> float:
    """Inertia (kg m^2) a two-stage planetary gearmotor reflects to its output: each rotating part's inertia times
    the square of the reduction downstream of it (rotor: both stages; first stage: the second; second: none)."""
    n1, n2 = ratios
    return rotor[0] * (n1 * n2) ** 2 + rotor[1] * n2**2 + rotor[2]


#: The G1's joint motors (Unitree's specifications: inertia of the rotor and of the two planetary stages in
#: kg m^2, and the stage ratios 1 + Z_ring / Z_sun) and what each reflects through its gearbox. The URDF's effort
#: limits tell the motor of a joint: 88 N m the 7520-14, 139 N m the 7520-22, 25 N m the 5020; each ankle joint is
#: driven by two 5020s through a linkage.
MOTOR_REFLECTED_INERTIA: Mapping[str, float] = MappingProxyType({
    "7520-14": _two_stage_planetary((0.489e-4, 0.098e-4, 0.533e-4), (4.5, 1 + 48 / 22)),
    "7520-22": _two_stage_planetary((0.489e-4, 0.109e-4, 0.738e-4), (4.5, 5.0)),
    "5020": _two_stage_planetary((0.139e-4, 0.017e-4, 0.169e-4), (1 + 46 / 18, 1 + 56 / 16)),
})


def _motor_armature(joint: str) -> float:
    if "ankle" in joint:
        return 2.0 * MOTOR_REFLECTED_INERTIA["5020"]
    if any(k in joint for k in ("hip_pitch", "hip_yaw", "waist_yaw")):
        return MOTOR_REFLECTED_INERTIA["7520-14"]
    if any(k in joint for k in ("hip_roll", "knee")):
        return MOTOR_REFLECTED_INERTIA["7520-22"]
    return MOTOR_REFLECTED_INERTIA["5020"]  # shoulders, elbows, wrist roll


#: Armature (kg m^2) of every actuated joint: its motor's reflected rotor inertia (0.0036-0.025). It is most of the
#: inertia the light distal joints see (an ankle roll joint's own link gives 0.0004): without it a few N m of
#: torque error spin a foot at 1e4 rad/s^2.
MOTOR_ARMATURE: Mapping[str, float] = MappingProxyType({j: _motor_armature(j) for j in ACTUATED_JOINTS})

#: Foot and hand frames (URDF link names; bodies in MuJoCo, BODY frames in Pinocchio).
FEET: tuple[str, str] = ("left_ankle_roll_link", "right_ankle_roll_link")
HANDS: tuple[str, str] = ("left_rubber_hand", "right_rubber_hand")

#: How the URDF names its meshes; MuJoCo needs them relative to a mesh directory instead.
URDF_MESH_PREFIX = "package://example-robot-data/robots/g1_description/meshes/"
_URDF_IN_PACKAGE = "example-robot-data/robots/g1_description/urdf/g1_29dof_rev_1_0.urdf"


@functools.cache
def g1_urdf_path() -> Path:
    """Path of the installed ``g1_29dof_rev_1_0.urdf`` from the example-robot-data distribution."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:  # pragma: no cover - install problem
        raise RuntimeError("example-robot-data is not installed: `pip install example-robot-data`") from exc
    for file in dist.files or ():
        if str(file).endswith(_URDF_IN_PACKAGE):
            path = Path(dist.locate_file(file))
            if path.is_file():
                return path
    raise RuntimeError(f"example-robot-data is installed but has no {_URDF_IN_PACKAGE}")


def g1_description_dir() -> Path:
    """The ``g1_description`` directory (holds ``urdf/`` and ``meshes/``)."""
    return g1_urdf_path().parent.parent


@functools.cache
def foot_contact_spheres(foot: str = FEET[0]) -> tuple[np.ndarray, float]:
    """Centres (4, 3) in the foot (ankle-roll) frame and radius (m) of the foot's collision spheres, read from the
    URDF: MuJoCo's point contacts. The QP uses the sphere bottoms (:func:`foot_contact_points`) as sole points."""
    link = ElementTree.parse(g1_urdf_path()).getroot().find(f"link[@name='{foot}']")
    if link is None:
        raise ValueError(f"unknown foot {foot!r}; valid feet: {list(FEET)}")
    centers, radii = [], []
    for collision in link.findall("collision"):
        sphere = collision.find("geometry/sphere")
        if sphere is None:
            continue
        origin = collision.find("origin")
        xyz = origin.get("xyz", "0 0 0") if origin is not None else "0 0 0"
        centers.append([float(x) for x in xyz.split()])
        radii.append(float(sphere.get("radius")))
    if len(centers) != 4 or len(set(radii)) != 1:
        raise RuntimeError(f"expected 4 equal collision spheres under {foot}, found radii {radii}")
    return np.array(centers), radii[0]


@functools.cache
def urdf_joint_limits() -> dict[str, tuple[float, float, float, float]]:
    """``{joint: (lower_rad, upper_rad, effort_nm, velocity_rad_s)}`` for the actuated joints, from the URDF."""
    root = ElementTree.parse(g1_urdf_path()).getroot()
    limits = {}
    for name in ACTUATED_JOINTS:
        limit = root.find(f"joint[@name='{name}']/limit")
        limits[name] = tuple(float(limit.get(k)) for k in ("lower", "upper", "effort", "velocity"))
    return limits


def foot_contact_points(foot: str = FEET[0]) -> np.ndarray:
    """Sole contact points (4, 3) in the foot frame: the bottoms of the collision spheres when the foot is flat."""
    centers, radius = foot_contact_spheres(foot)
    return centers - np.array([0.0, 0.0, radius])


def sole_offset(foot: str = FEET[0]) -> np.ndarray:
    """Origin of the sole frame in the foot frame (3,): the centre of the four contact points."""
    return foot_contact_points(foot).mean(axis=0)


def sole_frame_name(foot: str) -> str:
    """Name of the sole frame added under ``foot`` (e.g. ``left_ankle_roll_link`` -> ``left_sole``)."""
    return foot.split("_", 1)[0] + "_sole"


def contact_frame_names(foot: str) -> tuple[str, ...]:
    """Names of the four sole contact-point frames added under ``foot``."""
    side = foot.split("_", 1)[0]
    return tuple(f"{side}_foot_contact_{i}" for i in range(len(foot_contact_points(foot))))

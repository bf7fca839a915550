"""Builds the MuJoCo model: the G1 23-DOF from example-robot-data's URDF, attached into ``models/`` scene.

The robot side, from the same URDF Pinocchio loads:

* the six joints of :data:`~controllers.robot_description.LOCKED_JOINTS` are deleted (the child bodies weld to
  their parents at q = 0, exactly what ``pin.buildReducedModel`` does at the neutral configuration);
* a free joint ``floating_base_joint`` on the pelvis; one torque motor per actuated joint, named like the joint,
  with ``ctrlrange`` = the URDF effort limit;
* collisions: the URDF's collision meshes are dropped; the four 5 mm spheres under each foot (named like the
  QP's contact frames) touch the static world; a box fitted to each rubber hand mesh touches the object and
  the table tops; robot self-collisions are off;
* sites at the soles, a tracking camera ``track``, and a ``stand`` keyframe resting on the floor.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

import models
from controllers.robot_description import (
    ACTUATED_JOINTS,
    FEET,
    HANDS,
    LOCKED_JOINTS,
    URDF_MESH_PREFIX,
    contact_frame_names,
    foot_contact_spheres,
    g1_description_dir,
    g1_urdf_path,
    sole_frame_name,
    sole_offset,
    urdf_joint_limits,
)
from g1_locomanip_env.config import SceneConfig, SimConfig, TableConfig

__all__ = ["COLLIDE", "SceneHandles", "build_model", "load_g1_spec"]

BASE_JOINT = "floating_base_joint"
OBJECT_JOINT = "object_joint"
GRASP_WELD = "grasp"
STAND_KEY = "stand"


@dataclass(frozen=True)
class _Bits:
    """contype / conaffinity bits, as documented in the scene MJCF."""

    static: int = 1
    feet: int = 2
    object: int = 4
    hands: int = 8


COLLIDE = _Bits()


@dataclass(frozen=True)
class SceneHandles:
    """Ids in the compiled model that the env reads every step."""

    object_body: int
    object_geom: int
    pick_table_top: int
    place_table_top: int
    place_target_site: int
    grasp_weld: int
    foot_geoms: tuple[tuple[int, ...], tuple[int, ...]]
    hand_geoms: tuple[int, int]
    floor_geom: int


def _stl_bounds(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of a binary STL's vertices, in the mesh's own frame."""
    with open(path, "rb") as f:
        f.seek(80)
        n = int(np.frombuffer(f.read(4), dtype="<u4")[0])
        tri = np.frombuffer(f.read(50 * n), dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    verts = tri["v"].reshape(-1, 3).astype(float)
    return verts.min(axis=0), verts.max(axis=0)


def load_g1_spec(sim: SimConfig) -> mujoco.MjSpec:
    """The G1 23-DOF as an MjSpec (robot only), edited as described in the module docstring."""
    meshdir = g1_description_dir() / "meshes"
    text = g1_urdf_path().read_text().replace(URDF_MESH_PREFIX, "")
    head = text.index(">", text.index("<robot")) + 1
    text = (
        text[:head] + f'<mujoco><compiler meshdir="{meshdir}" discardvisual="false" fusestatic="false"/>'
        "</mujoco>" + text[head:]
    )
    spec = mujoco.MjSpec.from_string(text)
    for name in LOCKED_JOINTS:
        spec.delete(spec.joint(name))

    # Collision geometry: keep the foot spheres, drop collision meshes, visual meshes never collide.
    for geom in list(spec.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.group != 1:
            spec.delete(geom)
        else:
            geom.contype = geom.conaffinity = 0
    for foot in FEET:
        spheres = [g for g in spec.body(foot).geoms if g.type == mujoco.mjtGeom.mjGEOM_SPHERE]
        centers, _ = foot_contact_spheres(foot)
        for geom, name in zip(
            sorted(spheres, key=lambda g: _match(g.pos, centers)), contact_frame_names(foot), strict=True
        ):
            geom.name = name
            geom.contype, geom.conaffinity, geom.condim, geom.group = COLLIDE.feet, 0, 3, 3
        spec.body(foot).add_site(name=sole_frame_name(foot), pos=sole_offset(foot), size=[0.01, 0, 0], group=3)
    for hand in HANDS:
        lo, hi = _stl_bounds(str(meshdir / f"{hand}.STL"))
        spec.body(hand).add_geom(
            name=f"{hand}_collision",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=0.5 * (lo + hi),
            size=0.5 * (hi - lo),
            contype=COLLIDE.hands,
            conaffinity=0,
            condim=4,
            group=3,
            density=0.0,
        )

    spec.body("pelvis").add_freejoint(name=BASE_JOINT)
    limits = urdf_joint_limits()
    for name in ACTUATED_JOINTS:
        joint = spec.joint(name)
        joint.armature = float(sim.armature.get(name, 0.0))
        effort = limits[name][2]
        spec.add_actuator(
            name=name,
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=[-effort, effort],
        )
    pos, xyaxes = _look_at(eye=np.array([0.8, -2.6, 0.5]), target=np.array([0.4, 0.0, -0.1]))
    camera = spec.body("pelvis").add_camera(name="track", mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM, pos=pos, fovy=45)
    camera.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    camera.alt.xyaxes = xyaxes
    return spec


def _match(pos: np.ndarray, centers: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(centers - np.asarray(pos), axis=1)))


def _look_at(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return eye, np.concatenate([right, np.cross(right, forward)])


def _place_table(spec: mujoco.MjSpec, name: str, table: TableConfig, friction: float) -> None:
    spec.body(name).pos = [table.center_x_m, table.center_y_m, 0.0]
    half_x, half_y, t = 0.5 * table.depth_m, 0.5 * table.width_m, table.top_thickness_m
    top, base = spec.geom(f"{name}_top"), spec.geom(f"{name}_base")
    top.size, top.pos = [half_x, half_y, 0.5 * t], [0.0, 0.0, table.height_m - 0.5 * t]
    base.size, base.pos = [0.8 * half_x, 0.8 * half_y, 0.5 * (table.height_m - t)], [0, 0, 0.5 * (table.height_m - t)]
    top.friction[0] = friction


def build_model(scene: SceneConfig | None = None, sim: SimConfig | None = None) -> tuple[mujoco.MjModel, SceneHandles]:
    """Compile the scene with the robot in it; the ``stand`` keyframe has the robot on the floor, object on table."""
    scene = scene or SceneConfig()
    sim = sim or SimConfig()
    spec = mujoco.MjSpec.from_file(str(models.SCENE_XML))
    spec.option.timestep = sim.timestep_s
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{sim.integrator.upper()}")
    _place_table(spec, "pick_table", scene.pick_table, scene.table_friction)
    _place_table(spec, "place_table", scene.place_table, scene.table_friction)
    spec.geom("floor").friction[0] = scene.floor_friction
    obj = spec.geom("object_geom")
    obj.size, obj.mass, obj.friction[0] = list(scene.object_half_size_m), scene.object_mass_kg, scene.object_friction
    target = spec.site("place_target")
    p = scene.place_table
    target.pos = [
        scene.place_target_xy_m[0] - p.center_x_m,
        scene.place_target_xy_m[1] - p.center_y_m,
        p.height_m + 0.001,
    ]

    robot = load_g1_spec(sim)
    with _ignore_empty_prefix_warning():
        spec.attach(robot, frame=spec.worldbody.add_frame(), prefix="")
        spec.add_key(name=STAND_KEY)
        model = spec.compile()
    model.key_qpos[0] = _stand_qpos(model, scene, sim)
    return model, _handles(model)


@contextlib.contextmanager
def _ignore_empty_prefix_warning() -> Iterator[None]:
    """The robot is attached without a name prefix so its bodies keep their URDF names in both engines; MuJoCo
    warns that such a spec may not save to XML, which this project never does. Other warnings pass on."""
    previous = mujoco.get_mju_user_warning()

    def handler(message: str) -> None:
        if "empty prefix" not in message:
            warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)

    mujoco.set_mju_user_warning(handler)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*empty prefix", category=UserWarning)
            yield
    finally:
        mujoco.set_mju_user_warning(previous)


def _stand_qpos(model: mujoco.MjModel, scene: SceneConfig, sim: SimConfig) -> np.ndarray:
    """Robot in the stand pose with its lowest foot sphere touching the floor; object resting on the table."""
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    base = model.joint(BASE_JOINT).qposadr[0]
    qpos[base : base + 7] = [0, 0, 0, 1, 0, 0, 0]
    for name, angle in sim.stand_pose.joints.items():
        qpos[model.joint(name).qposadr[0]] = angle
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    spheres = [model.geom(n).id for foot in FEET for n in contact_frame_names(foot)]
    lowest = min(data.geom_xpos[g, 2] - model.geom_size[g, 0] for g in spheres)
    qpos[base + 2] = -lowest
    obj = model.joint(OBJECT_JOINT).qposadr[0]
    qpos[obj : obj + 7] = [*scene.object_xy_m, scene.pick_table.height_m + scene.object_half_size_m[2], 1, 0, 0, 0]
    return qpos


def _handles(model: mujoco.MjModel) -> SceneHandles:
    gid = lambda name: model.geom(name).id  # noqa: E731
    return SceneHandles(
        object_body=model.body("object").id,
        object_geom=gid("object_geom"),
        pick_table_top=gid("pick_table_top"),
        place_table_top=gid("place_table_top"),
        place_target_site=model.site("place_target").id,
        grasp_weld=model.equality(GRASP_WELD).id,
        foot_geoms=tuple(tuple(gid(n) for n in contact_frame_names(foot)) for foot in FEET),
        hand_geoms=tuple(gid(f"{hand}_collision") for hand in HANDS),
        floor_geom=gid("floor"),
    )

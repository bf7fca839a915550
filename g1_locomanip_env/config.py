"""Frozen, validated configuration of the simulated scene and robot. Variants via ``dataclasses.replace``.

World frame: x forward from the robot's start, y to its left, z up; the robot starts at the origin facing +x.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from controllers.robot_description import ACTUATED_JOINTS, MOTOR_ARMATURE, STAND_POSE

__all__ = [
    "NOMINAL_TASK",
    "Perturbation",
    "PushSchedule",
    "RewardConfig",
    "SceneConfig",
    "SceneRandomization",
    "SimConfig",
    "StandPose",
    "TableConfig",
    "LAYOUTS",
    "LAYOUT_CHOICES",
    "TASKS",
    "TaskCriteria",
    "choose_layout",
    "episode_scene",
    "layout_scene",
    "task_perturbation",
]

#: Where the place table stands (:func:`layout_scene`): ``side`` beside the pick table (the nominal scene: both
#: tables ahead, the robot places facing +x); ``backward`` behind the robot's start (the seed document's capstone:
#: the robot backs away from the pick table with the object, turns round and places facing -x). ``random`` (for
#: the functions that take a layout name) draws one of them per episode seed (:func:`choose_layout`).
LAYOUTS: tuple[str, ...] = ("side", "backward")
LAYOUT_CHOICES: tuple[str, ...] = (*LAYOUTS, "random")


def _check_positive(name: str, *values: float) -> None:
    for value in values:
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value}")


@dataclass(frozen=True, kw_only=True)
class TableConfig:
    """A table: a box whose top surface is at ``height_m``; ``near_edge_x_m`` is its edge nearest the robot."""

    near_edge_x_m: float
    center_y_m: float
    depth_m: float  # along x
    width_m: float  # along y
    height_m: float
    top_thickness_m: float = 0.04

    def __post_init__(self) -> None:
        _check_positive(
            "TableConfig.depth_m/width_m/height_m/top_thickness_m",
            self.depth_m,
            self.width_m,
            self.height_m,
            self.top_thickness_m,
        )
        if self.top_thickness_m >= self.height_m:
            raise ValueError(
                f"TableConfig.top_thickness_m ({self.top_thickness_m}) must be < height_m ({self.height_m})"
            )

    @property
    def center_x_m(self) -> float:
        return self.near_edge_x_m + 0.5 * self.depth_m


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """Tables, object and placement target. Defaults are the nominal scene (seed 0)."""

    pick_table: TableConfig = TableConfig(near_edge_x_m=1.0, center_y_m=0.15, depth_m=0.5, width_m=0.6, height_m=0.72)
    place_table: TableConfig = TableConfig(near_edge_x_m=1.0, center_y_m=-0.6, depth_m=0.5, width_m=0.5, height_m=0.68)
    #: Object (box) centre on the pick table, xy in the world.
    object_xy_m: tuple[float, float] = (1.08, 0.15)
    object_half_size_m: tuple[float, float, float] = (0.03, 0.04, 0.06)
    object_mass_kg: float = 0.5
    #: Where the object should be placed on the place table, xy in the world.
    place_target_xy_m: tuple[float, float] = (1.08, -0.45)
    #: Heading of the robot placing the object (deg from +x towards +y): the place table's side the robot works
    #: from. 0: the table is ahead, like the pick table; 180: behind the robot's start (:func:`layout_scene`).
    place_heading_deg: float = 0.0
    #: Sliding friction coefficients. The floor's is the feet's on it (the floor geom has priority, so its
    #: coefficients govern its contacts); between the object and a table MuJoCo takes the larger of the two.
    floor_friction: float = 1.0
    table_friction: float = 0.8
    object_friction: float = 0.8

    def __post_init__(self) -> None:
        _check_positive("SceneConfig.object_half_size_m", *self.object_half_size_m)
        _check_positive("SceneConfig.object_mass_kg", self.object_mass_kg)
        _check_positive("SceneConfig friction", self.floor_friction, self.table_friction, self.object_friction)
        if not math.isfinite(self.place_heading_deg):
            raise ValueError(f"SceneConfig.place_heading_deg must be finite, got {self.place_heading_deg}")
        for name, table, xy in (
            ("object_xy_m", self.pick_table, self.object_xy_m),
            ("place_target_xy_m", self.place_table, self.place_target_xy_m),
        ):
            inside_x = abs(xy[0] - table.center_x_m) <= 0.5 * table.depth_m
            inside_y = abs(xy[1] - table.center_y_m) <= 0.5 * table.width_m
            if not (inside_x and inside_y):
                raise ValueError(f"SceneConfig.{name} = {xy} is not on its table")


@dataclass(frozen=True, kw_only=True)
class SceneRandomization:
    """Ranges of the per-episode scene randomisation (uniform): object position on its table (+-, m), both
    table heights (+-, m), object mass (kg), placement target (+-, m) and every friction coefficient (relative).
    Seed 0 is always the nominal scene."""

    object_xy_m: float = 0.05
    table_height_m: float = 0.03
    object_mass_kg: tuple[float, float] = (0.3, 1.0)
    target_xy_m: float = 0.05
    friction_rel: float = 0.2

    def sample(self, base: SceneConfig, seed: int, *, object_mass_kg: float | None = None) -> SceneConfig:
        """The scene of episode ``seed`` around ``base``; ``object_mass_kg`` overrides the sampled mass."""
        if seed == 0:
            scene = base
        else:
            rng = np.random.default_rng(seed)
            u = lambda r: float(rng.uniform(-r, r))  # noqa: E731
            f = lambda x: x * (1.0 + u(self.friction_rel))  # noqa: E731
            scene = replace(
                base,
                object_xy_m=(base.object_xy_m[0] + u(self.object_xy_m), base.object_xy_m[1] + u(self.object_xy_m)),
                pick_table=replace(base.pick_table, height_m=base.pick_table.height_m + u(self.table_height_m)),
                place_table=replace(base.place_table, height_m=base.place_table.height_m + u(self.table_height_m)),
                object_mass_kg=float(rng.uniform(*self.object_mass_kg)),
                place_target_xy_m=(
                    base.place_target_xy_m[0] + u(self.target_xy_m),
                    base.place_target_xy_m[1] + u(self.target_xy_m),
                ),
                floor_friction=f(base.floor_friction),
                table_friction=f(base.table_friction),
                object_friction=f(base.object_friction),
            )
        if object_mass_kg is not None:
            scene = replace(scene, object_mass_kg=float(object_mass_kg))
        return scene


@dataclass(frozen=True, kw_only=True)
class PushSchedule:
    """Horizontal pushes on the pelvis (:class:`~g1_locomanip_env.pushes.PelvisPushes`): each ``force_n`` for
    ``duration_s``, towards ``direction_deg`` (world yaw; None: drawn per push), at the onsets ``times_s`` (s of
    simulated time) or, without them, every ``every_s`` from a random fraction (0.5-1) of it. ``while_held``: only
    while the grasp weld holds the object, the periodic schedule counted from the grasp (the env's pushes while
    carrying)."""

    force_n: float = 0.0
    duration_s: float = 0.1
    every_s: float = 2.5
    times_s: tuple[float, ...] = ()
    direction_deg: float | None = None
    while_held: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.force_n) and self.force_n >= 0):
            raise ValueError(f"PushSchedule.force_n must be finite and >= 0, got {self.force_n}")
        _check_positive("PushSchedule.duration_s/every_s", self.duration_s, self.every_s)
        if any(not (math.isfinite(t) and t >= 0) for t in self.times_s) or list(self.times_s) != sorted(self.times_s):
            raise ValueError(f"PushSchedule.times_s must be finite, >= 0 and increasing, got {self.times_s}")
        if self.direction_deg is not None and not math.isfinite(self.direction_deg):
            raise ValueError(f"PushSchedule.direction_deg must be finite or None, got {self.direction_deg}")

    @property
    def active(self) -> bool:
        return self.force_n > 0


@dataclass(frozen=True, kw_only=True)
class Perturbation:
    """A harder variant of the task, applied on every reset on top of the episode's scene and not known to the
    controllers: an object of ``object_mass_kg`` (their payload model keeps the scene's mass: the expert carries a
    heavier box than it believes), pushes on the pelvis while the object is held (each ``push_s`` long, every
    ``push_every_s``, horizontal, towards ``push_direction_deg`` (world yaw; None: drawn per push from the reset
    seed)), and friction scaled (floor, tables, object)."""

    object_mass_kg: float | None = None
    push_n: float = 0.0
    push_s: float = 0.2
    push_every_s: float = 2.0
    push_direction_deg: float | None = None
    friction_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.object_mass_kg is not None:
            _check_positive("Perturbation.object_mass_kg", self.object_mass_kg)
        _check_positive("Perturbation.push_s/push_every_s/friction_scale", self.push_s, self.push_every_s,
                        self.friction_scale)
        if not (math.isfinite(self.push_n) and self.push_n >= 0):
            raise ValueError(f"Perturbation.push_n must be finite and >= 0, got {self.push_n}")
        if self.push_direction_deg is not None and not math.isfinite(self.push_direction_deg):
            raise ValueError(f"Perturbation.push_direction_deg must be finite or None, got {self.push_direction_deg}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Perturbation:
        """A perturbation from a mapping of its fields (as :func:`dataclasses.asdict` writes it); unknown keys are
        an error naming the allowed ones."""
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"perturbation: unknown field(s) {unknown}; allowed: {names}")
        return cls(**values)

    @property
    def active(self) -> bool:
        return self.object_mass_kg is not None or self.push_n > 0 or self.friction_scale != 1.0

    @property
    def pushes(self) -> PushSchedule:
        """The push part: periodic pushes while the object is held."""
        return PushSchedule(force_n=self.push_n, duration_s=self.push_s, every_s=self.push_every_s,
                            direction_deg=self.push_direction_deg, while_held=True)

    def apply(self, scene: SceneConfig) -> SceneConfig:
        """The scene with the heavier object and the scaled friction."""
        k = self.friction_scale
        return replace(
            scene,
            object_mass_kg=scene.object_mass_kg if self.object_mass_kg is None else float(self.object_mass_kg),
            floor_friction=scene.floor_friction * k,
            table_friction=scene.table_friction * k,
            object_friction=scene.object_friction * k,
        )


#: The registered tasks (``gym.make(id)``): id -> the :class:`Perturbation` it makes on every reset. The perturbed
#: ones are what a residual policy has to beat the expert on; the expert's measured success on each is in the env's
#: docstring (:mod:`g1_locomanip_env.env`, "Registered tasks").
NOMINAL_TASK = "G1LocoManip-v0"
TASKS: dict[str, Perturbation] = {
    NOMINAL_TASK: Perturbation(),
    # a 1.2 kg object; the controllers believe the scene's mass (0.3-1.0 kg)
    "G1LocoManip-Heavy-v0": Perturbation(object_mass_kg=1.2),
    # 40 N x 0.1 s (4 N s) on the pelvis every 2.5 s while the object is held, each from a direction of its own
    # (the carrying pushes of the push sweeps; 30 N x 0.2 s every 2 s felled the expert in seeds 5001-5005)
    "G1LocoManip-Push-v0": Perturbation(push_n=40.0, push_s=0.1, push_every_s=2.5),
    # floor, table and object friction halved
    "G1LocoManip-Slippery-v0": Perturbation(friction_scale=0.5),
    # all three
    "G1LocoManip-Hard-v0": Perturbation(object_mass_kg=1.2, push_n=40.0, push_s=0.1, push_every_s=2.5,
                                        friction_scale=0.5),
}


def task_perturbation(env_id: str) -> Perturbation:
    """The perturbation of registered task ``env_id`` (:data:`TASKS`); a clear error for any other id."""
    if env_id not in TASKS:
        raise ValueError(f"unknown task {env_id!r}: the registered tasks are {', '.join(TASKS)}")
    return TASKS[env_id]


#: Where the backward layout's place table is: its edge facing the robot (+x) this far behind the start (m), the
#: target this far in from that edge and centred on the start line (y = 0).
BACKWARD_TABLE_EDGE_X_M = -0.40
BACKWARD_TARGET_INSET_M = 0.08
_LAYOUT_STREAM = 0x1A7  # the random layout's stream, apart from the scene's (default_rng(seed))


def layout_scene(scene: SceneConfig, layout: str) -> SceneConfig:
    """``scene`` with its place table (size and height kept) and target where ``layout`` (one of :data:`LAYOUTS`)
    puts them: ``side`` leaves the scene as it is; ``backward`` moves the table behind the robot's start, its
    long side facing the start, the target on the start line, to be placed facing -x (``place_heading_deg``
    180): the carry backs away from the pick table and turns round."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {list(LAYOUTS)}, got {layout!r}")
    if layout == "side":
        return scene
    table = scene.place_table
    table = replace(table, near_edge_x_m=BACKWARD_TABLE_EDGE_X_M - table.depth_m, center_y_m=0.0)
    target = (BACKWARD_TABLE_EDGE_X_M - BACKWARD_TARGET_INSET_M, 0.0)
    return replace(scene, place_table=table, place_target_xy_m=target, place_heading_deg=180.0)


def choose_layout(layout: str, seed: int | None) -> str:
    """The layout of episode ``seed``: ``layout`` itself, or for ``random`` one of :data:`LAYOUTS` drawn from the
    seed (a stream of its own: the scene randomisation's draws do not change; seed 0, the nominal scene, and
    ``None`` take ``side``)."""
    if layout not in LAYOUT_CHOICES:
        raise ValueError(f"layout must be one of {list(LAYOUT_CHOICES)}, got {layout!r}")
    if layout != "random":
        return layout
    if not seed:
        return LAYOUTS[0]
    return LAYOUTS[int(np.random.default_rng([int(seed), _LAYOUT_STREAM]).integers(len(LAYOUTS)))]


def episode_scene(
    base: SceneConfig,
    seed: int | None = None,
    *,
    randomization: SceneRandomization | None = None,
    object_mass_kg: float | None = None,
    perturbation: Perturbation | None = None,
    layout: str = "side",
) -> tuple[SceneConfig, float]:
    """The scene of one episode and the object mass the controllers believe: ``base`` in the episode's
    ``layout`` (:func:`choose_layout`, :func:`layout_scene`), drawn from ``seed`` by ``randomization`` (None:
    as it is), with ``object_mass_kg`` replacing the object's mass, then made harder by ``perturbation`` (which
    the controllers are not told of: the believed mass is the scene's before it)."""
    base = layout_scene(base, choose_layout(layout, seed))
    scene = base if randomization is None else randomization.sample(base, seed)
    if object_mass_kg is not None:
        scene = replace(scene, object_mass_kg=float(object_mass_kg))
    believed = float(scene.object_mass_kg)
    if perturbation is not None:
        scene = perturbation.apply(scene)
    return scene, believed


@dataclass(frozen=True, kw_only=True)
class TaskCriteria:
    """What the task's stages and its success mean, measured on the simulator (the task status,
    :func:`g1_locomanip_env.status.task_status`; the env's termination, rewards and every script read it).

    The object is *held* while the grasp weld is engaged and *lifted* while held ``lift_m`` above where it lay; it
    *rests* on a surface whose normal force carries at least ``resting_fraction`` of its weight; it is *placed*
    when it rests on the place table within ``place_tolerance_m`` (xy) of the target and is released; it is
    *dropped* when not held and below ``drop_height_m``. The robot has *stepped back* with its feet midpoint
    ``retreat_distance_m`` from the object (xy) and its CoM slower than ``still_speed_mps``. Success: placed after
    a lift, stepped back, not fallen.
    """

    lift_m: float = 0.08
    place_tolerance_m: float = 0.05
    resting_fraction: float = 0.5
    drop_height_m: float = 0.4
    retreat_distance_m: float = 0.4
    still_speed_mps: float = 0.05

    def __post_init__(self) -> None:
        _check_positive("TaskCriteria lift_m/place_tolerance_m/retreat_distance_m/still_speed_mps", self.lift_m,
                        self.place_tolerance_m, self.retreat_distance_m, self.still_speed_mps)
        if not (math.isfinite(self.drop_height_m) and self.drop_height_m >= 0):
            raise ValueError(f"TaskCriteria.drop_height_m must be finite and >= 0, got {self.drop_height_m}")
        if not 0 < self.resting_fraction <= 1:
            raise ValueError(f"TaskCriteria.resting_fraction must be in (0, 1], got {self.resting_fraction}")


@dataclass(frozen=True, kw_only=True)
class RewardConfig:
    """Weights of the reward terms (:mod:`g1_locomanip_env.rewards`). Stage progress (each in [0, 1]; a stage
    passed counts in full): ``approach`` (hand to the grasp pose: 1 - tanh(d / approach_scale_m)), ``grasp``
    (object held), ``lift`` (held object's height over where it lay, per ``lift_m``), ``carry`` (held and lifted
    object to the target: 1 - tanh(d / carry_scale_m)), ``place`` (placed: :class:`TaskCriteria`). Each stage term
    of a step is its weight times the change of its progress. Then ``success`` (once), ``fall`` and ``drop`` (once,
    negative) and ``effort`` (-weight * mean((tau / tau_max)^2) over the step's ticks). A whole expert episode
    earns the five stage weights (10) + success (10) - effort (~0.4)."""

    approach: float = 1.0
    grasp: float = 1.0
    lift: float = 2.0
    carry: float = 2.0
    place: float = 4.0
    success: float = 10.0
    fall: float = 10.0
    drop: float = 10.0
    effort: float = 0.01
    approach_scale_m: float = 0.2
    carry_scale_m: float = 0.3
    #: the lift the progress counts up to: the expert's (``FsmConfig.lift_m``), above the 8 cm that counts as lifted,
    #: so a box that sags short of the expert's lift still has progress to make (the heavy task's gap)
    lift_m: float = 0.10

    def __post_init__(self) -> None:
        for name in ("approach", "grasp", "lift", "carry", "place", "success", "fall", "drop", "effort"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"RewardConfig.{name} must be finite and >= 0, got {value}")
        _check_positive("RewardConfig scales", self.approach_scale_m, self.carry_scale_m, self.lift_m)


@dataclass(frozen=True, kw_only=True)
class StandPose:
    """Joint angles (rad) of the ``stand`` keyframe (default: the robot's nominal :data:`STAND_POSE`); unlisted
    joints are 0. The base height is computed so the feet rest on the floor."""

    joints: dict[str, float] = field(default_factory=lambda: dict(STAND_POSE))

    def __post_init__(self) -> None:
        unknown = set(self.joints) - set(ACTUATED_JOINTS)
        if unknown:
            raise ValueError(f"StandPose.joints: unknown joints {sorted(unknown)}; valid: {list(ACTUATED_JOINTS)}")


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """MuJoCo settings for the robot.

    ``timestep_s`` is 2 ms: one physics step per whole-body-control tick (the QP's dynamics and MuJoCo's then
    describe the same interval; ``implicitfast`` keeps the stiff foot contacts stable at this step).
    ``armature`` (kg m^2, per joint; default: the motors' reflected rotor inertia, :data:`MOTOR_ARMATURE`) is
    mirrored into the Pinocchio model so both mass matrices stay equal.
    """

    timestep_s: float = 0.002
    integrator: str = "implicitfast"
    armature: dict[str, float] = field(default_factory=lambda: dict(MOTOR_ARMATURE))
    stand_pose: StandPose = field(default_factory=StandPose)

    def __post_init__(self) -> None:
        _check_positive("SimConfig.timestep_s", self.timestep_s)
        allowed = ("euler", "implicit", "implicitfast", "rk4")
        if self.integrator not in allowed:
            raise ValueError(f"SimConfig.integrator must be one of {allowed}, got {self.integrator!r}")
        unknown = set(self.armature) - set(ACTUATED_JOINTS)
        if unknown:
            raise ValueError(f"SimConfig.armature: unknown joints {sorted(unknown)}; valid: {list(ACTUATED_JOINTS)}")

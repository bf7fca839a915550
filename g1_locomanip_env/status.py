"""The task's status, measured on the simulator: the one definition of held, lifted, placed, dropped, fallen, stepped
back and success (:class:`~g1_locomanip_env.config.TaskCriteria`). The env's termination, rewards, observation and
info, the capstone scenario, the evaluation and the demonstrations all read it.

``status = task_status(sim, criteria, fsm_config, previous)``: ``previous`` is the status of the last call in the
same episode (None at its start), which carries the episode's memory: where the object lay, and the furthest stage
reached (a stage once passed counts as passed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.expert import FsmConfig, grasp_point
from controllers.frames import feet_midpoint
from controllers.robot_model import PAYLOAD_HAND
from g1_locomanip_env.config import TaskCriteria
from g1_locomanip_env.measure import object_surface_force, object_weight_n
from g1_locomanip_env.sim import G1Sim

__all__ = ["STAGES", "TaskStatus", "task_status"]

#: The stages of the task, in order: :attr:`TaskStatus.stage` is the index of the furthest one reached.
STAGES: tuple[str, ...] = ("approach", "held", "lifted", "placed")


@dataclass(frozen=True, kw_only=True)
class TaskStatus:
    """The task at one instant (world frame, SI units)."""

    stage: int  # furthest of STAGES reached: 0 before the grasp, 1 held, 2 lifted, 3 placed after a lift
    held: bool  # the grasp weld is engaged
    lift_m: float  # height of the held object above where it lay (0 when not held)
    lifted: bool  # held and lifted by at least criteria.lift_m
    on_place_table: bool  # resting on the place table
    placement_error_m: float  # object centre to the target, xy
    placed: bool  # resting on the place table within tolerance of the target, released
    grasp_distance_m: float  # grasping hand frame to the grasp pose over the object where it is
    retreat_m: float  # feet midpoint to the object, xy
    stepped_back: bool  # retreat_m at least criteria.retreat_distance_m, the CoM still
    fallen: bool  # pelvis below the sim's fall height, or the simulation became unstable
    unstable: bool  # MuJoCo met a non-finite or huge acceleration
    dropped: bool  # not held, below criteria.drop_height_m (and the simulation stable)
    success: bool  # placed after a lift, stepped back, not fallen
    object_position: NDArray[np.float64]  # (3,) object centre
    hand_position: NDArray[np.float64]  # (3,) grasping hand frame
    object_start_z_m: float  # the object's height when the episode started

    @property
    def ended(self) -> bool:
        """Nothing more can happen in the episode: success, a fall (or instability) or a drop."""
        return self.success or self.fallen or self.dropped

    def unmet(self) -> str | None:
        """The first success condition not met, in words (None on success)."""
        if self.success:
            return None
        if self.fallen:
            return "simulation unstable" if self.unstable else "robot fell"
        if self.dropped:
            return "object dropped"
        if self.stage < 3:
            return f"object not placed (furthest stage: {STAGES[self.stage]})"
        if not self.placed:
            return "object not resting on the place table within tolerance of the target"
        return "robot has not stepped back and come to rest"


def task_status(
    sim: G1Sim, criteria: TaskCriteria, grasp: FsmConfig, previous: TaskStatus | None = None
) -> TaskStatus:
    """The task's status now (it reads the state with :meth:`G1Sim.read_state`: no extra Pinocchio pass in a
    physics step whose state was read already). ``grasp``: the state machine configuration whose grasp pose the
    approach is measured to; ``previous``: the last status of this episode (None: the episode starts now)."""
    sim.read_state()
    data, h, robot = sim.data, sim.handles, sim.robot
    obj = data.xpos[h.object_body].copy()
    z0 = float(obj[2]) if previous is None else previous.object_start_z_m
    stage = 0 if previous is None else previous.stage
    held = sim.grasp_active
    on_place = object_surface_force(sim, h.place_table_top) >= criteria.resting_fraction * object_weight_n(sim)
    target = np.array(sim.scene.place_target_xy_m)
    placement_error = float(np.linalg.norm(obj[:2] - target))
    placed = bool(on_place and not held and placement_error <= criteria.place_tolerance_m)
    unstable = sim.unstable()
    fallen = sim.fallen() or unstable
    dropped = bool(not held and obj[2] < criteria.drop_height_m) and not unstable
    lift = float(obj[2] - z0) if held else 0.0
    lifted = held and lift >= criteria.lift_m
    if held:
        stage = max(stage, 2 if lifted else 1)
    if placed and stage >= 2:
        stage = 3
    mid = feet_midpoint(robot)
    away = float(np.hypot(obj[0] - mid.x, obj[1] - mid.y))
    still = float(np.linalg.norm(robot.data.vcom[0])) < criteria.still_speed_mps
    stepped_back = away >= criteria.retreat_distance_m and still
    hand = robot.placement(robot.frame_id(PAYLOAD_HAND)).translation.copy()
    grasp_distance = float(np.linalg.norm(hand - grasp_point(obj, sim.scene.object_half_size_m, grasp)))
    return TaskStatus(
        stage=stage,
        held=held,
        lift_m=lift,
        lifted=lifted,
        on_place_table=bool(on_place),
        placement_error_m=placement_error,
        placed=placed,
        grasp_distance_m=grasp_distance,
        retreat_m=away,
        stepped_back=stepped_back,
        fallen=fallen,
        unstable=unstable,
        dropped=dropped,
        success=bool(stage == 3 and placed and stepped_back and not fallen),
        object_position=obj,
        hand_position=hand,
        object_start_z_m=z0,
    )

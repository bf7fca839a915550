"""Closed-loop scenarios of the whole-body controller on the simulated G1, returning JSON-ready results.

Each ``run_*`` builds a fresh :class:`~g1_locomanip_env.sim.G1Sim`, runs the QP every 2 ms and returns a dict with
the shared keys (``scenario, seed, success, fell, sim_time_s, wall_time_s, control_hz, solver, qp,
pinocchio_passes_per_tick, eom_residual_max, friction_violation_max_n, torque_limit_violation_max_nm``) and a
per-scenario ``metrics`` block.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from controllers.expert import Phase
from controllers.frames import feet_midpoint, planar_pose
from controllers.gait import GaitConfig
from controllers.ik import whole_body_ik
from controllers.locomotion import (
    STEP_ADJUSTMENT,
    UPPER_BODY_WALKING_POSTURE,
    GaitTracker,
    StepAdjustment,
    gait_for_speed,
    sole_pose4,
)
from controllers.qp import QPConfig
from controllers.recovery import RecoveryConfig, StepRecovery
from controllers.robot_description import HANDS
from controllers.trajectory import QuinticSegment, SO3Path
from controllers.wbc import TaskGains, WbcConfig, WholeBodyController
from g1_locomanip_env.config import (
    PushSchedule,
    SceneConfig,
    SceneRandomization,
    TaskCriteria,
    choose_layout,
    episode_scene,
)
from g1_locomanip_env.expert import LocoManipExpert
from g1_locomanip_env.measure import read_foot_contacts
from g1_locomanip_env.progress import SimProgress
from g1_locomanip_env.pushes import PelvisPushes
from g1_locomanip_env.sim import G1Sim
from g1_locomanip_env.status import task_status
from g1_locomanip_env.video import StateRecorder
from g1_locomanip_env.wbc_loop import WbcLoop

__all__ = [
    "EIGHT_DIRECTIONS",
    "PUSH_DIRECTIONS",
    "push_direction_deg",
    "WALK_DIRECTIONS",
    "run_capstone",
    "run_reach",
    "run_stand",
    "run_walk",
    "standing_setup",
]

#: Named push directions: degrees from the robot's forward axis (+x of its start frame) towards its left (+y).
PUSH_DIRECTIONS = {"sagittal": 0.0, "lateral": 90.0}
#: The push sweep's default: every 45 degrees.
EIGHT_DIRECTIONS = tuple(str(d) for d in range(0, 360, 45))


def push_direction_deg(direction: str | float) -> float:
    """A push direction as degrees from the robot's forward axis towards its left: a name of ``PUSH_DIRECTIONS``
    or a finite number of degrees (e.g. ``"135"``: backward, to the left)."""
    if isinstance(direction, str) and direction in PUSH_DIRECTIONS:
        return PUSH_DIRECTIONS[direction]
    try:
        deg = float(direction)
    except (TypeError, ValueError):
        deg = math.nan
    if not math.isfinite(deg):
        raise ValueError(f"push direction must be one of {list(PUSH_DIRECTIONS)} or a finite number of degrees "
                         f"(from the robot's forward axis towards its left), got {direction!r}")
    return deg


#: A stance foot that moves more than this (m) from where it started has stepped.
STEP_TOLERANCE_M = 0.01
#: CoM error (m) under which a push counts as recovered.
RECOVERY_TOLERANCE_M = 0.01
#: With stepping: standing again (the recovery's end) within this time (s) of the push onset counts as recovered.
STANDING_AGAIN_S = 3.0


def _closed_loop(
    sim: G1Sim,
    loop: WbcLoop,
    recorder: StateRecorder,
    n_ticks: int,
    *,
    before: Callable[[int], None] | None = None,
    after: Callable[[int], None] | None = None,
) -> tuple[bool, int, float]:
    """``n_ticks`` control ticks, each: ``before(k)`` (set references), controller tick, ``after(k)`` (measure),
    state capture for the video, one physics step; stops at a fall. The video is rendered after the loop, outside
    its wall time. Leaves the controller's model at the final state. Returns (fell, ticks run, wall time in s)."""
    fell, k = False, -1
    t_wall = time.perf_counter()
    for k in range(n_ticks):  # noqa: B007
        if before is not None:
            before(k)
        loop.tick()
        if after is not None:
            after(k)
        recorder.maybe_capture(k)
        sim.step_physics()
        if sim.fallen():
            fell = True
            break
    wall = time.perf_counter() - t_wall
    recorder.write()
    sim.read_state()
    return fell, k + 1, wall


def open_floor_scene(distance_m: float = 50.0) -> SceneConfig:
    """The nominal scene with the tables (and the box and target on them) moved ``distance_m`` further ahead, so a
    walking test has open floor in every direction."""
    scene = SceneConfig()

    def moved(table):
        return replace(table, near_edge_x_m=table.near_edge_x_m + distance_m)

    return replace(
        scene,
        pick_table=moved(scene.pick_table),
        place_table=moved(scene.place_table),
        object_xy_m=(scene.object_xy_m[0] + distance_m, scene.object_xy_m[1]),
        place_target_xy_m=(scene.place_target_xy_m[0] + distance_m, scene.place_target_xy_m[1]),
    )


def standing_setup(
    *,
    solver: str = "proxsuite",
    core: str | None = None,
    config: WbcConfig | None = None,
    scene: SceneConfig | None = None,
) -> tuple[G1Sim, WholeBodyController, WbcLoop]:
    """A sim at the ``stand`` keyframe (the nominal scene, or ``scene``) and a controller holding it: CoM, feet and
    pelvis at their start, posture = the stand pose, both feet in contact. ``core``: the QP's implementation
    (``QPConfig.core``; None: the config's)."""
    sim = G1Sim(scene)
    sim.yardstick_every = 500  # bare mj_step samples across the run (the JSON's bare_mj_step_ms)
    config = config or WbcConfig()
    qp = replace(config.qp, solver=solver) if core is None else replace(config.qp, solver=solver, core=core)
    config = replace(config, qp=qp, dt=sim.timestep)
    controller = WholeBodyController(sim.robot, config)
    controller.hold_current(sim.read_state())
    return sim, controller, WbcLoop(sim, controller)


def _shared(
    scenario: str,
    seed: int,
    solver: str,
    sim: G1Sim,
    loop: WbcLoop,
    wall_s: float,
    success: bool,
    fell: bool,
    metrics: dict,
) -> dict:
    stats = loop.stats
    bare_ms = sim.bare_step_ms()
    step_ms = wall_s / max(stats.ticks, 1) * 1e3
    return {
        "scenario": scenario,
        "seed": seed,
        "success": bool(success),
        "fell": bool(fell),
        "sim_time_s": sim.time,
        "wall_time_s": wall_s,
        "control_hz": 1.0 / sim.timestep,
        "solver": solver,
        "qp_core": loop.controller.qp.core,  # "compiled" or "python" (QPConfig.core)
        "qp": stats.summary(),
        "pinocchio_passes_per_tick": loop.pinocchio_passes_per_tick,
        # wall time per 2 ms physics step, all in, against a bare mj_step of the scene measured in this run
        "ms_per_physics_step": step_ms,
        "bare_mj_step_ms": bare_ms,
        "bare_mj_steps_per_physics_step": step_ms / bare_ms,
        "stages": sim.timer.summary(),
        "eom_residual_max": stats.eom_residual_max,
        "friction_violation_max_n": stats.friction_violation_max_n,
        "torque_limit_violation_max_nm": stats.torque_limit_violation_max_nm,
        "metrics": metrics,
    }


def _feet_positions(controller: WholeBodyController) -> np.ndarray:
    return np.array([sole_pose4(controller, side)[:3] for side in ("left", "right")])


def run_stand(
    *,
    seconds: float = 10.0,
    push_newtons: float = 0.0,
    push_seconds: float = 0.1,
    push_at: float = 2.0,
    push_direction: str = "lateral",
    seed: int = 0,
    solver: str = "proxsuite",
    video: Path | None = None,
    video_quality: str = "fast",
    qp: QPConfig | None = None,
    config: WbcConfig | None = None,
    step_recovery: bool | RecoveryConfig = False,
) -> dict:
    """Stand in double support; optionally push the pelvis with ``push_newtons`` for ``push_seconds``, horizontally
in ``push_direction`` (a name or degrees: :func:`push_direction_deg`; in the robot's start frame).

    ``recovery_time_s`` is measured from the push onset to the moment the CoM error falls below 1 cm for good;
    ``recovered`` means that happened within 2 s, with no step and no fall.

    ``step_recovery`` (True or a :class:`~controllers.recovery.RecoveryConfig`): the robot steps when the capture
    point leaves what its ankles and hips recover (:class:`~controllers.recovery.StepRecovery`). Then
    ``recovery_steps`` counts the steps, ``back_to_standing_s`` is the time from the push onset until it stands
    again (both feet down, the CoM at rest over them: the recovery's end), and ``recovered_with_steps`` (the run's
    success) means no fall and standing again within ``STANDING_AGAIN_S`` (3 s) of the onset: after the steps, or
    without a step the CoM back within 1 cm by then (a foot that slid is then a step the robot did not plan:
    ``stepped`` says so).
    The CoM error is then measured against the controller's CoM reference (it moves with the steps).
    """
    direction_deg = push_direction_deg(push_direction)
    for name, value in (("seconds", seconds), ("push_seconds", push_seconds), ("push_at", push_at)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value}")
    if not math.isfinite(push_newtons):
        raise ValueError(f"push_newtons must be finite, got {push_newtons}")
    if qp is not None:
        config = replace(config or WbcConfig(), qp=qp)
    sim, controller, loop = standing_setup(solver=solver, config=config)
    recorder = StateRecorder(sim, video, quality=video_quality)
    pelvis = sim.pelvis_body
    heading = planar_pose(controller.robot.placement(controller.robot.frame_id("pelvis"))).yaw + math.radians(
        direction_deg)
    force = push_newtons * np.array([math.cos(heading), math.sin(heading), 0.0])
    com_ref = controller.com.position_ref.copy()
    feet0 = _feet_positions(controller)
    dt = controller.config.dt  # the control period (one QP per tick)
    n_ticks = round(seconds / dt)
    com_err = np.zeros(n_ticks)
    feet_moved = np.zeros(n_ticks)
    robot = controller.robot

    stepper = None
    if step_recovery is not False:
        stepper = StepRecovery(controller, None if step_recovery is True else step_recovery)

    def push(k: int) -> None:
        t = k * dt
        pushing = push_newtons != 0.0 and push_at <= t < push_at + push_seconds
        sim.data.xfrc_applied[pelvis, :3] = force if pushing else 0.0
        if stepper is not None:
            stepper.update(t)

    def measure(k: int) -> None:
        ref = com_ref if stepper is None else controller.com.position_ref
        com_err[k] = np.linalg.norm(robot.com(robot.q) - ref)
        feet_moved[k] = np.linalg.norm(_feet_positions(controller) - feet0, axis=1).max()

    fell, ticks, wall = _closed_loop(sim, loop, recorder, n_ticks, before=push, after=measure)
    com_err = com_err[:ticks]
    stepped = bool(feet_moved[:ticks].max() > STEP_TOLERANCE_M)
    if push_newtons != 0.0:
        start = round(push_at / dt)
        bad = np.nonzero(com_err > RECOVERY_TOLERANCE_M)[0]
        if fell or start >= len(com_err):
            recovery = None
        elif len(bad) == 0 or bad[-1] < start:
            recovery = 0.0
        elif bad[-1] + 1 < len(com_err):
            recovery = (bad[-1] + 1 - start) * dt
        else:
            recovery = None
        recovered = recovery is not None and recovery <= 2.0 and not stepped and not fell
        success = recovered
    else:
        recovery, recovered = None, not fell and not stepped
        success = recovered and com_err.max() < 0.005
    metrics = {
        "com_error_max_m": float(com_err.max()),
        "recovered": bool(recovered),
        "recovery_time_s": recovery,
        "stepped": bool(stepped),
        "push_newtons": push_newtons,
        "push_direction": push_direction,
        "push_direction_deg": direction_deg,
        "com_error_final_m": float(com_err[-1]),
    }
    if stepper is not None:
        steps = len(stepper.touchdowns)
        standing_s = (stepper.finished_at[-1] - push_at) if stepper.finished_at and push_newtons != 0.0 else None
        again = standing_s is not None and standing_s <= STANDING_AGAIN_S and not stepper.active
        metrics.update({
            "step_recovery": True,
            "recovery_steps": steps,
            "recovery_plans": len(stepper.plans),
            "back_to_standing_s": standing_s,
            "stepping_at_end": bool(stepper.active),
            "recovered_with_steps": bool(not fell and (again if steps > 0 else (
                recovery is not None and recovery <= STANDING_AGAIN_S))),
            "footsteps": [{"t": round(t, 4), "side": side, "xy": [round(float(v), 4) for v in xy]}
                          for t, side, xy in stepper.touchdowns],
        })
        success = metrics["recovered_with_steps"]
    return _shared("stand", seed, solver, sim, loop, wall, success, fell, metrics)


def run_reach(
    *,
    hand: str = "left",
    target_offset: ArrayLike = (0.0, 0.0, 0.0),
    seed: int = 0,
    solver: str = "proxsuite",
    core: str | None = None,
    seconds: float = 4.0,
    reach_seconds: float = 1.5,
    start_s: float = 0.0,
    video: Path | None = None,
    video_quality: str = "fast",
) -> dict:
    """Reach with one hand, in double support, to its nominal position plus ``target_offset`` (pelvis frame, m).

    A whole-body IK gives one configuration with the hand at the target (feet and CoM xy kept, pelvis upright as
    far as it can); the hand, CoM, posture and pelvis references follow quintics to it in ``reach_seconds``, then
    hold. ``hand_error_m`` is the distance to the target at the end; ``com_error_max_m`` is against the CoM
    reference; ``plan_hand_error_m`` says how well the IK itself reached (a target out of the body's reach).
    """
    if hand not in ("left", "right"):
        raise ValueError(f"hand must be 'left' or 'right', got {hand!r}")
    offset = np.asarray(target_offset, dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"target_offset must be three finite numbers (m), got {target_offset}")
    if not (math.isfinite(reach_seconds) and reach_seconds > 0):
        raise ValueError(f"reach_seconds must be a positive duration (s), got {reach_seconds}")
    if not (math.isfinite(start_s) and start_s >= 0):
        raise ValueError(f"start_s must be a duration >= 0 (s), got {start_s}")
    if not (math.isfinite(seconds) and seconds > start_s + reach_seconds):
        raise ValueError(
            f"seconds (run_scenario.py reach --seconds) must be longer than the reach, which ends at "
            f"{start_s + reach_seconds:g} s (it starts at {start_s:g} s and takes {reach_seconds:g} s); got {seconds}"
        )
    sim, controller, loop = standing_setup(solver=solver, core=core)
    recorder = StateRecorder(sim, video, quality=video_quality)
    task = controller.hands[f"{hand}_rubber_hand"]
    controller.set_hand_active(task.frame, True)
    robot = controller.robot
    q0 = robot.q.copy()
    start = robot.fk_frame(q0, task.frame)
    pelvis0 = robot.fk_frame(q0, "pelvis").rotation
    target = start.translation + pelvis0 @ offset
    # Whole-body plan: one configuration (IK) with the hand at the target and the feet and CoM xy kept; the
    # posture, CoM and pelvis references move to it together with the hand, so no two tasks fight at the end.
    plan = whole_body_ik(robot, q0, {task.frame: target})
    hand_path = QuinticSegment.between(start.translation, target, reach_seconds)
    com_path = QuinticSegment.between(controller.com.position_ref, plan.com, reach_seconds)
    posture_path = QuinticSegment.between(q0[7:], plan.q[7:], reach_seconds)
    pelvis_rot = SO3Path(pelvis0, robot.fk_frame(plan.q, "pelvis").rotation, reach_seconds)
    dt = controller.config.dt  # the control period (one QP per tick)
    n_ticks = round(seconds / dt)
    com_err = np.zeros(n_ticks)
    zero3 = np.zeros(3)

    def references(k: int) -> None:
        t = k * dt - start_s  # stand still until start_s, then reach
        p, v, a = hand_path.sample(t)
        task.set_reference(pin.SE3(start.rotation, p), np.concatenate([v, zero3]), np.concatenate([a, zero3]))
        controller.com.set_reference(*com_path.sample(t))
        controller.posture.set_reference(*posture_path.sample(t))
        controller.pelvis.set_reference(*pelvis_rot.sample(t))

    def measure(k: int) -> None:
        com_err[k] = np.linalg.norm(robot.com(robot.q) - controller.com.position_ref)

    fell, ticks, wall = _closed_loop(sim, loop, recorder, n_ticks, before=references, after=measure)
    com_err_max = float(com_err[:ticks].max())
    hand_error = float(np.linalg.norm(robot.fk_frame(robot.q, task.frame).translation - target))
    metrics = {
        "hand": hand,
        "target_offset_m": offset.tolist(),
        "hand_error_m": hand_error,
        "com_error_max_m": com_err_max,
        "plan_hand_error_m": plan.hand_errors_m[task.frame],
    }
    return _shared("reach", seed, solver, sim, loop, wall, not fell and hand_error < 0.01, fell, metrics)


WALK_DIRECTIONS = {"forward": (1.0, 0.0), "backward": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}


def run_walk(
    *,
    distance: float = 1.0,
    direction: str = "forward",
    turn_deg: float = 0.0,
    step_length: float | None = None,
    seed: int = 0,
    solver: str = "proxsuite",
    video: Path | None = None,
    video_quality: str = "fast",
    settle_s: float = 1.0,
    gait: GaitConfig | None = None,
    pushes: PushSchedule | None = None,
    step_adjustment: StepAdjustment | None = STEP_ADJUSTMENT,
    speed: float | None = None,
    upper_body_posture: TaskGains | None = None,
) -> dict:
    """Walk ``distance`` m in ``direction`` (in the start frame) while turning ``turn_deg``, stop in double
    support and settle for ``settle_s``. ``step_length`` (m per step) sets the limit for the chosen direction.
    ``speed`` (m/s, forward walks only): the gait, upper-body gains and step adjustment of
    :func:`~controllers.locomotion.gait_for_speed` instead (``step_length``, ``gait``, ``step_adjustment`` and
    ``upper_body_posture`` left at their defaults, else a ``ValueError``). ``upper_body_posture``: the waist's and
    arms' gains while walking (default :data:`~controllers.locomotion.UPPER_BODY_WALKING_POSTURE`).
    The walk is on open floor (:func:`open_floor_scene`). ``pushes`` push the pelvis on the way (random times and
    directions drawn from ``seed``; the JSON lists them).

    ZMP is measured from MuJoCo's foot-floor contact forces (centre of pressure) against the hull of the soles
    of the feet touching the floor, on the ticks the feet carry at least half the robot's weight (the first few
    ticks after reset, while the robot settles onto the floor from zero penetration, carry less and have no
    meaningful ZMP; their count is reported as ``zmp_unsupported_ticks``).
    """
    if direction not in WALK_DIRECTIONS:
        raise ValueError(f"direction must be one of {list(WALK_DIRECTIONS)}, got {direction!r}")
    for name, value in (("distance", distance), ("turn_deg", turn_deg), ("settle_s", settle_s)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    if distance < 0 or settle_s < 0:
        raise ValueError("distance and settle_s must be >= 0")
    # open floor: a 2 m walk forward would otherwise run into the table 1 m ahead (hands into its top)
    sim, controller, loop = standing_setup(solver=solver, scene=open_floor_scene())
    dt = controller.config.dt  # the control period (one QP per tick)
    upper_body = upper_body_posture or UPPER_BODY_WALKING_POSTURE
    if speed is not None:
        if (direction != "forward" or step_length is not None or gait is not None or upper_body_posture is not None
                or step_adjustment is not STEP_ADJUSTMENT):
            raise ValueError("speed is for forward walks, without step_length, gait, upper_body_posture or "
                             "step_adjustment (it sets them)")
        preset = gait_for_speed(speed, dt)
        gait, upper_body, step_adjustment = preset.gait, preset.upper_body_posture, preset.step_adjustment
    gait = gait or GaitConfig(dt=dt)
    if step_length is not None:
        if not (math.isfinite(step_length) and step_length > 0):
            raise ValueError(f"step_length must be finite and > 0, got {step_length}")
        field = {"forward": "step_length", "backward": "back_step_length"}.get(direction, "side_step_length")
        gait = replace(gait, footsteps=replace(gait.footsteps, **{field: step_length}))
    tracker = GaitTracker(controller, gait, step_adjustment=step_adjustment, upper_body_posture=upper_body)
    recorder = StateRecorder(sim, video, quality=video_quality)
    robot = controller.robot
    start = feet_midpoint(robot)
    ux, uy = WALK_DIRECTIONS[direction]
    goal = start.compose(distance * ux, distance * uy, math.radians(turn_deg))
    pattern = tracker.start(0.0, goal)
    hands0 = _hands_in_pelvis(robot)
    n_ticks = round((pattern.t_end + settle_s) / dt)
    com_err, arm_drift, zmp_margin = (np.full(n_ticks, np.nan) for _ in range(3))
    com_ref = np.zeros(3)
    weight = robot.total_mass * float(np.linalg.norm(robot.gravity))

    def references(k: int) -> None:
        com_ref[:] = tracker.update(k * dt).com

    pusher = _pusher(pushes, seed)

    def measure(k: int) -> None:
        com_err[k] = np.linalg.norm(robot.com(robot.q) - com_ref)
        arm_drift[k] = np.linalg.norm(_hands_in_pelvis(robot) - hands0, axis=1).max()
        reading = read_foot_contacts(sim)
        if reading.normal_force_n >= 0.5 * weight:
            zmp_margin[k] = reading.margin_m
        pusher.apply(sim)

    fell, ticks, wall = _closed_loop(sim, loop, recorder, n_ticks, before=references, after=measure)
    com_err_max, arm_drift = float(np.max(com_err[:ticks])), float(np.max(arm_drift[:ticks]))
    margins = zmp_margin[:ticks][~np.isnan(zmp_margin[:ticks])]
    zmp_margin = float(margins.min()) if margins.size else math.nan
    end = feet_midpoint(robot)
    sample = tracker.pattern.sample((ticks - 1) * dt)
    final_error = float(np.hypot(end.x - goal.x, end.y - goal.y))
    yaw_error = math.degrees(abs(goal.relative(end)[2]))
    walk_time = max(
        pattern.t_end
        - gait.initial_hold_s
        - gait.initial_double_support_s
        - gait.final_double_support_s
        - gait.final_settle_s,
        1e-9,
    )
    final = tracker.pattern  # the walk's last plan (a shifted landing replans the rest of the walk)
    metrics = {
        "steps_taken": sample.step_index,
        "steps_planned": final.steps_before + final.n_steps,
        "distance_m": float(np.hypot(end.x - start.x, end.y - start.y)),
        "final_pose_error_m": final_error,
        "final_yaw_error_deg": yaw_error,
        "average_speed_mps": float(np.hypot(end.x - start.x, end.y - start.y)) / walk_time,
        "arm_drift_max_m": arm_drift,
        "zmp_margin_min_m": None if math.isnan(zmp_margin) else zmp_margin,
        "zmp_unsupported_ticks": int(ticks - margins.size),
        "com_tracking_error_max_m": com_err_max,
        "direction": direction,
        "turn_deg": turn_deg,
        "speed_command_mps": speed,
        "step_length_m": gait.footsteps.step_length if direction == "forward" else None,
        "step_period_s": gait.single_support_s + gait.double_support_s,
        "pushes": _push_log(pusher),
        "step_adjustments": _adjustment_log(tracker.adjustments),
    }
    success = (
        not fell
        and sample.step_index == final.steps_before + final.n_steps
        and final_error < 0.05
        and yaw_error < 5.0
        and (zmp_margin > 0.0 or bool(pusher.log))  # a push may take the ZMP to the sole's edge: the ankle at work
    )
    return _shared("walk", seed, solver, sim, loop, wall, success, fell, metrics)


def _pusher(pushes: PushSchedule | None, seed: int) -> PelvisPushes:
    """The pushes of a run, their random times and directions from the run's seed (a stream of their own)."""
    pusher = PelvisPushes(pushes or PushSchedule())
    pusher.reset(np.random.default_rng([int(seed), _PUSH_STREAM]))
    return pusher


_PUSH_STREAM = 0x9054


def _push_log(pusher: PelvisPushes) -> list[dict]:
    s = pusher.schedule
    return [{"t_s": round(t, 6), "direction_deg": round(deg, 6), "force_n": s.force_n, "duration_s": s.duration_s}
            for t, deg in pusher.log]


def _adjustment_log(adjustments) -> list[dict]:
    return [{"t_s": round(t, 6), "step": i, "shift_m": [float(v) for v in d]} for t, i, d in adjustments]


def _hands_in_pelvis(robot) -> np.ndarray:
    T = robot.fk_frame(robot.q, "pelvis")
    return np.array([T.actInv(robot.fk_frame(robot.q, h)).translation for h in HANDS])


def run_capstone(
    *,
    seed: int = 0,
    nominal: bool = False,
    object_mass: float | None = None,
    solver: str = "proxsuite",
    video: Path | None = None,
    video_quality: str = "fast",
    plots: Path | None = None,
    max_seconds: float = 90.0,
    criteria: TaskCriteria | None = None,
    layout: str = "side",
    pushes: PushSchedule | None = None,
    progress: bool | None = None,
    step_recovery: bool = True,
) -> dict:
    """The loco-manipulation task end to end under the scripted expert (state machine + gait + QP): walk to the
    table, reach, grasp (weld), lift, carry to the place table, place, release, step back.

    The scene is drawn from ``seed`` (:class:`~g1_locomanip_env.config.SceneRandomization`; seed 0, or
    ``nominal``, is the nominal scene) in ``layout`` (:data:`~g1_locomanip_env.config.LAYOUT_CHOICES`: the place
    table beside the pick table, behind the start, or either drawn from the seed), ``object_mass`` (kg) overrides
    its mass. ``pushes`` push the pelvis (random times and directions drawn from ``seed``; e.g. ``while_held``: while
    the object is carried); the JSON lists them. The run ends when the state machine
    is DONE or FAILED, at a fall, or after ``max_seconds``; ``success`` is the task status's at the end
    (:func:`~g1_locomanip_env.status.task_status`: placed after a lift, the robot stepped back, nothing dropped, no
    fall), measured every 20 ms like the env's.

    ``step_recovery``: the expert steps when a push moves the capture point out of its feet while it stands (the
    task then ends as FAILED, standing: ``metrics.recovery_steps``); False: it does not.

    ``video``: an mp4 of the run (camera ``capstone``, 768 x 576, 25 fps; ``video_quality`` ``"fast"``: no floor
    reflection, shadow or multisampling, ``"full"``: all three, :data:`~g1_locomanip_env.sim.RENDER_QUALITIES`),
    rendered after it from the states
    recorded on the way (:class:`~g1_locomanip_env.video.StateRecorder`, two processes): the run's wall time and
    per-stage timings do not include rendering. ``progress``: bars on stderr, the simulated seconds and phase
    while the run goes, then the video's frames (None: only when stderr is a terminal).
    """
    if object_mass is not None and not (math.isfinite(object_mass) and object_mass > 0):
        raise ValueError(f"object_mass must be finite and > 0 kg, got {object_mass}")
    if not (math.isfinite(max_seconds) and max_seconds > 0):
        raise ValueError(f"max_seconds must be finite and > 0, got {max_seconds}")
    criteria = criteria or TaskCriteria()
    layout = choose_layout(layout, seed)
    scene, _ = episode_scene(SceneConfig(), seed, randomization=None if nominal else SceneRandomization(),
                             object_mass_kg=object_mass, layout=layout)
    sim = G1Sim(scene)
    sim.yardstick_every = 500  # bare mj_step samples across the run (the JSON's bare_mj_step_ms)
    expert = LocoManipExpert(sim, solver=solver, step_recovery=step_recovery)
    # multiples of 16: the video encoder takes them as they are
    recorder = StateRecorder(sim, video, camera="capstone", size=(768, 576), progress=progress, quality=video_quality)
    pusher = _pusher(pushes, seed)
    robot, dt = sim.robot, sim.timestep
    n_ticks = round(max_seconds / dt)
    status_every = round(0.02 / dt)  # the task status at the env's 50 Hz
    log = _CapstoneLog(n_ticks) if plots is not None else None  # traces only for the plots
    obj = sim.handles.object_body
    status = task_status(sim, criteria, expert.fsm_config)
    lift, drift = 0.0, 0.0
    carry_back, carry_at = 0.0, None  # distance walked backward with the object; where the last sample stood
    hands0: np.ndarray | None = None
    fell = False
    bar = SimProgress(max_seconds, desc=f"capstone seed {seed}", enabled=progress)
    bar_every = round(0.1 / dt)  # the bar's update, every 0.1 s of simulated time
    t_wall = time.perf_counter()
    k = 0
    for k in range(n_ticks):  # noqa: B007
        if k % bar_every == 0:
            bar.update(sim.time, expert.phase.name)
        sol = expert.tick()
        cmd = expert.command
        # metrics of this tick
        if sim.grasp_active:
            lift = max(lift, float(sim.data.xpos[obj, 2]) - status.object_start_z_m)
        # arm drift: hands relative to the pelvis while walking, against their value once the hand's own motion
        # (to the ready pose) is over: what the arms hold while the legs walk
        if cmd.walking and (cmd.hand is None or expert.fsm.path_done(sim.time)):
            rel = _hands_in_pelvis(robot)
            hands0 = rel if hands0 is None else hands0
            drift = max(drift, float(np.linalg.norm(rel - hands0, axis=1).max()))
        else:
            hands0 = None
        if k % status_every == 0:
            status = task_status(sim, criteria, expert.fsm_config, status)
            if expert.phase is Phase.WALK_WITH_OBJECT:  # backward: against the heading the robot has
                here = feet_midpoint(robot)
                if carry_at is not None:
                    d = here.xy - carry_at.xy
                    carry_back += max(0.0, -float(d @ [np.cos(here.yaw), np.sin(here.yaw)]))
                carry_at = here
        if log is not None:
            log.record(k, sim, expert, sol)
        recorder.maybe_capture(k)
        pusher.apply(sim)
        sim.step_physics()
        if sim.fallen():
            fell = True
            expert.tick()  # lets the state machine see the fall
            break
        if expert.phase in (Phase.DONE, Phase.FAILED):
            break
    wall = time.perf_counter() - t_wall
    bar.close(sim.time, expert.phase.name)
    recorder.write()
    status = task_status(sim, criteria, expert.fsm_config, status)
    fsm = expert.fsm
    if status.success:
        reason = None
    elif fsm.failure_reason is not None:
        reason = fsm.failure_reason
    elif fell:  # between two of the state machine's checks
        reason = f"robot fell (phase {fsm.phase.name})"
    elif fsm.phase is not Phase.DONE:
        reason = f"episode limit of {max_seconds:.0f} s reached in {fsm.phase.name}"
    else:
        reason = status.unmet()
    metrics = {
        "phases": [{"name": name, "t_enter": t} for name, t in fsm.history],
        "failure_reason": reason,
        "object_lift_height_m": lift,
        "object_dropped": status.dropped,
        "placement_error_m": status.placement_error_m,
        "hand_reach_error_m": fsm.grasp_error_m,
        "arm_drift_max_m": drift,
        "carry_backward_m": carry_back,
        "pushes": _push_log(pusher),
        "step_adjustments": _adjustment_log(expert.step_adjustments),
        "recovery_steps": expert.recovery_steps,
        "steps_taken": expert.steps_taken,
        "object_mass_kg": sim.object_mass_kg,
        "grasp_com_shift_m": None if expert.grasp_com_shift_m is None else expert.grasp_com_shift_m.tolist(),
        "object_final_position_m": status.object_position.tolist(),
        "place_surface_z_m": float(sim.scene.place_table.height_m),
        "layout": layout,
        "stage": status.stage,
        "retreat_m": status.retreat_m,
        "real_time_factor": sim.time / wall if wall > 0 else None,
    }
    if plots is not None:
        from g1_locomanip_env.plots import write_capstone_plots

        write_capstone_plots(log.trim(k + 1), fsm.history, Path(plots))
    return _shared("capstone", seed, solver, sim, expert.loop, wall, status.success, fell, metrics)


class _CapstoneLog:
    """Per-tick traces for the capstone plots."""

    def __init__(self, n: int) -> None:
        self.t = np.full(n, np.nan)
        self.com, self.com_ref = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
        self.zmp, self.zmp_ref = np.full((n, 2), np.nan), np.full((n, 2), np.nan)
        self.hand, self.hand_ref = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
        self.solve_ms = np.full(n, np.nan)
        self.phase = np.zeros(n, dtype=int)
        self.fz = np.full((n, 2), np.nan)  # measured normal force per foot (N)

    def record(self, k: int, sim: G1Sim, expert: LocoManipExpert, sol) -> None:
        robot, c = expert.robot, expert.controller
        self.t[k] = sim.time
        self.com[k] = robot.com(robot.q)
        self.com_ref[k] = c.com.position_ref
        reading = read_foot_contacts(sim)
        if reading.zmp is not None:
            self.zmp[k] = reading.zmp
        pattern = expert.tracker.pattern
        if expert.command.walking and pattern is not None:
            self.zmp_ref[k] = pattern.sample(sim.time).zmp_ref
        else:
            self.zmp_ref[k] = c.com.position_ref[:2]  # standing: the ZMP under the CoM target
        hand_task = c.hands["left_rubber_hand"]
        if hand_task.enabled:  # the tracked point: the hand, or the held object's centre
            self.hand[k] = robot.fk_frame(robot.q, hand_task.frame).translation
            self.hand_ref[k] = hand_task.pose_ref.translation
        self.solve_ms[k] = sol.solve_time_ms
        self.phase[k] = int(expert.phase)
        self.fz[k] = reading.foot_normal_forces_n

    def trim(self, n: int) -> _CapstoneLog:
        for name, value in vars(self).items():
            setattr(self, name, value[:n])
        return self

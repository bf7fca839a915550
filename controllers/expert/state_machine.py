"""The loco-manipulation state machine: walk to the table, grasp, lift, carry, place, release, step back.

Pure: numpy only (no simulator, no rigid-body library). Every tick it takes what was measured
(:class:`FsmInputs`) and returns what the whole-body controller and the gait should do (:class:`FsmCommand`):
the phase, the left hand's task (off, or a reference for the hand frame or, while holding, for the object's
centre, in the world or in the walking frame), stance or walking, a new walking goal when a walk starts, the
weld, and whether the controller's model carries the object.

Phases and their exits (each phase also has a timeout that leads to FAILED with a reason):

    IDLE                  -> WALK_TO_TABLE          after ``idle_s``; the hand goes to the ready pose (raised in
                                                    front of the shoulder) while the robot walks up to the table
    WALK_TO_TABLE         -> STOP_AND_STABILIZE     the gait reports its plan done (feet together, CoM settled)
    STOP_AND_STABILIZE    -> REACH                  CoM speed below ``settle_speed_mps`` for ``settle_s``
    REACH                 -> GRASP                  pre-grasp, then grasp pose reached (within tolerance, slow):
                                                    the weld is commanded
    GRASP                 -> LIFT                   weld engaged, held ``grasp_hold_s``
    LIFT                  -> WALK_WITH_OBJECT       object ``lift_check_m`` above where it lay, hand settled
    WALK_WITH_OBJECT      -> STOP_AND_STABILIZE_2   the carry's walks done (the object keeps its pose in the walking
                                                    frame): straight to the place stance, or, when that turns the
                                                    robot round, first straight back from the pick table
    STOP_AND_STABILIZE_2  -> PLACE                  CoM settled
    PLACE                 -> RELEASE                object resting on the target surface: the weld is released
    RELEASE               -> RETREAT                weld off for ``release_s``
    RETREAT               -> DONE                   hand up, step back with it at the ready pose, arm down, hand
                                                    task off, CoM settled
    any                   -> FAILED                 fall, object dropped, or the phase's timeout

Geometry (:class:`TaskGeometry`) is given once per episode: the object's pose and size on the pick table, the
target point, the heading to place it from and the heights of the two surfaces. The grasp is from above: the hand
frame goes to ``grasp_height_m`` above the object's top; the weld keeps whatever relative pose it finds. While
holding, the references are for the object's centre (the runner tracks a frame there), so the hand's turning, which
the 5-joint arm cannot prevent while it also positions the hand, does not move where the object goes.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.frames import rz, to_frame
from controllers.gait.footsteps import Pose2D
from controllers.trajectory import SE3Segment

__all__ = [
    "FsmCommand",
    "FsmConfig",
    "FsmInputs",
    "HandCommand",
    "LocoManipStateMachine",
    "Phase",
    "TaskGeometry",
    "grasp_point",
]


class Phase(enum.IntEnum):
    IDLE = 0
    WALK_TO_TABLE = 1
    STOP_AND_STABILIZE = 2
    REACH = 3
    GRASP = 4
    LIFT = 5
    WALK_WITH_OBJECT = 6
    STOP_AND_STABILIZE_2 = 7
    PLACE = 8
    RELEASE = 9
    RETREAT = 10
    DONE = 11
    FAILED = 12


@dataclass(frozen=True, kw_only=True)
class FsmConfig:
    """Durations (s), distances (m), tolerances and timeouts (s) of the state machine."""

    idle_s: float = 0.5
    settle_s: float = 0.3
    settle_speed_mps: float = 0.02  # CoM speed under which the robot counts as standing still
    #: Where the robot stops: feet midpoint this far behind the object (x) and the object this far to the left of
    #: it (y: in front of the left shoulder). Close enough for the G1's short arm: its toes reach under the table
    #: top, so the hand is carried raised (the ready pose) while walking up to it.
    standoff_m: float = 0.24
    lateral_m: float = 0.15
    #: Hand frame above the object's top when grasping (the hand's box reaches 4.3 cm below its frame).
    grasp_height_m: float = 0.05
    #: Hand frame relative to the object's centre in x and y when grasping (centres the hand's box over it).
    grasp_xy_m: tuple[float, float] = (-0.066, 0.015)
    pregrasp_height_m: float = 0.10  # above the grasp pose
    #: Ready pose of the hand while walking up to a table and away from it: this far ahead of the walking frame,
    #: in front of the shoulder, at the pre-grasp height.
    ready_forward_m: float = 0.12
    ready_s: float = 1.5  # rest <-> ready
    reach_s: float = 1.5  # ready to pre-grasp
    approach_s: float = 1.2  # pre-grasp to grasp
    grasp_tolerance_m: float = 0.01
    hand_settled_speed_mps: float = 0.03
    grasp_hold_s: float = 0.2  # after the weld engages, before lifting
    lift_m: float = 0.10
    lift_s: float = 1.2
    lift_check_m: float = 0.08
    place_clearance_m: float = 0.03  # object bottom above the target surface at the end of the descent
    place_descent_s: float = 1.5  # from the carry pose to the clearance above the surface
    place_press_mps: float = 0.02  # then down at this speed until the object rests on the surface
    release_s: float = 0.4
    retreat_up_m: float = 0.08
    retreat_up_s: float = 0.8
    step_back_m: float = 0.25
    #: A carry whose place stance is turned more than ``back_away_turn_deg`` from the pick stance first walks
    #: straight back ``back_away_m`` from the pick table (turning where it stands would sweep the object and the
    #: arm through the table's edge), then turns on the way to the place stance.
    back_away_m: float = 0.5
    back_away_turn_deg: float = 45.0
    #: Object counts as dropped below this height when not held and not on a table (m).
    drop_height_m: float = 0.4
    #: How often a runner measures the inputs and checks the transitions (:meth:`LocoManipStateMachine.step`); the
    #: command (the hand's reference) is sampled every control tick in between (:meth:`~LocoManipStateMachine.
    #: command`). Every condition the state machine checks holds for tenths of seconds, so 50 Hz loses nothing.
    check_period_s: float = 0.02
    timeouts_s: dict[str, float] = field(
        default_factory=lambda: {
            "IDLE": 5.0,
            "WALK_TO_TABLE": 40.0,
            "STOP_AND_STABILIZE": 5.0,
            "REACH": 8.0,
            "GRASP": 3.0,
            "LIFT": 5.0,
            "WALK_WITH_OBJECT": 40.0,
            "STOP_AND_STABILIZE_2": 5.0,
            "PLACE": 8.0,
            "RELEASE": 3.0,
            "RETREAT": 20.0,
        }
    )

    def __post_init__(self) -> None:
        for name in ("idle_s", "settle_s", "settle_speed_mps", "ready_s", "reach_s", "approach_s",
                     "grasp_tolerance_m", "lift_s", "place_descent_s", "place_press_mps",
                     "release_s", "retreat_up_s", "check_period_s", "back_away_m", "back_away_turn_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"FsmConfig.{name} must be finite and > 0, got {value}")
        unknown = set(self.timeouts_s) - {p.name for p in Phase}
        if unknown:
            valid = [p.name for p in Phase]
            raise ValueError(f"FsmConfig.timeouts_s: unknown phases {sorted(unknown)}; valid: {valid}")
        if not 0 < self.lift_check_m < self.lift_m:
            raise ValueError(f"FsmConfig needs 0 < lift_check_m < lift_m, got {self.lift_check_m}, {self.lift_m}")


@dataclass(frozen=True, kw_only=True)
class TaskGeometry:
    """The episode's scene as the expert knows it (privileged): world frame; the pick table faces the robot's
    start (the robot picks facing +x), the place table is worked from ``place_heading`` (rad from +x)."""

    object_position: tuple[float, float, float]  # centre, resting on the pick table
    object_half_size: tuple[float, float, float]
    place_target_xy: tuple[float, float]
    place_surface_z: float  # height of the place table's top
    pick_surface_z: float
    place_heading: float = 0.0

    @property
    def object_top_z(self) -> float:
        return self.object_position[2] + self.object_half_size[2]


@dataclass(frozen=True, kw_only=True)
class FsmInputs:
    """What was measured this tick."""

    t: float
    hand_position: NDArray[np.float64]  # (3,) left hand frame, world
    hand_rotation: NDArray[np.float64]  # (3, 3)
    hand_speed_mps: float
    com_speed_mps: float
    robot_pose: Pose2D  # feet midpoint and heading
    walk_frame: Pose2D  # the frame "walk" hand commands are relative to (the runner's; the pelvis in ours)
    gait_done: bool  # the walking plan (if any) has ended and settled
    weld_engaged: bool
    object_position: NDArray[np.float64]  # (3,) centre, world
    object_on_target_surface: bool  # resting on the place table's top
    fallen: bool


@dataclass(frozen=True)
class HandCommand:
    """Left-hand reference: pose, velocity and acceleration (world axes). In ``frame="walk"`` the pose,
    velocity and acceleration are relative to the walking frame (:attr:`FsmInputs.walk_frame`: planar, z
    absolute); the runner composes them with that frame each tick."""

    position: NDArray[np.float64]
    rotation: NDArray[np.float64]
    velocity: NDArray[np.float64]
    angular_velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]
    angular_acceleration: NDArray[np.float64]
    frame: str = "world"
    point: str = "hand"  # "hand": the hand frame; "object": the held object's centre (while holding it)


@dataclass(frozen=True)
class FsmCommand:
    phase: Phase
    hand: HandCommand | None  # None: the hand task is off (posture holds the arm)
    walking: bool  # the gait owns the feet, CoM and stance; otherwise both feet in contact, CoM held
    walk_goal: Pose2D | None  # a new goal for the gait: emitted once, on the tick a walk starts
    weld: bool
    payload: bool  # the controller's model carries the object (from the tick the weld engages until release)
    failure_reason: str | None = None


@dataclass
class _HandPath:
    frame: str  # "world" or "walk"
    point: str  # "hand" or "object"
    t0: float
    segments: list[SE3Segment]

    @property
    def duration(self) -> float:
        return sum(seg.duration for seg in self.segments)

    @property
    def end(self) -> NDArray[np.float64]:
        return self.segments[-1].end[0]

    def segment_end(self, t: float) -> HandCommand:
        """Where the segment under way at ``t`` ends (the last one's end after the path), at rest."""
        tau = t - self.t0
        for seg in self.segments:
            if tau <= seg.duration or seg is self.segments[-1]:
                p, R = seg.end
                zero = np.zeros(3)
                return HandCommand(np.array(p, dtype=float), np.array(R, dtype=float), zero, zero, zero, zero,
                                   frame=self.frame, point=self.point)
            tau -= seg.duration
        raise AssertionError("unreachable")

    def sample(self, t: float) -> HandCommand:
        tau = t - self.t0
        for seg in self.segments:
            if tau <= seg.duration or seg is self.segments[-1]:
                p, R, v, w, a, dw = seg.sample(tau)
                return HandCommand(p, R, v, w, a, dw, frame=self.frame, point=self.point)
            tau -= seg.duration
        raise AssertionError("unreachable")


class LocoManipStateMachine:
    """One episode of the capstone task. ``step(inputs)`` once per control tick."""

    def __init__(self, geometry: TaskGeometry, config: FsmConfig | None = None) -> None:
        self.geometry, self.config = geometry, config or FsmConfig()
        self.phase = Phase.IDLE
        self.t_enter = 0.0
        self.history: list[tuple[str, float]] = [(Phase.IDLE.name, 0.0)]
        self.failure_reason: str | None = None
        self.weld = False
        self._path: _HandPath | None = None  # the hand's present path (None: hand task off)
        #: Incremented whenever a new hand path is planned (runners plan the rest of the body to match it).
        self.plan_count = 0
        self._walk_goal: Pose2D | None = None
        self._walk_started = False
        self._settled_since: float | None = None
        self._grasp_error: float | None = None
        self._press_t0: float | None = None
        self._started = False
        self._last_t = 0.0
        self._rest_rel: NDArray[np.float64] | None = None  # hand at rest, in the walking frame
        self._retreat_stage = 0
        #: Hand orientation at the grasp relative to the walking frame, kept while holding.
        self._hold_R: NDArray[np.float64] | None = None
        self._carry_legs: list[Pose2D] = []  # walks of the carry still to start

    # ------------------------------------------------------------------ geometry
    def table_stance(self) -> Pose2D:
        g, c = self.geometry, self.config
        return Pose2D(g.object_position[0] - c.standoff_m, g.object_position[1] - c.lateral_m, 0.0)

    def place_stance(self) -> Pose2D:
        """Where the robot stands to place: the target ``standoff_m`` ahead and ``lateral_m`` to the left of the
        feet midpoint, facing ``place_heading``."""
        g, c = self.geometry, self.config
        target = Pose2D(g.place_target_xy[0], g.place_target_xy[1], g.place_heading)
        return target.compose(-c.standoff_m, -c.lateral_m)

    def carry_legs(self, start: Pose2D) -> list[Pose2D]:
        """The walks of the carry from ``start`` (the pick stance): to the place stance, first straight back
        ``back_away_m`` when the place stance is turned more than ``back_away_turn_deg`` from ``start``."""
        c, goal = self.config, self.place_stance()
        if abs(start.relative(goal)[2]) > math.radians(c.back_away_turn_deg):
            return [start.compose(-c.back_away_m, 0.0), goal]
        return [goal]

    def grasp_position(self) -> NDArray[np.float64]:
        """Where the hand frame grasps the object as it lay at the start (:func:`grasp_point`)."""
        g = self.geometry
        return grasp_point(g.object_position, g.object_half_size, self.config)

    def ready_position(self) -> NDArray[np.float64]:
        """The ready pose in the walking frame."""
        c = self.config
        z = self.grasp_position()[2] + c.pregrasp_height_m
        return np.array([c.ready_forward_m, c.lateral_m + c.grasp_xy_m[1], z])

    @property
    def grasp_error_m(self) -> float | None:
        """Hand distance to the grasp pose when the weld was commanded (None before)."""
        return self._grasp_error

    @property
    def hand_path(self) -> tuple[str, str, NDArray[np.float64], float] | None:
        """``(frame, point, final position, duration)`` of the present hand path, None when the hand is off."""
        if self._path is None:
            return None
        return self._path.frame, self._path.point, self._path.end, self._path.duration

    # ------------------------------------------------------------------ tick
    def step(self, x: FsmInputs) -> FsmCommand:
        self._last_t = x.t
        if not self._started:
            self._started, self.t_enter = True, x.t
            self.history[0] = (Phase.IDLE.name, x.t)
            self._rest_rel = to_frame(x.walk_frame, np.asarray(x.hand_position, dtype=float))
        if self.phase not in (Phase.DONE, Phase.FAILED):
            self._check_failures(x)
        if self.phase not in (Phase.DONE, Phase.FAILED):
            self._advance(x)
        return self.command(x.t, x.weld_engaged)

    def _check_failures(self, x: FsmInputs) -> None:
        g, c = self.geometry, self.config
        if x.fallen:
            self._fail("robot fell")
            return
        on_a_table = x.object_position[2] > min(g.pick_surface_z, g.place_surface_z) - 0.02
        if not x.weld_engaged and (x.object_position[2] < c.drop_height_m or not on_a_table):
            self._fail("object dropped")
            return
        timeout = c.timeouts_s.get(self.phase.name)
        if timeout is not None and x.t - self.t_enter > timeout:
            self._fail(f"timeout in {self.phase.name} after {timeout:.1f} s")

    def abort(self, t: float, reason: str) -> None:
        """End the task at ``t`` as FAILED with ``reason`` (the runner's: e.g. a push it had to step away from)."""
        if self.phase not in (Phase.DONE, Phase.FAILED):
            self._last_t = t
            self._fail(reason)

    def _fail(self, reason: str) -> None:
        self.failure_reason = f"{reason} (phase {self.phase.name})"
        self._path = None
        self._enter(Phase.FAILED, self._last_t)

    def _enter(self, phase: Phase, t: float) -> None:
        self.phase, self.t_enter = phase, t
        self.history.append((phase.name, t))
        self._settled_since = None

    def _settled(self, x: FsmInputs) -> bool:
        """CoM slower than the threshold for ``settle_s`` in a row."""
        if x.com_speed_mps > self.config.settle_speed_mps:
            self._settled_since = None
            return False
        if self._settled_since is None:
            self._settled_since = x.t
        return x.t - self._settled_since >= self.config.settle_s

    def _plan(
        self,
        x: FsmInputs,
        waypoints: list[tuple[NDArray[np.float64], float]],
        frame: str = "world",
        point: str = "hand",
    ) -> None:
        """Path of ``point`` (the hand frame, or the held object's centre) from where it is through
        ``(position, duration)`` waypoints, in ``frame``. Orientation: the grasp's while the object is held, else
        the hand's present one (references only: the 5-joint arm cannot also choose the hand's orientation, so
        the controller tracks position; steering the object's centre rather than the hand makes the hand's
        turning harmless for where the object goes)."""
        turn = rz(x.walk_frame.yaw)
        R = turn @ self._hold_R if self._hold_R is not None else np.asarray(x.hand_rotation, dtype=float)
        p = np.asarray(x.object_position if point == "object" else x.hand_position, dtype=float)
        if frame == "walk":
            p, R = to_frame(x.walk_frame, p), turn.T @ R
        segments = []
        for target, duration in waypoints:
            segments.append(SE3Segment(p, R, target, R, duration))
            p = np.asarray(target, dtype=float)
        self._path = _HandPath(frame, point, x.t, segments)
        self.plan_count += 1

    def path_done(self, t: float) -> bool:
        """The hand has reached the end of its present path (False without one)."""
        return self._path is not None and t - self._path.t0 >= self._path.duration

    def _walk(self, goal: Pose2D) -> None:
        self._walk_goal, self._walk_started = goal, False

    def _advance(self, x: FsmInputs) -> None:
        c, g = self.config, self.geometry
        P = Phase
        dt_phase = x.t - self.t_enter
        if self.phase is P.IDLE:
            if dt_phase >= c.idle_s:
                self._plan(x, [(self.ready_position(), c.ready_s)], frame="walk")
                self._walk(self.table_stance())
                self._enter(P.WALK_TO_TABLE, x.t)
        elif self.phase is P.WALK_TO_TABLE:
            if self._walk_started and x.gait_done:
                self._enter(P.STOP_AND_STABILIZE, x.t)
        elif self.phase is P.STOP_AND_STABILIZE:
            if self._settled(x):
                grasp = self.grasp_position()
                pregrasp = grasp + [0.0, 0.0, c.pregrasp_height_m]
                self._plan(x, [(pregrasp, c.reach_s), (grasp, c.approach_s)])
                self._enter(P.REACH, x.t)
        elif self.phase is P.REACH:
            error = float(np.linalg.norm(x.hand_position - self.grasp_position()))
            if self.path_done(x.t) and error < c.grasp_tolerance_m and x.hand_speed_mps < c.hand_settled_speed_mps:
                self._grasp_error = error
                self.weld = True
                self._enter(P.GRASP, x.t)
        elif self.phase is P.GRASP:
            if x.weld_engaged and dt_phase >= c.grasp_hold_s:
                self._hold_R = rz(x.walk_frame.yaw).T @ np.asarray(x.hand_rotation, dtype=float)
                lifted = np.asarray(x.object_position, dtype=float) + [0.0, 0.0, c.lift_m]
                self._plan(x, [(lifted, c.lift_s)], point="object")
                self._enter(P.LIFT, x.t)
        elif self.phase is P.LIFT:
            lifted = x.object_position[2] - g.object_position[2] >= c.lift_check_m
            if lifted and self.path_done(x.t) and x.hand_speed_mps < c.hand_settled_speed_mps:
                # carry: the hand keeps its pose relative to the walking frame
                here = to_frame(x.walk_frame, self._path.end)
                self._plan(x, [(here, 0.2)], frame="walk", point="object")
                self._carry_legs = self.carry_legs(x.robot_pose)
                self._walk(self._carry_legs.pop(0))
                self._enter(P.WALK_WITH_OBJECT, x.t)
        elif self.phase is P.WALK_WITH_OBJECT:
            if self._walk_started and x.gait_done:
                if self._carry_legs:
                    self._walk(self._carry_legs.pop(0))
                else:
                    self._enter(P.STOP_AND_STABILIZE_2, x.t)
        elif self.phase is P.STOP_AND_STABILIZE_2:
            if self._settled(x):
                tx, ty = g.place_target_xy
                obj_z = g.place_surface_z + g.object_half_size[2] + c.place_clearance_m
                self._plan(x, [(np.array([tx, ty, obj_z]), c.place_descent_s)], point="object")
                self._press_t0 = None
                self._enter(P.PLACE, x.t)
        elif self.phase is P.PLACE:
            if x.object_on_target_surface:
                self.weld = False
                self._plan(x, [(np.asarray(x.hand_position, dtype=float), c.release_s)])  # hold still
                self._enter(P.RELEASE, x.t)
        elif self.phase is P.RELEASE:
            if not x.weld_engaged and dt_phase >= c.release_s:
                self._hold_R = None
                self._plan(x, [(np.asarray(x.hand_position) + [0.0, 0.0, c.retreat_up_m], c.retreat_up_s)])
                self._retreat_stage = 0
                self._enter(P.RETREAT, x.t)
        elif self.phase is P.RETREAT:
            if self._retreat_stage == 0 and self.path_done(x.t):
                # hand clear above the object: step back with the hand at the ready pose
                self._plan(x, [(self.ready_position(), c.ready_s)], frame="walk")
                self._walk(x.robot_pose.compose(-c.step_back_m, 0.0))
                self._retreat_stage = 1
            elif self._retreat_stage == 1 and self._walk_started and x.gait_done:
                self._plan(x, [(self._rest_rel, c.ready_s)], frame="walk")  # away from the table: arm down
                self._retreat_stage = 2
            elif self._retreat_stage == 2 and self.path_done(x.t):
                self._path = None  # the posture takes the arm over
                self._retreat_stage = 3
            elif self._retreat_stage == 3 and self._settled(x):
                self._enter(P.DONE, x.t)

    # ------------------------------------------------------------------ output
    def command(self, t: float, weld_engaged: bool) -> FsmCommand:
        """The command at time ``t`` in the present phase, without measuring or checking transitions (between two
        :meth:`step` s; ``weld_engaged``: the weld as it is now)."""
        P = Phase
        walking = self.phase in (P.WALK_TO_TABLE, P.WALK_WITH_OBJECT) or (
            self.phase is P.RETREAT and self._retreat_stage == 1
        )
        goal = None
        if walking and not self._walk_started and self._walk_goal is not None:
            goal, self._walk_started = self._walk_goal, True
        if self._path is None:
            hand = None
        elif self.phase is P.PLACE:
            hand = self._place_reference(t)
        else:
            hand = self._path.sample(t)
        payload = self.weld and weld_engaged
        return FsmCommand(self.phase, hand, walking, goal, self.weld, payload, self.failure_reason)

    def hand_goal(self, t: float) -> HandCommand | None:
        """Where the hand's present path segment goes, at rest (None when the hand is off): a function of the state
        the segment started from, where :meth:`command`'s timed sample also depends on the time since. In PLACE's
        press, past the descent, the press reference itself (it has no end: it moves until the object rests)."""
        if self._path is None:
            return None
        if self.phase is Phase.PLACE and t - self._path.t0 > self._path.duration:
            return self._place_reference(t)
        return self._path.segment_end(t)

    def _place_reference(self, t: float) -> HandCommand:
        """The object's centre descends to the clearance above the target, then is pressed down slowly until the
        object rests on the surface."""
        cmd = self._path.sample(t)
        tau = t - self._path.t0
        if tau <= self._path.duration:
            return cmd
        if self._press_t0 is None:
            self._press_t0 = t
        v = np.array([0.0, 0.0, -self.config.place_press_mps])
        p = cmd.position + v * (t - self._press_t0)
        zero = np.zeros(3)
        return HandCommand(p, cmd.rotation, v, zero, zero, zero, point="object")



def grasp_point(
    object_position: ArrayLike, object_half_size: ArrayLike, config: FsmConfig
) -> NDArray[np.float64]:
    """The grasp pose's position: the hand frame ``config.grasp_height_m`` above the top of the object centred at
    ``object_position`` (world), offset ``config.grasp_xy_m`` in x and y (the hand's box centred over it)."""
    x, y, z = object_position
    top = z + object_half_size[2]
    return np.array([x + config.grasp_xy_m[0], y + config.grasp_xy_m[1], top + config.grasp_height_m])

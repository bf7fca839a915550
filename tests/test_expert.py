"""The capstone's state machine (pure: driven here by a kinematic stand-in for the robot), its hand paths, the
payload in the Pinocchio model and the grasp, scene randomisation. (The nominal capstone end to end, through the
env: tests/test_env_modes.py.)"""

import math
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

from controllers.expert import FsmConfig, FsmInputs, LocoManipStateMachine, Phase, TaskGeometry
from controllers.gait import Pose2D
from controllers.trajectory import SE3Segment, so3_exp, so3_log

GEOMETRY = TaskGeometry(
    object_position=(1.08, 0.15, 0.78),
    object_half_size=(0.03, 0.04, 0.06),
    place_target_xy=(1.08, -0.45),
    place_surface_z=0.68,
    pick_surface_z=0.72,
)


class _KinematicWorld:
    """Stand-in for robot + simulator: the hand (or the held object's centre) is where it is commanded, a walk
    takes ``walk_s`` and ends at its goal, the weld engages the tick after it is commanded, the object follows the
    hand while welded and rests on the target surface when its bottom reaches it."""

    def __init__(self, walk_s: float = 3.0, dt: float = 0.01, geometry: TaskGeometry = GEOMETRY) -> None:
        self.dt, self.walk_s, self.t = dt, walk_s, 0.0
        self.geometry = geometry
        self.pose = Pose2D(0.0, 0.0, 0.0)
        self.hand = np.array([0.07, 0.23, 0.69])
        self.obj = np.array(geometry.object_position)
        self.weld, self.walk_end, self.fallen = False, None, False
        self.offset = None

    def _over_target(self) -> bool:
        return bool(np.linalg.norm(self.obj[:2] - self.geometry.place_target_xy) < 0.1)

    def inputs(self) -> FsmInputs:
        g = self.geometry
        surface = g.place_surface_z + g.object_half_size[2]
        on_target = abs(self.obj[2] - surface) < 1e-3 and self._over_target()
        return FsmInputs(
            t=self.t,
            hand_position=self.hand.copy(),
            hand_rotation=np.eye(3),
            hand_speed_mps=0.0,
            com_speed_mps=0.0,
            robot_pose=self.pose,
            walk_frame=self.pose,
            gait_done=self.walk_end is not None and self.t >= self.walk_end,
            weld_engaged=self.weld,
            object_position=self.obj.copy(),
            object_on_target_surface=bool(on_target),
            fallen=self.fallen,
        )

    def apply(self, cmd) -> None:
        if cmd.walk_goal is not None:
            self.start, self.goal, self.walk_end = self.pose, cmd.walk_goal, self.t + self.walk_s
        if self.walk_end is not None:  # the robot moves smoothly from start to goal during the walk
            s = min(max(1.0 - (self.walk_end - self.t) / self.walk_s, 0.0), 1.0)
            a, b = self.start, self.goal
            self.pose = Pose2D(a.x + s * (b.x - a.x), a.y + s * (b.y - a.y), a.yaw + s * (b.yaw - a.yaw))
        if cmd.weld and not self.weld:
            self.weld, self.offset = True, self.obj - self.hand
        elif not cmd.weld:
            self.weld = False
        if cmd.hand is not None:
            p = np.asarray(cmd.hand.position, dtype=float)
            if cmd.hand.frame == "walk":
                c, s = math.cos(self.pose.yaw), math.sin(self.pose.yaw)
                p = np.array([self.pose.x + c * p[0] - s * p[1], self.pose.y + s * p[0] + c * p[1], p[2]])
            if cmd.hand.point == "object":
                p = p - self.offset
            self.hand = p
        if self.weld:
            self.obj = self.hand + self.offset
            floor = self.geometry.place_surface_z + self.geometry.object_half_size[2]
            if self._over_target() and self.obj[2] < floor:
                self.obj[2] = floor  # the table holds it up: the object rests
        self.t += self.dt


def _run(fsm, world, seconds=120.0, before=None):
    cmds = []
    while world.t < seconds and fsm.phase not in (Phase.DONE, Phase.FAILED):
        if before is not None:
            before(world)
        cmd = fsm.step(world.inputs())
        cmds.append(cmd)
        world.apply(cmd)
    return cmds


def test_state_machine_runs_every_phase_in_order():
    fsm, world = LocoManipStateMachine(GEOMETRY), _KinematicWorld()
    cmds = _run(fsm, world)
    assert fsm.phase is Phase.DONE, fsm.failure_reason
    assert [name for name, _ in fsm.history] == [p.name for p in Phase if p is not Phase.FAILED]
    times = [t for _, t in fsm.history]
    assert times == sorted(times)
    # a walk goal is emitted exactly once per walk: to the table, to the target, one step back
    goals = [c.walk_goal for c in cmds if c.walk_goal is not None]
    assert len(goals) == 3
    assert goals[0].x == pytest.approx(GEOMETRY.object_position[0] - fsm.config.standoff_m)
    assert goals[1].y == pytest.approx(GEOMETRY.place_target_xy[1] - fsm.config.lateral_m)
    # the weld is commanded only with the hand at the grasp pose, and off from the release on
    first_weld = next(i for i, c in enumerate(cmds) if c.weld)
    assert cmds[first_weld].phase is Phase.GRASP
    assert fsm.grasp_error_m is not None and fsm.grasp_error_m < fsm.config.grasp_tolerance_m
    assert not cmds[-1].weld
    # the object ended on the target
    assert world.obj[:2] == pytest.approx(GEOMETRY.place_target_xy, abs=1e-6)
    # the payload is on only while the weld is commanded, and it is on while carrying
    assert all(c.weld for c in cmds if c.payload)
    assert all(c.payload for c in cmds if c.phase is Phase.WALK_WITH_OBJECT)


def test_hand_references_are_continuous():
    """Consecutive hand commands of the same frame and point never jump (paths start where the hand is)."""
    fsm, world = LocoManipStateMachine(GEOMETRY), _KinematicWorld()
    positions = []

    def record(w):
        positions.append(w.hand.copy())

    _run(fsm, world, before=record)
    steps = np.linalg.norm(np.diff(np.array(positions), axis=0), axis=1)
    assert steps.max() < 0.01  # 1 cm per 10 ms tick at most


def test_hand_goal_is_the_present_segments_end():
    """The reach goes to the pre-grasp pose, then down to the grasp pose: while each segment is under way the goal
    is its end, at rest, whatever the time along it (the timed sample is not); with the hand off, no goal."""
    fsm, world = LocoManipStateMachine(GEOMETRY), _KinematicWorld()
    seen = {}

    def record(w):
        if fsm.phase is Phase.REACH and fsm.hand_path is not None:
            goal = fsm.hand_goal(w.t)
            seen.setdefault(tuple(np.round(goal.position, 9)), []).append(w.t)
            assert not goal.velocity.any() and not goal.acceleration.any()

    _run(fsm, world, before=record)
    assert fsm.phase is Phase.DONE
    c = fsm.config
    grasp = fsm.grasp_position()
    ends = sorted(seen, key=lambda k: min(seen[k]))
    assert len(ends) == 2  # two goals over the reach: pre-grasp, then grasp
    np.testing.assert_allclose(ends[1], grasp, atol=1e-9)
    assert ends[0][2] > grasp[2] + 0.5 * c.pregrasp_height_m  # above it first
    assert max(seen[ends[0]]) - min(seen[ends[0]]) > 0.5 * c.reach_s  # held over the segment
    assert LocoManipStateMachine(GEOMETRY).hand_goal(0.0) is None  # not started: the hand task is off


@pytest.mark.parametrize(
    "phase, stall",
    [
        ("WALK_TO_TABLE", lambda w: setattr(w, "walk_end", math.inf)),
        ("REACH", lambda w: setattr(w, "hand", w.hand + [0.0, 0.0, 0.05] if w.t > 1 else w.hand)),
    ],
)
def test_a_stalled_phase_times_out_with_a_reason(phase, stall):
    config = FsmConfig(timeouts_s={**FsmConfig().timeouts_s, phase: 2.0})
    fsm, world = LocoManipStateMachine(GEOMETRY, config), _KinematicWorld()

    def before(w):
        if fsm.phase.name == phase:
            stall(w)

    _run(fsm, world, before=before)
    assert fsm.phase is Phase.FAILED
    assert fsm.failure_reason.startswith(f"timeout in {phase}")
    cmd = fsm.step(world.inputs())
    assert cmd.phase is Phase.FAILED and cmd.hand is None and cmd.failure_reason == fsm.failure_reason


def test_fall_and_drop_fail_immediately():
    fsm, world = LocoManipStateMachine(GEOMETRY), _KinematicWorld()
    _run(fsm, world, before=lambda w: setattr(w, "fallen", w.t > 1.0))
    assert fsm.phase is Phase.FAILED and fsm.failure_reason.startswith("robot fell")

    fsm, world = LocoManipStateMachine(GEOMETRY), _KinematicWorld()

    def drop(w):
        if fsm.phase is Phase.WALK_WITH_OBJECT:
            w.weld, w.obj = False, np.array([w.obj[0], w.obj[1], 0.06])  # let go: on the floor

    _run(fsm, world, before=drop)
    assert fsm.phase is Phase.FAILED and fsm.failure_reason.startswith("object dropped")


def test_fsm_config_is_validated():
    with pytest.raises(ValueError, match="timeouts_s"):
        FsmConfig(timeouts_s={"FLY": 1.0})
    with pytest.raises(ValueError, match="lift_check_m"):
        FsmConfig(lift_check_m=0.2)
    with pytest.raises(ValueError, match="reach_s"):
        FsmConfig(reach_s=0.0)


def test_state_machine_imports_neither_simulator_nor_rigid_body_library():
    code = "import sys, controllers.expert; print(any(m in sys.modules for m in ('mujoco', 'pinocchio')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


# ---------------------------------------------------------------------- hand paths
def test_se3_segment_boundary_conditions():
    rng = np.random.default_rng(3)
    R0, R1 = so3_exp(rng.normal(size=3)), so3_exp(rng.normal(size=3))
    p0, p1 = rng.normal(size=3), rng.normal(size=3)
    seg = SE3Segment(p0, R0, p1, R1, 1.7)
    p, R, v, w, a, dw = seg.sample(0.0)
    np.testing.assert_allclose(p, p0, atol=1e-12)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    for x in (v, w, a, dw):
        np.testing.assert_allclose(x, 0.0, atol=1e-12)
    p, R, v, w, a, dw = seg.sample(1.7)
    np.testing.assert_allclose(p, p1, atol=1e-12)
    np.testing.assert_allclose(R, R1, atol=1e-9)
    for x in (v, w, a, dw):
        np.testing.assert_allclose(x, 0.0, atol=1e-9)
    # the angular velocity is the derivative of the rotation (finite difference), mid-path
    h, t = 1e-6, 0.6
    Rm, Rp = seg.sample(t - h)[1], seg.sample(t + h)[1]
    w_fd = so3_log(Rp @ Rm.T) / (2 * h)
    np.testing.assert_allclose(seg.sample(t)[3], w_fd, atol=1e-6)


def test_numpy_so3_matches_pinocchio():
    rng = np.random.default_rng(4)
    for w in [*rng.normal(size=(20, 3)), np.zeros(3), np.array([np.pi - 1e-6, 0.0, 0.0]), 1e-9 * np.ones(3)]:
        np.testing.assert_allclose(so3_exp(w), pin.exp3(w), atol=1e-9)
        R = pin.exp3(w)
        np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=1e-8)


# ---------------------------------------------------------------------- payload
def test_payload_is_part_of_the_dynamics(robot):
    from controllers.robot_model import PAYLOAD_FRAME
    from tests.conftest import standing_state

    q, v = standing_state(robot)
    robot.update(q, v)
    com0, mass0 = robot.com(q).copy(), robot.total_mass
    offset, m = np.array([0.05, -0.01, -0.1]), 0.8
    expected = robot.compute_com_with_load(q, m, "left_rubber_hand", offset)
    g = np.linalg.norm(robot.gravity)
    robot.attach_payload(m, offset, np.diag([1e-3, 2e-3, 3e-3]))
    try:
        robot.update(q, v)
        np.testing.assert_allclose(robot.com(q), expected, atol=1e-12)
        # the shift is the load's moment over the total mass
        p_load = robot.fk_frame(q, "left_rubber_hand").act(offset)
        np.testing.assert_allclose(robot.com(q) - com0, m * (p_load - com0) / (mass0 + m), atol=1e-12)
        # gravity: the base's vertical generalised force carries the load too
        assert robot.nle(q, np.zeros(robot.nv))[2] == pytest.approx((mass0 + m) * g, rel=1e-9)
        np.testing.assert_allclose(robot.fk_frame(q, PAYLOAD_FRAME).translation, p_load, atol=1e-12)
        with pytest.raises(ValueError, match="already attached"):
            robot.attach_payload(m, offset)
    finally:
        robot.detach_payload()
    robot.update(q, v)
    np.testing.assert_allclose(robot.com(q), com0, atol=1e-12)
    assert robot.total_mass == mass0 and robot.payload_mass == 0.0


def test_grasp_moves_the_com_target_to_the_combined_com(sim):
    """Engaging the weld: the CoM task's target becomes the robot + object CoM at that instant (no jump); the
    payload is the object's MuJoCo mass and inertia; releasing takes it out again."""
    from g1_locomanip_env.expert import LocoManipExpert

    sim.reset()
    expert = LocoManipExpert(sim)
    robot = sim.robot
    sim.read_state()
    before = robot.com(robot.q).copy()
    mass = sim.object_mass_kg
    p_obj = sim.data.xipos[sim.handles.object_body].copy()
    try:
        expert._switch_grasp(True, t=0.0)
        assert robot.payload_mass == pytest.approx(mass)
        shift = mass * (p_obj - before) / (robot.total_mass)  # total_mass now includes the object
        np.testing.assert_allclose(expert.grasp_com_shift_m, shift, atol=1e-9)
        start, *_ = expert._com_plan.sample(0.0)
        np.testing.assert_allclose(start, before + shift, atol=1e-9)
        assert sim.grasp_active
    finally:
        expert._switch_grasp(False, t=0.0)
    assert not sim.grasp_active and robot.payload_mass == 0.0


def test_expert_runs_on_a_sim_only():
    from g1_locomanip_env.expert import LocoManipExpert

    with pytest.raises(ValueError, match="G1Sim"):
        LocoManipExpert(object())


# ---------------------------------------------------------------------- randomisation
def test_scene_randomisation_is_seeded_and_bounded():
    from g1_locomanip_env.config import SceneConfig, SceneRandomization

    base, rnd = SceneConfig(), SceneRandomization()
    assert rnd.sample(base, 0) == base
    a, b = rnd.sample(base, 7), rnd.sample(base, 7)
    assert a == b and a != base
    for seed in range(1, 30):
        s = rnd.sample(base, seed)
        assert abs(s.object_xy_m[0] - base.object_xy_m[0]) <= rnd.object_xy_m
        assert abs(s.pick_table.height_m - base.pick_table.height_m) <= rnd.table_height_m
        assert rnd.object_mass_kg[0] <= s.object_mass_kg <= rnd.object_mass_kg[1]
        assert abs(s.place_target_xy_m[1] - base.place_target_xy_m[1]) <= rnd.target_xy_m
        assert abs(s.floor_friction / base.floor_friction - 1) <= rnd.friction_rel
    assert rnd.sample(base, 3, object_mass_kg=0.9).object_mass_kg == 0.9


# ---------------------------------------------------------------------- layouts
def _geometry(scene) -> TaskGeometry:
    """The state machine's geometry of ``scene`` (what task_geometry reads from the simulator, object at rest)."""
    x, y = scene.object_xy_m
    return TaskGeometry(
        object_position=(x, y, scene.pick_table.height_m + scene.object_half_size_m[2]),
        object_half_size=scene.object_half_size_m,
        place_target_xy=scene.place_target_xy_m,
        place_surface_z=scene.place_table.height_m,
        pick_surface_z=scene.pick_table.height_m,
        place_heading=math.radians(scene.place_heading_deg),
    )


def test_backward_layout_backs_away_then_turns_round_to_place():
    """Behind the start: the carry walks straight back from the pick table, then turns round on its way to a
    stance that has the target ahead of it and to its left, as at the pick table; the object ends on the target."""
    from g1_locomanip_env.config import SceneConfig, layout_scene

    geometry = _geometry(layout_scene(SceneConfig(), "backward"))
    fsm, world = LocoManipStateMachine(geometry), _KinematicWorld(geometry=geometry)
    cmds = _run(fsm, world)
    assert fsm.phase is Phase.DONE, fsm.failure_reason
    c = fsm.config
    goals = [cmd.walk_goal for cmd in cmds if cmd.walk_goal is not None]
    assert len(goals) == 4  # to the table, back from it, to the place stance, one step back
    table, back, place, retreat = goals
    assert table.relative(back) == pytest.approx((-c.back_away_m, 0.0, 0.0), abs=1e-12)
    assert abs(place.yaw) == pytest.approx(math.pi)
    assert place.relative(Pose2D(*geometry.place_target_xy, place.yaw)) == pytest.approx(
        (c.standoff_m, c.lateral_m, 0.0), abs=1e-12)
    assert place.relative(retreat) == pytest.approx((-c.step_back_m, 0.0, 0.0), abs=0.02)
    assert all(cmd.phase is Phase.WALK_WITH_OBJECT for cmd in cmds if cmd.walk_goal in (back, place))
    assert world.obj[:2] == pytest.approx(geometry.place_target_xy, abs=1e-6)


def test_side_layout_carries_in_one_walk():
    fsm = LocoManipStateMachine(GEOMETRY)
    legs = fsm.carry_legs(fsm.table_stance())
    assert legs == [fsm.place_stance()] and legs[0].yaw == 0.0


@pytest.mark.parametrize("layout", ["side", "backward"])
def test_layout_geometry_is_reachable_and_apart(layout):
    """Every randomised scene of a layout: the object and target on their tables, the tables apart, the start and
    every stance clear of both tables with the target within the arm's reach ahead, and each walk a footstep plan
    whose straight path keeps clear of the tables."""
    from controllers.gait import plan_footsteps
    from g1_locomanip_env.config import SceneConfig, SceneRandomization, episode_scene
    from g1_locomanip_env.governor import table_distance

    for seed in range(20):
        scene, _ = episode_scene(SceneConfig(), seed, randomization=SceneRandomization(), layout=layout)
        tables = (scene.pick_table, scene.place_table)
        a, b = tables
        gap_x = abs(a.center_x_m - b.center_x_m) - 0.5 * (a.depth_m + b.depth_m)
        gap_y = abs(a.center_y_m - b.center_y_m) - 0.5 * (a.width_m + b.width_m)
        assert max(gap_x, gap_y) > 0.15  # apart
        assert min(table_distance(np.zeros(2), t) for t in tables) > 0.3  # the start is clear
        fsm = LocoManipStateMachine(_geometry(scene))
        stances = [Pose2D(0.0, 0.0, 0.0), fsm.table_stance(), *fsm.carry_legs(fsm.table_stance())]
        for stance, target, table in ((stances[1], scene.object_xy_m, tables[0]),
                                      (stances[-1], scene.place_target_xy_m, tables[1])):
            dx, dy, _ = stance.relative(Pose2D(*target, 0.0))
            assert (dx, dy) == pytest.approx((fsm.config.standoff_m, fsm.config.lateral_m), abs=1e-9)
            assert table_distance(stance.xy, table) > 0.1
        half = 0.5 * 0.23
        for a, b in zip(stances, stances[1:], strict=False):
            left, right = a.compose(0.0, half), a.compose(0.0, -half)
            assert plan_footsteps(left, right, b)  # admissible (raises otherwise)
            for s in np.linspace(0.0, 1.0, 21):
                p = a.xy + s * (b.xy - a.xy)
                assert min(table_distance(p, t) for t in tables) > 0.1, (seed, a, b, s)


def test_random_layout_is_seeded_and_leaves_the_scene_draws_alone():
    from g1_locomanip_env.config import (
        LAYOUTS,
        SceneConfig,
        SceneRandomization,
        choose_layout,
        episode_scene,
        layout_scene,
    )

    chosen = [choose_layout("random", seed) for seed in range(1, 41)]
    assert chosen == [choose_layout("random", seed) for seed in range(1, 41)]
    assert set(chosen) == set(LAYOUTS) and choose_layout("random", 0) == "side"
    assert choose_layout("backward", 0) == "backward"
    base, rnd = SceneConfig(), SceneRandomization()
    for seed, name in zip(range(1, 41), chosen, strict=True):
        scene, _ = episode_scene(base, seed, randomization=rnd, layout="random")
        assert scene == rnd.sample(layout_scene(base, name), seed)
    side = rnd.sample(base, 3)
    back = rnd.sample(layout_scene(base, "backward"), 3)
    assert back.object_xy_m == side.object_xy_m and back.object_mass_kg == side.object_mass_kg
    for bad in (lambda: choose_layout("behind", 1), lambda: layout_scene(base, "random")):
        with pytest.raises(ValueError, match="layout must be one of"):
            bad()


def test_placing_turns_a_tilted_object_back_to_the_allowed_tilt_only(sim):
    """The PLACE leveling (``place_max_tilt_deg``): for a held object tilted 40 deg the hand's reference is its
    present rotation turned about a horizontal axis, by just enough to bring the object's up axis to 15 deg from
    the vertical; tilted 10 deg (inside the allowance) the reference is the present rotation."""
    import mujoco
    import pinocchio as pin

    from g1_locomanip_env.expert import GRASP_HAND, LocoManipExpert

    sim.reset()
    expert = LocoManipExpert(sim)
    m, d = sim.model, sim.data
    adr = m.jnt_qposadr[m.body_jntadr[sim.handles.object_body]]
    axis = np.array([0.6, 0.8, 0.0])  # horizontal
    R_hand = expert.robot.placement(expert.robot.frame_id(GRASP_HAND)).rotation
    for tilt_deg, expected_deg in ((40.0, 15.0), (10.0, 10.0)):
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, axis, np.radians(tilt_deg))
        d.qpos[adr + 3:adr + 7] = quat
        mujoco.mj_forward(m, d)
        up = d.xmat[sim.handles.object_body].reshape(3, 3)[:, 2]
        assert np.degrees(np.arccos(up[2])) == pytest.approx(tilt_deg, abs=1e-9)
        turn = expert._leveled(GRASP_HAND) @ R_hand.T  # what the reference asks of the hand (and the object)
        w = pin.log3(turn)
        assert abs(w[2]) < 1e-12  # about a horizontal axis: the tilt rows only
        assert np.degrees(np.arccos((turn @ up)[2])) == pytest.approx(expected_deg, abs=1e-9)
    with pytest.raises(ValueError, match="place_max_tilt_deg"):
        LocoManipExpert(sim, place_max_tilt_deg=95.0)
    with pytest.raises(ValueError, match="tilt_weight"):
        LocoManipExpert(sim, tilt_weight=0.0)


def test_placing_low_with_the_object_upright_plans_a_crouch_and_the_retreat_stands_up(sim):
    """PLACE's body plan with the leveling on: the held object upright at a surface 15 cm lower than where it is
    needs the CoM lower (the CoM reference goes down over the descent); without the leveling the CoM holds (the
    arm tilts the object instead); RETREAT takes the CoM back to the stand height."""
    from types import SimpleNamespace

    import mujoco

    from g1_locomanip_env.expert import GRASP_HAND, LocoManipExpert

    def placing_expert(max_tilt):
        sim.reset()
        expert = LocoManipExpert(sim, place_max_tilt_deg=max_tilt)
        m, d = sim.model, sim.data
        adr = m.jnt_qposadr[m.body_jntadr[sim.handles.object_body]]
        hand = expert.robot.placement(expert.robot.frame_id(GRASP_HAND)).translation
        d.qpos[adr:adr + 3] = hand - (0.0, 0.0, 0.13)  # hanging under the hand, as carried
        mujoco.mj_forward(m, d)
        expert._switch_grasp(True, 0.0)
        low = d.xpos[sim.handles.object_body] - (0.0, 0.0, 0.15 - expert.fsm_config.place_clearance_m)
        expert.fsm = SimpleNamespace(phase=Phase.PLACE, hand_path=("world", "object", low, 1.5))
        expert._com_plan = None
        expert._plan_body(0.0)
        return expert

    try:
        leveled = placing_expert(15.0)
        z0 = leveled.controller.com.position_ref[2]
        start, end = leveled._com_plan.sample(0.0)[0], leveled._com_plan.sample(1.5)[0]
        assert start[2] == pytest.approx(z0) and end[2] < z0 - 0.02
        np.testing.assert_allclose(end[:2], start[:2])  # straight down: the balance is the CoM task's as before
        leveled.controller.com.set_reference(end)
        up = leveled.robot.placement(leveled.robot.frame_id(GRASP_HAND)).translation + (0.0, 0.0, 0.08)
        leveled.fsm = SimpleNamespace(phase=Phase.RETREAT, hand_path=("world", "hand", up, 0.8))
        leveled._plan_body(1.5)
        assert leveled._com_plan.sample(2.3)[0][2] == pytest.approx(leveled._stand_com_z)
        assert placing_expert(None)._com_plan is None
    finally:
        sim.reset()  # the weld off and the payload out of the robot model: the session's sim is shared

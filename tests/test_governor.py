"""The reference governor between actions and task references: bounded, smooth, feasible output for adversarial
input; replanned walks always admissible; the balance-only fallback keeps the robot standing; short random-policy
episodes in both QP modes stay up."""

import math
import pickle

import numpy as np
import pytest

from controllers.gait import Pose2D
from controllers.gait.footsteps import step_admissible
from controllers.gait.support import convex_hull, signed_distance
from controllers.qp import Attempt
from controllers.robot_description import FEET, contact_frame_names
from g1_locomanip_env import G1LocoManipEnv, GovernorConfig
from g1_locomanip_env.governor import (
    CriticallyDamped,
    clamp_com_offset,
    clamp_hand_target,
    clamp_walk_goal,
    table_distance,
)
from g1_locomanip_env.policies import PolicySpec, make_policy
from g1_locomanip_env.scenarios import standing_setup

DT = 0.002
CONFIG = GovernorConfig()


def _sequences(rng, n_steps, k):
    """A uniform random and a bang-bang (switching every ``k`` env steps) sequence of 3-vectors in [-1, 1]."""
    sign = rng.choice([-1.0, 1.0], 3)
    for step in range(n_steps):
        if step % k == 0:
            sign = -sign
        yield rng.uniform(-1.0, 1.0, 3), sign


@pytest.mark.parametrize("tau", [CONFIG.hand_tau_s, CONFIG.com_tau_s])
@pytest.mark.parametrize("k", [1, 5, 25])
def test_filter_output_is_bounded_and_smooth_for_adversarial_input(tau, k):
    """The critically damped filter's output stays in the hull of its inputs (here [-1, 1]) and its rate below
    2 / (e tau), whatever the input does; it moves continuously (no jump larger than dt times that rate)."""
    rng = np.random.default_rng(k)
    filters = CriticallyDamped(3, tau), CriticallyDamped(3, tau)
    bound_v = 2.0 / (math.e * tau)
    for inputs in _sequences(rng, 600, k):
        for f, u in zip(filters, inputs, strict=True):
            for _ in range(10):  # one env step of 2 ms ticks, the input held
                before = f.x.copy()
                x = f.step(u, DT)
                assert np.abs(x).max() <= 1.0 + 1e-12
                assert np.abs(f.v).max() <= bound_v
                assert np.abs(x - before).max() <= DT * bound_v + 1e-15


def test_filter_zero_stays_exactly_zero_and_decays_back_to_it():
    f = CriticallyDamped(3, 0.15)
    for _ in range(100):
        assert f.step(np.zeros(3), DT) is f.x and f.at_rest_at_zero
    for _ in range(1000):  # 2 s = 13 tau
        f.step(np.array([0.05, 0.0, -0.02]), DT)
    assert np.abs(f.x - [0.05, 0.0, -0.02]).max() < 1e-3
    for n in range(10_000):  # noqa: B007  (n: the ticks it took, read after the loop)
        f.step(np.zeros(3), DT)
        if f.at_rest_at_zero:
            break
    assert f.at_rest_at_zero and n * DT < 5.0  # snapped to exactly zero: the expert's references, bit for bit
    f.step(np.ones(3), DT)
    g = pickle.loads(pickle.dumps(f))  # the governor's state is plain and picklable
    np.testing.assert_array_equal(g.x, f.x)
    np.testing.assert_array_equal(g.v, f.v)
    f.reset()
    assert f.at_rest_at_zero
    with pytest.raises(ValueError, match="tau_s"):
        CriticallyDamped(3, 0.0)


@pytest.fixture(scope="module")
def standing():
    sim, controller, loop = standing_setup()
    return sim, controller


def test_com_target_stays_in_the_support_polygon(standing):
    sim, controller = standing
    robot = sim.robot
    hull = convex_hull(np.array([robot.placement(robot.frame_id(n)).translation[:2]
                                 for f in FEET for n in contact_frame_names(f)]))
    com_ref = controller.com.position_ref.copy()
    rng = np.random.default_rng(3)
    for offset in rng.uniform(-0.3, 0.3, (50, 3)):
        out = clamp_com_offset(sim, com_ref, offset, walking=False, margin_m=CONFIG.com_margin_m)
        assert signed_distance(com_ref[:2] + out[:2], hull) >= CONFIG.com_margin_m - 1e-6
        assert out[2] == offset[2]
        walking = clamp_com_offset(sim, com_ref, offset, walking=True, margin_m=CONFIG.com_margin_m)
        np.testing.assert_array_equal(walking, [0.0, 0.0, offset[2]])  # the gait owns the horizontal CoM
    small = np.array([0.01, -0.01, 0.0])
    np.testing.assert_array_equal(clamp_com_offset(sim, com_ref, small, False, CONFIG.com_margin_m), small)


def test_hand_targets_stay_in_reach_and_out_of_the_tables(standing):
    sim, _ = standing
    robot = sim.robot
    table = sim.scene.pick_table
    shoulder = robot.placement(robot.frame_id("left_shoulder_pitch_joint")).translation
    # far beyond reach: onto the reach sphere
    far = shoulder + np.array([2.0, 0.0, 0.0])
    out = clamp_hand_target(sim, far, "hand", CONFIG)
    assert np.linalg.norm(out - shoulder) == pytest.approx(CONFIG.hand_reach_m)
    # the expert's own target further out stays allowed (residual mode)
    expert = shoulder + np.array([0.5, 0.0, 0.0])
    np.testing.assert_allclose(clamp_hand_target(sim, expert, "hand", CONFIG, expert=expert), expert)
    # into the table top: lifted so that the hand's box clears the top
    over = np.array([table.center_x_m - 0.2, table.center_y_m, table.height_m - 0.1])
    lifted = clamp_hand_target(sim, over, "hand", GovernorConfig(hand_reach_m=5.0))
    np.testing.assert_allclose(lifted[:2], over[:2])
    hand_box = sim.handles.hand_geoms[0]
    hand_z = robot.placement(robot.frame_id("left_rubber_hand")).translation[2]
    R = sim.data.geom_xmat[hand_box].reshape(3, 3)
    depth = hand_z - (sim.data.geom_xpos[hand_box, 2] - np.abs(R[2]) @ sim.model.geom_size[hand_box])
    assert lifted[2] == pytest.approx(table.height_m + depth + CONFIG.table_clearance_m)
    assert depth > 0.02  # the box reaches below the hand frame (how far: the hand's present orientation)
    # ... unless the expert itself goes lower (it places the object)
    expert_low = over + [0.0, 0.0, 0.05]
    kept = clamp_hand_target(sim, over, "hand", GovernorConfig(hand_reach_m=5.0), expert=expert_low)
    assert kept[2] == pytest.approx(expert_low[2])
    # away from the tables nothing changes
    free = shoulder + np.array([0.1, 0.1, -0.2])
    np.testing.assert_array_equal(clamp_hand_target(sim, free, "hand", CONFIG), free)


def test_walk_goals_are_cut_short_of_the_tables(standing):
    sim, _ = standing
    tables = (sim.scene.pick_table, sim.scene.place_table)
    start = Pose2D(0.0, 0.0, 0.0)
    into = Pose2D(1.2, 0.15, 0.3)  # the pick table's centre
    cut = clamp_walk_goal(sim, start, into, CONFIG.table_standoff_m)
    assert cut.yaw == into.yaw and 0.5 < cut.x < into.x
    for s in np.linspace(0.0, 1.0, 41):
        p = np.array([cut.x * s, cut.y * s])
        assert min(table_distance(p, t) for t in tables) >= CONFIG.table_standoff_m - 0.06  # one sample of slack
    # from closer than the standoff (the expert's table stance): not closer than the start, free to go back
    near = Pose2D(tables[0].near_edge_x_m - 0.10, 0.15, 0.0)
    closer = clamp_walk_goal(sim, near, Pose2D(near.x + 0.1, near.y, 0.0), CONFIG.table_standoff_m)
    assert table_distance(np.array([closer.x, closer.y]), tables[0]) >= 0.10 - 1e-9
    back = Pose2D(near.x - 0.3, near.y, 0.0)
    assert clamp_walk_goal(sim, near, back, CONFIG.table_standoff_m) == back


def test_governor_config_is_validated():
    for field, bad in (("hand_tau_s", 0.0), ("com_margin_m", -0.01), ("replan_m", math.nan)):
        with pytest.raises(ValueError, match=field):
            GovernorConfig(**{field: bad})
    with pytest.raises(ValueError, match="governor must be a GovernorConfig"):
        G1LocoManipEnv(governor={"hand_tau_s": 0.1})


# ---------------------------------------------------------------------- closed loop
class _FullQPFails:
    """The whole-body QP's warm and cold attempts are rejected (as a bad warm start and a workspace in a bad state
    would be); the balance-only QP (the third attempt of a tick) is solved for real."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0

    def build(self, terms, mask):
        self.inner.build(terms, mask)

    def solve(self, warm):
        self.calls += 1
        attempt = self.inner.solve(warm)
        if self.calls % 3 != 0:
            return Attempt(False, "PROXQP_MAX_ITER_REACHED", 100, attempt.solve_s)
        return attempt

    def reset(self):
        self.inner.reset()


def test_balance_only_fallback_keeps_the_robot_standing():
    sim, controller, loop = standing_setup()
    com0 = controller.com.position_ref.copy()
    controller.set_hand_active("left_rubber_hand", True)  # a reaching hand: the fallback drops it
    controller.hands["left_rubber_hand"].set_offset(np.array([0.2, 0.0, 0.2]))
    controller.qp.impl = _FullQPFails(controller.qp.impl)
    for _ in range(1000):  # 2 s, every tick answered by the balance-only QP
        loop.step()
    stats = loop.stats
    assert stats.balance_only_ticks == 1000 and stats.held_torque_ticks == 0
    assert not sim.fallen() and stats.eom_residual_max < 1e-6
    robot = sim.robot
    assert np.linalg.norm(robot.com(robot.q) - com0) < 0.01


@pytest.mark.parametrize("mode", ["residual", "task"])
def test_a_random_policy_does_not_knock_the_robot_over(mode):
    """Uniform random actions for 6 s (the walk to the table in residual mode), and every walk the gait replans
    meanwhile admissible."""
    env = G1LocoManipEnv(action_mode=mode, randomize_scene=True)
    obs, info = env.reset(seed=11)
    policy = make_policy(PolicySpec(kind="random"))
    policy.reset(env, 11)
    layer = env.layer
    tracker = layer.expert.tracker if mode == "residual" else layer.tracker
    plans = []
    original = tracker.set_goal

    def set_goal(t, goal):
        tb = original(t, goal)
        plans.append(tracker._pending if tracker._pending is not None else tracker.pattern)
        return tb

    tracker.set_goal = set_goal
    for _ in range(300):
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        assert not info["fallen"] and not info["unstable"]
        if terminated:
            break
    assert info["qp_failures_total"] == 0
    for pattern in plans:
        feet = {"left": Pose2D(*pattern.start_feet["left"][[0, 1, 3]]),
                "right": Pose2D(*pattern.start_feet["right"][[0, 1, 3]])}
        for step in pattern.footsteps:
            stance = feet["right" if step.side == "left" else "left"]
            assert step_admissible(stance, step, tracker.config.footsteps)
            feet[step.side] = step.pose

"""The task status (one definition of held, lifted, placed, dropped, fallen, stepped back, success) measured on the
simulator, and the reward terms as pure functions of two statuses."""

from dataclasses import replace

import numpy as np
import pytest

from controllers.expert import FsmConfig, grasp_point
from controllers.frames import feet_midpoint
from g1_locomanip_env import RewardConfig, TaskCriteria
from g1_locomanip_env.rewards import REWARD_TERMS, STAGE_TERMS, progress, reward_terms
from g1_locomanip_env.scenarios import standing_setup
from g1_locomanip_env.status import TaskStatus, task_status

CRITERIA, FSM = TaskCriteria(), FsmConfig()


def _put_object(sim, xyz):
    adr = sim.model.joint("object_joint").qposadr[0]
    sim.data.qpos[adr : adr + 7] = [*xyz, 1.0, 0.0, 0.0, 0.0]
    dof = sim.model.joint("object_joint").dofadr[0]
    sim.data.qvel[dof : dof + 6] = 0.0
    sim.forward()


@pytest.fixture()
def standing():
    """A sim whose robot stands under the QP (so it stays still while the object is moved about)."""
    sim, _, loop = standing_setup()
    return sim, loop


def _status(sim, previous=None):
    return task_status(sim, CRITERIA, FSM, previous)


def test_at_the_start(standing):
    sim, _ = standing
    s = _status(sim)
    obj = sim.data.xpos[sim.handles.object_body]
    assert s.stage == 0 and not (s.held or s.lifted or s.placed or s.dropped or s.fallen or s.success)
    assert s.object_start_z_m == pytest.approx(obj[2]) and s.lift_m == 0.0
    assert s.placement_error_m == pytest.approx(np.linalg.norm(obj[:2] - sim.scene.place_target_xy_m))
    hand = sim.robot.placement(sim.robot.frame_id("left_rubber_hand")).translation
    grasp = grasp_point(obj, sim.scene.object_half_size_m, FSM)
    assert s.grasp_distance_m == pytest.approx(np.linalg.norm(hand - grasp)) and s.grasp_distance_m > 0.3
    mid = feet_midpoint(sim.robot)  # the soles' midpoint: 3-4 cm ahead of the pelvis at the origin
    assert s.retreat_m == pytest.approx(np.hypot(obj[0] - mid.x, obj[1] - mid.y)) and abs(mid.x) < 0.05
    assert not s.ended and s.unmet() == "object not placed (furthest stage: approach)"


def test_held_and_lifted_advance_the_stage_for_good(standing):
    sim, loop = standing
    s0 = _status(sim)
    sim.set_grasp(True)
    s1 = _status(sim, s0)
    assert s1.held and not s1.lifted and s1.stage == 1
    obj = sim.data.xpos[sim.handles.object_body].copy()
    _put_object(sim, obj + [0.0, 0.0, CRITERIA.lift_m + 0.005])
    s2 = _status(sim, s1)
    assert s2.lifted and s2.stage == 2 and s2.lift_m == pytest.approx(CRITERIA.lift_m + 0.005)
    sim.set_grasp(False)
    _put_object(sim, obj)
    s3 = _status(sim, s2)
    assert not s3.held and s3.stage == 2 and s3.lift_m == 0.0 and s3.object_start_z_m == s0.object_start_z_m


def test_placed_after_a_lift_and_stepped_back_is_success(standing):
    sim, loop = standing
    table = sim.scene.place_table
    target = [*sim.scene.place_target_xy_m, table.height_m + sim.scene.object_half_size_m[2] + 0.002]
    lifted = replace(_status(sim), stage=2)
    _put_object(sim, target)
    for _ in range(100):  # 0.2 s: the box settles on the table, the robot stands still
        loop.step()
    s = _status(sim, lifted)
    assert s.on_place_table and s.placement_error_m < 1e-3 and s.placed and s.stage == 3
    assert s.stepped_back and s.retreat_m > CRITERIA.retreat_distance_m and s.success and s.ended
    assert s.unmet() is None
    # the same rest without a lift before: placed, but not the task
    s_no_lift = _status(sim, replace(lifted, stage=0))
    assert s_no_lift.placed and s_no_lift.stage == 0 and not s_no_lift.success
    # 6 cm off the target: resting on the table, not placed
    _put_object(sim, [target[0] + 0.06, target[1], target[2]])
    for _ in range(100):
        loop.step()
    off = _status(sim, lifted)
    assert off.on_place_table and not off.placed and not off.success
    assert off.placement_error_m == pytest.approx(0.06, abs=2e-3)
    assert off.unmet() == "object not placed (furthest stage: lifted)"


def test_dropped_and_fallen(standing):
    sim, _ = standing
    s0 = _status(sim)
    _put_object(sim, [0.6, 0.0, CRITERIA.drop_height_m - 0.05])
    s = _status(sim, s0)
    assert s.dropped and s.ended and not s.success and s.unmet() == "object dropped"
    q, v = sim.pinocchio_state()
    q[2] = sim.fall_height_m - 0.1
    sim.set_state(q, v)
    fallen = _status(sim, replace(s0, stage=3))
    assert fallen.fallen and not fallen.unstable and not fallen.success and fallen.unmet() == "robot fell"


def _status_at(**fields) -> TaskStatus:
    base = dict(stage=0, held=False, lift_m=0.0, lifted=False, on_place_table=False, placement_error_m=0.6,
                placed=False, grasp_distance_m=0.4, retreat_m=1.2, stepped_back=False, fallen=False, unstable=False,
                dropped=False, success=False, object_position=np.zeros(3), hand_position=np.zeros(3),
                object_start_z_m=0.78)
    return TaskStatus(**(base | fields))


EPISODE = [  # a task done step by step: approach, grasp, lift, carry, place, step back
    _status_at(),
    _status_at(grasp_distance_m=0.1),
    _status_at(stage=1, held=True, grasp_distance_m=0.005),
    _status_at(stage=1, held=True, lift_m=0.04),
    _status_at(stage=2, held=True, lift_m=0.10, lifted=True, placement_error_m=0.3),
    _status_at(stage=2, held=True, lift_m=0.10, lifted=True, placement_error_m=0.02),
    _status_at(stage=3, placed=True, on_place_table=True, placement_error_m=0.02, retreat_m=0.3),
    _status_at(stage=3, placed=True, on_place_table=True, placement_error_m=0.02, stepped_back=True, success=True),
]


def test_stage_rewards_add_up_to_the_progress_made():
    rc = RewardConfig()
    totals = dict.fromkeys(REWARD_TERMS, 0.0)
    for before, after in zip(EPISODE, EPISODE[1:], strict=False):
        terms = reward_terms(before, after, 0.25, rc)
        assert list(terms) == list(REWARD_TERMS)
        for k, v in terms.items():
            totals[k] += v
    start, end = progress(EPISODE[0], rc), progress(EPISODE[-1], rc)
    assert all(end[name] == 1.0 for name in STAGE_TERMS)  # a placed-after-lift status has every stage done
    for name in STAGE_TERMS:
        assert totals[name] == pytest.approx(getattr(rc, name) * (end[name] - start[name]), abs=1e-12)
    assert totals["success"] == rc.success  # once: only the last status is a success
    assert totals["fall"] == totals["drop"] == 0.0
    assert totals["effort"] == pytest.approx(-rc.effort * 0.25 * (len(EPISODE) - 1))


def test_lingering_earns_nothing_and_failures_cost():
    rc = RewardConfig()
    held = EPISODE[3]
    terms = reward_terms(held, held, 0.0, rc)
    assert all(terms[name] == 0.0 for name in STAGE_TERMS)
    fell = reward_terms(held, replace(held, fallen=True), 0.0, rc)
    assert fell["fall"] == -rc.fall and fell["drop"] == 0.0
    dropped = reward_terms(held, replace(held, held=False, dropped=True), 0.0, rc)
    assert dropped["drop"] == -rc.drop and dropped["grasp"] == -rc.grasp  # losing the object undoes its stage


def test_criteria_are_validated():
    with pytest.raises(ValueError, match="resting_fraction"):
        TaskCriteria(resting_fraction=1.5)
    with pytest.raises(ValueError, match="drop_height_m"):
        TaskCriteria(drop_height_m=-0.1)
    with pytest.raises(ValueError, match="lift_m"):
        TaskCriteria(lift_m=0.0)


def test_lift_progress_counts_up_to_the_experts_lift_past_the_lifted_mark():
    """A box held 8.5 cm up is lifted (the task's 8 cm) but short of the expert's 10 cm lift: raising it to the
    expert's height still earns the lift term (a heavier box that sags there has progress to make)."""
    rc, criteria = RewardConfig(), TaskCriteria()
    assert rc.lift_m == FsmConfig().lift_m > criteria.lift_m
    sagged = _status_at(stage=2, held=True, lift_m=0.085, lifted=True, placement_error_m=0.3)
    full = replace(sagged, lift_m=0.10)
    assert progress(sagged, rc)["lift"] == pytest.approx(0.85)
    assert reward_terms(sagged, full, 0.0, rc)["lift"] == pytest.approx(rc.lift * 0.15)
    assert progress(replace(full, lift_m=0.13), rc)["lift"] == 1.0  # no more for lifting past it

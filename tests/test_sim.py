"""G1Sim, the one owner of the simulated world: the scene it builds, contacts, the grasp weld, the state read shared by
a physics step, falls, rendering."""

import mujoco
import numpy as np
import pytest

from controllers.robot_description import FEET, contact_frame_names
from g1_locomanip_env import G1Sim, SceneConfig, SceneRandomization, TableConfig
from tests.conftest import random_state


def test_scene_matches_config(sim):
    sim.reset(SceneConfig())
    cfg, m, d = sim.scene, sim.model, sim.data
    top = m.geom("pick_table_top")
    assert d.geom_xpos[top.id][2] + top.size[2] == pytest.approx(cfg.pick_table.height_m)
    assert d.geom_xpos[top.id][0] - top.size[0] == pytest.approx(cfg.pick_table.near_edge_x_m)
    obj = sim.handles.object_body
    assert m.body_mass[obj] == pytest.approx(cfg.object_mass_kg) == sim.object_mass_kg
    np.testing.assert_allclose(d.xpos[obj][:2], cfg.object_xy_m)
    assert d.xpos[obj][2] == pytest.approx(cfg.pick_table.height_m + cfg.object_half_size_m[2])
    np.testing.assert_allclose(d.site_xpos[sim.handles.place_target_site][:2], cfg.place_target_xy_m)
    # stand keyframe: the lowest foot sphere touches the floor, all eight within 1 mm of it
    bottoms = [d.geom_xpos[m.geom(n).id][2] - m.geom(n).size[0] for f in FEET for n in contact_frame_names(f)]
    assert min(bottoms) == pytest.approx(0.0, abs=1e-9) and max(bottoms) < 1e-3


@pytest.mark.parametrize("floor", [0.3, 1.5])
def test_the_floors_friction_is_the_feets(sim, floor):
    """The feet's contacts with the floor take the floor's friction, below the feet geoms' own 1.0 as above it (at
    equal priority MuJoCo would take the larger); the object on its table takes the larger of the two."""
    sim.reset(SceneConfig(floor_friction=floor, table_friction=0.4, object_friction=0.6))
    m, d = sim.model, sim.data
    for _ in range(5):  # the box settles onto its table
        mujoco.mj_step(m, d)
    floor_id, feet = m.geom("floor").id, {m.geom(n).id for f in FEET for n in contact_frame_names(f)}
    found = {"feet": 0, "object": 0}
    for c in d.contact[: d.ncon]:
        pair = {int(c.geom1), int(c.geom2)}
        if floor_id in pair and pair & feet:
            assert c.friction[0] == pytest.approx(floor)
            found["feet"] += 1
        elif pair == {m.geom("object_geom").id, m.geom("pick_table_top").id}:
            assert c.friction[0] == pytest.approx(0.6)
            found["object"] += 1
    assert found["feet"] >= 4 and found["object"] >= 1


def test_reset_rebuilds_for_a_new_scene_only(sim):
    sim.reset(SceneConfig())
    model = sim.model
    sim.reset(SceneConfig())
    assert sim.model is model  # an equal scene keeps the compiled model
    scene = SceneRandomization().sample(SceneConfig(), 5)
    sim.reset(scene, believed_object_mass_kg=0.25)
    assert sim.model is not model and sim.scene == scene
    assert sim.object_mass_kg == pytest.approx(scene.object_mass_kg) and sim.believed_object_mass_kg == 0.25
    np.testing.assert_allclose(sim.data.xpos[sim.handles.object_body][:2], scene.object_xy_m, atol=1e-9)
    sim.reset(SceneConfig())
    assert sim.believed_object_mass_kg == SceneConfig().object_mass_kg
    with pytest.raises(ValueError, match="believed_object_mass_kg"):
        sim.reset(believed_object_mass_kg=0.0)
    with pytest.raises(ValueError, match="scene must be a SceneConfig"):
        sim.reset("table")


def test_only_meaningful_pairs_collide():
    sim = G1Sim()
    rng = np.random.default_rng(0)
    for _ in range(100):  # let the robot fall: limbs hit the floor, only feet/hands may register contacts
        sim.bridge.write_torques(sim.data, 0.3 * rng.uniform(-1, 1, 23) * sim.bridge.tau_limit)
        sim.step_physics(10)
    m, d = sim.model, sim.data
    feet = {g for geoms in sim.handles.foot_geoms for g in geoms}
    allowed_robot = feet | set(sim.handles.hand_geoms)
    robot_bodies = {m.body(i).id for i in range(m.nbody) if m.body_rootid[i] == m.body("pelvis").id}
    seen = 0
    for c in d.contact[: d.ncon]:
        for g in (c.geom1, c.geom2):
            if m.geom_bodyid[g] in robot_bodies:
                assert g in allowed_robot, m.geom(g).name
                seen += 1
        assert not (m.geom_bodyid[c.geom1] in robot_bodies and m.geom_bodyid[c.geom2] in robot_bodies)
    assert sim.fallen() and seen > 0


def test_robot_rests_on_all_eight_spheres_then_falls_without_torque():
    sim = G1Sim()
    sim.step_physics(5)
    floor_contacts = [c for c in sim.data.contact[: sim.data.ncon] if sim.handles.floor_geom in (c.geom1, c.geom2)]
    assert len(floor_contacts) == 8  # all foot spheres carry load
    assert not sim.fallen()
    sim.step_physics(2000)  # 4 s of zero torque
    assert sim.fallen() and not sim.unstable()


def test_weld_toggles_and_holds_found_pose():
    sim = G1Sim()
    m, d = sim.model, sim.data
    hand, obj = m.body("left_rubber_hand").id, sim.handles.object_body
    # put the box just below the hand (not touching it), then engage
    qadr = m.joint("object_joint").qposadr[0]
    d.qpos[qadr : qadr + 3] = d.xpos[hand] + d.xmat[hand].reshape(3, 3) @ np.array([0.06, 0.0, -0.16])
    sim.forward()
    assert not sim.grasp_active
    conaffinity = int(m.geom_conaffinity[sim.handles.object_geom])
    sim.set_grasp(True)
    assert sim.grasp_active and m.geom_conaffinity[sim.handles.object_geom] == 0  # no hand-object contact
    sim.forward()
    # engaging does not teleport: the weld's violation is zero at the pose it found
    assert np.abs(d.efc_pos[d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY]).max() < 1e-9
    rel0 = d.xmat[hand].reshape(3, 3).T @ (d.xpos[obj] - d.xpos[hand])
    hand0, obj0 = d.xpos[hand].copy(), d.xpos[obj].copy()
    # without gravity, launch the robot upwards: the welded box follows the hand
    m.opt.gravity[:] = 0.0
    d.qvel[m.joint("floating_base_joint").dofadr[0] + 2] = 0.5
    sim.step_physics(100)
    rel1 = d.xmat[hand].reshape(3, 3).T @ (d.xpos[obj] - d.xpos[hand])
    assert d.xpos[hand][2] - hand0[2] > 0.05
    assert d.xpos[obj][2] - obj0[2] > 0.04  # lifted off the table with the hand
    assert np.linalg.norm(rel1 - rel0) < 0.002
    sim.set_grasp(False)
    assert not sim.grasp_active and m.geom_conaffinity[sim.handles.object_geom] == conaffinity
    sim.set_grasp(True)
    sim.reset()
    assert not sim.grasp_active and m.geom_conaffinity[sim.handles.object_geom] == conaffinity


def test_one_state_read_and_one_pinocchio_pass_per_physics_step(sim):
    """Every consumer of a physics step shares one bridge read and one model update; a new step, a write of the
    state, or another use of the model (another state, a payload) makes the next read fresh."""
    sim.reset()
    robot = sim.robot
    state = sim.read_state()
    passes = robot.update_count
    for _ in range(3):
        assert sim.read_state() is state
    assert robot.update_count == passes
    q, v = sim.pinocchio_state()
    np.testing.assert_array_equal(state.q, q)
    np.testing.assert_array_equal(robot.q, q)
    sim.step_physics()
    after = sim.read_state()
    assert after is not state and after.time_s == pytest.approx(sim.timestep) and robot.update_count == passes + 1
    # the model moved elsewhere (as a planner's IK does): the next read puts it back, without a new bridge read
    robot.update(*random_state(robot, np.random.default_rng(0)))
    assert sim.read_state() is after and robot.update_count == passes + 3
    np.testing.assert_array_equal(robot.q, after.q)
    robot.attach_payload(0.5, np.zeros(3))
    sim.read_state()
    assert robot.update_count == passes + 4
    robot.detach_payload()
    # written from outside: set_state / forward make the next read fresh
    q2, v2 = random_state(robot, np.random.default_rng(1))
    sim.set_state(q2, v2)
    np.testing.assert_allclose(sim.read_state().q, q2, atol=1e-15)
    np.testing.assert_allclose(robot.q, q2, atol=1e-15)
    mujoco.mj_step(sim.model, sim.data)  # even a step behind the sim's back (time changed)
    np.testing.assert_array_equal(sim.read_state().q, sim.pinocchio_state()[0])
    sim.reset()


def test_stage_times_add_up_to_the_tick(sim):
    """The per-stage timer of a physics step: the stages from the state read to the torque write lie inside the
    tick's own measured span (state read -> ctrl) and cover nearly all of it; one row per physics step."""
    from controllers.timing import STAGES
    from g1_locomanip_env.expert import LocoManipExpert

    sim.reset()
    expert = LocoManipExpert(sim)
    n = 60
    for _ in range(n):
        expert.tick()
        sim.step_physics()
    rows = sim.timer.times_ms()
    assert rows.shape == (n, len(STAGES))
    tick = [STAGES.index(s) for s in ("state_read", "model_update", "tasks", "qp_build", "qp_solve", "qp_check",
                                      "torque_write")]
    covered = rows[1:, tick].sum(axis=1)  # (the first row also holds the expert's own first read, at its reset)
    measured = np.asarray(expert.loop.stats.tick_ms)[1:]
    assert np.all(covered <= measured + 1e-3)
    assert np.median(covered / measured) > 0.8
    assert np.all(rows[:, STAGES.index("physics")] > 0) and np.all(rows[:, STAGES.index("qp_solve")] > 0)
    assert np.count_nonzero(rows[:, STAGES.index("measure")]) == n // 10  # the state machine's 50 Hz checks
    sim.reset()
    assert sim.timer.ticks == 0


def test_feet_touching_agrees_with_the_full_contact_reading(sim):
    """The observation's cheap foot-contact flags are read_foot_contacts' own, in double and single support."""
    from g1_locomanip_env.expert import LocoManipExpert
    from g1_locomanip_env.measure import feet_touching, read_foot_contacts

    sim.reset()
    expert = LocoManipExpert(sim)
    seen = set()
    for k in range(2500):  # (the first step lifts off after 2 s)
        expert.tick()
        sim.step_physics()
        if k % 10 == 0:
            flags = feet_touching(sim)
            assert flags == tuple(read_foot_contacts(sim).feet_in_contact), k
            seen.add(flags)
    assert {(True, True), (True, False), (False, True)} <= seen
    sim.reset()


def test_instability_is_detected():
    sim = G1Sim()
    sim.data.qvel[:] = 1e12  # MuJoCo's acceleration blows up and it resets itself, with a warning
    sim.step_physics(2)
    assert sim.unstable()
    sim.reset()
    assert not sim.unstable()


def test_rendered_frame_is_not_blank():
    sim = G1Sim()
    frame = sim.render("track", 160, 120)
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.std() > 10 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 100
    with pytest.raises(ValueError, match="camera must be one of"):
        sim.render("drone")
    sim.close()


def test_motors_have_their_rotor_inertia_in_both_engines(sim):
    """By default every joint carries its motor's reflected rotor inertia, in MuJoCo and in the Pinocchio model."""
    from controllers.robot_description import ACTUATED_JOINTS, MOTOR_ARMATURE

    assert sim.config.armature == dict(MOTOR_ARMATURE)
    for name in ACTUATED_JOINTS:
        assert sim.model.dof_armature[sim.model.joint(name).dofadr[0]] == pytest.approx(MOTOR_ARMATURE[name])
        idx = sim.robot.model.joints[sim.robot.model.getJointId(name)].idx_v
        assert sim.robot.model.armature[idx] == pytest.approx(MOTOR_ARMATURE[name])


def test_invalid_configuration_raises():
    with pytest.raises(ValueError, match="object_xy_m"):
        SceneConfig(object_xy_m=(3.0, 0.0))
    with pytest.raises(ValueError, match="height_m"):
        TableConfig(near_edge_x_m=1.0, center_y_m=0.0, depth_m=0.5, width_m=0.5, height_m=-0.7)
    with pytest.raises(ValueError, match="fall_height_m"):
        G1Sim(fall_height_m=float("nan"))
    with pytest.raises(ValueError, match="config must be a SimConfig"):
        G1Sim(config="fast")

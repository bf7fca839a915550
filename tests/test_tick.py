"""The optimised control tick against straightforward references (Pinocchio only): the QP assembly, the torques, the
precomputed trajectory coefficients, the stage timer, the per-contact-mode statistics."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from controllers.diagnostics import CONTACT_MODES, QPStats
from controllers.qp import QPConfig
from controllers.solvers import ProxsuiteSolver, QPProblem
from controllers.state import RobotState
from controllers.timing import STAGES, StageTimer, summarize_stage_times
from controllers.trajectory import QuinticSegment, SO3Path, so3_exp
from controllers.wbc import WbcConfig, WholeBodyController
from tests.conftest import standing_state

MASKS = {"double": (True, True), "left": (True, False), "right": (False, True)}


def _recorded_states(robot, n=6, seed=0):
    """Standing, perturbed: joints off the stand pose by up to 0.15 rad, random velocities."""
    rng = np.random.default_rng(seed)
    q0, _ = standing_state(robot)
    for _ in range(n):
        q = q0.copy()
        q[7:] = np.clip(q[7:] + rng.uniform(-0.15, 0.15, robot.na), robot.q_lower, robot.q_upper)
        yield q, rng.normal(0.0, 0.3, robot.nv)


def _point_jacobians(robot, contacts):
    """The contact points' linear Jacobians, each computed afresh by Pinocchio (no cache)."""
    return np.vstack([pin.getFrameJacobian(robot.model, robot.data, robot.frame_id(f),
                                           pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3] for f in contacts.frames])


def _reference_problem(ctrl, terms, mask) -> QPProblem:
    """The QP of controllers.qp assembled the plain way: point Jacobians frame by frame, dense formulas."""
    robot, contacts, cfg = ctrl.robot, ctrl.contacts, ctrl.qp.config
    nv, na, nc, nb = robot.nv, robot.na, contacts.n_points, robot.nv - robot.na
    M, h = robot.data.M.copy(), robot.data.nle.copy()
    Jc = _point_jacobians(robot, contacts)
    J = np.vstack([t.J for t in terms])
    W = np.diag(np.concatenate([t.weights for t in terms]))
    rhs = np.concatenate([t.rhs for t in terms])
    E = np.hstack([M[nb:], -Jc[:, nb:].T])
    h_a = h[nb:]
    n = nv + 3 * nc
    H = cfg.reg_tau * E.T @ E + np.diag(np.r_[np.full(nv, cfg.reg_qdd), np.full(3 * nc, cfg.reg_f)])
    H[:nv, :nv] += J.T @ W @ J
    g = cfg.reg_tau * E.T @ h_a
    g[:nv] -= J.T @ W @ rhs
    A = np.hstack([M[:nb], -Jc[:, :nb].T])
    b = -h[:nb]
    nf = contacts.config.n_faces
    friction = np.zeros((nc * nf, n))
    for k in range(nc):
        friction[k * nf:(k + 1) * nf, nv + 3 * k:nv + 3 * k + 3] = contacts.pyramid
    cop = np.zeros((nc, n))
    cop[:, nv + 2::3] = contacts.cop_rows
    C = np.vstack([friction, cop, E])
    points = np.asarray(mask, dtype=bool)
    feet_on = points.reshape(2, -1).any(axis=1)
    inf = 1e20
    l = np.r_[np.full(nc * nf, -inf), np.where(np.repeat(feet_on, nc // 2), 0.0, -inf), -robot.tau_max - h_a]
    u = np.r_[np.where(np.repeat(points, nf), 0.0, inf), np.full(nc, inf), robot.tau_max - h_a]
    l_box, u_box = np.full(n, -inf), np.full(n, inf)
    T = cfg.limit_horizon_s
    for j in range(na):
        qj, vj = robot.q[7 + j], robot.v[6 + j]
        lo = 2 * (robot.q_lower[j] + cfg.limit_margin_rad - qj - vj * T) / T**2
        hi = 2 * (robot.q_upper[j] - cfg.limit_margin_rad - qj - vj * T) / T**2
        lo, hi = sorted((min(max(lo, -cfg.qdd_max), cfg.qdd_max), min(max(hi, -cfg.qdd_max), cfg.qdd_max)))
        l_box[nb + j], u_box[nb + j] = lo, hi
    fz = contacts.config
    for k in range(nc):
        s = slice(nv + 3 * k, nv + 3 * k + 3)
        l_box[s] = [-inf, -inf, fz.fz_min_n] if points[k] else 0.0
        u_box[s] = [inf, inf, fz.fz_max_n] if points[k] else 0.0
    return QPProblem(H, g, A, b, C, l, u, l_box, u_box)


@pytest.mark.parametrize("core", ["compiled", "python"])
@pytest.mark.parametrize("mode", list(MASKS))
def test_qp_assembly_and_torques_equal_the_straightforward_ones(robot, mode, core):
    """On recorded states and each contact mode, for each implementation of the QP (the compiled core and the
    Python one): the same QP data to 1e-12 (relative to each matrix's scale), the same torques to the solver's
    tolerance as the reference problem solved from scratch."""
    ctrl = WholeBodyController(robot, WbcConfig(qp=QPConfig(core=core)))
    for q, v in _recorded_states(robot):
        ctrl.hold_current(RobotState(q=q, v=v))
        ctrl.com.set_reference(robot.com(robot.q) + [0.01, -0.005, 0.0])
        ctrl.set_hand_active("left_rubber_hand", True)
        ctrl.set_stance(*MASKS[mode])
        robot.update(q, v)
        terms = [t.compute(robot) for t in ctrl.tasks.values() if t.enabled]
        mask = ctrl.contacts.point_mask(ctrl.stance)
        ref = _reference_problem(ctrl, terms, mask)
        ctrl.qp.impl.build(terms, mask)
        got = ctrl.qp.impl.problem() if core == "compiled" else ctrl.qp.build(terms, mask)
        for name in (f.name for f in dataclasses.fields(QPProblem)):
            a, b = getattr(got, name), getattr(ref, name)
            scale = max(np.abs(b[np.abs(b) < 1e19]).max(initial=0.0), 1.0)
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale, err_msg=name)
        sol = ctrl.qp.solve(terms, mask)
        assert sol.fallback is None
        raw = ProxsuiteSolver(ctrl.qp.n, ctrl.qp.n_eq, ctrl.qp.n_in).solve(ref, warm=False)
        assert raw.ok
        y = raw.x
        Jc = _point_jacobians(robot, ctrl.contacts)
        tau_ref = np.hstack([robot.data.M[6:], -Jc[:, 6:].T]) @ y + robot.data.nle[6:]
        np.testing.assert_allclose(sol.tau, np.clip(tau_ref, -robot.tau_max, robot.tau_max), atol=1e-4)


def test_compiled_contact_jacobians_from_the_soles_equal_pinocchios_point_jacobians(robot):
    """The compiled core forms each contact point's Jacobian from its sole's and the point's lever arm,
    J_lin - [R r]x J_ang: equal to Pinocchio's own point Jacobian to 1e-12, on perturbed states, moving."""
    ctrl = WholeBodyController(robot, WbcConfig(qp=QPConfig(core="compiled")))
    for q, v in _recorded_states(robot, seed=3):
        q = q.copy()
        q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.2, -0.3, 1.1)).coeffs()  # a tilted, turned base
        ctrl.hold_current(RobotState(q=q, v=v))
        terms = [t.compute(robot) for t in ctrl.tasks.values() if t.enabled]
        ctrl.qp.impl.build(terms, ctrl.contacts.point_mask((True, True)))
        np.testing.assert_allclose(ctrl.qp.impl.core.contact_jacobian(), _point_jacobians(robot, ctrl.contacts),
                                   rtol=0, atol=1e-12)


def _task_rows(ctrl, robot):
    """The compiled core's task rows (J, w, rhs) and the Python tasks' terms stacked, at the present state."""
    enabled = [t for t in ctrl.tasks.values() if t.enabled]
    core = ctrl.qp.impl.core
    core.clear_rows(robot.q, robot.v)
    for t in enabled:
        t.add_rows(core, robot)
    terms = [t.compute(robot) for t in enabled]
    ref = (np.vstack([t.J for t in terms]), np.concatenate([t.weights for t in terms]),
           np.concatenate([t.rhs for t in terms]))
    return core.rows(), ref


def test_compiled_task_rows_equal_the_python_terms(robot):
    """The rows the compiled core forms for the CoM, frame (feet; a hand with an offset), orientation (pelvis) and
    posture tasks equal the Python tasks' terms (J, weights, rhs) to 1e-12, on perturbed, moving states with every
    reference and feed-forward away from the present state."""
    ctrl = WholeBodyController(robot, WbcConfig(qp=QPConfig(core="compiled")))
    rng = np.random.default_rng(7)
    for q, v in _recorded_states(robot, seed=7):
        ctrl.hold_current(RobotState(q=q, v=v))
        ctrl.set_hand_active("left_rubber_hand", True)
        ctrl.hands["left_rubber_hand"].set_offset(rng.normal(0.0, 0.05, 3))
        ctrl.com.set_reference(ctrl.com.position_ref + rng.normal(0, 0.02, 3), rng.normal(0, 0.1, 3),
                               rng.normal(0, 0.5, 3))
        for task in (*ctrl.feet.values(), ctrl.hands["left_rubber_hand"]):
            task.set_reference(task.pose_ref * pin.exp6(rng.normal(0.0, 0.05, 6)), rng.normal(0, 0.1, 6),
                               rng.normal(0, 0.5, 6))
        ctrl.pelvis.set_reference(ctrl.pelvis.rotation_ref @ so3_exp(rng.normal(0.0, 0.2, 3)), rng.normal(0, 0.1, 3),
                                  rng.normal(0, 0.5, 3))
        ctrl.posture.set_reference(robot.q[7:] + rng.normal(0, 0.05, robot.na), rng.normal(0, 0.1, robot.na),
                                   rng.normal(0, 0.5, robot.na))
        got, ref = _task_rows(ctrl, robot)
        for a, b, name in zip(got, ref, ("J", "w", "rhs"), strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(np.abs(b).max(), 1.0), err_msg=name)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, 3.1, np.pi - 1e-5])
def test_compiled_orientation_error_is_pinocchios_log3(robot, angle):
    """The compiled core's rotation log (its own, as pinocchio.log3) through the pelvis task's rows, from a zero
    error through the small-angle expansion to near a half turn (where the axis comes from R's diagonal)."""
    ctrl = WholeBodyController(robot, WbcConfig(qp=QPConfig(core="compiled")))
    q, v = standing_state(robot)
    ctrl.hold_current(RobotState(q=q, v=v))
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    ctrl.pelvis.set_reference(so3_exp(angle * axis) @ robot.placement(robot.frame_id("pelvis")).rotation)
    got, ref = _task_rows(ctrl, robot)
    # near a half turn the angle itself is ill-conditioned in R (d angle / d R ~ 1 / sin angle): both logs agree
    # to what R's rounding allows there
    tol = 1e-12 if angle < 3.0 else 1e-6
    np.testing.assert_allclose(got[2], ref[2], rtol=0, atol=tol * max(np.abs(ref[2]).max(), 1.0))


def test_compiled_and_python_cores_give_the_same_closed_loop_to_solver_tolerance():
    """The same 1 s standing reach (hand target moving, the closed loop through MuJoCo) with each core: the same
    torques to the solver's tolerance at every tick, the same final state to 1e-6, the same iterations."""
    from g1_locomanip_env.scenarios import standing_setup

    runs = {}
    for core in ("compiled", "python"):
        sim, controller, loop = standing_setup(config=WbcConfig(qp=QPConfig(core=core)))
        controller.set_hand_active("left_rubber_hand", True)
        taus, iterations = [], []
        for k in range(500):
            controller.hands["left_rubber_hand"].set_offset(np.array([0.1, 0.0, 0.1]) * min(1.0, k / 250))
            sol = loop.step()
            taus.append(sol.tau.copy())
            iterations.append(sol.iterations)
        runs[core] = np.array(taus), iterations, sim.data.qpos.copy()
    (tau_c, it_c, q_c), (tau_p, it_p, q_p) = runs["compiled"], runs["python"]
    np.testing.assert_allclose(tau_c, tau_p, rtol=0, atol=1e-4)
    np.testing.assert_allclose(q_c, q_p, rtol=0, atol=1e-6)
    assert sum(it_c) == pytest.approx(sum(it_p), rel=0.05)


def test_quintic_and_so3_paths_from_precomputed_coefficients_equal_the_direct_formulas():
    seg = QuinticSegment.between(np.zeros(23), np.linspace(-1, 1, 23), 1.3, v0=0.5, a1=-2.0)
    c, T = seg.coeffs, seg.duration
    for t in (-0.2, 0.0, 0.4, 1.3, 2.0):
        s = min(max(t / T, 0.0), 1.0)
        p = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        v = (c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))) / T
        a = (2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))) / T**2
        for got, want in zip(seg.sample(t), (p, v, a), strict=True):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * max(1.0, np.abs(want).max()))
    scalar = QuinticSegment.between(0.0, 2.0, 1.0).sample(0.5)
    assert all(np.ndim(x) == 0 for x in scalar) and scalar[0] == pytest.approx(1.0)
    R0, R1 = pin.rpy.rpyToMatrix(0.3, -0.2, 1.0), pin.rpy.rpyToMatrix(-0.5, 0.4, 0.2)
    for path in (SO3Path(R0, R1, 2.0), SO3Path(R0, R0, 1.0)):
        for t in (0.0, 0.3, 1.0, 2.5):
            x = min(max(t / path.duration, 0.0), 1.0)
            s = x**3 * (10 - 15 * x + 6 * x**2)
            np.testing.assert_allclose(path.sample(t)[0], R0 @ so3_exp(s * path.axis_angle), atol=1e-14)


def test_stage_timer_rows_and_summary():
    timer = StageTimer(capacity=4)
    t = timer.add(0, 0.0)  # (an absurd start: the first stage takes "now" seconds)
    timer.charge(1, 0.5)
    timer.end_tick()
    timer.end_ticks(2, len(STAGES) - 1, t)
    assert timer.ticks == 3
    rows = timer.times_ms()
    assert rows.shape == (3, len(STAGES)) and rows[0, 1] == 500.0 and rows[1, -1] == rows[2, -1]
    for k in range(10):
        timer.charge(0, float(k))
        timer.end_tick()
    assert timer.ticks == 4  # the last four rows, oldest first (bounded memory)
    np.testing.assert_array_equal(timer.times_ms()[:, 0], [6e3, 7e3, 8e3, 9e3])
    s = summarize_stage_times(rows)
    assert set(s) == {*STAGES, "total"}
    assert s["total"]["mean_ms"] == pytest.approx(rows.sum(axis=1).mean())
    assert sum(v["share"] for k, v in s.items() if k != "total") == pytest.approx(1.0)
    timer.clear()
    assert timer.ticks == 0
    with pytest.raises(ValueError, match="capacity"):
        StageTimer(capacity=1)


def test_qp_stats_by_contact_mode(robot):
    q, v = standing_state(robot)
    ctrl = WholeBodyController(robot, WbcConfig())
    ctrl.hold_current(RobotState(q=q, v=v))
    stats = QPStats()
    for mode in ("double", "left", "left", "right"):
        ctrl.set_stance(*MASKS[mode])
        stats.record(ctrl.compute(RobotState(q=q, v=v)), 0.1)
    modes = stats.summary()["by_contact_mode"]
    assert set(modes) <= set(CONTACT_MODES)
    assert {m: s["ticks"] for m, s in modes.items()} == {"double": 1, "left": 2, "right": 1}
    assert all(s["iterations_max"] >= 0 and s["solve_ms_median"] > 0 for s in modes.values())

"""The whole-body QP: physics of its solution at rest, contact switching, backends, the fallback path."""

import subprocess
import sys

import numpy as np
import pytest

from controllers.contacts import ContactConfig, FootContacts
from controllers.qp import Attempt, QPConfig
from controllers.solvers import RawSolution
from controllers.state import RobotState
from controllers.wbc import WbcConfig, WholeBodyController
from tests.conftest import standing_state


@pytest.fixture(params=["compiled", "python"])
def standing(robot, request):
    """Controller holding the nominal standing configuration at rest (Pinocchio only, no simulator), with each
    implementation of the QP (``QPConfig.core``)."""
    q, v = standing_state(robot)
    state = RobotState(q=q, v=v)
    ctrl = WholeBodyController(robot, WbcConfig(qp=QPConfig(core=request.param)))
    ctrl.hold_current(state)
    return ctrl, state


def _check_physics(ctrl, sol, state):
    robot = ctrl.robot
    robot.update(state.q, state.v)
    Jc = ctrl.contacts.jacobian(robot, np.zeros((3 * ctrl.contacts.n_points, robot.nv)))
    residual = robot.data.M @ sol.qdd + robot.data.nle - robot.S.T @ sol.tau - Jc.T @ sol.f_contacts.ravel()
    assert np.abs(residual).max() < 1e-6
    assert sol.eom_residual < 1e-6
    assert np.all(np.abs(sol.tau) <= robot.tau_max + 1e-9)
    f = sol.f_contacts
    mu = ctrl.contacts.config.mu
    active = sol.contact_mask
    assert np.all(np.hypot(f[active, 0], f[active, 1]) <= mu * f[active, 2] + 1e-6)
    assert np.all(f[active, 2] >= ctrl.contacts.config.fz_min_n - 1e-6)
    np.testing.assert_allclose(f[~active], 0.0, atol=1e-6)
    _check_centres_of_pressure(ctrl, sol)


def _check_centres_of_pressure(ctrl, sol):
    """Each loaded foot's CoP lies at least the configured margin inside the hull of its sole points."""
    from controllers.gait.support import convex_hull, signed_distance

    robot, contacts = ctrl.robot, ctrl.contacts
    points = np.array([robot.placement(robot.frame_id(n)).translation[:2] for n in contacts.frames])
    fz = sol.f_contacts[:, 2]
    k = contacts.points_per_foot
    margins = []
    for foot in range(2):
        idx = slice(foot * k, foot * k + k)
        if fz[idx].sum() < 1.0:
            continue
        cop = fz[idx] @ points[idx] / fz[idx].sum()
        margins.append(signed_distance(cop, convex_hull(points[idx])))
        assert margins[-1] >= contacts.config.cop_margin_m - 1e-6
    return min(margins)


def test_qp_at_rest_supports_the_weight(standing):
    ctrl, state = standing
    sol = ctrl.compute(state)
    assert sol.status == "PROXQP_SOLVED" and sol.fallback is None
    _check_physics(ctrl, sol, state)
    weight = ctrl.robot.total_mass * 9.81
    # at rest with every reference at the current state: no acceleration wanted, the feet carry m g
    assert np.abs(sol.qdd).max() < 0.05
    assert sol.f_contacts[:, 2].sum() == pytest.approx(weight, rel=5e-3)
    assert sol.friction_violation_n < 1e-6 and sol.torque_violation_nm == 0.0


def test_single_stance_keeps_dimensions_and_zeroes_swing_forces(standing):
    ctrl, state = standing
    n = ctrl.qp.n
    ctrl.set_stance(left=True, right=False)
    sol = ctrl.compute(state)
    assert ctrl.qp.n == n and sol.fallback is None
    np.testing.assert_allclose(sol.f_contacts[4:], 0.0, atol=1e-6)
    assert sol.f_contacts[:4, 2].sum() > 0.5 * ctrl.robot.total_mass * 9.81
    _check_physics(ctrl, sol, state)
    with pytest.raises(ValueError, match="at least one foot"):
        ctrl.set_stance(False, False)


@pytest.mark.parametrize("direction", [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)])
def test_centre_of_pressure_margin_holds_against_a_large_com_demand(standing, direction):
    """A CoM acceleration of ~10 m/s^2 sideways or forward needs a CoP far outside the feet: the QP gives up
    CoM tracking rather than the CoP margin (or the friction cone, or the EoM)."""
    ctrl, state = standing
    ctrl.set_stance(left=True, right=False)
    ctrl.robot.update(state.q, state.v)
    c = ctrl.robot.com(state.q)
    ctrl.com.set_reference(c + 0.1 * np.array([*direction, 0.0]))
    sol = ctrl.compute(state)
    assert sol.fallback is None
    _check_physics(ctrl, sol, state)  # includes the CoP check
    # the margin constraint is active: the stance CoP sits on the shrunk sole's edge
    assert _check_centres_of_pressure(ctrl, sol) == pytest.approx(ctrl.contacts.config.cop_margin_m, abs=1e-5)
    ctrl.set_stance(left=True, right=True)
    sol = ctrl.compute(state)
    assert sol.fallback is None
    _check_physics(ctrl, sol, state)


def test_cop_margin_is_validated():
    with pytest.raises(ValueError, match="cop_margin_m"):
        ContactConfig(cop_margin_m=0.03)
    with pytest.raises(ValueError, match="cop_margin_m"):
        ContactConfig(cop_margin_m=-0.001)


def test_osqp_agrees_with_proxsuite(standing):
    ctrl, state = standing
    sol_prox = ctrl.compute(state)
    osqp_ctrl = WholeBodyController(ctrl.robot, WbcConfig(qp=QPConfig(solver="osqp")))
    osqp_ctrl.hold_current(state)
    sol_osqp = osqp_ctrl.compute(state)
    assert sol_osqp.fallback is None
    _check_physics(osqp_ctrl, sol_osqp, state)
    np.testing.assert_allclose(sol_osqp.tau, sol_prox.tau, atol=1e-2)
    np.testing.assert_allclose(sol_osqp.f_contacts, sol_prox.f_contacts, atol=1e-2)


class _FailingAttempts:
    """Wraps a QP's attempts (either core); the first ``fail_warm`` warm and ``fail_cold`` cold ones are rejected."""

    def __init__(self, inner, *, fail_warm=0, fail_cold=0):
        self.inner, self.fail_warm, self.fail_cold = inner, fail_warm, fail_cold
        self.calls = []

    def build(self, terms, mask):
        self.inner.build(terms, mask)

    def solve(self, warm):
        self.calls.append(warm)
        attempt = self.inner.solve(warm)
        if warm and self.fail_warm > 0:
            self.fail_warm -= 1
            return Attempt(False, "PROXQP_PRIMAL_INFEASIBLE", attempt.iterations, attempt.solve_s)
        if not warm and self.fail_cold > 0:
            self.fail_cold -= 1
            return Attempt(False, "PROXQP_MAX_ITER_REACHED", 200, attempt.solve_s)
        return attempt

    def reset(self):
        self.inner.reset()


def test_failed_warm_solve_falls_back_to_cold_resolve(standing):
    ctrl, state = standing
    good = ctrl.compute(state)
    ctrl.qp.impl = _FailingAttempts(ctrl.qp.impl, fail_warm=1)
    sol = ctrl.compute(state)
    assert sol.fallback == "cold_resolve" and sol.failed
    assert ctrl.qp.impl.calls == [True, False]
    np.testing.assert_allclose(sol.tau, good.tau, atol=1e-6)
    _check_physics(ctrl, sol, state)


@pytest.mark.parametrize("garbage", ["nan", "not_solved", "runaway"])
def test_the_check_rejects_what_the_backend_should_not_have_answered(robot, garbage):
    """The Python core's check of a backend's answer: NaN values reported as solved, a status other than solved,
    a runaway acceleration (the compiled core's check is tested through tolerances below)."""
    q, v = standing_state(robot)
    ctrl = WholeBodyController(robot, WbcConfig(qp=QPConfig(core="python")))
    ctrl.hold_current(RobotState(q=q, v=v))
    robot.update(q, v)
    terms = [t.compute(robot) for t in ctrl.tasks.values() if t.enabled]
    problem = ctrl.qp.build(terms, ctrl.contacts.point_mask(ctrl.stance))
    raw = ctrl.qp.solver.solve(problem, warm=False)
    assert ctrl.qp.check(problem, raw, 0.0).accepted
    x = {"nan": np.full_like(raw.x, np.nan), "not_solved": raw.x, "runaway": raw.x + 2e4}[garbage]
    bad = RawSolution(x=x, ok=garbage != "not_solved", status=raw.status, iterations=raw.iterations)
    assert not ctrl.qp.check(problem, bad, 0.0).accepted


@pytest.mark.parametrize("core", ["compiled", "python"])
@pytest.mark.parametrize("tolerance", [{"eom_tol": 1e-300}, {"qdd_runaway": 1e-12}])
def test_a_check_no_solution_can_pass_holds_the_torques_within_limits(robot, core, tolerance):
    """Every attempt of the tick rejected by each core's own check: the warm, cold and balance attempts are all
    made and the torques held (zero before any good solve); an honest tolerance accepts the same QP again."""
    q, v = standing_state(robot)
    state = RobotState(q=q, v=v)
    ctrl = WholeBodyController(robot, WbcConfig(qp=QPConfig(core=core, **tolerance)))
    ctrl.hold_current(state)
    ctrl.set_hand_active("left_rubber_hand", True)
    ctrl.hands["left_rubber_hand"].set_offset(np.array([0.2, 0.0, 0.1]))
    sol = ctrl.compute(state)
    assert sol.fallback == "hold_last_tau" and np.isnan(sol.eom_residual)
    np.testing.assert_array_equal(sol.tau, 0.0)
    honest = WholeBodyController(robot, WbcConfig(qp=QPConfig(core=core)))
    honest.hold_current(state)
    assert honest.compute(state).fallback is None


def test_failed_cold_resolve_falls_back_to_balance_alone(standing):
    """Warm and cold solves fail: the QP of balance alone (CoM, feet, pelvis, joint damping; no hands, no posture)
    answers, physically consistent, with the balance references kept (at rest: no acceleration, the weight carried)."""
    ctrl, state = standing
    ctrl.set_hand_active("left_rubber_hand", True)
    ctrl.hands["left_rubber_hand"].set_offset(np.array([0.3, 0.0, 0.0]))  # a hand demand the fallback drops
    full = ctrl.compute(state)
    assert full.fallback is None and np.abs(full.qdd).max() > 1.0
    ctrl.qp.impl = _FailingAttempts(ctrl.qp.impl, fail_warm=1, fail_cold=1)
    sol = ctrl.compute(state)
    assert sol.fallback == "balance_only" and sol.failed and ctrl.qp.impl.calls == [True, False, False]
    _check_physics(ctrl, sol, state)
    assert np.abs(sol.qdd).max() < 0.05  # the hand's pull is gone: balance at rest
    assert sol.f_contacts[:, 2].sum() == pytest.approx(ctrl.robot.total_mass * 9.81, rel=5e-3)


def test_every_level_failing_holds_last_torques(standing):
    ctrl, state = standing
    good = ctrl.compute(state)
    ctrl.qp.impl = _FailingAttempts(ctrl.qp.impl, fail_warm=1, fail_cold=2)
    sol = ctrl.compute(state)
    assert sol.fallback == "hold_last_tau" and ctrl.qp.impl.calls == [True, False, False]
    np.testing.assert_array_equal(sol.tau, good.tau)
    assert np.all(np.isfinite(sol.tau)) and np.all(np.abs(sol.tau) <= ctrl.robot.tau_max)
    # the next tick solves normally again
    assert ctrl.compute(state).fallback is None


def test_hold_before_any_good_solve_is_zero_torque(standing):
    ctrl, state = standing
    ctrl.qp.reset()
    # after a reset the first solve starts from scratch; that, the cold re-solve and the balance QP all fail
    ctrl.qp.impl = _FailingAttempts(ctrl.qp.impl, fail_cold=3)
    sol = ctrl.compute(state)
    assert sol.fallback == "hold_last_tau" and ctrl.qp.impl.calls == [False, False, False]
    np.testing.assert_array_equal(sol.tau, 0.0)


def test_contact_switch_starts_from_scratch_without_counting_a_failure(standing):
    ctrl, state = standing
    ctrl.compute(state)
    ctrl.qp.impl = _FailingAttempts(ctrl.qp.impl)
    ctrl.compute(state)
    ctrl.set_stance(left=True, right=False)
    sol = ctrl.compute(state)
    assert ctrl.qp.impl.calls == [True, False] and sol.fallback is None


def test_friction_pyramid_is_inside_the_cone():
    contacts = FootContacts(ContactConfig(mu=0.5, n_faces=8))
    # every vertex direction of the pyramid at fz = 1 lies inside the circle of radius mu
    F = contacts.pyramid
    assert F.shape == (8, 3)
    angles = np.linspace(0, 2 * np.pi, 721)
    for a in angles:
        d = np.array([np.cos(a), np.sin(a)])
        # largest tangential force in direction d allowed by the pyramid
        scale = min(-F[k, 2] / (F[k, :2] @ d) for k in range(8) if F[k, :2] @ d > 1e-12)
        assert scale <= 0.5 + 1e-12
    with pytest.raises(ValueError, match="n_faces"):
        ContactConfig(n_faces=3)
    with pytest.raises(ValueError, match="mu"):
        ContactConfig(mu=0.0)


def test_proxsuite_runs_single_threaded_in_its_baseline_build():
    """Its OpenMP threads, and its AVX2 / AVX-512 kernels, make results differ in the last bits from run to run
    (see solvers.py); the solver's constructor chooses both, and importing the solver modules chooses nothing."""
    code = (
        "import sys, controllers.solvers, controllers.qp, controllers.wbc; loaded = 'proxsuite' in sys.modules;"
        "from controllers.solvers import PROXSUITE_BASELINE_BUILD, ProxsuiteSolver;"
        "s = ProxsuiteSolver(4, 1, 1); import proxsuite;"
        "print(loaded, s.setup.single_threaded, proxsuite.proxqp.omp_get_max_threads(),"
        "      s.setup.baseline_build, proxsuite._submodule.__name__ == PROXSUITE_BASELINE_BUILD, s.reproducible)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "True", "1", "True", "True", "True"]


def test_the_qp_core_is_chosen_as_configured(robot, monkeypatch):
    """auto: compiled with proxsuite when built, python otherwise and with OSQP; compiled: the C++ core or a clear
    error; an impossible pairing is refused."""
    import controllers.qp as qp_module

    def core_of(**kw):
        return WholeBodyController(robot, WbcConfig(qp=QPConfig(**kw))).qp.core

    assert qp_module.compiled_core_available()  # this install built it (CI tests the compiled core)
    assert core_of() == "compiled" and core_of(core="python") == "python" and core_of(solver="osqp") == "python"
    with pytest.raises(ValueError, match="core 'compiled' runs proxsuite only"):
        QPConfig(solver="osqp", core="compiled")
    with pytest.raises(ValueError, match="QPConfig.core must be one of"):
        QPConfig(core="fast")
    monkeypatch.setattr(qp_module, "compiled_core_available", lambda: False)
    assert core_of() == "python"
    monkeypatch.setitem(sys.modules, "controllers._wbc_qp", None)  # as if it had not been built
    with pytest.raises(ImportError, match="compiled QP core controllers._wbc_qp is not built"):
        core_of(core="compiled")


def test_a_loaded_foot_outweighs_a_swinging_one(robot):
    """Feet in contact get the stance weight (their acceleration is the contact's), a lifted foot the feet's
    (swing) weight; changing the stance re-weighs them, and so does holding the present state."""
    q, v = standing_state(robot)
    ctrl = WholeBodyController(robot, WbcConfig())
    cfg = ctrl.config
    left, right = ctrl.feet.values()
    assert cfg.stance_foot_weight > cfg.com.weight / 10 and cfg.stance_foot_weight > cfg.feet.weight
    np.testing.assert_array_equal(left.weights, cfg.stance_foot_weight)
    ctrl.set_stance(True, False)
    np.testing.assert_array_equal(left.weights, cfg.stance_foot_weight)
    np.testing.assert_array_equal(right.weights, cfg.feet.weight)
    ctrl.hold_current(RobotState(q=q, v=v))
    np.testing.assert_array_equal(right.weights, cfg.stance_foot_weight)
    with pytest.raises(ValueError, match="stance_foot_weight"):
        WbcConfig(stance_foot_weight=-1.0)

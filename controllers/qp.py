"""The weighted whole-body QP: build it, solve it, check it, fall back if it failed.

Decision vector ``x = [qdd (nv); tau (na); f (3 nc)]`` with point-contact forces in world axes.

    min  sum_i || W_i^(1/2) (J_i qdd - rhs_i) ||^2 + eps_qdd |qdd|^2 + eps_tau |tau|^2 + eps_f |f|^2
    s.t. M qdd - S^T tau - Jc^T f = -h                             (equation of motion, nv rows)
         F f_k <= 0                                                (friction pyramid per point, n_faces rows)
         sum_i fz_i (n_e . (p_i - a_e) - d) >= 0                    (each foot's CoP d inside its sole edges)
         fz_min m_k <= fz_k <= fz_max m_k                          (m_k = 1 active, 0 inactive point)
         -tau_max <= tau <= tau_max                                (torque limits, na rows)
         qdd_lo(q, v) <= qdd_joints <= qdd_hi(q, v)                (acceleration bounds + joint-limit avoidance)

The backend solves it with ``tau`` substituted from the actuated EoM rows (see :class:`WholeBodyQP`). Every tick
has the same dimensions (nv + 3 nc variables, 6 equality rows, nc n_faces friction rows, nc CoP rows, na torque
rows and a box for the other bounds), so the solver keeps its structure and warm starts survive contact switches.

Failure handling (the ``fallback`` field of :class:`WbcSolution`), level by level:

1. every tick is solved warm-started from the previous solution (from scratch when the contact set changed) and
   checked: solver status, finite values, EoM residual, bounds, runaway accelerations. If that fails, the same QP
   is solved again from a cold start in a fresh solver workspace (``"cold_resolve"``);
2. if that fails too, the QP is solved for balance alone (``"balance_only"``): the caller's balance terms (the
   controller's: CoM, feet, pelvis and joint damping; no hands, no posture target), the same contacts, dynamics and
   limits, from a cold start;
3. only if that fails as well is the last good torque command held (``"hold_last_tau"``; zero torque before any
   good solve), for that tick. The torques sent are always finite and inside the limits.

Two implementations of build, solve and check (``QPConfig.core``): ``"compiled"``, the C++ extension
``controllers._wbc_qp`` (``controllers/_core/wbc_qp.cpp``: Eigen and proxsuite's C++ API, one call per attempt),
the default with proxsuite; and ``"python"``, numpy and the backend's Python bindings, the reference the compiled
core is tested equal to (same QP data to 1e-12, same torques to the solver's tolerance) and the path of the OSQP
backend. The fallback levels above are this module's, for both.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.contacts import FootContacts
from controllers.robot_model import G1WholeBodyModel
from controllers.solvers import SOLVERS, ProxsuiteSettings, QPProblem, RawSolution, make_solver
from controllers.tasks.base import TaskTerm
from controllers.timing import QP_BUILD, QP_CHECK, QP_SOLVE, StageTimer

__all__ = ["CORES", "FALLBACKS", "Attempt", "QPConfig", "WbcSolution", "WholeBodyQP", "compiled_core_available"]

#: The fallback levels, in the order they are tried after the warm-started solve (module docstring).
FALLBACKS: tuple[str, ...] = ("cold_resolve", "balance_only", "hold_last_tau")

#: Implementations of build, solve and check (module docstring). "auto": the compiled core with proxsuite when it is
#: built (``compiled_core_available``; an install without a C++ compiler leaves it out), else python.
CORES: tuple[str, ...] = ("auto", "compiled", "python")

_INF = 1e20  # proxsuite and OSQP treat |bound| >= 1e20 as infinite


@dataclass(frozen=True, kw_only=True)
class QPConfig:
    """Regularisation, acceleration bounds, joint-limit avoidance, solver and acceptance tolerances."""

    solver: str = "proxsuite"
    core: str = "auto"  # see CORES
    reg_qdd: float = 1e-6
    reg_tau: float = 1e-4
    reg_f: float = 1e-4
    qdd_max: float = 500.0  # rad/s^2, joint acceleration bound
    limit_horizon_s: float = 0.05  # joint-limit avoidance: stay inside the limits over this horizon
    limit_margin_rad: float = 0.01
    eom_tol: float = 1e-6  # accept a solution only if the EoM residual (inf-norm, N or N m) is below this
    bound_tol: float = 1e-6  # ... and every inequality is violated by less than this
    qdd_runaway: float = 1e4  # ... and no acceleration exceeds this

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"QPConfig.solver must be one of {list(SOLVERS)}, got {self.solver!r}")
        if self.core not in CORES:
            raise ValueError(f"QPConfig.core must be one of {list(CORES)}, got {self.core!r}")
        if self.core == "compiled" and self.solver != "proxsuite":
            raise ValueError(f"QPConfig.core 'compiled' runs proxsuite only; with solver {self.solver!r} use core "
                             "'python' or 'auto'")
        for name in (
            "reg_qdd",
            "reg_tau",
            "reg_f",
            "qdd_max",
            "limit_horizon_s",
            "eom_tol",
            "bound_tol",
            "qdd_runaway",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"QPConfig.{name} must be finite and > 0, got {value}")
        if not (math.isfinite(self.limit_margin_rad) and self.limit_margin_rad >= 0):
            raise ValueError(f"QPConfig.limit_margin_rad must be finite and >= 0, got {self.limit_margin_rad}")


@dataclass(frozen=True, slots=True)
class WbcSolution:
    """One tick's result. ``tau`` is what goes to the simulator: finite and inside the limits, always."""

    qdd: NDArray[np.float64]  # (nv,)
    tau: NDArray[np.float64]  # (na,) N m
    f_contacts: NDArray[np.float64]  # (nc, 3) N, world axes
    solve_time_ms: float  # solver time of this tick, all attempts
    iterations: int
    status: str  # the accepted attempt's solver status, or the warm attempt's if none was accepted
    eom_residual: float  # inf-norm of M qdd + h - S^T tau - Jc^T f of the accepted solution
    friction_violation_n: float  # of the accepted forces against the true cone (0 if admissible)
    torque_violation_nm: float  # of the accepted torques against the limits (before any clipping)
    fallback: str | None  # None, or the level that answered: "cold_resolve", "balance_only", "hold_last_tau"
    contact_mask: NDArray[np.bool_]  # (nc,)

    @property
    def failed(self) -> bool:
        """The warm-started solve did not give an acceptable solution this tick."""
        return self.fallback is not None


@dataclass(frozen=True, slots=True)
class Attempt:
    """One solve of the QP, checked (the compiled core returns its own type with these fields)."""

    accepted: bool
    status: str
    iterations: int
    solve_s: float  # the backend's update and solve
    eom_residual: float = math.nan  # of the accepted solution, else NaN
    friction_violation: float = 0.0  # N (accepted solutions)
    torque_violation: float = 0.0  # N m, before clipping (accepted solutions)
    qdd: NDArray[np.float64] | None = None  # (nv,) accepted solutions
    tau: NDArray[np.float64] | None = None  # (na,) clipped to the limits
    f: NDArray[np.float64] | None = None  # (nc, 3)


class WholeBodyQP:
    """Builds and solves the QP above for a robot and its foot contacts.

    The torques enter the problem only through the actuated rows of the equation of motion, which give them
    explicitly: ``tau = M_a qdd + h_a - Jc_a^T f`` (rows 6: of ``M``, ``h``, ``Jc^T``). The backend therefore solves
    the same problem with ``tau`` substituted (variables ``y = [qdd; f]``; the six floating-base rows stay as
    equalities, the torque limits become the rows ``-tau_max <= E y + h_a <= tau_max`` with ``E = [M_a, -Jc_a^T]``
    and the torque regularisation becomes ``reg_tau |E y + h_a|^2``): an exact substitution with the same
    optimum, about 40% less solver time. ``tau`` is then recovered from the actuated rows, and the full EoM
    residual is checked on ``[qdd; tau; f]``.
    """

    def __init__(
        self, robot: G1WholeBodyModel, contacts: FootContacts, config: QPConfig | None = None
    ) -> None:
        self.robot, self.contacts = robot, contacts
        self.config = config or QPConfig()
        nv, na, nc = robot.nv, robot.na, contacts.n_points
        nf = contacts.config.n_faces
        self.nv, self.na, self.nc = nv, na, nc
        self.n = nv + 3 * nc  # solver variables y = [qdd; f]
        self.n_eq = nv - na  # floating-base rows of the EoM
        self.n_friction = nc * nf
        self._cop_rows = slice(self.n_friction, self.n_friction + contacts.n_cop_rows)
        self._tau_rows = slice(self._cop_rows.stop, self._cop_rows.stop + na)
        self.n_in = self._tau_rows.stop
        self._f = slice(nv, self.n)

        # General inequalities: friction pyramids, CoP rows, torque rows. Every other bound is a box on y
        # (proxsuite's box-constraint mode), infinite where a variable is free.
        self.H = np.zeros((self.n, self.n))
        self.g = np.zeros(self.n)
        self.A = np.zeros((self.n_eq, self.n))
        self.b = np.zeros(self.n_eq)
        self.C = np.zeros((self.n_in, self.n))
        for k in range(nc):
            self.C[k * nf : (k + 1) * nf, nv + 3 * k : nv + 3 * k + 3] = contacts.pyramid
        self.l = np.full(self.n_in, -_INF)
        self.u = np.zeros(self.n_in)
        self.l[self._cop_rows], self.u[self._cop_rows] = 0.0, _INF
        self.l_box = np.full(self.n, -_INF)
        self.u_box = np.full(self.n, _INF)
        self._qdd_joints = slice(nv - na, nv)
        self._fz = np.arange(nv + 2, self.n, 3)
        self.C[self._cop_rows, self._fz] = contacts.cop_rows
        self._last_built_mask: NDArray[np.bool_] | None = None
        self._E = self.C[self._tau_rows]  # view: tau = E y + h_a
        # views the build writes through every tick
        self._A_f, self._E_f = self.A[:, self._f], self._E[:, self._f]
        self._l_tau, self._u_tau = self.l[self._tau_rows], self.u[self._tau_rows]
        self._H_qdd, self._g_qdd = self.H[:nv, :nv], self.g[:nv]
        self._H_diag = self.H.reshape(-1)[:: self.n + 1]
        self._neg_tau_max = -robot.tau_max
        self._Jc = np.zeros((3 * nc, nv))
        self._reg_diag = np.concatenate([np.full(nv, self.config.reg_qdd), np.full(self.n - nv, self.config.reg_f)])
        T = self.config.limit_horizon_s
        # joint-limit avoidance: qdd in 2 (q_lim -+ margin - q - v T) / T^2, precomputed parts
        self._limit_hi = 2.0 * (robot.q_upper - self.config.limit_margin_rad) / T**2
        self._limit_lo = 2.0 * (robot.q_lower + self.config.limit_margin_rad) / T**2

        cfg = self.config
        #: "compiled" or "python" (QPConfig.core resolved).
        self.core = "compiled" if cfg.core == "compiled" or (
            cfg.core == "auto" and cfg.solver == "proxsuite" and compiled_core_available()) else "python"
        #: The backend's Python interface (the python core only).
        self.solver = make_solver(cfg.solver, self.n, self.n_eq, self.n_in) if self.core == "python" else None
        #: Builds, solves and checks one attempt at a time (``build``, ``solve(warm) -> Attempt``, ``reset``).
        self.impl = _CompiledCore(self) if self.core == "compiled" else _PythonCore(self)
        #: The compiled core's task-row buffer (``clear_rows``, ``add_*``; see :meth:`Task.add_rows`), or None
        #: with the Python core: the tasks then give their terms to :meth:`solve`.
        self.rows = self.impl.core if self.core == "compiled" else None
        self._last_tau = np.zeros(na)
        self._last_mask: NDArray[np.bool_] | None = None
        #: Charged with the build, solve and check stages when set (the controller's ``attach_timer``).
        self.timer: StageTimer | None = None

    # ------------------------------------------------------------------ build
    def build(self, terms: list[TaskTerm], contact_mask: NDArray[np.bool_]) -> QPProblem:
        """Stack task terms, dynamics and bounds at the robot's current state (after ``robot.update``), in the
        reduced variables ``y = [qdd; f]``."""
        robot, cfg, nv, nb = self.robot, self.config, self.nv, self.n_eq
        q, v = robot.q, robot.v
        M, h = robot.data.M, robot.data.nle
        J = np.vstack([t.J for t in terms])  # (k, nv)
        w = np.concatenate([t.weights for t in terms])  # (k,)
        rhs = np.concatenate([t.rhs for t in terms])  # (k,)

        Jc = self.contacts.jacobian(robot, self._Jc)
        self.A[:, :nv] = M[:nb]
        np.negative(Jc[:, :nb].T, out=self._A_f)
        np.negative(h[:nb], out=self.b)
        E, h_a = self._E, h[nb:]
        E[:, :nv] = M[nb:]
        np.negative(Jc[:, nb:].T, out=self._E_f)
        np.subtract(self._neg_tau_max, h_a, out=self._l_tau)
        np.subtract(robot.tau_max, h_a, out=self._u_tau)

        Jw = J.T * w  # (nv, k)
        np.matmul(E.T, E, out=self.H)
        self.H *= cfg.reg_tau
        self._H_qdd += Jw @ J
        self._H_diag += self._reg_diag
        np.matmul(E.T, h_a, out=self.g)
        self.g *= cfg.reg_tau
        self._g_qdd -= Jw @ rhs

        mask = np.asarray(contact_mask, dtype=bool)
        if mask is not self._last_built_mask and (
            self._last_built_mask is None or not np.array_equal(mask, self._last_built_mask)
        ):
            self._set_contact_bounds(mask)
        self._joint_acceleration_bounds(q[7:], v[6:], self.l_box[self._qdd_joints], self.u_box[self._qdd_joints])
        return QPProblem(self.H, self.g, self.A, self.b, self.C, self.l, self.u, self.l_box, self.u_box)

    def _set_contact_bounds(self, mask: NDArray[np.bool_]) -> None:
        """Active points: fz_min <= fz <= fz_max, their pyramid rows and their foot's CoP rows on. Inactive
        points: all three force components boxed to zero and their rows switched off (infinite bounds), so no
        redundant constraint is active at f = 0 (degenerate multipliers slow the solver down)."""
        ccfg, nf, k = self.contacts.config, self.contacts.config.n_faces, self.contacts.points_per_foot
        f_lo, f_hi = self.l_box[self._f].reshape(self.nc, 3), self.u_box[self._f].reshape(self.nc, 3)
        f_lo[:] = np.where(mask[:, None], [-_INF, -_INF, ccfg.fz_min_n], 0.0)
        f_hi[:] = np.where(mask[:, None], [_INF, _INF, ccfg.fz_max_n], 0.0)
        self.l_box[self._f], self.u_box[self._f] = f_lo.ravel(), f_hi.ravel()
        friction = np.repeat(mask, nf)
        self.u[: self.n_friction] = np.where(friction, 0.0, _INF)
        foot_on = mask.reshape(-1, k).any(axis=1)
        self.l[self._cop_rows] = np.where(np.repeat(foot_on, k), 0.0, -_INF)
        self._last_built_mask = mask if not mask.flags.writeable else mask.copy()  # (a read-only mask: kept)

    def _joint_acceleration_bounds(self, qj: NDArray[np.float64], vj: NDArray[np.float64], lo: NDArray[np.float64],
                                   hi: NDArray[np.float64]) -> None:
        """|qdd| <= qdd_max, and constant acceleration over the horizon T keeps q inside the (margined) limits:
        q + v T + qdd T^2 / 2 in [q_lo, q_hi]. Written into ``lo``, ``hi`` (views of the box bounds)."""
        cfg = self.config
        T, m = cfg.limit_horizon_s, cfg.qdd_max
        shift = 2.0 * (qj + vj * T) / T**2
        a = np.minimum(np.maximum(self._limit_lo - shift, -m), m)
        b = np.minimum(np.maximum(self._limit_hi - shift, -m), m)
        # Beyond a limit already (or squeezed by velocity), keep the box non-empty: the pair is ordered.
        np.minimum(a, b, out=lo)
        np.maximum(a, b, out=hi)

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        terms: list[TaskTerm] | None,
        contact_mask: NDArray[np.bool_],
        balance_terms: Callable[[], list[TaskTerm]] | None = None,
    ) -> WbcSolution:
        """Build, solve warm, check, and fall back if needed: cold re-solve, then the balance-only QP of
        ``balance_terms()`` (when given), then hold the last torques. ``terms=None`` (the compiled core only): the
        task rows added to the core since its ``clear_rows`` (:meth:`WholeBodyController.compute` adds them)."""
        t_build = time.perf_counter()
        impl = self.impl
        mask = np.asarray(contact_mask, dtype=bool)
        impl.build(terms, mask)
        # A contact switch changes which bounds are active: start that tick from scratch (by design, not a
        # failure); a warm start from the other contact set misleads proxsuite's infeasibility detection.
        warm = mask is self._last_mask or (self._last_mask is not None and np.array_equal(mask, self._last_mask))
        self._last_mask = mask if not mask.flags.writeable else mask.copy()
        t0 = time.perf_counter()
        attempt = impl.solve(warm)
        solve_s, iterations, status = attempt.solve_s, attempt.iterations, attempt.status
        fallback = None
        if not attempt.accepted:
            fallback = "cold_resolve"
            impl.reset()  # a fresh workspace: the failed solve may have left it in a bad state
            attempt = impl.solve(False)
            solve_s += attempt.solve_s
            iterations += attempt.iterations
            if not attempt.accepted and balance_terms is not None:
                fallback = "balance_only"
                impl.build(balance_terms(), mask)
                impl.reset()
                attempt = impl.solve(False)
                solve_s += attempt.solve_s
                iterations += attempt.iterations
            if attempt.accepted:
                status = attempt.status
        if attempt.accepted:
            qdd, f, tau_cmd = attempt.qdd, attempt.f, attempt.tau
            eom, torque_violation = attempt.eom_residual, attempt.torque_violation
            friction = attempt.friction_violation
            self._last_tau = tau_cmd
        else:
            fallback = "hold_last_tau"
            qdd, f = np.zeros(self.nv), np.zeros((self.nc, 3))
            tau_cmd = self._last_tau.copy()
            eom, torque_violation, friction = math.nan, 0.0, 0.0
        if self.timer is not None:
            self.timer.charge(QP_BUILD, t0 - t_build)
            self.timer.charge(QP_SOLVE, solve_s)
            self.timer.charge(QP_CHECK, time.perf_counter() - t0 - solve_s)
        return WbcSolution(
            qdd=qdd,
            tau=tau_cmd,
            f_contacts=f,
            solve_time_ms=solve_s * 1e3,
            iterations=iterations,
            status=status,
            eom_residual=eom,
            friction_violation_n=friction,
            torque_violation_nm=torque_violation,
            fallback=fallback,
            contact_mask=mask,
        )

    def _torques(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """tau from the actuated rows of the EoM: M_a qdd + h_a - Jc_a^T f."""
        return self._E @ y + self.robot.data.nle[self.n_eq :]

    def check(self, problem: QPProblem, raw: RawSolution, solve_s: float) -> Attempt:
        """The backend's answer, checked: accepted if the backend says solved, all values are finite, no
        acceleration runs away, and the EoM residual (inf-norm, of the full equation on [qdd; tau; f]) and every
        bound are within tolerance; then its torques clipped to the limits (and by how much they were outside),
        and the forces' violation of the true friction cone."""
        cfg, x = self.config, raw.x
        rejected = Attempt(False, raw.status, raw.iterations, solve_s)
        if not raw.ok or x is None or not np.isfinite(x).all() or np.abs(x[: self.nv]).max() > cfg.qdd_runaway:
            return rejected
        robot = self.robot
        qdd, f = x[: self.nv], x[self._f]
        tau = self._torques(x)
        residual = robot.data.M @ qdd + robot.data.nle - self._Jc.T @ f
        residual[self.n_eq :] -= tau
        eom = float(np.abs(residual).max())
        if eom > cfg.eom_tol:
            return rejected
        Cx = problem.C @ x
        tol = cfg.bound_tol
        inside = (Cx <= problem.u + tol).all() and (Cx >= problem.l - tol).all() and \
            (x <= problem.u_box + tol).all() and (x >= problem.l_box - tol).all()
        if not inside:
            return rejected
        f = f.reshape(self.nc, 3)
        return Attempt(
            True, raw.status, raw.iterations, solve_s, eom,
            friction_violation=self.contacts.friction_violation(f, self._last_built_mask),
            torque_violation=float(np.max(np.abs(tau) - robot.tau_max, initial=0.0)),
            qdd=qdd, tau=np.clip(tau, -robot.tau_max, robot.tau_max), f=f,
        )

    def reset(self) -> None:
        """Forget the warm start and the last good torques (start of an episode)."""
        self.impl.reset()
        self._last_tau = np.zeros(self.na)
        self._last_mask = None


def compiled_core_available() -> bool:
    """Whether the compiled QP core ``controllers._wbc_qp`` is built (``pip install`` compiles it; without a C++17
    compiler the install goes on without it and ``QPConfig(core="auto")`` runs the Python core)."""
    return importlib.util.find_spec("controllers._wbc_qp") is not None


class _PythonCore:
    """One attempt at a time with numpy and the backend's Python bindings: the reference implementation."""

    def __init__(self, qp: WholeBodyQP) -> None:
        self.qp = qp
        self.problem: QPProblem | None = None

    def build(self, terms: list[TaskTerm], mask: NDArray[np.bool_]) -> None:
        if terms is None:
            raise ValueError("the Python QP core needs the task terms (terms=None is the compiled core's rows)")
        self.problem = self.qp.build(terms, mask)

    def solve(self, warm: bool) -> Attempt:
        t0 = time.perf_counter()
        raw = self.qp.solver.solve(self.problem, warm=warm)
        return self.qp.check(self.problem, raw, time.perf_counter() - t0)

    def reset(self) -> None:
        self.qp.solver.reset()


class _CompiledCore:
    """One attempt at a time in the C++ core ``controllers._wbc_qp`` (``controllers/_core/wbc_qp.cpp``): the same
    build, proxsuite's C++ API with :class:`ProxsuiteSettings`, the same check. The contact points' Jacobians are
    formed there from the soles' (shared with the foot tasks) and the points' lever arms."""

    def __init__(self, qp: WholeBodyQP) -> None:
        try:
            _wbc_qp = importlib.import_module("controllers._wbc_qp")
        except ImportError as err:
            raise ImportError(
                "the compiled QP core controllers._wbc_qp is not built (`pip install -e .` compiles it from "
                "controllers/_core/wbc_qp.cpp); reinstall the package, or choose QPConfig(core='python')"
            ) from err
        robot, contacts, cfg, settings = qp.robot, qp.contacts, qp.config, ProxsuiteSettings()
        ccfg = contacts.config
        self.robot = robot
        self.core = _wbc_qp.WbcQPCore(
            nv=robot.nv, na=robot.na, pyramid=contacts.pyramid, cop_rows=contacts.cop_rows,
            points_per_foot=contacts.points_per_foot, lever_arms=contacts.sole_lever_arms(robot),
            tau_max=robot.tau_max, q_lower=robot.q_lower, q_upper=robot.q_upper, mu=ccfg.mu, fz_min=ccfg.fz_min_n,
            fz_max=ccfg.fz_max_n, reg_qdd=cfg.reg_qdd, reg_tau=cfg.reg_tau, reg_f=cfg.reg_f, qdd_max=cfg.qdd_max,
            limit_horizon_s=cfg.limit_horizon_s, limit_margin_rad=cfg.limit_margin_rad, eom_tol=cfg.eom_tol,
            bound_tol=cfg.bound_tol, qdd_runaway=cfg.qdd_runaway, eps_abs=settings.eps_abs,
            eps_primal_inf=settings.eps_primal_inf, max_iter=settings.max_iter, mu_in=settings.mu_in,
            mu_eq=settings.mu_eq, rho=settings.rho,
        )
        self._soles = tuple(robot.frame_id(name) for name in contacts.sole_frames)
        self.solve, self.reset = self.core.solve, self.core.reset

    def build(self, terms: list[TaskTerm] | None, mask: NDArray[np.bool_]) -> None:
        """The QP of ``terms``, or (None) of the task rows added since the core's ``clear_rows``."""
        robot, core, (left, right) = self.robot, self.core, self._soles
        if terms is not None:
            core.clear_rows(robot.q, robot.v)
            for t in terms:
                core.add_rows(t.J, t.rhs, t.weights)
        core.build_rows(robot.data.M, robot.data.nle, robot.jacobian_lwa(left), robot.placement(left).rotation,
                        robot.jacobian_lwa(right), robot.placement(right).rotation, mask)

    def problem(self) -> QPProblem:
        """The last build's QP data (copies)."""
        return QPProblem(*self.core.problem())

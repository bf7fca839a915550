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
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.contacts import FootContacts
from controllers.robot_model import G1WholeBodyModel
from controllers.solvers import SOLVERS, QPProblem, make_solver
from controllers.tasks.base import TaskTerm
from controllers.timing import QP_BUILD, QP_CHECK, QP_SOLVE, StageTimer

__all__ = ["FALLBACKS", "QPConfig", "WbcSolution", "WholeBodyQP"]

#: The fallback levels, in the order they are tried after the warm-started solve (module docstring).
FALLBACKS: tuple[str, ...] = ("cold_resolve", "balance_only", "hold_last_tau")

_INF = 1e20  # proxsuite and OSQP treat |bound| >= 1e20 as infinite


@dataclass(frozen=True, kw_only=True)
class QPConfig:
    """Regularisation, acceleration bounds, joint-limit avoidance, solver and acceptance tolerances."""

    solver: str = "proxsuite"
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

        self.solver = make_solver(self.config.solver, self.n, self.n_eq, self.n_in)
        self._last_tau = np.zeros(na)
        self._tau = np.zeros(na)  # the torques of the last solution the check accepted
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
        terms: list[TaskTerm],
        contact_mask: NDArray[np.bool_],
        balance_terms: Callable[[], list[TaskTerm]] | None = None,
    ) -> WbcSolution:
        """Build, solve warm, check, and fall back if needed: cold re-solve, then the balance-only QP of
        ``balance_terms()`` (when given), then hold the last torques."""
        t_build = time.perf_counter()
        mask = np.asarray(contact_mask, dtype=bool)
        problem = self.build(terms, mask)
        # A contact switch changes which bounds are active: start that tick from scratch (by design, not a
        # failure); a warm start from the other contact set misleads proxsuite's infeasibility detection.
        warm = mask is self._last_mask or (self._last_mask is not None and np.array_equal(mask, self._last_mask))
        self._last_mask = mask if not mask.flags.writeable else mask.copy()
        t0 = time.perf_counter()
        raw = self.solver.solve(problem, warm=warm)
        t1 = time.perf_counter()
        solve_ms = (t1 - t0) * 1e3
        status, iterations = raw.status, raw.iterations
        fallback = None
        eom = self._residual_if_acceptable(problem, raw)
        if eom is None:
            fallback = "cold_resolve"
            t0 = time.perf_counter()
            self.solver.reset()  # a fresh workspace: the failed solve may have left it in a bad state
            raw = self.solver.solve(problem, warm=False)
            solve_ms += (time.perf_counter() - t0) * 1e3
            iterations += raw.iterations
            eom = self._residual_if_acceptable(problem, raw)
            if eom is None and balance_terms is not None:
                fallback = "balance_only"
                problem = self.build(balance_terms(), mask)
                t0 = time.perf_counter()
                self.solver.reset()
                raw = self.solver.solve(problem, warm=False)
                solve_ms += (time.perf_counter() - t0) * 1e3
                iterations += raw.iterations
                eom = self._residual_if_acceptable(problem, raw)
            if eom is not None:
                status = raw.status
        ok = eom is not None
        if ok:
            x = raw.x
            qdd, f = x[: self.nv], x[self._f].reshape(self.nc, 3)
            tau = self._tau  # the accepted solution's, from the check
            torque_violation = float(np.max(np.abs(tau) - self.robot.tau_max, initial=0.0))
            friction = self.contacts.friction_violation(f, mask)
            tau_cmd = np.clip(tau, -self.robot.tau_max, self.robot.tau_max)
            self._last_tau = tau_cmd
        else:
            fallback = "hold_last_tau"
            qdd, f = np.zeros(self.nv), np.zeros((self.nc, 3))
            tau_cmd = self._last_tau.copy()
            eom, torque_violation, friction = math.nan, 0.0, 0.0
        if self.timer is not None:
            solve_s = solve_ms * 1e-3
            self.timer.charge(QP_BUILD, t0 - t_build)
            self.timer.charge(QP_SOLVE, solve_s)
            self.timer.charge(QP_CHECK, time.perf_counter() - t0 - solve_s)
        return WbcSolution(
            qdd=qdd,
            tau=tau_cmd,
            f_contacts=f,
            solve_time_ms=solve_ms,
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

    def _residual_if_acceptable(self, problem: QPProblem, raw) -> float | None:
        """The EoM residual (inf-norm, of the full equation on [qdd; tau; f]) if the solution is acceptable, else
        None: the backend says solved, all values finite, no runaway acceleration, EoM residual and every bound
        within tolerance."""
        cfg, x = self.config, raw.x
        if not raw.ok or x is None or not np.isfinite(x).all() or np.abs(x[: self.nv]).max() > cfg.qdd_runaway:
            return None
        robot = self.robot
        qdd, f = x[: self.nv], x[self._f]
        self._tau = tau = self._torques(x)
        residual = robot.data.M @ qdd + robot.data.nle - self._Jc.T @ f
        residual[self.n_eq :] -= tau
        eom = float(np.abs(residual).max())
        if eom > cfg.eom_tol:
            return None
        Cx = problem.C @ x
        tol = cfg.bound_tol
        inside = (Cx <= problem.u + tol).all() and (Cx >= problem.l - tol).all() and \
            (x <= problem.u_box + tol).all() and (x >= problem.l_box - tol).all()
        return eom if inside else None

    def reset(self) -> None:
        """Forget the warm start and the last good torques (start of an episode)."""
        self.solver.reset()
        self._last_tau = np.zeros(self.na)
        self._last_mask = None

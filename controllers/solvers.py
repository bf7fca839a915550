"""QP backends behind one interface: proxsuite (dense, warm-started; the default) and OSQP (for comparison).

Problem form: ``min 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u,  l_box <= x <= u_box``.
Each backend keeps its problem structure across ticks (dimensions never change) and warm-starts from the
previous solution; ``warm=False`` discards that and solves from scratch; ``reset()`` also drops the workspace.
"""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["SOLVERS", "OsqpSolver", "ProxsuiteSettings", "ProxsuiteSetup", "ProxsuiteSolver", "QPProblem",
           "RawSolution", "make_solver", "setup_proxsuite"]


@dataclass(frozen=True, slots=True)
class QPProblem:
    H: NDArray[np.float64]  # (n, n)
    g: NDArray[np.float64]  # (n,)
    A: NDArray[np.float64]  # (n_eq, n)
    b: NDArray[np.float64]  # (n_eq,)
    C: NDArray[np.float64]  # (n_in, n)
    l: NDArray[np.float64]  # (n_in,)
    u: NDArray[np.float64]  # (n_in,)
    l_box: NDArray[np.float64]  # (n,)
    u_box: NDArray[np.float64]  # (n,)


@dataclass(frozen=True, slots=True)
class RawSolution:
    x: NDArray[np.float64] | None
    ok: bool  # the backend reports an optimal solution
    status: str
    iterations: int


def _single_threaded_openmp(proxqp) -> bool:
    """Set the calling thread's OpenMP team size to 1 for proxsuite; True if it is 1 afterwards.

    proxsuite's dense backend runs its linear algebra on OpenMP threads (two here). Its results then differ from
    run to run in the last bits, and a closed loop amplifies that: two identical 6 s expert runs ended 1e-13 apart
    with two threads and bitwise equal with one. At this problem size the threads gain nothing (the same solve
    times were measured both ways). proxsuite has no setting for it, so the OpenMP runtime it loaded is told
    directly (an already loaded library is shared by name); other libraries with their own runtime (torch bundles
    one) are not affected.
    """
    import ctypes

    if proxqp.omp_get_max_threads() == 1:
        return True
    for name in ("libgomp.so.1", "libomp.so", "libomp.dylib", "libiomp5.so"):
        try:
            ctypes.CDLL(name).omp_set_num_threads(1)
        except (OSError, AttributeError):
            continue
        if proxqp.omp_get_max_threads() == 1:
            return True
    return False


#: proxsuite's build without AVX2 / AVX-512 kernels (see setup_proxsuite).
PROXSUITE_BASELINE_BUILD = "proxsuite.proxsuite_pywrap"


def _import_baseline_build():
    """proxsuite, imported in its baseline build unless it was imported before (then that build stays)."""
    if "proxsuite" not in sys.modules:
        # proxsuite picks its build on its first import by asking its own instruction-set probe; answer "no".
        probe = types.ModuleType("proxsuite.instructionset")
        probe.has_AVX512F = probe.has_AVX2 = lambda: False
        sys.modules["proxsuite.instructionset"] = probe
        try:
            import proxsuite
        finally:
            del sys.modules["proxsuite.instructionset"]
    import proxsuite

    return proxsuite


@dataclass(frozen=True, slots=True)
class ProxsuiteSetup:
    """What :func:`setup_proxsuite` chose: the module, and whether it runs reproducibly."""

    module: types.ModuleType
    baseline_build: bool  # the build without AVX2 / AVX-512 kernels is the one loaded
    single_threaded: bool  # proxsuite's OpenMP team has one thread (in the calling thread)

    @property
    def reproducible(self) -> bool:
        """Same problems, same bits."""
        return self.baseline_build and self.single_threaded


def setup_proxsuite() -> ProxsuiteSetup:
    """Load proxsuite for reproducible solves: its baseline build, single-threaded. Called by
    :class:`ProxsuiteSolver`'s constructor (nothing happens when this module is imported); idempotent.

    Build: on its first import proxsuite picks its AVX-512 or AVX2 build when the CPU has the instructions. Those
    builds give results that depend on where in memory the solver's workspace lies: replaying one recorded expert
    episode into fresh solvers gave one of two bitwise outcomes (first difference 6e-11 m in the state after ~1200
    QPs, AVX-512 and AVX2 alike), so two runs from the same seed and actions were not identical. The baseline build
    gave the same bits in every replay at the same speed (a 16 s expert run: 7.0-7.3 s against 7.1-7.5 s). proxsuite
    has no setting for it, so its instruction-set probe is answered "no" for that first import. If proxsuite was
    already imported by someone else, its build stays (a second build cannot be loaded next to it) and
    ``baseline_build`` says so.

    Threads: see :func:`_single_threaded_openmp`.
    """
    proxsuite = _import_baseline_build()
    loaded = getattr(proxsuite, "_submodule", None)
    baseline = getattr(loaded, "__name__", "") == PROXSUITE_BASELINE_BUILD
    return ProxsuiteSetup(proxsuite, baseline, _single_threaded_openmp(proxsuite.proxqp))


@dataclass(frozen=True, kw_only=True)
class ProxsuiteSettings:
    """ProxQP's settings for the whole-body QP, shared by :class:`ProxsuiteSolver` and the compiled core
    (``controllers/_core/wbc_qp.cpp``)."""

    #: 1e-7 N (or m/s^2): ten times inside the controller's acceptance tolerance on the EoM residual.
    eps_abs: float = 1e-7
    #: The default 1e-4 lets warm-started solves call feasible walking QPs primal infeasible (20-55 per 2 m walk;
    #: the cold re-solve of the same QP then succeeds); 1e-8 still let 0-1 through, 1e-12 none measured.
    eps_primal_inf: float = 1e-12
    max_iter: int = 100
    #: Warm starts reuse x, y, z but restart the augmented-Lagrangian penalties from these values: left to
    #: themselves they keep shrinking from tick to tick down to mu_min (1e-8 / 1e-9), where a warm solve after a fast
    #: change of the QP ran into max_iter (2-3 times per walk, up to 900 iterations); restarted, the worst walking
    #: tick needs ~40.
    mu_in: float = 1e-2
    mu_eq: float = 1e-3
    #: The proximal weight (default 1e-6): with 1e-7 walking QPs take 2.7 warm iterations instead of 3.7.
    rho: float = 1e-7


class ProxsuiteSolver:
    """proxsuite ProxQP, dense backend with box constraints: ``init`` once, then ``update`` + ``solve``
    warm-started every tick."""

    name = "proxsuite"

    def __init__(self, n: int, n_eq: int, n_in: int, settings: ProxsuiteSettings | None = None) -> None:
        #: The build and thread count chosen for reproducible solves (see setup_proxsuite).
        self.setup = setup_proxsuite()
        self.reproducible = self.setup.reproducible
        self._proxqp = self.setup.module.proxqp
        self.n, self.n_eq, self.n_in = n, n_eq, n_in
        self.settings = settings or ProxsuiteSettings()
        self._qp = None
        self._solved = self._proxqp.QPSolverOutput.PROXQP_SOLVED
        self._warm = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT

    def _new(self, p: QPProblem):
        qp = self._proxqp.dense.QP(self.n, self.n_eq, self.n_in, True)
        s = qp.settings
        c = self.settings
        s.eps_abs, s.eps_rel, s.max_iter, s.verbose = c.eps_abs, 0.0, c.max_iter, False
        s.eps_primal_inf = c.eps_primal_inf
        s.default_rho = c.rho
        s.initial_guess = self._proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        qp.init(p.H, p.g, p.A, p.b, p.C, p.l, p.u, p.l_box, p.u_box)
        return qp

    def solve(self, p: QPProblem, *, warm: bool = True) -> RawSolution:
        if self._qp is None:
            self._qp = self._new(p)
        else:
            if not warm:  # from scratch, in the same workspace (a new workspace costs ~0.4 ms more)
                self._qp.settings.initial_guess = self._proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            self._qp.update(
                p.H, p.g, p.A, p.b, p.C, p.l, p.u, p.l_box, p.u_box,
                update_preconditioner=False, mu_in=self.settings.mu_in, mu_eq=self.settings.mu_eq,
            )
        self._qp.solve()
        # NOTE: the default initial guess is EQUALITY_CONSTRAINED; warm starts must be asked for explicitly, and
        # only once there is a previous result (asking before the first solve crashes proxsuite 0.8).
        self._qp.settings.initial_guess = self._warm
        results = self._qp.results
        status = results.info.status
        return RawSolution(
            x=results.x.copy(), ok=status == self._solved, status=status.name, iterations=results.info.iter
        )

    def reset(self) -> None:
        self._qp = None


class OsqpSolver:
    """OSQP (ADMM, sparse) with solution polishing; box bounds become identity rows. The sparsity pattern is fixed
    at setup (dense H and A, C's own pattern, which never changes) so later ticks only ``update`` values and
    warm-start."""

    name = "osqp"

    def __init__(self, n: int, n_eq: int, n_in: int, *, eps_abs: float = 1e-6, max_iter: int = 4000) -> None:
        import osqp
        import scipy.sparse as sp

        self._osqp, self._sp = osqp, sp
        self.n, self.n_eq, self.n_in = n, n_eq, n_in
        self.eps_abs, self.max_iter = eps_abs, max_iter
        self._solver = None

    def _setup(self, p: QPProblem) -> None:
        sp = self._sp
        rows, cols = np.triu_indices(self.n)
        self._P_idx = (rows, cols)
        P = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(self.n, self.n))
        eq_r, eq_c = np.divmod(np.arange(self.n_eq * self.n), self.n)
        in_r, in_c = np.nonzero(p.C)
        box = np.arange(self.n)
        rows = np.concatenate([eq_r, in_r + self.n_eq, box + self.n_eq + self.n_in])
        cols = np.concatenate([eq_c, in_c, box])
        K = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(self.n_eq + self.n_in + self.n, self.n))
        # Map each stored entry of the CSC patterns back to dense (row, col), in storage order.
        self._P_order = _csc_entries(P)
        self._K_order = _csc_entries(K)
        self._solver = self._osqp.OSQP()
        self._eye = np.eye(self.n)
        self._solver.setup(
            P=self._csc(P, p.H, self._P_order),
            q=p.g,
            A=self._csc(K, self._stack(p), self._K_order),
            l=np.concatenate([p.b, p.l, p.l_box]),
            u=np.concatenate([p.b, p.u, p.u_box]),
            eps_abs=self.eps_abs,
            eps_rel=0.0,
            max_iter=self.max_iter,
            polishing=True,
            warm_starting=True,
            verbose=False,
        )

    def _stack(self, p: QPProblem) -> NDArray[np.float64]:
        return np.vstack([p.A, p.C, self._eye])

    @staticmethod
    def _csc(pattern, dense, order):
        m = pattern.copy()
        m.data = dense[order].copy()
        return m

    def solve(self, p: QPProblem, *, warm: bool = True) -> RawSolution:
        if self._solver is None or not warm:
            self._setup(p)
        else:
            self._solver.update(
                Px=p.H[self._P_order],
                q=p.g,
                Ax=self._stack(p)[self._K_order],
                l=np.concatenate([p.b, p.l, p.l_box]),
                u=np.concatenate([p.b, p.u, p.u_box]),
            )
        res = self._solver.solve(raise_error=False)  # a failure is reported by status, handled by the caller
        ok = res.info.status_val == self._osqp.SolverStatus.OSQP_SOLVED
        x = None if res.x is None else np.array(res.x)
        return RawSolution(x=x, ok=ok, status=str(res.info.status), iterations=int(res.info.iter))

    def reset(self) -> None:
        self._solver = None


def _csc_entries(m) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    cols = np.repeat(np.arange(m.shape[1]), np.diff(m.indptr))
    return m.indices.copy(), cols


SOLVERS = {"proxsuite": ProxsuiteSolver, "osqp": OsqpSolver}


def make_solver(name: str, n: int, n_eq: int, n_in: int):
    try:
        cls = SOLVERS[name]
    except KeyError:
        raise ValueError(f"unknown QP solver {name!r}; valid: {list(SOLVERS)}") from None
    return cls(n, n_eq, n_in)

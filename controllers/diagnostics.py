"""Per-episode statistics of the whole-body QP: timings, failures, residuals, constraint violations."""

from __future__ import annotations

import math

import numpy as np

from controllers.qp import WbcSolution

__all__ = ["CONTACT_MODES", "QPStats"]

#: Contact modes of a tick, by the feet whose points carry force.
CONTACT_MODES: tuple[str, ...] = ("left", "right", "double")


class QPStats:
    """Accumulates :class:`~controllers.qp.WbcSolution` s and tick times; :meth:`summary` gives the JSON keys.

    ``failures`` counts ticks whose warm-started solve was not acceptable (each then went to a fallback);
    ``cold_resolves``, ``balance_only_ticks`` and ``held_torque_ticks`` say which fallback answered.
    """

    def __init__(self) -> None:
        self.solve_ms: list[float] = []
        self.tick_ms: list[float] = []
        self.iterations: list[int] = []  # per tick, all attempts
        self.modes: list[int] = []  # per tick: the contact mode (CONTACT_MODES index)
        self.iterations_max = 0
        self.failures = 0
        self.cold_resolves = 0
        self.balance_only_ticks = 0
        self.held_torque_ticks = 0
        self.eom_residual_max = 0.0
        self.friction_violation_max_n = 0.0
        self.torque_limit_violation_max_nm = 0.0

    def record(self, sol: WbcSolution, tick_ms: float) -> None:
        self.solve_ms.append(sol.solve_time_ms)
        self.tick_ms.append(tick_ms)
        self.iterations.append(sol.iterations)
        m = sol.contact_mask
        half = len(m) // 2
        self.modes.append(2 if m.all() else (0 if m[:half].any() else 1))  # index into CONTACT_MODES
        self.iterations_max = max(self.iterations_max, sol.iterations)
        if sol.failed:
            self.failures += 1
            self.cold_resolves += sol.fallback == "cold_resolve"
            self.balance_only_ticks += sol.fallback == "balance_only"
            self.held_torque_ticks += sol.fallback == "hold_last_tau"
        if not math.isnan(sol.eom_residual):
            self.eom_residual_max = max(self.eom_residual_max, sol.eom_residual)
        self.friction_violation_max_n = max(self.friction_violation_max_n, sol.friction_violation_n)
        self.torque_limit_violation_max_nm = max(self.torque_limit_violation_max_nm, sol.torque_violation_nm)

    @property
    def ticks(self) -> int:
        return len(self.solve_ms)

    def summary(self) -> dict:
        """The ``qp`` block of the scenario JSON (times in ms)."""
        solve = np.asarray(self.solve_ms) if self.solve_ms else np.zeros(1)
        tick = np.asarray(self.tick_ms) if self.tick_ms else np.zeros(1)
        return {
            "solve_ms_median": float(np.median(solve)),
            "solve_ms_p99": float(np.percentile(solve, 99)),
            "solve_ms_max": float(solve.max()),
            "tick_ms_median": float(np.median(tick)),
            "tick_ms_p99": float(np.percentile(tick, 99)),
            "failures": self.failures,
            "iterations_max": self.iterations_max,
            "cold_resolves": self.cold_resolves,
            "balance_only_ticks": self.balance_only_ticks,
            "held_torque_ticks": self.held_torque_ticks,
            "ticks": self.ticks,
            "by_contact_mode": self.by_contact_mode(),
        }

    def by_contact_mode(self) -> dict:
        """Solve time and iterations per contact mode (``left``/``right``: single support on that foot)."""
        solve, iters, modes = (np.asarray(x) for x in (self.solve_ms, self.iterations, self.modes))
        out = {}
        for i, name in enumerate(CONTACT_MODES):
            sel = modes == i
            if not sel.any():
                continue
            out[name] = {
                "ticks": int(sel.sum()),
                "solve_ms_median": float(np.median(solve[sel])),
                "solve_ms_p99": float(np.percentile(solve[sel], 99)),
                "iterations_mean": float(iters[sel].mean()),
                "iterations_p99": float(np.percentile(iters[sel], 99)),
                "iterations_max": int(iters[sel].max()),
            }
        return out

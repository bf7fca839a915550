"""The capstone over many randomised seeds, on the runner: every seed's result and the sweep's summary.

    runs = run_sweep([1, 2, 3], solver="proxsuite", workers=2)     # {seed: run_capstone(seed=seed, ...)}
    summary = summarize_sweep(runs, wall_time_s=..., workers=2)

Seed 0 is the nominal scene; other seeds randomise the object position, table heights, object mass, target and
friction (:class:`~g1_locomanip_env.SceneRandomization`). A seed's result is that of
:func:`~g1_locomanip_env.scenarios.run_capstone`, whatever the number of workers.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

from g1_locomanip_env.config import LAYOUT_CHOICES, PushSchedule
from g1_locomanip_env.parallel import run_parallel
from g1_locomanip_env.scenarios import run_capstone
from g1_locomanip_env.stats import wilson_interval

__all__ = ["SOLVERS", "format_run", "format_sweep", "run_sweep", "summarize_sweep"]

SOLVERS = ("proxsuite", "osqp")


def _capstone_job(job: tuple[int, str, str, PushSchedule | None], report: Callable[[int], None]) -> dict[str, Any]:
    seed, solver, layout, pushes = job
    return run_capstone(seed=seed, solver=solver, layout=layout, pushes=pushes)


def run_sweep(
    seeds: Sequence[int],
    solver: str = "proxsuite",
    *,
    workers: int = 1,
    layout: str = "side",
    pushes: PushSchedule | None = None,
    on_run: Callable[[int, dict[str, Any], int], None] | None = None,
    progress: bool = True,
    backend: str = "auto",
) -> dict[int, dict[str, Any]]:
    """The capstone on every seed in ``layout`` (:data:`~g1_locomanip_env.config.LAYOUT_CHOICES`), under
    ``pushes`` (drawn per seed): ``{seed: result}`` in seed order; ``on_run(seed, result, done)`` as each finishes
    (any order). ``backend``: the runner's (:func:`~g1_locomanip_env.parallel.run_parallel`; the same results)."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {list(SOLVERS)}, got {solver!r}")
    if layout not in LAYOUT_CHOICES:
        raise ValueError(f"layout must be one of {list(LAYOUT_CHOICES)}, got {layout!r}")
    jobs = [(int(seed), solver, layout, pushes) for seed in seeds]

    def on_result(job, result, done) -> None:
        if on_run is not None:
            on_run(job[0], result, done)

    results = run_parallel(_capstone_job, jobs, workers=workers, on_result=on_result, desc="capstones",
                           unit="run", label=lambda job: f"seed {job[0]}", progress=progress, backend=backend)
    runs = dict(zip((job[0] for job in jobs), results, strict=True))
    return {seed: runs[seed] for seed in sorted(runs)}


def format_run(seed: int, r: dict[str, Any], done: int, total: int) -> str:
    """The progress line of a finished capstone."""
    m = r["metrics"]
    status = "ok  " if r["success"] else "FAIL"
    return (f"[{done:3d}/{total}] seed {seed:3d} {m.get('layout', 'side'):8s} {status} "
            f"place {m['placement_error_m'] * 100:5.1f} cm "
            f"reach {(m['hand_reach_error_m'] or math.nan) * 1000:4.1f} mm mass {m['object_mass_kg']:.2f} kg "
            f"QP failures {r['qp']['failures']} {m['failure_reason'] or ''}")


def summarize_sweep(runs: dict[int, dict[str, Any]], *, wall_time_s: float, workers: int) -> dict[str, Any]:
    """Success rate (95% Wilson interval), failures by reason, QP and accuracy extremes over the runs."""
    seeds = sorted(runs)
    ok = sum(runs[s]["success"] for s in seeds)
    lo, hi = wilson_interval(ok, len(seeds))
    reasons = Counter(runs[s]["metrics"]["failure_reason"] for s in seeds if not runs[s]["success"])
    by_layout: dict[str, dict[str, int]] = {}
    for s in seeds:
        counts = by_layout.setdefault(runs[s]["metrics"].get("layout", "side"), {"n": 0, "successes": 0})
        counts["n"] += 1
        counts["successes"] += int(runs[s]["success"])
    return {
        "seeds": seeds,
        "n": len(seeds),
        "successes": ok,
        "success_rate": ok / len(seeds),
        "success_rate_ci95": [lo, hi],
        "failures_by_reason": dict(reasons),
        "by_layout": dict(sorted(by_layout.items())),
        "failed_seeds": [s for s in seeds if not runs[s]["success"]],
        "qp_failures_total": sum(runs[s]["qp"]["failures"] for s in seeds),
        "solve_ms_median_max": max(runs[s]["qp"]["solve_ms_median"] for s in seeds),
        "solve_ms_p99_max": max(runs[s]["qp"]["solve_ms_p99"] for s in seeds),
        "tick_ms_median_max": max(runs[s]["qp"]["tick_ms_median"] for s in seeds),
        "hand_reach_error_max_m": max((runs[s]["metrics"]["hand_reach_error_m"] or math.nan) for s in seeds),
        "placement_error_max_m": max(runs[s]["metrics"]["placement_error_m"] for s in seeds),
        "real_time_factor_min": min(runs[s]["metrics"]["real_time_factor"] for s in seeds),
        "wall_time_s": wall_time_s,
        "workers": workers,
    }


def format_sweep(summary: dict[str, Any]) -> str:
    """The sweep's closing report: success rate with its interval, QP failures, wall time, failures by reason."""
    ok, n = summary["successes"], summary["n"]
    lo, hi = summary["success_rate_ci95"]
    lines = [f"\nsuccess {ok}/{n} = {100 * ok / n:.1f}% (95% CI {100 * lo:.1f}-{100 * hi:.1f}%), "
             f"QP failures {summary['qp_failures_total']}, wall {summary['wall_time_s']:.0f} s"]
    if len(summary.get("by_layout", {})) > 1:
        lines.append("  by layout: " + ", ".join(f"{name} {c['successes']}/{c['n']}"
                                                 for name, c in summary["by_layout"].items()))
    for reason, count in Counter(summary["failures_by_reason"]).most_common():
        lines.append(f"  {count:3d} x {reason}")
    return "\n".join(lines)

"""PNG plots of a capstone run: CoM and ZMP against their references (top view and over time), hand tracking
error, QP solve-time histogram, the state machine's timeline and the feet's normal forces."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_capstone_plots"]


def _shade_phases(ax, history: list[tuple[str, float]], t_end: float) -> None:
    colors = ["#f2f2f2", "#e0ecf8"]
    for i, (_, t0) in enumerate(history):
        t1 = history[i + 1][1] if i + 1 < len(history) else t_end
        ax.axvspan(t0, t1, color=colors[i % 2], lw=0)


def write_capstone_plots(log, history: list[tuple[str, float]], out: Path) -> list[Path]:
    """Write the PNGs into ``out`` (created); returns their paths. ``log`` has per-tick arrays ``t, com, com_ref,
    zmp, zmp_ref, hand, hand_ref, solve_ms, phase, fz``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    t = log.t
    t_end = float(t[-1]) if len(t) else 0.0
    paths = []

    def save(fig, name: str) -> None:
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    # CoM and ZMP, top view
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.plot(log.zmp[:, 0], log.zmp[:, 1], color="tab:orange", lw=0.6, alpha=0.7, label="ZMP measured")
    ax.plot(log.zmp_ref[:, 0], log.zmp_ref[:, 1], "--", color="tab:red", lw=1.0, label="ZMP reference")
    ax.plot(log.com[:, 0], log.com[:, 1], color="tab:blue", lw=1.5, label="CoM")
    ax.plot(log.com_ref[:, 0], log.com_ref[:, 1], "--", color="navy", lw=1.0, label="CoM reference")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("CoM and ZMP, top view")
    save(fig, "com_zmp_top.png")

    # CoM and ZMP over time
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for k, (ax, axis) in enumerate(zip(axes, "xy", strict=True)):
        _shade_phases(ax, history, t_end)
        ax.plot(t, log.zmp[:, k], color="tab:orange", lw=0.5, alpha=0.7, label="ZMP measured")
        ax.plot(t, log.zmp_ref[:, k], "--", color="tab:red", lw=0.8, label="ZMP reference")
        ax.plot(t, log.com[:, k], color="tab:blue", lw=1.2, label="CoM")
        ax.plot(t, log.com_ref[:, k], "--", color="navy", lw=0.8, label="CoM reference")
        ax.set_ylabel(f"{axis} (m)")
    axes[0].legend(loc="best", fontsize=8, ncol=4)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title("CoM and ZMP over time (shaded: state machine phases)")
    save(fig, "com_zmp_time.png")

    # hand tracking error
    fig, ax = plt.subplots(figsize=(10, 3.5))
    _shade_phases(ax, history, t_end)
    err = np.linalg.norm(log.hand - log.hand_ref, axis=1) * 1000.0
    ax.plot(t, err, color="tab:green", lw=1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("hand error (mm)")
    ax.set_title("Left hand: distance to its reference (hand task active; the object's centre while holding it)")
    save(fig, "hand_error.png")

    # QP solve times
    fig, ax = plt.subplots(figsize=(7, 4))
    solve = log.solve_ms[np.isfinite(log.solve_ms)]
    ax.hist(solve, bins=100, color="tab:purple")
    if solve.size:
        for q, style in ((50, "-"), (99, "--")):
            v = float(np.percentile(solve, q))
            ax.axvline(v, color="k", ls=style, lw=1.0, label=f"p{q} {v:.3f} ms")
    ax.set_xlabel("QP solve time (ms)")
    ax.set_ylabel("ticks")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title(f"proxsuite solve time, {solve.size} ticks")
    save(fig, "qp_solve_hist.png")

    # FSM timeline
    fig, ax = plt.subplots(figsize=(10, 3.5))
    names = [name for name, _ in history]
    for i, (name, t0) in enumerate(history):
        t1 = history[i + 1][1] if i + 1 < len(history) else t_end
        ax.barh(i, max(t1 - t0, 0.05), left=t0, color="tab:blue" if name not in ("FAILED",) else "tab:red")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("time (s)")
    ax.set_title("State machine timeline")
    save(fig, "fsm_timeline.png")

    # contact normal forces
    fig, ax = plt.subplots(figsize=(10, 3.5))
    _shade_phases(ax, history, t_end)
    ax.plot(t, log.fz[:, 0], lw=0.7, label="left foot")
    ax.plot(t, log.fz[:, 1], lw=0.7, label="right foot")
    ax.plot(t, log.fz.sum(axis=1), color="k", lw=0.7, alpha=0.6, label="sum")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normal force (N)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Foot-floor normal forces (MuJoCo)")
    save(fig, "contact_forces.png")
    return paths

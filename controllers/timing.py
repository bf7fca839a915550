"""Per-stage wall-clock timing of the 2 ms loop: where a physics step's time goes.

A :class:`StageTimer` is shared by everything that runs in one loop (the simulator's state read and physics step,
the expert's measurements, state machine and references, the controller's tasks, QP build, solve and acceptance
check, the torque write). Each stage reports with one clock read, chained from the previous report::

    t = time.perf_counter()
    ...                      # the stage's work
    t = timer.add(BUILD, t)  # BUILD gets (now - t); the next stage starts from now

so adjacent stages share their boundaries and add up to the span they cover. :meth:`end_tick` closes a physics
step's row (stages that did not run that step record 0). :meth:`summary` gives each stage's median, p99 and mean
(ms) and its share of the sum of the means.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["STAGES", "StageTimer", "format_stage_table", "summarize_stage_times"]

#: The stages of one physics step, in the order they run.
STAGES: tuple[str, ...] = (
    "state_read",  # MuJoCo -> RobotState (bridge)
    "model_update",  # one Pinocchio pass (kinematics, Jacobians, M, h, CoM)
    "measure",  # what the expert's state machine needs (at its check rate)
    "state_machine",  # transition checks and the command (the task/torque layers' monitor: with its measurements)
    "references",  # gait sample, hand/CoM/posture references, the grasp
    "tasks",  # task rows (J, rhs, weights)
    "qp_build",  # H, g, A, b, C, bounds
    "qp_solve",  # the backend's solve (all attempts)
    "qp_check",  # acceptance (EoM residual, bounds, friction), torques; a fallback's rebuild
    "torque_write",  # ctrl
    "physics",  # mj_step
    "env",  # the Gymnasium env's own work once per env step: action check, task status, observation, reward, info
)
(STATE_READ, MODEL_UPDATE, MEASURE, STATE_MACHINE, REFERENCES, TASKS, QP_BUILD, QP_SOLVE, QP_CHECK, TORQUE_WRITE,
 PHYSICS, ENV) = range(len(STAGES))

_clock = time.perf_counter


class StageTimer:
    """Accumulates per-stage times of each physics step (see the module docstring). It keeps the rows of the last
    ``capacity`` steps (a ring buffer: the memory stays bounded over long runs; 32768 steps = 65 s at 2 ms)."""

    def __init__(self, capacity: int = 1 << 15) -> None:
        if capacity < 2:
            raise ValueError(f"StageTimer capacity must be >= 2, got {capacity}")
        self.capacity = capacity
        self._buf = np.zeros((capacity, len(STAGES)))
        self._row = [0.0] * len(STAGES)
        self._n = 0  # rows closed since the last clear

    def clear(self) -> None:
        """Forget every row (a new episode)."""
        self._row = [0.0] * len(STAGES)
        self._n = 0

    def add(self, stage: int, t0: float) -> float:
        """Charge ``now - t0`` (s) to ``stage`` (an index into :data:`STAGES`); returns now."""
        now = _clock()
        self._row[stage] += now - t0
        return now

    def charge(self, stage: int, seconds: float) -> None:
        """Charge ``seconds`` to ``stage`` (for a span measured by the caller)."""
        self._row[stage] += seconds

    def end_tick(self) -> None:
        """Close this physics step's row."""
        self._buf[self._n % self.capacity] = self._row
        self._row = [0.0] * len(STAGES)
        self._n += 1

    def end_ticks(self, n: int, stage: int, t0: float) -> float:
        """``n`` physics steps run as one call since ``t0`` (``mj_step(nstep=n)``): each gets its share of the time
        in ``stage``, and its row is closed. Returns now."""
        now = _clock()
        share = (now - t0) / n
        for _ in range(n):
            self._row[stage] += share
            self.end_tick()
        return now

    @property
    def ticks(self) -> int:
        """Rows kept (at most ``capacity``)."""
        return min(self._n, self.capacity)

    def times_ms(self) -> np.ndarray:
        """(ticks, stages) ms, oldest first."""
        if self._n <= self.capacity:
            rows = self._buf[: self._n]
        else:
            k = self._n % self.capacity
            rows = np.concatenate([self._buf[k:], self._buf[:k]])
        return rows * 1e3

    def summary(self) -> dict:
        """:func:`summarize_stage_times` of the recorded steps."""
        return summarize_stage_times(self.times_ms())


def summarize_stage_times(times_ms: np.ndarray) -> dict:
    """``{stage: {median_ms, p99_ms, mean_ms, share}}`` of a (steps, stages) array of ms, plus ``total`` (the
    per-step sums); ``share`` is the stage's mean over the sum of the means."""
    t = np.asarray(times_ms, dtype=float).reshape(-1, len(STAGES))
    if len(t) == 0:
        t = np.zeros((1, len(STAGES)))
    total = t.sum(axis=1)
    mean_total = float(total.mean()) or 1.0
    out = {
        name: {
            "median_ms": float(np.median(t[:, i])),
            "p99_ms": float(np.percentile(t[:, i], 99)),
            "mean_ms": float(t[:, i].mean()),
            "share": float(t[:, i].mean() / mean_total),
        }
        for i, name in enumerate(STAGES)
    }
    out["total"] = {"median_ms": float(np.median(total)), "p99_ms": float(np.percentile(total, 99)),
                    "mean_ms": float(total.mean()), "share": 1.0}
    return out


def format_stage_table(summary: dict) -> str:
    """The summary as a text table (one row per stage)."""
    lines = [f"{'stage':<14} {'median ms':>10} {'p99 ms':>9} {'mean ms':>9} {'share':>6}"]
    for name, s in summary.items():
        lines.append(f"{name:<14} {s['median_ms']:>10.4f} {s['p99_ms']:>9.4f} {s['mean_ms']:>9.4f} {s['share']:>6.1%}")
    return "\n".join(lines)

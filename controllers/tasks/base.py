"""The task interface: a desired task-space acceleration from a PD law, turned into one weighted QP term.

A task of dimension k has an error ``e`` (reference minus current), its rate ``e_dot``, a Jacobian ``J`` (k, nv)
and a drift ``J_dot v`` (k,). Its desired acceleration is

    a_des = a_ref + kp * e + kd * e_dot,        kd defaults to 2 sqrt(kp) (critical damping),

and the QP minimises ``|| W^(1/2) (J qdd + J_dot v - a_des) ||^2``. Tasks only read the robot model; they never
touch the solver.

References: every ``set_reference`` checks its input (shape, finiteness) and copies it. The planners that set
references every tick from their own freshly computed arrays (gait, state machine, plans) pass ``check=False``:
the arrays are then taken as they are (float64, the right shape, not modified afterwards by the caller).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.robot_model import G1WholeBodyModel

__all__ = ["Task", "TaskTerm"]


@dataclass(frozen=True, slots=True)
class TaskTerm:
    """One task's contribution to the QP cost: ``weights * (J qdd - rhs)^2`` summed over its rows."""

    name: str
    J: NDArray[np.float64]  # (k, nv)
    rhs: NDArray[np.float64]  # (k,) = a_des - J_dot v
    weights: NDArray[np.float64]  # (k,)
    error: NDArray[np.float64]  # (k,) e = reference - current


def _per_axis(name: str, value: ArrayLike, dim: int) -> NDArray[np.float64]:
    arr = np.full(dim, float(value)) if np.ndim(value) == 0 else np.array(value, dtype=float)
    if arr.shape != (dim,):
        raise ValueError(f"{name} must be a scalar or have shape ({dim},), got shape {np.shape(value)}")
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(f"{name} must be finite and >= 0, got {value}")
    return arr


class Task(abc.ABC):
    """Base class. Subclasses set ``dim`` and implement :meth:`error_terms`.

    Args:
        name: label in diagnostics.
        dim: task dimension k.
        kp: proportional gain (1/s^2), scalar or per axis.
        kd: derivative gain (1/s), scalar or per axis; ``None`` gives 2 sqrt(kp).
        weight: cost weight, scalar or per axis (a zero row is ignored: e.g. a position-only frame task).
    """

    def __init__(self, *, name: str, dim: int, kp: ArrayLike, kd: ArrayLike | None = None, weight: ArrayLike = 1.0):
        self.name = name
        self.dim = dim
        self.enabled = True
        self.set_gains(kp, kd)
        self.set_weight(weight)
        self._zeros = np.zeros(dim)  # the feed-forward of none (never written to)
        self._ref_vel = self._zeros
        self._ref_acc = self._zeros

    def set_gains(self, kp: ArrayLike, kd: ArrayLike | None = None) -> None:
        self.kp = _per_axis(f"{self.name}.kp", kp, self.dim)
        self.kd = 2.0 * np.sqrt(self.kp) if kd is None else _per_axis(f"{self.name}.kd", kd, self.dim)

    def set_weight(self, weight: ArrayLike) -> None:
        self.weights = _per_axis(f"{self.name}.weight", weight, self.dim)

    def _set_feedforward(self, vel: ArrayLike | None, acc: ArrayLike | None, check: bool = True) -> None:
        if check:
            self._ref_vel = self._vector("velocity", vel, self.dim)
            self._ref_acc = self._vector("acceleration", acc, self.dim)
        else:  # the planners' per-tick path: float arrays of the right shape, owned by the task from here
            self._ref_vel = self._zeros if vel is None else vel
            self._ref_acc = self._zeros if acc is None else acc

    def _vector(self, what: str, value: ArrayLike | None, dim: int) -> NDArray[np.float64]:
        if value is None:
            return np.zeros(dim)
        arr = np.array(value, dtype=float)
        if arr.shape != (dim,) or not np.isfinite(arr).all():
            raise ValueError(f"{self.name}: reference {what} must be finite with shape ({dim},), got {np.shape(value)}")
        return arr

    @abc.abstractmethod
    def error_terms(
        self, robot: G1WholeBodyModel
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(e, e_dot, J, drift)`` at the robot's current state (after ``robot.update``)."""

    def desired_acceleration(self, e: NDArray[np.float64], e_dot: NDArray[np.float64]) -> NDArray[np.float64]:
        """``a_des = a_ref + kp e + kd e_dot``."""
        return self._ref_acc + self.kp * e + self.kd * e_dot

    def compute(self, robot: G1WholeBodyModel) -> TaskTerm:
        """This task's QP term at the robot's current state."""
        e, e_dot, J, drift = self.error_terms(robot)
        return TaskTerm(self.name, J, self.desired_acceleration(e, e_dot) - drift, self.weights, e)

    def add_rows(self, core, robot: G1WholeBodyModel) -> None:
        """Add this task's rows to the compiled QP core (``controllers._wbc_qp.WbcQPCore``, after its
        ``clear_rows``): here the rows of :meth:`compute`; the CoM, frame, orientation and posture tasks have the
        core form them from the same inputs (the same formulas, in C++; tests/test_tick.py compares them)."""
        term = self.compute(robot)
        core.add_rows(term.J, term.rhs, term.weights)

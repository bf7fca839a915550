"""Pushes on the pelvis (not known to the controllers): a :class:`~g1_locomanip_env.config.PushSchedule`, e.g. the
push part of a :class:`~g1_locomanip_env.config.Perturbation` (pushes while the object is held), applied on a
:class:`~g1_locomanip_env.sim.G1Sim`."""

from __future__ import annotations

import math

import numpy as np

from g1_locomanip_env.config import Perturbation, PushSchedule
from g1_locomanip_env.sim import G1Sim

__all__ = ["PelvisPushes"]


class PelvisPushes:
    """Applies ``schedule`` (a :class:`PushSchedule`, or a :class:`Perturbation`'s pushes): :meth:`apply` before
    every physics step (or every env step: the schedule is in simulated time). A periodic schedule's first push
    comes a random fraction (0.5-1) of the period after its start (t = 0, or the grasp with ``while_held``);
    directions not given are drawn per push. ``log``: ``(onset s, direction deg)`` of every push so far."""

    def __init__(self, schedule: PushSchedule | Perturbation) -> None:
        self.schedule = schedule.pushes if isinstance(schedule, Perturbation) else schedule
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """A new episode; ``rng`` draws its push times and directions."""
        self._rng = rng
        self._until, self._next = -1.0, None
        self._onsets = list(self.schedule.times_s)
        self._direction = np.zeros(3)
        self.log: list[tuple[float, float]] = []

    def apply(self, sim: G1Sim) -> None:
        """Set the pelvis's applied force for the present time (zero between pushes, and while nothing is held
        under ``while_held``)."""
        p, d, t = self.schedule, sim.data, sim.time
        pelvis = sim.pelvis_body
        d.xfrc_applied[pelvis, :] = 0.0
        if p.force_n <= 0:
            return
        if p.while_held and not sim.grasp_active:
            self._next = None
            return
        if p.times_s:
            due = bool(self._onsets) and t >= self._onsets[0] - 1e-9
            if due:
                self._onsets.pop(0)
        else:
            if self._next is None:
                self._next = t + p.every_s * self._rng.uniform(0.5, 1.0)
            due = t >= self._next
        if due:
            angle = self._rng.uniform(0.0, 2.0 * np.pi)  # drawn always: the same stream either way
            if p.direction_deg is not None:
                angle = math.radians(p.direction_deg)
            self._direction = np.array([np.cos(angle), np.sin(angle), 0.0])
            self._until = t + p.duration_s
            if not p.times_s:
                self._next = t + p.every_s
            self.log.append((float(t), math.degrees(angle) % 360.0))
        if t < self._until:
            d.xfrc_applied[pelvis, 0:3] = p.force_n * self._direction

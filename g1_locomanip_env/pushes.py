"""Pushes on the pelvis while the object is held: the push part of a :class:`~g1_locomanip_env.config.Perturbation`
(not known to the controllers)."""

from __future__ import annotations

import math

import numpy as np

from g1_locomanip_env.config import Perturbation
from g1_locomanip_env.sim import G1Sim

__all__ = ["PelvisPushes"]


class PelvisPushes:
    """Horizontal pushes of ``perturbation.push_n`` for ``push_s`` every ``push_every_s`` while the grasp weld holds;
    the first one a random fraction (0.5-1) of the period after the weld engages; the direction
    ``push_direction_deg`` (world yaw) or drawn per push. :meth:`apply` before every physics step (or every env
    step: the schedule is in simulated time)."""

    def __init__(self, perturbation: Perturbation) -> None:
        self.perturbation = perturbation
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        """A new episode; ``rng`` draws its push times and directions."""
        self._rng = rng
        self._until, self._next = -1.0, None
        self._direction = np.zeros(3)

    def apply(self, sim: G1Sim) -> None:
        """Set the pelvis's applied force for the present time (zero between pushes and while nothing is held)."""
        p, d, t = self.perturbation, sim.data, sim.time
        pelvis = sim.pelvis_body
        d.xfrc_applied[pelvis, :] = 0.0
        if p.push_n <= 0:
            return
        if not sim.grasp_active:
            self._next = None
            return
        if self._next is None:
            self._next = t + p.push_every_s * self._rng.uniform(0.5, 1.0)
        if t >= self._next:
            angle = self._rng.uniform(0.0, 2.0 * np.pi)  # drawn always: the same stream either way
            if p.push_direction_deg is not None:
                angle = math.radians(p.push_direction_deg)
            self._direction = np.array([np.cos(angle), np.sin(angle), 0.0])
            self._until, self._next = t + p.push_s, t + p.push_every_s
        if t < self._until:
            d.xfrc_applied[pelvis, 0:3] = p.push_n * self._direction

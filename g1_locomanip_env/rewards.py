"""The env's reward: small pure term functions of the task status before and after a step
(:class:`~g1_locomanip_env.config.RewardConfig` holds the weights).

Stage terms are potential-based shaping: each is its weight times the step's change of the stage's progress
(:func:`progress`, each in [0, 1], a stage passed counting in full), so an episode's stage rewards add up to the
progress it made and lingering at a stage earns nothing. Then ``success`` (+, on the step it holds), ``fall`` and
``drop`` (-, likewise) and ``effort`` (-, the step's mean of mean((tau / tau_max)^2))."""

from __future__ import annotations

import math

from g1_locomanip_env.config import RewardConfig
from g1_locomanip_env.status import TaskStatus

__all__ = ["REWARD_TERMS", "STAGE_TERMS", "progress", "reward_terms"]

STAGE_TERMS: tuple[str, ...] = ("approach", "grasp", "lift", "carry", "place")
REWARD_TERMS: tuple[str, ...] = (*STAGE_TERMS, "success", "fall", "drop", "effort")


def progress(s: TaskStatus, rc: RewardConfig) -> dict[str, float]:
    """Each stage's progress in [0, 1] at status ``s``: the potential of the stage terms."""
    placed_after_lift = s.stage == 3
    if s.stage == 0:
        approach = 1.0 - math.tanh(s.grasp_distance_m / rc.approach_scale_m)
    else:
        approach = 1.0
    if placed_after_lift:
        carry = 1.0
    elif s.lifted:
        carry = 1.0 - math.tanh(s.placement_error_m / rc.carry_scale_m)
    else:
        carry = 0.0
    return {
        "approach": approach,
        "grasp": 1.0 if (s.held or placed_after_lift) else 0.0,
        "lift": 1.0 if placed_after_lift else min(max(s.lift_m / rc.lift_m, 0.0), 1.0),
        "carry": carry,
        "place": 1.0 if (s.placed and placed_after_lift) else 0.0,
    }


def reward_terms(before: TaskStatus, after: TaskStatus, effort: float, rc: RewardConfig) -> dict[str, float]:
    """The terms of the reward of a step that went from status ``before`` to ``after`` with ``effort`` (mean of
    mean((tau / tau_max)^2) over its ticks); the reward is their sum."""
    p0, p1 = progress(before, rc), progress(after, rc)
    terms = {name: getattr(rc, name) * (p1[name] - p0[name]) for name in STAGE_TERMS}
    return terms | {
        "success": rc.success if after.success else 0.0,
        "fall": -rc.fall if after.fallen else 0.0,
        "drop": -rc.drop if after.dropped else 0.0,
        "effort": -rc.effort * effort,
    }

"""The residual PPO policy of ``scripts/train_residual.py``: stable-baselines3's ``ActorCriticPolicy`` whose action
mean has a fixed gain per channel (``action_gain``).

Why: Adam moves every weight by about its learning rate whatever the gradient's size, so every channel's mean moves
at the same rate in action units. PPO's trust region (the KL between the old and the new policy, which stops an
update at ``target_kl``) charges a mean shift by ``(shift / std)^2``. The recipe's channels start with noise of very
different std (the hand's 0.135, the CoM's and walking goal's 0.018), so the same shift of a small channel's mean
costs ~56x the KL of a hand channel's, and the small channels spend the update's budget. With the gain of each
channel at its initial std over the largest (``gains_from_log_std``), every channel's mean moves at the same rate
relative to its own noise: the same policy at the start (a zero mean, the same noise), a different parametrisation
for the optimiser. A gain of 1 on every channel is the plain ``MlpPolicy`` exactly.

Saved in ``model.zip`` with its ``policy_kwargs`` (``action_gain``), so ``PPO.load`` rebuilds it; this module
imports stable-baselines3 and torch.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from stable_baselines3.common.policies import ActorCriticPolicy


class GainedLinear(torch.nn.Linear):
    """``torch.nn.Linear`` whose output channel i is multiplied by the fixed ``gain[i]`` (a buffer, not learned)."""

    def __init__(self, in_features: int, out_features: int, gain: list[float]) -> None:
        super().__init__(in_features, out_features)
        if len(gain) != out_features:
            raise ValueError(f"action_gain must have one entry per action ({out_features}), got {len(gain)}")
        self.register_buffer("gain", torch.tensor(gain, dtype=torch.float32), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x) * self.gain


def gains_from_log_std(log_std: list[float]) -> list[float]:
    """Each channel's gain: its initial std over the largest channel's (so the largest has gain 1)."""
    top = max(log_std)
    return [math.exp(s - top) for s in log_std]


class ResidualActorCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` with ``action_gain`` (one positive finite number per action) on the action mean."""

    def __init__(self, *args: Any, action_gain: list[float], **kwargs: Any) -> None:
        gain = [float(g) for g in action_gain]
        if not all(math.isfinite(g) and g > 0 for g in gain):
            raise ValueError(f"action_gain must be finite and > 0, got {action_gain}")
        self.action_gain = gain
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        plain = self.action_net
        gained = GainedLinear(plain.in_features, plain.out_features, self.action_gain)
        gained.load_state_dict(plain.state_dict())  # the same (orthogonal) initial weights: no random draw here
        self.action_net = gained
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return super()._get_constructor_parameters() | {"action_gain": self.action_gain}

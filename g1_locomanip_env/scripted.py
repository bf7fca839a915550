"""``ScriptedExpert``: the privileged scripted expert (state machine + gait + whole-body QP) as a policy, in every
action mode of ``G1LocoManip-v0``.

``expert = ScriptedExpert(env); action = expert.act(obs, info)``. It reads the simulator (privileged), not ``obs``:

* residual mode: the zero action (the env runs the expert itself; a zero residual is the expert exactly);
* task mode: the state machine's command encoded as a task action (hand target, walking velocity, grasp), from
  the env's observing state machine at the present state; with ``goals=True`` the hand's target is the end of its
  present path segment instead of the timed sample along it (the info's ``expert_goal_action``: what behaviour
  cloning learns; task mode only);
* torque mode: its own expert (state machine + gait + QP) ticked at the present state; the action is its torques
  (normalised) and its weld. The torque is then held for the whole env step, so this is the expert's closed loop
  only with ``control_dt`` equal to the 2 ms physics step; at 50 Hz it is a 50 Hz torque policy (it still
  completed the nominal task in ``scripts/benchmark_env.py``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from g1_locomanip_env.env import G1LocoManipEnv
from g1_locomanip_env.expert import LocoManipExpert

__all__ = ["ScriptedExpert"]


class ScriptedExpert:
    """The scripted expert as a policy of ``env`` (a ``G1LocoManip`` env, wrapped or not); see the module docstring."""

    def __init__(self, env: gym.Env, goals: bool = False) -> None:
        base = env.unwrapped
        if not isinstance(base, G1LocoManipEnv):
            raise ValueError(f"ScriptedExpert needs a G1LocoManip env, got {type(base).__name__}")
        if goals and base.action_mode != "task":
            raise ValueError(f"the expert's goal commands are task actions: goals=True needs action_mode 'task', "
                             f"got {base.action_mode!r}")
        self.env, self.goals = base, goals
        self._torque_expert: LocoManipExpert | None = None
        self._episode = -1  # the sim's reset count the torque-mode expert belongs to

    def act(self, obs: NDArray[np.float32] | None = None, info: dict[str, Any] | None = None) -> NDArray[np.float32]:
        env = self.env
        mode = env.action_mode
        if mode == "residual":
            return np.zeros(env.action_space.shape, dtype=np.float32)
        if mode == "task":
            return env.expert_task_action(goal=self.goals)
        return self._torque_action()

    def _torque_action(self) -> NDArray[np.float32]:
        sim = self.env.sim
        if self._torque_expert is None or self._episode != sim.reset_count:  # a new episode
            self._torque_expert = LocoManipExpert(sim, fsm_config=self.env.fsm_config)
            self._episode = sim.reset_count
        sol = self._torque_expert.tick()
        grasp = 1.0 if sim.grasp_active else -1.0
        return np.concatenate([sol.tau / sim.bridge.tau_limit, [grasp]]).astype(np.float32)

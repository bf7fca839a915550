"""Gymnasium environment of the Unitree G1 23-DOF doing loco-manipulation in MuJoCo.

Importing the package registers ``G1LocoManip-v0`` and its perturbed variants (:data:`TASKS`: ``-Heavy-v0``,
``-Push-v0``, ``-Slippery-v0``, ``-Hard-v0``). Modules, bottom up (none imports one above it; tested):
``config -> scene -> bridge -> sim -> measure / grasp / status / wbc_loop / video / viewer -> expert -> layers ->
observation / rewards / pushes -> env -> scripted -> bc -> rl / rollout / policies / parallel / cli / rllib ->
evaluation / demos / training / sweep``; ``scenarios`` run the controllers and the expert on a :class:`G1Sim`,
below the env (``progress``: their progress bar).

Off-screen rendering needs an OpenGL backend chosen before MuJoCo is imported: with no display, ``MUJOCO_GL``
defaults to ``egl`` here (set it yourself to override).
"""

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from dataclasses import asdict  # noqa: E402

import gymnasium  # noqa: E402

from g1_locomanip_env.config import (  # noqa: E402
    NOMINAL_TASK,
    TASKS,
    Perturbation,
    RewardConfig,
    SceneConfig,
    SceneRandomization,
    SimConfig,
    StandPose,
    TableConfig,
    TaskCriteria,
)
from g1_locomanip_env.env import ACTION_MODES, G1LocoManipEnv  # noqa: E402
from g1_locomanip_env.governor import GovernorConfig  # noqa: E402
from g1_locomanip_env.layers import ResidualScales, TaskRanges  # noqa: E402
from g1_locomanip_env.scripted import ScriptedExpert  # noqa: E402
from g1_locomanip_env.sim import G1Sim  # noqa: E402
from g1_locomanip_env.status import TaskStatus  # noqa: E402

__all__ = [
    "ACTION_MODES",
    "ENV_ID",
    "G1LocoManipEnv",
    "G1Sim",
    "GovernorConfig",
    "Perturbation",
    "ResidualScales",
    "RewardConfig",
    "SceneConfig",
    "SceneRandomization",
    "ScriptedExpert",
    "SimConfig",
    "StandPose",
    "TASKS",
    "TableConfig",
    "TaskCriteria",
    "TaskRanges",
    "TaskStatus",
]

ENV_ID = NOMINAL_TASK
#: 60 s of simulated time at the default 50 Hz policy rate.
MAX_EPISODE_STEPS = 3000

# The tasks: G1LocoManip-v0 and its perturbed variants (config.TASKS). A variant's perturbation is a registered
# kwarg, as a dict of its fields so that the spec serialises (Minari stores it); a `perturbation=` given to
# gym.make replaces it.
for _task_id, _perturbation in TASKS.items():
    if _task_id not in gymnasium.registry:
        gymnasium.register(
            id=_task_id, entry_point="g1_locomanip_env.env:G1LocoManipEnv", max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"perturbation": asdict(_perturbation)} if _perturbation.active else {},
        )

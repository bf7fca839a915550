"""The policies :func:`~g1_locomanip_env.rollout.rollout` runs, named by a picklable :class:`PolicySpec`.

    spec = policy_spec("expert")                       # or "zero", "random", or a model zip / run directory
    policy = make_policy(spec)                         # reset(env, seed), act(obs, info)

* ``expert``: :class:`~g1_locomanip_env.ScriptedExpert` (in residual mode the zero residual: the env runs the
  expert itself); ``expert_goal`` (task mode only): the expert commanding the ends of its hand path segments
  (``ScriptedExpert(goals=True)``: behaviour cloning's labels);
* ``zero``: the zero action (in task mode: the hand commanded to the centre of its box, no walking, no grasp);
* ``random``: uniform actions in [-1, 1], from a generator seeded by the episode's seed;
* the stress policies (``scripts/stress_actions.py``; :data:`STRESS_POLICIES`, seeded by the episode's seed):
  ``bangbang`` (every channel at -1 or +1, all switching every ``switch_every`` steps), ``ou``
  (Ornstein-Uhlenbeck noise of stationary std ``sigma`` and rate ``theta``), ``noise`` (the expert plus Gaussian
  noise of ``std``);
* ``model``: a stable-baselines3 model saved by ``scripts/train_residual.py`` (``model.zip``, a checkpoint
  ``*_N_steps.zip``, or the run directory holding ``model.zip``), PPO or SAC (:func:`detect_algo` reads it from
  the zip), acting deterministically (the mean of its action distribution; ``stochastic``: a sample of it, as in
  training) on observations normalised by the ``VecNormalize`` statistics saved next to it
  (:func:`vecnormalize_for`), as in training;
* ``rllib``: an RLlib checkpoint (:mod:`g1_locomanip_env.rllib`);
* ``bc``: a behaviour-cloned task-mode policy, ``bc_policy.pt`` written by ``scripts/train_bc.py`` (or the
  directory holding it; :mod:`g1_locomanip_env.bc`).

torch and stable-baselines3 are imported only when a model is loaded.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from controllers.robot_description import NUM_ACTUATED
from g1_locomanip_env.layers import RESIDUAL_ACTIONS, TASK_ACTIONS
from g1_locomanip_env.observation import OBS_LAYOUT
from g1_locomanip_env.rollout import Policy
from g1_locomanip_env.scripted import ScriptedExpert

__all__ = [
    "ALGOS",
    "BUILTIN_POLICIES",
    "STRESS_POLICIES",
    "PolicySpec",
    "bc_spec",
    "detect_algo",
    "is_bc_policy",
    "is_rllib_checkpoint",
    "load_model",
    "load_vecnormalize",
    "make_policy",
    "model_spec",
    "policy_spec",
    "resolve_policy",
    "rllib_spec",
    "vecnormalize_for",
]

BUILTIN_POLICIES = ("expert", "expert_goal", "zero", "random")
#: the stress-test policies (``scripts/stress_actions.py``) and their parameters with defaults
STRESS_POLICIES: dict[str, dict[str, float]] = {
    "bangbang": {"switch_every": 5},
    "ou": {"theta": 2.0, "sigma": 0.5},
    "noise": {"std": 0.3},
}
ALGOS = ("ppo", "sac")
_KINDS = (*BUILTIN_POLICIES, *STRESS_POLICIES, "model", "rllib", "bc")
#: the env's action size in each action mode and its observation size, which a model must match
_ACTION_SIZE = {"residual": len(RESIDUAL_ACTIONS), "task": len(TASK_ACTIONS), "torque": NUM_ACTUATED + 1}
_OBS_SIZE = sum(size for size, _ in OBS_LAYOUT.values())


@dataclass(frozen=True, kw_only=True)
class PolicySpec:
    """A policy by name (picklable: what a worker process is sent). ``kind`` is one of ``expert``, ``zero``,
    ``random``, ``model``, ``rllib``; a model has its zip ``path``, ``algo`` (``ppo`` / ``sac``) and the
    ``vecnormalize`` statistics file (or None: observations are not normalised); an ``rllib`` policy has the
    ``path`` of an RLlib checkpoint (:mod:`g1_locomanip_env.rllib`)."""

    kind: str
    path: str | None = None
    algo: str | None = None
    vecnormalize: str | None = None
    #: a stress policy's parameters (:data:`STRESS_POLICIES`), as ``(name, value)`` pairs; missing ones: defaults
    params: tuple[tuple[str, float], ...] = ()
    #: a model acts by sampling its action distribution (seeded by the episode's seed; gSDE's noise drawn anew every
    #: ``sde_sample_freq`` steps of the episode, as in training) instead of acting at its mean
    stochastic: bool = False

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"PolicySpec.kind must be one of {list(_KINDS)}, got {self.kind!r}")
        allowed = STRESS_POLICIES.get(self.kind, {})
        unknown = [name for name, _ in self.params if name not in allowed]
        if unknown:
            raise ValueError(f"a {self.kind!r} PolicySpec takes the parameters {list(allowed)}, got {unknown}")
        p = self.param_values
        if self.kind == "bangbang" and not (float(p["switch_every"]).is_integer() and p["switch_every"] >= 1):
            raise ValueError(f"bangbang switch_every must be an integer >= 1, got {p['switch_every']}")
        if self.kind == "ou" and not (p["theta"] > 0 and p["sigma"] >= 0):
            raise ValueError(f"ou needs theta > 0 and sigma >= 0, got {p['theta']}, {p['sigma']}")
        if self.kind == "noise" and not p["std"] >= 0:
            raise ValueError(f"noise std must be >= 0, got {p['std']}")
        if self.stochastic and self.kind != "model":
            raise ValueError(f"stochastic is for a stable-baselines3 model; a {self.kind!r} policy acts as it is")
        if self.kind == "model":
            if self.path is None or self.algo not in ALGOS:
                raise ValueError(f"a model PolicySpec needs a path and an algo in {list(ALGOS)}, got path "
                                 f"{self.path!r}, algo {self.algo!r}")
        elif self.kind in ("rllib", "bc"):
            if self.path is None or (self.algo, self.vecnormalize) != (None, None):
                raise ValueError(f"an {self.kind} PolicySpec needs a path and takes no algo or vecnormalize, got "
                                 f"path {self.path!r}, algo {self.algo!r}, vecnormalize {self.vecnormalize!r}")
        elif (self.path, self.algo, self.vecnormalize) != (None, None, None):
            raise ValueError(f"a {self.kind!r} PolicySpec takes no path, algo or vecnormalize")

    @property
    def param_values(self) -> dict[str, float]:
        """The stress policy's parameters, defaults filled in."""
        return STRESS_POLICIES.get(self.kind, {}) | dict(self.params)

    @property
    def label(self) -> str:
        """A name for tables: the kind, with the parameters given."""
        return self.kind + "".join(f" {name}={value:g}" for name, value in self.params) + (
            " (stochastic)" if self.stochastic else "")


# ---------------------------------------------------------------------------------------------------- the policies
class _Expert:
    def reset(self, env: gym.Env, seed: int) -> None:
        self._expert = ScriptedExpert(env)

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        return self._expert.act(obs, info)


class _ExpertGoal(_Expert):
    def reset(self, env: gym.Env, seed: int) -> None:
        self._expert = ScriptedExpert(env, goals=True)


class _Zero:
    def reset(self, env: gym.Env, seed: int) -> None:
        self._shape = env.action_space.shape

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        return np.zeros(self._shape, dtype=np.float32)


class _Random:
    def reset(self, env: gym.Env, seed: int) -> None:
        self._shape = env.action_space.shape
        self._rng = np.random.default_rng(seed)

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        return self._rng.uniform(-1.0, 1.0, self._shape).astype(np.float32)


class _BangBang:
    """Every channel at -1 or +1 (random signs per episode), all switching every ``switch_every`` steps."""

    def __init__(self, switch_every: float) -> None:
        self.k = int(switch_every)

    def reset(self, env: gym.Env, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self._sign = rng.choice([-1.0, 1.0], size=env.action_space.shape).astype(np.float32)
        self._steps = 0

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        if self._steps and self._steps % self.k == 0:
            self._sign = -self._sign
        self._steps += 1
        return self._sign.copy()


class _OrnsteinUhlenbeck:
    """Ornstein-Uhlenbeck noise per channel: ``dx = -theta x dt + sigma sqrt(2 theta) dW`` (stationary std
    ``sigma``, correlation time 1 / theta), at the env's control period, clipped to [-1, 1]."""

    def __init__(self, theta: float, sigma: float) -> None:
        self.theta, self.sigma = theta, sigma

    def reset(self, env: gym.Env, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._dt = float(env.unwrapped.control_dt)
        self._x = np.zeros(env.action_space.shape)

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        decay = np.exp(-self.theta * self._dt)  # exact discretisation
        self._x = decay * self._x + self.sigma * np.sqrt(1.0 - decay**2) * self._rng.standard_normal(self._x.shape)
        return np.clip(self._x, -1.0, 1.0).astype(np.float32)


class _NoisyExpert:
    """The scripted expert's action plus Gaussian noise of ``std`` on every channel, clipped to [-1, 1]."""

    def __init__(self, std: float) -> None:
        self.std = std

    def reset(self, env: gym.Env, seed: int) -> None:
        self._expert = ScriptedExpert(env)
        self._rng = np.random.default_rng(seed)

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        a = self._expert.act(obs, info)
        return np.clip(a + self.std * self._rng.standard_normal(a.shape), -1.0, 1.0).astype(np.float32)


class _Model:
    """A stable-baselines3 model on normalised observations (``VecNormalize``, frozen): at the mean of its action
    distribution, or (``spec.stochastic``) sampling it from torch's generator seeded by the episode's seed, with
    gSDE's noise drawn at the episode's start and every ``sde_sample_freq`` steps (as in training); clipped to the
    action box either way."""

    def __init__(self, spec: PolicySpec) -> None:
        self.model = load_model(spec.path, spec.algo)
        self.vn = load_vecnormalize(spec.vecnormalize)
        self.stochastic = spec.stochastic
        sde = getattr(self.model, "use_sde", False)
        self._sde_every = int(getattr(self.model, "sde_sample_freq", -1)) if sde else -1
        self._sde = sde
        self._steps = 0

    def reset(self, env: gym.Env, seed: int) -> None:
        self._steps = 0
        if self.stochastic:
            import torch

            torch.manual_seed(seed)
            if self._sde:
                self.model.policy.reset_noise(1)

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        if self.vn is not None:
            obs = self.vn.normalize_obs(obs)
        if self.stochastic and self._sde_every > 0 and self._steps > 0 and self._steps % self._sde_every == 0:
            self.model.policy.reset_noise(1)
        self._steps += 1
        action, _ = self.model.predict(obs, deterministic=not self.stochastic)
        return np.asarray(action, dtype=np.float32)


class _RllibModule:
    """An RLlib checkpoint's policy module, deterministic (the Gaussian's mean, clipped to the action box)."""

    def __init__(self, spec: PolicySpec) -> None:
        from g1_locomanip_env.rllib import load_rl_module

        self.module = load_rl_module(spec.path)

    def reset(self, env: gym.Env, seed: int) -> None:
        self._low, self._high = env.action_space.low, env.action_space.high

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        from g1_locomanip_env.rllib import act_deterministic

        return act_deterministic(self.module, obs, self._low, self._high)


class _BehaviourCloned:
    """A BC policy file (task mode), deterministic."""

    def __init__(self, spec: PolicySpec) -> None:
        from g1_locomanip_env.bc import BCPolicy

        self.policy = BCPolicy.load(spec.path)

    def reset(self, env: gym.Env, seed: int) -> None:
        pass

    def act(self, obs: NDArray[np.float32], info: dict[str, Any]) -> NDArray[np.float32]:
        return self.policy.act_batch(obs[None])[0]


def make_policy(spec: PolicySpec) -> Policy:
    """The policy of ``spec`` (a model is loaded here: keep the policy to act in many episodes)."""
    if spec.kind == "model":
        return _Model(spec)
    if spec.kind == "bc":
        return _BehaviourCloned(spec)
    if spec.kind == "rllib":
        return _RllibModule(spec)
    if spec.kind in STRESS_POLICIES:
        cls = {"bangbang": _BangBang, "ou": _OrnsteinUhlenbeck, "noise": _NoisyExpert}[spec.kind]
        return cls(**spec.param_values)
    return {"expert": _Expert, "expert_goal": _ExpertGoal, "zero": _Zero, "random": _Random}[spec.kind]()


# ---------------------------------------------------------------------------------------------------- models
def resolve_policy(text: str) -> str:
    """``expert`` / ``zero`` / ``random``, the path of the model zip ``text`` names (the zip itself, ``text`` +
    ``.zip``, or ``text/model.zip``), an RLlib checkpoint directory (``text`` or ``text/checkpoint``, as
    scripts/train_rllib.py writes), or a BC policy file (``*.pt``, or ``text/bc_policy.pt``). ``ValueError`` if it
    is none of them."""
    if text in BUILTIN_POLICIES:
        return text
    path = Path(text)
    for candidate in (path, path / "bc_policy.pt"):
        if is_bc_policy(candidate):
            return str(candidate)
    for candidate in (path, path / "checkpoint"):
        if is_rllib_checkpoint(candidate):
            return str(candidate)
    for candidate in (path, path.with_name(path.name + ".zip"), path / "model.zip"):
        if candidate.is_file() and candidate.suffix == ".zip":
            return str(candidate)
    raise ValueError(
        f"{text!r} is neither one of {', '.join(BUILTIN_POLICIES)} nor a model zip (or a directory holding model.zip) "
        "nor an RLlib checkpoint nor a BC policy (bc_policy.pt)"
    )


def vecnormalize_for(model_path: str | Path) -> Path | None:
    """The ``VecNormalize`` statistics saved next to a model: ``vecnormalize.pkl`` beside ``model.zip``, or
    ``<prefix>_vecnormalize_<N>_steps.pkl`` beside a ``CheckpointCallback`` checkpoint ``<prefix>_<N>_steps.zip``."""
    path = Path(model_path)
    stem = path.stem
    candidates = []
    if stem.endswith("_steps"):
        prefix, _, rest = stem[: -len("_steps")].rpartition("_")
        if prefix and rest.isdigit():
            candidates.append(path.with_name(f"{prefix}_vecnormalize_{rest}_steps.pkl"))
    candidates.append(path.with_name("vecnormalize.pkl"))
    return next((c for c in candidates if c.is_file()), None)


def detect_algo(model_path: str | Path) -> str:
    """``"ppo"`` or ``"sac"`` from a stable-baselines3 zip (its policy class and hyperparameters)."""
    try:
        with zipfile.ZipFile(model_path) as zf:
            data = json.loads(zf.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise ValueError(f"{model_path}: not a stable-baselines3 model zip ({exc})") from exc
    module = str(data.get("policy_class", {}).get("__module__", ""))
    if ".sac." in module or "ent_coef_optimizer" in data or "target_entropy" in data:
        return "sac"
    if ".ppo." in module or "n_steps" in data or "clip_range" in data:
        return "ppo"
    raise ValueError(f"{model_path}: cannot tell PPO from SAC (policy class {module!r}); pass --algo")


def load_model(model_path: str | Path, algo: str) -> Any:
    """The stable-baselines3 ``PPO`` / ``SAC`` model saved at ``model_path``, on the CPU (torch: one thread)."""
    import torch
    from stable_baselines3 import PPO, SAC

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    torch.set_num_threads(1)
    return {"ppo": PPO, "sac": SAC}[algo].load(model_path, device="cpu")


def load_vecnormalize(path: str | Path | None) -> Any:
    """The saved ``VecNormalize`` (without its venv), frozen: only ``normalize_obs`` is used. None: None."""
    if path is None:
        return None
    with open(path, "rb") as f:
        vn = pickle.load(f)
    vn.training = False
    vn.norm_reward = False
    return vn


def model_spec(path: str, action_mode: str, algo: str = "auto", stochastic: bool = False) -> PolicySpec:
    """The :class:`PolicySpec` of the model zip ``path``, checked: it loads (``algo`` ``"auto"``: read from the
    zip) and acts in ``action_mode``'s action space from the env's observations (``stochastic``: sampling its
    action distribution, :class:`PolicySpec`). ``ValueError`` otherwise."""
    if action_mode not in _ACTION_SIZE:
        raise ValueError(f"action_mode must be one of {list(_ACTION_SIZE)}, got {action_mode!r}")
    try:
        algo = detect_algo(path) if algo == "auto" else algo
        model = load_model(path, algo)
    except (ValueError, KeyError, RuntimeError, zipfile.BadZipFile) as exc:
        raise ValueError(f"cannot load it ({exc})") from exc
    expected = _ACTION_SIZE[action_mode]
    if model.action_space.shape != (expected,) or model.observation_space.shape != (_OBS_SIZE,):
        raise ValueError(f"the model acts in {model.action_space.shape} from {model.observation_space.shape}; "
                         f"the env in {action_mode!r} mode needs ({expected},) from ({_OBS_SIZE},) "
                         "(see --action-mode)")
    vn = vecnormalize_for(path)
    return PolicySpec(kind="model", path=path, algo=algo, vecnormalize=str(vn) if vn else None, stochastic=stochastic)


def rllib_spec(path: str, action_mode: str) -> PolicySpec:
    """The :class:`PolicySpec` of the RLlib checkpoint ``path``, checked: RLlib is installed, the policy module
    loads and acts in ``action_mode``'s action space from the env's observations. ``ValueError`` otherwise."""
    if action_mode not in _ACTION_SIZE:
        raise ValueError(f"action_mode must be one of {list(_ACTION_SIZE)}, got {action_mode!r}")
    try:
        from g1_locomanip_env.rllib import load_rl_module

        module = load_rl_module(path)
    except ImportError as exc:
        raise ValueError(f"an RLlib checkpoint needs RLlib: pip install -e '.[rllib]' ({exc})") from exc
    except Exception as exc:  # RLlib's own errors on a damaged or foreign checkpoint
        raise ValueError(f"cannot load its policy module ({exc})") from exc
    expected = _ACTION_SIZE[action_mode]
    act, obs = getattr(module, "action_space", None), getattr(module, "observation_space", None)
    if act is None or obs is None or act.shape != (expected,) or obs.shape != (_OBS_SIZE,):
        raise ValueError(f"the policy acts in {getattr(act, 'shape', None)} from {getattr(obs, 'shape', None)}; "
                         f"the env in {action_mode!r} mode needs ({expected},) from ({_OBS_SIZE},)")
    return PolicySpec(kind="rllib", path=path)


def bc_spec(path: str, action_mode: str) -> PolicySpec:
    """The :class:`PolicySpec` of the BC policy file ``path``, checked: it loads, and ``action_mode`` is the task
    mode it acts in. ``ValueError`` otherwise."""
    from g1_locomanip_env.bc import BCPolicy

    policy = BCPolicy.load(path)
    if action_mode != policy.meta["action_mode"]:
        raise ValueError(f"a BC policy acts in {policy.meta['action_mode']!r} mode; pass --action-mode "
                         f"{policy.meta['action_mode']} (got {action_mode!r})")
    return PolicySpec(kind="bc", path=str(path))


def is_bc_policy(path: str | Path) -> bool:
    """A BC policy file, told by its suffix (``*.pt``)."""
    return Path(path).is_file() and Path(path).suffix == ".pt"


def is_rllib_checkpoint(path: str | Path) -> bool:
    """An RLlib algorithm (or module) checkpoint directory, told by its files alone (RLlib is not imported)."""
    path = Path(path)
    return path.is_dir() and ((path / "rllib_checkpoint.json").is_file() or (path / "learner_group").is_dir())


def policy_spec(name: str, action_mode: str = "residual", algo: str = "auto") -> PolicySpec:
    """The :class:`PolicySpec` of a name :func:`resolve_policy` accepts (a model is loaded and checked)."""
    name = resolve_policy(name)
    if name == "expert_goal" and action_mode != "task":
        raise ValueError(f"expert_goal acts in task mode (--action-mode task), not {action_mode!r}")
    if name in BUILTIN_POLICIES:
        return PolicySpec(kind=name)
    if is_rllib_checkpoint(Path(name)):
        return rllib_spec(name, action_mode)
    if is_bc_policy(name):
        return bc_spec(name, action_mode)
    return model_spec(name, action_mode, algo)

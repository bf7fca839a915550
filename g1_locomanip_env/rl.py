"""What the RL scripts (``scripts/train_residual.py``, ``scripts/evaluate.py``) share: the perturbation flags and
a picklable env factory.

* :func:`add_perturbation_args` / :func:`perturbation_from_args`: ``--object-mass KG``, ``--push-newtons N``,
  ``--push-every S``, ``--push-seconds S``, ``--push-direction DEG``, ``--friction-scale K`` ->
  :class:`~g1_locomanip_env.Perturbation` (bad values are argparse errors naming the flag).
* :func:`make_env`: an :class:`EnvFactory` (a picklable callable, for ``SubprocVecEnv`` / ``AsyncVectorEnv`` /
  process pools) that builds ``G1LocoManip-v0`` with scene randomisation, wrapped in :class:`SceneSeeds` (which
  scene each episode gets), :class:`SuccessInfo` (``info["is_success"]``, what stable-baselines3's loggers and
  ``EvalCallback`` count) and, optionally, stable-baselines3's ``Monitor`` (episode return and length).

Scene seeds (:class:`SceneSeeds`): with ``randomize_scene`` the env draws its scene from the seed passed to
``reset`` and keeps the previous scene on a ``reset()`` without one, which is what vectorised envs do on every
auto-reset. The wrapper gives every episode its own seed: in ``"consecutive"`` mode (evaluation) episode k after
``reset(seed=s)`` gets ``s + k``, the convention of ``scripts/evaluate.py``; in ``"random"`` mode (training) the
seeds are drawn from a stream seeded by ``s``, all in ``[TRAIN_SEED_LOW, 2**31)``, so training never sees the
small seeds evaluation uses (0 is the nominal scene). The episode's seed is ``info["scene_seed"]`` after reset.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field, fields
from typing import Any

import gymnasium as gym
import numpy as np

from g1_locomanip_env.config import Perturbation

__all__ = [
    "TRAIN_SEED_LOW",
    "EnvFactory",
    "SceneSeeds",
    "SuccessInfo",
    "add_perturbation_args",
    "make_env",
    "perturbation_dict",
    "perturbation_from_args",
]

#: Training scene seeds are drawn from ``[TRAIN_SEED_LOW, 2**31)``; evaluation uses small seeds.
TRAIN_SEED_LOW = 1_000_000
SEED_MODES = ("consecutive", "random")

_DEFAULT = Perturbation()


def _number(text: str, *, positive: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise argparse.ArgumentTypeError(f"must be a finite number {'> 0' if positive else '>= 0'}, got {text!r}")
    return value


def _positive(text: str) -> float:
    return _number(text, positive=True)


def _non_negative(text: str) -> float:
    return _number(text, positive=False)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


#: ``--perturb`` presets: the perturbed tasks by name (field -> value of :class:`Perturbation`).
PERTURB_PRESETS: dict[str, dict[str, float]] = {
    "heavy": {"object_mass_kg": 1.2},  # the README's residual-RL task: the expert's lift times out in ~half
    "push": {"push_n": 30.0},
    "slippery": {"friction_scale": 0.5},
}


def _presets(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in PERTURB_PRESETS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(f"unknown perturbation {unknown or text!r}; valid: {list(PERTURB_PRESETS)}")
    return names


def add_perturbation_args(parser: argparse.ArgumentParser) -> None:
    """The :class:`Perturbation` flags (defaults: no perturbation)."""
    group = parser.add_argument_group("perturbation (applied on every reset, on top of the episode's scene)")
    presets = ", ".join(f"{k} {v}" for k, v in PERTURB_PRESETS.items())
    group.add_argument("--perturb", type=_presets, default=[], metavar="NAME[,NAME]",
                       help=f"named perturbations, combined: {presets}; the flags below override them")
    group.add_argument("--object-mass", type=_positive, default=None, metavar="KG",
                       help="object mass in kg, replacing the scene's (default: the scene's, 0.5 kg nominal)")
    group.add_argument("--push-newtons", type=_non_negative, default=_DEFAULT.push_n, metavar="N",
                       help="horizontal pushes on the pelvis while the object is held, this strong "
                            f"(default {_DEFAULT.push_n:g}: none)")
    group.add_argument("--push-every", type=_positive, default=_DEFAULT.push_every_s, metavar="S",
                       help=f"seconds between pushes (default {_DEFAULT.push_every_s:g})")
    group.add_argument("--push-seconds", type=_positive, default=_DEFAULT.push_s, metavar="S",
                       help=f"duration of each push (default {_DEFAULT.push_s:g})")
    group.add_argument("--push-direction", type=_finite, default=None, metavar="DEG",
                       help="push direction, world yaw in degrees (default: drawn per push from the reset seed)")
    group.add_argument("--friction-scale", type=_positive, default=_DEFAULT.friction_scale, metavar="K",
                       help="scale floor, table and object friction (default 1)")


def add_residual_args(parser: argparse.ArgumentParser) -> None:
    """Flags of the residual action's scales (:class:`ResidualScales`: what an action of 1 means; 0 switches a
    part of the residual off). A trained policy is evaluated with the scales it was trained with."""
    from g1_locomanip_env.layers import ResidualScales

    d = ResidualScales()
    group = parser.add_argument_group("residual action scales (residual mode)")
    group.add_argument("--residual-hand-m", type=_non_negative, default=d.hand_m, metavar="M",
                       help=f"hand target shift per unit action (default {d.hand_m})")
    group.add_argument("--residual-com-m", type=_non_negative, default=d.com_m, metavar="M",
                       help=f"CoM target shift per unit action (default {d.com_m})")
    group.add_argument("--residual-walk-mps", type=_non_negative, default=d.walk_mps, metavar="MPS",
                       help=f"walking goal speed per unit action (default {d.walk_mps})")
    group.add_argument("--residual-turn-rps", type=_non_negative, default=d.turn_rps, metavar="RPS",
                       help=f"walking goal turn rate per unit action (default {d.turn_rps})")


def residual_scales_from_args(args: argparse.Namespace):
    from g1_locomanip_env.layers import ResidualScales

    return ResidualScales(hand_m=args.residual_hand_m, com_m=args.residual_com_m, walk_mps=args.residual_walk_mps,
                          turn_rps=args.residual_turn_rps)


def perturbation_from_args(args: argparse.Namespace) -> Perturbation:
    """The :class:`Perturbation` of the flags added by :func:`add_perturbation_args` (presets of ``--perturb``
    first, then every flag not left at its default)."""
    values: dict[str, Any] = {}
    for name in getattr(args, "perturb", []):
        values.update(PERTURB_PRESETS[name])
    flags = {
        "object_mass_kg": args.object_mass,
        "push_n": float(args.push_newtons),
        "push_s": float(args.push_seconds),
        "push_every_s": float(args.push_every),
        "push_direction_deg": args.push_direction,
        "friction_scale": float(args.friction_scale),
    }
    for field_name, value in flags.items():
        if value != getattr(_DEFAULT, field_name):
            values[field_name] = value
    return Perturbation(**values)


def perturbation_dict(p: Perturbation) -> dict[str, Any]:
    """JSON-ready fields of a :class:`Perturbation`."""
    return {f.name: getattr(p, f.name) for f in fields(p)}


class SceneSeeds(gym.Wrapper):
    """Gives every episode its own scene seed (module docstring): ``mode`` ``"consecutive"`` or ``"random"``;
    ``seed`` starts the sequence when the first reset has none (None: fresh OS entropy)."""

    def __init__(self, env: gym.Env, mode: str = "consecutive", seed: int | None = None) -> None:
        if mode not in SEED_MODES:
            raise ValueError(f"SceneSeeds mode must be one of {list(SEED_MODES)}, got {mode!r}")
        super().__init__(env)
        self.mode = mode
        self._default_seed = seed
        self._next: int | None = None
        self._stream: np.random.Generator | None = None

    def _start(self, seed: int | None) -> None:
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0] >> 1)
        self._next = int(seed)
        self._stream = np.random.default_rng(int(seed))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None or self._next is None:
            self._start(seed if seed is not None else self._default_seed)
        if self.mode == "consecutive":
            scene_seed = self._next
            self._next += 1
        else:
            scene_seed = int(self._stream.integers(TRAIN_SEED_LOW, 2**31))
        obs, info = self.env.reset(seed=scene_seed, options=options)
        info["scene_seed"] = scene_seed
        return obs, info


class SuccessInfo(gym.Wrapper):
    """``info["is_success"] = info["success"]``: the key stable-baselines3 counts for ``rollout/success_rate`` and
    ``EvalCallback``'s success rate."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["is_success"] = bool(info["success"])
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True)
class EnvFactory:
    """Builds one wrapped ``G1LocoManip-v0`` (see :func:`make_env`); picklable."""

    action_mode: str = "residual"
    perturbation: Perturbation | None = None
    seed: int | None = None
    randomize_scene: bool = True
    seeds: str = "consecutive"
    max_episode_steps: int | None = None
    monitor: bool = True
    kwargs: dict[str, Any] = field(default_factory=dict)

    def __call__(self) -> gym.Env:
        import g1_locomanip_env  # noqa: F401  (registers the env in this process)

        if "torch" in sys.modules:  # an env worker needs no torch threads
            sys.modules["torch"].set_num_threads(1)
        make_kwargs = dict(self.kwargs)
        if self.max_episode_steps is not None:
            make_kwargs["max_episode_steps"] = int(self.max_episode_steps)
        env = gym.make("G1LocoManip-v0", action_mode=self.action_mode, randomize_scene=self.randomize_scene,
                       perturbation=self.perturbation, **make_kwargs)
        env = SuccessInfo(SceneSeeds(env, mode=self.seeds, seed=self.seed))
        if self.monitor:
            from stable_baselines3.common.monitor import Monitor

            env = Monitor(env, info_keywords=("is_success",))
        return env


def make_env(
    action_mode: str = "residual",
    perturbation: Perturbation | None = None,
    seed: int | None = None,
    randomize_scene: bool = True,
    *,
    seeds: str = "consecutive",
    max_episode_steps: int | None = None,
    monitor: bool = True,
    **kwargs: Any,
) -> EnvFactory:
    """A picklable factory of ``G1LocoManip-v0`` in ``action_mode`` under ``perturbation``.

    ``seed``: the first scene seed when the first ``reset`` has none; ``seeds``: ``"consecutive"`` or ``"random"``
    (:class:`SceneSeeds`); ``max_episode_steps`` replaces the 3000-step ``TimeLimit``; ``monitor`` wraps the env in
    stable-baselines3's ``Monitor``; other keyword arguments go to the env's constructor."""
    if seeds not in SEED_MODES:
        raise ValueError(f"seeds must be one of {list(SEED_MODES)}, got {seeds!r}")
    if perturbation is not None and not isinstance(perturbation, Perturbation):
        raise ValueError(f"perturbation must be a Perturbation or None, got {type(perturbation).__name__}")
    if max_episode_steps is not None and int(max_episode_steps) < 1:
        raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps!r}")
    return EnvFactory(action_mode=action_mode, perturbation=perturbation, seed=seed,
                      randomize_scene=randomize_scene, seeds=seeds, max_episode_steps=max_episode_steps,
                      monitor=monitor, kwargs=dict(kwargs))

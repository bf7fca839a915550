"""The command-line vocabulary every script shares: argparse types that validate one flag, and the flag groups of
the perturbation and of the residual action's scales.

Every type is built for its flag, so that its error names the flag and what it allows::

    parser.add_argument("--episodes", type=positive_int("--episodes"), default=10)
    # --episodes 0  ->  "argument --episodes: --episodes must be a positive integer (1, 2, ...), got '0'"

* numbers: :func:`positive_int`, :func:`non_negative_int`, :func:`positive_float`, :func:`non_negative_float`,
  :func:`finite_float`;
* :func:`seed_list` (``1-40``, ``0,3,7-9``), :func:`dataset_id` (a Minari id ``[namespace/]name-vN``);
* :func:`argtype`: any ``str -> value`` function raising ``ValueError`` as such a type (argparse itself hides the
  message of a ``ValueError``);
* flag groups: :func:`add_push_schedule_args` / :func:`push_schedule_from_args` (a scripted run's pushes,
  :class:`~g1_locomanip_env.config.PushSchedule`), :func:`add_perturbation_args` / :func:`perturbation_from_args`
  (``--perturb`` presets,
  :data:`PERTURB_PRESETS`, and the :class:`~g1_locomanip_env.Perturbation` flags), :func:`add_residual_args` /
  :func:`residual_scales_from_args` (:class:`~g1_locomanip_env.ResidualScales`), and :func:`perturbation_dict`
  (a perturbation as JSON);
* :func:`add_backend_args` / :func:`backend_from_args`: ``--backend local|ray`` and ``--ray-address`` (where the
  workers run);
* :func:`write_json`: a script's ``--json`` output.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path
from typing import Any, TypeVar

from g1_locomanip_env.config import NOMINAL_TASK, TASKS, Perturbation, PushSchedule, task_perturbation
from g1_locomanip_env.layers import ResidualScales
from g1_locomanip_env.scenarios import push_direction_deg

__all__ = [
    "BACKEND_CHOICES",
    "PERTURB_PRESETS",
    "PUSH_WHILE",
    "add_backend_args",
    "add_env_arg",
    "add_perturbation_args",
    "add_push_schedule_args",
    "add_residual_args",
    "argtype",
    "backend_from_args",
    "dataset_id",
    "finite_float",
    "non_negative_float",
    "non_negative_int",
    "perturbation_dict",
    "perturbation_from_args",
    "positive_float",
    "positive_int",
    "push_direction",
    "push_schedule_dict",
    "push_schedule_from_args",
    "ray_address",
    "residual_scales_from_args",
    "seed_list",
    "write_json",
]

T = TypeVar("T")


# ---------------------------------------------------------------------------------------------------- types
def argtype(parse: Callable[[str], T], flag: str) -> Callable[[str], T]:
    """``parse`` as an argparse type for ``flag``: its ``ValueError`` becomes the message ``"{flag}: {error}"``."""

    def convert(text: str) -> T:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{flag}: {exc}") from None

    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def _integer(flag: str, low: int, allowed: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"{flag} must be {allowed}, got {text!r}")
        return value

    parse.__name__ = "int"
    return parse


def positive_int(flag: str) -> Callable[[str], int]:
    """An integer >= 1 (``"{flag} must be a positive integer (1, 2, ...)"``)."""
    return _integer(flag, 1, "a positive integer (1, 2, ...)")


def non_negative_int(flag: str) -> Callable[[str], int]:
    """An integer >= 0 (``"{flag} must be a non-negative integer (0, 1, ...)"``)."""
    return _integer(flag, 0, "a non-negative integer (0, 1, ...)")


def _real(flag: str, accept: Callable[[float], bool], allowed: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and accept(value)):
            raise argparse.ArgumentTypeError(f"{flag} must be {allowed}, got {text!r}")
        return value

    parse.__name__ = "float"
    return parse


def positive_float(flag: str) -> Callable[[str], float]:
    """A finite number > 0."""
    return _real(flag, lambda v: v > 0, "a finite number > 0")


def non_negative_float(flag: str) -> Callable[[str], float]:
    """A finite number >= 0."""
    return _real(flag, lambda v: v >= 0, "a finite number >= 0")


def finite_float(flag: str) -> Callable[[str], float]:
    """Any finite number."""
    return _real(flag, lambda v: True, "a finite number")


def push_direction(text: str) -> str:
    """A push direction: ``lateral``, ``sagittal`` or degrees from the robot's forward axis towards its left (the
    text, checked; :func:`g1_locomanip_env.scenarios.push_direction_deg` reads it)."""
    try:
        push_direction_deg(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def seed_list(flag: str = "--seeds") -> Callable[[str], list[int]]:
    """Non-negative seeds as a comma-separated list of seeds and inclusive ranges: ``1-40``, ``0,3,7-9``."""

    def parse(text: str) -> list[int]:
        seeds: list[int] = []
        try:
            for part in (p.strip() for p in text.split(",")):
                if not part:
                    continue
                lo, sep, hi = part.partition("-")
                first = int(lo)
                last = int(hi) if sep else first
                if first < 0 or last < first:
                    raise ValueError(part)
                seeds.extend(range(first, last + 1))
        except ValueError:
            seeds = []
        if not seeds:
            raise argparse.ArgumentTypeError(
                f"{flag} must be non-negative seeds and ranges LOW-HIGH (LOW <= HIGH), comma-separated, "
                f"e.g. 1-40 or 0,3,7-9; got {text!r}")
        return seeds

    parse.__name__ = "seeds"
    return parse


def dataset_id(flag: str = "--dataset-id", *, example: str = "g1/locomanip-expert-v0") -> Callable[[str], str]:
    """A Minari dataset id, ``[namespace/]name-vN`` (checked by Minari's own parser, imported on first use)."""

    def parse(text: str) -> str:
        from minari.dataset.minari_dataset import parse_dataset_id

        try:
            parse_dataset_id(text)
        except (ValueError, TypeError):
            raise argparse.ArgumentTypeError(
                f"{flag} must look like [namespace/]name-vN (e.g. {example}), got {text!r}") from None
        return text

    parse.__name__ = "dataset id"
    return parse


# ---------------------------------------------------------------------------------------------------- perturbation
_NO_PERTURBATION = Perturbation()


def _changed(p: Perturbation) -> dict[str, Any]:
    return {f.name: getattr(p, f.name) for f in fields(p) if getattr(p, f.name) != getattr(_NO_PERTURBATION, f.name)}


#: ``--perturb`` presets: the perturbed registered tasks by name (the fields of their :class:`Perturbation` that
#: differ from none; ``heavy`` is ``G1LocoManip-Heavy-v0``'s).
PERTURB_PRESETS: dict[str, dict[str, Any]] = {
    name: _changed(TASKS[f"G1LocoManip-{name.title()}-v0"]) for name in ("heavy", "push", "slippery")
}


def add_env_arg(parser: argparse.ArgumentParser) -> None:
    """``--env ID``: a registered task (:data:`~g1_locomanip_env.config.TASKS`), default ``G1LocoManip-v0``; its
    perturbation is the base that ``--perturb`` and the perturbation flags change (:func:`perturbation_from_args`)."""
    parser.add_argument("--env", choices=list(TASKS), default=NOMINAL_TASK, metavar="ID",
                        help=f"the registered task: one of {', '.join(TASKS)} (default {NOMINAL_TASK})")


def _presets(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names or any(n not in PERTURB_PRESETS for n in names):
        raise argparse.ArgumentTypeError(
            f"--perturb must be one or more of {', '.join(PERTURB_PRESETS)} (comma-separated), got {text!r}")
    return names


def add_perturbation_args(parser: argparse.ArgumentParser) -> None:
    """The :class:`Perturbation` flags (defaults: no perturbation); read them with :func:`perturbation_from_args`."""
    d = _NO_PERTURBATION
    group = parser.add_argument_group("perturbation (applied on every reset, on top of the episode's scene)")
    presets = ", ".join(f"{k} {v}" for k, v in PERTURB_PRESETS.items())
    group.add_argument("--perturb", type=_presets, default=[], metavar="NAME[,NAME]",
                       help=f"named perturbations, combined: {presets}; the flags below override them")
    group.add_argument("--object-mass", type=positive_float("--object-mass"), default=None, metavar="KG",
                       help="object mass in kg, replacing the scene's (default: the scene's, 0.5 kg nominal)")
    group.add_argument("--push-newtons", type=non_negative_float("--push-newtons"), default=d.push_n, metavar="N",
                       help="horizontal pushes on the pelvis while the object is held, this strong "
                            f"(default {d.push_n:g}: none)")
    group.add_argument("--push-every", type=positive_float("--push-every"), default=d.push_every_s, metavar="S",
                       help=f"seconds between pushes (default {d.push_every_s:g})")
    group.add_argument("--push-seconds", type=positive_float("--push-seconds"), default=d.push_s, metavar="S",
                       help=f"duration of each push (default {d.push_s:g})")
    group.add_argument("--push-direction", type=finite_float("--push-direction"), default=None, metavar="DEG",
                       help="push direction, world yaw in degrees (default: drawn per push from the reset seed)")
    group.add_argument("--friction-scale", type=positive_float("--friction-scale"), default=d.friction_scale,
                       metavar="K", help="scale floor, table and object friction (default 1)")


def perturbation_from_args(args: argparse.Namespace) -> Perturbation:
    """The :class:`Perturbation` of the flags added by :func:`add_perturbation_args`: the ``--env`` task's (if the
    parser has :func:`add_env_arg`), changed by the presets of ``--perturb``, then by every flag not left at its
    default."""
    values: dict[str, Any] = _changed(task_perturbation(getattr(args, "env", NOMINAL_TASK)))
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
        if value != getattr(_NO_PERTURBATION, field_name):
            values[field_name] = value
    return Perturbation(**values)


PUSH_WHILE = ("carrying", "always")


def add_push_schedule_args(parser: argparse.ArgumentParser, *, carrying: bool = False) -> None:
    """The :class:`PushSchedule` flags of a scripted run (defaults: no pushes); ``carrying`` adds
    ``--push-while carrying|always`` (default carrying). Read them with :func:`push_schedule_from_args`."""
    d = PushSchedule()
    group = parser.add_argument_group("pushes on the pelvis (random times and directions drawn from --seed)")
    group.add_argument("--push-newtons", type=non_negative_float("--push-newtons"), default=d.force_n, metavar="N",
                       help="horizontal pushes this strong (default 0: none)")
    group.add_argument("--push-seconds", type=positive_float("--push-seconds"), default=d.duration_s, metavar="S",
                       help=f"duration of each push (default {d.duration_s:g})")
    group.add_argument("--push-every", type=positive_float("--push-every"), default=d.every_s, metavar="S",
                       help=f"seconds between pushes, the first after a random 0.5-1 of it (default {d.every_s:g})")
    group.add_argument("--push-at", type=non_negative_float("--push-at"), nargs="+", default=None, metavar="T",
                       help="push onsets in s of simulated time, instead of --push-every")
    group.add_argument("--push-direction", type=push_direction, default=None,
                       help="lateral, sagittal or degrees from +x towards +y (default: drawn per push)")
    if carrying:
        group.add_argument("--push-while", choices=PUSH_WHILE, default="carrying",
                           help="push only while the object is held (default; the period counted from the grasp) "
                                "or from the start")


def push_schedule_from_args(args: argparse.Namespace) -> PushSchedule:
    """The :class:`PushSchedule` of the flags added by :func:`add_push_schedule_args`."""
    direction = None if args.push_direction is None else push_direction_deg(args.push_direction)
    times = tuple(sorted(args.push_at)) if args.push_at else ()
    return PushSchedule(force_n=args.push_newtons, duration_s=args.push_seconds, every_s=args.push_every,
                        times_s=times, direction_deg=direction,
                        while_held=getattr(args, "push_while", "always") == "carrying")


def push_schedule_dict(p: PushSchedule) -> dict[str, Any]:
    """JSON-ready fields of a :class:`PushSchedule`."""
    return {f.name: list(v) if isinstance(v := getattr(p, f.name), tuple) else v for f in fields(p)}


def perturbation_dict(p: Perturbation) -> dict[str, Any]:
    """JSON-ready fields of a :class:`Perturbation`."""
    return {f.name: getattr(p, f.name) for f in fields(p)}


# ---------------------------------------------------------------------------------------------------- residual scales
def add_residual_args(parser: argparse.ArgumentParser) -> None:
    """Flags of the residual action's scales (:class:`ResidualScales`: what an action of 1 means; 0 switches a
    part of the residual off). A trained policy is evaluated with the scales it was trained with."""
    d = ResidualScales()
    group = parser.add_argument_group("residual action scales (residual mode)")
    group.add_argument("--residual-hand-m", type=non_negative_float("--residual-hand-m"), default=d.hand_m,
                       metavar="M", help=f"hand target shift per unit action (default {d.hand_m})")
    group.add_argument("--residual-com-m", type=non_negative_float("--residual-com-m"), default=d.com_m,
                       metavar="M", help=f"CoM target shift per unit action (default {d.com_m})")
    group.add_argument("--residual-walk-mps", type=non_negative_float("--residual-walk-mps"), default=d.walk_mps,
                       metavar="MPS", help=f"walking goal speed per unit action (default {d.walk_mps})")
    group.add_argument("--residual-turn-rps", type=non_negative_float("--residual-turn-rps"), default=d.turn_rps,
                       metavar="RPS", help=f"walking goal turn rate per unit action (default {d.turn_rps})")


def residual_scales_from_args(args: argparse.Namespace) -> ResidualScales:
    """The :class:`ResidualScales` of the flags added by :func:`add_residual_args`."""
    return ResidualScales(hand_m=args.residual_hand_m, com_m=args.residual_com_m, walk_mps=args.residual_walk_mps,
                          turn_rps=args.residual_turn_rps)


# ---------------------------------------------------------------------------------------------------- backend
#: ``--backend`` choices: ``local`` (worker processes on this machine, or this process with one worker) or ``ray``.
BACKEND_CHOICES = ("local", "ray")


def ray_address(text: str) -> str:
    """A ``--ray-address``: ``auto`` (the cluster ``ray start`` runs on this machine) or ``HOST:PORT`` of a head node
    (``ray://HOST:PORT`` for Ray Client)."""
    if text == "auto":
        return text
    host, sep, port = text.removeprefix("ray://").rpartition(":")
    if not (sep and host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"must be 'auto' or HOST:PORT (ray://HOST:PORT for Ray Client), got {text!r}")
    return text


def add_backend_args(parser: argparse.ArgumentParser) -> None:
    """``--backend local|ray`` and ``--ray-address``: where the jobs of ``--workers`` run
    (:func:`~g1_locomanip_env.parallel.run_parallel`)."""
    group = parser.add_argument_group("backend (where the workers run)")
    group.add_argument("--backend", choices=BACKEND_CHOICES, default="local",
                       help="local: worker processes on this machine (default); ray: Ray tasks, at most --workers at "
                            "a time, on the cluster of --ray-address or on a local Ray instance of --workers CPUs")
    group.add_argument("--ray-address", type=argtype(ray_address, "--ray-address"), default=None,
                       metavar="auto|HOST:PORT",
                       help="the Ray cluster to run on (with --backend ray): auto, the one `ray start` runs on this "
                            "machine, or its head node's HOST:PORT; default: a local instance started for the run")


def backend_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """The :func:`~g1_locomanip_env.parallel.run_parallel` backend of the flags of :func:`add_backend_args`
    (``"auto"`` or ``"ray"``), connected to its Ray cluster if one is named; a flag that cannot work is the
    parser's error (Ray not installed, an address without ``--backend ray``, a cluster that does not answer)."""
    if args.backend == "local":
        if args.ray_address is not None:
            parser.error("--ray-address needs --backend ray")
        return "auto"
    from g1_locomanip_env.parallel import connect_ray, ray_available

    if not ray_available():
        parser.error("--backend ray: Ray is not installed: pip install 'g1-locomanip[ray]' (or pip install ray)")
    if args.ray_address is not None:
        try:
            connect_ray(args.ray_address)
        except Exception as exc:  # Ray's ConnectionError and friends
            parser.error(f"--ray-address {args.ray_address}: could not connect to a Ray cluster there ({exc})")
    return "ray"


# ---------------------------------------------------------------------------------------------------- output
def write_json(path: Path, payload: Any) -> None:
    """A script's ``--json`` output: ``payload`` as indented JSON at ``path`` (its directory created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2))

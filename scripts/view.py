"""Watch a policy on G1LocoManip-v0 live, in MuJoCo's viewer window, at real time (or --speed times it).

    python scripts/view.py --policy expert --seed 3 --episodes 2
    python scripts/view.py --policy zero --action-mode task --nominal
    python scripts/view.py --policy out/residual_ppo/model.zip --speed 0.5 --layout backward
    xvfb-run -a python scripts/view.py --policy expert    # no display: a virtual one (nothing to see; a smoke test)

Policies, as in ``scripts/evaluate.py``: ``expert`` (the scripted expert; in residual mode the zero residual),
``zero``, ``random``, or a stable-baselines3 model saved by ``scripts/train_residual.py`` (``model.zip``, a
checkpoint, or the run directory; PPO or SAC read from the zip unless --algo says; its ``VecNormalize``
statistics next to it), acting deterministically. Episode i is reset seed SEED + i with scene randomisation (seed
0 is the nominal scene; --nominal: the nominal scene every time), made like the evaluation's env (perturbation and
residual-scale flags included), with ``render_mode="human"``.

The window opens on the env's ``--camera`` (Esc: free camera; [ and ]: the scene's cameras). After every env step
the loop sleeps until the wall clock has caught up with the simulated time / --speed; a policy slower than that
runs as fast as it can. A line per episode: success, phase, steps, simulated and wall time. Closing the window or
Ctrl-C stops. A new scene (each randomised episode) opens a new window: the viewer cannot change models.

Needs a display (DISPLAY or WAYLAND_DISPLAY): without one it stops with an error before opening anything (exit 2).
Exit 0 after the episodes or a closed window, 2 on a bad argument or no display, 130 on Ctrl-C.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy / torch: one core for this process

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from g1_locomanip_env import ACTION_MODES  # noqa: E402
from g1_locomanip_env.cli import (  # noqa: E402
    add_perturbation_args,
    add_residual_args,
    argtype,
    non_negative_int,
    perturbation_from_args,
    positive_float,
    positive_int,
    residual_scales_from_args,
)
from g1_locomanip_env.config import LAYOUT_CHOICES  # noqa: E402
from g1_locomanip_env.policies import (  # noqa: E402
    ALGOS,
    BUILTIN_POLICIES,
    PolicySpec,
    make_policy,
    model_spec,
    resolve_policy,
)
from g1_locomanip_env.rl import make_env  # noqa: E402
from g1_locomanip_env.rollout import rollout  # noqa: E402
from g1_locomanip_env.viewer import RealTimePacer, require_display  # noqa: E402


class _WindowClosed(Exception):
    """The user closed the viewer window."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=argtype(resolve_policy, "--policy"), default="expert",
                        metavar="expert|zero|random|PATH",
                        help="the policy to watch (default expert), or a model zip / run directory")
    parser.add_argument("--seed", type=non_negative_int("--seed"), default=0,
                        help="episode i uses reset seed SEED + i (default 0: the nominal scene first)")
    parser.add_argument("--episodes", type=positive_int("--episodes"), default=1, help="episodes to watch (default 1)")
    parser.add_argument("--action-mode", choices=list(ACTION_MODES), default="residual", help="default residual")
    parser.add_argument("--layout", choices=list(LAYOUT_CHOICES), default="side",
                        help="the place table beside the pick table (default), behind the start, or either drawn "
                             "from the episode's seed")
    parser.add_argument("--nominal", action="store_true", help="the nominal scene in every episode")
    parser.add_argument("--speed", type=positive_float("--speed"), default=1.0,
                        help="playback speed, x real time (default 1; 0.5: slow motion; a slow policy may fall "
                             "behind it)")
    parser.add_argument("--max-steps", type=positive_int("--max-steps"), default=None, metavar="N",
                        help="truncate episodes after N steps (default: the env's 3000-step limit)")
    parser.add_argument("--camera", default="track",
                        help="the window's first camera, one of the scene's (default track: follows the robot)")
    parser.add_argument("--algo", choices=("auto", *ALGOS), default="auto",
                        help="algorithm of a model policy (default: read from the zip)")
    add_perturbation_args(parser)
    add_residual_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        perturbation = perturbation_from_args(args)
        residual_scales = residual_scales_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    if args.policy == "expert_goal" and args.action_mode != "task":
        parser.error("--policy expert_goal: the expert's goal commands are task actions (--action-mode task)")
    if args.policy in BUILTIN_POLICIES:
        spec = PolicySpec(kind=args.policy)
    else:
        try:
            spec = model_spec(args.policy, args.action_mode, args.algo)
        except ValueError as exc:
            parser.error(f"--policy {args.policy}: {exc}")
    try:
        require_display()  # before the env and its window: a clear error, not a hung viewer thread
    except (ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    extra = {"residual_scales": residual_scales} if args.action_mode == "residual" else {}
    try:
        env = make_env(args.action_mode, perturbation, randomize_scene=not args.nominal, seeds="consecutive",
                       max_episode_steps=args.max_steps, monitor=False, render_mode="human", camera=args.camera,
                       layout=args.layout, **extra)()
    except ValueError as exc:  # the env's own checks, e.g. an unknown camera
        parser.error(str(exc))
    policy = make_policy(spec)
    pacer = RealTimePacer(args.speed)
    sim = env.unwrapped.sim

    def pace(_steps: int) -> None:  # after every env step (the env has just shown it)
        if env.unwrapped.viewer_closed:
            raise _WindowClosed
        pacer.wait(sim.time)

    print(f"{spec.label} in {args.action_mode} mode, {args.episodes} episode(s) from seed {args.seed}, "
          f"x{args.speed:g} real time; close the window or press Ctrl-C to stop")
    try:
        for i in range(args.episodes):
            seed = args.seed + i
            pacer.reset()
            t0 = time.monotonic()
            s = rollout(env, policy, seed, progress=pace, progress_every=1).summary
            end = "success" if s.success else f"no success ({s.final_phase})"
            print(f"seed {seed}: {end}, {s.steps} steps, {s.sim_time_s:.1f} s simulated in "
                  f"{time.monotonic() - t0:.1f} s", flush=True)
    except _WindowClosed:
        print("the viewer window was closed")
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

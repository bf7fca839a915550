"""Render a short rollout of G1LocoManip-v0 to a video (.mp4) or a still image (.png).

    python scripts/render_rollout.py --seconds 1.0 --out out/rollout.mp4 [--camera track|overview] [--seed 0]

The action is zero torque: the robot starts in the ``stand`` keyframe and, with no controller, collapses.
It shows the scene, the cameras and the physics; the controlled scenarios live in ``run_scenario.py``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import imageio.v2 as imageio
import numpy as np

import g1_locomanip_env
from g1_locomanip_env import G1LocoManipEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--out", type=Path, default=Path("out/rollout.mp4"))
    parser.add_argument("--camera", default="track")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args()
    if not args.seconds > 0:
        parser.error("--seconds must be > 0")
    if args.out.suffix not in (".mp4", ".png"):
        parser.error("--out must end in .mp4 or .png")

    env = G1LocoManipEnv(render_mode="rgb_array", camera=args.camera, width=args.width, height=args.height)
    env.reset(seed=args.seed)
    frames = [env.render()]
    steps = round(args.seconds / env.control_dt)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(steps):
        *_, terminated, _, _ = env.step(zero)
        frames.append(env.render())
        if terminated:
            break
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.out.suffix == ".png":
        imageio.imwrite(args.out, frames[0])
    else:
        imageio.mimwrite(args.out, frames, fps=env.metadata["render_fps"])
    print(
        json.dumps(
            {
                "env_id": g1_locomanip_env.ENV_ID,
                "frames": len(frames),
                "sim_time_s": env.data.time,
                "out": str(args.out),
            }
        )
    )


if __name__ == "__main__":
    main()

"""Benchmark off-screen frame rendering per quality, in one run: the cost of a video frame.

    MUJOCO_GL=egl python scripts/benchmark_render.py [--json out.json] [--frames 20] [--size 768 576]
        [--camera capstone]

Renders ``--frames`` frames of the nominal scene at its standing keyframe with each of
:data:`g1_locomanip_env.sim.RENDER_QUALITIES` (``full``: reflection, shadow, 4x multisampling; ``fast``: none)
through :meth:`G1Sim.render`, the function the videos use, and prints the median wall and CPU time per frame and the
ratio of each quality to ``full``. The robot swings its arms between frames (each frame is of a new state, as in a
video). Software GL (llvmpipe) threads part of a frame, so CPU time can exceed wall time: the CPU time is what two
video workers share.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from g1_locomanip_env.sim import RENDER_QUALITIES, G1Sim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--size", type=int, nargs=2, default=(768, 576), metavar=("WIDTH", "HEIGHT"))
    parser.add_argument("--camera", default="capstone")
    args = parser.parse_args()
    if args.frames < 1:
        parser.error(f"--frames must be >= 1, got {args.frames}")
    sim = G1Sim()
    if args.camera not in sim.cameras:
        parser.error(f"--camera must be one of {sim.cameras}, got {args.camera!r}")
    width, height = args.size
    qpos0 = sim.data.qpos.copy()
    results = {}
    for quality in RENDER_QUALITIES:
        sim.render(args.camera, width, height, quality=quality)  # the renderer is made (and its first frame drawn)
        wall, cpu = [], []
        for i in range(args.frames):
            sim.data.qpos[:] = qpos0
            sim.data.qpos[7:] += 0.2 * np.sin(0.3 * i)  # every joint: a new state per frame
            sim.forward()
            w0, c0 = time.perf_counter(), time.process_time()
            sim.render(args.camera, width, height, quality=quality)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
        results[quality] = {"wall_ms_median": 1e3 * float(np.median(wall)),
                            "cpu_ms_median": 1e3 * float(np.median(cpu))}
    for r in results.values():
        r["wall_ratio_to_full"] = r["wall_ms_median"] / results["full"]["wall_ms_median"]
        r["cpu_ratio_to_full"] = r["cpu_ms_median"] / results["full"]["cpu_ms_median"]
    print(f"{'quality':8s} {'wall ms/frame':>14s} {'CPU ms/frame':>14s} {'wall / full':>12s} {'CPU / full':>12s}")
    for quality, r in results.items():
        print(f"{quality:8s} {r['wall_ms_median']:14.1f} {r['cpu_ms_median']:14.1f} {r['wall_ratio_to_full']:12.2f} "
              f"{r['cpu_ratio_to_full']:12.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"camera": args.camera, "width": width, "height": height,
                                         "frames": args.frames, "qualities": results}, indent=2))
    sim.close()


if __name__ == "__main__":
    main()

"""Run one closed-loop scenario of the whole-body QP on the simulated G1 and write its metrics as JSON.

    python scripts/run_scenario.py stand --seconds 10 --push-newtons 40 --push-seconds 0.1 --push-at 2.0 \\
        --push-direction lateral [--step-recovery] --seed 0 --json out.json [--video out.mp4] [--solver proxsuite|osqp]
    python scripts/run_scenario.py reach --hand left --target-offset 0.1 0.05 0.1 --seed 0 --json out.json
    python scripts/run_scenario.py walk --distance 2 --direction forward --turn-deg 0 --step-length 0.16 \
        --seed 0 --json out.json [--video out.mp4] [--push-newtons 30 --push-every 2.5 | --push-at 3 5.5]
    python scripts/run_scenario.py walk --distance 12.5 --speed 0.46 --json out.json    # 51 steps at 0.45 m/s
    python scripts/run_scenario.py capstone --seed 0 [--nominal] [--object-mass 0.5] [--layout side|backward|random] \
        --json out.json [--video out.mp4] [--plots DIR] [--push-newtons 40 --push-seconds 0.1 --push-every 2.5 \
        [--push-direction DEG] [--push-while carrying|always]]

The capstone prints a metrics table (the JSON goes to --json) and shows progress bars on stderr (simulated seconds
and phase, then the video's frames; --no-progress: none); the others print their JSON. A video is rendered after the
run from the states recorded during it, in two worker processes, so no timing in the JSON includes rendering.

Walk and capstone take push schedules: pushes of --push-newtons for --push-seconds, every --push-every s (random
times and, without --push-direction, random directions, drawn from --seed) or at the --push-at onsets; in the
capstone only while the object is carried unless --push-while always. The JSON's metrics list the pushes applied.

The exit code is 0 whether or not the scenario succeeded (``success`` in the JSON); non-zero only on an error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from controllers.locomotion import MAX_WALKING_SPEED_MPS
from controllers.solvers import SOLVERS
from controllers.timing import format_stage_table
from g1_locomanip_env.cli import add_push_schedule_args, push_direction, push_schedule_from_args
from g1_locomanip_env.config import LAYOUT_CHOICES
from g1_locomanip_env.scenarios import (
    WALK_DIRECTIONS,
    run_capstone,
    run_reach,
    run_stand,
    run_walk,
)
from g1_locomanip_env.sim import RENDER_QUALITIES


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="scenario", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--json", type=Path, help="write the result here (it is printed either way)")
        p.add_argument("--video", type=Path, help="render an mp4 of the run")
        p.add_argument("--video-quality", choices=list(RENDER_QUALITIES), default="fast",
                       help="fast (default): no floor reflection, no shadow, no multisampling, ~8x cheaper to "
                            "render in software GL; full: all three")
        p.add_argument("--solver", choices=list(SOLVERS), default="proxsuite")

    stand = sub.add_parser("stand", help="double-support balance, optionally pushed at the pelvis")
    stand.add_argument("--seconds", type=float, default=10.0)
    stand.add_argument("--push-newtons", type=float, default=0.0)
    stand.add_argument("--push-seconds", type=float, default=0.1)
    stand.add_argument("--push-at", type=float, default=2.0)
    stand.add_argument("--push-direction", type=push_direction, default="lateral", metavar="lateral|sagittal|DEG",
                       help="a name, or degrees from the robot's forward axis towards its left (start frame)")
    stand.add_argument("--step-recovery", action="store_true",
                       help="step when the capture point leaves what ankles and hips recover (controllers.recovery)")
    common(stand)

    reach = sub.add_parser("reach", help="reach with one hand to an offset from its nominal position")
    reach.add_argument("--hand", choices=["left", "right"], default="left")
    reach.add_argument(
        "--target-offset",
        type=float,
        nargs=3,
        default=[0.1, 0.05, 0.1],
        metavar=("DX", "DY", "DZ"),
        help="offset from the nominal hand position in the pelvis frame (m)",
    )
    reach.add_argument("--seconds", type=float, default=4.0)
    common(reach)

    walk = sub.add_parser("walk", help="walk to a goal (distance, direction and turn in the start frame) and stop")
    walk.add_argument("--distance", type=float, default=1.0, help="m")
    walk.add_argument("--direction", choices=list(WALK_DIRECTIONS), default="forward")
    walk.add_argument("--turn-deg", type=float, default=0.0)
    walk.add_argument("--step-length", type=float, help="m per step in the chosen direction (default: gait config)")
    walk.add_argument("--speed", type=float, metavar="MPS",
                      help=f"walk forward at this speed (0 < MPS <= {MAX_WALKING_SPEED_MPS}): steps of 0.54 MPS m "
                           "every 0.54 s, the swing leg's inertia in the plan (controllers.locomotion.gait_for_speed); "
                           "not with --step-length or another --direction")
    common(walk)
    add_push_schedule_args(walk)

    cap = sub.add_parser("capstone", help="walk to the table, grasp, lift, carry, place, release, step back")
    cap.add_argument("--nominal", action="store_true", help="the nominal scene whatever the seed")
    cap.add_argument("--object-mass", type=float, help="kg (default: the scene's, randomised with the seed)")
    cap.add_argument("--plots", type=Path, help="write PNG plots into this directory")
    cap.add_argument("--max-seconds", type=float, default=90.0, help="episode limit (s of simulated time)")
    cap.add_argument("--layout", choices=list(LAYOUT_CHOICES), default="side",
                     help="the place table beside the pick table, behind the start (carry backward and turn), "
                          "or either drawn from the seed")
    cap.add_argument("--no-progress", action="store_true",
                     help="no progress bars (by default on stderr: simulated seconds and phase, then video frames)")
    common(cap)
    add_push_schedule_args(cap, carrying=True)
    return parser


def _metrics_table(result: dict) -> str:
    """A short human-readable summary of a capstone result."""
    m, q = result["metrics"], result["qp"]

    def cm(v):
        return "-" if v is None else f"{100 * v:.1f} cm"

    def mm(v):
        return "-" if v is None else f"{1000 * v:.1f} mm"

    solve = ("solve_ms_median", "solve_ms_p99", "solve_ms_max")
    rows = [
        ("success", str(result["success"])),
        ("failure reason", m["failure_reason"] or "-"),
        ("phases", " > ".join(f"{p['name']}@{p['t_enter']:.1f}" for p in m["phases"])),
        ("object mass", f"{m['object_mass_kg']:.2f} kg"),
        ("hand reach error at grasp", mm(m["hand_reach_error_m"])),
        ("object lift height", cm(m["object_lift_height_m"])),
        ("placement error", cm(m["placement_error_m"])),
        ("object dropped", str(m["object_dropped"])),
        ("arm drift while walking", cm(m["arm_drift_max_m"])),
        ("layout / walked backward with it", f"{m['layout']} / {cm(m['carry_backward_m'])}"),
        ("steps taken", str(m["steps_taken"])),
        ("QP solve median / p99 / max", " / ".join(f"{q[k]:.3f}" for k in solve) + " ms"),
        ("tick median / p99", f"{q['tick_ms_median']:.3f} / {q['tick_ms_p99']:.3f} ms"),
        ("QP failures", str(q["failures"])),
        ("EoM residual max", f"{result['eom_residual_max']:.1e}"),
        ("sim / wall time", f"{result['sim_time_s']:.1f} s / {result['wall_time_s']:.1f} s "
                            f"(x{m['real_time_factor']:.2f} real time)"),
        ("per physics step, all in", f"{result['ms_per_physics_step']:.3f} ms = "
                                     f"{result['bare_mj_steps_per_physics_step']:.1f} bare mj_steps "
                                     f"({result['bare_mj_step_ms']:.4f} ms each)"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)}  {v}" for k, v in rows) + "\n\n" + format_stage_table(result["stages"])


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.scenario == "stand":
            result = run_stand(
                seconds=args.seconds,
                push_newtons=args.push_newtons,
                push_seconds=args.push_seconds,
                push_at=args.push_at,
                push_direction=args.push_direction,
                seed=args.seed,
                solver=args.solver,
                video=args.video,
                video_quality=args.video_quality,
                step_recovery=args.step_recovery,
            )
        elif args.scenario == "reach":
            result = run_reach(
                hand=args.hand,
                target_offset=args.target_offset,
                seconds=args.seconds,
                seed=args.seed,
                solver=args.solver,
                video=args.video,
                video_quality=args.video_quality,
            )
        elif args.scenario == "capstone":
            result = run_capstone(
                seed=args.seed,
                nominal=args.nominal,
                object_mass=args.object_mass,
                solver=args.solver,
                video=args.video,
                video_quality=args.video_quality,
                plots=args.plots,
                max_seconds=args.max_seconds,
                layout=args.layout,
                pushes=push_schedule_from_args(args),
                progress=not args.no_progress,
            )
        else:
            result = run_walk(
                distance=args.distance,
                direction=args.direction,
                turn_deg=args.turn_deg,
                step_length=args.step_length,
                speed=args.speed,
                seed=args.seed,
                solver=args.solver,
                video=args.video,
                video_quality=args.video_quality,
                pushes=push_schedule_from_args(args),
            )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(result, indent=2)
    print(_metrics_table(result) if args.scenario == "capstone" else text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

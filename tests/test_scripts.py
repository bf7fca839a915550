"""The command-line scripts run end to end and write the JSON keys other tools read."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = {"scenario", "seed", "success", "fell", "sim_time_s", "wall_time_s", "control_hz", "solver", "qp",
          "eom_residual_max", "friction_violation_max_n", "torque_limit_violation_max_nm", "metrics"}
QP_KEYS = {"solve_ms_median", "solve_ms_p99", "solve_ms_max", "tick_ms_median", "tick_ms_p99", "failures",
           "iterations_max"}


def _run(args, tmp_path):
    out = tmp_path / "out.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_scenario.py"), *args, "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    return proc, out


@pytest.mark.parametrize(
    "args, metrics",
    [
        (["stand", "--seconds", "0.5"], {"com_error_max_m", "recovered", "recovery_time_s"}),
        (["stand", "--seconds", "0.5", "--step-recovery"],
         {"recovered", "recovery_steps", "recovery_plans", "back_to_standing_s", "recovered_with_steps", "footsteps"}),
        (["reach", "--hand", "right", "--target-offset", "0.05", "-0.05", "0.05", "--seconds", "2"],
         {"hand_error_m", "com_error_max_m"}),
        (["walk", "--distance", "0.2", "--push-newtons", "20", "--push-at", "1.5", "--push-direction", "lateral"],
         {"steps_taken", "distance_m", "final_pose_error_m", "arm_drift_max_m", "zmp_margin_min_m",
          "com_tracking_error_max_m", "pushes", "step_adjustments"}),
        (["walk", "--distance", "0.3", "--speed", "0.45"],
         {"steps_taken", "average_speed_mps", "speed_command_mps", "step_length_m", "step_period_s"}),
    ],
)
def test_run_scenario_json(tmp_path, args, metrics):
    proc, out = _run(args, tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert SHARED <= set(result) and QP_KEYS <= set(result["qp"]) and metrics <= set(result["metrics"])
    assert result["scenario"] == args[0]
    if "--push-at" in args:
        assert result["metrics"]["pushes"] == [{"t_s": 1.5, "direction_deg": 90.0, "force_n": 20.0, "duration_s": 0.1}]


def test_run_scenario_bad_input_is_an_error(tmp_path):
    proc, out = _run(["stand", "--seconds", "-1"], tmp_path)
    assert proc.returncode != 0 and "seconds" in proc.stderr and not out.exists()
    proc, _ = _run(["stand", "--push-direction", "up"], tmp_path)
    assert proc.returncode != 0 and "push-direction" in proc.stderr
    proc, out = _run(["walk", "--speed", "0.7"], tmp_path)
    assert proc.returncode == 2 and "speed_mps must be in (0, 0.5]" in proc.stderr and not out.exists()
    proc, _ = _run(["walk", "--speed", "0.3", "--direction", "left"], tmp_path)
    assert proc.returncode == 2 and "speed is for forward walks" in proc.stderr


def test_push_sweep_step_recovery_flags(tmp_path):
    script = str(ROOT / "scripts" / "push_sweep.py")
    proc = subprocess.run([sys.executable, script, "--forces", "100"], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "--forces goes with --step-recovery" in proc.stderr
    proc = subprocess.run([sys.executable, script, "--step-recovery", "--forces", "-5"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode != 0 and "--forces must be finite and > 0" in proc.stderr


CAPSTONE_METRICS = {"phases", "failure_reason", "object_lift_height_m", "object_dropped", "placement_error_m",
                    "hand_reach_error_m", "arm_drift_max_m", "steps_taken", "layout", "carry_backward_m"}


def test_run_scenario_capstone_json_table_and_plots(tmp_path):
    """A capstone cut short by --max-seconds: a failure with a reason, all keys, the table and every plot."""
    plots = tmp_path / "plots"
    proc, out = _run(["capstone", "--seed", "3", "--max-seconds", "2", "--plots", str(plots)], tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert SHARED <= set(result) and QP_KEYS <= set(result["qp"]) and CAPSTONE_METRICS <= set(result["metrics"])
    m = result["metrics"]
    assert result["scenario"] == "capstone" and not result["success"]
    assert "episode limit" in m["failure_reason"] and m["phases"][0] == {"name": "IDLE", "t_enter": 0.0}
    assert "placement error" in proc.stdout and "QP failures" in proc.stdout
    names = {p.name for p in plots.iterdir()}
    assert names == {"com_zmp_top.png", "com_zmp_time.png", "hand_error.png", "qp_solve_hist.png",
                     "fsm_timeline.png", "contact_forces.png"}


def test_run_scenario_capstone_bad_mass_is_an_error(tmp_path):
    proc, out = _run(["capstone", "--object-mass", "-1"], tmp_path)
    assert proc.returncode != 0 and "object_mass" in proc.stderr and not out.exists()

"""g1_locomanip_env.cli: the validators and flag groups every script uses (in-process), and every thinned script
refusing one bad flag (a subprocess each: exit code 2, the flag named on stderr)."""

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

from g1_locomanip_env import Perturbation, ResidualScales
from g1_locomanip_env.cli import (
    add_perturbation_args,
    add_residual_args,
    argtype,
    dataset_id,
    finite_float,
    non_negative_float,
    non_negative_int,
    perturbation_dict,
    perturbation_from_args,
    positive_float,
    positive_int,
    residual_scales_from_args,
    seed_list,
)

ROOT = Path(__file__).resolve().parents[1]


def _parser(*flags: tuple[str, object]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="test")
    for flag, kind in flags:
        parser.add_argument(flag, type=kind)
    return parser


@pytest.mark.parametrize("make, good, bad, allowed", [
    (positive_int, {"1": 1, "12": 12}, ["0", "-1", "two", "1.5", ""], "a positive integer (1, 2, ...)"),
    (non_negative_int, {"0": 0, "7": 7}, ["-1", "x", "0.5"], "a non-negative integer (0, 1, ...)"),
    (positive_float, {"0.5": 0.5, "3": 3.0}, ["0", "-1", "nan", "inf", "x"], "a finite number > 0"),
    (non_negative_float, {"0": 0.0, "2.5": 2.5}, ["-0.1", "nan", "-inf"], "a finite number >= 0"),
    (finite_float, {"-90": -90.0, "1e3": 1000.0}, ["inf", "nan", "up"], "a finite number"),
])
def test_number_types_accept_what_they_allow_and_name_the_flag(make, good, bad, allowed):
    parse = make("--knob")
    for text, value in good.items():
        assert parse(text) == value and type(parse(text)) is type(value)
    for text in bad:
        with pytest.raises(argparse.ArgumentTypeError, match="^--knob must be " + re.escape(allowed)):
            parse(text)


def test_seed_lists():
    parse = seed_list("--seeds")
    assert parse("1-3") == [1, 2, 3] and parse("0,3,7-9") == [0, 3, 7, 8, 9] and parse(" 5 ") == [5]
    for text in ("5-1", "-1", "a", "", ",", "3-", "1-2-3"):
        with pytest.raises(argparse.ArgumentTypeError, match="--seeds must be non-negative seeds and ranges"):
            parse(text)


def test_dataset_id_and_argtype():
    parse = dataset_id("--dataset-id", example="ns/name-v0")
    assert parse("g1/locomanip-expert-v0") == "g1/locomanip-expert-v0" and parse("demos-v3") == "demos-v3"
    with pytest.raises(argparse.ArgumentTypeError, match=r"--dataset-id must look like \[namespace/\]name-vN "
                                                         r"\(e.g. ns/name-v0\), got 'demos'"):
        parse("demos")

    def even(text: str) -> int:
        if int(text) % 2:
            raise ValueError(f"{text} is odd")
        return int(text)

    assert argtype(even, "--even")("4") == 4
    with pytest.raises(argparse.ArgumentTypeError, match="^--even: 3 is odd$"):
        argtype(even, "--even")("3")


@pytest.mark.parametrize("argv, message", [
    (["--episodes", "0"], "--episodes must be a positive integer"),
    (["--seed", "-1"], "--seed must be a non-negative integer"),
    (["--dataset-id", "demos"], "--dataset-id must look like [namespace/]name-vN"),
])
def test_a_bad_flag_is_an_argparse_error_naming_it(argv, message, capsys):
    parser = _parser(("--episodes", positive_int("--episodes")), ("--seed", non_negative_int("--seed")),
                     ("--dataset-id", dataset_id("--dataset-id")))
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_perturbation_flags():
    parser = argparse.ArgumentParser()
    add_perturbation_args(parser)
    assert perturbation_from_args(parser.parse_args([])) == Perturbation()
    args = parser.parse_args(["--object-mass", "1.5", "--push-newtons", "30", "--push-every", "3", "--push-seconds",
                              "0.1", "--push-direction", "90", "--friction-scale", "0.5"])
    assert perturbation_from_args(args) == Perturbation(object_mass_kg=1.5, push_n=30.0, push_every_s=3.0, push_s=0.1,
                                                        push_direction_deg=90.0, friction_scale=0.5)
    assert perturbation_dict(Perturbation(push_n=5.0)) == {
        "object_mass_kg": None, "push_n": 5.0, "push_s": 0.2, "push_every_s": 2.0, "push_direction_deg": None,
        "friction_scale": 1.0}


@pytest.mark.parametrize("argv, flag", [
    (["--object-mass", "-1"], "--object-mass"),
    (["--friction-scale", "0"], "--friction-scale"),
    (["--push-newtons", "nan"], "--push-newtons"),
    (["--push-direction", "up"], "--push-direction"),
    (["--perturb", "windy"], "--perturb must be one or more of heavy, push, slippery"),
])
def test_bad_perturbation_flags_are_clear_errors(argv, flag, capsys):
    parser = argparse.ArgumentParser()
    add_perturbation_args(parser)
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(argv)
    assert exc.value.code == 2 and flag in capsys.readouterr().err


def test_perturb_presets_combine_and_flags_override():
    parser = argparse.ArgumentParser()
    add_perturbation_args(parser)
    p = perturbation_from_args(parser.parse_args(["--perturb", "heavy,push", "--push-newtons", "40"]))
    assert p.object_mass_kg == 1.2 and p.push_n == 40.0 and p.friction_scale == 1.0
    assert perturbation_from_args(parser.parse_args(["--perturb", "slippery"])).friction_scale == 0.5
    assert not perturbation_from_args(parser.parse_args([])).active


def test_residual_scale_flags(capsys):
    parser = argparse.ArgumentParser()
    add_residual_args(parser)
    assert residual_scales_from_args(parser.parse_args([])) == ResidualScales()
    scales = residual_scales_from_args(parser.parse_args(["--residual-com-m", "0", "--residual-hand-m", "0.02"]))
    assert scales == ResidualScales(hand_m=0.02, com_m=0.0)
    with pytest.raises(SystemExit):
        parser.parse_args(["--residual-walk-mps", "-0.1"])
    assert "--residual-walk-mps must be a finite number >= 0" in capsys.readouterr().err


def test_rl_reexports_the_flag_groups():
    import g1_locomanip_env.cli as cli
    import g1_locomanip_env.rl as rl

    for name in ("add_perturbation_args", "perturbation_from_args", "perturbation_dict", "add_residual_args",
                 "residual_scales_from_args", "PERTURB_PRESETS"):
        assert getattr(rl, name) is getattr(cli, name)


@pytest.mark.parametrize("script, argv, message", [
    ("collect_demos.py", ["--episodes", "0", "--out", "{tmp}/out"], "--episodes must be a positive integer"),
    ("evaluate.py", ["--policy", "zero", "--friction-scale", "0"], "--friction-scale must be a finite number > 0"),
    ("train_residual.py", ["--n-steps", "30", "--batch-size", "32", "--out", "{tmp}/out"],
     "--batch-size (batch_size) must be an integer >= 2 dividing n-steps * n-envs = 60"),
    ("capstone_sweep.py", ["--seeds", "5-1"], "--seeds must be non-negative seeds and ranges"),
    ("benchmark_env.py", ["--max-steps", "0"], "--max-steps must be a positive integer"),
    ("capstone_sweep.py", ["--layout", "behind"], "argument --layout: invalid choice: 'behind'"),
    ("evaluate.py", ["--policy", "zero", "--layout", "up"], "argument --layout: invalid choice: 'up'"),
    ("run_scenario.py", ["capstone", "--layout", "up"], "argument --layout: invalid choice: 'up'"),
    ("evaluate.py", ["--policy", "zero", "--ray-address", "auto"], "--ray-address needs --backend ray"),
    ("capstone_sweep.py", ["--backend", "ray", "--ray-address", "nowhere"],
     "--ray-address: must be 'auto' or HOST:PORT"),
    ("collect_demos.py", ["--episodes", "1", "--out", "{tmp}/out", "--backend", "spark"],
     "argument --backend: invalid choice: 'spark'"),
])
def test_every_script_refuses_a_bad_flag(script, argv, message, tmp_path):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *argv], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "out").exists()

"""The live view: ``render_mode="human"`` (MuJoCo's passive viewer, here a fake one: no test needs a display), its
clear error without a display, the real-time pacer, and ``scripts/view.py``'s command line."""

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import mujoco
import mujoco.viewer
import numpy as np
import pytest

import g1_locomanip_env.env as env_module
from g1_locomanip_env import ENV_ID, G1LocoManipEnv
from g1_locomanip_env.viewer import LiveViewer, RealTimePacer, display_problem, require_display

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "view.py"
NO_DISPLAY = (r"render_mode='human' needs a display \(DISPLAY and WAYLAND_DISPLAY are unset\); "
              r"use render_mode='rgb_array'")


class _FakeHandle:
    """What ``launch_passive`` returns, recording what the env does with it."""

    def __init__(self, model, data):
        self.model, self.data = model, data
        self.cam = mujoco.MjvCamera()
        self.synced_qpos: list[np.ndarray] = []
        self.running, self.closed = True, False

    def is_running(self):
        return self.running and not self.closed

    def sync(self):
        self.synced_qpos.append(self.data.qpos.copy())

    def close(self):
        self.closed = True

    def lock(self):
        return contextlib.nullcontext()


@pytest.fixture
def no_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")


@pytest.fixture
def fake_viewer(monkeypatch):
    """A display that works and a viewer that opens no window: the launched handles, in order."""
    handles = []

    def launch(model, data, **kwargs):
        assert kwargs == {"show_left_ui": False, "show_right_ui": False}
        handles.append(_FakeHandle(model, data))
        return handles[-1]

    monkeypatch.setattr(env_module, "require_display", lambda: None)
    monkeypatch.setattr(mujoco.viewer, "launch_passive", launch)
    return handles


def test_no_display_is_a_clear_error_before_anything_is_built(no_display, monkeypatch):
    def must_not_launch(*args, **kwargs):
        raise AssertionError("the viewer was launched without a display")

    monkeypatch.setattr(mujoco.viewer, "launch_passive", must_not_launch)
    monkeypatch.setattr(env_module, "G1Sim", must_not_launch)  # the check comes before the simulation
    with pytest.raises(ValueError, match=NO_DISPLAY + r".*xvfb-run"):
        G1LocoManipEnv(render_mode="human")
    with pytest.raises(ValueError, match=NO_DISPLAY):
        gym.make(ENV_ID, render_mode="human")


def test_which_platforms_need_a_display():
    assert display_problem({}, "linux").startswith("render_mode='human' needs a display")
    assert display_problem({"DISPLAY": ""}, "linux") is not None  # set but empty names no display
    assert display_problem({"DISPLAY": ":0"}, "linux") is None
    assert display_problem({"WAYLAND_DISPLAY": "wayland-0"}, "freebsd13") is None
    assert display_problem({}, "win32") is None and display_problem({}, "darwin") is None


def test_an_unreachable_display_is_a_clear_error(monkeypatch):
    """A display that is named but not there: GLFW's start-up fails here, not in the viewer's thread (where
    ``launch_passive`` would wait for it for ever)."""
    monkeypatch.setenv("DISPLAY", ":4242")  # no X server listens there
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match=r"render_mode='human' (could not open a window on DISPLAY=':4242'|needs "
                                           r"GLFW).*render_mode='rgb_array'"):
        require_display()


def test_human_mode_shows_every_reset_and_step_and_closes(fake_viewer):
    env = G1LocoManipEnv(render_mode="human", randomize_scene=True, camera="overview")
    assert "human" in env.metadata["render_modes"] and not env.viewer_closed
    assert not fake_viewer  # no window before the first reset
    env.reset(seed=0)
    (first,) = fake_viewer
    assert first.model is env.model and first.data is env.data
    assert first.cam.type == mujoco.mjtCamera.mjCAMERA_FIXED and first.cam.fixedcamid == env.model.camera("overview").id
    qpos = [env.data.qpos.copy()]
    for _ in range(2):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        qpos.append(env.data.qpos.copy())
    assert env.render() is None
    assert len(first.synced_qpos) == 4  # reset, two steps, render
    for seen, expected in zip(first.synced_qpos, [*qpos, qpos[-1]], strict=True):
        np.testing.assert_array_equal(seen, expected)  # each the state of its step, not a stale one
    assert not np.array_equal(qpos[0], qpos[2])

    env.reset(seed=5)  # another scene: a rebuilt model, so a new window
    assert len(fake_viewer) == 2 and first.closed
    second = fake_viewer[1]
    assert second.model is env.model and second.model is not first.model and len(second.synced_qpos) == 1

    second.running = False  # the user closes the window: it stays closed
    assert env.viewer_closed
    env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert len(fake_viewer) == 2 and len(second.synced_qpos) == 1
    env.close()
    assert second.closed


def test_the_viewer_rejects_an_unknown_camera(fake_viewer, sim):
    viewer = LiveViewer("drone")
    with pytest.raises(ValueError, match="camera 'drone' is not in the model"):
        viewer.sync(sim.model, sim.data)
    assert fake_viewer[0].closed and not viewer.is_open


class _Clock:
    def __init__(self):
        self.now, self.slept = 100.0, []

    def __call__(self):
        return self.now

    def sleep(self, s):
        self.slept.append(s)
        self.now += s


def test_the_pacer_keeps_simulated_time_at_wall_time():
    clock = _Clock()
    pacer = RealTimePacer(2.0, clock=clock, sleep=clock.sleep)
    assert pacer.wait(5.0) == 0.0  # the first call anchors: sim 5.0 s <-> wall 100.0 s
    clock.now += 0.004  # a step that took 4 ms of wall time for 20 ms of simulated time
    assert pacer.wait(5.02) == pytest.approx(0.006)  # at x2: 10 ms of wall time per 20 ms
    assert clock.now == pytest.approx(100.01)
    clock.now += 0.5  # a stall, longer than max_lag_s behind: no sleeping, counted afresh from here
    assert pacer.wait(5.04) == pytest.approx(-0.49)
    clock.now += 0.001
    assert pacer.wait(5.06) == pytest.approx(0.009) and len(clock.slept) == 2
    pacer.reset()  # a new episode: simulated time starts again
    assert pacer.wait(0.0) == 0.0 and len(clock.slept) == 2


@pytest.mark.parametrize("speed", [0, -1.0, float("nan"), float("inf"), True])
def test_the_pacer_rejects_a_bad_speed(speed):
    with pytest.raises(ValueError, match="speed must be a finite number > 0"):
        RealTimePacer(speed)


def _script(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """The script in a session of its own: on a timeout its whole process group goes, children included."""
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_view_help():
    proc = _script("--help")
    assert proc.returncode == 0, proc.stderr
    for flag in ("--policy", "--seed", "--episodes", "--action-mode", "--layout", "--speed", "--camera"):
        assert flag in proc.stdout


@pytest.mark.parametrize("args, message", [
    (["--speed", "0"], "--speed must be a finite number > 0, got '0'"),
    (["--episodes", "0"], "--episodes must be a positive integer"),
    (["--policy", "no/such/model.zip"], "is neither one of expert, expert_goal, zero, random nor a model zip"),
    (["--policy", "expert_goal"], "expert_goal: the expert's goal commands are task actions"),
    (["--action-mode", "joystick"], "argument --action-mode: invalid choice: 'joystick'"),
    (["--layout", "behind", "--seed", "-1"], "--layout: invalid choice: 'behind'"),
])
def test_view_rejects_bad_arguments(args, message):
    proc = _script(*args)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


_FAKE_VIEWER = """
import os

# only in the process the test starts: its children (GLFW's version probe is one) find no FAKE_LOG and do nothing
LOG_PATH, CLOSE_AFTER = os.environ.pop("FAKE_LOG", None), int(os.environ.pop("FAKE_CLOSE_AFTER", "0"))
if LOG_PATH is not None:
    import atexit, contextlib, json
    import mujoco, mujoco.viewer
    import g1_locomanip_env.env as env
    import g1_locomanip_env.viewer as viewer

    log = {"launches": 0, "syncs": 0, "closed": 0}

    class Handle:
        def __init__(self):
            self.cam, self.shut = mujoco.MjvCamera(), False
        def is_running(self):  # the user closes the window after CLOSE_AFTER syncs (0: never)
            return not self.shut and not (CLOSE_AFTER and log["syncs"] >= CLOSE_AFTER)
        def sync(self):
            log["syncs"] += 1
        def close(self):
            self.shut = True
            log["closed"] += 1
        def lock(self):
            return contextlib.nullcontext()

    def launch(model, data, **kwargs):
        log["launches"] += 1
        return Handle()

    mujoco.viewer.launch_passive = launch
    viewer.require_display = env.require_display = lambda: None  # a display that works (the script's check too)
    atexit.register(lambda: open(LOG_PATH, "w").write(json.dumps(log)))
"""


@pytest.mark.parametrize("close_after, expected", [
    (0, {"launches": 2, "syncs": 2 * (1 + 5), "closed": 2}),  # two episodes of 5 steps, two scenes: two windows
    (4, {"launches": 1, "syncs": 4, "closed": 1}),  # the window closed during the first episode: the end
])
def test_view_runs_episodes_until_done_or_the_window_closes(tmp_path, close_after, expected):
    """The script end to end on a fake viewer (a ``sitecustomize`` replaces the window and the display check)."""
    (tmp_path / "sitecustomize.py").write_text(_FAKE_VIEWER)
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "FAKE_LOG": str(tmp_path / "log.json"),
           "FAKE_CLOSE_AFTER": str(close_after)}
    proc = _script("--policy", "expert", "--episodes", "2", "--max-steps", "5", "--speed", "20", env=env, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "log.json").read_text()) == expected
    if close_after:
        assert "the viewer window was closed" in proc.stdout and "seed 0:" not in proc.stdout
    else:
        assert "seed 0: no success (IDLE), 5 steps, 0.1 s simulated" in proc.stdout
        assert "seed 1: no success" in proc.stdout


def test_view_without_a_display_stops_with_the_error():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = _script("--policy", "zero", "--episodes", "1", env=env)
    assert proc.returncode == 2 and "error: render_mode='human' needs a display" in proc.stderr, proc.stderr
    assert "xvfb-run" in proc.stderr and "Traceback" not in proc.stderr

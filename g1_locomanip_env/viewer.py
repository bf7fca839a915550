"""A live view of a simulation in MuJoCo's passive viewer (the env's ``render_mode="human"``), and a pacer that
keeps a loop at real time.

    require_display()                      # ValueError / RuntimeError naming the problem, before any window
    viewer = LiveViewer(camera="track")
    viewer.sync(sim.model, sim.data)       # opens the window the first time, then shows the present state
    viewer.close()

The passive viewer (``mujoco.viewer.launch_passive``) draws the model and data it is given in a window of its own,
from its own thread; ``sync`` copies the present state to it. Without a display its GLFW start-up fails in that
thread and ``launch_passive`` waits for it for ever, so :func:`require_display` checks first: that a display is
named (``DISPLAY`` / ``WAYLAND_DISPLAY``) and that GLFW can open it. On macOS the viewer needs the ``mjpython``
launcher, which MuJoCo's own error says.

A model rebuilt under the viewer (the env's reset to another scene compiles a new ``MjModel``) gets a new window:
the passive viewer cannot change models. A window the user closed stays closed (:attr:`LiveViewer.window_closed`).
"""

from __future__ import annotations

import math
import os
import re
import sys
import time
import warnings
from collections.abc import Callable, Mapping

import mujoco

__all__ = ["LiveViewer", "RealTimePacer", "display_problem", "require_display"]


def display_problem(environ: Mapping[str, str] | None = None, platform: str | None = None) -> str | None:
    """Why no window can be opened here (no display named), or None. Only a Linux/BSD desktop needs
    ``DISPLAY`` (X11) or ``WAYLAND_DISPLAY``; Windows and macOS always have one."""
    environ = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    if platform.startswith(("win", "cygwin", "darwin")):
        return None
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return None
    return ("render_mode='human' needs a display (DISPLAY and WAYLAND_DISPLAY are unset); use "
            "render_mode='rgb_array' for off-screen frames, or run under a virtual display: xvfb-run -a python ...")


def require_display() -> None:
    """Check that a viewer window can be opened, without opening one.

    Raises:
        ValueError: no display is named (:func:`display_problem`).
        RuntimeError: the display named cannot be opened (GLFW fails to start on it, or is missing).
    """
    problem = display_problem()
    if problem is not None:
        raise ValueError(problem)
    if sys.platform == "darwin":  # GLFW belongs to mjpython's UI thread there; launch_passive checks for it
        return
    wayland = os.environ.get("WAYLAND_DISPLAY")
    shown = f"WAYLAND_DISPLAY={wayland!r}" if wayland else f"DISPLAY={os.environ.get('DISPLAY')!r}"
    try:
        import glfw
    except Exception as exc:  # the package, or its shared library, is missing
        raise RuntimeError(f"render_mode='human' needs GLFW, which did not load ({exc}); use "
                           "render_mode='rgb_array'") from None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ok = glfw.init()  # left initialised on success: the viewer's own init is then a no-op
    if not ok:
        # pyglfw's warnings read "(65550) b'X11: Failed to open display :1'"
        why = "; ".join(re.sub(r"^\(\d+\) b'(.*)'$", r"\1", str(w.message)) for w in caught) or "glfw.init() failed"
        raise RuntimeError(f"render_mode='human' could not open a window on {shown} ({why}); check that the "
                           "display is running and reachable, or use render_mode='rgb_array'")


class LiveViewer:
    """MuJoCo's passive viewer on a model and its data, opened at the first :meth:`sync`.

    Args:
        camera: the scene camera the window starts from (None: MuJoCo's free camera); in the window, Esc frees
            the camera and ``[`` / ``]`` cycle the scene's cameras.
        launch: the function that opens a window (``mujoco.viewer.launch_passive``; tests pass a fake).
    """

    def __init__(self, camera: str | None = None, *, launch: Callable | None = None) -> None:
        self.camera = camera
        self._launch = launch
        self._handle = None
        self._model: mujoco.MjModel | None = None
        self._closed_by_user = False

    @property
    def is_open(self) -> bool:
        """A window is open and running."""
        return self._handle is not None and self._handle.is_running()

    @property
    def window_closed(self) -> bool:
        """The user closed the window (it will not be reopened)."""
        if self._handle is not None and not self._handle.is_running():
            self._closed_by_user = True
        return self._closed_by_user

    def sync(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Show ``data`` now: opens the window the first time, a new one if ``model`` is not the window's (a
        rebuilt scene); nothing once the user has closed it."""
        if self.window_closed:
            return
        if self._handle is not None and self._model is not model:
            self._close_handle()
        if self._handle is None:
            self._open(model, data)
        self._handle.sync()

    def _open(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        launch = self._launch
        if launch is None:
            import mujoco.viewer

            launch = mujoco.viewer.launch_passive
        handle = launch(model, data, show_left_ui=False, show_right_ui=False)
        if self.camera is not None:
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
            if cam_id < 0:
                handle.close()
                raise ValueError(f"camera {self.camera!r} is not in the model")
            with handle.lock():
                handle.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
                handle.cam.fixedcamid = cam_id
        self._handle, self._model = handle, model

    def _close_handle(self) -> None:
        if self._handle is not None:
            self._handle.close()
        self._handle, self._model = None, None

    def close(self) -> None:
        """Close the window (if open)."""
        self._close_handle()


class RealTimePacer:
    """Keeps a loop at ``speed`` x real time: :meth:`wait` sleeps until the wall clock has caught up with the
    simulated time given (scaled by 1 / ``speed``) since the first call after :meth:`reset`.

    A loop slower than that is not sped up and does not sleep; once it is more than ``max_lag_s`` of wall time
    behind, the pacer starts counting afresh from there (no rush to catch up after a stall, e.g. a dragged window).
    """

    def __init__(self, speed: float = 1.0, *, max_lag_s: float = 0.25, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a finite number > 0 (1: real time, 2: twice as fast), got {speed!r}")
        if not (math.isfinite(max_lag_s) and max_lag_s >= 0):
            raise ValueError(f"max_lag_s must be finite and >= 0, got {max_lag_s!r}")
        self.speed, self.max_lag_s = float(speed), float(max_lag_s)
        self._clock, self._sleep = clock, sleep
        self._anchor: tuple[float, float] | None = None  # (wall, sim) of the first call

    def reset(self) -> None:
        """Start counting afresh at the next :meth:`wait` (a new episode: simulated time went back)."""
        self._anchor = None

    def wait(self, sim_time_s: float) -> float:
        """Sleep until wall time matches ``sim_time_s``; returns the time slept (s; negative: how far behind)."""
        now = self._clock()
        if self._anchor is None or sim_time_s < self._anchor[1]:
            self._anchor = (now, sim_time_s)
            return 0.0
        wall0, sim0 = self._anchor
        delay = wall0 + (sim_time_s - sim0) / self.speed - now
        if delay > 0:
            self._sleep(delay)
        elif -delay > self.max_lag_s:
            self._anchor = (now, sim_time_s)
        return delay

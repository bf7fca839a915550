"""Videos of a run, rendered after it: the run records states, worker processes render them, the mp4 is written in
frame order.

    recorder = StateRecorder(sim, Path("out/run.mp4"), camera="capstone", size=(768, 576))
    for k in range(n_ticks):
        ...                          # control tick
        recorder.maybe_capture(k)    # every 20th tick at 25 fps: a copy of data.qpos (~40 floats), no rendering
        sim.step_physics()
    recorder.write()                 # after the run (and after its timings): render in 2 processes, write the mp4

Rendering a frame in software (``MUJOCO_GL=egl`` on llvmpipe, no GPU) costs 0.5-1.5 s of CPU at 768 x 576 with
the floor's reflection, the shadow map and 4x multisampling (the G1's 290k mesh triangles drawn once per pass;
``quality="fast"``, none of them: ~0.06 s), a thousand control ticks' worth; done in the control loop it made
the capstone's 38 s video (966 frames) take most of the run with nothing printed, in the same process as the
controller (whose measured tick times it inflated). Recorded instead:

* What a frame needs of the state is ``qpos``: the robot's free joint and joints and the object's free joint (the
  scene has no mocap bodies; the tables, the target and the lights come from the scene config). Nothing else the
  loop changes at run time is drawn with the default visual options: the grasp weld (``eq_active``, ``eq_data``),
  the object's collision affinity, the pelvis pushes (``xfrc_applied``: arrows only with ``mjVIS_PERTFORCE``), the
  contacts. The tracking camera follows the robot's subtree CoM, a function of ``qpos``.
* Each worker builds its own :class:`~g1_locomanip_env.sim.G1Sim` from the run's ``SceneConfig`` and ``SimConfig``
  (both picklable) and, per frame, sets ``qpos``, runs ``mj_forward`` and calls :meth:`G1Sim.render`, the very
  function the in-loop recorder called: the same compiled model, the same renderer, the same pixels (tested: equal
  arrays, not merely close ones).
* NOTE: the first frame a new renderer draws is not quite the frame it draws of the same state afterwards (up to 4
  grey levels in ~2-5% of the pixels: MuJoCo's / llvmpipe's first-draw set-up; the second and later draws agree
  exactly). :meth:`G1Sim.render` draws one and throws it away when it makes a renderer, so every frame of a video
  is a steady-state one, whichever worker drew it.
* Workers are started with ``spawn`` (fresh interpreters: no forked GL or thread state; a ``multiprocessing``
  pool, which can be terminated at once on Ctrl-C) and get chunks of :data:`CHUNK_FRAMES` states; the parent
  keeps at most two chunks per worker in flight, so memory stays at a few chunks of frames whatever the video's
  length (the in-loop recorder held all of them: ~1.3 GB for the capstone), and writes each chunk as soon as every
  earlier one is written.

NOTE: the in-loop recorder drew ``data`` as ``mj_step`` left it: ``qpos`` already advanced, the body poses still
those of the step's start (``mj_step`` computes positions, then integrates). Its frames lagged the state by one
2 ms physics step; a recorded frame is drawn at the recorded ``qpos`` itself (a 2 ms difference, invisible at
25 fps).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import signal
import sys
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing.pool import AsyncResult
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from g1_locomanip_env.config import SceneConfig, SimConfig
from g1_locomanip_env.sim import RENDER_QUALITIES, G1Sim

__all__ = ["CHUNK_FRAMES", "VIDEO_WORKERS", "RenderSpec", "StateRecorder", "render_states", "write_video"]

#: Worker processes that render a video by default (the machine's 2 cores, once the run is over).
VIDEO_WORKERS = 2
#: States a worker renders per job: large enough to amortise the pickling, small enough to keep memory low.
CHUNK_FRAMES = 25


@dataclass(frozen=True, kw_only=True)
class RenderSpec:
    """What a renderer needs to rebuild the scene of a run and draw it: the run's ``scene`` and ``sim`` configs,
    the ``camera`` (a camera of the scene, e.g. ``"track"``), the frame size in pixels and the ``quality``
    (:data:`~g1_locomanip_env.sim.RENDER_QUALITIES`: with or without reflection, shadow and multisampling)."""

    scene: SceneConfig
    sim: SimConfig
    camera: str = "track"
    width: int = 640
    height: int = 480
    quality: str = "full"

    def __post_init__(self) -> None:
        if not isinstance(self.scene, SceneConfig):
            raise ValueError(f"RenderSpec.scene must be a SceneConfig, got {type(self.scene).__name__}")
        if not isinstance(self.sim, SimConfig):
            raise ValueError(f"RenderSpec.sim must be a SimConfig, got {type(self.sim).__name__}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 16 <= value <= 4096:
                raise ValueError(f"RenderSpec.{name} must be an int in [16, 4096] (pixels), got {value!r}")
        if self.quality not in RENDER_QUALITIES:
            raise ValueError(f"RenderSpec.quality must be one of {list(RENDER_QUALITIES)}, got {self.quality!r}")

    @classmethod
    def of(cls, sim: G1Sim, camera: str = "track", size: tuple[int, int] = (640, 480),
           quality: str = "full") -> RenderSpec:
        """The spec of ``sim``'s present scene, checked: ``camera`` must be one of ``sim.cameras``."""
        if camera not in sim.cameras:
            raise ValueError(f"camera must be one of {sim.cameras}, got {camera!r}")
        if len(size) != 2:
            raise ValueError(f"size must be (width, height) in pixels, got {size!r}")
        return cls(scene=sim.scene, sim=sim.config, camera=camera, width=size[0], height=size[1], quality=quality)


# ---------------------------------------------------------------------------------------------------- rendering
class _Renderer:
    """A scene rebuilt from a :class:`RenderSpec` that draws states (one per process)."""

    def __init__(self, spec: RenderSpec) -> None:
        self.spec = spec
        self.sim = G1Sim(spec.scene, spec.sim)
        if spec.camera not in self.sim.cameras:
            raise ValueError(f"camera must be one of {self.sim.cameras}, got {spec.camera!r}")

    def render(self, states: NDArray[np.float64]) -> NDArray[np.uint8]:
        """Frames (n, height, width, 3) of ``states`` (n, nq): ``qpos``, ``mj_forward``, :meth:`G1Sim.render`."""
        sim, s = self.sim, self.spec
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != sim.model.nq:
            raise ValueError(f"states must be (n, nq = {sim.model.nq}) qpos rows, got shape {states.shape}")
        frames = np.empty((len(states), s.height, s.width, 3), dtype=np.uint8)
        for i, qpos in enumerate(states):
            sim.data.qpos[:] = qpos
            mujoco.mj_forward(sim.model, sim.data)
            frames[i] = sim.render(s.camera, s.width, s.height, quality=s.quality)
        return frames

    def close(self) -> None:
        self.sim.close()


#: the renderer of a worker process (built once, by the pool's initializer)
_WORKER: dict[str, _Renderer] = {}


def _init_worker(spec: RenderSpec) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it terminates the pool
    _WORKER["renderer"] = _Renderer(spec)


def _render_job(states: NDArray[np.float64]) -> NDArray[np.uint8]:
    return _WORKER["renderer"].render(states)


def render_states(
    spec: RenderSpec, states: NDArray[np.float64], *, workers: int = VIDEO_WORKERS, chunk: int = CHUNK_FRAMES
) -> Iterator[NDArray[np.uint8]]:
    """The frames of ``states`` (n, nq) ``qpos`` rows, in order, as chunks (k, height, width, 3) of at most
    ``chunk`` frames. ``workers`` > 1: rendered in that many ``spawn`` ed processes (at most two chunks per worker
    in flight; the workers ignore SIGINT); 1: in this process. A worker's exception propagates, and on any exit
    before the end (an error, Ctrl-C, a consumer that stops) the workers are terminated."""
    for name, value in (("workers", workers), ("chunk", chunk)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2:
        raise ValueError(f"states must be (n, nq) qpos rows, got shape {states.shape}")
    pieces = [states[i : i + chunk] for i in range(0, len(states), chunk)]
    if not pieces:
        return
    if workers == 1 or len(pieces) == 1:
        renderer = _Renderer(spec)
        try:
            for piece in pieces:
                yield renderer.render(piece)
        finally:
            renderer.close()
        return
    workers = min(workers, len(pieces))
    pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(spec,))
    try:
        pending: deque[AsyncResult] = deque()
        todo = iter(pieces)
        for piece in todo:
            pending.append(pool.apply_async(_render_job, (piece,)))
            if len(pending) >= 2 * workers:
                break
        while pending:
            frames = pending.popleft().get()
            piece = next(todo, None)
            if piece is not None:
                pending.append(pool.apply_async(_render_job, (piece,)))
            yield frames
        pool.close()
        pool.join()
    finally:
        pool.terminate()  # an error or Ctrl-C (or a consumer that stopped early): the workers go at once


def write_video(
    path: Path,
    spec: RenderSpec,
    states: NDArray[np.float64],
    fps: float,
    *,
    workers: int = VIDEO_WORKERS,
    progress: bool | None = None,
) -> int:
    """Render ``states`` (:func:`render_states`) and write them to the mp4 ``path`` at ``fps`` frames per second,
    in order (the parent directory is created). ``progress``: a bar of frames on stderr (None: when stderr is a
    terminal). Returns the number of frames written."""
    import imageio.v2 as imageio
    from tqdm import tqdm

    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be finite and > 0, got {fps!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    disable = None if progress is None else not progress
    with tqdm(total=len(states), desc=f"video {path.name}", unit="frame", file=sys.stderr, disable=disable,
              dynamic_ncols=True) as bar, imageio.get_writer(path, fps=fps) as writer:
        for frames in render_states(spec, states, workers=workers):
            for frame in frames:
                writer.append_data(frame)
            n += len(frames)
            bar.update(len(frames))
    return n


# ---------------------------------------------------------------------------------------------------- recording
class StateRecorder:
    """Records a run's states for a video at ``fps`` (every ``round(1 / (fps * timestep))`` ticks) and writes it
    after the run (:func:`write_video`: ``workers`` processes, a progress bar when ``progress``; None: when stderr
    is a terminal). With ``path`` None it records nothing.

    ``camera`` is one of the scene's cameras; ``size`` is (width, height) in pixels (multiples of 16: the video
    encoder takes them as they are); ``quality`` with or without reflection, shadow and multisampling
    (:data:`~g1_locomanip_env.sim.RENDER_QUALITIES`). The scene is the sim's when the recorder is made (a scene
    change during the run, as :meth:`G1Sim.reset` with another scene, is not followed).
    """

    def __init__(
        self,
        sim: G1Sim,
        path: Path | None,
        fps: int = 25,
        *,
        camera: str = "track",
        size: tuple[int, int] = (640, 480),
        workers: int = VIDEO_WORKERS,
        progress: bool | None = None,
        quality: str = "full",
    ) -> None:
        if not isinstance(fps, int) or isinstance(fps, bool) or fps < 1:
            raise ValueError(f"fps must be an integer >= 1, got {fps!r}")
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.sim, self.path = sim, None if path is None else Path(path)
        self.spec = RenderSpec.of(sim, camera, size, quality)
        self.every = max(1, round(1.0 / (fps * sim.timestep)))
        self.fps, self.workers, self.progress = fps, workers, progress
        self._states: list[NDArray[np.float64]] = []

    @property
    def states(self) -> NDArray[np.float64]:
        """The recorded ``qpos`` rows (n, nq)."""
        return np.array(self._states).reshape(len(self._states), self.sim.model.nq)

    def maybe_capture(self, tick: int) -> None:
        """Record the present ``qpos`` if ``tick`` is a frame's (a copy; nothing is rendered now)."""
        if self.path is not None and tick % self.every == 0:
            self._states.append(self.sim.data.qpos.copy())

    def write(self) -> None:
        """Render the recorded states and write the mp4 (nothing without a path or states)."""
        if self.path is not None and self._states:
            write_video(self.path, self.spec, self.states, self.fps, workers=self.workers, progress=self.progress)

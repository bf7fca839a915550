"""Videos rendered after the run (g1_locomanip_env.video): recorded states rendered in worker processes give the
in-loop renderer's frames exactly, in order; the mp4 has one frame per recorded state; a scenario's wall time
does not include the rendering."""

import time

import imageio.v2 as imageio
import numpy as np
import pytest

import g1_locomanip_env.video as video
from g1_locomanip_env.scenarios import run_capstone
from g1_locomanip_env.sim import G1Sim
from g1_locomanip_env.video import RenderSpec, StateRecorder, render_states

SIZE = (160, 128)  # multiples of 16: the encoder takes them as they are


@pytest.fixture(scope="module")
def falling_run(tmp_path_factory):
    """0.28 s of the robot collapsing without torques (large motions: every frame differs), recorded at 25 fps,
    each recorded state also rendered in the loop, at that state (``mj_forward`` first), by a renderer past its
    first frame."""
    sim = G1Sim()
    recorder = StateRecorder(sim, tmp_path_factory.mktemp("video") / "fall.mp4", camera="track", size=SIZE)
    in_loop = []
    for k in range(140):
        recorder.maybe_capture(k)
        if k % recorder.every == 0:
            sim.forward()  # the kinematics of the present qpos (mj_step leaves those of the step's start)
            in_loop.append(sim.render("track", *SIZE))
        sim.step_physics()
    yield sim, recorder, np.stack(in_loop)
    sim.close()


def test_worker_frames_are_the_in_loop_frames_exactly(falling_run):
    sim, recorder, in_loop = falling_run
    assert recorder.every == 20 and recorder.states.shape == (7, sim.model.nq)
    # two spawned workers, chunks of 2: the chunks come back in order even if a worker finishes out of turn
    chunks = list(render_states(recorder.spec, recorder.states, workers=2, chunk=2))
    assert [len(c) for c in chunks] == [2, 2, 2, 1]
    frames = np.concatenate(chunks)
    assert frames.shape == (7, SIZE[1], SIZE[0], 3) and frames.dtype == np.uint8
    np.testing.assert_array_equal(frames, in_loop)  # the same model, renderer and state: the same pixels
    # in this process too, and the robot moved: every frame is its own
    np.testing.assert_array_equal(np.concatenate(list(render_states(recorder.spec, recorder.states[:3], workers=1))),
                                  in_loop[:3])
    assert all(not np.array_equal(a, b) for a, b in zip(frames[:-1], frames[1:], strict=True))


def test_the_mp4_has_a_frame_per_state_in_order(falling_run):
    _, recorder, in_loop = falling_run
    recorder.write()
    decoded = np.stack(imageio.mimread(recorder.path))
    assert decoded.shape == in_loop.shape
    # lossy encoding: each decoded frame is closest to its own rendered frame, not to a neighbour
    error = np.abs(decoded.astype(float)[:, None] - in_loop.astype(float)[None]).mean(axis=(2, 3, 4))  # (7, 7)
    np.testing.assert_array_equal(error.argmin(axis=1), np.arange(len(in_loop)))
    assert error.diagonal().max() < 5.0  # mean grey levels, of 255 (small frames compress coarsely)


def test_fast_quality_draws_no_reflection_or_shadow_and_the_workers_agree(falling_run):
    """``quality="fast"``: the workers' frames are the in-loop fast frames; they differ from the full ones where
    the floor reflected and the shadow fell, and a full frame after a fast one (the same cached renderer) is the
    full frame again."""
    sim, recorder, in_loop = falling_run
    states = recorder.states[:2]
    spec = RenderSpec(scene=recorder.spec.scene, sim=recorder.spec.sim, camera="track", width=SIZE[0],
                      height=SIZE[1], quality="fast")
    fast = np.concatenate(list(render_states(spec, states, workers=1)))
    for i, qpos in enumerate(states):
        sim.data.qpos[:] = qpos
        sim.forward()
        np.testing.assert_array_equal(sim.render("track", *SIZE, quality="fast"), fast[i])
        np.testing.assert_array_equal(sim.render("track", *SIZE), in_loop[i])  # full again
        changed = np.abs(fast[i].astype(int) - in_loop[i].astype(int)).max(axis=2) > 8
        assert 0.005 < changed.mean() < 0.95  # the floor (its reflection) and the shadow, not the whole picture
    with pytest.raises(ValueError, match=r"quality must be one of \['full', 'fast'\]"):
        sim.render("track", *SIZE, quality="draft")
    with pytest.raises(ValueError, match="RenderSpec.quality must be one of"):
        RenderSpec(scene=spec.scene, sim=spec.sim, quality="draft")


def test_recording_needs_a_path_and_checks_its_arguments(sim, tmp_path):
    recorder = StateRecorder(sim, None)
    recorder.maybe_capture(0)
    recorder.write()
    assert recorder.states.shape == (0, sim.model.nq)
    for kwargs, match in [({"fps": 0}, "fps must be an integer >= 1"), ({"camera": "drone"}, "camera must be one of"),
                          ({"size": (8, 8)}, r"RenderSpec.width must be an int in \[16, 4096\]"),
                          ({"workers": 0}, "workers must be an integer >= 1")]:
        with pytest.raises(ValueError, match=match):
            StateRecorder(sim, tmp_path / "x.mp4", **kwargs)
    spec = RenderSpec.of(sim, "track", SIZE)
    with pytest.raises(ValueError, match=r"states must be \(n, nq = \d+\) qpos rows, got shape \(2, 3\)"):
        list(render_states(spec, np.zeros((2, 3)), workers=1))
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        list(render_states(spec, np.zeros((2, sim.model.nq)), workers=0))
    assert list(render_states(spec, np.zeros((0, sim.model.nq)))) == []


def test_the_capstone_wall_time_leaves_the_video_out(tmp_path, monkeypatch):
    """The video is written after the timed loop: a slow writer does not show in ``wall_time_s``."""
    written = {}

    def slow_writer(path, spec, states, fps, **kwargs):
        time.sleep(2.0)
        written.update(path=path, spec=spec, states=states.copy(), fps=fps)

    monkeypatch.setattr(video, "write_video", slow_writer)
    t0 = time.perf_counter()
    result = run_capstone(seed=0, max_seconds=0.2, video=tmp_path / "cap.mp4")
    total = time.perf_counter() - t0
    assert total > 2.0 and result["wall_time_s"] < total - 2.0
    assert written["path"] == tmp_path / "cap.mp4" and written["fps"] == 25
    assert (written["spec"].camera, written["spec"].width, written["spec"].height) == ("capstone", 768, 576)
    assert written["states"].shape[0] == 5  # ticks 0, 20, 40, 60, 80 of 100
    sim = G1Sim(written["spec"].scene)
    np.testing.assert_array_equal(written["states"][0], sim.data.qpos)  # the first: the stand keyframe

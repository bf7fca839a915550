"""The LeRobot export (g1_locomanip_env.lerobot_export, scripts/export_lerobot.py): a tiny Minari dataset written
by lerobot's own writer and read back by lerobot's dataset class gives the same observations, actions, rewards and
episode ends bit for bit. lerobot pins torch<2.11, so these run in their own venv (.ci/run: .venv-lerobot); in a
venv without lerobot only the clear-error test runs."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from g1_locomanip_env.bc import find_dataset
from g1_locomanip_env.demos import CollectRequest, collect
from g1_locomanip_env.lerobot_export import PROVENANCE_FILE, TASK_TEXT, export_lerobot

ROOT = Path(__file__).resolve().parents[1]
HAVE_LEROBOT = importlib.util.find_spec("lerobot") is not None
needs_lerobot = pytest.mark.skipif(not HAVE_LEROBOT, reason="lerobot is installed in its own venv (.ci/run)")
# lerobot's writer and its datasets library convert the (1,) features to scalars and the bools to uint8 for their
# statistics, with warnings of their own
pytestmark = pytest.mark.filterwarnings("ignore:Conversion of an array with ndim > 0:DeprecationWarning",
                                        "ignore:Converting input from bool:RuntimeWarning")


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    """Two 30-step task-mode episodes of the nominal scene (seeds 3 and 4)."""
    out = tmp_path_factory.mktemp("demos")
    collect(CollectRequest(out=out, episodes=2, seed=3, action_mode="task", nominal=True, max_steps=30, workers=1),
            progress=False)
    return out


@needs_lerobot
def test_round_trip_through_lerobots_dataset_class_is_bitwise(demos, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "lerobot"
    summary = export_lerobot(demos, out, log=lambda _: None)
    assert summary["episodes"] == 2 and summary["frames"] == 60 and summary["fps"] == 50
    assert summary["repo_id"] == "g1/locomanip-expert-v0" and summary["action_mode"] == "task"
    assert not list(tmp_path.glob(".*.build"))  # written aside, moved into place
    ds = LeRobotDataset(summary["repo_id"], root=out)
    assert ds.num_episodes == 2 and ds.num_frames == 60 and ds.fps == 50
    for key, shape, dtype in [("observation.state", (88,), "float32"), ("action", (7,), "float32"),
                              ("next.reward", (1,), "float32"), ("next.done", (1,), "bool"),
                              ("next.success", (1,), "bool")]:
        assert tuple(ds.features[key]["shape"]) == shape and ds.features[key]["dtype"] == dtype
    source = find_dataset(demos)
    frame = 0
    for e, episode in enumerate(source.iterate_episodes()):
        steps = len(episode.actions)
        rows = [ds[frame + t] for t in range(steps)]
        got = {key: np.stack([r[key].numpy() for r in rows]).reshape(steps, -1) for key in  # (1,): read as scalars
               ("observation.state", "action", "next.reward", "next.done", "next.success")}
        np.testing.assert_array_equal(got["observation.state"], episode.observations[:-1])
        np.testing.assert_array_equal(got["action"], episode.actions)
        np.testing.assert_array_equal(got["next.reward"][:, 0], np.asarray(episode.rewards, dtype=np.float32))
        assert got["next.done"][:, 0].tolist() == [False] * (steps - 1) + [True]  # truncated by max_steps at 30
        np.testing.assert_array_equal(got["next.success"][:, 0], np.asarray(episode.infos["success"][1:]))
        assert [int(r["episode_index"]) for r in rows] == [e] * steps
        assert [int(r["frame_index"]) for r in rows] == list(range(steps))
        np.testing.assert_allclose([float(r["timestamp"]) for r in rows], np.arange(steps) / 50, atol=1e-6)
        assert {r["task"] for r in rows} == {TASK_TEXT}
        frame += steps
    provenance = json.loads((out / PROVENANCE_FILE).read_text())
    assert [ep["seed"] for ep in provenance["episodes"]] == [3, 4]
    assert [ep["steps"] for ep in provenance["episodes"]] == [30, 30]
    assert provenance["source_metadata"]["action_mode"] == "task"
    assert json.loads(provenance["source_metadata"]["env_spec"])["id"] == "G1LocoManip-v0"


@needs_lerobot
def test_export_errors_leave_nothing_behind(demos, tmp_path):
    out = tmp_path / "lerobot"
    out.mkdir()
    with pytest.raises(FileExistsError, match="exists: choose another directory or pass overwrite=True"):
        export_lerobot(demos, out, log=lambda _: None)
    with pytest.raises(ValueError, match="no successful episode out of 2"):  # 30-step episodes are not successes
        export_lerobot(demos, tmp_path / "none", successful_only=True, log=lambda _: None)
    with pytest.raises(ValueError, match="task must be a non-empty string"):
        export_lerobot(demos, tmp_path / "none", task=" ", log=lambda _: None)
    with pytest.raises(ValueError, match="no Minari dataset here"):
        export_lerobot(tmp_path / "empty", tmp_path / "none", log=lambda _: None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lerobot"]
    summary = export_lerobot(demos, out, overwrite=True, repo_id="me/g1-demos", task="carry the box",
                             log=lambda _: None)
    assert summary["repo_id"] == "me/g1-demos" and summary["frames"] == 60
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["robot_type"] == "unitree_g1_23dof" and info["fps"] == 50 and info["total_episodes"] == 2


@needs_lerobot
def test_the_script_exports_and_reports(demos, tmp_path):
    out, js = tmp_path / "lerobot", tmp_path / "summary.json"
    run = subprocess.run([sys.executable, str(ROOT / "scripts" / "export_lerobot.py"), str(demos), str(out),
                          "--json", str(js)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "wrote 2 episodes, 60 frames at 50 fps as LeRobot dataset g1/locomanip-expert-v0" in run.stdout
    assert json.loads(js.read_text())["frames"] == 60
    again = subprocess.run([sys.executable, str(ROOT / "scripts" / "export_lerobot.py"), str(demos), str(out)],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "exists" in again.stderr


@pytest.mark.skipif(HAVE_LEROBOT, reason="checks the error where lerobot is not installed")
def test_without_lerobot_the_export_says_how_to_install_it(demos, tmp_path):
    with pytest.raises(ImportError, match=r"venv of its own.*\.\[lerobot\]"):
        export_lerobot(demos, tmp_path / "lerobot", log=lambda _: None)
    assert not (tmp_path / "lerobot").exists()

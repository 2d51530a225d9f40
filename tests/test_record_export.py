"""export --to lerobot: runs when the optional extra is installed (pip install -e ".[lerobot]")."""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from teledex_rt.record import DemoFile, RecordingError  # noqa: E402
from teledex_rt.record.episodes import EpisodeLayout, TickRecord  # noqa: E402
from teledex_rt.record.export import export_lerobot  # noqa: E402

HAVE_LEROBOT = importlib.util.find_spec("lerobot") is not None


def small_file(path: str) -> None:
    env = {"env_name": "teledex-rt/test", "env_kwargs": {"robot": "test", "joints": ["a", "b"], "hand_joints": []}}
    with DemoFile(path, env, EpisodeLayout(n=2, cameras=(("scene", 8, 12),))) as d:
        for ep in range(2):
            w = d.begin({"task": f"task {ep}"})
            for k in range(100):  # 1 s at 100 Hz, images at 10 Hz
                t = k * 0.01
                w.add_tick(TickRecord(t, np.array([t, -t]), np.zeros(2), np.array([t, 0, 0.3]),
                                      np.array([1.0, 0, 0, 0]), None, "tracking", np.array([t, -t]) + 0.1))
                if k % 10 == 0:
                    w.add_image("scene", t, np.full((8, 12, 3), k, np.uint8))
            d.keep()


@pytest.mark.skipif(not HAVE_LEROBOT, reason="the lerobot extra is not installed")
def test_export_lerobot(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = str(tmp_path / "d.hdf5")
    small_file(src)
    out = tmp_path / "lr"
    assert "2 episodes, 40 frames at 20 fps" in export_lerobot(src, out, fps=20)
    ds = LeRobotDataset("local/teledex", root=out)
    assert ds.num_episodes == 2 and len(ds) == 40 and ds.fps == 20
    fr = ds[21]  # episode 1, t = 0.05 s
    assert fr["task"] == "task 1"
    np.testing.assert_allclose(fr["action"].numpy(), [0.05 + 0.1, -0.05 + 0.1], atol=1e-6)
    assert tuple(fr["observation.images.scene"].shape) == (3, 8, 12)


@pytest.mark.skipif(HAVE_LEROBOT, reason="lerobot is installed")
def test_export_without_lerobot_names_the_extra(tmp_path):
    src = str(tmp_path / "d.hdf5")
    small_file(src)
    with pytest.raises(RecordingError, match=r"pip install 'teledex-rt\[lerobot\]'"):
        export_lerobot(src, tmp_path / "lr")

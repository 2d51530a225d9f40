"""--video: an MP4 of the MuJoCo scene, at 30 fps of trace time, never over an existing file."""

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("imageio_ffmpeg")

from teledex_rt.link.phone import app_frame  # noqa: E402
from teledex_rt.link.synth import write_trace  # noqa: E402

CLI = [sys.executable, "-m", "teledex_rt.cli"]


def test_replay_writes_a_video_of_the_scene(tmp_path):
    import imageio_ffmpeg

    R = np.eye(3)
    frames = [(i / 60, app_frame(R, [0, 0.05 * min(1.0, i / 60), 0], button=i > 10)) for i in range(90)]
    trace = tmp_path / "t.jsonl"
    write_trace(frames, trace)
    video = tmp_path / "scene.mp4"
    r = subprocess.run(CLI + ["replay", str(trace), "--out", str(tmp_path / "ticks.jsonl"), "--tail", "0.5",
                              "--video", str(video)], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, MUJOCO_GL="egl"))
    assert r.returncode == 0, r.stderr
    reader = imageio_ffmpeg.read_frames(str(video))
    meta = reader.__next__()
    assert tuple(meta["size"]) == (640, 480) and abs(meta["fps"] - 30) < 0.5
    images = [np.frombuffer(f, np.uint8).reshape(480, 640, 3) for f in reader]
    span = 90 / 60 + 0.05 + 0.5  # the trace and its tail [s]
    assert abs(len(images) - 30 * span) <= 2
    assert images[0].std() > 5 and np.abs(images[-1].astype(int) - images[0]).mean() > 0.05  # the arm moved

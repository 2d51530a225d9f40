"""`record --from-trace --actions`: times from the trace's start; robomimic's default keys are written."""

import os
import subprocess
import sys

import h5py
import numpy as np

from teledex_rt.link.phone import app_frame
from teledex_rt.link.synth import write_trace

CLI = [sys.executable, "-m", "teledex_rt.cli"]


def test_actions_are_relative_to_the_trace_and_robomimic_keys_are_there(tmp_path):
    R = np.eye(3)
    frames = [(i / 60, app_frame(R, [0, 0.03 * min(1.0, i / 60), 0], button=i > 20)) for i in range(240)]
    trace = tmp_path / "late.jsonl"
    write_trace(frames, trace, t_connect=1234.5)  # a capture starts at the server's uptime
    out = tmp_path / "demos.hdf5"
    r = subprocess.run(CLI + ["record", "--robot", "xarm7", "--from-trace", str(trace), "--out", str(out), "--actions",
                              "0.5:start,2.5:stop,3.0:start,3.9:stop,60:start"],
                       capture_output=True, text=True, timeout=120, env=dict(os.environ, MUJOCO_GL="egl"))
    assert r.returncode == 0, r.stderr
    assert "60:start is after the end of the trace" in r.stdout
    with h5py.File(out, "r") as f:
        g = f["data/demo_0"]
        t = g["obs/t"][()]
        assert 1.9 < t[-1] - t[0] < 2.1 and abs(t[0] - (1234.5 + 0.5)) < 0.01  # 0.5 s to 2.5 s of the trace
        n = g.attrs["num_samples"]
        assert g["rewards"].shape == (n,) and not g["rewards"][()].any()
        dones = g["dones"][()]
        assert dones.shape == (n,) and dones[-1] == 1 and dones[:-1].sum() == 0
        demos = sorted(f["data"])
        train = [x.decode() for x in f["mask/train"][()]]
        valid = [x.decode() for x in f["mask/valid"][()]]
        assert sorted(train + valid) == demos and len(valid) == 1


def test_live_cameras_never_slow_the_control_loop(tmp_path):
    """Issue 17: software rendering on the control thread held a live recording at ~5 Hz. The cameras
    render on their own thread now: the loop keeps (well over half) its 500 Hz while images arrive."""
    import socket
    import time

    from teledex_rt.link.phone import ScriptedPhone

    cfg = tmp_path / "rec.toml"
    cfg.write_text('[cameras]\nnames = ["scene", "wrist"]\nrate = 5.0\nwidth = 320\nheight = 240\n')
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "cams.hdf5"
    proc = subprocess.Popen(CLI + ["record", "--robot", "xarm7", "--out", str(out), "--record-config", str(cfg),
                                   "--host", "127.0.0.1", "--port", str(port), "--no-qr", "--duration", "5",
                                   "--actions", "0.5:start,4.5:stop"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MUJOCO_GL="egl"))
    try:
        t_end = time.monotonic() + 30
        while True:
            try:
                phone = ScriptedPhone(f"ws://127.0.0.1:{port}").connect()
                break
            except OSError:
                assert time.monotonic() < t_end and proc.poll() is None, proc.communicate()
                time.sleep(0.1)
        R = np.eye(3)
        phone.play([app_frame(R, [0, 0.02 * min(1.0, i / 60), 0], button=i > 20) for i in range(240)])
        phone.close()
        stdout, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, stdout + err
    with h5py.File(out, "r") as f:
        g = f["data/demo_0"]
        t = g["obs/t"][()]
        span = t[-1] - t[0]
        assert len(t) > 0.5 * 500 * span  # the 500 Hz loop kept its rate (it was ~5 Hz)
        n_img = g["obs/scene_image"].shape[0]
        assert n_img >= 2 and g["obs/wrist_image"].shape[0] == n_img
        assert g["obs/scene_image"][()].std() > 1.0  # a real picture
        assert abs(g.attrs["camera_rate_achieved"] - n_img / span) < 0.5  # [Hz], what the episode holds

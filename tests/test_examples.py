"""The examples run, headless, against a scripted phone (as CI runs them)."""

import os
import subprocess
import sys
import time

import numpy as np

from conftest import free_port
from teledex_rt.link.phone import ScriptedPhone, app_frame

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _connect(port: int, timeout: float = 20.0) -> ScriptedPhone:
    t_end = time.monotonic() + timeout
    while True:
        try:
            return ScriptedPhone(f"ws://127.0.0.1:{port}/", open_timeout=1).connect()
        except OSError:
            if time.monotonic() > t_end:
                raise
            time.sleep(0.1)


def test_teledex_style_mocap_script_follows_the_phone():
    src = open(os.path.join(ROOT, "examples", "mocap_follow.py")).read()
    assert "import teledex_rt as teledex  # was: import teledex" in src
    port = free_port()
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("DISPLAY", None)
    proc = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, "examples", "mocap_follow.py"), "--port", str(port),
         "--seconds", "4", "--headless"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )
    try:
        phone = _connect(port)
        with phone:
            phone.play([app_frame(np.eye(3), [0.002 * i, -0.001 * i, 0.1]) for i in range(60)], rate=60)
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert f":{port}" in out  # the pairing text was printed
    line = [x for x in out.splitlines() if x.startswith("final eef_target position:")][-1]
    pos = np.array([float(v) for v in line.split(":")[1].split()])
    np.testing.assert_allclose(pos, [0.118, -0.059, 0.6], atol=1e-6)


def _cli(*args, timeout=180):
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("DISPLAY", None)
    return subprocess.run([sys.executable, "-m", "teledex_rt.cli", *args], capture_output=True, text=True,
                          env=env, timeout=timeout)


def test_demo_runs_the_pipeline_headless_and_writes_its_pictures(tmp_path):
    r = _cli("demo", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert "tracking jumps gated: 1" in out  # the bundled relocalisation jump
    assert "stale stream x1" in out  # the bundled dropout
    assert "IK fallbacks 0" in out
    for name in ("demo_arm.png", "demo_arm_scene.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    digest = [x for x in out.splitlines() if "digest" in x]
    again = _cli("demo", "--out", str(tmp_path), "--no-render", "--replace")  # the folder holds the first run's
    assert again.returncode == 0, again.stdout + again.stderr
    assert digest == [x for x in again.stdout.splitlines() if "digest" in x]  # deterministic


def test_link_demo_runs_headless_and_writes_its_pictures(tmp_path):
    r = _cli("demo", "--link", "--speed", "4", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "frames sent 684, taken 684" in r.stdout
    for name in ("demo_link.png", "demo_scene.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_replay_writes_byte_identical_ticks(tmp_path):
    from teledex_rt.link.synth import bundled_trace

    outs = []
    for k in range(2):
        out = tmp_path / f"ticks{k}.jsonl"
        r = _cli("replay", bundled_trace(), "--robot", "so100", "--out", str(out))
        assert r.returncode == 0, r.stderr
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    import json

    lines = [json.loads(x) for x in outs[0].decode().splitlines()]
    assert set(lines[0]) >= {"t", "q", "dq", "ee_pos", "ee_quat", "target_pos", "status"}
    assert {x["status"] for x in lines} == {"idle", "tracking", "hold"}


def test_retarget_and_hand_demo_from_the_command_line(tmp_path):
    import numpy as np

    from conftest import DATA

    out = tmp_path / "q.npy"
    r = _cli("retarget", os.path.join(DATA, "human_hand_world_landmarks.npy"), "--hand", "allegro_right",
             "--out", str(out))
    assert r.returncode == 0, r.stderr
    q = np.load(out)
    assert q.shape == (621, 16) and np.isfinite(q).all()
    r = _cli("demo", "--hand", "--no-render", "--out", str(tmp_path / "hand"))  # a new folder (tmp_path holds q.npy)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "hand (allegro_right, 16 joints)" in r.stdout and "limit violations 0" in r.stdout

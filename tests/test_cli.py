"""`teledex-rt serve` and `teledex-rt trace`, run as a user would, against a real phone."""

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np

from conftest import free_port, frame
from test_examples import _connect

CLI = [sys.executable, "-m", "teledex_rt.cli"]


def test_serve_shows_the_qr_status_and_captures_a_trace(tmp_path, hand_world):
    port = free_port()
    cap = tmp_path / "cap.jsonl"
    proc = subprocess.Popen(
        CLI + ["serve", "--host", "127.0.0.1", "--port", str(port), "--capture", str(cap), "--duration", "3",
               "--status-every", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        phone = _connect(port)
        phone.play([frame(i, world_landmarks=hand_world[i]) for i in range(60)], rate=60)
        phone.send("not json")
        time.sleep(0.6)
        phone.close()
        out, _ = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert f"127.0.0.1:{port}" in out
    assert "\u2588" in out or "\u2580" in out  # the QR code
    status = [x for x in out.splitlines() if x.startswith("peer 127.0.0.1:")]
    assert status, out
    assert "fps" in status[-1] and "drops: not_json=1" in status[-1] and "hand: yes" in status[-1]
    assert "stopped. 60 frames taken" in out
    r = subprocess.run(CLI + ["trace", str(cap)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "60 samples" in r.stdout and "60 with a hand" in r.stdout and "not_json" in r.stdout


def test_serve_on_a_busy_port_is_a_clear_error_or_takes_the_next_port():
    port = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        r = subprocess.run(CLI + ["serve", "--host", "127.0.0.1", "--port", str(port), "--duration", "0.1"],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 2
        assert f"port {port}" in r.stderr and f"pid {os.getpid()}" in r.stderr and "--next-free-port" in r.stderr
        r = subprocess.run(CLI + ["serve", "--host", "127.0.0.1", "--port", str(port), "--next-free-port",
                                  "--no-qr", "--duration", "0.1"], capture_output=True, text=True, timeout=30)
        assert r.returncode == 0, r.stderr
        assert f"port {port} is busy: listening on port" in r.stdout


def test_bad_config_on_the_command_line_names_the_field():
    r = subprocess.run(CLI + ["serve", "--port", "0", "--stale-after", "-1"], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and "link.stale_after" in r.stderr and "allowed" in r.stderr


def test_sim_drives_the_arm_from_a_real_phone_connection():
    """`teledex-rt sim`, headless: a scripted phone presses the deadman and moves up 5 cm."""
    from teledex_rt.link.phone import app_frame

    port = free_port()
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("DISPLAY", None)
    proc = subprocess.Popen(CLI + ["sim", "--robot", "xarm7", "--headless", "--host", "127.0.0.1", "--port",
                                   str(port), "--no-qr", "--duration", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        phone = _connect(port)
        frames = [app_frame(np.eye(3), [0, 0, 0], button=False)] * 20  # released first: engaging needs a press
        frames += [app_frame(np.eye(3), [0, 0.05 * min(1.0, i / 60), 0], button=True) for i in range(150)]
        phone.play(frames, rate=60)
        phone.close()
        out, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    line = [x for x in out.splitlines() if "deadline misses" in x][-1]
    assert "engaged 1x" in line and "disconnect" in line
    final = np.array([float(v) for v in line.split("final EE position [")[1].split("]")[0].split(",")])
    # home EE (0.332, 0, 0.470) m; the phone went 5 cm up (its +y): the robot goes 5 cm up (+z)
    np.testing.assert_allclose(final, [0.332, 0.0, 0.520], atol=0.006)


def test_run_plays_a_trace_in_real_time_into_mujoco_and_never_overwrites_its_output(tmp_path):
    """`run --driver sim --trace`: the live loop on the wall clock, TICKS with the measured joints;
    an existing --out is refused in one line and left as it was."""
    from teledex_rt.link.synth import bundled_trace

    out = tmp_path / "ticks.jsonl"
    env = dict(os.environ, MUJOCO_GL="egl")
    args = ["run", "--robot", "xarm7", "--driver", "sim", "--trace", bundled_trace(), "--duration", "2.5",
            "--quiet", "--out", str(out)]
    r = subprocess.run(CLI + args, capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    # on the wall clock: never faster than 500 Hz, and the ticks span the 2.5 s (a loaded machine misses
    # deadlines, counted as misses, so there may be fewer than 1250)
    t = [x["t"] for x in lines]
    assert 250 < len(lines) < 1300 and 2.2 < t[-1] - t[0] < 2.8, (len(lines), t[-1] - t[0])
    assert all(len(t["q_measured"]) == 7 for t in lines)
    assert any(t["status"] == "tracking" for t in lines)  # the trace presses the deadman at 1 s
    before = out.read_bytes()
    r = subprocess.run(CLI + args, capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr
    assert out.read_bytes() == before

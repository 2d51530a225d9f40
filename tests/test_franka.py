"""`teledex-rt run --driver franka` end to end: a scripted phone over the real WebSocket link ->
pipeline -> pylibfranka (libfranka's own client) -> franky-sim (a libfranka-protocol server with
MuJoCo behind it, in its own process). Every check reads what the robot *measured*."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("pylibfranka")
pytest.importorskip("franky_sim")

from teledex_rt.config import ControllerConfig  # noqa: E402
from teledex_rt.ik import KinematicModel  # noqa: E402
from conftest import connect_phone, free_port  # noqa: E402
from teledex_rt.link.phone import app_frame  # noqa: E402
from teledex_rt.robot import franka_sim  # noqa: E402

CLI = [sys.executable, "-m", "teledex_rt.cli"]
# the FR3's own position limits (Franka's "Limits for Franka Research 3") [rad]
FR3_LOWER = np.array([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159])
FR3_UPPER = np.array([2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159])
_hosts = iter(f"127.0.{x}.{y}" for x in range(30, 60) for y in range(2, 250))


def _start(q=franka_sim.READY, **kw):
    """franky-sim on the next free loopback address (one held by a stray simulator is skipped)."""
    for _ in range(5):
        host = next(_hosts)
        try:
            return host, franka_sim.start(host, q, **kw)
        except RuntimeError as exc:
            if "Could not find available hostname" not in str(exc):
                raise
    raise RuntimeError("no free loopback address for franky-sim in 5 tries")


@pytest.fixture
def sim():
    """A fresh franky-sim FR3 at the ready pose on its own loopback address; yields (host, process)."""
    host, proc = _start()
    yield host, proc
    proc.kill()
    proc.wait()


@pytest.fixture(scope="module")
def fr3():
    cfg = ControllerConfig.load("fr3")
    return KinematicModel(cfg.model, cfg.limits)


def run_cli(host: str, *extra: str, port: int | None = None) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl")
    args = ["run", "--robot", "fr3", "--driver", "franka", "--host", host, "--realtime", "ignore", "--quiet",
            "--no-qr", "--bind", "127.0.0.1"]
    if port is not None:
        args += ["--link-port", str(port)]
    return subprocess.Popen(CLI + args + list(extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)




def read_ticks(path) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f]


def ee(model: KinematicModel, q) -> np.ndarray:
    return model.kinematics(np.asarray(q, float)).position


def timeline(ticks: list[dict], step: float = 0.5) -> str:
    """Per ``step`` s of the run: ticks, max |dq| commanded and measured, the statuses (a failure's story)."""
    t = np.array([x["t"] for x in ticks])
    dq, dqm = np.array([x["dq"] for x in ticks]), np.array([x["dq_measured"] for x in ticks])
    lag = np.abs(np.array([x["q"] for x in ticks]) - np.array([x["q_measured"] for x in ticks]))
    out = []
    for s in np.arange(t[0], t[-1] + step, step):
        m = (t >= s) & (t < s + step)
        if m.any():
            sts = sorted({f"{x['status']}:{x['reason']}" for x, k in zip(ticks, m) if k})
            out.append(f"{s - t[0]:5.1f} s: {int(m.sum()):4d} ticks, |dq| cmd {np.abs(dq[m]).max():.3f} "
                       f"meas {np.abs(dqm[m]).max():.3f} rad/s, |q - q_measured| {lag[m].max():.3f} rad {sts}")
    return "\n".join(out)


def test_phone_drives_the_fr3_and_the_measured_joints_stay_inside_its_limits(sim, fr3, tmp_path):
    host, _ = sim
    port = free_port()
    out = tmp_path / "ticks.jsonl"
    proc = run_cli(host, "--out", str(out), "--duration", "12", port=port)  # >= 3 s quiet at the end
    try:
        phone = connect_phone(port, proc)
        R = np.eye(3)
        phone.play([app_frame(R, [0, 0, 0])] * 20)  # released first: engaging needs a press
        # calm: up 5 cm (the phone's +y is the robot's +z) over 1 s, then still for 1 s
        calm = [app_frame(R, [0, 0.05 * min(1.0, i / 60), 0], button=True) for i in range(120)]
        phone.play(calm)
        calm_end = time.monotonic()
        # adversarial: a 0.5 m jump (tracking glitch), a gap, a target 1 m away, a NaN frame, a flood
        phone.play([app_frame(R, [0.5, 0.55, 0.3], button=True)] * 3)
        time.sleep(0.4)
        phone.play([app_frame(R, [0, 0.05, 0], button=True)] * 30)
        phone.play([app_frame(R, [0, 0.05 + min(1.0, i / 30), 0], button=True) for i in range(90)])
        phone.send('{"position": [NaN, 0, 0], "rotation": [[1,0,0],[0,1,0],[0,0,1]]}')
        phone.play([app_frame(R, [0.2 * np.sin(i / 3), 0.05, 0], button=True) for i in range(300)], rate=1000)
        phone.play([app_frame(R, [0, 0.05, 0], button=False)] * 10)
        phone.close()  # the phone goes quiet
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    ticks = read_ticks(out)
    qm = np.array([t["q_measured"] for t in ticks])
    dqm = np.array([t["dq_measured"] for t in ticks])
    q0 = qm[0]
    # never outside the FR3's limits, as measured
    assert (qm >= FR3_LOWER).all() and (qm <= FR3_UPPER).all()
    # every command the robot got is inside its necessary conditions: velocity, acceleration, jerk
    q_sent = np.array([t.get("q_sent", t["q"]) for t in ticks])
    v = np.diff(q_sent, axis=0) * 1000.0
    a = np.diff(v, axis=0) * 1000.0
    j = np.diff(a, axis=0) * 1000.0
    assert np.abs(v).max() < 2.62 and np.abs(a).max() < 10.0 and np.abs(j).max() < 5000.0
    assert all(t["sent"] for t in ticks)
    # it followed the calm phase: 5 cm up, as measured, at the end of it (+-1 cm: the servo's lag)
    status = [t["status"] for t in ticks]
    assert "tracking" in status and "hold" in status
    # the calm phase ends where the adversarial part's first frame (a 0.5 m jump) makes it hold: found so,
    # not by counting ticks from the engagement, which a loaded machine loses
    first_track = status.index("tracking")
    k_calm = status.index("hold", first_track) - 20
    assert k_calm > first_track
    up = ee(fr3, qm[k_calm]) - ee(fr3, q0)
    np.testing.assert_allclose(up, [0.0, 0.0, 0.05], atol=0.01)
    # ... and rests once the phone is quiet: the last 0.3 s measured still
    assert np.abs(dqm[-300:]).max() < 0.01, timeline(ticks) + "\n" + err[-3000:]
    assert np.abs(np.array(ticks[-1]["dq"])).max() == 0.0, timeline(ticks)
    assert calm_end  # the script ran through


def test_killing_the_simulator_mid_run_ends_run_within_two_seconds(sim, tmp_path):
    host, sim_proc = sim
    from teledex_rt.paths import data_file

    proc = run_cli(host, "--trace", str(data_file("demo_trace.jsonl")), "--out", str(tmp_path / "t.jsonl"))
    try:
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and (not (tmp_path / "t.jsonl").exists()
                                           or (tmp_path / "t.jsonl").stat().st_size < 200_000):
            time.sleep(0.05)  # running: ticks are being written
        assert proc.poll() is None
        sim_proc.kill()
        t_kill = time.monotonic()
        _, err = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t_kill
    finally:
        proc.kill()
    assert proc.returncode == 2
    assert "Traceback" not in err
    lines = [x for x in err.splitlines() if x.startswith("teledex-rt: error:")]
    assert len(lines) == 1 and "connection to the Franka" in lines[0] and "lost" in lines[0], err
    assert elapsed < 2.0, elapsed


def test_an_unreachable_robot_is_one_line_and_no_wait():
    t0 = time.monotonic()
    r = subprocess.run(CLI + ["run", "--robot", "fr3", "--driver", "franka", "--host", "127.0.29.1",
                              "--realtime", "ignore", "--no-qr"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "cannot reach the Franka at 127.0.29.1" in r.stderr
    assert time.monotonic() - t0 < 30


def test_a_robot_outside_the_controller_limits_is_refused_and_not_moved(tmp_path):
    q = list(franka_sim.READY)
    q[3] = -0.12  # joint 4 beyond the FR3's -0.1518 (and fr3.toml's margin)
    host, proc_sim = _start(tuple(q))
    try:
        r = subprocess.run(CLI + ["run", "--robot", "fr3", "--host", host, "--realtime", "ignore", "--no-qr",
                                  "--out", str(tmp_path / "t.jsonl")], capture_output=True, text=True, timeout=60)
    finally:
        proc_sim.kill()
        proc_sim.wait()
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "outside the controller's joint limits" in r.stderr and "joint4" in r.stderr
    assert not (tmp_path / "t.jsonl").exists()  # nothing was commanded (and no empty file is left)


def test_dry_run_computes_and_shows_commands_but_sends_none(sim, fr3, tmp_path):
    host, _ = sim
    port = free_port()
    out = tmp_path / "ticks.jsonl"
    proc = run_cli(host, "--out", str(out), "--duration", "4", "--dry-run", port=port)
    try:
        phone = connect_phone(port, proc)
        R = np.eye(3)
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        phone.play([app_frame(R, [0, 0.05 * min(1.0, i / 60), 0], button=True) for i in range(120)])
        phone.close()
        stdout, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "DRY RUN" in stdout
    ticks = read_ticks(out)
    assert not any(t["sent"] for t in ticks)
    q_cmd = np.array([t["q"] for t in ticks])
    qm = np.array([t["q_measured"] for t in ticks])
    assert ee(fr3, q_cmd[-1])[2] - ee(fr3, q_cmd[0])[2] > 0.03  # it computed the move
    assert np.abs(qm - qm[0]).max() < 1e-3  # the robot did not move


def test_ctrl_c_brakes_to_rest_then_ends_the_motion(sim, tmp_path):
    host, _ = sim
    port = free_port()
    out = tmp_path / "ticks.jsonl"
    proc = run_cli(host, "--out", str(out), port=port)
    try:
        phone = connect_phone(port, proc)
        R = np.eye(3)
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        stop = threading.Event()

        def keep_moving():  # 10 cm back and forth at 1 Hz, until told to stop
            i = 0
            while not stop.is_set() and phone.send(app_frame(R, [0.1 * np.sin(2 * np.pi * i / 60), 0, 0],
                                                             button=True)):
                i += 1
                time.sleep(1 / 60)

        th = threading.Thread(target=keep_moving, daemon=True)
        th.start()
        t_end = time.monotonic() + 30
        moving = False
        while not moving and time.monotonic() < t_end:  # until the arm is following, fast
            time.sleep(0.1)
            lines = out.read_text().splitlines()[-5:] if out.exists() else []
            try:
                moving = any(json.loads(x)["status"] == "tracking" and max(map(abs, json.loads(x)["dq"])) > 0.05
                             for x in lines[:-1])
            except ValueError:
                pass
        assert moving, "the arm never followed the phone"
        proc.send_signal(signal.SIGINT)
        t_sig = time.monotonic()
        stdout, err = proc.communicate(timeout=15)
        elapsed = time.monotonic() - t_sig
        stop.set()
        th.join(2)
        phone.close()
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    ticks = read_ticks(out)
    status = [t["status"] for t in ticks]
    assert "tracking" in status
    stopping = [i for i, t in enumerate(ticks) if t["reason"] == "stopping"]
    assert stopping, "the stop was not braked"
    speed_at_stop = np.abs(np.array(ticks[stopping[0]]["dq"])).max()
    assert speed_at_stop > 0.02  # it was moving when told to stop
    assert np.abs(np.array(ticks[-1]["dq"])).max() == 0.0  # the last command: at rest
    assert elapsed < 5.0


def test_record_from_a_trace_into_the_fr3_keeps_measured_state_that_replay_episode_compares(sim, fr3, tmp_path):
    """`record --driver franka` ticks at the robot's 1 kHz (real time), stores what the robot measured
    beside the commands, and `replay-episode` reproduces the pipeline exactly from the recorded start."""
    import h5py

    from teledex_rt.link.synth import write_trace

    host, _ = sim
    R = np.eye(3)
    frames = [(i / 60, app_frame(R, [0, 0, 0])) for i in range(20)]
    frames += [((20 + i) / 60, app_frame(R, [0, 0.04 * min(1.0, i / 60), 0], button=True)) for i in range(150)]
    trace = tmp_path / "t.jsonl"
    write_trace(frames, trace)
    out = tmp_path / "demos.hdf5"
    r = subprocess.run(CLI + ["record", "--robot", "fr3", "--driver", "franka", "--robot-host", host, "--realtime",
                              "ignore", "--from-trace", str(trace), "--out", str(out), "--actions", "0.5:start,2.8:stop",
                              "--no-qr"], capture_output=True, text=True, timeout=120, env=dict(os.environ, MUJOCO_GL="egl"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "demo_0" in r.stdout
    with h5py.File(out, "r") as f:
        g = f["data/demo_0"]
        qm = g["obs/joint_pos"][()]
        act = g["actions"][()]
        env = json.loads(g.attrs["env_args"])["env_kwargs"]
    assert env["driver"] == "franka" and len(env["q_start"]) == 7
    assert (qm >= FR3_LOWER).all() and (qm <= FR3_UPPER).all()
    # measured, not the command: the servo trails the moving command, and moved the EE up with it
    assert 1e-5 < np.abs(qm - act[:, :7]).max() < 0.05
    assert ee(fr3, qm[-1])[2] - ee(fr3, qm[0])[2] > 0.02
    rep = subprocess.run(CLI + ["replay-episode", str(out), "--episode", "0"], capture_output=True, text=True,
                         timeout=120, env=dict(os.environ, MUJOCO_GL="egl"))
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert "exact match" in rep.stdout and "measured on the robot vs the replay's MuJoCo" in rep.stdout


def test_a_reflex_holds_with_the_reason_and_a_press_recovers(fr3, tmp_path):
    """The robot aborts the motion (a reflex: franky-sim injects libfranka's 'aborted by reflex' reply):
    the run holds with the reason and sends nothing; release + press recovers without moving; the next
    press moves again."""
    flag = tmp_path / "reflex"
    host, sim_proc = _start(reflex_file=str(flag))
    port = free_port()
    out = tmp_path / "ticks.jsonl"
    proc = run_cli(host, "--out", str(out), "--duration", "9", port=port)
    try:
        phone = connect_phone(port, proc)
        R = np.eye(3)
        released = [app_frame(R, [0, 0, 0])] * 20
        phone.play(released)
        phone.play([app_frame(R, [0, 0.03 * min(1.0, i / 60), 0], button=True) for i in range(90)])
        flag.touch()  # the reflex, while tracking
        phone.play([app_frame(R, [0, 0.03, 0], button=True)] * 30)
        phone.play(released)  # release ...
        phone.play([app_frame(R, [0, 0, 0], button=True)] * 30)  # ... and press: recover (nothing moves)
        phone.play(released)
        phone.play([app_frame(R, [0, 0.03 * min(1.0, i / 60), 0], button=True) for i in range(90)])  # moves again
        phone.play(released)
        phone.close()
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        sim_proc.kill()
        sim_proc.wait()
    assert proc.returncode == 0, err
    ticks = read_ticks(out)
    reasons = [t["reason"] for t in ticks]
    fault = [i for i, r in enumerate(reasons) if r.startswith("robot: the Franka stopped")]
    assert fault and "reflex" in reasons[fault[0]]
    assert not any(ticks[i]["sent"] for i in fault)  # nothing sent while in the fault
    resumed = [i for i, r in enumerate(reasons) if r.startswith("resumed")]
    assert resumed and resumed[0] > fault[0]
    again = [i for i, t in enumerate(ticks) if i > resumed[0] and t["status"] == "tracking"]
    assert again and all(ticks[i]["sent"] for i in again)
    qm = np.array([t["q_measured"] for t in ticks])
    assert (qm >= FR3_LOWER).all() and (qm <= FR3_UPPER).all()
    # recovering did not move the robot: measured joints at the recovery press = at the fault's end
    np.testing.assert_allclose(qm[resumed[0]], qm[resumed[0] - 1], atol=1e-3)
    assert ee(fr3, qm[again[-1]])[2] - ee(fr3, qm[resumed[0]])[2] > 0.015  # and it moved again after


def test_live_record_on_the_fr3_from_the_phone(sim, tmp_path):
    """`record --driver franka` live: the phone over the real link, an episode with the measured joints."""
    import h5py

    host, _ = sim
    port = free_port()
    out = tmp_path / "live.hdf5"
    proc = subprocess.Popen(CLI + ["record", "--robot", "fr3", "--driver", "franka", "--robot-host", host,
                                   "--realtime", "ignore", "--out", str(out), "--host", "127.0.0.1", "--port",
                                   str(port), "--no-qr", "--duration", "5", "--actions", "1.5:start,3.5:stop"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MUJOCO_GL="egl"))
    try:
        phone = connect_phone(port, proc)
        R = np.eye(3)
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        phone.play([app_frame(R, [0, 0.03 * min(1.0, i / 60), 0], button=True) for i in range(180)])
        phone.close()
        stdout, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, stdout + err
    with h5py.File(out, "r") as f:
        qm = f["data/demo_0/obs/joint_pos"][()]
    # the 2 s episode at the robot's rate: 2000 cycles, fewer where a loaded machine lost some (counted as
    # lost cycles), never a handful
    assert len(qm) > 500 and (qm >= FR3_LOWER).all() and (qm <= FR3_UPPER).all()

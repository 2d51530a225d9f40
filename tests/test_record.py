"""Demonstration recording: episodes from scripted phone streams (offline and through the real server),
crash safety under a real SIGKILL, exact replay in MuJoCo, button mappings and haptics seen by the phone."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import h5py  # noqa: E402

from teledex_rt.config import ControllerConfig  # noqa: E402
from teledex_rt.errors import ConfigError  # noqa: E402
from teledex_rt.filter import FilterConfig  # noqa: E402
from teledex_rt.link.phone import ScriptedPhone, app_frame  # noqa: E402
from teledex_rt.link.server import LinkConfig  # noqa: E402
from teledex_rt.link.synth import write_trace  # noqa: E402
from teledex_rt.loop import ControlLoop  # noqa: E402
from teledex_rt.pipeline import Pipeline  # noqa: E402
from teledex_rt.record import DemoFile, DiskFullError, FileLockedError, OperatorActions, RecordSettings, recover  # noqa: E402
from teledex_rt.record.episodes import EpisodeLayout, RecordingError, TickRecord  # noqa: E402
from teledex_rt.record.operator import KeyboardInput  # noqa: E402
from teledex_rt.record.replay import replay_episode  # noqa: E402
from teledex_rt.record.session import (Recorder, RecordingFeed, RecordingLinkServer, env_args, layout_for,  # noqa: E402
                                       read_trace_lines, run_offline)
from teledex_rt.sim import sim_robot  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RATE = 60.0


def presses(spec: list[tuple[float, float]], t: float) -> bool:
    return any(a <= t < b for a, b in spec)


# button_secondary (short presses act on release, as a long press is bound too): 0.6 start, 2.1 stop (demo_0),
# 2.6 start, 3.0-4.3 long press (discard at 4.0), 4.7 start, 5.7 stop (demo_1)
SECONDARY = [(0.5, 0.6), (2.0, 2.1), (2.5, 2.6), (3.0, 4.3), (4.6, 4.7), (5.6, 5.7)]


def stream(duration: float = 6.2, secondary=SECONDARY, gap: tuple[float, float] | None = None) -> list[tuple[float, dict]]:
    """A deadman-held reach with button_secondary gestures; frames missing in ``gap`` (a stall)."""
    out = []
    for i in range(int(duration * RATE)):
        t = i / RATE
        if gap is not None and gap[0] <= t < gap[1]:
            continue
        a = 0.5 * np.pi * min(t, 5.0) / 5.0
        pos = [0.08 * np.sin(a), 0.05 * (1 - np.cos(a)), 0.03 * np.sin(2 * a)]
        out.append((t, app_frame(None, pos, button=t >= 0.2, button_secondary=presses(secondary, t))))
    return out


def small_settings(tmp_path, cameras=("scene",), extra: str = "") -> str:
    p = tmp_path / "rec.toml"
    names = ", ".join(f'"{c}"' for c in cameras)
    p.write_text(f"[cameras]\nnames = [{names}]\nrate = 4.0\nwidth = 48\nheight = 32\n"
                 "[storage]\nflush_period = 0.2\n" + extra)
    return str(p)


def build(out, settings_path, vibrate=None, task="pick the cube"):
    pipe = Pipeline(ControllerConfig.load("xarm7"), FilterConfig.load("default"))
    settings = RecordSettings.load(settings_path, pipe.config.supervisor.enable)
    robot = sim_robot(pipe.config, pipe.dt)
    cams = None
    if settings.cameras.names:
        from teledex_rt.robot.cameras import CameraRig

        cams = CameraRig(robot, settings.cameras, pipe.config.model.ee_frame)
    demo = DemoFile(out, env_args(pipe, "default"), layout_for(pipe, robot, settings),
                    compression=settings.compression, flush_period=settings.flush_period)
    return pipe, robot, Recorder(pipe, robot, demo, settings, task=task, vibrate=vibrate, cameras=cams)


def test_offline_episodes_layout_discard_and_exact_replay(tmp_path):
    trace = tmp_path / "s.jsonl"
    write_trace(stream(), trace)
    out = str(tmp_path / "demos.hdf5")
    pipe, robot, rec = build(out, small_settings(tmp_path))
    for _ in run_offline(read_trace_lines(trace), pipe, robot, rec, tail=0.3):
        pass
    summary = rec.finish()
    robot.disconnect()
    assert [i for i, _ in summary.kept] == [0, 1] and summary.discarded == 1
    assert summary.buzzes == {"start": 3, "stop": 2, "discard": 1}
    assert not os.path.exists(out + ".parts") and not os.path.exists(out + ".lock")
    with h5py.File(out, "r") as f:
        data = f["data"]
        assert sorted(data.keys()) == ["demo_0", "demo_1"]
        env = json.loads(data.attrs["env_args"])["env_kwargs"]
        assert env["robot"] == "xarm7" and env["rate"] == 500.0 and len(env["controller_sha256"]) == 64
        assert data.attrs["total"] == sum(n for _, n in summary.kept)
        for (i, n), (t0, t1) in zip(summary.kept, [(0.6, 2.1), (4.7, 5.7)]):  # short gestures fire on release
            g = data[f"demo_{i}"]
            assert g.attrs["complete"] and g.attrs["num_samples"] == n and g.attrs["task"] == "pick the cube"
            assert g.attrs["model_file"].endswith("xarm7.toml")
            t = g["obs/t"][()]
            assert len(t) == n and abs(t[0] - t0) < 0.05 and abs(t[-1] - t1) < 0.05
            for k, w in [("obs/joint_pos", 7), ("obs/joint_vel", 7), ("actions", 7), ("obs/ee_pos", 3),
                         ("obs/ee_quat", 4), ("obs/target_pos", 3)]:
                assert g[k].shape == (n, w)
            assert g["states"].shape == (n, robot.model.nq + robot.model.nv)
            assert json.loads(g["obs/status"].attrs["codes"]) == {"idle": 0, "tracking": 1, "hold": 2}
            assert (g["obs/status"][()] == 1).mean() > 0.9  # tracking while the deadman is held
            imgs = g["obs/scene_image"]
            assert imgs.dtype == np.uint8 and imgs.shape[1:] == (32, 48, 3) and imgs.shape[0] == len(g["obs/scene_t"])
            assert abs(imgs.shape[0] - (t1 - t0) * 4.0) <= 1.5 and imgs[()].std() > 5  # a real render, 4 Hz
            msgs = [json.loads(m) for m in g["phone/msg"].asstr()[()]]
            pt = g["phone/t"][()]
            assert len(msgs) == len(pt) and all(m["t"] == tt for m, tt in zip(msgs, pt))
            assert msgs[0]["msg"]["button_secondary"] is False and abs(msgs[0]["t"] - t[0]) < 0.02  # the release that started it
            assert abs(len(msgs) - (t1 - t0) * RATE) < 4
        # the discarded episode's frames are in no episode, but in the session log
        s = f[f"sessions/{data['demo_0'].attrs['session']}"]
        assert s["tick_t"].shape[0] == summary.ticks
    for i, _ in summary.kept:
        rep = replay_episode(out, i)
        assert rep.exact, rep.text()
        assert rep.max_abs["actions"] == 0.0 and rep.max_abs["states"] == 0.0

    # appending: the episodes stay, numbering goes on
    pipe, robot, rec = build(out, small_settings(tmp_path, cameras=(), extra='[buttons]\nstart_stop = ""\ndiscard = ""\n'))
    rec.script.extend([(1.0, "start"), (1.5, "stop")])
    for _ in run_offline(read_trace_lines(trace), pipe, robot, rec, tail=0.0):
        pass
    rec.finish()
    robot.disconnect()
    with h5py.File(out, "r") as f:
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1", "demo_2"]
        assert f["data/demo_0"].attrs["num_samples"] == summary.kept[0][1]
        assert "obs/scene_image" not in f["data/demo_2"]
        assert len(f["sessions"]) == 2
    assert replay_episode(out, 2).exact


def test_live_buttons_and_haptics_from_the_phone_side(tmp_path):
    """Through the real server: the phone's button_secondary starts/stops/discards, the phone receives the
    vibrations (start, stop, discard, hold on a stale stream), and the live episode replays exactly."""
    out = str(tmp_path / "live.hdf5")
    feed = RecordingFeed()
    link = RecordingLinkServer(LinkConfig(host="127.0.0.1", port=0), feed)
    pipe, robot, rec = build(out, small_settings(tmp_path, cameras=()), vibrate=link.vibrate)
    port = link.start()
    loop = ControlLoop(pipe, feed, robot, clock=link.now)

    def on_tick(tick):
        rec.on_tick(tick, feed.lines, feed.items)

    # start 0.4, long press 1.0-2.3 discards, start 2.6, stop 3.6; the phone stalls 3.0-3.4 (stale -> hold)
    frames = stream(3.9, [(0.4, 0.5), (1.0, 2.3), (2.6, 2.7), (3.6, 3.7)], gap=(3.0, 3.4))
    runner = threading.Thread(target=lambda: loop.run(on_tick=on_tick), daemon=True)
    runner.start()
    with ScriptedPhone(f"ws://127.0.0.1:{port}/") as phone:
        t_start = time.perf_counter()
        for t, fr in frames:
            delay = t_start + t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            phone.send(fr)
        time.sleep(0.5)  # the stream ends with the phone connected: stale -> hold again
        got = phone.wait_received(len(rec.haptics.sent), timeout=2.0)
    loop.stop_event.set()
    runner.join(5)
    link.stop()
    summary = rec.finish()
    robot.disconnect()
    vib = [m for m in got if m.get("vibrate")]
    hs = rec.settings.haptics
    want = {"start": hs.start, "discard": hs.discard, "stop": hs.stop, "hold": hs.hold}
    kinds = [b.kind for b in rec.haptics.sent]
    assert kinds == ["start", "discard", "start", "hold", "stop", "hold"]
    assert len(vib) == len(rec.haptics.sent)
    for m, b in zip(vib, rec.haptics.sent):  # what the phone got is what was configured, in order
        p = want[b.kind]
        assert (m["duration"], m["intensity"], m["sharpness"]) == (p.duration, p.intensity, p.sharpness)
    assert summary.discarded == 1 and [i for i, _ in summary.kept] == [0]
    with h5py.File(out, "r") as f:
        g = f["data/demo_0"]
        assert g.attrs["complete"] and 2 in g["obs/status"][()]  # the stall is in it, as hold
    rep = replay_episode(out, 0)
    assert rep.exact, rep.text()


def _reader(proc, lines):
    for line in proc.stdout:
        lines.append(line)


def test_sigkill_mid_episode_keeps_finished_episodes(tmp_path):
    out = str(tmp_path / "kill.hdf5")
    cfg = tmp_path / "rec.toml"
    cfg.write_text("[storage]\nflush_period = 0.25\n[keyboard]\nenabled = false\n")
    proc = subprocess.Popen([sys.executable, "-m", "teledex_rt.record.cli", "record", "--host", "127.0.0.1",
                             "--port", "0", "--no-qr", "--out", out, "--record-config", str(cfg), "--task", "kill"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, "MUJOCO_GL": "egl"})
    lines: list[str] = []
    threading.Thread(target=_reader, args=(proc, lines), daemon=True).start()
    try:
        t_end = time.monotonic() + 30
        port = None
        while port is None and time.monotonic() < t_end:
            port = next((int(ln.split("port ")[1].split(";")[0]) for ln in lines if ln.startswith("listening")), None)
            time.sleep(0.05)
        assert port, lines
        # demo_0: 0.4-1.2, demo_1: 1.5-2.3, demo_2: from 2.6, still open when killed
        frames = stream(4.0, [(0.4, 0.5), (1.2, 1.3), (1.5, 1.6), (2.3, 2.4), (2.6, 2.7)])
        with ScriptedPhone(f"ws://127.0.0.1:{port}/") as phone:
            phone.play([f for _, f in frames], rate=RATE)
            assert any("demo_2 started" in ln for ln in lines) or time.sleep(0.5) is None
            time.sleep(0.6)  # demo_2 flushed at least once
            proc.send_signal(signal.SIGKILL)
            proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = {int(ln.split("demo_")[1].split()[0]): int(ln.split("kept: ")[1].split()[0]) for ln in lines if " kept: " in ln}
    assert sorted(kept) == [0, 1], lines
    with h5py.File(out, "r") as f:  # the file as the killed process left it
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1"]
        for i, n in kept.items():
            g = f[f"data/demo_{i}"]
            assert g.attrs["complete"] and g.attrs["num_samples"] == n
            assert g["actions"].shape == (n, 7) and np.isfinite(g["actions"][()]).all()
            assert g["obs/t"].shape == (n,)
    assert recover(out)  # consolidate: the open one becomes incomplete/, never data/
    assert not os.path.exists(out + ".parts")
    with h5py.File(out, "r") as f:
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1"]
        assert f["data/demo_1"].attrs["num_samples"] == kept[1]
        inc = f["incomplete/demo_2"]
        assert not inc.attrs["complete"] and inc.attrs["num_samples"] > 100
        assert inc["actions"].shape[0] == inc.attrs["num_samples"]
    assert replay_episode(out, 1).exact


def test_locked_file_and_disk_full(tmp_path, monkeypatch):
    out = str(tmp_path / "d.hdf5")
    layout = EpisodeLayout(n=2)
    a = DemoFile(out, {"env": 1}, layout)
    with pytest.raises(FileLockedError, match=r"another process \(pid \d+"):
        DemoFile(out, {"env": 1}, layout)
    ep = a.begin({"task": "x"})
    for k in range(10):
        ep.add_tick(TickRecord(k * 0.01, np.zeros(2), np.zeros(2), np.zeros(3), np.array([1.0, 0, 0, 0]), None,
                               "idle", np.zeros(2)))
    assert a.keep() == 0
    ep = a.begin({"task": "y"})
    ep.add_tick(TickRecord(0.0, np.zeros(2), np.zeros(2), np.zeros(3), np.array([1.0, 0, 0, 0]), None, "idle",
                           np.zeros(2)))
    from teledex_rt.record import episodes

    def full(self):  # simulated: the disk fills up (ENOSPC from the write)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(episodes._Appender, "write", full)
    with pytest.raises(DiskFullError, match=r"d\.hdf5\.parts/demo_1\.partial\.h5: no space left.*Free disk space"):
        ep.flush()
    monkeypatch.undo()
    a.close()
    with h5py.File(out, "r") as f:
        assert f["data/demo_0"].attrs["num_samples"] == 10 and "demo_1" not in f["data"]


def test_settings_validation_and_button_gestures(tmp_path):
    s = RecordSettings.load(None)
    assert s.buttons.bindings["start_stop"].text() == "button_secondary"
    assert s.buttons.bindings["discard"].text() == "button_secondary:long"
    bad = tmp_path / "b.toml"
    bad.write_text('[buttons]\nstart_stop = "button"\n')
    with pytest.raises(ConfigError, match=r"buttons.start_stop.*supervisor"):
        RecordSettings.load(bad, "button")
    bad.write_text('[buttons]\nstart_stop = "toggle:long"\n')
    with pytest.raises(ConfigError, match="buttons.start_stop"):
        RecordSettings.load(bad)
    bad.write_text("[haptics]\nstrat = [0.1, 1, 1]\n")
    with pytest.raises(ConfigError, match="haptics.strat"):
        RecordSettings.load(bad)
    bad.write_text("[haptics]\nstart = [0.1, 2.0, 1]\n")
    with pytest.raises(ConfigError, match=r"haptics.start"):
        RecordSettings.load(bad)

    from teledex_rt.link.wire import Sample

    def sample(t, conn=1, **kw):
        return Sample(t=t, seq=0, conn=conn, rotation=np.eye(3), position=np.zeros(3), **kw)

    ok = tmp_path / "t.toml"
    ok.write_text('[buttons]\nstart_stop = "toggle"\ndiscard = "button_secondary"\n')
    ops = OperatorActions(RecordSettings.load(ok).buttons)
    assert ops.on_sample(sample(0.0, toggle=True)) == []  # connecting with the toggle on fires nothing
    assert ops.on_sample(sample(0.1, toggle=False)) == ["start_stop"]
    assert ops.on_sample(sample(0.2, toggle=True)) == ["start_stop"]
    assert ops.on_sample(sample(0.3, toggle=True, button_secondary=True)) == ["discard"]  # no long binding: on press
    ops = OperatorActions(RecordSettings.load(None).buttons)
    ops.on_sample(sample(0.0))
    assert ops.on_sample(sample(0.1, button_secondary=True)) == []  # short and long bound: wait
    assert ops.on_sample(sample(0.5)) == ["start_stop"]  # released early: short
    assert ops.on_sample(sample(1.0, button_secondary=True)) == []
    assert ops.on_sample(sample(2.0, button_secondary=True)) == ["discard"]  # held 1 s: long
    assert ops.on_sample(sample(2.1)) == []  # no short after the long
    kb = KeyboardInput()
    assert [kb.handle_key(c) for c in "sedqx"] == ["start", "stop", "discard", "quit", None]
    assert kb.drain() == ["start", "stop", "discard", "quit"]


def test_boundary_buzz_is_rate_limited():
    from teledex_rt.pipeline import Status, Tick
    from teledex_rt.record.haptics import Haptics

    cfg = ControllerConfig.load("xarm7")
    s = RecordSettings.load(None).haptics
    got = []
    h = Haptics(s, cfg.workspace, np.full(7, -3.0), np.full(7, 3.0), vibrate=lambda *a: got.append(a))
    wall = np.array([0.3, 0.0, cfg.workspace.max[2] - 0.001])
    for k in range(500):  # 1 s at 500 Hz pressing on the ceiling
        h.on_tick(Tick(k * 0.002, np.zeros(7), np.zeros(7), wall, np.array([1.0, 0, 0, 0]), wall, Status.TRACKING,
                       "", False))
    assert len(got) == 4 and got[0] == (s.boundary.duration, s.boundary.intensity, s.boundary.sharpness)
    inside = np.array([0.4, 0.0, 0.4])
    h2 = Haptics(s, cfg.workspace, np.full(7, -3.0), np.full(7, 3.0), vibrate=lambda *a: got.append(a))
    h2.on_tick(Tick(0.0, np.zeros(7), np.zeros(7), inside, np.array([1.0, 0, 0, 0]), inside, Status.TRACKING, "", False))
    h2.on_tick(Tick(0.1, np.full(7, 2.97), np.zeros(7), inside, np.array([1.0, 0, 0, 0]), inside, Status.TRACKING,
                    "", False))
    assert len(got) == 5  # a joint 0.03 rad from its limit


def test_a_client_sending_only_dropped_frames_does_not_grow_the_recorder_without_bound():
    """Every dropped frame's line used to wait in memory (and go to the file) until an accepted one."""
    from teledex_rt.record.session import MAX_PENDING_FRAMES, RecordingFeed

    feed = RecordingFeed()
    feed.event(0.0, "connect", "1.2.3.4:5")
    junk = "{" + "x" * 3000
    for k in range(20_000):
        if k % 2:
            feed.frame(0.001 * (k + 1), junk, None)  # not JSON: the link drops every one
        else:  # JSON the link drops (no pose), its first key an "event", as a hostile client may send
            feed.frame(0.001 * (k + 1), '{"event": "connect"}', {"event": "connect"})
    assert len(feed._pending) == MAX_PENDING_FRAMES + 1  # the latest frames, and the connect event
    assert feed.omitted == 20_000 - MAX_PENDING_FRAMES
    assert '"event":"connect"' in feed._pending[0][1]


def _ticks(ep, n: int, q: float = 0.0) -> None:
    for k in range(n):
        ep.add_tick(TickRecord(k * 0.01, np.full(2, q), np.zeros(2), np.zeros(3), np.array([1.0, 0, 0, 0]), None,
                               "tracking", np.full(2, q)))


def test_several_robots_share_one_file_and_one_numbering(tmp_path):
    """Two robots write into one file at once: their episodes interleave in one numbering, each carries
    its robot's name and env_args, robomimic's mask gets a key per robot, and a discarded number is
    reused only when no other robot's episode began since."""
    out = str(tmp_path / "lab.hdf5")
    d = DemoFile(out, {"env_name": "a"}, EpisodeLayout(n=2), name="left")
    right = d.add_robot("right", {"env_name": "b"}, EpisodeLayout(n=2))
    left = d.robots[0]
    _ticks(left.begin({"task": "x"}), 5, 1.0)   # demo_0: left, open ...
    _ticks(right.begin({"task": "x"}), 7, 2.0)  # demo_1: right, open at the same time
    assert right.keep() == 1 and left.keep() == 0
    assert left.begin({}).index == 2 and right.begin({}).index == 3
    assert left.discard() == 2  # right's demo_3 began since: 2 is not reused
    assert right.discard() == 3 and left.begin({}).index == 3  # the last number is
    left.discard()
    with pytest.raises(RecordingError, match="'right' is recording into it already"):
        d.add_robot("right", {}, EpisodeLayout(n=2))
    with pytest.raises(ConfigError, match="robot name = 'train'"):
        d.add_robot("train", {}, EpisodeLayout(n=2))
    d.close()
    with h5py.File(out, "r") as f:
        assert f["data/demo_0"].attrs["robot_name"] == "left" and f["data/demo_1"].attrs["robot_name"] == "right"
        assert f["data/demo_1"]["actions"][0].tolist() == [2.0, 2.0] and f["data/demo_1"].attrs["num_samples"] == 7
        assert [x.decode() for x in f["mask/left"][()]] == ["demo_0"]
        assert [x.decode() for x in f["mask/right"][()]] == ["demo_1"]
        assert json.loads(f["data"].attrs["robots"]) == {"left": {"env_name": "a"}, "right": {"env_name": "b"}}
        assert {f[f"sessions/{s}"].attrs["robot_name"] for s in f["sessions"]} == {"left", "right"}
        assert f["data"].attrs["total"] == 12


def test_an_incomplete_episode_keeps_its_number(tmp_path):
    """incomplete/demo_N (a recorder killed mid-episode) is never given a twin data/demo_N by the next
    recording (issue 18.9): numbering continues after it."""
    out = str(tmp_path / "d.hdf5")
    d = DemoFile(out, {}, EpisodeLayout(n=2))
    _ticks(d.begin({}), 3)
    d.keep()
    _ticks(d.begin({}), 3)  # open at close: kept as incomplete/demo_1
    d.close()
    d = DemoFile(out, {}, EpisodeLayout(n=2))
    _ticks(d.begin({}), 3)
    assert d.keep() == 2
    _ticks(d.begin({}), 2)  # incomplete again: demo_3, beside the earlier incomplete/demo_1
    d.close()
    with h5py.File(out, "r") as f:
        assert sorted(f["data"]) == ["demo_0", "demo_2"] and sorted(f["incomplete"]) == ["demo_1", "demo_3"]


def test_a_read_never_writes_a_killed_recording(tmp_path):
    """replay-episode on a recording whose recorder died refuses in one line and leaves every byte as it
    was (it used to consolidate the file: a read that wrote); `teledex-rt recover` consolidates on request."""
    import hashlib

    out = str(tmp_path / "d.hdf5")
    d = DemoFile(out, {}, EpisodeLayout(n=2))
    _ticks(d.begin({}), 4)
    d.keep()
    _ticks(d.begin({}), 3)
    d.episode.flush()
    os.close(d._lock_fd)  # the recorder dies here: no clean-up
    os.unlink(out + ".lock")

    def snapshot():
        files = [out] + sorted(os.path.join(out + ".parts", n) for n in os.listdir(out + ".parts"))
        return {p: hashlib.sha256(open(p, "rb").read()).hexdigest() for p in files}

    before = snapshot()
    cli = [sys.executable, "-m", "teledex_rt.cli"]
    r = subprocess.run(cli + ["replay-episode", out, "--episode", "0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "teledex-rt recover" in r.stderr and "not closed by its recorder" in r.stderr
    assert snapshot() == before
    r = subprocess.run(cli + ["recover", out], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "consolidated; 1 episodes; incomplete: demo_1" in r.stdout, r.stdout + r.stderr
    assert not os.path.exists(out + ".parts")
    r = subprocess.run(cli + ["recover", out], capture_output=True, text=True, timeout=60)
    assert "nothing to recover" in r.stdout

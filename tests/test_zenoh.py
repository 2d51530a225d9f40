"""Beyond one machine: the phone server and the controller as separate processes over real Zenoh sessions
(peer mode, loopback endpoints), and the consumer's safety rules on real sessions in-process."""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("zenoh")

from conftest import connect_phone, free_port  # noqa: E402
from teledex_rt.link.phone import app_frame  # noqa: E402
from teledex_rt.link.wire import Sample  # noqa: E402
from teledex_rt.link.zauth import ZenohSecret  # noqa: E402
from teledex_rt.link.zbus import ZenohFeed, ZenohPublisher, open_session  # noqa: E402

CLI = [sys.executable, "-m", "teledex_rt.cli"]
SECRET = ZenohSecret.generate()  #: the in-process tests' pairing secret


@pytest.fixture(autouse=True)
def _own_config(tmp_path, monkeypatch):
    """Each test's own config dir: the pairing secrets `serve --zenoh` makes (and its followers read) are the
    test's, never the user's."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))


def serve(prefix: str, port: int, zport: int, timeout: float = 60.0) -> subprocess.Popen:
    """`serve --zenoh PREFIX`, returned once its pairing secret exists (a follower started before would be
    refused: it reads the secret at its start)."""
    from teledex_rt.link.zauth import secret_file

    proc = subprocess.Popen(CLI + ["serve", "--host", "127.0.0.1", "--port", str(port), "--no-qr", "--zenoh", prefix,
                                   "--zenoh-listen", f"tcp/127.0.0.1:{zport}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    path, t_end = secret_file(prefix), time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None and time.monotonic() < t_end, proc.stdout.read() if proc.poll() is not None else ""
        time.sleep(0.01)
    return proc


class Output:
    """A child's stdout (and stderr) read as it comes, so the test can wait for a line (the child ready)
    instead of sleeping a guess; ``text()`` afterwards is all of it."""

    def __init__(self, proc: subprocess.Popen):
        import threading

        self.lines: list[str] = []
        self._new = threading.Condition()
        self._threads = [threading.Thread(target=self._read, args=(f,), daemon=True)
                         for f in (proc.stdout, proc.stderr) if f is not None]
        for th in self._threads:
            th.start()

    def _read(self, f) -> None:
        for line in f:
            with self._new:
                self.lines.append(line)
                self._new.notify_all()

    def wait_for(self, text: str, timeout: float = 60.0) -> None:
        with self._new:
            ok = self._new.wait_for(lambda: any(text in x for x in self.lines), timeout)
        assert ok, f"no {text!r} in {timeout} s:\n" + "".join(self.lines)

    def count(self, *parts: str) -> int:
        """Lines so far that hold every one of ``parts``."""
        with self._new:
            return sum(all(p in x for p in parts) for x in self.lines)

    def text(self) -> str:
        for th in self._threads:
            th.join(5.0)
        return "".join(self.lines)


def follower(prefix: str, zenoh: list[str], out=None) -> tuple[subprocess.Popen, Output]:
    """`run --driver sim --source zenoh:PREFIX` with the Zenoh options ``zenoh`` (and ``--out`` ticks), its
    output read as it comes (``-v``: it logs when it follows a server)."""
    proc = subprocess.Popen(CLI + ["run", "--robot", "xarm7", "--driver", "sim", "--source", f"zenoh:{prefix}", *zenoh,
                                   *(["--out", str(out)] if out else []), "-v", "--quiet", "--no-qr",
                                   "--link-port", str(free_port())],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ, MUJOCO_GL="egl"))
    return proc, Output(proc)


def stream_until(phone, output: Output, prefix: str, times: int = 1, button: bool = False,
                 timeout: float = 60.0) -> None:
    """The phone streams (still, ``button`` as given) until the follower logs (``-v``) that it follows a
    server on ``prefix`` for the ``times``-th time: it is up, has dated the server's clock and takes its
    lines, however slow the machine."""
    t_end = time.monotonic() + timeout
    while output.count("following server", f"on {prefix}") < times:
        assert time.monotonic() < t_end, "the follower never followed:\n" + "".join(output.lines)
        phone.play([app_frame(np.eye(3), [0, 0, 0], button=button)] * 6)




def test_phone_server_and_controller_on_two_processes(tmp_path):
    """The robot follows the phone through Zenoh; killing the phone's server holds within stale_after;
    a restarted server re-anchors without a jump."""
    prefix, port, zport = "teledex/arm1", free_port(), free_port()
    out = tmp_path / "ticks.jsonl"
    server = serve(prefix, port, zport)
    ctrl, output = follower(prefix, ["--zenoh-connect", f"tcp/127.0.0.1:{zport}"], out)
    R = np.eye(3)
    try:
        phone = connect_phone(port, server)
        stream_until(phone, output, prefix)  # the controller is up and follows the server
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        phone.play([app_frame(R, [0, 0.05 * min(1.0, i / 60), 0], button=True) for i in range(150)])
        server.send_signal(signal.SIGKILL)  # the phone's machine dies mid-stream
        t_kill = time.monotonic()
        server.wait()
        phone.close()
        time.sleep(1.0)
        server = serve(prefix, port, zport)  # it comes back
        phone = connect_phone(port, server)
        # the controller dates the new server's clock, and follows it only once the first server has been
        # silent for the feed's 3 s grace: the released frames must come after both (the button held from
        # the new phone's first frame)
        stream_until(phone, output, prefix, times=2, button=True)
        t_new = time.monotonic()
        phone.play([app_frame(R, [0, 0, 0], button=True)] * 30)  # its button held from the start: no start
        t_release = time.monotonic()
        phone.play([app_frame(R, [0, 0, 0])] * 60)  # released: re-engaging needs a press (a second of them)
        phone.play([app_frame(R, [0, 0.03 * min(1.0, i / 60), 0], button=True) for i in range(150)])
        phone.close()
        time.sleep(0.5)
        ctrl.send_signal(signal.SIGINT)  # the run ends when the script is done, however slow the machine
        ctrl.wait(timeout=30)
    finally:
        ctrl.kill()
        server.kill()
    err = output.text()
    assert ctrl.returncode == 0, err
    ticks = [json.loads(x) for x in out.read_text().splitlines()]
    t = np.array([x["t"] for x in ticks])
    ee = np.array([x["ee_pos"] for x in ticks])
    status = [x["status"] for x in ticks]
    k0 = status.index("tracking")
    # followed: 5 cm up (the phone's +y is the xArm's +z) before the kill
    before = np.flatnonzero(t < t_kill)[-1]
    np.testing.assert_allclose(ee[before] - ee[k0], [0, 0, 0.05], atol=0.008)
    # held within stale_after (0.2 s) of the kill (the monotonic clock is the machine's: same in both processes)
    held = [i for i in range(before, len(ticks)) if ticks[i]["reason"] == "stale stream"]
    assert held and t[held[0]] - t_kill < 0.2 + 0.1
    # re-anchored on the restarted server, a new phone: tracking again after its release and press only,
    # and never a jump
    again = [i for i in range(held[0], len(ticks)) if status[i] == "tracking"]
    seen = collections.Counter((status[i], ticks[i]["reason"]) for i in range(held[0], len(ticks)))
    assert again and t[again[0]] > t_release, (seen, t_new, err[-3000:])
    np.testing.assert_allclose(ee[again[-1]] - ee[again[0]], [0, 0, 0.03], atol=0.008)
    steps = np.linalg.norm(np.diff(ee, axis=0), axis=1)
    assert steps.max() < 0.002  # [m] per 2 ms tick


class _Link:
    """The publisher's side needs only a clock (offset by ``skew`` [s] from ours) and vibrate."""

    def __init__(self, skew: float = 0.0):
        self.skew, self.vibrations = skew, []

    def now(self) -> float:
        return time.monotonic() + self.skew

    def vibrate(self, duration, intensity, sharpness):
        from teledex_rt.config import check_number

        check_number("vibrate.duration", duration, 0.0, 5.0)
        self.vibrations.append((duration, intensity, sharpness))


def _sessions():
    zport = free_port()
    a = open_session(listen=(f"tcp/127.0.0.1:{zport}",))
    b = open_session(connect=(f"tcp/127.0.0.1:{zport}",))
    return a, b


def _frame(pub: ZenohPublisher, link: _Link, y: float, age: float = 0.0, button: bool = True) -> None:
    msg = app_frame(np.eye(3), [0.0, y, 0.0], button=button)
    pub.frame(link.now() - age, json.dumps(msg), msg)


def _play(pub: ZenohPublisher, link: _Link, n: int, button: bool) -> None:
    for _ in range(n):  # 60 Hz, in real time
        _frame(pub, link, 0.0, button=button)
        time.sleep(1 / 60)


def _samples(feed: ZenohFeed, n: int, timeout: float = 30.0) -> list:
    """The next ``n`` samples the feed delivers (waiting for them, however slow the machine), and any that
    came with them."""
    got: list = []
    t_end = time.monotonic() + timeout
    while len(got) < n:
        assert time.monotonic() < t_end, f"only {len(got)} of {n} samples; drops {feed.drops.snapshot()}"
        feed.wait(0.05)
        got += [x for x in feed.drain() if isinstance(x, Sample)]
    return got


def _until(pred, what: str, timeout: float = 30.0) -> None:
    t_end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < t_end, what
        time.sleep(0.01)


def _items(feed: ZenohFeed, samples: int, timeout: float = 30.0) -> list:
    """Everything the feed delivers until ``samples`` samples have come."""
    items: list = []
    t_end = time.monotonic() + timeout
    while sum(isinstance(x, Sample) for x in items) < samples:
        assert time.monotonic() < t_end, f"{items[-3:]}; drops {feed.drops.snapshot()}"
        feed.wait(0.05)
        items += feed.drain()
    return items


def test_the_consumer_judges_age_on_its_own_clock_and_follows_one_server():
    a, b = _sessions()
    try:
        skewed = _Link(skew=100.0)  # the phone server's clock is 100 s off ours
        pub = ZenohPublisher(a, "teledex/r", skewed, SECRET)
        feed = ZenohFeed(b, "teledex/r", SECRET)
        t_end = time.monotonic() + 5
        while feed.offset is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert feed.offset == pytest.approx(100.0, abs=0.01)
        pub.event(skewed.now(), "connect", "10.0.0.9:5000")
        _frame(pub, skewed, 0.01)
        _frame(pub, skewed, 0.02, age=0.5)  # a frame that took 0.5 s to arrive: old on our clock too
        got = _samples(feed, 2)
        assert len(got) == 2
        assert abs(got[0].t - time.monotonic()) < 1.2  # stamped on our clock
        assert got[0].t - got[1].t == pytest.approx(0.5, abs=0.05)
        # a second server on the same key is ignored while the first is alive
        other = ZenohPublisher(a, "teledex/r", _Link(), SECRET)
        _frame(other, skewed, 0.5)
        _frame(pub, skewed, 0.03)
        got = _samples(feed, 1)  # the other server's frame went first, on the same session: dropped
        assert [round(float(s.position[1]), 3) for s in got] == [0.03]
        assert any("second server" in k for k in feed.drops.snapshot())
        # the haptics flow back to the phone's server; a stranger's request, and the real one replayed, are
        # dropped and counted
        seen: list[bytes] = []
        spy = a.declare_subscriber("teledex/r/haptics", lambda x: seen.append(x.payload.to_bytes()))
        assert feed.vibrate(0.2, 1.0, 0.5)
        strange = b.declare_publisher("teledex/r/haptics")
        strange.put(b'{"v": 2, "duration": 99}')  # not sealed
        t_end = time.monotonic() + 30
        while not (seen and skewed.vibrations and pub.haptics_dropped >= 1):
            assert time.monotonic() < t_end, (seen, skewed.vibrations, pub.drops.snapshot())
            time.sleep(0.01)
        strange.put(seen[0])  # the real request again
        while pub.haptics_dropped < 2:
            assert time.monotonic() < t_end, pub.drops.snapshot()
            time.sleep(0.01)
        assert skewed.vibrations == [(0.2, 1.0, 0.5)]
        assert set(pub.drops.snapshot()) == {"zenoh: not authenticated", "zenoh: haptics repeated or out-of-order"}
        spy.undeclare()
        feed.close()
        pub.close()
        other.close()
    finally:
        a.close()
        b.close()


def test_a_restarted_server_is_a_new_phone_even_when_its_connect_is_lost():
    """The new server's connect event arrives while the dead one's grace runs (dropped): its phone is
    still a new connection, so a button already held on it never starts the robot; release, press does."""
    from teledex_rt.config import ControllerConfig
    from teledex_rt.pipeline import Pipeline

    a, b = _sessions()
    pipe = Pipeline(ControllerConfig.load("xarm7"))
    status = []

    def run(items):  # the pipeline over what arrived, ticking at each sample (as the loop would, coarser)
        for x in items:
            pipe.feed(x)
            if isinstance(x, Sample):
                status.append((x.conn, pipe.tick(x.t).status.value))

    try:
        l1, l2 = _Link(), _Link(skew=50.0)
        old = ZenohPublisher(a, "teledex/n", l1, SECRET)
        feed = ZenohFeed(b, "teledex/n", SECRET, grace=0.5)
        new = ZenohPublisher(a, "teledex/n", l2, SECRET)
        t_end = time.monotonic() + 5
        while len(feed._probes) < 2 and time.monotonic() < t_end:  # both servers' clocks dated
            time.sleep(0.05)
        old.event(l1.now(), "connect", "10.0.0.9:5000")
        _play(old, l1, 12, button=False)
        _play(old, l1, 30, button=True)
        # the old server dies mid-stream; the new one's phone connects at once, within the grace: that
        # event is dropped
        new.event(l2.now(), "connect", "10.0.0.7:6000")
        _until(lambda: any("second server" in k for k in feed.drops.snapshot()), "the new server's connect dropped")
        run(feed.drain())  # (the old server's lines came first, on the same session)
        assert status[-1] == (1, "tracking")
        _until(lambda: time.monotonic() - feed._last_heard > feed.grace, "the grace over")
        _play(new, l2, 30, button=True)  # its first frames come with the button held
        items = _items(feed, 30)
        kinds = [(type(x).__name__, getattr(x, "kind", None), x.conn) for x in items]
        assert kinds[:3] == [("LinkEvent", "disconnect", 1), ("LinkEvent", "connect", 2), ("Sample", None, 2)]
        assert items[1].peer == "10.0.0.7:6000"
        n = len(status)
        run(items)
        assert status[n:] and "tracking" not in {st for _, st in status[n:]}
        _play(new, l2, 12, button=False)
        _play(new, l2, 30, button=True)
        run(_items(feed, 42))
        assert status[-1] == (2, "tracking")
        feed.close()
        old.close()
        new.close()
    finally:
        a.close()
        b.close()


def test_garbage_on_the_key_is_dropped_and_counted():
    a, b = _sessions()
    try:
        link = _Link()
        pub = ZenohPublisher(a, "teledex/g", link, SECRET)
        feed = ZenohFeed(b, "teledex/g", SECRET)
        t_end = time.monotonic() + 5
        while feed.offset is None and time.monotonic() < t_end:
            time.sleep(0.05)
        raw = a.declare_publisher("teledex/g/phone")
        garbage = (b"\xff\xfe", b"[1, 2]", b'{"v": 1, "t": 1}', b'{"v": 2, "t": 1, "src": "x", "seq": 1, '
                   b'"msg": {"position": [NaN, 0, 0]}}', b"{" * 5000)
        for payload in garbage:
            raw.put(payload)  # a stranger's: not even decoded
            raw.put(SECRET.seal("teledex/g/phone", payload))  # sealed (a paired server gone wrong): decoded, refused
        raw.put(SECRET.seal("teledex/other/phone", b'{"v": 2, "t": 1, "src": "x", "seq": 1}'))  # another key's seal
        _frame(pub, link, 0.01)
        got = _samples(feed, 1)  # the garbage went first, on the same session
        assert len(got) == 1  # the real frame only; nothing crashed
        drops = feed.drops.snapshot()
        assert drops.get("zenoh: not authenticated") == len(garbage) + 1, drops
        assert sum(drops.values()) >= 2 * len(garbage) + 1, drops
        feed.close()
        pub.close()
    finally:
        a.close()
        b.close()


def test_the_recorder_on_its_own_process_records_what_a_local_recording_would(tmp_path):
    """`record --source zenoh:PREFIX` beside `serve --zenoh PREFIX`: the episode's session log is the
    phone's stream (re-dated), and replay-episode reproduces the recording exactly from it."""
    import h5py

    prefix, port, zport = "teledex/rec1", free_port(), free_port()
    out = tmp_path / "demos.hdf5"
    server = serve(prefix, port, zport)
    rec = subprocess.Popen(CLI + ["record", "--robot", "xarm7", "--source", f"zenoh:{prefix}", "--zenoh-connect",
                                  f"tcp/127.0.0.1:{zport}", "--out", str(out), "--duration", "6", "-v",
                                  "--no-qr", "--port", str(free_port())],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, MUJOCO_GL="egl"))
    R = np.eye(3)
    output = Output(rec)
    try:
        phone = connect_phone(port, server)
        stream_until(phone, output, prefix)  # the recorder is up and follows the server
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        phone.play([app_frame(R, [0, 0.04 * min(1.0, i / 60), 0], button=True, button_secondary=(i < 10))
                    for i in range(120)])  # the secondary button starts an episode
        phone.play([app_frame(R, [0, 0.04, 0], button=True, button_secondary=(i < 10)) for i in range(40)])  # ... ends it
        phone.close()
        rec.wait(timeout=30)
    finally:
        rec.kill()
        server.kill()
    stdout = output.text()
    assert rec.returncode == 0, stdout
    assert "demo_0" in stdout, stdout
    with h5py.File(out, "r") as f:
        ee = f["data/demo_0/obs/ee_pos"][()]
    assert ee[-1][2] - ee[0][2] > 0.02, stdout  # the episode holds the motion
    r = subprocess.run(CLI + ["replay-episode", str(out), "--episode", "0"], capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, MUJOCO_GL="egl"))
    assert r.returncode == 0 and "exact match" in r.stdout, r.stdout + r.stderr


def test_sim_follows_a_phone_served_on_another_process():
    prefix, port, zport = "teledex/sim1", free_port(), free_port()
    server = serve(prefix, port, zport)
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("DISPLAY", None)
    sim = subprocess.Popen(CLI + ["sim", "--robot", "xarm7", "--headless", "--source", f"zenoh:{prefix}", "--zenoh-connect",
                                  f"tcp/127.0.0.1:{zport}", "--duration", "6", "--no-qr", "-v",
                                  "--port", str(free_port())],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    output = Output(sim)
    try:
        phone = connect_phone(port, server)
        stream_until(phone, output, prefix)  # the simulator is up and follows the server
        R = np.eye(3)
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        phone.play([app_frame(R, [0, 0.05 * min(1.0, i / 60), 0], button=True) for i in range(150)])
        phone.close()
        sim.wait(timeout=30)
    finally:
        sim.kill()
        server.kill()
    out = output.text()
    assert sim.returncode == 0, out
    line = [x for x in out.splitlines() if "final EE position" in x][-1]
    final = np.array([float(v) for v in line.split("final EE position [")[1].split("]")[0].split(",")])
    np.testing.assert_allclose(final, [0.332, 0.0, 0.520], atol=0.006)  # home (0.332, 0, 0.470) + 5 cm up


def test_one_recorder_records_two_robots_into_one_dataset(tmp_path):
    """A storage box: one `record` follows two phone servers (two robots, two prefixes) and writes both
    robots' episodes into one file, one numbering, each with its robot's name and mask; each replays
    exactly; each robot followed only its own phone."""
    import h5py

    out = tmp_path / "lab.hdf5"
    p1, p2, z1, z2 = free_port(), free_port(), free_port(), free_port()
    s1, s2 = serve("teledex/lab/arm1", p1, z1), serve("teledex/lab/arm2", p2, z2)
    rec = subprocess.Popen(CLI + ["record", "--source", "zenoh:teledex/lab/arm1", "--robot", "xarm7",
                                  "--source", "zenoh:teledex/lab/arm2", "--robot", "so100",
                                  "--zenoh-connect", f"tcp/127.0.0.1:{z1}", "--zenoh-connect", f"tcp/127.0.0.1:{z2}",
                                  "--out", str(out), "--duration", "9", "--task", "pick", "-v"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ, MUJOCO_GL="egl"))
    R = np.eye(3)

    def demo(phone, dy):
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        phone.play([app_frame(R, [0, dy * min(1.0, i / 60), 0], button=True, button_secondary=(i < 10))
                    for i in range(100)])  # the secondary button starts an episode ...
        phone.play([app_frame(R, [0, dy, 0], button=True, button_secondary=(i < 10)) for i in range(30)])  # ... ends it
        phone.close()

    output = Output(rec)
    try:
        a, b = connect_phone(p1, s1), connect_phone(p2, s2)
        stream_until(a, output, "teledex/lab/arm1")  # the recorder is up and follows both servers
        stream_until(b, output, "teledex/lab/arm2")
        demo(a, 0.04)  # arm1's operator moves up 4 cm ...
        time.sleep(0.3)
        b.play([app_frame(R, [0, 0, 0])] * 5)
        demo(b, -0.03)  # ... then arm2's moves down 3 cm
        rec.wait(timeout=40)
    finally:
        rec.kill()
        s1.kill()
        s2.kill()
    stdout = output.text()
    assert rec.returncode == 0, stdout
    with h5py.File(out, "r") as f:
        eps = {f[f"data/{d}"].attrs["robot_name"]: d for d in f["data"]}
        assert sorted(eps) == ["arm1", "arm2"] and sorted(eps.values()) == ["demo_0", "demo_1"], stdout
        assert eps["arm1"] == "demo_0"  # one numbering, in the order the episodes began
        for name, d in eps.items():
            assert [x.decode() for x in f[f"mask/{name}"][()]] == [d]
        g1, g2 = f[f"data/{eps['arm1']}"], f[f"data/{eps['arm2']}"]
        assert g1.attrs["robot"] == "xarm7" and g2.attrs["robot"] == "so100"
        assert g1["actions"].shape[1] == 7 and g2["actions"].shape[1] != 7
        robots = json.loads(f["data"].attrs["robots"])
        assert robots["arm2"]["env_kwargs"]["robot"] == "so100"
        up1 = g1["obs/ee_pos"][-1] - g1["obs/ee_pos"][0]
        up2 = g2["obs/ee_pos"][-1] - g2["obs/ee_pos"][0]
        sessions = {f[f"sessions/{s}"].attrs["robot_name"] for s in f["sessions"]}
    # each followed its own phone: arm1 up 4 cm, arm2 down 3 cm x the so100's scale 0.5
    assert abs(up1[2] - 0.04) < 0.01 and abs(up2[2] + 0.015) < 0.005, (up1, up2)
    assert sessions == {"arm1", "arm2"}
    for d in eps.values():
        r = subprocess.run(CLI + ["replay-episode", str(out), "--episode", d.split("_")[1]], capture_output=True,
                           text=True, timeout=120, env=dict(os.environ, MUJOCO_GL="egl"))
        assert r.returncode == 0 and "exact match" in r.stdout, r.stdout + r.stderr

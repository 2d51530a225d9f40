"""Only the paired phone server moves the robot over Zenoh: four attacks by a stranger on the network, each
run against a real ``serve --zenoh P`` and a real follower (``run --driver sim --source zenoh:P``), three
separate processes (this one is the stranger: a plain ``zenoh`` peer connected to both).

A. a stranger publishes under its own server id, answering ``P/clock`` itself, once the real server has been
   quiet for the follower's grace (the phone put down, the server still up);
B. a hijack while the operator holds the deadman: the stranger copies ``src``, ``conn`` and ``peer`` from the
   published stream and sends ``seq`` + 1000;
C. one line with the real ``src`` and ``seq`` = 2^62 (would lock the phone out as "out of order");
D. one message of 300 000 landmarks (6 MB: Zenoh's own receive limit drops it) and one of 100 KB (over the
   line limit: dropped before decoding), while the operator holds still.

Each must move the EE 0 mm (under 0.5 mm, the operator holding still), and afterwards the real phone must
still be in control (the EE follows its next move). The follower's exit line shows the stranger's lines
arrived and were dropped, by reason. Waits are on the follower's own sealed ticks (``P/ticks``, read with
the pairing secret) and log lines, never fixed sleeps; only the grace is waited out, on the follower's clock.
"""

from __future__ import annotations

import ast
import json
import secrets
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

pytest.importorskip("zenoh")

from conftest import connect_phone, free_port
from test_zenoh import CLI, Output, follower, stream_until

from teledex_rt.link.phone import app_frame
from teledex_rt.link.zauth import ZenohSecret, secret_file
from teledex_rt.link.zbus import open_line, open_session

R = np.eye(3)
STILL = 0.0005  # [m] "0 mm": the most the EE may move while the operator holds still


class Ticks:
    """The follower's ticks, as it publishes them (sealed) on ``P/ticks``."""

    def __init__(self, session, prefix: str, secret: ZenohSecret):
        self.key, self.secret = f"{prefix}/ticks", secret
        self.ticks: list[dict] = []
        self.refused = 0
        self._new = threading.Condition()
        self._sub = session.declare_subscriber(self.key, self._on)

    def _on(self, sample) -> None:
        obj = open_line(self.secret, self.key, sample.payload.to_bytes(), 1 << 20)
        with self._new:
            if isinstance(obj, dict):
                self.ticks.append(obj)
            else:
                self.refused += 1
            self._new.notify_all()

    def wait(self, pred, what: str, timeout: float = 60.0) -> dict:
        """The first tick from now on for which ``pred`` holds."""
        with self._new:
            start = len(self.ticks)
            found: list[dict] = []

            def hit() -> bool:
                found[:] = [k for k in self.ticks[start:] if pred(k)][:1]
                return bool(found)

            assert self._new.wait_for(hit, timeout), f"no tick {what} in {timeout} s; last: {self.ticks[-1:]}"
            return found[0]

    def between(self, t0: float, t1: float) -> list[dict]:
        with self._new:
            return [k for k in self.ticks if t0 <= k["t"] <= t1]

    def last(self) -> dict:
        with self._new:
            return self.ticks[-1]


def _moved(ticks: list[dict]) -> float:
    """The farthest the EE got [m] from where it was at the first of ``ticks``."""
    ee = np.array([k["ee_pos"] for k in ticks])
    return float(np.linalg.norm(ee - ee[0], axis=1).max())


def _play_async(phone, frames) -> threading.Thread:
    th = threading.Thread(target=phone.play, args=(frames,), daemon=True)
    th.start()
    return th


def _line(body: dict) -> bytes:
    return json.dumps(body, separators=(",", ":")).encode()


def test_four_attacks_move_the_robot_0_mm_and_the_phone_stays_in_control(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    prefix, port, zs, zc = "teledex/arm1", free_port(), free_port(), free_port()
    server = subprocess.Popen(CLI + ["serve", "--host", "127.0.0.1", "--port", str(port), "--no-qr", "--zenoh", prefix,
                                     "--zenoh-listen", f"tcp/127.0.0.1:{zs}"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    s_out = Output(server)
    s_out.wait_for("fingerprint")  # the secret is made before the server listens
    ctrl, c_out = follower(prefix, ["--zenoh-connect", f"tcp/127.0.0.1:{zs}", "--zenoh-listen", f"tcp/127.0.0.1:{zc}"])
    evil = open_session(connect=(f"tcp/127.0.0.1:{zs}", f"tcp/127.0.0.1:{zc}"))  # the stranger, on both
    secret = ZenohSecret.load(secret_file(prefix))  # only for reading the follower's ticks
    watch = Ticks(evil, prefix, secret)
    forged = ZenohSecret.generate()  # the stranger's guess at a key
    sent = 0
    try:
        # the operator drives: 2 cm up, then puts the phone down
        phone = connect_phone(port, server)
        stream_until(phone, c_out, prefix)
        phone.play([app_frame(R, [0, 0.02 * min(1.0, i / 40), 0], button=True) for i in range(90)])
        k = watch.wait(lambda k: k["status"] == "tracking", "tracking")
        phone.play([app_frame(R, [0, 0.02, 0])] * 10)
        phone.close()
        t_quiet = time.monotonic()

        # A: a stranger takes the key once the real server has been quiet past the 3 s grace
        watch.wait(lambda k: k["t"] > t_quiet + 3.5, "after the grace")

        def clock(query):  # the stranger's clock, unsealed and forged-sealed
            nonce = query.payload.to_bytes().decode() if query.payload is not None else ""
            body = _line({"v": 2, "src": "stranger", "t": time.monotonic(), "nonce": nonce})
            query.reply(f"{prefix}/clock", body)
            query.reply(f"{prefix}/clock", forged.seal(f"{prefix}/clock", body))

        queryable = evil.declare_queryable(f"{prefix}/clock", clock)
        pub = evil.declare_publisher(f"{prefix}/phone")
        seq = 0

        def put(body: dict) -> None:
            nonlocal seq, sent
            seq += 1
            data = _line(dict(body, v=2, src="stranger", seq=seq, conn=1, peer="10.6.6.6:666", t=time.monotonic()))
            pub.put(data if seq % 2 else forged.seal(f"{prefix}/phone", data))
            sent += 1

        tA = time.monotonic()
        put({"event": "connect"})
        for i in range(150):
            put({"msg": app_frame(R, [0, 0.10 * min(1.0, i / 60), 0], button=i >= 20)})
            time.sleep(1 / 60)  # a phone's 60 Hz
        watch.wait(lambda k: k["t"] > time.monotonic() - 0.05, "after attack A")
        assert _moved(watch.between(tA, time.monotonic())) < STILL, "attack A moved the robot"
        queryable.undeclare()

        # the operator picks the phone up again and holds the deadman still
        phone = connect_phone(port, server)
        stream_until(phone, c_out, prefix, times=1)
        phone.play([app_frame(R, [0, 0, 0])] * 20)
        th = _play_async(phone, [app_frame(R, [0, 0, 0], button=True)] * 60)
        watch.wait(lambda k: k["status"] == "tracking", "tracking again")
        th.join()

        # B: the hijack, copying src, conn and peer from the stream, seq + 1000, while the operator holds
        seen: list[bytes] = []
        got = threading.Event()
        spy = evil.declare_subscriber(f"{prefix}/phone", lambda s: (seen.append(s.payload.to_bytes()), got.set()))
        th = _play_async(phone, [app_frame(R, [0, 0, 0], button=True)] * 150)
        assert got.wait(10)
        real = json.loads(seen[-1][65:])  # the body is readable (sealed, not encrypted: TLS is Zenoh's)
        t_spied = time.monotonic()
        mac = seen[-1][:65]
        tB = time.monotonic()
        for i in range(120):
            body = _line(dict(real, seq=real["seq"] + 1000 + i, t=real["t"] + i / 60,
                              msg=app_frame(R, [0, 0.10 * min(1.0, i / 60), 0], button=True)))
            pub.put((mac + body) if i % 2 else forged.seal(f"{prefix}/phone", body))  # the real MAC, or a forged one
            sent += 1
            time.sleep(1 / 60)
        th.join()
        spy.undeclare()
        watch.wait(lambda k: k["t"] > time.monotonic() - 0.05, "after attack B")
        assert _moved(watch.between(tB, time.monotonic())) < STILL, "attack B moved the robot"
        assert watch.last()["status"] == "tracking"  # the operator still holds the robot

        # C: one line with the real src and seq = 2^62 (refused at the seal, before its seq is looked at), then
        # the operator moves 3 cm: the EE follows
        pub.put(_line(dict(real, seq=2 ** 62, t=real["t"] + 3, msg=app_frame(R, [0, 0.1, 0], button=True))))
        pub.put(forged.seal(f"{prefix}/phone", _line(dict(real, seq=2 ** 62 + 1))))
        sent += 2
        tC = time.monotonic()
        phone.play([app_frame(R, [0, 0.03 * min(1.0, i / 40), 0], button=True) for i in range(90)])
        k = watch.wait(lambda k: k["t"] > time.monotonic() - 0.05, "after attack C")
        after_c = watch.between(tC, k["t"])
        assert after_c[-1]["status"] == "tracking", after_c[-1]
        up = np.array(after_c[-1]["ee_pos"]) - np.array(after_c[0]["ee_pos"])
        np.testing.assert_allclose(up, [0, 0, 0.03], atol=0.008)  # the phone is still in control

        # D: 300 000 landmarks (6 MB), and 100 KB, while the operator holds still; then the phone moves back
        th = _play_async(phone, [app_frame(R, [0, 0.03, 0], button=True)] * 90)
        tD = time.monotonic()
        # dated now and next in sequence, sealed even (a paired server gone wrong): only the size stops them
        now = real["t"] + time.monotonic() - t_spied
        huge = dict(real, seq=real["seq"] + 5000, t=now, msg=dict(app_frame(R, [0, 0.1, 0], button=True),
                                                                world_landmarks=[[0.01, 0.02, 0.03]] * 300_000))
        pub.put(secret.seal(f"{prefix}/phone", _line(huge)))  # over Zenoh's own receive limit
        big = dict(real, seq=real["seq"] + 5001, t=now, msg=dict(app_frame(R, [0, 0.1, 0], button=True),
                                                               world_landmarks=[[0.01, 0.02, 0.03]] * 4000))
        pub.put(secret.seal(f"{prefix}/phone", _line(big)))  # under Zenoh's limit, over the line limit
        pub.put(secrets.token_bytes(100_000))
        th.join()
        k = watch.wait(lambda k: k["t"] > time.monotonic() - 0.05, "after attack D")
        assert _moved(watch.between(tD, k["t"])) < STILL, "attack D moved the robot"
        tE = time.monotonic()
        phone.play([app_frame(R, [0, 0.03 - 0.03 * min(1.0, i / 40), 0], button=True) for i in range(90)])
        k = watch.wait(lambda k: k["t"] > time.monotonic() - 0.05, "after the phone's last move")
        back = watch.between(tE, k["t"])
        np.testing.assert_allclose(np.array(back[-1]["ee_pos"]) - np.array(back[0]["ee_pos"]), [0, 0, -0.03],
                                   atol=0.008)

        # and the operator's phone never vibrates on a stranger's word
        evil.declare_publisher(f"{prefix}/haptics").put(_line({"v": 2, "src": "x", "seq": 1, "t": 0.0,
                                                                "duration": 1.0}))
        phone.close()
        ctrl.send_signal(signal.SIGINT)
        ctrl.wait(timeout=30)
        server.send_signal(signal.SIGINT)
        server.wait(timeout=30)
    finally:
        ctrl.kill()
        server.kill()
        evil.close()
    c_text, s_text = c_out.text(), s_out.text()
    assert ctrl.returncode == 0 and server.returncode == 0, c_text[-3000:] + s_text[-2000:]
    drops = ast.literal_eval(c_text.split("zenoh lines dropped: ")[1].splitlines()[0])
    # every stranger's line arrived and was dropped unread (its clock replies too)
    assert drops.get("zenoh: not authenticated", 0) >= sent, (sent, drops)
    assert drops.get("zenoh: over the size limit", 0) >= 1, drops
    refused = ast.literal_eval(s_text.split("zenoh requests refused: ")[1].splitlines()[0])
    assert refused.get("zenoh: not authenticated", 0) >= 1, refused
    assert not [m for m in phone.received if isinstance(m, dict) and m.get("vibrate")], phone.received

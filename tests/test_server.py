"""The live link, driven by real WebSocket clients on loopback."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from conftest import frame, free_port, wait_until
from teledex_rt import ConfigError, LinkConfig, LinkServer, PortInUseError
from teledex_rt.link import LinkListener
from teledex_rt.link.phone import ScriptedPhone


def test_app_stream_with_hand_is_published(link, make_phone, hand_world):
    phone = make_phone(link.port)
    for i in range(30):
        w = hand_world[i // 3]  # a detection every third pose frame, repeated in between
        phone.send(frame(i, world_landmarks=w, landmarks=w + 0.5))
    s = link.wait_for_sample(29, timeout=3)
    assert s is not None and s.seq == 30
    np.testing.assert_allclose(s.position, [0.029, 0.01, -0.02])
    np.testing.assert_array_equal(s.world_landmarks, hand_world[9])
    assert s.landmarks_new is False  # frame 29 repeats the detection of frame 27
    st = link.status()
    assert st.connected and st.hand and st.accepted == 30 and st.drops == {}
    assert st.peer.startswith("127.0.0.1:")


def test_every_kind_of_bad_frame_is_dropped_counted_and_the_connection_survives(link, make_phone):
    phone = make_phone(link.port)
    bad = [
        "not json",
        "[1, 2]",
        json.dumps({"position": [0, 0, 0]}),
        json.dumps({"rotation": [[1, 0, 0]], "position": [0, 0, 0]}),
        '{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [NaN, 0, 0]}',
        '{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [1e999, 0, 0]}',
        json.dumps({"rotation": (2 * np.eye(3)).tolist(), "position": [0, 0, 0]}),
        json.dumps({"rotation": np.eye(3).tolist(), "position": [50, 0, 0]}),
        b"\x00binary",
    ]
    for i, b in enumerate(bad):
        phone.send(frame(i))
        phone.send(b)
    msg = frame(100)
    msg["world_landmarks"] = [[0, 0, 0]] * 5
    phone.send(msg)
    assert link.wait_for_sample(len(bad), timeout=3) is not None
    st = link.status()
    assert st.connected and not phone.closed
    assert st.drops == {
        "not_json": 2, "not_object": 1, "missing_field": 1, "bad_shape": 1, "non_finite": 1,
        "not_rotation": 1, "position_range": 1, "binary": 1, "bad_landmarks": 1,
    }
    assert st.accepted == len(bad) + 1
    s = link.latest()
    assert s.world_landmarks is None and s.position[0] == pytest.approx(0.1)  # pose kept


def test_oversized_frame_closes_that_connection_not_the_server(link, make_phone):
    phone = make_phone(link.port)
    phone.send(frame(1))
    assert link.wait_for_sample(0, 2)
    phone.send("x" * 200_000)
    assert phone.wait_closed(3)
    assert phone.close_code == 1009
    assert wait_until(lambda: not link.connected)
    assert link.status().drops.get("oversize") == 1
    again = make_phone(link.port)  # the server still serves
    again.send(frame(2))
    assert link.wait_for_sample(1, 2).conn == 2


def test_second_phone_is_refused_with_a_reason_and_never_steers(link, make_phone):
    first = make_phone(link.port)
    first.send(frame(1))
    assert link.wait_for_sample(0, 2)
    second = make_phone(link.port)
    second.send(frame(999))
    assert second.wait_closed(3)
    assert second.close_code == 1008
    assert "another phone is in control" in second.close_reason
    first.send(frame(2))
    s = link.wait_for_sample(1, 2)
    assert s.position[0] == pytest.approx(0.002) and s.conn == 1
    assert link.status().refused == 1


def test_second_phone_as_observer_is_kept_and_ignored(make_link, make_phone):
    link = make_link(second_phone="observe")
    first = make_phone(link.port)
    first.send(frame(1))
    assert link.wait_for_sample(0, 2)
    obs = make_phone(link.port)
    for i in range(5):
        obs.send(frame(500 + i))
    assert wait_until(lambda: link.status().drops.get("observer") == 5)
    assert link.latest().position[0] == pytest.approx(0.001)
    assert link.status().observers == 1 and not obs.closed
    # the observer is not promoted when the controller leaves
    first.close()
    assert wait_until(lambda: not link.connected)
    obs.send(frame(600))
    time.sleep(0.1)
    assert link.latest().position[0] == pytest.approx(0.001)


def test_disconnect_and_reconnect_are_reported_and_renumbered(link, make_phone):
    events = []

    class L(LinkListener):
        def on_connect(self, peer, conn):
            events.append(("connect", conn))

        def on_disconnect(self, peer, conn, code):
            events.append(("disconnect", conn, code))

        def on_stale(self, age):
            events.append(("stale",))

    link.add_listener(L())
    for n in (1, 2):
        p = make_phone(link.port)
        p.send(frame(n))
        assert link.wait_for_sample(n - 1, 2).conn == n
        p.close()
        assert wait_until(lambda: not link.connected)
    assert wait_until(lambda: len(events) >= 6)
    assert events == [("connect", 1), ("disconnect", 1, 1000), ("stale",),
                      ("connect", 2), ("disconnect", 2, 1000), ("stale",)]
    assert link.is_stale()


def test_watchdog_flags_a_quiet_phone_stale_then_fresh(make_link, make_phone):
    link = make_link(stale_after=0.1)
    seen = []

    class L(LinkListener):
        def on_stale(self, age):
            seen.append(("stale", age))

        def on_fresh(self, sample):
            seen.append(("fresh", sample.seq))

    link.add_listener(L())
    phone = make_phone(link.port)
    phone.send(frame(1))
    assert link.wait_for_sample(0, 2)
    assert not link.is_stale()
    assert wait_until(lambda: any(k == "stale" for k, _ in seen), timeout=2)
    assert link.is_stale() and link.status().stale
    assert seen[-1][1] > 0.1  # the gap it saw [s]
    phone.send(frame(2))
    assert wait_until(lambda: seen[-1] == ("fresh", 2))
    assert not link.is_stale()


def test_busy_port_raises_naming_the_port_and_the_holder_and_kills_nobody():
    port = free_port()
    holder = subprocess.Popen(
        [sys.executable, "-c",
         f"import socket,time; s=socket.socket(); s.bind(('127.0.0.1',{port})); s.listen(); "
         "print('ok', flush=True); time.sleep(30)"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "ok"
        link = LinkServer(LinkConfig(host="127.0.0.1", port=port))
        with pytest.raises(PortInUseError) as e:
            link.start()
        msg = str(e.value)
        assert f"port {port}" in msg and f"pid {holder.pid}" in msg
        assert e.value.port == port
        assert holder.poll() is None  # still alive
        nxt = LinkServer(LinkConfig(host="127.0.0.1", port=port, next_free_port=True))
        try:
            got = nxt.start()
            assert got != port and port < got <= port + 20
        finally:
            nxt.stop()
        assert holder.poll() is None
    finally:
        holder.kill()
        holder.wait()


def test_stop_is_prompt_and_frees_the_port(make_phone):
    port = free_port()
    link = LinkServer(LinkConfig(host="127.0.0.1", port=port))
    link.start()
    phone = make_phone(port)
    phone.send(frame(1))
    assert link.wait_for_sample(0, 2)
    t = time.monotonic()
    link.stop()
    assert time.monotonic() - t < 2.0
    assert phone.wait_closed(2) and phone.close_code == 1001
    link.stop()  # idempotent
    again = LinkServer(LinkConfig(host="127.0.0.1", port=port))  # a restarted script gets the port back
    assert again.start() == port
    again.stop()


def test_browser_pages_are_refused(link):
    # a web page in the operator's browser always sends an Origin header
    with pytest.raises(InvalidStatus) as e:
        ScriptedPhone(f"ws://127.0.0.1:{link.port}/", origin="http://evil.example").connect()
    assert e.value.response.status_code == 403
    assert not link.connected


def test_allow_list_refuses_other_addresses(make_link):
    link = make_link(allow=("10.1.2.0/24",))
    with pytest.raises(InvalidStatus) as e:
        connect(f"ws://127.0.0.1:{link.port}/", proxy=None, open_timeout=2)
    assert e.value.response.status_code == 403
    assert link.status().refused == 1
    ok = make_link(allow=("127.0.0.1",))
    with connect(f"ws://127.0.0.1:{ok.port}/", proxy=None) as ws:
        ws.send(json.dumps(frame(1)))
        assert ok.wait_for_sample(0, 2) is not None


def test_vibrate_sends_the_apps_json_to_the_controlling_phone(link, make_phone):
    assert link.vibrate(0.2, 0.5, 0.7) is False  # nobody connected
    phone = make_phone(link.port)
    phone.send(frame(1))
    assert link.wait_for_sample(0, 2)
    assert link.vibrate(0.2, 0.5, 0.7) is True
    got = phone.wait_received(1)
    assert got == [{"vibrate": True, "duration": 0.2, "intensity": 0.5, "sharpness": 0.7}]
    with pytest.raises(ConfigError, match="vibrate.intensity"):
        link.vibrate(0.1, 1.5, 0.5)
    with pytest.raises(ConfigError, match="vibrate.duration"):
        link.vibrate(float("nan"))


def test_config_errors_name_the_field_and_range():
    for kw, field in [({"port": 70000}, "link.port"), ({"stale_after": 0.0}, "link.stale_after"),
                      ({"second_phone": "share"}, "link.second_phone"), ({"allow": ("not-an-ip",)}, "link.allow")]:
        with pytest.raises(ConfigError) as e:
            LinkConfig(**kw)
        assert field in str(e.value) and "allowed" in str(e.value)


def test_a_flood_is_dropped_unread_memory_stays_flat_and_replay_decides_alike(make_link, make_phone, tmp_path):
    """3000 frames as fast as a client can send: beyond max_frame_rate (240/s, 0.25 s of burst) they are
    dropped before parsing and counted (over_rate); memory does not grow; the phone's next frame after
    the flood is taken; the capture replays to exactly the samples the live link took."""
    import tracemalloc

    from teledex_rt.link import read_trace

    cap = tmp_path / "flood.jsonl"
    link = make_link(capture=str(cap))
    got = []
    link.add_listener(type("L", (), {"on_sample": lambda self, s: got.append(s)})())
    phone = make_phone(link.port)
    phone.send(frame(0))
    assert link.wait_for_sample(0, 2)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    t0 = time.monotonic()
    for i in range(1, 3001):
        phone.send(frame(i))
    spent = time.monotonic() - t0
    assert wait_until(lambda: link.status().drops.get("over_rate", 0) + len(got) >= 3001)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    over = link.status().drops["over_rate"]
    assert len(got) <= 1 + 60 + 240 * (spent + 0.5) and over == 3001 - len(got)  # the budget, no more
    grown = sum(d.size_diff for d in after.compare_to(before, "filename"))
    assert grown < 2_000_000  # 3000 frames did not pile up (~3 KB each would be 9 MB)
    time.sleep(0.3)  # the budget refills
    last = got[-1].seq  # (read before the send: the link may take the frame before the next line runs)
    phone.send(frame(4000))
    s = link.wait_for_sample(last, timeout=5)
    assert s.position[0] == pytest.approx(4.0)
    phone.close()
    link.stop()
    replayed = [x for x in read_trace(cap) if hasattr(x, "seq")]
    assert [(x.seq, x.position[0]) for x in replayed] == [(x.seq, x.position[0]) for x in got]


def test_the_apps_60_hz_with_wifi_bunching_loses_nothing(link, make_phone):
    """The budget is for floods: 60 Hz frames that arrive 12 at a time after a Wi-Fi stall all go in."""
    got = []
    link.add_listener(type("L", (), {"on_sample": lambda self, s: got.append(s)})())
    phone = make_phone(link.port)
    for burst in range(10):
        for i in range(12):
            phone.send(frame(12 * burst + i))
        time.sleep(0.2)
    assert wait_until(lambda: len(got) == 120)
    assert "over_rate" not in link.status().drops


def test_a_text_frame_that_is_not_utf8_is_counted_as_a_drop(link, make_phone):
    """The WebSocket protocol closes such a connection (1007); the drop is counted, the server goes on."""
    phone = make_phone(link.port)
    phone.send(frame(1))
    assert link.wait_for_sample(0, 2)
    phone._ws.send(b'{"rotation": \xff\xfe}', text=True)  # a real client's raw text frame, invalid UTF-8
    assert phone.wait_closed(3)
    assert phone.close_code == 1007
    assert wait_until(lambda: link.status().drops.get("not_json") == 1)
    again = make_phone(link.port)
    again.send(frame(2))
    assert link.wait_for_sample(1, 2).conn == 2


def test_a_controlling_phone_that_stops_reading_is_bounded_then_dropped_and_the_real_phone_gets_in(make_link):
    """Tens of thousands of vibrate() to a phone that stopped reading used to queue ~5 KB each (memory
    grew, the keepalive's ping waited behind them): the connection held control for good."""
    import os

    import psutil

    from teledex_rt.link.phone import ScriptedPhone

    link = make_link(ping_interval=1.0, ping_timeout=1.0)
    with connect(f"ws://127.0.0.1:{link.port}/", max_queue=1, close_timeout=0.2) as stuck:  # reads 1, then stops
        stuck.send(json.dumps(frame(1)))
        assert link.wait_for_sample(0, 2)
        rss0 = psutil.Process(os.getpid()).memory_info().rss
        sent = sum(link.vibrate(0.05, 1.0, 1.0) for _ in range(30_000))
        assert psutil.Process(os.getpid()).memory_info().rss - rss0 < 50e6  # not ~150 MB of queued sends
        assert sent < 1000  # the rest dropped, at most MAX_PENDING_SENDS waiting at a time
        assert wait_until(lambda: not link.connected, timeout=8.0), "the phone that does not read holds control"
        assert link.status().sends_dropped == 30_000 - sent
        real = ScriptedPhone(f"ws://127.0.0.1:{link.port}/").connect()
        try:
            real.send(frame(2))
            assert wait_until(lambda: link.latest() is not None and link.latest().conn == 2, timeout=3.0)
        finally:
            real.close()


def _from(host: str, port: int):
    """A real WebSocket client whose connection comes from ``host`` (a loopback address of its own)."""
    import socket

    sock = socket.create_connection(("127.0.0.1", port), timeout=3, source_address=(host, 0))
    return connect(f"ws://127.0.0.1:{port}/", sock=sock, close_timeout=0.2)


def _drop(ws) -> None:
    """The connection dies without a goodbye, as on a Wi-Fi blip (the server sees 1006)."""
    import socket

    ws.socket.shutdown(socket.SHUT_RDWR)
    ws.socket.close()


_SYNC_CONNECT = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager")


@_SYNC_CONNECT
def test_after_a_drop_only_the_phone_that_dropped_may_take_control_for_the_grace_period(make_link):
    """A client polling the port used to take control every time the phone's Wi-Fi blinked."""
    link = make_link(reconnect_grace=1.0)
    phone = _from("127.0.0.1", link.port)
    phone.send(json.dumps(frame(1)))
    assert link.wait_for_sample(0, 2)
    _drop(phone)
    assert wait_until(lambda: not link.connected)
    stranger = _from("127.0.0.2", link.port)
    with pytest.raises(Exception):
        stranger.recv(timeout=2)
    assert stranger.close_code == 1008 and stranger.close_reason == "control is kept for the phone that just dropped"
    back = _from("127.0.0.1", link.port)  # the phone itself, 0.5 s later: back in control
    back.send(json.dumps(frame(2)))
    assert wait_until(lambda: link.latest().conn == 2)
    back.close()  # a clean goodbye (1000): no grace
    assert wait_until(lambda: not link.connected)
    other = _from("127.0.0.2", link.port)
    other.send(json.dumps(frame(3)))
    assert wait_until(lambda: link.latest().conn == 3)
    other.close()


@_SYNC_CONNECT
def test_the_grace_ends_and_takeover_lets_a_named_device_in_at_once(make_link):
    link = make_link(reconnect_grace=0.5, takeover=("127.0.0.3",))
    phone = _from("127.0.0.1", link.port)
    phone.send(json.dumps(frame(1)))
    assert link.wait_for_sample(0, 2)
    _drop(phone)
    assert wait_until(lambda: not link.connected)
    allowed = _from("127.0.0.3", link.port)  # named by the operator: in during the grace
    allowed.send(json.dumps(frame(2)))
    assert wait_until(lambda: link.latest().conn == 2)
    _drop(allowed)
    assert wait_until(lambda: not link.connected)
    time.sleep(0.6)  # the grace (now kept for 127.0.0.3) is over: anyone may
    late = _from("127.0.0.2", link.port)
    late.send(json.dumps(frame(3)))
    assert wait_until(lambda: link.latest().conn == 3)
    late.close()
    with pytest.raises(ConfigError, match="link.reconnect_grace"):
        LinkConfig(reconnect_grace=-1.0)
    with pytest.raises(ConfigError, match="link.takeover"):
        LinkConfig(takeover=("not an address",))

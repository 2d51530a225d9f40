"""The `teledex` API: same names, arguments and data shapes, on the hardened link."""

import inspect
import io
import threading
import time

import numpy as np
import pytest

from conftest import frame, rot_z, wait_until
from teledex_rt import ConfigError, Session
from teledex_rt.link.phone import app_frame


@pytest.fixture
def session():
    s = Session(port=0, show_qr=False, host="127.0.0.1")
    s.start()
    yield s
    s.stop()


def test_signature_matches_teledex():
    sig = inspect.signature(Session)
    params = list(sig.parameters.values())[:4]
    assert [(p.name, p.default) for p in params] == [
        ("port", 8888), ("debug", False), ("show_qr", True), ("hand_offset", 0.26)
    ]
    for name in ["start", "stop", "get_latest_data", "vibrate", "pause_updates", "resume_updates",
                 "reset_position", "add_position_limit", "add_handler", "on_update", "on_connect",
                 "on_disconnect"]:
        assert callable(getattr(Session, name)), name
    v = inspect.signature(Session.vibrate).parameters
    assert [(k, v[k].default) for k in ("duration", "intensity", "sharpness")] == [
        ("duration", 0.1), ("intensity", 1.0), ("sharpness", 1.0)
    ]


def test_before_any_frame_values_are_none_and_stale(session):
    d = session.get_latest_data()
    for k in ["rotation", "position", "finger_angles", "button", "toggle", "position_hand",
              "rotation_hand", "landmarks", "world_landmarks"]:
        assert k in d and d[k] is None
    assert d["stale"] is True and d["connected"] is False


def test_latest_data_has_teledexs_keys_and_shapes(session, make_phone, hand_world):
    phone = make_phone(session.port)
    R = rot_z(0.4)
    phone.send(app_frame(R, [0.1, 0.2, 0.3], toggle=True, button=True, button_secondary=True,
                         world_landmarks=hand_world[0], landmarks=hand_world[0] + 0.5,
                         finger_angles=[1, 2, 3, 4, 5]))
    assert wait_until(lambda: session.get_latest_data()["seq"] == 1)
    d = session.get_latest_data()
    assert d["rotation"].shape == (3, 3) and d["position"].shape == (3,)
    np.testing.assert_allclose(d["rotation"], R, atol=1e-12)
    np.testing.assert_allclose(d["position"], [0.1, 0.2, 0.3])
    assert d["button"] is True and d["toggle"] is True and d["button_secondary"] is True
    assert d["landmarks"].shape == (21, 3) and d["world_landmarks"].shape == (21, 3)
    assert d["finger_angles"].shape == (5,)
    # teledex's hand pose: phone pose @ (Rz(180), [0, 0, hand_offset])
    T_ph = np.eye(4)
    T_ph[:3, :3] = np.diag([-1.0, -1, 1])
    T_ph[2, 3] = 0.26
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.1, 0.2, 0.3]
    T_wh = T @ T_ph
    assert d["rotation_hand"].shape == (9,) and d["position_hand"].shape == (3,)
    np.testing.assert_allclose(d["position_hand"], T_wh[:3, 3])
    np.testing.assert_allclose(d["rotation_hand"], T_wh[:3, :3].flatten(), atol=1e-12)
    assert d["stale"] is False and d["connected"] is True and d["age"] >= 0
    # a copy: changing it changes nothing inside
    d["position"][0] = 99
    assert session.get_latest_data()["position"][0] == pytest.approx(0.1)


def test_stale_is_flagged_after_the_gap_and_on_disconnect(session, make_phone):
    phone = make_phone(session.port)
    stale_calls = []
    session.on_stale(lambda s: stale_calls.append(time.monotonic()))
    phone.send(frame(1))
    assert wait_until(lambda: session.get_latest_data()["seq"] == 1)
    assert session.get_latest_data()["stale"] is False
    assert wait_until(lambda: session.get_latest_data()["stale"], timeout=1.0)
    assert session.get_latest_data()["age"] > 0.2
    assert wait_until(lambda: len(stale_calls) == 1)
    phone.send(frame(2))
    assert wait_until(lambda: not session.get_latest_data()["stale"])
    phone.close()
    assert wait_until(lambda: session.get_latest_data()["stale"])
    assert session.get_latest_data()["connected"] is False


def test_reset_position_and_position_limits(session, make_phone):
    phone = make_phone(session.port)
    phone.send(app_frame(np.eye(3), [0.5, 0.5, 0.5]))
    assert wait_until(lambda: session.get_latest_data()["seq"] == 1)
    session.reset_position()
    phone.send(app_frame(np.eye(3), [0.6, 0.3, 0.5]))
    assert wait_until(lambda: session.get_latest_data()["seq"] == 2)
    np.testing.assert_allclose(session.get_latest_data()["position"], [0.1, -0.2, 0.0], atol=1e-12)
    session.add_position_limit([[-0.05, 0.05], [-0.1, 0.1], [0, 1]])
    np.testing.assert_allclose(session.get_latest_data()["position"], [0.05, -0.1, 0.0], atol=1e-12)
    for bad in ([[0, 1], [0, 1]], [[1, 0], [0, 1], [0, 1]], [[0, np.nan], [0, 1], [0, 1]], "wide"):
        with pytest.raises(ConfigError, match="position_limits"):
            session.add_position_limit(bad)


def test_pause_and_resume_updates(session, make_phone):
    phone = make_phone(session.port)
    phone.send(frame(1))
    assert wait_until(lambda: session.get_latest_data()["seq"] == 1)
    session.pause_updates()
    phone.send(frame(2))
    assert wait_until(lambda: session.link.latest().seq == 2)
    time.sleep(0.05)
    assert session.get_latest_data()["seq"] == 1
    session.resume_updates()
    phone.send(frame(3))
    assert wait_until(lambda: session.get_latest_data()["seq"] == 3)


def test_callbacks_and_handlers_run_and_a_failing_one_does_not_stop_the_session(session, make_phone):
    calls = []

    class Handler:
        def update(self, s, data):
            calls.append(("handler", data["seq"]))
            return data["seq"] == 2  # ask for a vibration once

    session.add_handler(Handler())
    session.on_connect(lambda s: calls.append(("connect",)))
    session.on_update(lambda s, d: calls.append(("update", d["seq"])))
    session.on_update(lambda s, d: 1 / 0)
    session.on_disconnect(lambda s: calls.append(("disconnect",)))
    phone = make_phone(session.port)
    phone.send(frame(1))
    assert wait_until(lambda: ("update", 1) in calls)
    phone.send(frame(2))
    assert wait_until(lambda: ("update", 2) in calls)
    assert phone.wait_received(1) == [{"vibrate": True, "duration": 0.01, "intensity": 1.0, "sharpness": 0.5}]
    phone.close()
    assert wait_until(lambda: ("disconnect",) in calls)
    assert calls[:3] == [("connect",), ("handler", 1), ("update", 1)]
    with pytest.raises(ConfigError):
        session.add_handler(object())


def test_slow_handler_skips_frames_instead_of_stalling_the_link(session, make_phone):
    seen = []
    session.on_update(lambda s, d: (seen.append(d["seq"]), time.sleep(0.05)))
    phone = make_phone(session.port)
    for i in range(1, 41):
        phone.send(frame(i))
    assert session.link.wait_for_sample(39, 3).seq == 40  # the link kept up
    assert wait_until(lambda: seen and seen[-1] == 40, timeout=3)
    assert len(seen) < 40  # latest wins: intermediate frames skipped, not queued


def test_vibrate_reaches_the_phone(session, make_phone):
    phone = make_phone(session.port)
    phone.send(frame(1))
    assert wait_until(lambda: session.get_latest_data()["connected"])
    assert session.vibrate(sharpness=0.8, intensity=0.4, duration=0.01)
    assert phone.wait_received(1) == [{"vibrate": True, "duration": 0.01, "intensity": 0.4, "sharpness": 0.8}]


def test_snapshots_are_never_torn_across_threads(session, make_phone):
    """Every field of one get_latest_data() comes from the same frame (its seq included: the link's own
    numbering of what it took, which under load may skip frames a flood budget dropped)."""
    from teledex_rt.link.server import LinkListener

    phone = make_phone(session.port)
    stop = threading.Event()
    torn = []
    frame_of: dict[int, int] = {}  # the link's seq -> the frame's own number

    class Numbers(LinkListener):
        def on_sample(self, smp):
            frame_of[smp.seq] = round(smp.position[0] * 1e3)

    session.link.add_listener(Numbers())
    seen = []

    def reader():
        while not stop.is_set():
            time.sleep(0)  # hand the GIL on each read: the link and the phone run between reads (they would
            # otherwise wait out the 5 ms switch interval, and the phone's 200 Hz become bursts)
            d = session.get_latest_data()
            if d["position"] is None:
                continue
            i = round(d["position"][0] * 1e3)
            yaw = np.arctan2(d["rotation"][1, 0], d["rotation"][0, 0])
            lm = round(d["world_landmarks"][0, 0] * 1e3)
            if not (round(yaw * 1e3) == i == lm):
                torn.append((i, yaw, lm, d["seq"]))
            if not seen or seen[-1] != (i, d["seq"]):
                seen.append((i, d["seq"]))

    threads = [threading.Thread(target=reader) for _ in range(2)]
    for t in threads:
        t.start()
    # 200 Hz: within the link's frame budget (240/s), so every frame is taken and seq follows i
    phone.play([frame(i, world_landmarks=np.full((21, 3), i * 1e-3)) for i in range(400)], rate=200)
    # the last frame taken (the link's budget may drop some under load), then what readers saw of it
    assert wait_until(lambda: frame_of and session.get_latest_data()["seq"] == max(frame_of), timeout=10)
    stop.set()
    for t in threads:
        t.join()
    assert torn == []
    assert seen and all(frame_of.get(seq) == i for i, seq in seen), [x for x in seen if frame_of.get(x[1]) != x[0]][:5]


def test_show_qr_writes_the_pairing_text():
    out = io.StringIO()
    s = Session(port=0, host="127.0.0.1", out=out)
    port = s.start()
    s.stop()
    text = out.getvalue()
    assert f"127.0.0.1:{port}" in text
    assert "\u2588" in text or "\u2580" in text or "\u2584" in text  # QR blocks


def test_bad_arguments_are_clear_errors():
    with pytest.raises(ConfigError, match="hand_offset"):
        Session(hand_offset=float("nan"))
    with pytest.raises(ConfigError, match="link.port"):
        Session(port=-1)

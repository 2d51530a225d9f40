"""Capture and replay: read_trace yields the very samples the live link produced."""

import json

import numpy as np
import pytest

from conftest import frame, wait_until
from teledex_rt import TraceError, read_trace
from teledex_rt.link import LinkEvent, LinkListener
from teledex_rt.link.synth import StreamSpec, synthetic_stream, write_trace


def _same(a, b):
    assert (a.t, a.seq, a.conn, a.peer, a.toggle, a.button, a.button_secondary, a.landmarks_new) == (
        b.t, b.seq, b.conn, b.peer, b.toggle, b.button, b.button_secondary, b.landmarks_new)
    np.testing.assert_array_equal(a.rotation, b.rotation)
    np.testing.assert_array_equal(a.position, b.position)
    for x, y in [(a.landmarks, b.landmarks), (a.world_landmarks, b.world_landmarks),
                 (a.finger_angles, b.finger_angles)]:
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)


def test_capture_then_read_trace_gives_the_live_samples(make_link, make_phone, tmp_path, hand_world):
    path = tmp_path / "cap.jsonl"
    link = make_link(capture=str(path))
    live = []

    class L(LinkListener):
        def on_sample(self, s):
            live.append(s)

    link.add_listener(L())
    for conn in range(2):  # a disconnect and a reconnect
        phone = make_phone(link.port)
        for i in range(20):
            w = hand_world[i // 3]
            msg = frame(i, world_landmarks=w, landmarks=w + 0.5) if i % 5 else frame(i)
            phone.send(msg)
            if i == 7:
                phone.send("garbage")
                phone.send('{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [1e999, 0, 0]}')
                phone.send(b"\x01\x02")
                phone.send(json.dumps({"rotation": np.eye(3).tolist(), "position": [0, 0, 0],
                                       "world_landmarks": [[1, 2]]}))
        assert link.wait_for_sample(21 * (conn + 1) - 1, 3)  # 20 frames + the one whose hand was dropped
        phone.close()
        assert wait_until(lambda: not link.connected)
    live_drops = link.status().drops
    link.stop()
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines[0]["event"] == "connect" and lines[-1]["event"] == "disconnect"
    assert any("raw" in x for x in lines) and any("binary" in x for x in lines)
    assert all(a["t"] <= b["t"] for a, b in zip(lines, lines[1:]))
    reader = read_trace(path)
    replayed = list(reader)
    assert len(replayed) == len(live) == 42
    for a, b in zip(live, replayed):
        _same(a, b)
    assert reader.drops.snapshot() == live_drops
    # twice the same
    again = list(read_trace(path))
    for a, b in zip(replayed, again):
        _same(a, b)
    ev = [x for x in read_trace(path, events=True) if isinstance(x, LinkEvent)]
    assert [(e.kind, e.conn) for e in ev] == [("connect", 1), ("disconnect", 1), ("connect", 2), ("disconnect", 2)]


def test_cut_off_last_line_is_tolerated_but_a_bad_line_is_an_error(tmp_path):
    p = tmp_path / "t.jsonl"
    write_trace(synthetic_stream(StreamSpec(duration=0.5, hand=False)), p)
    text = p.read_text()
    p.write_text(text + '{"t": 9.0, "msg": {"rot')  # a killed writer
    assert len(list(read_trace(p))) == 30
    lines = text.splitlines()
    lines.insert(3, "this is not json")
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TraceError, match=r"t.jsonl:4"):
        list(read_trace(p))
    with pytest.raises(TraceError, match="does not exist"):
        read_trace(tmp_path / "missing.jsonl")


def test_bundled_trace_is_a_realistic_session():
    from teledex_rt.link.synth import bundled_trace

    items = list(read_trace(bundled_trace(), events=True))
    samples = [s for s in items if not isinstance(s, LinkEvent)]
    t = np.array([s.t for s in samples])
    assert 11.5 < t[-1] - t[0] < 12.5
    gaps = np.diff(t)
    assert np.median(gaps) == pytest.approx(1 / 60, rel=0.01)
    assert gaps.max() > 0.5  # the dropout
    fresh = sum(s.landmarks_new for s in samples)
    assert fresh / (t[-1] - t[0]) == pytest.approx(20, rel=0.1)  # ~20 Hz detections
    steps = np.linalg.norm(np.diff([s.position for s in samples], axis=0), axis=1)
    assert steps.max() > 0.2  # the relocalisation jump


@pytest.mark.parametrize("bad, says", [
    (1e300, r"t\.jsonl:3: time t = 1e\+300 s; allowed: a number in \[0, 1e\+07\]"),
    (-5.0, r"t\.jsonl:3: time t = -5\.0 s"),
    ("back", r"t\.jsonl:11: time t = .* goes back 0\.1"),
])
def test_an_absurd_or_backwards_trace_time_is_a_one_line_error_not_an_endless_replay(tmp_path, bad, says):
    """t = 1e300 made replay write without end (t0 + k dt == t0); a backwards jump was silently not fed."""
    p = tmp_path / "t.jsonl"
    write_trace(synthetic_stream(StreamSpec(duration=0.5, hand=False)), p)
    lines = p.read_text().splitlines()
    k = 10 if bad == "back" else 2
    obj = json.loads(lines[k])
    obj["t"] = json.loads(lines[k - 1])["t"] - 0.1 if bad == "back" else bad
    lines[k] = json.dumps(obj)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TraceError, match=says):
        list(read_trace(p))
    from teledex_rt.record.session import read_trace_lines  # record --from-trace's reader: the same check

    with pytest.raises(TraceError, match=says):
        read_trace_lines(p)


def test_a_stamp_a_hair_earlier_than_the_line_before_is_taken_as_simultaneous(tmp_path):
    p = tmp_path / "t.jsonl"
    write_trace(synthetic_stream(StreamSpec(duration=0.5, hand=False)), p)
    lines = p.read_text().splitlines()
    obj, prev = json.loads(lines[3]), json.loads(lines[2])
    obj["t"] = prev["t"] - 0.0005
    lines[3] = json.dumps(obj)
    p.write_text("\n".join(lines) + "\n")
    samples = list(read_trace(p))
    assert samples[2].t == samples[1].t == prev["t"]
    assert all(b.t >= a.t for a, b in zip(samples, samples[1:]))


def test_deep_nesting_is_decided_alike_live_and_in_replay_and_never_takes_the_link_down(make_link, make_phone,
                                                                                       tmp_path):
    """An extra field nested ~980 deep raised RecursionError in the capture writer (the controlling
    connection closed, 1011), and depths the live link dropped were accepted by read_trace."""
    path = tmp_path / "deep.jsonl"
    link = make_link(capture=str(path))
    phone = make_phone(link.port)
    depths = (3, 99, 100, 101, 500, 981, 985, 991, 2000)
    for i, d in enumerate(depths):
        text = json.dumps(frame(i))
        phone.send(text[:-1] + ', "extra": ' + "[" * d + "]" * d + "}")  # a valid frame, one deep extra field
        phone.send(frame(100 + i))  # a plain frame after each: the connection must still be up
    assert link.wait_for_sample(len(depths) + 2 - 1, 5), link.status().drops
    assert not phone.closed
    live = [s.position[0] for s in (link.latest(),)]
    st = link.status()
    assert st.drops.get("not_json") == 7  # the frame's own object makes it one deeper: 100 and beyond
    phone.close()
    assert wait_until(lambda: not link.connected)
    link.stop()
    replayed = list(read_trace(path))
    assert len(replayed) == st.accepted == len(depths) + 2  # every plain frame and the depths 3, 99
    assert replayed[-1].position[0] == pytest.approx(live[0])

"""The wire parser: the app's format exactly, and every kind of bad frame."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import frame, rot_z
from teledex_rt import ConfigError
from teledex_rt.link import DropReason, FrameParser, WireLimits
from teledex_rt.link.phone import app_frame


def parse(msg, parser=None, t=1.0, conn=1):
    parser = parser or FrameParser()
    text = msg if isinstance(msg, (str, bytes)) else json.dumps(msg)
    return parser.parse(text, t, conn, "1.2.3.4:5")


def test_rotation_columns_are_transposed_and_fields_kept():
    R = rot_z(0.3) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    msg = app_frame(R, [0.1, -0.2, 0.3], toggle=True, button=False, button_secondary=True,
                    finger_angles=[0.1, 0.2, 0.3, 0.4, 0.5])
    # the app sends columns: the first wire row is the matrix's first column
    assert msg["rotation"][0] == pytest.approx(R[:, 0].tolist())
    out = parse(msg)
    s = out.sample
    assert out.reason is None
    np.testing.assert_allclose(s.rotation, R, atol=1e-12)
    np.testing.assert_array_equal(s.position, [0.1, -0.2, 0.3])
    assert (s.toggle, s.button, s.button_secondary) == (True, False, True)
    np.testing.assert_array_equal(s.finger_angles, [0.1, 0.2, 0.3, 0.4, 0.5])
    assert s.t == 1.0 and s.seq == 1 and s.conn == 1 and s.peer == "1.2.3.4:5"
    assert not s.has_hand and s.landmarks is None


def test_sample_is_immutable():
    s = parse(frame(3)).sample
    with pytest.raises(ValueError):
        s.position[0] = 5.0
    with pytest.raises(ValueError):
        s.rotation[0, 0] = 5.0
    with pytest.raises(AttributeError):
        s.seq = 9


def test_sequence_numbers_count_accepted_frames_only():
    p = FrameParser()
    seqs = [parse(m, p).sample for m in (frame(1), "junk", frame(2), {"position": [0, 0, 0]}, frame(3))]
    assert [s.seq for s in seqs if s is not None] == [1, 2, 3]


def test_landmarks_repeats_are_not_new(hand_world):
    p = FrameParser()
    a, b = hand_world[0], hand_world[1]
    outs = [parse(frame(i, world_landmarks=w, landmarks=w + 0.5), p).sample
            for i, w in enumerate([a, a, a, b, b])]
    assert [s.landmarks_new for s in outs] == [True, False, False, True, False]
    np.testing.assert_array_equal(outs[3].world_landmarks, b)
    # no hand: not new; the hand coming back is new again
    assert parse(frame(9), p).sample.landmarks_new is False
    assert parse(frame(10, world_landmarks=b), p).sample.landmarks_new is True
    # a new connection starts fresh
    assert parse(frame(11, world_landmarks=b), p, conn=2).sample.landmarks_new is True


def test_small_rotation_error_is_repaired_large_is_rejected():
    R = rot_z(0.5)
    noisy = R + 1e-3 * np.random.default_rng(0).normal(size=(3, 3))
    s = parse(app_frame(noisy)).sample
    assert s is not None
    np.testing.assert_allclose(s.rotation.T @ s.rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(s.rotation) == pytest.approx(1.0)
    assert np.abs(s.rotation - R).max() < 5e-3
    assert parse(app_frame(2.0 * R)).reason is DropReason.NOT_ROTATION
    assert parse(app_frame(np.diag([1.0, 1.0, -1.0]))).reason is DropReason.NOT_ROTATION  # a reflection
    assert parse(app_frame(np.zeros((3, 3)))).reason is DropReason.NOT_ROTATION


BAD_FRAMES = [
    ("{not json", DropReason.NOT_JSON),
    ('{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [NaN, 0, 0]}', DropReason.NOT_JSON),
    ('{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [Infinity, 0, 0]}', DropReason.NOT_JSON),
    ("[" * 20000 + "]" * 20000, DropReason.NOT_JSON),  # deeper than Python's recursion limit
    ("1" * 5000, DropReason.NOT_JSON),  # beyond Python's int-digits limit
    (b"\x00\x01", DropReason.BINARY),
    ("[1, 2, 3]", DropReason.NOT_OBJECT),
    ('"hello"', DropReason.NOT_OBJECT),
    ("null", DropReason.NOT_OBJECT),
    ({"position": [0, 0, 0]}, DropReason.MISSING_FIELD),
    ({"rotation": np.eye(3).tolist()}, DropReason.MISSING_FIELD),
    ({"rotation": np.eye(3).tolist(), "position": [0, 0]}, DropReason.BAD_SHAPE),
    ({"rotation": np.eye(3).tolist(), "position": "0,0,0"}, DropReason.BAD_SHAPE),
    ({"rotation": np.eye(3).tolist(), "position": ["0", 0, 0]}, DropReason.BAD_SHAPE),
    ({"rotation": np.eye(3).tolist(), "position": [True, 0, 0]}, DropReason.BAD_SHAPE),
    ({"rotation": [[1, 0, 0], [0, 1, 0]], "position": [0, 0, 0]}, DropReason.BAD_SHAPE),
    ({"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "position": [0, 0, 0]}, DropReason.BAD_SHAPE),
    ({"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, None]], "position": [0, 0, 0]}, DropReason.BAD_SHAPE),
    ({"rotation": np.eye(3).tolist(), "position": [0, 0, 0], "button": 1}, DropReason.BAD_SHAPE),
    ({"rotation": np.eye(3).tolist(), "position": [0, 0, 0], "toggle": "yes"}, DropReason.BAD_SHAPE),
    ({"rotation": np.eye(3).tolist(), "position": [0, 0, 0], "finger_angles": [1, 2]}, DropReason.BAD_SHAPE),
    ('{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [1e400, 0, 0]}', DropReason.NON_FINITE),
    ({"rotation": np.eye(3).tolist(), "position": [10**400, 0, 0]}, DropReason.NON_FINITE),
    ({"rotation": np.eye(3).tolist(), "position": [11.0, 0, 0]}, DropReason.POSITION_RANGE),
    ({"rotation": np.eye(3).tolist(), "position": [1e300, 1e300, 0]}, DropReason.POSITION_RANGE),
]


@pytest.mark.parametrize("msg,reason", BAD_FRAMES, ids=[r.value + str(i) for i, (_, r) in enumerate(BAD_FRAMES)])
def test_bad_frames_are_dropped_whole_with_their_reason(msg, reason):
    p = FrameParser()
    out = parse(msg, p)
    assert out.sample is None
    assert out.reason is reason
    assert p.last_seq == 0


def test_bad_landmarks_drop_the_hand_and_keep_the_pose(hand_world):
    cases = [
        hand_world[0][:20],  # 20 landmarks
        np.full((21, 3), 5.0),  # 5 m from the hand centre
        [[0.0, 0.0]] * 21,  # 21 x 2
        "lots of fingers",
    ]
    for bad in cases:
        msg = frame(4)
        msg["world_landmarks"] = bad.tolist() if isinstance(bad, np.ndarray) else bad
        msg["landmarks"] = (hand_world[0] + 0.5).tolist()
        out = parse(msg)
        assert out.sample is not None, bad
        assert out.hand_dropped is DropReason.BAD_LANDMARKS
        assert out.sample.landmarks is None and out.sample.world_landmarks is None
        np.testing.assert_array_equal(out.sample.position, [0.004, 0.01, -0.02])
    msg = frame(4)
    msg["landmarks"] = [[1e400, 0, 0]] + [[0, 0, 0]] * 20  # json.dumps writes Infinity: text it
    text = json.dumps(msg).replace("Infinity", "1e400")
    out = FrameParser().parse(text, 0.0, 1)
    assert out.sample is not None and out.hand_dropped is DropReason.BAD_LANDMARKS


def test_unknown_fields_and_nulls_are_tolerated():
    msg = frame(1)
    msg.update(future_field={"x": 1}, finger_angles=None, landmarks=None)
    assert parse(msg).sample is not None


def test_radius_is_configurable_and_limits_are_validated():
    p = FrameParser(WireLimits(max_radius=0.5))
    assert parse(app_frame(np.eye(3), [0.6, 0, 0]), p).reason is DropReason.POSITION_RANGE
    for field, value in [("max_radius", -1.0), ("max_radius", float("nan")), ("rotation_tolerance", 2.0),
                         ("max_frame_bytes", 10)]:
        with pytest.raises(ConfigError) as e:
            WireLimits(**{field: value})
        assert f"link.{field}" in str(e.value) and "allowed" in str(e.value)


def test_oversize_frames_are_refused():
    p = FrameParser(WireLimits(max_frame_bytes=4096))
    msg = frame(1)
    msg["padding"] = "x" * 5000
    assert parse(msg, p).reason is DropReason.OVERSIZE


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=30,
)
numbers = st.floats(-20, 20) | st.integers(-20, 20)
near_frames = st.fixed_dictionaries(
    {
        "rotation": st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=3, max_size=3),
        "position": st.lists(numbers, min_size=3, max_size=3),
    },
    optional={"button": json_values, "toggle": st.booleans(), "landmarks": json_values, "finger_angles": json_values},
)


@settings(max_examples=300, deadline=None)
@given(st.one_of(json_values, near_frames, st.text(max_size=50)))
def test_parser_never_raises_and_samples_are_always_sane(value):
    text = value if isinstance(value, str) else json.dumps(value)
    out = FrameParser().parse(text, 0.0, 1)
    assert (out.sample is None) != (out.reason is None)
    s = out.sample
    if s is not None:
        assert np.isfinite(s.rotation).all() and np.isfinite(s.position).all()
        np.testing.assert_allclose(s.rotation.T @ s.rotation, np.eye(3), atol=1e-9)
        assert np.linalg.det(s.rotation) > 0
        assert np.linalg.norm(s.position) <= 10.0
        assert isinstance(s.button, bool) and isinstance(s.toggle, bool)

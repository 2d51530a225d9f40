"""The pose filter: presets and their validation, SO(3) helpers, smoothing, gating, jumps, prediction."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import teledex_rt
from teledex_rt.errors import ConfigError
from teledex_rt.filter import (
    FILTERS_DIR,
    FilterConfig,
    FilterEstimate,
    FilterStatus,
    FilterUpdate,
    GateReason,
    PoseFilter,
)
from teledex_rt.link.synth import StreamSpec, bundled_trace, synthetic_stream

PRESETS = ("default", "smooth", "reactive")


def _angle(R) -> float:
    """The angle [rad] of a rotation matrix (Pinocchio's log3: the package's one SO(3) toolkit)."""
    return float(np.linalg.norm(pin.log3(np.asarray(R, float))))
DT = 1 / 60


def _rms(e: np.ndarray) -> float:
    """RMS of the norms of the rows of e."""
    return float(np.sqrt(np.mean(np.sum(np.atleast_2d(e) ** 2, axis=1))))


def _finite(u: FilterUpdate) -> bool:
    vals = [u.t, u.innovation_position, u.innovation_rotation, u.mahalanobis, u.compute_time]
    arrays = [u.position, u.rotation, u.velocity, u.angular_velocity]
    return all(math.isfinite(v) for v in vals) and all(np.isfinite(a).all() for a in arrays)


def _still(f: PoseFilter, n: int = 60, t0: float = 0.0, p=(0.0, 0.0, 0.0), seed: int = 0, noise: float = 3e-4):
    """Feed n noisy samples of a phone held still at p; returns the last time."""
    rng = np.random.default_rng(seed)
    t = t0
    for i in range(n):
        t = t0 + i * DT
        u = f.update(t, np.asarray(p) + rng.normal(0, noise, 3), np.eye(3))
        assert u.status in (FilterStatus.INIT, FilterStatus.ACCEPTED)
    return t


# --------------------------------------------------------------------------- configuration


def _write(tmp_path, text: str):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    return path


def test_bad_value_names_field_and_range():
    with pytest.raises(ConfigError) as e:
        FilterConfig(position_measurement_noise=0.5)
    assert e.value.field == "position.measurement_noise"
    assert e.value.value == 0.5
    assert e.value.allowed == "a number in [1e-6, 0.1] m"
    assert "position.measurement_noise" in str(e.value) and "[1e-6, 0.1] m" in str(e.value)


@pytest.mark.parametrize(
    "text, field",
    [
        ("[position]\nmeasurement_noise = -0.001\n", "position.measurement_noise"),
        ("[orientation]\nprocess_noise = 0\n", "orientation.process_noise"),
        ('[gate]\nposition = "far"\n', "gate.position"),
        ("[gate]\nmahalanobis = true\n", "gate.mahalanobis"),
        ("[gate]\nconfirm = 2.5\n", "gate.confirm"),
        ("[gate]\nconfirm = 0\n", "gate.confirm"),
        ("[gate]\nrotation = 4.0\n", "gate.rotation"),
        ("[prediction]\nmax_gap = nan\n", "prediction.max_gap"),
        ("[prediction]\nmax_velocity = inf\n", "prediction.max_velocity"),
        ("[prediction]\nmax_gap = 0.5\nrestart_after = 0.2\n", "prediction.restart_after"),
    ],
)
def test_bad_toml_value_names_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as e:
        FilterConfig.load(_write(tmp_path, text))
    assert e.value.field == field
    assert e.value.allowed.startswith(("a number in", "an integer in"))


def test_unknown_key_is_named_with_the_valid_ones(tmp_path):
    with pytest.raises(ConfigError) as e:
        FilterConfig.load(_write(tmp_path, "[position]\nmeasurment_noise = 0.001\n"))
    assert e.value.field == "position.measurment_noise"
    assert "measurement_noise" in e.value.allowed and "process_noise" in e.value.allowed


def test_unknown_section_and_top_level_key(tmp_path):
    with pytest.raises(ConfigError) as e:
        FilterConfig.load(_write(tmp_path, "[gates]\nposition = 0.1\n"))
    assert e.value.field == "gates" and "[gate]" in e.value.allowed
    with pytest.raises(ConfigError) as e:
        FilterConfig.load(_write(tmp_path, "confirm = 3\n"))
    assert e.value.field == "confirm"
    with pytest.raises(ConfigError):
        FilterConfig.load(_write(tmp_path, "gate = 3\n"))  # a section that is not a table


def test_missing_preset_lists_presets(tmp_path):
    with pytest.raises(ConfigError) as e:
        FilterConfig.load("defualt")
    for name in PRESETS:
        assert repr(name) in e.value.allowed
    with pytest.raises(ConfigError) as e:
        FilterConfig.load(tmp_path / "absent.toml")
    assert "'default'" in e.value.allowed


def test_invalid_toml_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError):
        FilterConfig.load(_write(tmp_path, "[position\nmeasurement_noise = 1\n"))


def test_partial_file_takes_defaults(tmp_path):
    cfg = FilterConfig.load(_write(tmp_path, "[gate]\nconfirm = 5\n"))
    assert cfg == dataclasses.replace(FilterConfig(), gate_confirm=5)


@pytest.mark.parametrize("name", PRESETS)
def test_presets_load(name):
    cfg = FilterConfig.load(name)
    assert isinstance(cfg, FilterConfig)
    assert name in FilterConfig.presets()
    assert cfg == FilterConfig.load(FILTERS_DIR / f"{name}.toml") == FilterConfig.load(str(FILTERS_DIR / f"{name}.toml"))


def test_presets_are_ordered_by_smoothing():
    """default equals the built-in defaults; on the feel stream the filter alone cuts the hand's tremor
    most with smooth, least with reactive (the presets' trade-off, measured, not read off the numbers)."""
    from teledex_rt import feel

    assert FilterConfig.load("default") == FilterConfig()
    s = feel.feel_stream(feel.FeelSpec(duration=8.0))
    m = s.t > 1.0
    cut = {}
    for name in ("reactive", "default", "smooth"):
        f = PoseFilter(FilterConfig.load(name))
        est = np.array([f.update(t, p, R).position for t, p, R in zip(s.t, s.position, s.rotation)])
        cut[name] = feel.tremor_cut(s.t[m], s.position[m], s.t[m], est[m])
    assert cut["reactive"] < cut["default"] < cut["smooth"], cut


# --------------------------------------------------------------------------- SO(3)

vectors = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: math.hypot(*v) > 1e-3)


def _axis(v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


def _is_rotation(R: np.ndarray, tol: float = 1e-12) -> bool:
    return np.abs(R.T @ R - np.eye(3)).max() < tol and abs(np.linalg.det(R) - 1) < tol


@settings(max_examples=200, deadline=None)
@given(vectors, st.floats(0.0, math.pi - 1e-6))
def test_so3_round_trip(axis, angle):
    v = _axis(axis) * angle
    R = pin.exp3(v)
    assert _is_rotation(R)
    np.testing.assert_allclose(pin.log3(R), v, atol=1e-9)
    np.testing.assert_allclose(R, Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    assert np.linalg.norm(pin.log3(R)) == pytest.approx(angle, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(vectors, st.floats(0.0, 50.0))
def test_so3_exp_any_angle_and_log_inverts_it(axis, angle):
    R = pin.exp3(_axis(axis) * angle)
    assert _is_rotation(R)
    w = pin.log3(R)
    assert np.linalg.norm(w) <= math.pi + 1e-12
    np.testing.assert_allclose(pin.exp3(w), R, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(vectors, st.floats(1e-300, 1e-3))
def test_so3_near_zero(axis, angle):
    v = _axis(axis) * angle
    R = pin.exp3(v)
    assert _is_rotation(R)
    np.testing.assert_allclose(R, np.eye(3) + pin.skew(v), atol=angle**2)  # first order
    w = pin.log3(R)
    assert np.all(np.isfinite(w))
    # relative accuracy where the matrix still resolves the angle (above ~1e-8 rad)
    np.testing.assert_allclose(w, v, atol=max(1e-16, angle * 1e-7) if angle < 1e-8 else angle * 1e-7)


def test_so3_at_zero():
    np.testing.assert_array_equal(pin.exp3(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(pin.log3(np.eye(3)), np.zeros(3))


@settings(max_examples=200, deadline=None)
@given(vectors, st.floats(0.0, 1e-3))
def test_so3_near_pi(axis, eps):
    angle = math.pi - eps
    k = _axis(axis)
    R = pin.exp3(k * angle)
    w = pin.log3(R)
    assert np.linalg.norm(w) == pytest.approx(angle, abs=1e-9)
    np.testing.assert_allclose(pin.exp3(w), R, atol=1e-9)
    # the axis up to the sign ambiguity at exactly pi
    assert abs(abs(float(w @ k)) / np.linalg.norm(w) - 1.0) < 1e-9
    if eps > 1e-6:  # away from exactly pi the sign is determined
        np.testing.assert_allclose(w, k * angle, atol=1e-6)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -1, 1)])
def test_so3_log_at_pi_exactly(axis):
    k = _axis(axis)
    R = 2 * np.outer(k, k) - np.eye(3)  # rotation by pi about k
    w = pin.log3(R)
    assert np.linalg.norm(w) == pytest.approx(math.pi)
    np.testing.assert_allclose(np.abs(w), np.abs(k) * math.pi, atol=1e-12)
    np.testing.assert_allclose(pin.exp3(w), R, atol=1e-12)


# --------------------------------------------------------------------------- smoothing


def test_straight_line_is_smoothed():
    """A phone moved at constant velocity, 1 mm noise, irregular arrivals: the error is below raw."""
    rng = np.random.default_rng(1)
    n = 300
    t = np.cumsum(rng.uniform(0.012, 0.022, n))
    v = np.array([0.2, -0.1, 0.05])
    truth = np.array([0.1, 0.0, -0.2]) + np.outer(t - t[0], v)
    meas = truth + rng.normal(0, 1e-3, truth.shape)
    # a low process noise: the filter's own smoothing (the presets leave part of it to the jerk limit)
    f = PoseFilter(FilterConfig(position_measurement_noise=1e-3, position_process_noise=0.15))
    out = np.array([f.update(t[i], meas[i], np.eye(3)).position for i in range(n)])
    raw, flt = _rms((meas - truth)[60:]), _rms((out - truth)[60:])
    assert flt < 0.8 * raw
    np.testing.assert_allclose(f.predict(t[-1]).velocity, v, atol=0.02)


@pytest.mark.parametrize("name, ratio", [("default", 0.95), ("smooth", 0.85)])  # measured 0.87, 0.75
def test_rotating_stream_is_smoothed(name, ratio):
    """A phone turning at a constant rate with 2 mrad orientation noise: the angle error is below raw."""
    rng = np.random.default_rng(2)
    n = 300
    t = np.cumsum(rng.uniform(0.012, 0.022, n))
    w = np.array([0.3, -0.8, 1.2])  # rad/s, body frame
    R0 = pin.exp3(np.array([0.2, 0.1, -0.3]))
    truth = [R0 @ pin.exp3(w * (ti - t[0])) for ti in t]
    meas = [R @ pin.exp3(rng.normal(0, 2e-3, 3)) for R in truth]
    f = PoseFilter(FilterConfig.load(name))
    ups = [f.update(t[i], np.zeros(3), meas[i]) for i in range(n)]
    out = [u.rotation for u in ups]
    raw = [_angle(meas[i].T @ truth[i]) for i in range(60, n)]
    flt = [_angle(out[i].T @ truth[i]) for i in range(60, n)]
    assert _rms(np.array(flt)[:, None]) < ratio * _rms(np.array(raw)[:, None])
    assert all(_is_rotation(R, 1e-9) for R in out)
    np.testing.assert_allclose(np.mean([u.angular_velocity for u in ups[100:]], axis=0), w, atol=0.05)


def _stream(spec: StreamSpec):
    frames = synthetic_stream(spec)
    t = np.array([a for a, _ in frames])
    p = np.array([fr["position"] for _, fr in frames])
    R = [np.array(fr["rotation"]).T for _, fr in frames]  # the wire sends columns
    return t, p, R


def test_realistic_stream_default_preset():
    """Hand-held reaches with tremor and noise: lower error than raw, small lag, nothing gated."""
    spec = StreamSpec(duration=8.0, seed=3, hand=False)
    t, p, R = _stream(spec)
    _, truth, truth_R = _stream(dataclasses.replace(spec, tremor=0.0, noise=0.0))
    f = PoseFilter(FilterConfig.load("default"))
    ups = [f.update(t[i], p[i], R[i]) for i in range(len(t))]
    assert [u.status for u in ups[1:]] == [FilterStatus.ACCEPTED] * (len(t) - 1)
    out = np.array([u.position for u in ups])
    assert _rms(out - truth) < 0.95 * _rms(p - truth)
    # lag: on the noise-free path the filter stays within 1 mm and 2 mrad
    g = PoseFilter(FilterConfig.load("default"))
    clean = [g.update(t[i], truth[i], truth_R[i]) for i in range(len(t))]
    assert max(np.linalg.norm(c.position - truth[i]) for i, c in enumerate(clean)) < 1e-3
    assert max(_angle(c.rotation.T @ truth_R[i]) for i, c in enumerate(clean)) < 2e-3


# --------------------------------------------------------------------------- gating and jumps


def test_single_outlier_is_gated_and_ignored():
    f = PoseFilter()
    t = _still(f)
    before = f.predict(t + DT).position
    u = f.update(t + DT, np.array([1.0, 0.0, 0.0]), np.eye(3))
    assert u.status is FilterStatus.GATED and u.reason is GateReason.POSITION
    assert u.innovation_position == pytest.approx(1.0, abs=0.01)
    np.testing.assert_allclose(u.position, before, atol=1e-9)
    u = f.update(t + 2 * DT, np.zeros(3), np.eye(3))
    assert u.status is FilterStatus.ACCEPTED
    assert abs(u.position[0]) < 1e-3  # it did not move toward the outlier


def test_smaller_outliers_gated_by_mahalanobis_and_rotation():
    f = PoseFilter()
    t = _still(f)
    u = f.update(t + DT, np.array([0.0, 0.05, 0.0]), np.eye(3))  # 5 cm < gate.position
    assert u.status is FilterStatus.GATED and u.reason is GateReason.MAHALANOBIS
    assert u.mahalanobis > f.config.gate_mahalanobis
    u = f.update(t + 2 * DT, np.zeros(3), pin.exp3(np.array([0.0, 0.0, 1.0])))
    assert u.status is FilterStatus.GATED and u.reason is GateReason.ROTATION
    assert u.innovation_rotation == pytest.approx(1.0, abs=0.01)
    assert _angle(u.rotation) < 1e-3
    assert f.update(t + 3 * DT, np.zeros(3), np.eye(3)).status is FilterStatus.ACCEPTED


@pytest.mark.parametrize("name", PRESETS)
def test_sustained_jump_is_confirmed_then_tracked(name):
    cfg = FilterConfig.load(name)
    f = PoseFilter(cfg)
    t = _still(f)
    jump = np.array([0.25, 0.0, 0.1])
    rng = np.random.default_rng(5)
    statuses = []
    for i in range(1, 40):
        u = f.update(t + i * DT, jump + rng.normal(0, 3e-4, 3), np.eye(3))
        statuses.append(u.status)
    k = cfg.gate_confirm
    assert statuses[: k - 1] == [FilterStatus.GATED] * (k - 1)
    assert statuses[k - 1] is FilterStatus.JUMP
    assert statuses[k:] == [FilterStatus.ACCEPTED] * (len(statuses) - k)
    np.testing.assert_allclose(u.position, jump, atol=1e-3)
    assert f.counts[FilterStatus.JUMP] == 1


def test_disagreeing_outliers_never_confirm_a_jump():
    f = PoseFilter()
    t = _still(f)
    for i in range(1, 10):  # far, but each far from the previous one too
        u = f.update(t + i * DT, np.array([0.5 * (-1) ** i, 0.3, 0.0]), np.eye(3))
        assert u.status is FilterStatus.GATED
    assert f.update(t + 10 * DT, np.zeros(3), np.eye(3)).status is FilterStatus.ACCEPTED


def test_bundled_trace_only_jump_at_7s():
    cfg = FilterConfig.load("default")
    f = PoseFilter(cfg)
    samples = list(teledex_rt.read_trace(bundled_trace()))
    ups = [f.update(s.t, s.position, s.rotation) for s in samples]
    events = [(s.t, u.status) for s, u in zip(samples, ups) if u.status is not FilterStatus.ACCEPTED]
    jumps = [t for t, st_ in events if st_ is FilterStatus.JUMP]
    gated = [t for t, st_ in events if st_ is FilterStatus.GATED]
    inits = [t for t, st_ in events if st_ is FilterStatus.INIT]
    assert len(jumps) == 1 and 7.0 <= jumps[0] <= 7.0 + cfg.gate_confirm * DT + 0.005
    assert len(gated) == cfg.gate_confirm - 1 and all(7.0 <= t < jumps[0] for t in gated)
    # INIT: the first sample, and the first after the 0.6 s dropout at 9 s (gap > restart_after)
    assert len(inits) == 2 and inits[0] == samples[0].t and 9.6 <= inits[1] <= 9.62
    assert all(_finite(u) for u in ups)
    # smoother than the raw stream against the noise-free path
    truth = synthetic_stream(
        StreamSpec(duration=12.0, seed=7, jump_at=7.0, dropout=(9.0, 0.6), tremor=0.0, noise=0.0, hand=False)
    )
    assert len(truth) == len(samples)
    pt = np.array([fr["position"] for _, fr in truth])
    ok = np.array([u.status is FilterStatus.ACCEPTED for u in ups])
    raw = np.array([s.position for s in samples]) - pt
    flt = np.array([u.position for u in ups]) - pt
    assert _rms(flt[ok]) < 0.9 * _rms(raw[ok])


# --------------------------------------------------------------------------- prediction and gaps


def _moving(f: PoseFilter, v, w, n: int = 60):
    """n noise-free samples moving at v [m/s] and turning at w [rad/s] (body); returns the last time, p, R."""
    v, w = np.asarray(v, float), np.asarray(w, float)
    for i in range(n):
        t = i * DT
        p, R = v * t, pin.exp3(w * t)
        f.update(t, p, R)
    return t, p, R


def test_predict_before_first_sample_is_none():
    f = PoseFilter()
    assert f.predict(1.0) is None
    assert not f.initialized


def test_prediction_continues_motion_across_a_short_gap_then_holds():
    cfg = FilterConfig.load("default")
    f = PoseFilter(cfg)
    v, w = np.array([0.3, 0.0, -0.1]), np.array([0.0, 0.0, 1.0])
    t, p, R = _moving(f, v, w)
    e = f.predict(t + 0.05)
    assert isinstance(e, FilterEstimate) and e.predicted and not e.held
    assert e.age == pytest.approx(0.05)
    np.testing.assert_allclose(e.position, p + v * 0.05, atol=5e-4)
    assert _angle(e.rotation.T @ (R @ pin.exp3(w * 0.05))) < 2e-3
    # the next sample after the 50 ms gap continues the motion and is accepted
    u = f.update(t + 0.05, v * (t + 0.05), pin.exp3(w * (t + 0.05)))
    assert u.status is FilterStatus.ACCEPTED
    np.testing.assert_allclose(u.position, v * (t + 0.05), atol=5e-4)
    # beyond max_gap: held at the prediction max_gap after the last sample, zero velocity
    t = u.t
    h1, h2 = f.predict(t + cfg.prediction_max_gap + 0.05), f.predict(t + 5.0)
    for h in (h1, h2):
        assert h.held and h.predicted
        np.testing.assert_allclose(h.position, u.position + u.velocity * cfg.prediction_max_gap, atol=1e-12)
        np.testing.assert_array_equal(h.velocity, np.zeros(3))
        np.testing.assert_array_equal(h.angular_velocity, np.zeros(3))
    np.testing.assert_array_equal(h1.rotation, h2.rotation)
    assert h2.age == pytest.approx(5.0)
    # at the last sample's own time: the estimate itself
    e0 = f.predict(t)
    assert not e0.predicted and e0.age == 0.0
    np.testing.assert_array_equal(e0.position, u.position)


def test_long_gap_restarts_the_filter():
    cfg = FilterConfig.load("default")
    f = PoseFilter(cfg)
    t, p, _ = _moving(f, [0.3, 0, 0], [0, 0, 0])
    far = p + np.array([0.0, 0.2, 0.0])  # moved while no samples came
    u = f.update(t + cfg.prediction_restart_after + 0.1, far, np.eye(3))
    assert u.status is FilterStatus.INIT
    np.testing.assert_array_equal(u.position, far)
    np.testing.assert_array_equal(u.velocity, np.zeros(3))


def test_velocity_clamp():
    cfg = FilterConfig(prediction_max_velocity=0.5, gate_position=1.0, gate_mahalanobis=1e6)
    f = PoseFilter(cfg)
    _moving(f, [2.0, 0, 0], [0, 0, 0])
    assert np.linalg.norm(f.predict(f.last_time).velocity) <= 0.5 + 1e-12


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "t, position, rotation, reason",
    [
        (1.1, [np.nan, 0, 0], np.eye(3), GateReason.INVALID),
        (1.1, [0, 0, 0], np.full((3, 3), np.inf), GateReason.INVALID),
        (1.1, [0, 0], np.eye(3), GateReason.INVALID),
        (1.1, [0, 0, 0], np.eye(4), GateReason.INVALID),
        (1.1, [0, 0, 0], 2 * np.eye(3), GateReason.INVALID),  # not a rotation
        (1.1, [0, 0, 0], np.diag([1.0, 1.0, -1.0]), GateReason.INVALID),  # a reflection
        (1.1, "abc", np.eye(3), GateReason.INVALID),
        (np.nan, [0, 0, 0], np.eye(3), GateReason.TIME),
        (np.inf, [0, 0, 0], np.eye(3), GateReason.TIME),
        (None, [0, 0, 0], np.eye(3), GateReason.TIME),
        (0.5, [0, 0, 0], np.eye(3), GateReason.TIME),  # backwards
    ],
)
def test_bad_input_is_gated_never_nan(t, position, rotation, reason):
    f = PoseFilter()
    t_last = _still(f, n=60, t0=0.1)  # last sample at 1.083 s
    before = f.predict(t_last)
    u = f.update(t, position, rotation)
    assert u.status is FilterStatus.GATED and u.reason is reason
    assert _finite(u)
    after = f.predict(t_last)
    np.testing.assert_array_equal(after.position, before.position)
    np.testing.assert_array_equal(after.rotation, before.rotation)
    assert f.update(t_last + DT, np.zeros(3), np.eye(3)).status is FilterStatus.ACCEPTED


def test_repeated_time_is_gated():
    f = PoseFilter()
    f.update(1.0, np.zeros(3), np.eye(3))
    u = f.update(1.0, np.zeros(3), np.eye(3))
    assert u.status is FilterStatus.GATED and u.reason is GateReason.TIME


def test_bad_input_before_first_sample():
    f = PoseFilter()
    u = f.update(0.0, [np.nan, 0, 0], np.eye(3))
    assert u.status is FilterStatus.GATED and _finite(u) and not f.initialized
    assert f.predict(0.0) is None
    assert f.update(0.0, np.zeros(3), np.eye(3)).status is FilterStatus.INIT


def test_predict_non_finite_time():
    f = PoseFilter()
    _still(f, n=5)
    e = f.predict(math.nan)
    assert e.held and e.age == math.inf
    assert np.isfinite(e.position).all() and np.isfinite(e.rotation).all()


finite_or_not = st.one_of(
    st.floats(-2.0, 2.0), st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0])
)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-0.05, 0.1),  # time step (may go backwards)
            st.tuples(finite_or_not, finite_or_not, finite_or_not),
            st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0)),
            st.booleans(),  # corrupt the rotation
        ),
        min_size=1,
        max_size=40,
    )
)
def test_never_raises_never_nan(steps):
    f = PoseFilter()
    t = 0.0
    for dt, p, rv, corrupt in steps:
        t += dt
        R = pin.exp3(np.array(rv))
        if corrupt:
            R = R * 1.5
        u = f.update(t, np.array(p), R)
        assert _finite(u)
        assert _is_rotation(u.rotation, 1e-6)
        e = f.predict(t + 0.03)
        if e is not None:
            assert np.isfinite(e.position).all() and np.isfinite(e.rotation).all() and math.isfinite(e.age)


# --------------------------------------------------------------------------- reset and results


def test_reset_and_reset_to():
    f = PoseFilter()
    _moving(f, [0.3, 0, 0], [0, 0, 0.5])
    f.reset()
    assert not f.initialized and f.predict(10.0) is None
    assert f.update(0.0, np.zeros(3), np.eye(3)).status is FilterStatus.INIT
    R = pin.exp3(np.array([0.1, 0.2, 0.3]))
    u = f.reset_to(5.0, np.array([0.1, 0.2, 0.3]), R)
    assert u.status is FilterStatus.INIT and f.last_time == 5.0
    e = f.predict(5.05)
    np.testing.assert_allclose(e.position, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(e.rotation, R, atol=1e-12)
    assert f.reset_to(6.0, [np.nan, 0, 0], np.eye(3)).status is FilterStatus.GATED
    assert f.last_time == 5.0
    assert f.update(5.01, np.array([0.1, 0.2, 0.3]), R).status is FilterStatus.ACCEPTED


def test_results_are_copies_and_carry_compute_time():
    f = PoseFilter()
    u = f.update(0.0, np.array([0.1, 0.0, 0.0]), np.eye(3))
    u.position[0] = 99.0
    u.rotation[0, 0] = 99.0
    e = f.predict(0.0)
    assert e.position[0] == pytest.approx(0.1) and e.rotation[0, 0] == 1.0
    u = f.update(DT, np.array([0.1, 0.0, 0.0]), np.eye(3))
    assert u.compute_time >= 0.0 and math.isfinite(u.compute_time)
    assert f.counts[FilterStatus.INIT] == 1 and f.counts[FilterStatus.ACCEPTED] == 1


def test_read_only_sample_arrays_are_accepted():
    """Samples from the link carry read-only arrays; the filter must not write into them."""
    s = next(iter(teledex_rt.read_trace(bundled_trace())))
    assert not s.position.flags.writeable
    f = PoseFilter()
    assert f.update(s.t, s.position, s.rotation).status is FilterStatus.INIT
    assert f.update(s.t + DT, s.position, s.rotation).status is FilterStatus.ACCEPTED


# ----------------------------------------------------------------------------- fixed-lag smoothing
def _rts_reference(cfg, ts, zs):
    """filterpy's own Rauch-Tung-Striebel smoother over the position channel's recorded posteriors, per axis:
    what the pose filter's fixed-lag output must equal at the window's oldest step."""
    from filterpy.kalman import rts_smoother

    f = PoseFilter(cfg)
    Xs, Ps, Fs, Qs = [], [], [], []
    for t, z in zip(ts, zs):
        assert f.update(t, z, np.eye(3)).status in (FilterStatus.INIT, FilterStatus.ACCEPTED)
        cp = f._cp
        Xs.append(cp.X.copy()), Ps.append(cp.P.copy()), Fs.append(cp.F.copy()), Qs.append(cp.Q.copy())
    return f, np.array(Xs), np.array(Ps), np.array(Fs), np.array(Qs), rts_smoother


def test_the_fixed_lag_output_is_filterpys_rts_smoother_over_the_window():
    """smoothing.lag = L: the output at t is the estimate of the pose at t - L given every sample since:
    the same numbers as filterpy's rts_smoother run over those samples (position and, about one axis,
    orientation), carried on from the step before t - L with its rates."""
    cfg = dataclasses.replace(FilterConfig.load("default"), smoothing_lag=0.05, gate_mahalanobis=1e6)
    rng = np.random.default_rng(3)
    ts = np.arange(60) / 60 + rng.uniform(-0.003, 0.003, 60)
    zs = np.column_stack([0.03 * np.sin(2 * np.pi * 1.3 * ts), 0.01 * ts, np.zeros(60)]) + rng.normal(0, 5e-4, (60, 3))
    f, Xs, Ps, Fs, Qs, rts = _rts_reference(cfg, ts, zs)
    te = ts[-1] - cfg.smoothing_lag
    j = int(np.searchsorted(ts, te, side="right")) - 1  # the last sample at or before t - L
    # filterpy's Fs[k], Qs[k] take step k to k + 1; the filter's F, Q were recorded at the step they led to
    Fn, Qn = np.concatenate([Fs[j + 1:], Fs[-1:]]), np.concatenate([Qs[j + 1:], Qs[-1:]])
    for axis in range(3):
        xs, *_ = rts(Xs[j:, :, axis], Ps[j:], Fn, Qn)
        est = f.predict(ts[-1])
        d = te - ts[j]
        want = xs[0, 0] + xs[0, 1] * d + 0.5 * xs[0, 2] * d * d
        assert est.position[axis] == pytest.approx(want, abs=1e-9)
    # the smoothed path lies closer to the truth than the filtered one at the same time
    truth = 0.03 * np.sin(2 * np.pi * 1.3 * te)
    filtered = PoseFilter(dataclasses.replace(cfg, smoothing_lag=0.0))
    for t, z in zip(ts[: j + 1], zs[: j + 1]):
        filtered.update(t, z, np.eye(3))
    assert abs(f.predict(ts[-1]).position[0] - truth) < abs(filtered.predict(te).position[0] - truth)


def test_the_fixed_lag_orientation_is_the_same_smoother_on_the_angle():
    """About one fixed axis the error-state orientation filter is the linear filter on the angle: its
    fixed-lag output's angle equals the position channel's smoother with the orientation's settings."""
    base = FilterConfig.load("default")
    cfg = dataclasses.replace(base, smoothing_lag=0.04, gate_mahalanobis=1e6,
                              position_measurement_noise=base.orientation_measurement_noise,
                              position_process_noise=base.orientation_process_noise,
                              position_tremor_noise=base.orientation_tremor_noise, gate_position=10.0)
    rng = np.random.default_rng(5)
    ts = np.arange(50) / 60
    angle = 0.4 * np.sin(2 * np.pi * 0.9 * ts) + rng.normal(0, 2e-3, 50)
    axis = np.array([0.0, 0.6, 0.8])
    f_rot, f_pos = PoseFilter(cfg), PoseFilter(cfg)
    for t, a in zip(ts, angle):
        f_rot.update(t, np.zeros(3), pin.exp3(a * axis))
        f_pos.update(t, np.array([a, 0.0, 0.0]), np.eye(3))
    for t_out in (ts[-1], ts[-1] + 0.01):
        got = pin.log3(f_rot.predict(t_out).rotation) @ axis
        assert got == pytest.approx(f_pos.predict(t_out).position[0], abs=1e-6)


def test_the_smoother_flattens_the_gain_of_a_quick_reach():
    """What the lag buys: the default filter's output (rendered at 500 Hz, as the arm reads it) exaggerates
    a 2 Hz reach by over 5 %; with a 16 ms fixed lag within 3 %, the phase lag then a constant 16 ms."""
    def response(lag: float, f: float = 2.0) -> tuple[float, float]:
        pf = PoseFilter(dataclasses.replace(FilterConfig.load("default"), smoothing_lag=lag))
        ts = np.arange(600) / 60
        t_out, x_out = [], []
        k = 0
        for t in np.arange(0, 10, 0.002):
            while k < len(ts) and ts[k] <= t:
                pf.update(ts[k], np.array([0.01 * np.sin(2 * np.pi * f * ts[k]), 0, 0]), np.eye(3))
                k += 1
            t_out.append(t), x_out.append(pf.predict(t).position[0])
        t_out, x_out = np.array(t_out), np.array(x_out)
        m = t_out > 5.0
        E = np.exp(-2j * np.pi * f * t_out[m])
        h = (x_out[m] * E).mean() / (0.01 * np.sin(2 * np.pi * f * t_out[m]) * E).mean()
        return abs(h), -np.angle(h) / (2 * np.pi * f)

    g0, _ = response(0.0)
    g, lag = response(0.016)
    assert g0 > 1.05 and abs(g - 1.0) < 0.03, (g0, g)
    assert lag == pytest.approx(0.016, abs=0.002)

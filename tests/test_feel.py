"""Feel as behaviour: a moving hand is followed without the stop-at-every-sample lag, tremor is cut,
limits hold exactly while the target moves faster than them, and the measures themselves are right."""

import os

import numpy as np
import pytest

from teledex_rt import feel
from teledex_rt.config import ControllerConfig
from teledex_rt.trajectory import CartesianTrajectory

DT = 0.002


# ----------------------------------------------------------------------------- the measures
def test_lag_fit_finds_a_known_delay_through_an_unknown_rigid_map():
    rng = np.random.default_rng(0)
    t = np.arange(0, 10, 1 / 60)
    x = np.column_stack([np.sin(1.3 * t), np.cos(0.7 * t), np.sin(0.4 * t + 1)]) * 0.05
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    t_out = np.arange(0.5, 9.5, 0.002)
    out = np.column_stack([np.interp(t_out - 0.037, t, x[:, k]) for k in range(3)]) @ R.T + [0.3, 0.0, 0.2]
    fit = feel.lag_fit(t, x, t_out, out)
    assert abs(fit.lag - 0.037) < 5e-4 and fit.rms < 1e-4
    np.testing.assert_allclose(fit.rotation, R, atol=1e-3)


def test_tremor_cut_reads_the_band_power_ratio():
    s = feel.feel_stream(feel.FeelSpec(duration=8.0, noise=0.0))
    # the voluntary part alone has (almost) nothing in the band: removing the tremor cuts it many times
    assert feel.tremor_cut(s.t, s.position, s.t, s.voluntary) > 50
    half = s.voluntary + 0.5 * (s.position - s.voluntary)  # tremor amplitude halved: power / 4
    assert feel.tremor_cut(s.t, s.position, s.t, half) == pytest.approx(4.0, rel=0.05)


def test_feel_stream_is_deterministic_and_as_specified():
    a, b = feel.feel_stream(), feel.feel_stream()
    assert np.array_equal(a.position, b.position) and np.array_equal(a.t, b.t)
    assert np.all(np.diff(a.t) > 0)
    trem = a.position - a.voluntary
    assert np.abs(a.voluntary).max() <= 0.07 + 1e-9
    assert 0.0005 < np.sqrt(np.mean(trem**2)) < 0.0009  # 0.6 mm tremor + 0.3 mm noise per axis


def test_frequency_response_reads_a_known_gain_and_delay_through_an_unknown_rotation():
    """A path that exaggerates one voluntary frequency by 20 % and lags by 30 ms, seen through a rotation
    and an offset: the Bode reading recovers both at that frequency and 1 / 30 ms at the others."""
    s = feel.intent_stream(feel.IntentSpec(noise=0.0, tremor=0.0, jitter=0.0, drop=0.0))
    rng = np.random.default_rng(1)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    t_out = np.arange(2.0, s.t[-1], 0.002)
    x = feel._interp(s.t, s.voluntary, t_out - 0.03)
    f0 = feel.INTENT_FREQUENCIES[0][2]  # exaggerate this component of x by 20 %: add 0.2 of it
    c = feel._amplitudes(s.t[s.t > 2], s.voluntary[s.t > 2, :1], np.array([f0]))[0, 0]
    x[:, 0] += 0.2 * np.real(c * np.exp(2j * np.pi * f0 * (t_out - 0.03)))
    out = x @ R.T + [0.4, 0.0, 0.3]
    resp = {r.frequency: r for r in feel.frequency_response(s.t, s.voluntary, t_out, out, s.frequencies, R)}
    assert set(resp) == {f for fs in s.frequencies for f in fs}
    assert resp[f0].gain == pytest.approx(1.2, abs=0.01) and resp[f0].lag == pytest.approx(0.03, abs=0.002)
    for f, r in resp.items():
        if f != f0:
            assert r.gain == pytest.approx(1.0, abs=0.005) and r.lag == pytest.approx(0.03, abs=0.002), r


def test_intent_stream_is_deterministic_starts_at_rest_and_is_what_it_says():
    spec = feel.IntentSpec(noise=0.0015, tremor=0.0015, drop=0.05)
    a, b = feel.intent_stream(spec), feel.intent_stream(spec)
    assert np.array_equal(a.position, b.position) and np.array_equal(a.t, b.t)
    assert np.all(np.diff(a.t) > 0)
    n = int(spec.duration * spec.rate)
    assert 0.9 * n < len(a.t) < 0.99 * n  # ~5 % of the frames lost
    assert np.abs(a.voluntary[a.t < spec.deadman_from]).max() == 0.0  # the hand starts where it is, at rest
    assert np.ptp(a.voluntary, axis=0).max() <= spec.reach + 1e-9
    rest = a.position - a.voluntary
    assert 0.0018 < np.sqrt(np.mean(rest**2)) < 0.0024  # sqrt(1.5^2 + 1.5^2) mm per axis
    # the tremor is in the band and the voluntary comb below 2 Hz: the raw stream is "cut" 1x, the intent a lot
    assert feel.tremor_cut(a.t, a.position, a.t, a.voluntary) > 50
    raw = feel.intent_error(a, a.t, a.position)
    assert abs(raw.lag) < 0.002 and 0.0018 < raw.rms * 3 ** -0.5 < 0.0024
    names = [name for name, _ in feel.intent_family()]
    assert len(names) == len(set(names)) == 8


# ----------------------------------------------------------------------------- the trajectory
def _traj(robot="xarm7"):
    spec = ControllerConfig.load(robot).trajectory
    tr = CartesianTrajectory(spec, DT)
    tr.reset(np.zeros(3), np.eye(3))
    return spec, tr


def test_a_target_moving_within_the_limits_is_followed_with_no_lag():
    """The old reference planned to stop at every target and trailed a moving hand by v/2a + a/j."""
    spec, tr = _traj()
    v = np.array([0.2, -0.1, 0.05])  # m/s, well inside the limits
    for k in range(600):  # a new target every 1/60 s, each where the line is at the state's time
        t_state = k * DT
        if k % 8 == 0:
            tr.set_target(v * t_state, np.eye(3), v, np.zeros(3))
        ref = tr.step()
    t = 600 * DT
    assert np.linalg.norm(ref.position - v * t) < 1e-6  # on the line, not behind it
    np.testing.assert_allclose(ref.twist[:3], v, atol=1e-9)


def test_a_prepared_reference_is_the_one_step_would_sample_and_a_new_target_drops_it():
    """prepare() (the live loop's slack) gives exactly step()'s reference; a target set after it is
    planned from the state before the prepared step (no period skipped) and followed at once."""
    _, a = _traj()
    _, b = _traj()
    v = np.array([0.2, -0.1, 0.05])
    for k in range(300):
        if k % 8 == 0:
            for tr in (a, b):
                tr.set_target(v * k * DT + (0.01 if k == 96 else 0.0), np.eye(3), v, np.zeros(3))
        b.prepare()
        if k % 50 == 7:  # a new target between the slack's prepare and the tick
            for tr in (a, b):
                tr.set_target(v * k * DT, np.eye(3), v, np.zeros(3))
        ra, rb = a.step(), b.step()
        assert np.array_equal(ra.position, rb.position) and np.array_equal(ra.rotation, rb.rotation)
        assert np.array_equal(ra.twist, rb.twist) and ra.status == rb.status


def test_a_target_faster_than_the_limits_saturates_and_catches_up_without_overshoot():
    spec, tr = _traj()
    v = np.array([3.0 * spec.max_velocity, 0.0, 0.0])  # the hand, three times faster than allowed
    xs, vs = [], []
    stop_at = 0.3
    for k in range(1000):
        t_state = k * DT
        if k % 8 == 0:
            if t_state < stop_at:
                tr.set_target(v * t_state, np.eye(3), v, np.zeros(3))
            else:
                tr.set_target(v * stop_at, np.eye(3), np.zeros(3), np.zeros(3))
        ref = tr.step()
        xs.append(ref.position[0])
        vs.append(ref.twist[0])
    xs, vs = np.array(xs), np.array(vs)
    assert np.abs(vs).max() <= spec.max_velocity * (1 + 1e-9)  # the limit holds exactly
    acc = np.diff(vs) / DT
    assert np.abs(acc).max() <= spec.max_acceleration * (1 + 1e-6)
    assert xs.max() <= v[0] * stop_at + 1e-9  # arrives where the hand stopped, never past it
    assert abs(xs[-1] - v[0] * stop_at) < 1e-6


def test_an_accelerating_target_is_followed_exactly_and_without_ruckig_once_on_it():
    """A parabola given with its acceleration: the reference converges onto it and then follows it
    analytically (status FINISHED: ruckig is not called), within the limits."""
    spec, tr = _traj()
    a = np.array([0.5, -0.3, 0.2])
    statuses = []
    for k in range(400):
        t_state = k * DT
        if k % 8 == 0:
            tr.set_target(0.5 * a * t_state**2, np.eye(3), a * t_state, np.zeros(3), a, np.zeros(3))
        ref = tr.step()
        statuses.append(ref.status.value)
    t = 400 * DT
    assert np.linalg.norm(ref.position - 0.5 * a * t * t) < 1e-9
    assert statuses[-100:] == ["finished"] * 100


def test_orientation_moving_target_is_followed_through_a_rebase():
    """A steady turn of 1.5 rad/s for 2 s (past the 1 rad re-basing angle twice): no lag, no jump."""
    import pinocchio as pin

    spec, tr = _traj()
    w = np.array([0.0, 0.0, 1.5])
    prev = None
    for k in range(1000):
        t_state = k * DT
        if k % 8 == 0:
            tr.set_target(np.zeros(3), pin.exp3(w * t_state), np.zeros(3), w)
        ref = tr.step()
        if prev is not None:
            assert np.linalg.norm(pin.log3(prev.T @ ref.rotation)) <= spec.max_angular_velocity * DT * (1 + 1e-6)  # no jump
        prev = ref.rotation
    err = np.linalg.norm(pin.log3(pin.exp3(w * 1000 * DT).T @ ref.rotation))
    assert err < 1e-4


# ----------------------------------------------------------------------------- the whole pipeline
@pytest.fixture(scope="module")
def feel_items(tmp_path_factory):
    from teledex_rt.link.synth import write_trace
    from teledex_rt.link.trace import read_trace

    path = os.path.join(tmp_path_factory.mktemp("feel"), "feel.jsonl")
    write_trace(feel.feel_stream(feel.FeelSpec(duration=8.0)).frames(), path)
    return list(read_trace(path, events=True))


# what issue 13 asks of each preset: lag bound [ms] (position and orientation), tremor power cut [x]
PRESET_FEEL = {"reactive": (10.0, 3.0), "default": (25.0, 3.0), "smooth": (None, 10.0)}


@pytest.mark.parametrize("preset", sorted(PRESET_FEEL))
def test_the_arm_follows_the_phone_closely_and_cuts_its_tremor(feel_items, preset):
    """Through the whole pipeline (filter, mapping, ruckig, IK) against the phone's own path: each preset
    within its lag bound and tremor cut, and no more than 2 mm past a hand that stops dead."""
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    import bench_feel

    stop = bench_feel._items(feel.stop_stream())
    r = bench_feel.measure(preset, feel_items, stop)
    lag, cut = PRESET_FEEL[preset]
    if lag is not None:  # stop-at-every-target trailed the phone by ~80 ms here
        assert abs(r["lag_ms"]) < lag and abs(r["lag_rotation_ms"]) < lag, r
    assert r["tremor_cut"] > cut and r["tremor_cut_rotation"] > cut, r
    assert r["overshoot_mm"] < 2.0, r
    assert r["trajectory_errors"] == 0 and r["ik_fallbacks"] == 0


def test_the_tremor_model_takes_the_band_out_of_the_estimate():
    """The filter alone on a still hand with tremor: with the tremor model the band's power is cut
    many times more than without, and the voluntary motion is not delayed for it."""
    from teledex_rt.filter import FilterConfig, PoseFilter

    s = feel.feel_stream(feel.FeelSpec(duration=8.0, noise=0.0))
    out = {}
    for qt in (0.0, 0.03):
        f = PoseFilter(FilterConfig(position_tremor_noise=qt, gate_mahalanobis=1e6))
        est = np.array([f.update(t, p, R).position for t, p, R in zip(s.t, s.position, s.rotation)])
        m = s.t > 1.0
        out[qt] = (feel.tremor_cut(s.t[m], s.position[m], s.t[m], est[m]),
                   feel.lag_fit(s.t[m], s.voluntary[m], s.t[m], est[m]).lag)
    assert out[0.03][0] > 3 * out[0.0][0]
    assert out[0.03][1] < 0.015  # [s] behind the voluntary motion

"""The arm pipeline end to end on trace time: hard limits on every tick, whatever the phone does."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teledex_rt import ConfigError
from teledex_rt.config import ControllerConfig
from teledex_rt.link import LinkEvent, Sample
from teledex_rt.loop import replay
from teledex_rt.pipeline import Pipeline, Status

WS_TOL = 5e-3  #: [m] EE beyond the box allowed: the wall is hard while the joints can brake for it, else missed by the least the joint limits allow

_PIPES: dict = {}


def pipeline(robot: str) -> Pipeline:
    if robot not in _PIPES:
        _PIPES[robot] = Pipeline(ControllerConfig.load(robot))
    p = _PIPES[robot]
    p.reset()
    return p


def _sample(t, seq, conn, p, R, button=True):
    p = np.array(p, float)
    R = np.array(R, float)
    p.flags.writeable = R.flags.writeable = False
    return Sample(t=t, seq=seq, conn=conn, rotation=R, position=p, button=button)


# a stream is a list of segments; each segment is (kind, duration [s], parameters)
segment = st.one_of(
    st.tuples(st.just("still"), st.floats(0.05, 0.6), st.just(None)),
    st.tuples(st.just("reach"), st.floats(0.1, 1.0),
              st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3)),  # far outside the workspace too
    st.tuples(st.just("jump"), st.floats(0.1, 0.5), st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)),
    st.tuples(st.just("flip"), st.floats(0.1, 0.5), st.sampled_from([0, 1, 2])),  # 180 deg about an axis
    st.tuples(st.just("oscillate"), st.floats(0.2, 1.0), st.tuples(st.floats(1.0, 15.0), st.floats(0.005, 0.2))),
    st.tuples(st.just("gap"), st.floats(0.05, 2.0), st.just(None)),
    st.tuples(st.just("reconnect"), st.floats(0.05, 0.5), st.just(None)),
    st.tuples(st.just("release"), st.floats(0.05, 0.5), st.just(None)),
)


def build_stream(segments, rate=60.0):
    items = [LinkEvent(0.0, "connect", "p", 1)]
    t, seq, conn = 0.01, 0, 1
    p = np.zeros(3)
    R = np.eye(3)
    for kind, dur, par in [("release", 0.1, None), *segments]:  # engaging needs a press
        n = max(1, int(dur * rate))
        button = kind != "release"
        if kind == "gap":
            t += dur
            continue
        if kind == "reconnect":
            items.append(LinkEvent(t, "disconnect", "p", conn, 1006))
            conn += 1
            t += dur
            items.append(LinkEvent(t, "connect", "p", conn))
            continue
        if kind == "jump":
            p = p + np.array(par)
        if kind == "flip":
            axis = np.zeros(3)
            axis[par] = np.pi
            R = R @ pin.exp3(axis)
        start = p.copy()
        for i in range(n):
            s = (i + 1) / n
            if kind == "reach":
                p = start + (np.array(par) - start) * (10 * s**3 - 15 * s**4 + 6 * s**5)
            if kind == "oscillate":
                f, a = par
                p = start + a * np.sin(2 * np.pi * f * i / rate) * np.array([1.0, 0.6, 0.3])
                R = pin.exp3(np.array([0.0, 0.0, 3 * a * np.sin(2 * np.pi * f * i / rate)]))
            seq += 1
            items.append(_sample(t, seq, conn, p, R, button))
            t += 1 / rate
    return items


def check_every_tick(pipe: Pipeline, items):
    m = pipe.model
    dt = pipe.dt
    prev = np.zeros(m.n)
    ws = pipe.config.workspace
    ticks = 0
    for tick in replay(items, pipe, tail=0.6):
        ticks += 1
        q, dq = tick.q, tick.dq
        assert np.isfinite(q).all() and np.isfinite(dq).all() and np.isfinite(tick.ee_pos).all()
        assert (q >= m.lower - 1e-12).all() and (q <= m.upper + 1e-12).all(), q
        assert (np.abs(dq) <= m.velocity + 1e-9).all(), dq
        assert (np.abs(dq - prev) <= m.acceleration * dt + 1e-9).all(), (dq - prev) / dt
        assert (tick.ee_pos >= ws.min - WS_TOL).all() and (tick.ee_pos <= ws.max + WS_TOL).all(), tick.ee_pos
        prev = dq
    return ticks


@pytest.mark.parametrize("robot", ["xarm7", "so100"])
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments=st.lists(segment, min_size=1, max_size=6))
def test_limits_hold_on_every_tick_for_adversarial_streams(robot, segments):
    pipe = pipeline(robot)
    assert check_every_tick(pipe, build_stream(segments)) > 0


def test_limits_hold_for_panda_on_a_nasty_fixed_stream():
    segs = [("reach", 0.5, [2.0, -2.0, -2.0]), ("jump", 0.3, [1.0, 0.0, 0.0]), ("flip", 0.3, 2),
            ("oscillate", 0.8, (12.0, 0.2)), ("gap", 1.5, None), ("reach", 0.6, [-1, 1, 1]),
            ("reconnect", 0.2, None), ("reach", 0.5, [0.3, 0.3, 0.3])]
    check_every_tick(pipeline("panda"), build_stream(segs))


def _run(robot, items, tail=0.6):
    pipe = pipeline(robot)
    return pipe, list(replay(items, pipe, tail=tail))


def test_tracks_a_reach_then_holds_when_the_phone_goes_quiet():
    items = build_stream([("still", 0.3, None), ("reach", 1.0, [0.0, 0.1, 0.05]), ("still", 0.5, None)])
    pipe, ticks = _run("xarm7", items, tail=1.0)
    tracking = [k for k in ticks if k.status == Status.TRACKING]
    assert tracking
    # the phone moved +0.1 m in its y (up) and +0.05 in z (toward the operator): robot +z and -x
    moved = tracking[-1].ee_pos - tracking[0].ee_pos
    np.testing.assert_allclose(moved, [-0.05, 0.0, 0.1], atol=0.01)
    last = ticks[-1]
    assert last.status == Status.HOLD and last.reason == "stale stream"
    assert np.abs(last.dq).max() < 1e-9  # braked to rest
    # no jump at engagement: the first tracking ticks barely move
    assert np.linalg.norm(tracking[1].ee_pos - tracking[0].ee_pos) < 1e-3


def test_deadman_release_holds_and_the_next_press_reanchors_without_a_jump():
    segs = [("still", 0.3, None), ("reach", 0.6, [0.0, 0.1, 0.0]), ("release", 0.4, None),
            ("reach", 0.5, [0.2, 0.1, 0.0]),  # moved while released... (button held again here)
            ("still", 0.5, None)]
    # make the reach after the release start with a fresh press: release -> press edge
    pipe, ticks = _run("xarm7", build_stream(segs))
    statuses = [k.status for k in ticks]
    assert Status.HOLD in statuses or Status.IDLE in statuses
    reasons = {k.reason for k in ticks}
    assert "deadman released" in reasons
    steps = [np.linalg.norm(b.ee_pos - a.ee_pos) for a, b in zip(ticks, ticks[1:])]
    assert max(steps) < 0.8 / 500 + 1e-4  # never faster than the trajectory limit allows
    assert pipe.counters.engagements == 2


def test_relocalisation_jump_is_gated_and_reanchored():
    segs = [("still", 0.3, None), ("reach", 0.5, [0.0, 0.05, 0.0]), ("jump", 0.8, [0.25, 0.0, 0.1]),
            ("reach", 0.5, [0.25, 0.1, 0.1]), ("still", 0.3, None)]
    pipe, ticks = _run("xarm7", build_stream(segs))
    assert pipe.counters.jumps == 1
    assert "tracking jump" in {k.reason for k in ticks}
    steps = [np.linalg.norm(b.ee_pos - a.ee_pos) for a, b in zip(ticks, ticks[1:])]
    assert max(steps) < 0.8 / 500 + 1e-4
    i = next(i for i, k in enumerate(ticks) if k.reason == "tracking jump")
    back = next(k for k in ticks[i:] if k.status == Status.TRACKING)  # recovered, re-anchored
    assert back.t - ticks[i].t == pytest.approx(pipe.config.supervisor.jump_hold, abs=0.02)
    assert pipe.counters.engagements == 2


def test_a_short_dropout_is_bridged_by_the_prediction_at_the_phone_rate():
    """The phone moves at 0.1 m/s along y and goes quiet for 0.12 s (< stale_after): the arm keeps
    moving through the gap on the filter's prediction, re-targeted at 60 Hz, not on every tick."""
    p0 = np.zeros(3)
    items = [LinkEvent(0.0, "connect", "p", 1)]
    t, seq = 0.01, 0
    for button, dur in ((False, 0.1), (True, 1.0)):  # release, then press and move
        for _ in range(int(dur * 60)):
            if button:
                p0 = p0 + np.array([0.0, 0.1 / 60, 0.0])
            items.append(_sample(t, seq, 1, p0, np.eye(3), button=button))
            t, seq = t + 1 / 60, seq + 1
    gap_start = t
    t += 0.12
    p0 = p0 + np.array([0.0, 0.1 * 0.12, 0.0])  # the hand kept moving
    for _ in range(30):
        p0 = p0 + np.array([0.0, 0.1 / 60, 0.0])
        items.append(_sample(t, seq, 1, p0, np.eye(3)))
        t, seq = t + 1 / 60, seq + 1
    pipe = pipeline("xarm7")
    predictions = []
    predict = pipe.filter.predict
    pipe.filter.predict = lambda tt: predictions.append(tt) or predict(tt)
    ticks = list(replay(items, pipe))
    gap = [k for k in ticks if gap_start + 0.04 < k.t < gap_start + 0.12]
    assert all(k.status == Status.TRACKING for k in gap)
    u = gap[-1].ee_pos - gap[0].ee_pos
    u /= np.linalg.norm(u)
    speeds = [(b.ee_pos - a.ee_pos) @ u * 500 for a, b in zip(gap, gap[1:])]
    assert min(speeds) > 0.05  # still moving with the hand [m/s] (it moves at 0.1)
    back = [k for k in ticks if gap_start + 0.12 < k.t < gap_start + 0.4]
    assert min((b.ee_pos - a.ee_pos) @ u for a, b in zip(back, back[1:])) > 0  # no going back after
    during = [tt for tt in predictions if gap_start < tt < gap_start + 0.12]
    assert 3 <= len(during) <= 0.12 * 60 + 1  # one re-target per missed frame (ticks: 60)
    steps = [np.linalg.norm(b.ee_pos - a.ee_pos) for a, b in zip(ticks, ticks[1:])]
    assert max(steps) < 0.8 / 500 + 1e-4  # and no jump when the samples are back


def test_disconnect_holds_and_a_new_connection_needs_a_new_press():
    items = build_stream([("still", 0.3, None), ("reach", 0.4, [0.0, 0.05, 0.0]), ("reconnect", 0.2, None),
                          ("still", 0.5, None)])
    pipe, ticks = _run("xarm7", items)
    assert "disconnect" in {k.reason for k in ticks}
    assert ticks[-1].status != Status.TRACKING  # the button was held through: no edge, no engagement
    assert pipe.counters.engagements == 1


@pytest.mark.parametrize("robot", ["xarm7", "panda"])
def test_replay_is_bit_identical(robot):
    """Three replays, each after a different heap history: a solver whose last bits depend on
    where its memory lies shows here (panda's replay did, with a second QP object)."""
    from teledex_rt.link import read_trace
    from teledex_rt.link.synth import bundled_trace

    items = list(read_trace(bundled_trace(), events=True))
    runs, keep = [], []
    for k in range(3):
        keep.append([np.empty(5 + 3 * k + i) for i in range(7 * k)])  # move the allocator along
        runs.append([t.to_json() for t in replay(items, pipeline(robot))])
    assert runs[0] == runs[1] == runs[2] and len(runs[0]) > 5000


def test_dexterous_mode_drives_fingers_within_their_limits_from_real_landmarks():
    """xarm7_allegro: the arm follows the phone, the retargeter the bundled real hand stream."""
    from teledex_rt.link import read_trace
    from teledex_rt.link.synth import bundled_trace

    pipe = pipeline("xarm7_allegro")
    items = list(read_trace(bundled_trace(), events=True))
    h = pipe.hand
    prev = None
    moved = 0.0
    for tick in replay(items, pipe, tail=0.2):
        hq = tick.hand_q
        assert hq is not None and len(hq) == 16 and np.isfinite(hq).all()
        assert (hq >= h.lower - 1e-12).all() and (hq <= h.upper + 1e-12).all()
        if prev is not None:
            step = np.abs(hq - prev)
            assert (step <= h.velocity * pipe.dt + 1e-12).all()  # smooth at control rate
            if tick.status != Status.TRACKING:
                assert not step.any()  # fingers hold while the arm is not tracking
            moved += step.sum()
        prev = hq
        assert "hand_q" in tick.to_json()
    assert moved > 5.0  # the fingers did follow the real hand


def _pipe_with_operator(tmp_path, **binds):
    import re

    text = open(ControllerConfig.load("xarm7").path).read()
    text = re.sub(r"\n\[operator\]\n.*?(?=\n\[)", "\n", text, flags=re.S)  # the file's own, unbound
    text += "\n[operator]\n" + "".join(f'{k} = "{v}"\n' for k, v in binds.items())
    p = tmp_path / "op.toml"
    p.write_text(text)
    return Pipeline(ControllerConfig.load(str(p)))


def _stream_with(inputs_at, duration=1.6, reach=(0.0, 0.1, 0.0)):
    """Deadman pressed at 0.1 s, a 1 s reach starting at 0.3 s; inputs_at: {input: (t_on, t_off)}."""
    items = [LinkEvent(0.0, "connect", "p", 1)]
    t, seq = 0.01, 0
    while t < duration:
        s = np.clip((t - 0.3) / 1.0, 0, 1)
        p = np.array(reach) * (10 * s**3 - 15 * s**4 + 6 * s**5)
        kw = {k: bool(a <= t < b) for k, (a, b) in inputs_at.items()}
        seq += 1
        smp = _sample(t, seq, 1, p, np.eye(3), button=t >= 0.1)
        items.append(Sample(**{**smp.__dict__, **kw}))
        t += 1 / 60
    return items


def test_operator_slow_mode_scales_the_motion_and_locks_hold(tmp_path):
    base = list(replay(_stream_with({}), pipeline("xarm7"), tail=0.1))
    full = base[-1].ee_pos[2] - base[0].ee_pos[2]
    assert full == pytest.approx(0.1, abs=0.01)  # phone 10 cm up -> robot 10 cm up
    pipe = _pipe_with_operator(tmp_path, slow="toggle", lock_translation="button_secondary")
    slow = list(replay(_stream_with({"toggle": (0.2, 9)}), pipe, tail=0.1))
    assert pipe.modes["slow"]
    assert slow[-1].ee_pos[2] - slow[0].ee_pos[2] == pytest.approx(0.3 * full, abs=0.005)
    pipe.reset()
    locked = list(replay(_stream_with({"button_secondary": (0.25, 0.3)}), pipe, tail=0.1))
    assert pipe.modes["lock_translation"]
    assert np.linalg.norm(locked[-1].ee_pos - locked[0].ee_pos) < 1e-3  # the phone moved, the EE did not
    steps = [np.linalg.norm(b.ee_pos - a.ee_pos) for a, b in zip(slow, slow[1:])]
    assert max(steps) < 0.8 / 500 + 1e-4  # mode changes re-anchor: no jump


def test_operator_bindings_are_validated(tmp_path):
    for binds, field in [({"slow": "button"}, "operator.slow"),  # the deadman input
                         ({"slow": "toggle", "hand": "toggle"}, "operator.hand"),
                         ({"reanchor": "volume_up"}, "operator.reanchor")]:
        with pytest.raises(ConfigError) as e:
            _pipe_with_operator(tmp_path, **binds)
        assert field in str(e.value)


def test_operator_reanchor_press_reanchors_without_a_jump(tmp_path):
    pipe = _pipe_with_operator(tmp_path, reanchor="button_secondary")
    ticks = list(replay(_stream_with({"button_secondary": (0.8, 0.85)}), pipe, tail=0.1))
    assert pipe.counters.engagements == 2  # the deadman press, then the re-anchor
    steps = [np.linalg.norm(b.ee_pos - a.ee_pos) for a, b in zip(ticks, ticks[1:])]
    assert max(steps) < 0.8 / 500 + 1e-4


def test_samples_the_filter_gates_stop_the_motion_instead_of_extrapolating_it():
    """The phone moves at 0.3 m/s, then sends 0.15 s of wild outliers (gated, never agreeing, so
    no jump is confirmed; stale_after is 0.2 s): the arm brakes where the hand last was believed to be
    (within the braking distance), instead of running on along the last estimate's velocity (4.5 cm)."""
    p0 = np.zeros(3)
    items = [LinkEvent(0.0, "connect", "p", 1)]
    t, seq = 0.01, 0
    for button, dur in ((False, 0.1), (True, 1.0)):
        for _ in range(int(dur * 60)):
            if button:
                p0 = p0 + np.array([0.0, -0.3 / 60, 0.0])  # down, away from the workspace walls
            items.append(_sample(t, seq, 1, p0, np.eye(3), button=button))
            t, seq = t + 1 / 60, seq + 1
    t_bad = t
    for k in range(9):  # outliers 20 cm either side, alternating: each gated, no two agree
        items.append(_sample(t, seq, 1, p0 + np.array([0.2 if k % 2 else -0.2, 0.0, 0.0]), np.eye(3)))
        t, seq = t + 1 / 60, seq + 1
    pipe = pipeline("xarm7")
    ticks = list(replay(items, pipe, tail=0.05))
    assert pipe.counters.gated == 9 and pipe.counters.jumps == 0
    at_bad = min((k for k in ticks if k.t >= t_bad), key=lambda k: k.t)
    before = [k for k in ticks if t_bad - 0.1 <= k.t < t_bad]
    assert np.linalg.norm(before[-1].ee_pos - before[0].ee_pos) / (before[-1].t - before[0].t) > 0.25  # moving
    after = [k for k in ticks if t_bad <= k.t <= t]
    travel = max(np.linalg.norm(k.ee_pos - at_bad.ee_pos) for k in after)
    spec = pipe.config.trajectory
    v = 0.3
    braking = v * v / (2 * spec.max_acceleration) + v * spec.max_acceleration / spec.max_jerk  # [m], generous
    assert travel < braking + 0.003
    assert all(k.status == Status.TRACKING for k in after)  # braked, still tracking: not a hold


def test_a_workspace_box_that_leaves_out_home_is_refused_with_the_home_position(tmp_path):
    """Such a controller used to be accepted, and the first deadman press drove the arm into the box."""
    import re

    text = open(ControllerConfig.load("xarm7").path).read()
    text = re.sub(r"\nmin = \[[^\]]*\]", "\nmin = [0.40, -0.40, 0.08]", text, count=1)  # home EE x is 0.33
    p = tmp_path / "box.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"workspace = .*min \[0\.4, -0\.4, 0\.08\].*contains the EE position at "
                                          r"home, \[0\.3323"):
        Pipeline(ControllerConfig.load(str(p)))


def test_the_supervisor_makes_only_the_transitions_of_its_table():
    """States and reasons are enums with one transition table (pipeline.TRANSITIONS): a stream with a
    release, a jump, a gap, a reconnect and a disconnect goes only through listed transitions, and
    reaches every kind of hold; a transition the table lacks is refused."""
    from teledex_rt.pipeline import TRANSITIONS, Reason

    segs = [("still", 0.3, None), ("reach", 0.5, [0.0, 0.05, 0.0]), ("release", 0.4, None),
            ("reach", 0.4, [0.0, 0.1, 0.0]), ("jump", 0.8, [0.25, 0.0, 0.1]), ("still", 0.4, None),
            ("gap", 0.5, None), ("still", 0.6, None), ("reconnect", 0.3, None), ("release", 0.1, None),
            ("still", 0.6, None)]
    pipe = pipeline("xarm7")
    seen = set()
    prev = (pipe.status, pipe.reason)
    for tick in replay(build_stream(segs), pipe):
        now = (tick.status, tick.reason)
        if now != prev:
            seen.add((prev[0], now[0], now[1]))
        prev = now
    for a, b, reason in seen:
        assert reason in TRANSITIONS[(a, b)], (a, b, reason)
        assert isinstance(reason, Reason)
    holds = {r for a, b, r in seen if b == Status.HOLD}
    assert {Reason.DEADMAN_RELEASED, Reason.TRACKING_JUMP, Reason.STALE} <= holds, seen
    assert any(b == Status.IDLE and r == Reason.DEADMAN_RELEASED for a, b, r in seen)  # at rest after a release
    pipe.reset()
    with pytest.raises(RuntimeError, match="no transition idle -> idle"):
        pipe._go(Status.IDLE, Reason.TRACKING_JUMP)  # IDLE -> IDLE for a jump: not a transition


def test_a_late_frame_is_planned_in_the_slack_and_the_tick_plans_nothing():
    """The live loop prepares each tick in the period's slack (flush_target(deadline)): a late phone frame's
    prediction is planned there, never inside the tick, the tick's reference is sampled there too, and
    the commands are the same as a tick that does both itself (what a recording replays)."""
    from teledex_rt.link.synth import bundled_trace
    from teledex_rt.link.trace import read_trace

    items = list(read_trace(bundled_trace(), events=True))
    cfg = ControllerConfig.load("xarm7")

    def run(prepare: bool):
        p = Pipeline(cfg)
        plans_in_tick, samples_in_tick, inside = [0], [0], [False]
        plan, sample, tick = p.trajectory.set_target, p.trajectory._sample, p.tick

        def counted(*a, **k):
            plans_in_tick[0] += inside[0]
            return plan(*a, **k)

        def sampled(*a, **k):
            samples_in_tick[0] += inside[0]
            return sample(*a, **k)

        def ticking(t):
            inside[0] = True
            try:
                return tick(t)
            finally:
                inside[0] = False

        p.trajectory.set_target, p.trajectory._sample = counted, sampled
        out, i, k = [], 0, 0
        while (t := items[0].t + k * p.dt) <= items[-1].t + 0.5:
            j = i
            while j < len(items) and items[j].t <= t:
                j += 1
            p.feed_many(items[i:j])
            i = j
            if prepare:
                p.flush_target(t)
            out.append(ticking(t).q.copy())
            k += 1
        return np.array(out), plans_in_tick[0], samples_in_tick[0]

    q_prepared, in_tick_prepared, sampled_prepared = run(True)
    q_plain, in_tick_plain, sampled_plain = run(False)
    assert in_tick_plain > 0  # the bundled stream has late frames: without the slack, the tick plans them
    assert in_tick_prepared == 0
    # every tracking tick samples its reference; prepared, only those after a re-base (rotation past 1 rad) do
    assert sampled_plain > 3000 and sampled_prepared <= 0.01 * sampled_plain, (sampled_prepared, sampled_plain)
    assert np.array_equal(q_prepared, q_plain)

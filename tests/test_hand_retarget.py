"""The retargeter on the real recorded hand (both files of teledex_rt/data): limits, smoothness, pinch, safety."""

import dataclasses
import os

import numpy as np
import pytest

from conftest import DATA
from teledex_rt.hand import Retargeter, RetargetStatus, calibrate_scaling, robot_reach
from teledex_rt.hand.cli import main as cli_main
from teledex_rt.link import Sample

SEQUENCES = [("human_hand_world_landmarks.npy", "world"), ("human_joint_right.npy", "wrist")]


@pytest.fixture(scope="module")
def rt():
    return Retargeter.from_config("allegro_right")


@pytest.fixture(scope="module")
def runs(rt):
    """Both real sequences through the shipped retargeter: (landmarks, frame, results, wrist landmarks)."""
    out = {}
    for fname, frame in SEQUENCES:
        seq = np.load(os.path.join(DATA, fname))
        rt.reset()
        res = [rt.step(p, frame=frame) for p in seq]
        out[frame] = (seq, res, np.array([rt.to_wrist(p, frame) for p in seq]))
    rt.reset()
    return out


@pytest.mark.parametrize("frame", ["world", "wrist"])
def test_zero_limit_violations_and_bounded_steps(rt, runs, frame):
    seq, res, _ = runs[frame]
    Q = np.array([r.q for r in res])
    assert all(r.status is RetargetStatus.OK for r in res)
    assert np.isfinite(Q).all()
    assert ((Q >= rt.lower) & (Q <= rt.upper)).all()  # exact: not even 1e-12 over
    bound = rt.velocity / rt.config.input.rate
    steps = np.abs(np.diff(Q, axis=0))
    assert (steps <= bound + 1e-12).all()
    assert steps.max() == pytest.approx(bound.max())  # the limit is really in play on this recording
    assert sum(r.limited for r in res) > 20


@pytest.mark.parametrize("frame", ["world", "wrist"])
def test_tracks_the_scaled_human_vectors(rt, runs, frame):
    seq, res, H = runs[frame]
    err = np.array([rt.vector_errors(r.q, h) for r, h in zip(res, H)])
    assert np.median(err) < 2.5e-3  # dex-retargeting: 2.5 mm median on this recording at the same scaling
    assert np.percentile(err, 99) < 0.045  # beyond-reach fists dominate the tail (dex: 39 mm)


@pytest.mark.parametrize("frame", ["world", "wrist"])
def test_the_pinch_in_the_sequence_closes_on_the_robot(rt, runs, frame):
    seq, res, H = runs[frame]
    human = np.linalg.norm(H[:, 8] - H[:, 4], axis=1)
    robot = np.array([rt.pinch_distances(r.q)[0] for r in res])
    active = np.array(["link_3.0_tip" in r.pinch for r in res])
    assert active.any() and (human[active] < rt.config.pinch.open_above).all()
    settled = active & np.roll(active, 1)  # active on this frame and the previous one
    assert settled.sum() >= 3
    # the fingertip spheres (12 mm) touch at 24 mm between tip frames: closed within 2 mm
    assert robot[settled].max() < 0.026
    i = int(np.argmin(human))  # the tightest pinch of the recording (15 mm)
    assert active[i] and robot[i] < 0.026
    # the same frames with vectors alone: the pinch stays open
    cfg = rt.config
    plain = Retargeter(dataclasses.replace(cfg, pinch=dataclasses.replace(cfg.pinch, enabled=False)))
    Q0 = plain.retarget_sequence(seq, frame=frame)
    open_d = np.array([rt.pinch_distances(q)[0] for q in Q0])
    print("pinch frames", np.flatnonzero(settled), "with pinch [mm]", (robot[settled] * 1e3).round(1),
          "vectors alone [mm]", (open_d[settled] * 1e3).round(1))
    assert open_d[settled].max() > 0.035


def test_retarget_sequence_matches_frame_by_frame(rt, runs):
    seq, res, _ = runs["world"]
    Q = rt.retarget_sequence(seq[:80], frame="world")
    np.testing.assert_array_equal(Q, np.array([r.q for r in res[:80]]))
    assert Q.shape == (80, 16) and rt.joint_names[0] == "joint_0.0"


def test_bad_input_never_raises_and_holds(rt, hand_world):
    rt.reset()
    q = rt.retarget(hand_world[300])
    garbage = [np.full((21, 3), np.nan), np.zeros((21, 3)), np.zeros((5, 3)), "hand", [[1e9] * 3] * 21,
               np.vstack([hand_world[300][:20], [[np.inf, 0, 0]]])]
    for g in garbage:
        res = rt.step(g)
        assert res.status is RetargetStatus.BAD_INPUT
        np.testing.assert_array_equal(res.q, q)
    assert rt.step(hand_world[301], frame="elbow").status is RetargetStatus.BAD_INPUT
    assert rt.step(hand_world[301], dt=float("nan")).status is RetargetStatus.OK


def test_repeats_are_skipped_and_their_time_counts(rt, hand_world):
    rt.reset()
    q0 = rt.retarget(hand_world[0])
    for _ in range(3):
        res = rt.step(hand_world[200], new=False, dt=1 / 60)
        assert res.status is RetargetStatus.REPEAT
        np.testing.assert_array_equal(res.q, q0)
    q1 = rt.retarget(hand_world[200], dt=1 / 60)  # 4 x 1/60 s since the last solve
    assert np.abs(q1 - q0).max() == pytest.approx(float(rt.velocity.max()) * 4 / 60)


def test_lost_hand_holds_then_opens_slowly(rt, hand_world):
    rt.reset()
    for p in hand_world[330:360]:
        q = rt.retarget(p)
    hold, speed = rt.config.lost.hold, rt.config.lost.open_velocity
    dt = 0.05
    t = 0.0
    while t + dt <= hold:
        res = rt.step(None, dt=dt)
        t += dt
        assert res.status is RetargetStatus.LOST
        np.testing.assert_array_equal(res.q, q)
    prev = q
    for _ in range(400):
        res = rt.step(None, dt=dt)
        assert np.abs(res.q - prev).max() <= speed * dt + 1e-12
        prev = res.q
    assert res.status is RetargetStatus.OPENING
    np.testing.assert_allclose(prev, rt.home, atol=1e-12)
    # the hand comes back: solved from where the fingers are, within the velocity limit
    res = rt.step(hand_world[360])
    assert res.status is RetargetStatus.OK
    assert np.abs(res.q - prev).max() <= float(rt.velocity.max()) / rt.config.input.rate + 1e-12


def test_link_samples_drive_it_with_their_time_and_repeat_flag(rt, hand_world):
    rt.reset()
    R, p = np.eye(3), np.zeros(3)
    q0 = rt.retarget_sample(Sample(t=1.0, seq=1, conn=1, rotation=R, position=p, world_landmarks=hand_world[0],
                                   landmarks_new=True))
    q1 = rt.retarget_sample(Sample(t=1.0 + 1 / 60, seq=2, conn=1, rotation=R, position=p,
                                   world_landmarks=hand_world[0], landmarks_new=False))
    np.testing.assert_array_equal(q0, q1)
    q2 = rt.retarget_sample(Sample(t=1.0 + 2 / 60, seq=3, conn=1, rotation=R, position=p,
                                   world_landmarks=hand_world[250], landmarks_new=True))
    assert np.abs(q2 - q1).max() <= float(rt.velocity.max()) * 2 / 60 + 1e-12
    assert rt.retarget_sample(Sample(t=1.1, seq=4, conn=1, rotation=R, position=p)).shape == (16,)
    assert rt.last.status is RetargetStatus.LOST


def test_zero_time_step_does_not_move(rt, hand_world):
    rt.reset()
    q = rt.retarget(hand_world[0])
    np.testing.assert_array_equal(rt.retarget(hand_world[250], dt=0.0), q)


def test_proxsuite_backend_also_holds_every_limit(rt, runs):
    cfg = rt.config
    prox = Retargeter(dataclasses.replace(cfg, solver=dataclasses.replace(cfg.solver, qp_solver="proxsuite")))
    seq, res, H = runs["wrist"]
    Q = prox.retarget_sequence(seq[:200], frame="wrist")
    assert ((Q >= prox.lower) & (Q <= prox.upper)).all()
    err = np.array([prox.vector_errors(q, h) for q, h in zip(Q, H[:200])])
    ref = np.array([rt.vector_errors(r.q, h) for r, h in zip(res[:200], H[:200])])
    assert np.median(err) == pytest.approx(np.median(ref), abs=0.5e-3)


def test_calibration_keeps_the_open_hand_within_reach(rt, hand_world):
    reach = robot_reach(rt)
    rng = np.random.default_rng(0)
    for q in rng.uniform(rt.lower, rt.upper, (200, rt.n)):  # the reach is a true maximum
        assert (np.linalg.norm(rt.robot_vectors(q), axis=1) <= reach + 1e-9).all()
    window = hand_world[:60]  # the first 2 s
    cal = calibrate_scaling(rt, window, frame="world")
    assert 0.5 < cal.scaling < 1.6 and cal.frames == 60
    human = np.array([np.linalg.norm(rt.vectors.human_vectors(rt.to_wrist(p)), axis=1) for p in window])
    assert (cal.scaling * human <= cal.reach + 1e-12).all()  # never asks for more than the fingers reach
    assert cal.limiting in {v.task for v in rt.config.vectors}


def test_left_hand_mirrors_the_right(rt, hand_world):
    left = Retargeter.from_config("allegro_left")
    seq = hand_world[::3]
    mirrored = seq * np.array([-1.0, 1.0, 1.0])
    Qr = rt.retarget_sequence(seq, frame="world")
    Ql = left.retarget_sequence(mirrored, frame="world")
    assert ((Ql >= left.lower) & (Ql <= left.upper)).all()
    vr = np.array([rt.robot_vectors(q) for q in Qr])
    vl = np.array([left.robot_vectors(q) for q in Ql]) * np.array([1.0, -1.0, 1.0])
    assert np.median(np.abs(vr - vl)) < 1e-4 and np.abs(vr - vl).max() < 0.01


def test_cli_writes_the_joints(tmp_path, capsys):
    out = tmp_path / "q.npy"
    rc = cli_main(["retarget", os.path.join(DATA, "human_joint_right.npy"), "--hand", "allegro_right",
                   "--out", str(out)])
    assert rc == 0
    Q = np.load(out)
    assert Q.shape == (621, 16)
    text = capsys.readouterr().out
    assert "wrist frame" in text and "limit violations 0" in text
    assert cli_main(["retarget", str(tmp_path / "missing.npy")]) == 2


def test_a_hand_inside_an_arms_urdf_retargets_as_the_hand_alone(tmp_path, runs):
    """The hand need not be the URDF's root: in one URDF of the xArm7 with the Allegro on its flange, the
    palm (moved only by the arm's joints, held) is the base frame, and the fingers come out exactly as from
    the hand's own URDF. A base frame a commanded joint moves is refused, naming the joint."""
    from teledex_rt.errors import ConfigError
    from teledex_rt.models import compose_urdf, find_model
    from teledex_rt.paths import resource_dir

    arm = find_model("erd:xarm_description/urdf/xarm7.urdf")
    hand = find_model("erd:allegro_hand_description/urdf/allegro_right_hand.urdf")
    both = compose_urdf(arm, hand, "link_eef", (0.0, 0.0, 0.095), name="xarm7_allegro_test")
    text = (resource_dir("controllers") / "hands" / "allegro_right.toml").read_text()
    text = text.replace('source = "erd:allegro_hand_description/urdf/allegro_right_hand.urdf"', f'source = "{both}"')
    cfg = tmp_path / "allegro_on_xarm.toml"
    cfg.write_text(text)
    inside = Retargeter.from_config(str(cfg))
    seq, res, _ = runs["world"]
    inside.reset()
    for p, r in zip(seq[:120], res[:120]):
        np.testing.assert_allclose(inside.step(p, frame="world").q, r.q, atol=1e-9)
    cfg.write_text(text.replace('base_frame = "palm_link"', 'base_frame = "link_15.0_tip"'))
    with pytest.raises(ConfigError, match="it moves with joint_1[45]"):
        Retargeter.from_config(str(cfg))

"""Finite-difference checks of every Jacobian the hand retargeter uses, mimic joints, config validation."""

import textwrap

import numpy as np
import pytest

from teledex_rt import ConfigError
from teledex_rt.hand import HandConfig, Retargeter
from teledex_rt.hand.config import HANDS_DIR

EPS = 1e-6

GRIPPER_URDF = """<?xml version="1.0"?>
<robot name="two_finger">
  <link name="base"/>
  <link name="f1"/><link name="f1b"/><link name="f1_tip"/>
  <link name="f2"/><link name="f2_tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="f1"/>
    <origin xyz="0 0.02 0.05"/><axis xyz="1 0 0"/><limit lower="-0.5" upper="1.2" velocity="3" effort="1"/></joint>
  <joint name="j3" type="revolute"><parent link="f1"/><child link="f1b"/>
    <origin xyz="0 0 0.04"/><axis xyz="1 0 0"/><limit lower="0.0" upper="1.5" velocity="3" effort="1"/></joint>
  <joint name="j1_tip" type="fixed"><parent link="f1b"/><child link="f1_tip"/><origin xyz="0 0 0.03"/></joint>
  <joint name="j2" type="revolute"><parent link="base"/><child link="f2"/>
    <origin xyz="0 -0.02 0.05" rpy="0 0 3.14159265"/><axis xyz="1 0 0"/>
    <limit lower="-1.0" upper="0.3" velocity="2" effort="1"/><mimic joint="j1" multiplier="-1" offset="0.1"/></joint>
  <joint name="j2_tip" type="fixed"><parent link="f2"/><child link="f2_tip"/><origin xyz="0 0 0.06"/></joint>
</robot>
"""


def gripper_toml(tmp_path, extra_model: str = "", joints='["j1", "j3"]', base_frame: str = "",
                 frames: str = "") -> str:
    (tmp_path / "gripper.urdf").write_text(GRIPPER_URDF)
    text = textwrap.dedent(f"""
        name = "gripper"
        [model]
        source = "gripper.urdf"
        joints = {joints}
        base_frame = "{base_frame}"
        {extra_model}
        {frames}
        [input]
        frame = "wrist"
        [retarget]
        scaling = 0.5
        [[vectors]]
        origin = "base"
        task = "f1_tip"
        human = [0, 8]
        [[vectors]]
        origin = "f2_tip"
        task = "f1_tip"
        human = [4, 8]
        weight = 0.5
        [pinch]
        enabled = true
        thumb = "f2_tip"
        fingers = ["f1_tip"]
        human_fingers = [8]
        distance = 0.01
        [limits]
        velocity = 5.0
    """)
    path = tmp_path / "gripper.toml"
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def allegro():
    return Retargeter.from_config("allegro_right")


def fd_points(model, q):
    J = np.zeros((len(model.point_names), 3, model.n))
    for i in range(model.n):
        d = np.zeros(model.n)
        d[i] = EPS
        J[:, :, i] = (model.points(q + d) - model.points(q - d)) / (2 * EPS)
    return J


def check_point_jacobians(rt, rng, trials=5):
    m = rt.model
    for _ in range(trials):
        q = rng.uniform(rt.lower, rt.upper)
        P, J = m.points_jacobians(q)
        P, J = P.copy(), J.copy()
        np.testing.assert_allclose(P, m.points(q), atol=1e-12)
        np.testing.assert_allclose(J, fd_points(m, q), atol=1e-8)
        Pm, Jm = m.points_moving_jacobians(q)
        np.testing.assert_allclose(Jm, J[m.moving_rows], atol=1e-12)
        np.testing.assert_allclose(Pm, P, atol=1e-12)


def check_residual_jacobian(rt, h, q):
    """The solver's residual (vector rows, then active pinch rows) against finite differences."""
    rt._set_targets(h)
    r, J = rt._residuals(*rt.model.points_moving_jacobians(q))
    r, J = r.copy(), J.copy()
    J_fd = np.zeros_like(J)
    for i in range(rt.n):
        d = np.zeros(rt.n)
        d[i] = EPS
        rp, _ = rt._residuals(rt.model.points(q + d), None)
        rm, _ = rt._residuals(rt.model.points(q - d), None)
        J_fd[:, i] = (rp - rm) / (2 * EPS)
    np.testing.assert_allclose(J, J_fd, atol=1e-8)
    return r


def test_allegro_point_jacobians_match_finite_differences(allegro):
    check_point_jacobians(allegro, np.random.default_rng(0))


def test_allegro_residual_jacobian_vectors_and_pinch(allegro, hand_world):
    rng = np.random.default_rng(1)
    h = allegro.to_wrist(hand_world[606], "world")  # a pinch: thumb-index 15 mm
    allegro.reset()
    for _ in range(3):
        q = rng.uniform(allegro.lower, allegro.upper)
        r = check_residual_jacobian(allegro, h, q)
        assert allegro.pinch.active[0] and len(r) == 3 * 4 + 1  # 4 vectors + the index pinch row
    allegro.reset()


def test_mimic_joints_follow_limit_and_differentiate(tmp_path):
    rt = Retargeter.from_config(gripper_toml(tmp_path))
    assert rt.joint_names == ("j1", "j3")
    assert rt.model.mimic == {"j2": ("j1", -1.0, 0.1)}
    # j2 = -j1 + 0.1 in [-1.0, 0.3]  ->  j1 in [-0.2, 1.1] (inside its own [-0.5, 1.2])
    assert rt.lower[0] == pytest.approx(-0.2) and rt.upper[0] == pytest.approx(1.1)
    assert rt.velocity[0] == pytest.approx(5.0)  # the file's, as given
    q = np.array([0.7, 0.4])
    full = dict(zip(rt.model.full_joint_names, rt.model.full_joints(q)))
    assert full["j2"] == pytest.approx(-0.6) and full["j1"] == pytest.approx(0.7)
    check_point_jacobians(rt, np.random.default_rng(2))
    h = np.zeros((21, 3))
    h[8] = [0.0, 0.01, 0.12]
    h[4] = [0.0, -0.01, 0.11]
    h[9] = [0.0, 0.0, 0.09]
    rt.reset()
    for q in np.random.default_rng(3).uniform(rt.lower, rt.upper, (3, 2)):
        r = check_residual_jacobian(rt, h, q)
        assert len(r) == 3 * 2 + 1
    # every URDF joint, mimic included, stays inside its limits over a run
    seq = np.repeat(h[None], 30, axis=0) + np.random.default_rng(4).normal(0, 0.02, (30, 21, 3))
    Q = rt.retarget_sequence(seq)
    lo, hi = rt.model.full_limits()
    F = np.array([rt.model.full_joints(q) for q in Q])
    assert ((F >= lo) & (F <= hi)).all()


def test_declared_coupling_and_rotated_base_frame(tmp_path):
    path = gripper_toml(tmp_path, joints='["j1"]', base_frame="tilted",
                        extra_model='[model.mimic.j3]\nsource = "j1"\nmultiplier = 0.5\noffset = 0.2',
                        frames='[frames.tilted]\nparent = "base"\nxyz = [0.01, -0.02, 0.03]\nrpy = [0.3, -0.2, 0.5]')
    rt = Retargeter.from_config(path)
    assert rt.joint_names == ("j1",) and set(rt.model.mimic) == {"j2", "j3"}
    # j3 = 0.5 j1 + 0.2 in [0, 1.5] -> j1 >= -0.4; with j2's -> [-0.2, 1.1]
    assert rt.lower[0] == pytest.approx(-0.2) and rt.upper[0] == pytest.approx(1.1)
    check_point_jacobians(rt, np.random.default_rng(5))
    # vectors are expressed in the rotated base frame: lengths unchanged, directions rotated
    q = np.array([0.3])
    plain = Retargeter.from_config(gripper_toml(tmp_path, joints='["j1"]',
                                                extra_model='[model.mimic.j3]\nsource = "j1"\nmultiplier = 0.5\noffset = 0.2'))
    v1, v0 = rt.robot_vectors(q), plain.robot_vectors(q)
    np.testing.assert_allclose(np.linalg.norm(v1, axis=1), np.linalg.norm(v0, axis=1), atol=1e-12)
    assert np.abs(v1 - v0).max() > 1e-3


def test_qp_backends_agree_with_the_qpsolvers_reference(allegro, hand_world):
    """The box QPs of a real run: daqp (hot path), proxsuite and qpsolvers' reference give the same step."""
    import qpsolvers

    from teledex_rt.hand.retarget import BoxQP

    problems = []
    orig = allegro._qp.solve

    def record(H, g, lb, ub):
        problems.append((H.copy(), g.copy(), lb.copy(), ub.copy()))
        return orig(H, g, lb, ub)

    allegro._qp.solve = record
    try:
        allegro.retarget_sequence(hand_world[:120], frame="world")
    finally:
        del allegro._qp.solve
    assert len(problems) > 100
    prox = BoxQP(allegro.n, 1000, "proxsuite")
    daqp = BoxQP(allegro.n, 100, "daqp")
    active = 0
    for H, g, lb, ub in problems[::4]:
        ref = qpsolvers.solve_qp(H, g, lb=lb, ub=ub, solver="daqp")
        for solver in (daqp, prox):
            x = solver.solve(H, g, lb, ub)
            assert (x >= lb - 1e-9).all() and (x <= ub + 1e-9).all()
            f = 0.5 * x @ H @ x + g @ x
            f_ref = 0.5 * ref @ H @ ref + g @ ref
            assert f <= f_ref + 1e-9 * max(1.0, abs(f_ref))
            np.testing.assert_allclose(x, ref, atol=1e-5)
        active += bool((np.isclose(ref, lb) | np.isclose(ref, ub)).any())
    assert active > 5  # the limits were really in play
    assert daqp.failures == 0 and prox.failures == 0


def _write(tmp_path, base: str, replace: tuple[str, str]) -> str:
    text = (HANDS_DIR / f"{base}.toml").read_text()
    assert replace[0] in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(*replace))
    return str(p)


@pytest.mark.parametrize("old, new, field, hint", [
    ('task = "link_3.0_tip"', 'task = "link_3.0_tipp"', "vectors[1].task", "link_3.0_tip"),
    ('"joint_15.0"]', '"joint_15"]', "model.joints", "joint_15.0"),
    ("human = [0, 8]", "human = [0, 21]", "vectors[1].human", "[0, 20]"),
    ("open_above = 0.035", "open_above = 0.01", "pinch.open_above", "hysteresis"),
    ("iterations = 4 ", "iterations = 0 ", "retarget.iterations", "[1, 50]"),
    ('qp_solver = "daqp"', 'qp_solver = "osqp"', "retarget.qp_solver", "proxsuite"),
    ("[lost]", "[lost]\nhld = 1.0", "lost.hld", "hold"),
    ('parent = "palm_link"', 'parent = "palm"', "frames.wrist.parent", "palm_link"),
    ('base_frame = "palm_link"', 'base_frame = "link_1.0"', "model.base_frame", "no commanded joint moves"),
    ("home = [0.0, 0.0, 0.0, 0.0,", "home = [9.0, 0.0, 0.0, 0.0,", "model.home", "joint_0.0"),
])
def test_config_errors_name_the_field_value_and_allowed(tmp_path, old, new, field, hint):
    path = _write(tmp_path, "allegro_right", (old, new))
    with pytest.raises(ConfigError) as ei:
        Retargeter.from_config(path)
    assert ei.value.field == field
    assert hint in str(ei.value)


def test_unknown_hand_lists_the_presets():
    with pytest.raises(ConfigError, match="'allegro_left', 'allegro_right'"):
        HandConfig.load("shadow_hand")

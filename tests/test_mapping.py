"""The paper's clutch mapping: no jump at the anchor, motion where the operator expects it."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teledex_rt.config import ControllerConfig, rpy_matrix
from teledex_rt.mapping import Mapping


def _spec(**kw):
    base = ControllerConfig.load("xarm7").mapping
    return type(base)(**{**base.__dict__, **kw})


def _rand_rot(rng):
    return pin.exp3(rng.uniform(-np.pi, np.pi, 3) * 0.9)


vec = st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(vec, vec, vec, vec, st.sampled_from(["paper", "world"]))
def test_target_at_the_anchor_is_the_anchor_ee_pose(pp, pr, ep, er, frame):
    m = Mapping(_spec(frame=frame))
    Rp, Re = pin.exp3(pr * 3), pin.exp3(er * 3)
    m.engage(pp, Rp, ep, Re)
    p, R = m.target(pp, Rp)
    np.testing.assert_allclose(p, ep, atol=1e-12)
    np.testing.assert_allclose(R, Re, atol=1e-9)


def test_paper_formula_T_EE0_TPR_dT_TPR_inv():
    rng = np.random.default_rng(0)
    spec = _spec(frame="paper", alignment=_rand_rot(rng))
    m = Mapping(spec)
    P0, E0 = pin.SE3(_rand_rot(rng), rng.normal(size=3)), pin.SE3(_rand_rot(rng), rng.normal(size=3))
    P = pin.SE3(_rand_rot(rng), rng.normal(size=3))
    m.engage(P0.translation, P0.rotation, E0.translation, E0.rotation)
    p, R = m.target(P.translation, P.rotation)
    T_PR = pin.SE3(E0.rotation.T @ spec.alignment, np.zeros(3))
    expected = E0 * T_PR * (P0.inverse() * P) * T_PR.inverse()
    np.testing.assert_allclose(p, expected.translation, atol=1e-12)
    np.testing.assert_allclose(R, expected.rotation, atol=1e-9)


def test_operator_directions_for_the_default_alignment():
    """Operator behind the xArm, screen toward them: phone right -> robot -y, up -> +z, toward them -> -x."""
    m = Mapping(ControllerConfig.load("xarm7").mapping)
    ee = np.array([0.3, 0.0, 0.4])
    m.engage(np.zeros(3), np.eye(3), ee, np.diag([1.0, -1.0, -1.0]))
    for phone_dir, robot_dir in [([1, 0, 0], [0, -1, 0]), ([0, 1, 0], [0, 0, 1]), ([0, 0, 1], [-1, 0, 0])]:
        p, _ = m.target(0.1 * np.array(phone_dir, float), np.eye(3))
        np.testing.assert_allclose(p - ee, 0.1 * np.array(robot_dir, float), atol=1e-9)


def test_scale_locks_rotation_sensitivity_and_hand_offset():
    ee, Re = np.array([0.3, 0.0, 0.4]), np.eye(3)
    m = Mapping(_spec(scale=0.5, lock_position=("z",), alignment=np.eye(3)))
    m.engage(np.zeros(3), np.eye(3), ee, Re)
    p, _ = m.target(np.array([0.2, 0.2, 0.2]), np.eye(3))
    np.testing.assert_allclose(p, ee + [0.1, 0.1, 0.0])
    m = Mapping(_spec(lock_rotation=True))
    m.engage(np.zeros(3), np.eye(3), ee, Re)
    np.testing.assert_allclose(m.target(np.zeros(3), pin.exp3(np.array([0, 0, 1.0])))[1], Re)
    m = Mapping(_spec(rotation_scale=0.5, alignment=np.eye(3)))
    m.engage(np.zeros(3), np.eye(3), ee, Re)
    _, R = m.target(np.zeros(3), pin.exp3(np.array([0, 0, 1.0])))
    assert np.linalg.norm(pin.log3(R)) == pytest.approx(0.5)
    # wrist-mounted: the hand is 0.26 m along the phone's z; rotating the phone about its own x
    # swings the hand, so the EE target moves although the phone's origin did not
    m = Mapping(_spec(alignment=np.eye(3), frame="world", hand_offset=np.array([0, 0, 0.26]),
                      hand_rotation=rpy_matrix(np.array([0, 0, np.pi]))))
    m.engage(np.zeros(3), np.eye(3), ee, Re)
    p, _ = m.target(np.zeros(3), pin.exp3(np.array([np.pi / 2, 0, 0])))
    np.testing.assert_allclose(p, ee + [0, -0.26, -0.26], atol=1e-9)


def test_reengaging_never_jumps():
    m = Mapping(ControllerConfig.load("xarm7").mapping)
    m.engage(np.zeros(3), np.eye(3), np.array([0.3, 0, 0.4]), np.eye(3))
    p1, R1 = m.target(np.array([0.1, 0, 0]), np.eye(3))
    m.release()
    # the phone moved 1 m while disengaged; re-anchoring at the EE's pose keeps the target there
    m.engage(np.array([1.1, 0, 0]), np.eye(3), p1, R1)
    p2, R2 = m.target(np.array([1.1, 0, 0]), np.eye(3))
    np.testing.assert_allclose(p2, p1)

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


def _wrist_controller(tmp_path, mapping_lines: str) -> ControllerConfig:
    """controllers/xarm7.toml with extra [mapping] keys, written next to it in tmp_path."""
    from teledex_rt.config import CONTROLLERS_DIR

    text = (CONTROLLERS_DIR / "xarm7.toml").read_text()
    text = text.replace("alignment_rpy = [1.57079633, 0.0, -1.57079633]", mapping_lines)
    assert mapping_lines in text
    path = tmp_path / "xarm7_wrist.toml"
    path.write_text(text)
    return ControllerConfig.load(path)


def test_printed_mount_preset_drives_the_ee_with_the_hand(tmp_path):
    """Wrist-mounted mode with the mount's own T_PH: the phone rides on the forearm (T_AP = T_AH T_PH^-1);
    moving the hand 10 cm toward the fingers moves the EE 10 cm forward, rolling the forearm rolls the EE,
    and the phone's own motion (a lever arm of ~13 cm) does not leak into the position."""
    from teledex_rt.hardware import MountParams, t_ph

    cfg = _wrist_controller(tmp_path, 'mount = "M-iphone-15"\nalignment_rpy = [0.0, 0.0, 0.0]')
    T_PH = t_ph(MountParams.preset("M-iphone-15"))
    np.testing.assert_allclose(cfg.mapping.hand_offset, T_PH[:3, 3], atol=1e-12)
    np.testing.assert_allclose(cfg.mapping.hand_rotation, T_PH[:3, :3], atol=1e-9)
    T_HP = np.linalg.inv(T_PH)

    def phone(T_AH):  # where the AR tracking sees the phone when the hand is at T_AH
        T = T_AH @ T_HP
        return T[:3, 3], T[:3, :3]

    m = Mapping(cfg.mapping)
    hand0 = np.eye(4)
    hand0[:3, 3] = [0.2, -0.1, 1.0]
    ee_p, ee_R = np.array([0.3, 0.0, 0.4]), pin.exp3(np.array([np.pi, 0.0, 0.0]))
    m.engage(*phone(hand0), ee_p, ee_R)
    fwd = hand0.copy()
    fwd[:3, 3] += hand0[:3, :3] @ [0.1, 0.0, 0.0]  # 10 cm toward the fingers
    p, R = m.target(*phone(fwd))
    np.testing.assert_allclose(p, ee_p + [0.1, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(R, ee_R, atol=1e-9)
    roll = hand0.copy()
    roll[:3, :3] = hand0[:3, :3] @ pin.exp3(np.array([0.3, 0.0, 0.0]))  # forearm rolls 0.3 rad, wrist still
    p, R = m.target(*phone(roll))
    np.testing.assert_allclose(p, ee_p, atol=1e-9)  # the phone swings 13 cm around; the EE stays
    np.testing.assert_allclose(R @ ee_R.T, pin.exp3(np.array([0.3, 0.0, 0.0])), atol=1e-9)


def test_mount_key_reads_a_build_file_and_refuses_bad_values(tmp_path):
    from teledex_rt import ConfigError
    from teledex_rt.hardware import MountParams, t_ph, t_ph_toml

    params = MountParams.preset("L-iphone-se", camera_distance=170.0)
    (tmp_path / "t_ph.toml").write_text(t_ph_toml(params))
    (tmp_path / "params.toml").write_text(params.to_toml())
    (tmp_path / "t_ph_table.toml").write_text("[mapping]\n" + t_ph_toml(params))  # pasted under a header
    for name in ("t_ph.toml", "params.toml", "t_ph_table.toml"):
        cfg = _wrist_controller(tmp_path, f'mount = "{name}"')  # relative to the controller file
        np.testing.assert_allclose(cfg.mapping.hand_offset, t_ph(params)[:3, 3], atol=1e-6)
    with pytest.raises(ConfigError, match="mapping.mount.*XL-iphone-15.*M-iphone-15"):
        _wrist_controller(tmp_path, 'mount = "XL-iphone-15"')
    with pytest.raises(ConfigError, match="not both"):
        _wrist_controller(tmp_path, 'mount = "M-iphone-15"\nhand_offset = [0.0, 0.0, 0.26]')
    with pytest.raises(ConfigError, match="mapping.mount"):
        _wrist_controller(tmp_path, 'mount = "missing.toml"')

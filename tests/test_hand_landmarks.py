"""Landmarks -> MANO wrist frame, on the real recorded hand (teledex_rt/data)."""

import os

import numpy as np
import pytest

from conftest import DATA
from teledex_rt.hand import LandmarkError, landmarks_to_wrist, landmarks_to_wrist_sequence, wrist_frame


@pytest.fixture(scope="module")
def published() -> np.ndarray:
    return np.load(os.path.join(DATA, "human_joint_right.npy"))


def _random_rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_world_landmarks_reproduce_the_published_wrist_frame(hand_world, published):
    ours = landmarks_to_wrist_sequence(hand_world, "right")
    dev = np.linalg.norm(ours - published, axis=2).max(axis=1)  # worst joint per frame [m]
    assert np.median(dev) < 0.5e-3
    assert np.percentile(dev, 99) < 5e-3
    np.testing.assert_allclose(ours[:, 0], 0.0, atol=1e-12)  # wrist at the origin


def test_frame_is_a_rotation_with_the_mano_axes(hand_world):
    for p in hand_world[::25]:
        fr = wrist_frame(p, "right")
        R = fr.rotation
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        h = fr.to_wrist(p)
        assert h[9, 0] == pytest.approx(0.0, abs=1e-12) and h[9, 1] == pytest.approx(0.0, abs=1e-12)
        assert h[9, 2] > 0.05  # +z: wrist -> middle MCP
        assert h[5, 1] > 0.01  # +y: toward the index (and thumb) side
        assert h[17, 1] < -0.01  # the little finger on the other side
        np.testing.assert_allclose(fr.from_wrist(h), p, atol=1e-12)
    # +x out of the palm: the fingers curl toward +x (the most curled index tip of the sequence)
    H = landmarks_to_wrist_sequence(hand_world)
    i = int(np.argmin(np.linalg.norm(H[:, 8], axis=1)))
    assert H[i, 8, 0] > 0.01


def test_wrist_frame_ignores_where_the_camera_was(hand_world):
    rng = np.random.default_rng(3)
    p = hand_world[100]
    ref = landmarks_to_wrist(p)
    for _ in range(5):
        R, t = _random_rotation(rng), rng.uniform(-0.3, 0.3, 3)
        np.testing.assert_allclose(landmarks_to_wrist(p @ R.T + t), ref, atol=1e-12)


def test_left_hand_is_the_mirror_image(hand_world):
    p = hand_world[200]
    left = p * np.array([-1.0, 1.0, 1.0])  # a mirrored right hand is a left hand
    hr = landmarks_to_wrist(p, "right")
    hl = landmarks_to_wrist(left, "left")
    np.testing.assert_allclose(hl, hr * np.array([1.0, -1.0, 1.0]), atol=1e-12)
    assert np.linalg.det(wrist_frame(left, "left").rotation) == pytest.approx(1.0)


@pytest.mark.parametrize("bad, what", [
    (np.zeros((20, 3)), "shape"),
    (np.full((21, 3), np.nan), "non-finite"),
    ("not numbers", "not numbers"),
    (np.zeros((21, 3)), "wrist to middle MCP"),
    (np.vstack([np.zeros((20, 3)), [[5.0, 0.0, 0.0]]]), "apart"),
])
def test_bad_landmarks_are_named(bad, what):
    with pytest.raises(LandmarkError, match=what):
        landmarks_to_wrist(bad)


def test_bad_handedness_and_sequence_rows(hand_world):
    with pytest.raises(LandmarkError, match="handedness"):
        landmarks_to_wrist(hand_world[0], "both")
    seq = hand_world[:4].copy()
    seq[2, 3] = np.nan
    out = landmarks_to_wrist_sequence(seq)
    assert np.isnan(out[2]).all() and np.isfinite(out[[0, 1, 3]]).all()

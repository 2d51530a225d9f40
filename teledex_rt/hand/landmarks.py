"""MediaPipe hand landmarks -> the MANO-convention wrist frame.

The TeleDex app sends ``world_landmarks``: 21 MediaPipe hand landmarks [m] in
camera axes, centred on the hand (not on the wrist). Retargeting needs them in
the wrist frame of the MANO convention, the frame of dex-retargeting and of
``human_joint_right.npy``:

- origin at the wrist (landmark 0),
- +z from the wrist toward the fingers (toward the middle finger's MCP, landmark 9),
- +y toward the thumb/index side (toward the index MCP, landmark 5, orthogonalised),
- +x = y x z: out of the palm (the side the fingers curl to) for a right hand.

A left hand is mirrored (+y toward the little finger), so that x still points out
of the palm and z to the fingers: a left hand in its frame looks like a right
hand reflected in the x-z plane, which is how left robot hands are built
(example-robot-data's left Allegro is the right one with y negated).

The construction (wrist, index MCP and middle MCP) is the one of dex-retargeting's
``SingleHandDetector``; on the shared real sequence it reproduces the published
wrist-frame joints within 0.5 mm (``tests/test_hand_landmarks.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import TeledexError

#: MediaPipe hand landmark indices.
WRIST = 0
THUMB_CMC, THUMB_MCP, THUMB_IP, THUMB_TIP = 1, 2, 3, 4
INDEX_MCP, INDEX_PIP, INDEX_DIP, INDEX_TIP = 5, 6, 7, 8
MIDDLE_MCP, MIDDLE_PIP, MIDDLE_DIP, MIDDLE_TIP = 9, 10, 11, 12
RING_MCP, RING_PIP, RING_DIP, RING_TIP = 13, 14, 15, 16
PINKY_MCP, PINKY_PIP, PINKY_DIP, PINKY_TIP = 17, 18, 19, 20
FINGERTIPS = (THUMB_TIP, INDEX_TIP, MIDDLE_TIP, RING_TIP, PINKY_TIP)

HANDEDNESS = ("right", "left")

#: Landmarks spread over more than twice this are not a hand [m].
MAX_EXTENT = 1.0
#: Wrist -> middle MCP shorter than this, or index MCP that close to that line: degenerate [m].
MIN_PALM = 5e-3


class LandmarkError(TeledexError, ValueError):
    """Landmarks that cannot be a hand (wrong shape, non-finite, degenerate palm).

    Raised by the explicit conversion functions; the retargeter never raises it
    in its real-time path (it holds the previous joints instead).
    """


@dataclass(frozen=True)
class WristFrame:
    """The wrist frame of one detection, in the coordinates of the input landmarks.

    Attributes:
        origin: Wrist position (3,) [m], input coordinates.
        rotation: (3, 3) whose columns are the wrist frame's x, y, z axes in input
            coordinates (a proper rotation, det +1).
        handedness: "right" or "left".
    """

    origin: np.ndarray
    rotation: np.ndarray
    handedness: str

    def to_wrist(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) [m] in input coordinates -> wrist frame [m]."""
        return (np.asarray(points, dtype=float) - self.origin) @ self.rotation

    def from_wrist(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) [m] in the wrist frame -> input coordinates [m]."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.origin


def check_landmarks(landmarks: object, field: str = "landmarks") -> np.ndarray:
    """A (21, 3) float64 copy of ``landmarks``, or LandmarkError naming what is wrong.

    Raises:
        LandmarkError: wrong shape, non-finite values, or points spread over more than 2 m.
    """
    try:
        a = np.array(landmarks, dtype=float)
    except (TypeError, ValueError):
        raise LandmarkError(f"{field}: not numbers (allowed: a 21x3 array [m])") from None
    if a.shape != (21, 3):
        raise LandmarkError(f"{field}: shape {a.shape}, allowed: (21, 3) (MediaPipe hand landmarks [m])")
    lo, hi = a.min(axis=0), a.max(axis=0)  # NaN propagates into both
    span = hi - lo
    if not (np.isfinite(span).all() and np.isfinite(lo).all()):
        raise LandmarkError(f"{field}: non-finite values (allowed: finite coordinates [m])")
    if span.max() > 2 * MAX_EXTENT:
        raise LandmarkError(f"{field}: points {span.max():.2f} m apart (allowed: a hand, in metres: < {2 * MAX_EXTENT} m)")
    return a


def _check_handedness(handedness: str) -> str:
    if handedness not in HANDEDNESS:
        raise LandmarkError(f"handedness = {handedness!r} is invalid; allowed: \"right\" | \"left\"")
    return handedness


def wrist_frame(world_landmarks: np.ndarray, handedness: str = "right") -> WristFrame:
    """The MANO-convention wrist frame of one detection (see the module doc).

    Args:
        world_landmarks: (21, 3) [m], any right-handed axes (MediaPipe world landmarks:
            camera axes, hand-centred).
        handedness: Which hand the landmarks are: "right" or "left".

    Raises:
        LandmarkError: bad input or a degenerate palm (wrist, index and middle MCPs aligned).
    """
    _check_handedness(handedness)
    p = check_landmarks(world_landmarks, "world_landmarks")
    return _frame(p, handedness)


def _frame(p: np.ndarray, handedness: str) -> WristFrame:
    origin = p[WRIST].copy()
    z = p[MIDDLE_MCP] - origin  # wrist -> middle MCP
    nz = math.sqrt(z @ z)
    if not nz > MIN_PALM:
        raise LandmarkError(f"world_landmarks: wrist to middle MCP is {nz * 1e3:.1f} mm (allowed: > {MIN_PALM * 1e3:.0f} mm)")
    z = z / nz
    y = p[INDEX_MCP] - p[MIDDLE_MCP]
    y = y - (y @ z) * z
    ny = math.sqrt(y @ y)
    if not ny > MIN_PALM * 0.2:
        raise LandmarkError("world_landmarks: index MCP on the wrist-middle line (degenerate palm)")
    y = y / ny if handedness == "right" else -y / ny
    x = np.array([y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]])
    R = np.empty((3, 3))
    R[:, 0], R[:, 1], R[:, 2] = x, y, z
    return WristFrame(origin, R, handedness)


def landmarks_to_wrist(world_landmarks: np.ndarray, handedness: str = "right") -> np.ndarray:
    """World landmarks (21, 3) [m] -> the same points in the MANO wrist frame (21, 3) [m].

    The wrist lands at the origin, +z toward the fingers, +y toward the index
    (right hand; mirrored for a left hand), +x out of the palm.

    Raises:
        LandmarkError: bad input or a degenerate palm.
    """
    fr = wrist_frame(world_landmarks, handedness)
    return fr.to_wrist(world_landmarks)


def landmarks_to_wrist_sequence(world: np.ndarray, handedness: str = "right") -> np.ndarray:
    """(N, 21, 3) world landmarks -> (N, 21, 3) wrist-frame landmarks [m]; NaN rows where a frame is bad."""
    _check_handedness(handedness)
    world = np.asarray(world, dtype=float)
    if world.ndim != 3 or world.shape[1:] != (21, 3):
        raise LandmarkError(f"landmarks: shape {world.shape}, allowed: (N, 21, 3)")
    out = np.full(world.shape, np.nan)
    for i, p in enumerate(world):
        try:
            out[i] = _frame(check_landmarks(p), handedness).to_wrist(p)
        except LandmarkError:
            pass
    return out

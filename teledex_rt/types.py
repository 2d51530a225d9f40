"""The neutral types every stage passes around: a phone sample and a connection event.

Any room may import this module (it needs numpy only): the link makes these, the pipeline, the loop, the
recorder and the Zenoh consumer take them, so none of them needs to import the link to know its types.
``link.wire`` (the parser that makes a :class:`Sample`) and ``link.trace`` (the trace format that records
a :class:`LinkEvent`) re-export them under their old names.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_LANDMARKS = 21  #: MediaPipe hand landmarks per hand


def readonly(a: np.ndarray) -> np.ndarray:
    """Mark an array read-only (in place) and return it."""
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Sample:
    """One validated phone frame. Immutable: its arrays are read-only.

    Attributes:
        t: Arrival time [s] on the link's monotonic clock (seconds since the
            link started; trace time in replay).
        seq: Sequence number the server assigned (1, 2, ... over the link's life,
            counting accepted frames only).
        conn: Number of the connection that sent it (1 for the first phone
            connection, 2 after a reconnect, ...). A change means "re-anchor".
        rotation: Phone orientation, 3x3 rotation matrix (already transposed from
            the wire's columns), in the app's calibration frame.
        position: Phone position [m], shape (3,), in the app's calibration frame.
        toggle, button, button_secondary: The app's three inputs.
        finger_angles: Shape (5,) or None.
        landmarks: Normalized image landmarks, shape (21, 3), or None (no hand).
        world_landmarks: MediaPipe world landmarks [m], shape (21, 3), or None.
        landmarks_new: True when the landmarks differ from the previous frame's,
            i.e. this frame carries a fresh detection rather than a repeat.
        peer: "ip:port" of the sender.
    """

    t: float
    seq: int
    conn: int
    rotation: np.ndarray
    position: np.ndarray
    toggle: bool = False
    button: bool = False
    button_secondary: bool = False
    finger_angles: np.ndarray | None = None
    landmarks: np.ndarray | None = None
    world_landmarks: np.ndarray | None = None
    landmarks_new: bool = False
    peer: str = ""

    @property
    def has_hand(self) -> bool:
        """True when the frame carries a hand detection."""
        return self.landmarks is not None or self.world_landmarks is not None

    def pose(self) -> np.ndarray:
        """The phone pose as a new 4x4 homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.position
        return T


@dataclass(frozen=True)
class LinkEvent:
    """A connection event of the controlling phone.

    Attributes:
        t: Time [s] on the link clock.
        kind: ``"connect"`` or ``"disconnect"``.
        peer: ``"ip:port"`` of the phone.
        conn: Connection number (as in :attr:`Sample.conn`).
        code: WebSocket close code of a disconnect (None if unknown).
    """

    t: float
    kind: str
    peer: str
    conn: int
    code: int | None = None

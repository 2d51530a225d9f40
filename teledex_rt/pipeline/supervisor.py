"""The supervisor's states, hold reasons and its one transition table (:data:`TRANSITIONS`):
``Pipeline._go`` is the only place the state changes, and it refuses a transition the table lacks."""

from __future__ import annotations

import enum

FRAME_PERIOD = 1.0 / 60.0  #: [s] the app's pose rate (ARKit): a sample later than 1.5 of these is missed
TARGET_STEP = 0.01  #: [s] the target's velocity is mapped as the difference of two mapped poses this far apart


class Status(str, enum.Enum):
    IDLE = "idle"
    TRACKING = "tracking"
    HOLD = "hold"


class Reason(enum.StrEnum):
    """Why the supervisor is in its state (the tick's ``reason``). A :meth:`Pipeline.halt` carries the
    robot's own text instead (its fault, or "stopping")."""

    NONE = ""
    WAITING = "waiting for the phone"
    PHONE_DISCONNECTED = "phone disconnected"
    RESUMED = "resumed: press to move"
    DEADMAN_RELEASED = "deadman released"
    DISENGAGED = "disengaged"
    TRACKING_JUMP = "tracking jump"
    STALE = "stale stream"
    DISCONNECT = "disconnect"
    RECONNECT = "reconnect"


_HOLDS = frozenset({Reason.DEADMAN_RELEASED, Reason.DISENGAGED, Reason.TRACKING_JUMP, Reason.STALE, Reason.DISCONNECT,
                    Reason.RECONNECT})
HALT = "halt"  #: in TRANSITIONS: a halt's own text
#: every transition the supervisor makes, (from, to) -> the reasons it gives; nothing else happens
TRANSITIONS: dict[tuple[Status, Status], frozenset] = {
    (Status.IDLE, Status.IDLE): frozenset({Reason.PHONE_DISCONNECTED, Reason.RESUMED}),
    (Status.IDLE, Status.TRACKING): frozenset({Reason.NONE}),  # a press (an edge), the stream fresh
    (Status.HOLD, Status.TRACKING): frozenset({Reason.NONE}),  # a press after the hold
    (Status.TRACKING, Status.TRACKING): frozenset({Reason.NONE}),  # re-anchored (a restarted filter, a mode)
    (Status.TRACKING, Status.HOLD): _HOLDS | {HALT},
    (Status.HOLD, Status.HOLD): _HOLDS | {HALT},  # another reason while braking
    (Status.IDLE, Status.HOLD): frozenset({HALT}),
    (Status.HOLD, Status.IDLE): frozenset({Reason.DEADMAN_RELEASED, Reason.RESUMED}),  # at rest; after a halt
}

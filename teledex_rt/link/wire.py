"""The TeleDex app's wire format: one JSON text frame per ARKit frame.

Each frame is parsed into an immutable, validated :class:`Sample`, or dropped
whole with a :class:`DropReason`. The only partial drop is the hand: wrongly
shaped or absurd landmarks are removed from the sample and the pose is kept.

Wire facts (read from the app's public Swift source, see DESIGN.md):

- ``"rotation"``: 3x3 given as a list of COLUMNS, ``"position"``: [x, y, z] [m],
  both relative to the app's own calibration pose;
- ``"toggle"``, ``"button"``, ``"button_secondary"``: booleans;
- ``"finger_angles"``: optional list of 5 floats;
- ``"landmarks"`` (normalized image coordinates) and ``"world_landmarks"`` [m]:
  21x3 in MediaPipe hand order, about 20 Hz, repeated in every pose frame until
  the next detection, absent when no hand is seen.

No timestamp or sequence number is sent: the server stamps arrival time and
assigns the sequence number.
"""

from __future__ import annotations

import enum
import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError

log = logging.getLogger(__name__)

N_LANDMARKS = 21


class DropReason(str, enum.Enum):
    """Why a frame (or its hand part) was not taken."""

    NOT_JSON = "not_json"  #: not strict JSON (NaN/Infinity literals included)
    BINARY = "binary"  #: a binary frame; the app only sends text
    NOT_OBJECT = "not_object"  #: JSON, but not an object
    MISSING_FIELD = "missing_field"  #: "rotation" or "position" absent
    BAD_SHAPE = "bad_shape"  #: a field of the wrong type or shape
    NON_FINITE = "non_finite"  #: a number that is NaN, infinite or overflows float64
    NOT_ROTATION = "not_rotation"  #: "rotation" too far from a proper rotation
    POSITION_RANGE = "position_range"  #: "position" beyond WireLimits.max_radius
    BAD_LANDMARKS = "bad_landmarks"  #: hand part dropped, pose kept
    OVERSIZE = "oversize"  #: frame over WireLimits.max_frame_bytes; connection closed (1009)


@dataclass(frozen=True)
class WireLimits:
    """Validation limits, checked once at construction.

    Attributes:
        max_radius: Largest accepted ``|position|`` [m], in (0, 1000]. Default 10.
        rotation_tolerance: Largest accepted ``||R^T R - I||_F`` [-], in [0, 0.5].
            Smaller errors are repaired (projected onto the nearest rotation);
            larger ones drop the frame. Default 0.05.
        max_frame_bytes: Largest accepted frame [bytes], in [4096, 16 MiB].
            The app's frames are about 3 KB with a hand. Default 64 KiB.
        max_world_landmark: Largest accepted ``|coordinate|`` of a world landmark [m],
            in (0, 10]. Default 1 (a hand is about 0.2 m across).
        max_image_landmark: Largest accepted ``|coordinate|`` of a normalized image
            landmark [-], in (0, 100]. Default 10 (in-image values are in [0, 1]).
    """

    max_radius: float = 10.0
    rotation_tolerance: float = 0.05
    max_frame_bytes: int = 65536
    max_world_landmark: float = 1.0
    max_image_landmark: float = 10.0

    def __post_init__(self) -> None:
        _check_range("link.max_radius", self.max_radius, 0.0, 1000.0, lo_open=True)
        _check_range("link.rotation_tolerance", self.rotation_tolerance, 0.0, 0.5)
        _check_range("link.max_frame_bytes", self.max_frame_bytes, 4096, 16 * 1024 * 1024)
        _check_range("link.max_world_landmark", self.max_world_landmark, 0.0, 10.0, lo_open=True)
        _check_range("link.max_image_landmark", self.max_image_landmark, 0.0, 100.0, lo_open=True)


def _check_range(name: str, value: object, lo: float, hi: float, lo_open: bool = False) -> None:
    ok = (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and (value > lo if lo_open else value >= lo)
        and value <= hi
    )
    if not ok:
        raise ConfigError(name, value, f"a number in {'(' if lo_open else '['}{lo}, {hi}]")


def _readonly(a: np.ndarray) -> np.ndarray:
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
class ParseOutcome:
    """What :meth:`FrameParser.parse` made of one frame.

    Attributes:
        sample: The sample, or None when the frame was dropped.
        reason: Why the frame was dropped (None when taken).
        hand_dropped: Why the hand part was removed from a taken frame (or None).
        detail: A short human-readable explanation for the log.
        message: The decoded JSON value (None when the frame was not JSON).
    """

    sample: Sample | None
    reason: DropReason | None = None
    hand_dropped: DropReason | None = None
    detail: str = ""
    message: object = None


class _Reject(Exception):
    def __init__(self, reason: DropReason, detail: str):
        self.reason = reason
        self.detail = detail


def _reject_constant(name: str) -> float:
    # json.loads accepts NaN, Infinity and -Infinity by default; RFC 8259 does not.
    raise ValueError(f"{name} is not valid JSON")


_decoder = json.JSONDecoder(parse_constant=_reject_constant)


def decode_json(text: str) -> object:
    """Strict JSON decoding: NaN and Infinity literals are errors.

    Raises:
        ValueError: on anything that is not strict JSON (or nests too deeply).
    """
    try:
        return _decoder.decode(text)
    except RecursionError as exc:  # "[[[[...]]]]" nested deeper than Python's stack
        raise ValueError("JSON nested too deeply") from exc


def _is_number(v: object) -> bool:
    return (isinstance(v, float) or isinstance(v, int)) and not isinstance(v, bool)


def _matrix(value: object, rows: int, cols: int, name: str) -> np.ndarray:
    """A list of `rows` lists of `cols` JSON numbers -> float64 array, or _Reject."""
    if not isinstance(value, list) or len(value) != rows:
        raise _Reject(DropReason.BAD_SHAPE, f"{name} must be a list of {rows} lists of {cols} numbers")
    for row in value:
        if not isinstance(row, list) or len(row) != cols or not all(_is_number(v) for v in row):
            raise _Reject(DropReason.BAD_SHAPE, f"{name} must be a list of {rows} lists of {cols} numbers")
    try:
        a = np.array(value, dtype=np.float64)
    except OverflowError:  # a JSON integer beyond float64
        raise _Reject(DropReason.NON_FINITE, f"{name} has a number beyond float64") from None
    if not np.isfinite(a).all():  # 1e400 decodes to inf
        raise _Reject(DropReason.NON_FINITE, f"{name} has a non-finite number")
    return a


def _vector(value: object, n: int, name: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n or not all(_is_number(v) for v in value):
        raise _Reject(DropReason.BAD_SHAPE, f"{name} must be a list of {n} numbers")
    try:
        a = np.array(value, dtype=np.float64)
    except OverflowError:
        raise _Reject(DropReason.NON_FINITE, f"{name} has a number beyond float64") from None
    if not np.isfinite(a).all():
        raise _Reject(DropReason.NON_FINITE, f"{name} has a non-finite number")
    return a


def _flag(msg: dict, key: str) -> bool:
    v = msg.get(key, False)
    if v is None:
        return False
    if not isinstance(v, bool):
        raise _Reject(DropReason.BAD_SHAPE, f"{key} must be true or false")
    return v


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The proper rotation closest to M in the Frobenius norm (polar decomposition)."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:  # keep it proper; callers reject reflections before
        U[:, -1] = -U[:, -1]
        R = U @ Vt
    return R


class FrameParser:
    """Stateful parser of one link's frames (live or replayed).

    It assigns sequence numbers and remembers the previous frame's landmarks per
    connection to mark repeats. Live link and :func:`teledex_rt.read_trace` use
    the same parser, so a replay yields exactly the samples the live link did.
    Not thread-safe: one parser is fed from one thread.
    """

    def __init__(self, limits: WireLimits | None = None):
        self.limits = limits or WireLimits()
        self._seq = 0
        self._prev_conn = -1
        self._prev_landmarks: tuple[np.ndarray | None, np.ndarray | None] = (None, None)

    @property
    def last_seq(self) -> int:
        """Sequence number of the last accepted sample (0 before any)."""
        return self._seq

    def parse(self, text: str | bytes, t: float, conn: int, peer: str = "") -> ParseOutcome:
        """Parse one frame received at time ``t`` [s] on connection ``conn``. Never raises."""
        if isinstance(text, (bytes, bytearray, memoryview)):
            return ParseOutcome(None, DropReason.BINARY, detail="binary frame")
        if len(text) > self.limits.max_frame_bytes:
            return ParseOutcome(None, DropReason.OVERSIZE, detail=f"{len(text)} bytes")
        try:
            msg = decode_json(text)
        except ValueError as exc:
            return ParseOutcome(None, DropReason.NOT_JSON, detail=str(exc)[:120])
        return self.parse_message(msg, t, conn, peer)

    def parse_message(self, msg: object, t: float, conn: int, peer: str = "") -> ParseOutcome:
        """Validate an already decoded JSON value. Never raises."""
        if not isinstance(msg, dict):
            return ParseOutcome(None, DropReason.NOT_OBJECT, detail=type(msg).__name__, message=msg)
        try:
            return self._validate(msg, t, conn, peer)
        except _Reject as rej:
            return ParseOutcome(None, rej.reason, detail=rej.detail, message=msg)

    def _validate(self, msg: dict, t: float, conn: int, peer: str) -> ParseOutcome:
        lim = self.limits
        if "rotation" not in msg or "position" not in msg:
            missing = [k for k in ("rotation", "position") if k not in msg]
            raise _Reject(DropReason.MISSING_FIELD, "missing " + ", ".join(missing))
        cols = _matrix(msg["rotation"], 3, 3, "rotation")
        R = cols.T  # the app sends columns
        err = float(np.linalg.norm(R.T @ R - np.eye(3)))
        if err > lim.rotation_tolerance:
            raise _Reject(DropReason.NOT_ROTATION, f"||R^T R - I|| = {err:.3g} > {lim.rotation_tolerance}")
        if np.linalg.det(R) <= 0.0:
            raise _Reject(DropReason.NOT_ROTATION, "det(R) <= 0 (a reflection)")
        if err > 1e-12:
            R = nearest_rotation(R)
        else:
            R = np.ascontiguousarray(R)
        p = _vector(msg["position"], 3, "position")
        r = float(np.linalg.norm(p))
        if r > lim.max_radius:
            raise _Reject(DropReason.POSITION_RANGE, f"|position| = {r:.3g} m > {lim.max_radius} m")
        toggle = _flag(msg, "toggle")
        button = _flag(msg, "button")
        button2 = _flag(msg, "button_secondary")
        fa = msg.get("finger_angles")
        finger_angles = None if fa is None else _readonly(_vector(fa, 5, "finger_angles"))

        # The hand: a bad hand part is removed, the pose is kept.
        hand_dropped = None
        detail = ""
        try:
            lm = self._landmarks(msg, "landmarks", lim.max_image_landmark)
            wlm = self._landmarks(msg, "world_landmarks", lim.max_world_landmark)
        except _Reject as rej:
            lm = wlm = None
            hand_dropped, detail = DropReason.BAD_LANDMARKS, rej.detail

        if conn != self._prev_conn:
            self._prev_conn = conn
            self._prev_landmarks = (None, None)
        plm, pwlm = self._prev_landmarks
        new = (lm is not None or wlm is not None) and not (
            _same(lm, plm) and _same(wlm, pwlm)
        )
        self._prev_landmarks = (lm, wlm)

        self._seq += 1
        sample = Sample(
            t=t,
            seq=self._seq,
            conn=conn,
            rotation=_readonly(R),
            position=_readonly(p),
            toggle=toggle,
            button=button,
            button_secondary=button2,
            finger_angles=finger_angles,
            landmarks=lm,
            world_landmarks=wlm,
            landmarks_new=new,
            peer=peer,
        )
        return ParseOutcome(sample, None, hand_dropped, detail, msg)

    @staticmethod
    def _landmarks(msg: dict, key: str, bound: float) -> np.ndarray | None:
        v = msg.get(key)
        if v is None:
            return None
        a = _matrix(v, N_LANDMARKS, 3, key)
        if np.abs(a).max() > bound:
            raise _Reject(DropReason.BAD_LANDMARKS, f"{key} beyond +-{bound}")
        return _readonly(a)


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(a, b)


@dataclass
class DropCounter:
    """Thread-safe per-reason counters with a rate-limited log line per reason.

    Attributes:
        log_interval: Seconds [s] between two log lines of the same reason.
    """

    log_interval: float = 1.0
    _counts: dict[str, int] = field(default_factory=dict)
    _unlogged: dict[str, int] = field(default_factory=dict)
    _last_log: dict[str, float] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def count(self, reason: DropReason | str, detail: str = "", peer: str = "") -> None:
        key = reason.value if isinstance(reason, DropReason) else str(reason)
        now = time.monotonic()
        with self._lock:
            self._counts[key] = self._counts.get(key, 0) + 1
            self._unlogged[key] = self._unlogged.get(key, 0) + 1
            if now - self._last_log.get(key, -math.inf) < self.log_interval:
                return
            n = self._unlogged.pop(key)
            self._last_log[key] = now
        log.warning(
            "dropped %d frame%s (%s)%s%s",
            n,
            "" if n == 1 else "s",
            key,
            f" from {peer}" if peer else "",
            f": {detail}" if detail else "",
        )

    def snapshot(self) -> dict[str, int]:
        """Counts so far, by reason value (a copy)."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

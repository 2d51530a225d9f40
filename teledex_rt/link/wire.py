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
import re
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..config import check_number
from ..types import N_LANDMARKS, Sample, readonly as _readonly

log = logging.getLogger(__name__)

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
    OVER_RATE = "over_rate"  #: beyond the link's max_frame_rate: dropped before parsing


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
        check_number("link.max_radius", self.max_radius, 0.0, 1000.0, lo_open=True)
        check_number("link.rotation_tolerance", self.rotation_tolerance, 0.0, 0.5)
        check_number("link.max_frame_bytes", self.max_frame_bytes, 4096, 16 * 1024 * 1024)
        check_number("link.max_world_landmark", self.max_world_landmark, 0.0, 10.0, lo_open=True)
        check_number("link.max_image_landmark", self.max_image_landmark, 0.0, 100.0, lo_open=True)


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


#: The deepest nesting of arrays and objects accepted in a frame (the app's frames nest 3 deep). A fixed
#: limit, checked before decoding, so the live link, a capture and a replay decide alike (Python's own
#: limit depends on how deep the call stack already is: ~980 levels live were a RecursionError in the
#: trace writer, while a replay accepted what the live link had dropped).
MAX_NESTING = 100
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKETS = re.compile(r"[\[\]{}]")


def _nesting(text: str) -> int:
    """The deepest nesting of [] and {} in a JSON text (strings skipped)."""
    depth = deepest = 0
    for c in _BRACKETS.findall(_STRING.sub("", text)):
        if c in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
        else:
            depth -= 1
    return deepest


def decode_json(text: str, max_nesting: int = MAX_NESTING) -> object:
    """Strict JSON decoding: NaN and Infinity literals are errors, and so is nesting deeper than
    ``max_nesting`` (:data:`MAX_NESTING` for a frame; the text is scanned for it only where it holds that
    many brackets at all).

    Raises:
        ValueError: on anything that is not strict JSON (or nests too deeply).
    """
    if isinstance(text, str) and text.count("[") + text.count("{") > max_nesting and _nesting(text) > max_nesting:
        raise ValueError(f"JSON nested deeper than {max_nesting}")
    try:
        return _decoder.decode(text)
    except RecursionError as exc:  # not reached after the check above; kept as a guard
        raise ValueError("JSON nested too deeply") from exc


# json gives float or int for numbers; bool is not a number here (type(True) is bool, not int)
_NUMBER_TYPES = frozenset((float, int))

# The checks below work on Python floats, not numpy: a frame is ~100 numbers and
# numpy's per-call overhead (worse with cold caches between 60 Hz frames) would
# dominate. One np.array per field is built only once the field is valid.


def _floats(value: object, n: int, name: str) -> list[float]:
    """A list of n JSON numbers -> list of finite floats, or _Reject."""
    if type(value) is not list or len(value) != n or not {type(v) for v in value} <= _NUMBER_TYPES:
        raise _Reject(DropReason.BAD_SHAPE, f"{name} must be a list of {n} numbers")
    try:
        out = [float(v) for v in value]
    except OverflowError:  # a JSON integer beyond float64
        raise _Reject(DropReason.NON_FINITE, f"{name} has a number beyond float64") from None
    if not all(map(math.isfinite, out)):  # 1e400 decodes to inf
        raise _Reject(DropReason.NON_FINITE, f"{name} has a non-finite number")
    return out


def _rows(value: object, rows: int, cols: int, name: str) -> list[float]:
    """A list of `rows` lists of `cols` JSON numbers -> flat list of finite floats, or _Reject."""
    if type(value) is not list or len(value) != rows or not all(type(r) is list and len(r) == cols for r in value):
        raise _Reject(DropReason.BAD_SHAPE, f"{name} must be a list of {rows} lists of {cols} numbers")
    return _floats([v for r in value for v in r], rows * cols, name)


def _flag(msg: dict, key: str) -> bool:
    v = msg.get(key, False)
    if v is None:
        return False
    if not isinstance(v, bool):
        raise _Reject(DropReason.BAD_SHAPE, f"{key} must be true or false")
    return v


def _gram_error(c: list[list[float]]) -> float:
    """||C^T C - I||_F for the columns c[0..2] (equal to ||R^T R - I||_F, R = columns)."""
    e = 0.0
    for j in range(3):
        for k in range(3):
            g = c[j][0] * c[k][0] + c[j][1] * c[k][1] + c[j][2] * c[k][2] - (1.0 if j == k else 0.0)
            e += g * g
    return math.sqrt(e)


def _newton_schulz(c: list[list[float]]) -> list[list[float]]:
    """One polar (Newton-Schulz) step on the columns c: C <- C (3I - C^T C) / 2.
    Quadratic convergence: an error of 1e-7 (float32 from the app) becomes ~1e-14."""
    (a0, a1, a2), (b0, b1, b2), (d0, d1, d2) = c
    gaa = a0 * a0 + a1 * a1 + a2 * a2
    gbb = b0 * b0 + b1 * b1 + b2 * b2
    gdd = d0 * d0 + d1 * d1 + d2 * d2
    gab = a0 * b0 + a1 * b1 + a2 * b2
    gad = a0 * d0 + a1 * d1 + a2 * d2
    gbd = b0 * d0 + b1 * d1 + b2 * d2
    # M = 1.5 I - 0.5 G (symmetric); new column k = sum_j c_j M[j][k]
    maa, mbb, mdd = 1.5 - 0.5 * gaa, 1.5 - 0.5 * gbb, 1.5 - 0.5 * gdd
    mab, mad, mbd = -0.5 * gab, -0.5 * gad, -0.5 * gbd
    return [
        [a0 * maa + b0 * mab + d0 * mad, a1 * maa + b1 * mab + d1 * mad, a2 * maa + b2 * mab + d2 * mad],
        [a0 * mab + b0 * mbb + d0 * mbd, a1 * mab + b1 * mbb + d1 * mbd, a2 * mab + b2 * mbb + d2 * mbd],
        [a0 * mad + b0 * mbd + d0 * mdd, a1 * mad + b1 * mbd + d1 * mdd, a2 * mad + b2 * mbd + d2 * mdd],
    ]


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The proper rotation closest to M in the Frobenius norm (polar decomposition by SVD)."""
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
        self._prev_landmarks: tuple[object, object] = (None, None)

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
        flat = _rows(msg["rotation"], 3, 3, "rotation")
        cols = [flat[0:3], flat[3:6], flat[6:9]]  # the app sends columns
        err = _gram_error(cols)
        if not err <= lim.rotation_tolerance:
            raise _Reject(DropReason.NOT_ROTATION, f"||R^T R - I|| = {err:.3g} > {lim.rotation_tolerance}")
        c0, c1, c2 = cols
        det = (c0[0] * (c1[1] * c2[2] - c1[2] * c2[1]) - c1[0] * (c0[1] * c2[2] - c0[2] * c2[1])
               + c2[0] * (c0[1] * c1[2] - c0[2] * c1[1]))
        if det <= 0.0:
            raise _Reject(DropReason.NOT_ROTATION, "det(R) <= 0 (a reflection)")
        if err > 1e-4:  # a visibly non-orthonormal matrix: exact polar decomposition
            R = nearest_rotation(np.array(cols).T)
        else:  # the usual float32 rounding: two Newton-Schulz steps reach machine precision
            if err > 1e-15:
                cols = _newton_schulz(_newton_schulz(cols))
            R = np.array(cols).T
        R = np.ascontiguousarray(R)
        pl = _floats(msg["position"], 3, "position")
        r = math.hypot(*pl)
        if r > lim.max_radius:
            raise _Reject(DropReason.POSITION_RANGE, f"|position| = {r:.3g} m > {lim.max_radius} m")
        toggle = _flag(msg, "toggle")
        button = _flag(msg, "button")
        button2 = _flag(msg, "button_secondary")
        fa = msg.get("finger_angles")
        finger_angles = None if fa is None else _readonly(np.array(_floats(fa, 5, "finger_angles")))

        # The hand: a bad hand part is removed, the pose is kept.
        hand_dropped = None
        detail = ""
        raw_lm, raw_wlm = msg.get("landmarks"), msg.get("world_landmarks")
        try:
            lm = self._landmarks(raw_lm, "landmarks", lim.max_image_landmark)
            wlm = self._landmarks(raw_wlm, "world_landmarks", lim.max_world_landmark)
        except _Reject as rej:
            lm = wlm = None
            raw_lm = raw_wlm = None
            hand_dropped, detail = DropReason.BAD_LANDMARKS, rej.detail

        if conn != self._prev_conn:
            self._prev_conn = conn
            self._prev_landmarks = (None, None)
        # the app repeats the last detection verbatim: compare the decoded lists
        new = (lm is not None or wlm is not None) and self._prev_landmarks != (raw_lm, raw_wlm)
        self._prev_landmarks = (raw_lm, raw_wlm)

        self._seq += 1
        sample = Sample(
            t=t,
            seq=self._seq,
            conn=conn,
            rotation=_readonly(R),
            position=_readonly(np.array(pl)),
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
    def _landmarks(value: object, key: str, bound: float) -> np.ndarray | None:
        if value is None:
            return None
        flat = _rows(value, N_LANDMARKS, 3, key)
        if max(map(abs, flat)) > bound:
            raise _Reject(DropReason.BAD_LANDMARKS, f"{key} beyond +-{bound}")
        return _readonly(np.array(flat).reshape(N_LANDMARKS, 3))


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

"""Capture and replay of the raw phone stream (the trace format).

A trace is a JSON-lines file, one event a line, ``t`` in monotonic seconds
since the link started:

- ``{"t": 1.234, "msg": {...}}`` a frame as received, decoded (strict JSON);
- ``{"t": 1.234, "raw": "...", "truncated": false}`` a frame that was not strict
  JSON (or held a number beyond float64), kept as text, cut at 4096 characters;
- ``{"t": 1.234, "binary": 17}`` a binary frame of 17 bytes (contents not kept);
- ``{"t": 1.234, "skipped": "over_rate"}`` a frame the link dropped unread (beyond its
  ``max_frame_rate``: a flood);
- ``{"t": 0.5, "event": "connect", "peer": "ip:port"}`` and
  ``{"t": 9.8, "event": "disconnect", "peer": "ip:port", "code": 1000}``.

:func:`read_trace` feeds the frames through the same :class:`FrameParser` the
live link uses, so it yields the very samples the live link produced.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
from typing import IO, Iterable, Iterator

from ..errors import TraceError
from ..types import LinkEvent, Sample  # noqa: F401  (LinkEvent re-exported)
from .wire import MAX_NESTING, DropCounter, DropReason, FrameParser, WireLimits, decode_json

log = logging.getLogger(__name__)

RAW_KEEP = 4096  #: characters of a non-JSON frame kept in a trace


def frame_line(t: float, text: str | bytes, message: object) -> dict:
    """The trace line of one received frame at t [s] (``message``: its decoded JSON or None): the one
    definition, used by :class:`TraceWriter`, the recorder's session log and the Zenoh publisher."""
    if isinstance(text, (bytes, bytearray, memoryview)):
        return {"t": t, "binary": len(text)}
    if message is not None:
        try:
            json.dumps(message, allow_nan=False)
            return {"t": t, "msg": message}
        except (ValueError, RecursionError):  # holds inf (e.g. 1e400), or nests too deep: keep the text
            pass
    return {"t": t, "raw": text[:RAW_KEEP], "truncated": len(text) > RAW_KEEP}


def event_line(t: float, kind: str, peer: str, code: int | None = None) -> dict:
    """The trace line of a connect / disconnect at t [s] (``code``: the close code, disconnects only)."""
    obj: dict = {"t": t, "event": kind, "peer": peer}
    if code is not None:
        obj["code"] = code
    return obj


def line_text(obj: dict) -> str:
    """A trace line's JSON text (compact, strict: no NaN)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


class TraceWriter:
    """Writes trace lines; each line is flushed, so a killed process loses at most one.

    The file is created new (exclusively, ``O_EXCL``: race-free): an existing file is never truncated or
    appended to. Only ``reopen=True`` appends, for the writer's own owner reopening a trace it created
    itself (a :class:`~teledex_rt.link.server.LinkServer` started again: its clock runs on, so the lines
    stay in time order and the next connect starts a new connection, as a reconnect does).

    Thread-safe. Use as a context manager or call :meth:`close`.

    Raises:
        TraceError: the file exists (``reopen=False``), or cannot be created.
    """

    def __init__(self, path: str | os.PathLike, reopen: bool = False):
        self.path = os.fspath(path)
        self.created = not reopen  #: this writer made the file (so it may remove it again if left empty)
        try:
            self._f: IO[str] | None = open(self.path, "a" if reopen else "x", encoding="utf-8", buffering=1)
        except FileExistsError:
            raise TraceError(f"capture file (--capture) {self.path!r} exists: a trace is never overwritten or "
                             "appended to; choose a new file") from None
        except OSError as exc:
            raise TraceError(f"cannot open capture file {self.path!r} for writing: {exc}") from exc
        self._lock = threading.Lock()
        self.lines = 0

    def _write(self, obj: dict) -> None:
        line = line_text(obj)
        with self._lock:
            if self._f is None:
                return
            self._f.write(line + "\n")
            self.lines += 1

    def frame(self, t: float, text: str | bytes, message: object) -> None:
        """Record one received frame; ``message`` is its decoded JSON or None."""
        self._write(frame_line(t, text, message))

    def skipped(self, t: float, reason: str) -> None:
        """Record a frame the link dropped unread (``reason``: ``over_rate``)."""
        self._write({"t": t, "skipped": reason})

    def event(self, t: float, kind: str, peer: str, code: int | None = None) -> None:
        self._write(event_line(t, kind, peer, code))

    def close(self, discard_empty: bool = False) -> None:
        """Close the file (idempotent); ``discard_empty``: also remove it when this writer created it and
        wrote no line (a start that failed leaves nothing behind)."""
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None
                if discard_empty and self.created and self.lines == 0:
                    try:
                        if os.path.getsize(self.path) == 0:
                            os.unlink(self.path)
                    except OSError:
                        pass

    def __enter__(self) -> "TraceWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: [s] the largest trace time accepted (~115 days of server uptime): beyond it a file is corrupt, and
#: ticks of 1 ms would lose their precision against the time itself
MAX_TRACE_TIME = 1e7
#: [s] a line stamped this much earlier than the line before is taken as simultaneous (stamps of two
#: threads of the writer); more is an error
TIME_TOLERANCE = 1e-3


def checked_time(path: str, line: int, t, t_prev: float) -> float:
    """A trace line's time [s], checked: in [0, MAX_TRACE_TIME] and not more than TIME_TOLERANCE before
    ``t_prev`` (the line before); a hair earlier is returned as ``t_prev``. Raises TraceError naming the
    file, the line, the value and what is allowed."""
    v = float(t)
    if not (math.isfinite(v) and 0.0 <= v <= MAX_TRACE_TIME):
        raise TraceError(f"{path}:{line}: time t = {t!r} s; allowed: a number in [0, {MAX_TRACE_TIME:g}] "
                         f"(seconds since the server started)")
    if v < t_prev:
        if v < t_prev - TIME_TOLERANCE:
            raise TraceError(f"{path}:{line}: time t = {v!r} s goes back {t_prev - v:.6g} s from the line before; "
                             f"allowed: not earlier than {t_prev!r} - {TIME_TOLERANCE:g} s (lines in arrival order)")
        return t_prev  # a stamp a hair earlier than the line before: taken as simultaneous
    return v


class TraceReader:
    """Iterates a trace file's samples (and, with ``events=True``, its LinkEvents).

    Attributes:
        drops: Frames dropped while reading, per reason, exactly as the live link counted.
    """

    def __init__(self, path: str | os.PathLike, limits: WireLimits | None = None, events: bool = False):
        self.path = os.fspath(path)
        if not os.path.isfile(self.path):
            raise TraceError(f"trace file {self.path!r} does not exist")
        self.limits = limits or WireLimits()
        self.events = events
        self.drops = DropCounter(log_interval=float("inf"))

    def __iter__(self) -> Iterator[Sample | LinkEvent]:
        self.drops = DropCounter(log_interval=float("inf"))
        for item in line_items(read_trace_objects(self.path), self.limits, self.drops):
            if item is None or (isinstance(item, LinkEvent) and not self.events):
                continue
            yield item


def read_trace_objects(path: str | os.PathLike) -> list[dict]:
    """Every line of a trace file, decoded and checked: the one reading of the file, for
    :class:`TraceReader` and the recorder's ``--from-trace``. Each line is an object with a time ``t``
    (:func:`checked_time`) and one of msg, raw, binary, skipped, event; a cut-off last line (a killed
    writer) is ignored with a warning; anything else raises TraceError naming the file and the line."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.readlines()
    except UnicodeDecodeError:
        raise TraceError(f"{path} is not a trace: not UTF-8 text (a trace is JSON lines from "
                         "`teledex-rt serve --capture`)") from None
    except OSError as exc:
        raise TraceError(f"cannot read trace {path}: {exc.strerror}") from None
    t_prev = -math.inf
    objs: list[dict] = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            obj = decode_json(line, MAX_NESTING + 1)  # a frame's object, one level into the line
            if not isinstance(obj, dict) or not isinstance(obj.get("t"), (int, float)):
                raise ValueError("not a trace event (an object with a numeric 't')")
        except ValueError as exc:
            if not objs:
                raise TraceError(f"{path} is not a trace: line {i} is not a trace line ({exc}); a trace is "
                                 "JSON lines from `teledex-rt serve --capture`") from None
            if i == len(lines) and not line.endswith("\n"):
                log.warning("%s: ignoring a truncated last line %d", path, i)
                break
            raise TraceError(f"{path}:{i}: {exc}") from None
        obj["t"] = t_prev = checked_time(path, i, obj["t"], t_prev)
        if not any(k in obj for k in ("event", "msg", "raw", "binary", "skipped")):
            raise TraceError(f"{path}:{i}: a trace line needs one of msg, raw, binary, skipped, event")
        objs.append(obj)
    return objs


class LineReader:
    """The one reading of trace lines, one line at a time: for each line object
    (``{"t", "msg" | "raw" | "binary" | "event"}``, in order), the item the live link produced from it: a
    :class:`Sample`, a :class:`LinkEvent` (connect/disconnect), or None (a frame the link dropped, counted
    in ``drops``; another event). The same parser and connection numbering as the link, so the samples are
    the very ones it made. Used by :func:`read_trace`, the recorder's session log and the Zenoh consumer.

    Attributes:
        conn, peer: The connection number and phone of the last connect line.
    """

    def __init__(self, limits: WireLimits | None = None, drops: DropCounter | None = None):
        self.parser = FrameParser(limits or WireLimits())
        self.drops = drops if drops is not None else DropCounter(log_interval=float("inf"))
        self.conn, self.peer = 0, ""

    def item(self, obj: dict) -> Sample | LinkEvent | None:
        t = float(obj["t"])
        if "event" in obj:
            kind = obj["event"]
            if kind == "connect":
                self.conn += 1
                self.peer = str(obj.get("peer", ""))
            if kind not in ("connect", "disconnect"):
                return None
            code = obj.get("code")
            return LinkEvent(t, kind, str(obj.get("peer", self.peer)), self.conn,
                             code if isinstance(code, int) and not isinstance(code, bool) else None)
        if "skipped" in obj:  # dropped unread by the live link (a flood): nothing parsed, nothing changes
            self.drops.count(DropReason.OVER_RATE)
            return None
        if "msg" in obj:
            out = self.parser.parse_message(obj["msg"], t, self.conn, self.peer)
        elif "raw" in obj and not obj.get("truncated"):
            out = self.parser.parse(str(obj["raw"]), t, self.conn, self.peer)
        else:
            self.drops.count(DropReason.NOT_JSON if "raw" in obj else DropReason.BINARY)
            return None
        if out.sample is None:
            self.drops.count(out.reason, out.detail)
        elif out.hand_dropped is not None:
            self.drops.count(out.hand_dropped, out.detail)
        return out.sample


def line_items(objs: Iterable[dict], limits: WireLimits | None = None,
               drops: DropCounter | None = None) -> Iterator[Sample | LinkEvent | None]:
    """:meth:`LineReader.item` of each line object, in order (lazily)."""
    reader = LineReader(limits, drops)
    return (reader.item(obj) for obj in objs)


def read_trace(path: str | os.PathLike, limits: WireLimits | None = None, events: bool = False) -> TraceReader:
    """Samples of a trace file, exactly as the live link produced them.

    Args:
        path: A trace written by ``teledex-rt serve --capture`` (or by
            :class:`TraceWriter`).
        limits: The validation limits the live link used (default: the defaults).
        events: Also yield :class:`LinkEvent` (connect/disconnect) in order.

    Returns:
        An iterable; iterate it again to replay again. Its ``drops`` counts what was dropped.

    Raises:
        TraceError: the file is missing, a line (other than a cut-off last one) is not
            a trace event, or its time is not in [0, MAX_TRACE_TIME] s or goes back more
            than TIME_TOLERANCE from the line before (a hair earlier is taken as the same time).
    """
    return TraceReader(path, limits, events)

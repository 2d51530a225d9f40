"""A scripted phone: a real WebSocket client that speaks exactly like the TeleDex app.

Used by the tests, the examples, the demo and the benchmarks in place of an
iPhone. It builds frames the way the app does (rotation as a list of columns)
and records what the server sends back (vibrations, close code and reason).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any, Iterable, Sequence

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from .wire import decode_json

log = logging.getLogger(__name__)


def app_frame(
    rotation: Any = None,
    position: Sequence[float] = (0.0, 0.0, 0.0),
    *,
    toggle: bool = False,
    button: bool = False,
    button_secondary: bool = False,
    landmarks: Any = None,
    world_landmarks: Any = None,
    finger_angles: Sequence[float] | None = None,
) -> dict:
    """One frame as the app sends it. ``rotation`` is a 3x3 matrix (sent as columns)."""
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    msg: dict[str, Any] = {
        "rotation": R.T.tolist(),  # the app sends columns
        "position": [float(v) for v in position],
        "toggle": bool(toggle),
        "button": bool(button),
        "button_secondary": bool(button_secondary),
    }
    if finger_angles is not None:
        msg["finger_angles"] = [float(v) for v in finger_angles]
    if landmarks is not None:
        msg["landmarks"] = np.asarray(landmarks, dtype=float).tolist()
    if world_landmarks is not None:
        msg["world_landmarks"] = np.asarray(world_landmarks, dtype=float).tolist()
    return msg


class ScriptedPhone:
    """A WebSocket client on ``ws://host:port/`` that behaves like the app.

    Args:
        url: Server URL, e.g. ``"ws://127.0.0.1:8888/"``.
        origin: Send this Origin header (the app sends none; a browser does).
        open_timeout: Seconds [s] to wait for the handshake.

    Attributes:
        received: Decoded JSON objects the server sent (vibrations), in order.
        close_code, close_reason: How the server closed the connection (None while open).
    """

    def __init__(self, url: str, origin: str | None = None, open_timeout: float = 5.0):
        self.url = url
        self._origin = origin
        self._open_timeout = open_timeout
        self._ws: ClientConnection | None = None
        self._rx: threading.Thread | None = None
        self._cond = threading.Condition()
        self.received: list[Any] = []
        self.close_code: int | None = None
        self.close_reason: str | None = None

    def connect(self) -> "ScriptedPhone":
        self._cm = connect(
            self.url, proxy=None, origin=self._origin, open_timeout=self._open_timeout,
            compression=None, max_size=2**24,
        )
        self._ws = self._cm.__enter__()  # websockets >= 17 wants connect() entered as a context
        self._rx = threading.Thread(target=self._receive, name="scripted-phone-rx", daemon=True)
        self._rx.start()
        return self

    def _receive(self) -> None:
        ws = self._ws
        assert ws is not None
        try:
            for message in ws:
                try:
                    obj = decode_json(message) if isinstance(message, str) else {"binary": len(message)}
                except ValueError:
                    obj = {"raw": message}
                with self._cond:
                    self.received.append(obj)
                    self._cond.notify_all()
        except ConnectionClosed:
            pass
        finally:
            with self._cond:
                rcvd = ws.protocol.close_rcvd
                self.close_code = rcvd.code if rcvd is not None else 1006
                self.close_reason = rcvd.reason if rcvd is not None else ""
                self._cond.notify_all()

    @property
    def closed(self) -> bool:
        with self._cond:
            return self.close_code is not None

    def wait_closed(self, timeout: float = 2.0) -> bool:
        """Wait until the server closed the connection; True if it did."""
        with self._cond:
            return self._cond.wait_for(lambda: self.close_code is not None, timeout)

    def wait_received(self, n: int = 1, timeout: float = 2.0) -> list[Any]:
        """Wait until at least ``n`` server messages arrived; return them all."""
        with self._cond:
            self._cond.wait_for(lambda: len(self.received) >= n, timeout)
            return list(self.received)

    def send(self, frame: dict | str | bytes) -> bool:
        """Send one frame (a dict is JSON-encoded as the app does). False once closed."""
        assert self._ws is not None, "connect() first"
        text = frame if isinstance(frame, (str, bytes)) else json.dumps(frame)
        try:
            self._ws.send(text)
            return True
        except ConnectionClosed:
            return False

    def play(self, frames: Iterable[dict | str], rate: float = 60.0, sent_at: list[float] | None = None) -> int:
        """Send frames at ``rate`` [Hz] on a steady schedule; returns how many were sent.

        ``sent_at``, if given, receives each frame's ``time.monotonic()`` just before its send [s].
        """
        period = 1.0 / rate
        t0 = time.perf_counter()
        n = 0
        for i, frame in enumerate(frames):
            delay = t0 + i * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            if sent_at is not None:
                sent_at.append(time.monotonic())
            if not self.send(frame):
                break
            n += 1
        return n

    def close(self) -> None:
        if self._ws is not None:
            self._cm.__exit__(None, None, None)
        if self._rx is not None:
            self._rx.join(2.0)

    def __enter__(self) -> "ScriptedPhone":
        return self if self._ws is not None else self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()


def play_trace(path: str, url: str, speed: float = 1.0, stop: threading.Event | None = None) -> int:
    """Replay a trace's frames over a real socket with their original timing.

    Connect/disconnect events of the trace become real (re)connections. Frames
    are sent as recorded (``msg`` re-encoded, ``raw`` text as is).

    Args:
        path: Trace file.
        url: Server URL.
        speed: Time scale (2.0 plays twice as fast), in (0, 100].
        stop: Set it to end early.

    Returns:
        Frames sent.
    """
    if not 0 < speed <= 100:
        raise ValueError(f"speed = {speed!r} is invalid; allowed: (0, 100]")
    with open(path, encoding="utf-8") as f:
        events = [decode_json(line) for line in f if line.strip()]
    phone: ScriptedPhone | None = None
    sent = 0
    t0 = time.perf_counter()
    t_first = events[0]["t"] if events else 0.0
    try:
        for ev in events:
            if stop is not None and stop.is_set():
                break
            delay = t0 + (ev["t"] - t_first) / speed - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            kind = ev.get("event")
            if kind == "connect":
                if phone is not None:
                    phone.close()
                phone = ScriptedPhone(url).connect()
            elif kind == "disconnect":
                if phone is not None:
                    phone.close()
                    phone = None
            elif phone is not None:
                if "msg" in ev:
                    phone.send(json.dumps(ev["msg"]))
                elif "raw" in ev:
                    phone.send(ev["raw"])
                elif "binary" in ev:
                    phone.send(b"\0" * int(ev["binary"]))
                sent += 1
    finally:
        if phone is not None:
            phone.close()
    return sent

"""The `teledex` package's API on top of the hardened link.

A script written for ``teledex`` runs after one changed import::

    import teledex_rt as teledex

    session = teledex.Session()
    session.start()
    data = session.get_latest_data()

Differences, all on the safe side (see docs/teledex-compat.md):

- a busy port raises :class:`PortInUseError` naming the holder; nobody is killed
  (``next_free_port=True`` takes the next free port instead);
- malformed frames are dropped and counted, never crash the connection;
- a second phone is refused while one is in control;
- ``get_latest_data()`` returns a consistent copy, with ``"stale"``, ``"age"``,
  ``"t"`` and ``"seq"`` added; stale data is flagged, never presented as current;
- handlers and callbacks run on one dispatch thread, latest-wins: a slow handler
  skips frames instead of stalling the link or queueing them up.
"""

from __future__ import annotations

import collections
import logging
import sys
import threading
from typing import Any, Callable, TextIO

import numpy as np

from .errors import ConfigError
from .link.net import pairing_address, qr_text
from .link.server import LinkConfig, LinkListener, LinkServer, LinkStatus
from .link.wire import WireLimits
from .types import Sample

log = logging.getLogger(__name__)

# The `teledex` package's phone -> hand transform: 180 deg about z, offset along the phone's z.
_RZ180 = np.diag([-1.0, -1.0, 1.0])

DATA_KEYS = (
    "rotation",
    "position",
    "finger_angles",
    "button",
    "toggle",
    "position_hand",
    "rotation_hand",
    "landmarks",
    "world_landmarks",
)


class _Dispatch(LinkListener):
    """Moves link events to the session's dispatch thread, coalescing samples (latest wins)."""

    def __init__(self, session: "Session"):
        self.session = session
        self.cond = threading.Condition()
        self.events: collections.deque[tuple[str, Any]] = collections.deque()
        self.closed = False

    def _push(self, kind: str, arg: Any) -> None:
        with self.cond:
            if kind == "sample" and self.events and self.events[-1][0] == "sample":
                self.events[-1] = (kind, arg)  # latest wins
            else:
                self.events.append((kind, arg))
            self.cond.notify()

    def on_sample(self, sample: Sample) -> None:
        if self.session._accept(sample):
            self._push("sample", sample)

    def on_connect(self, peer: str, conn: int) -> None:
        self._push("connect", peer)

    def on_disconnect(self, peer: str, conn: int, code: int | None) -> None:
        self._push("disconnect", peer)

    def on_stale(self, age: float) -> None:
        self._push("stale", age)

    def run(self) -> None:
        while True:
            with self.cond:
                self.cond.wait_for(lambda: self.events or self.closed)
                if self.closed and not self.events:
                    return
                kind, arg = self.events.popleft()
            self.session._deliver(kind, arg)

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()


class Session:
    """A connector receiving the TeleDex app's pose, buttons and hand landmarks.

    Args:
        port: TCP port to listen on (default 8888, as the app's QR expects).
        debug: Log every frame at DEBUG level (through ``logging``).
        show_qr: Write the pairing QR code ("IP:PORT") to ``out`` on start.
        hand_offset: Distance [m] along the phone's local z axis from the phone
            to the hand, for ``position_hand``/``rotation_hand`` (``teledex``'s 0.26).
        host: Bind address (default every IPv4 interface).
        stale_after: Gap [s] after which data is flagged stale (default 0.2).
        second_phone: "refuse" (default) or "observe"; a second phone never steers.
        allow: Client addresses/networks allowed to connect (default any).
        next_free_port: Take the next free port when ``port`` is busy.
        capture: Write the raw stream to this trace file.
        limits: Frame validation limits.
        out: Where the QR code is written (default ``sys.stdout``).
    """

    def __init__(
        self,
        port: int = 8888,
        debug: bool = False,
        show_qr: bool = True,
        hand_offset: float = 0.26,
        *,
        host: str = "0.0.0.0",
        stale_after: float = 0.2,
        second_phone: str = "refuse",
        allow: tuple[str, ...] = (),
        next_free_port: bool = False,
        capture: str | None = None,
        limits: WireLimits | None = None,
        out: TextIO | None = None,
    ):
        if not isinstance(hand_offset, (int, float)) or not np.isfinite(hand_offset) or abs(hand_offset) > 2.0:
            raise ConfigError("hand_offset", hand_offset, "a distance in [-2, 2] m")
        self.config = LinkConfig(
            host=host,
            port=port,
            stale_after=stale_after,
            second_phone=second_phone,
            allow=allow,
            next_free_port=next_free_port,
            capture=capture,
            limits=limits or WireLimits(),
        )
        self.port = port
        self.debug = debug
        self.show_qr = show_qr
        self.hand_offset = float(hand_offset)
        self.ip_address = pairing_address(host, port).text.rsplit(":", 1)[0]
        self._out = out
        self._lock = threading.Lock()
        self._sample: Sample | None = None
        self._reset = np.zeros(3)
        self._limits: np.ndarray | None = None
        self._paused = False
        self._handlers: list[Any] = []
        self._on_update: list[Callable] = []
        self._on_connect: list[Callable] = []
        self._on_disconnect: list[Callable] = []
        self._on_stale: list[Callable] = []
        self.link = LinkServer(self.config)
        self._dispatch: _Dispatch | None = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ registration
    def add_handler(self, handler: Any) -> Any:
        """Add an object with ``update(session, data) -> bool`` (True: vibrate briefly)."""
        if not callable(getattr(handler, "update", None)):
            raise ConfigError("handler", handler, "an object with an update(session, data) method")
        self._handlers.append(handler)
        return handler

    def on_update(self, callback: Callable) -> Callable:
        """Call ``callback(session, data)`` on new data (usable as a decorator)."""
        self._on_update.append(callback)
        return callback

    def on_connect(self, callback: Callable) -> Callable:
        """Call ``callback(session)`` when a phone takes control."""
        self._on_connect.append(callback)
        return callback

    def on_disconnect(self, callback: Callable) -> Callable:
        """Call ``callback(session)`` when the controlling phone goes away."""
        self._on_disconnect.append(callback)
        return callback

    def on_stale(self, callback: Callable) -> Callable:
        """Call ``callback(session)`` when the stream goes stale (teledex-rt addition)."""
        self._on_stale.append(callback)
        return callback

    # ------------------------------------------------------------ lifecycle
    def start(self) -> int:
        """Start listening (returns once bound) and return the port.

        Raises:
            PortInUseError: the port is busy (see ``next_free_port``).
        """
        self._dispatch = _Dispatch(self)
        self.link = LinkServer(self.config)
        self.link.add_listener(self._dispatch)
        self.port = self.link.start()
        self._thread = threading.Thread(target=self._dispatch.run, name="teledex-dispatch", daemon=True)
        self._thread.start()
        addr = pairing_address(self.config.host, self.port)
        self.ip_address = addr.text.rsplit(":", 1)[0]
        log.info("session listening; connect the app to %s", addr.text)
        if self.show_qr:
            if addr.warning:
                log.warning("%s", addr.warning)
            out = self._out or sys.stdout
            out.write(pairing_text(addr))
            out.flush()
        return self.port

    def stop(self, timeout: float = 3.0) -> None:
        """Close the connection, free the port and join the threads. Idempotent."""
        self.link.stop(timeout)
        if self._dispatch is not None:
            self._dispatch.close()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self) -> "Session":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------ controls
    def pause_updates(self) -> None:
        """Ignore incoming frames until :meth:`resume_updates`."""
        with self._lock:
            self._paused = True

    def resume_updates(self) -> None:
        with self._lock:
            self._paused = False

    def reset_position(self) -> None:
        """Make the current phone position the origin of ``position``."""
        with self._lock:
            if self._sample is not None:
                self._reset = np.array(self._sample.position)
                log.debug("position reset to %s", self._reset)

    def add_position_limit(self, position_limits: Any) -> None:
        """Clip ``position`` to ``[[xmin, xmax], [ymin, ymax], [zmin, zmax]]`` [m]."""
        try:
            lim = np.array(position_limits, dtype=float)
        except (TypeError, ValueError):
            lim = None
        if lim is None or lim.shape != (3, 2) or not np.isfinite(lim).all() or (lim[:, 0] > lim[:, 1]).any():
            raise ConfigError(
                "position_limits", position_limits, "a 3x2 array of finite [min, max] [m] with min <= max"
            )
        with self._lock:
            self._limits = lim

    def vibrate(self, duration: float = 0.1, intensity: float = 1.0, sharpness: float = 1.0) -> bool:
        """Vibrate the phone: duration [s] in [0, 5], intensity and sharpness in [0, 1].

        Returns False when no phone is connected.
        """
        return self.link.vibrate(duration, intensity, sharpness)

    # ------------------------------------------------------------ reading
    def status(self) -> LinkStatus:
        """The link's status (peer, fps, age, drops, hand)."""
        return self.link.status()

    def get_latest_data(self) -> dict[str, Any]:
        """A consistent copy of the latest data, in ``teledex``'s keys and shapes.

        Keys: rotation (3, 3), position (3,) [m], finger_angles, button, toggle,
        position_hand (3,) [m], rotation_hand (9,), landmarks (21, 3),
        world_landmarks (21, 3) [m]; added by teledex-rt: button_secondary,
        landmarks_new, t [s], seq, age [s], stale, connected. Values are None
        before the first frame. ``stale`` is True when no phone is in control or
        no frame came for ``stale_after`` seconds: do not act on stale data.
        """
        with self._lock:
            s, reset, lim = self._sample, self._reset.copy(), self._limits
        return self._data(s, reset, lim)

    def _data(self, s: Sample | None, reset: np.ndarray, lim: np.ndarray | None) -> dict[str, Any]:
        stale = self.link.is_stale()
        if s is None:
            d: dict[str, Any] = {k: None for k in DATA_KEYS}
            d.update(button_secondary=None, landmarks_new=False, t=None, seq=0, age=None, stale=True, connected=False)
            d["connected"] = self.link.connected
            return d
        pos = s.position - reset
        if lim is not None:
            pos = np.clip(pos, lim[:, 0], lim[:, 1])
        T_wp = np.eye(4)
        T_wp[:3, :3] = s.rotation
        T_wp[:3, 3] = pos
        T_ph = np.eye(4)
        T_ph[:3, :3] = _RZ180
        T_ph[2, 3] = self.hand_offset
        T_wh = T_wp @ T_ph
        return {
            "rotation": np.array(s.rotation),
            "position": pos,
            "finger_angles": None if s.finger_angles is None else np.array(s.finger_angles),
            "button": s.button,
            "toggle": s.toggle,
            "position_hand": T_wh[:3, 3].copy(),
            "rotation_hand": T_wh[:3, :3].flatten(),
            "landmarks": None if s.landmarks is None else np.array(s.landmarks),
            "world_landmarks": None if s.world_landmarks is None else np.array(s.world_landmarks),
            "button_secondary": s.button_secondary,
            "landmarks_new": s.landmarks_new,
            "t": s.t,
            "seq": s.seq,
            "age": self.link.now() - s.t,
            "stale": stale,
            "connected": self.link.connected,
        }

    # ------------------------------------------------------------ dispatch
    def _accept(self, sample: Sample) -> bool:
        """Link thread: take the sample unless paused."""
        with self._lock:
            if self._paused:
                return False
            self._sample = sample
        if self.debug:
            log.debug(
                "frame seq=%d position=%s button=%s toggle=%s hand=%s",
                sample.seq, sample.position, sample.button, sample.toggle, sample.has_hand,
            )
        return True

    def _deliver(self, kind: str, arg: Any) -> None:
        """Dispatch thread: run the user's handlers and callbacks."""
        if kind == "sample":
            with self._lock:
                reset, lim = self._reset.copy(), self._limits
            data = self._data(arg, reset, lim)
            for handler in list(self._handlers):
                if self._call(handler.update, self, data):
                    self.vibrate(duration=0.01, intensity=1.0, sharpness=0.5)
            for cb in list(self._on_update):
                self._call(cb, self, data)
        else:
            callbacks = {"connect": self._on_connect, "disconnect": self._on_disconnect, "stale": self._on_stale}
            for cb in list(callbacks[kind]):
                self._call(cb, self)

    @staticmethod
    def _call(fn: Callable, *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception:  # noqa: BLE001 - a user callback must not stop the session
            log.exception("callback %r failed", fn)
            return None


def pairing_text(addr: Any) -> str:
    """The operator's pairing block: QR code of "IP:PORT", the text, and interface hints."""
    lines = [f"\nScan with the TeleDex app, or type {addr.text}\n", qr_text(addr.text)]
    lines.append(f"  connect to: {addr.text}\n")
    if addr.others:
        others = ", ".join(f"{i.name} {i.address}" for i in addr.others)
        lines.append(f"  this machine has several interfaces ({others}); if the phone cannot connect,\n"
                     f"  restart with --host set to the address on the phone's Wi-Fi\n")
    if addr.warning:
        lines.append(f"  warning: {addr.warning}\n")
    return "".join(lines)

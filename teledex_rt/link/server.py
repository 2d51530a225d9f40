"""The phone link: a hardened WebSocket server the TeleDex app connects to.

One controlling phone at a time; frames validated by :class:`FrameParser`;
latest-wins publication of :class:`Sample` to any thread; a watchdog that marks
the stream stale; optional capture to a trace file.

Threading: the server runs its own asyncio loop in a daemon thread.
:meth:`LinkServer.latest`, :meth:`wait_for_sample`, :meth:`status`,
:meth:`send` and :meth:`vibrate` may be called from any thread. Listener
callbacks run on the link thread and must return quickly (hand work to
another thread, as :class:`teledex_rt.Session` does).
"""

from __future__ import annotations

import asyncio
import collections
import errno
import ipaddress
import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from ..errors import ConfigError, LinkError, PortInUseError
from .net import port_holder
from .redact import RedactingLogger
from .trace import TraceWriter
from ..types import Sample
from ..config import check_number
from .wire import DropCounter, DropReason, FrameParser, WireLimits

log = logging.getLogger(__name__)

CLOSE_POLICY = 1008  #: RFC 6455 "policy violation": used to refuse a second phone
REFUSE_REASON = "another phone is in control of this robot"
GRACE_REASON = "control is kept for the phone that just dropped"


def _ws_logger() -> RedactingLogger:
    """websockets' own logger, through :func:`teledex_rt.link.redact.redact`: its ``-vv`` lines (the request
    line, every frame) never carry a pairing token or a session key."""
    return RedactingLogger(logging.getLogger("websockets.server"))


@dataclass(frozen=True)
class LinkConfig:
    """Settings of the phone link, validated at construction.

    Attributes:
        host: Address to bind ("0.0.0.0": every IPv4 interface, as the app needs a LAN address).
        port: TCP port, 0..65535 (0: any free port). Default 8888, as the app and `teledex` use.
        stale_after: Gap [s] after the last frame at which the stream is stale, in [0.01, 10]. Default 0.2.
        second_phone: What to do with a connection while a phone is in control:
            "refuse" (close it with code 1008 and a reason) or "observe" (keep it,
            ignore its frames). It never steers.
        allow: Client addresses or networks allowed to connect ("192.168.1.23",
            "192.168.1.0/24"); empty: any. Others get HTTP 403 before the handshake.
        origins: Browser Origins allowed. Default: none, i.e. only clients that
            send no Origin header (the app) may connect; a web page open in the
            operator's browser is refused with HTTP 403.
        next_free_port: When ``port`` is busy, take the next free one (up to
            ``port + 20``) instead of raising :class:`PortInUseError`.
        max_observers: Observer connections kept at once, 0..16 (more are refused).
        ping_interval: Seconds [s] between server pings, in [0.5, 60]; a phone that
            stops answering within ``ping_timeout`` [s] is disconnected, freeing control.
        ping_timeout: See ``ping_interval``, in [0.5, 60].
        reconnect_grace: After the controlling phone's connection drops (a Wi-Fi blip), only its
            address may take control for this long [s], in [0, 600]; a connection from another address
            is refused (1008, reason logged with the peer) unless it is in ``takeover``. 0: none.
        takeover: Addresses or networks that may take control during the grace period anyway (the
            operator's explicit permission for a second device).
        capture: Path of a trace file to write, a new file: an existing one is refused (TraceError at
            :meth:`LinkServer.start`), never overwritten; a restarted server appends to the one it
            created (None: no capture).
        limits: Frame validation limits.
        web: Also serve the browser client (any phone; see :mod:`teledex_rt.link.web`): HTTPS and WSS
            on ``web_port``, paired by a one-time token. The app's plain port keeps working.
        web_port: TCP port of the browser client, 0..65535 (0: any free port). Default 8889. A page's
            session key is bound to the bound port: with 0, a restarted server does not admit it again.
        web_scope: What this server serves (e.g. the controller's or the robot's name), part of the
            identity a browser's session key is bound to (with the config dir, ``host`` and the bound
            ``web_port``): a key issued for one scope is refused by a server of another, exactly like
            an unknown key. Default "" (one scope).
        max_frame_rate: The controlling phone's frames taken per second [Hz], in [30, 2000]. Default 240
            (the app sends 60, a 120 Hz WebXR phone 120). A token bucket holding 0.25 s of it (at least 8
            frames) lets Wi-Fi bunching through; frames beyond it are dropped before they are parsed
            (counted as ``over_rate``, written to the capture as ``{"t", "skipped": "over_rate"}``), so a
            flooding client costs the control loop almost nothing.
    """

    host: str = "0.0.0.0"
    port: int = 8888
    stale_after: float = 0.2
    second_phone: str = "refuse"
    allow: Sequence[str] = ()
    origins: Sequence[str] = ()
    next_free_port: bool = False
    max_observers: int = 4
    ping_interval: float = 5.0
    ping_timeout: float = 5.0
    reconnect_grace: float = 3.0
    takeover: Sequence[str] = ()
    capture: str | os.PathLike | None = None
    limits: WireLimits = field(default_factory=WireLimits)
    web: bool = False
    web_port: int = 8889
    web_scope: str = ""
    max_frame_rate: float = 240.0

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or isinstance(self.port, bool) or not 0 <= self.port <= 65535:
            raise ConfigError("link.port", self.port, "an integer in [0, 65535]")
        if not isinstance(self.host, str):
            raise ConfigError("link.host", self.host, "an IP address or host name")
        check_number("link.stale_after", self.stale_after, 0.01, 10.0)
        check_number("link.max_frame_rate", self.max_frame_rate, 30.0, 2000.0)
        check_number("link.ping_interval", self.ping_interval, 0.5, 60.0)
        check_number("link.ping_timeout", self.ping_timeout, 0.5, 60.0)
        check_number("link.reconnect_grace", self.reconnect_grace, 0.0, 600.0)
        self._addresses("takeover", "192.168.1.23")
        if not isinstance(self.web_port, int) or isinstance(self.web_port, bool) or not 0 <= self.web_port <= 65535:
            raise ConfigError("link.web_port", self.web_port, "an integer in [0, 65535]")
        if not isinstance(self.web_scope, str):
            raise ConfigError("link.web_scope", self.web_scope, "a string (what it serves, e.g. a robot's name)")
        if self.web and self.web_port == self.port and self.port != 0:
            raise ConfigError("link.web_port", self.web_port, f"a port other than the app's ({self.port})")
        if self.second_phone not in ("refuse", "observe"):
            raise ConfigError("link.second_phone", self.second_phone, '"refuse" or "observe"')
        if not isinstance(self.max_observers, int) or not 0 <= self.max_observers <= 16:
            raise ConfigError("link.max_observers", self.max_observers, "an integer in [0, 16]")
        self._addresses("allow", "192.168.1.0/24")
        if isinstance(self.origins, str):
            object.__setattr__(self, "origins", (self.origins,))

    def _addresses(self, name: str, example: str) -> None:
        """The address list ``name`` as a tuple (one string allowed), every entry an IP address or network."""
        values = getattr(self, name)
        if isinstance(values, str):
            values = (values,)
            object.__setattr__(self, name, values)
        for a in values:
            try:
                ipaddress.ip_network(a, strict=False)
            except ValueError:
                raise ConfigError(f"link.{name}", a, f"IP addresses or networks like {example}") from None

    def networks(self, name: str) -> list[ipaddress.IPv4Network | ipaddress.IPv6Network]:
        """The address list ``name`` ("allow", "takeover") as networks."""
        return [ipaddress.ip_network(a, strict=False) for a in getattr(self, name)]

    def allowed_networks(self) -> list[ipaddress.IPv4Network | ipaddress.IPv6Network]:
        return self.networks("allow")


#: messages to the phone that may wait to go out at once (haptics: ~90 bytes each); more are dropped
MAX_PENDING_SENDS = 16
#: [s] a write to the controlling phone that does not drain within this drops the connection
WRITE_TIMEOUT = 2.0


@dataclass(frozen=True)
class LinkStatus:
    """A consistent snapshot of the link, for the operator's status line.

    Attributes:
        port: The port actually bound.
        connected: A phone is in control.
        peer: Its "ip:port" ("" when none).
        fps: Accepted frames per second over the last second [Hz].
        age: Seconds since the last accepted frame [s] (inf before any).
        stale: True when no phone is in control or ``age > stale_after``.
        received: Frames received from the controlling phone.
        accepted: Frames taken (samples published).
        drops: Dropped frames per reason (``bad_landmarks`` counts hand parts removed).
        hand: The last sample carries a hand.
        observers: Observer connections open.
        refused: Connections refused so far (second phones, over the observer cap).
        connections: Controlling connections so far.
        sends_dropped: Messages to the phone (haptics) not sent because MAX_PENDING_SENDS were
            already waiting to go out (a phone that stops reading).
        slow_readers: Controlling connections dropped because a write did not drain within
            WRITE_TIMEOUT.
    """

    port: int
    connected: bool
    peer: str
    fps: float
    age: float
    stale: bool
    received: int
    accepted: int
    drops: dict[str, int]
    hand: bool
    observers: int
    refused: int
    connections: int
    sends_dropped: int = 0
    slow_readers: int = 0

    def line(self) -> str:
        """One human line: ``peer 10.0.0.7:5123 | 59.9 fps | age 12 ms | drops: none | hand: yes``."""
        if not self.connected:
            head = f"waiting for a phone on port {self.port}"
        else:
            age = "-" if math.isinf(self.age) else f"{self.age * 1e3:.0f} ms"
            head = f"peer {self.peer} | {self.fps:4.1f} fps | age {age}{' STALE' if self.stale else ''}"
        drops = ", ".join(f"{k}={v}" for k, v in sorted(self.drops.items())) or "none"
        extra = f" | observers {self.observers}" if self.observers else ""
        extra += f" | refused {self.refused}" if self.refused else ""
        return f"{head} | drops: {drops} | hand: {'yes' if self.hand else 'no'}{extra}"


class LinkListener:
    """Callbacks from the link thread. Override what you need; keep them quick."""

    def on_sample(self, sample: Sample) -> None:
        """A frame was accepted."""

    def on_connect(self, peer: str, conn: int) -> None:
        """A phone took control."""

    def on_disconnect(self, peer: str, conn: int, code: int | None) -> None:
        """The controlling phone went away."""

    def on_stale(self, age: float) -> None:
        """The stream went stale: no frame for ``age`` [s] > stale_after, or a disconnect."""

    def on_fresh(self, sample: Sample) -> None:
        """The stream is current again after being stale."""


class FrameBudget:
    """A token bucket of frames per connection: ``rate`` [frames/s], holding ``max(8, rate / 4)``
    (0.25 s). Full at each new connection. Link thread only."""

    def __init__(self, rate: float):
        self.rate, self.depth = float(rate), max(8.0, rate / 4.0)
        self._conn, self._tokens, self._t = None, self.depth, 0.0

    def take(self, t: float, conn: int) -> bool:
        """True when the frame arriving at ``t`` [s] on ``conn`` is within the budget (and spends it)."""
        if conn != self._conn:
            self._conn, self._tokens, self._t = conn, self.depth, t
        tokens = min(self.depth, self._tokens + (t - self._t) * self.rate)
        self._t = t
        if tokens >= 1.0:
            self._tokens = tokens - 1.0
            return True
        self._tokens = tokens
        return False


class LinkServer:
    """The hardened TeleDex WebSocket server. See the module docstring for threading."""

    def __init__(self, config: LinkConfig | None = None, clock: Callable[[], float] = time.monotonic):
        self.config = config or LinkConfig()
        self._clock = clock
        self._t0 = clock()
        self._parser = FrameParser(self.config.limits)
        self._budget = FrameBudget(self.config.max_frame_rate)
        self.drops = DropCounter()
        self._listeners: list[LinkListener] = []
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._latest: Sample | None = None
        self._controller: ServerConnection | None = None
        self._peer = ""
        self._conn = 0
        self._observers: set[ServerConnection] = set()
        self._refused = 0
        self._grace: tuple[str, float] | None = None  # (address of the phone that dropped, until [s])
        self._takeover = self.config.networks("takeover")
        self._inflight = 0  # sends scheduled and not done (the controller's)
        self._sends_dropped = 0
        self._slow_readers = 0
        self._received = 0
        self._accepted = 0
        self._arrivals: collections.deque[float] = collections.deque(maxlen=4096)
        self._stale = True
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server = None
        self._stop_event: asyncio.Event | None = None
        self.web_port: int | None = None  #: the browser client's port once started (config.web)
        self.web_fingerprint = ""  #: SHA-256 of its certificate
        self.pairing = None  #: its :class:`teledex_rt.link.web.Pairing`
        self._capture: TraceWriter | None = None
        self._captured = False  # config.capture was created by an earlier start (a restart appends to it)
        self._taps: list = []  # objects with frame(t, text, message) and event(t, kind, peer, code=None)
        self.port: int | None = None
        self._networks = self.config.allowed_networks()

    # ------------------------------------------------------------------ lifecycle
    def add_listener(self, listener: LinkListener) -> LinkListener:
        """Register callbacks (before or after start)."""
        self._listeners.append(listener)
        return listener

    def add_tap(self, tap) -> None:
        """Also hand every raw frame and connection event of the controlling phone, as the capture
        file sees them (same arrival times), to ``tap.frame(t, text, message)`` and
        ``tap.event(t, kind, peer, code=None)``. Link thread; keep them quick. Before start()."""
        self._taps.append(tap)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, timeout: float = 5.0) -> int:
        """Bind and serve in a background thread. Returns the bound port.

        Raises:
            PortInUseError: the port is busy (and ``next_free_port`` is off, or
                no port up to ``port + 20`` was free). Nobody is killed.
            LinkError: any other failure to bind, or already started.
            TraceError: ``config.capture`` exists (a first start: the capture is a new file).
        """
        if self.running:
            raise LinkError("the link is already running; call stop() first")
        self._grace = None  # a fresh start keeps no place for a phone of the last run
        if self.config.capture is not None:  # a new file (an existing one is refused); a restart appends
            self._capture = TraceWriter(self.config.capture, reopen=self._captured)
        ready = threading.Event()
        failure: list[BaseException] = []
        self._thread = threading.Thread(
            target=self._run, args=(ready, failure), name="teledex-link", daemon=True
        )
        self._thread.start()
        if not ready.wait(timeout):
            if self._capture is not None:  # this start's capture goes with it (the next start makes it anew)
                self._capture.close(discard_empty=True)
                self._capture = None
            raise LinkError(f"the link did not start within {timeout} s")
        if failure:
            self._thread.join(timeout)
            self._thread = None
            if self._capture is not None:
                self._capture.close(discard_empty=True)  # a failed first start leaves no capture file
                self._capture = None
            raise failure[0]
        assert self.port is not None
        self._captured = self._captured or self._capture is not None
        return self.port

    def stop(self, timeout: float = 3.0) -> None:
        """Close every connection (code 1001), free the port, join the thread. Idempotent."""
        loop, thread = self._loop, self._thread
        if thread is None or loop is None:
            return
        if thread.is_alive() and self._stop_event is not None:
            try:
                loop.call_soon_threadsafe(self._stop_event.set)
            except RuntimeError:  # loop already closed
                pass
        thread.join(timeout)
        if thread.is_alive():
            log.error("the link thread did not stop within %.1f s", timeout)
        self._thread = None
        if self._capture is not None:
            self._capture.close()

    def __enter__(self) -> "LinkServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ reading
    @property
    def clock_origin(self) -> float:
        """Where the link clock's zero lies on the injected clock (``time.monotonic`` by default) [s]."""
        return self._t0

    def now(self) -> float:
        """The link clock [s]: monotonic seconds since this server was created."""
        return self._clock() - self._t0

    @property
    def connected(self) -> bool:
        """A phone is in control."""
        with self._lock:
            return self._controller is not None

    def latest(self) -> Sample | None:
        """The newest accepted sample (latest wins), or None. Check :meth:`is_stale`."""
        return self._latest

    def is_stale(self) -> bool:
        """True when no phone is in control, no sample yet, or the last is older than stale_after."""
        s = self._latest
        return not self.connected or s is None or self.now() - s.t > self.config.stale_after

    def wait_for_sample(self, after_seq: int = 0, timeout: float | None = None) -> Sample | None:
        """Block until a sample with ``seq > after_seq`` exists; return the newest (None on timeout)."""
        with self._cond:
            ok = self._cond.wait_for(
                lambda: self._latest is not None and self._latest.seq > after_seq, timeout
            )
            return self._latest if ok else None

    def status(self) -> LinkStatus:
        now = self.now()
        with self._lock:
            while self._arrivals and now - self._arrivals[0] > 1.0:
                self._arrivals.popleft()
            s = self._latest
            connected = self._controller is not None
            age = now - s.t if s is not None else math.inf
            return LinkStatus(
                port=self.port or 0,
                connected=connected,
                peer=self._peer if connected else "",
                fps=float(len(self._arrivals)),
                age=age,
                stale=not connected or age > self.config.stale_after,
                received=self._received,
                accepted=self._accepted,
                drops=self.drops.snapshot(),
                hand=bool(s is not None and s.has_hand),
                observers=len(self._observers),
                refused=self._refused,
                connections=self._conn,
                sends_dropped=self._sends_dropped,
                slow_readers=self._slow_readers,
            )

    # ------------------------------------------------------------------ writing
    def notify_state(self, state: str, reason: str = "") -> bool:
        """Tell a browser client in control what the pipeline is doing ("idle", "tracking", "hold" and why);
        the iOS app is never sent this (it knows only ``vibrate``). Call on changes only."""
        with self._lock:
            ws = self._controller
        if ws is None or not getattr(ws, "teledex_web", False):
            return False
        return self.send({"state": str(state), "reason": str(reason)})

    def send(self, obj: dict) -> bool:
        """Send a JSON object to the controlling phone (non-blocking, any thread).

        At most MAX_PENDING_SENDS messages wait to go out: beyond, the message is dropped (and counted),
        so a phone that stops reading cannot grow the server's memory. A write that does not drain within
        WRITE_TIMEOUT drops that connection (logged with the peer): it frees control for a phone that reads.

        Returns:
            False when no phone is in control, or the message was dropped (nothing sent).
        """
        loop = self._loop
        with self._lock:
            ws = self._controller
            if ws is None or loop is None or not self.running:
                return False
            if self._inflight >= MAX_PENDING_SENDS:
                self._sends_dropped += 1
                return False
            self._inflight += 1
            peer = self._peer
        text = json.dumps(obj, allow_nan=False)

        async def _send() -> None:
            try:
                await asyncio.wait_for(ws.send(text), WRITE_TIMEOUT)
            except ConnectionClosed:
                pass
            except (asyncio.TimeoutError, TimeoutError):
                with self._lock:
                    self._slow_readers += 1
                log.warning("dropped phone %s: it does not read, a write did not drain within %.1f s", peer,
                            WRITE_TIMEOUT)
                ws.transport.abort()
            finally:
                with self._lock:
                    self._inflight -= 1

        try:
            asyncio.run_coroutine_threadsafe(_send(), loop)
        except RuntimeError:  # loop closing
            with self._lock:
                self._inflight -= 1
            return False
        return True

    def vibrate(self, duration: float = 0.1, intensity: float = 1.0, sharpness: float = 1.0) -> bool:
        """Ask the app to vibrate: duration [s] in [0, 5], intensity and sharpness in [0, 1].

        Raises:
            ConfigError: a value outside its range (or not finite).
        """
        check_number("vibrate.duration", duration, 0.0, 5.0)
        check_number("vibrate.intensity", intensity, 0.0, 1.0)
        check_number("vibrate.sharpness", sharpness, 0.0, 1.0)
        return self.send(
            {"vibrate": True, "duration": float(duration), "intensity": float(intensity), "sharpness": float(sharpness)}
        )

    # ------------------------------------------------------------------ the loop
    def _run(self, ready: threading.Event, failure: list[BaseException]) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main(ready, failure))
        except BaseException as exc:  # noqa: BLE001 - reported to start() or logged
            if not ready.is_set():
                failure.append(exc)
                ready.set()
            else:
                log.exception("the link stopped on an error")
        finally:
            ready.set()
            try:
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()

    async def _bind(self):
        cfg = self.config
        origins = [None, *cfg.origins]
        last = None
        ports = [cfg.port] if (not cfg.next_free_port or cfg.port == 0) else range(cfg.port, min(cfg.port + 21, 65536))
        for port in ports:
            try:
                server = await serve(
                    self._handle,
                    cfg.host,
                    port,
                    origins=origins,
                    process_request=self._screen,
                    compression=None,
                    max_size=cfg.limits.max_frame_bytes,
                    max_queue=32,
                    open_timeout=5,
                    close_timeout=1,
                    ping_interval=cfg.ping_interval,
                    ping_timeout=cfg.ping_timeout,
                    logger=_ws_logger(),
                )
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:
                    raise LinkError(f"cannot listen on {cfg.host}:{port}: {exc}") from exc
                last = PortInUseError(cfg.host, port, port_holder(port))
                continue
            if port != cfg.port:
                log.warning("port %d is busy (%s); using port %d", cfg.port, port_holder(cfg.port) or "?", port)
            return server
        assert last is not None
        if len(ports) > 1:
            raise PortInUseError(cfg.host, cfg.port, f"{last.holder or 'unknown'}; ports up to {ports[-1]} are busy too")
        raise last

    async def _bind_web(self):
        from . import web

        cfg = self.config
        self.pairing = None
        directory = web.config_dir()
        ctx, self.web_fingerprint = web.tls_context(directory)

        def refused(why: str) -> None:
            log.warning("refused a browser: %s", why)
            with self._lock:
                self._refused += 1

        front = web.WebFront(None, refused)  # its pairing once the port is bound (it refuses until then)
        try:
            server = await serve(self._handle, cfg.host, cfg.web_port, ssl=ctx, origins=None,
                                 process_request=self._chain(front), compression=None,
                                 max_size=cfg.limits.max_frame_bytes, max_queue=32, open_timeout=5, close_timeout=1,
                                 ping_interval=cfg.ping_interval, ping_timeout=cfg.ping_timeout, logger=_ws_logger())
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUseError(cfg.host, cfg.web_port, port_holder(cfg.web_port)) from None
            raise LinkError(f"cannot listen on {cfg.host}:{cfg.web_port}: {exc}") from exc
        # the keys are this server's: bound to its address, its bound port and its scope (no request is
        # read before this runs: nothing is awaited between the bind and here)
        port = server.sockets[0].getsockname()[1]
        try:
            self.pairing = front.pairing = web.Pairing(directory, web.server_identity(cfg.host, port, cfg.web_scope))
        except BaseException:
            server.close()
            await server.wait_closed()
            raise
        return server

    def _chain(self, front):
        """The allow-list first, then the web front."""
        def process_request(connection, request):
            r = self._screen(connection, request)
            return r if r is not None else front(connection, request)
        return process_request

    def web_url(self, address: str) -> str:
        """The page's URL with this start's pairing token, for ``address`` (what the QR code holds)."""
        from .web import page_url

        return page_url(address, self.web_port, self.pairing.token)

    async def _main(self, ready: threading.Event, failure: list[BaseException]) -> None:
        self._stop_event = asyncio.Event()
        web_server = None
        try:
            server = await self._bind()
            if self.config.web:
                try:
                    web_server = await self._bind_web()
                except BaseException:
                    server.close()
                    raise
        except BaseException as exc:  # noqa: BLE001 - handed to start()
            failure.append(exc)
            ready.set()
            return
        self._server = server
        self.port = server.sockets[0].getsockname()[1]
        if web_server is not None:
            self.web_port = web_server.sockets[0].getsockname()[1]
            log.info("browser client on https://%s:%d (certificate SHA-256 %s)", self.config.host, self.web_port,
                     self.web_fingerprint)
        log.info("link listening on %s:%d", self.config.host, self.port)
        ready.set()
        watchdog = asyncio.create_task(self._watchdog())
        try:
            await self._stop_event.wait()
        finally:
            watchdog.cancel()
            for srv in (server, web_server):
                if srv is not None:
                    srv.close(close_connections=True)
                    await srv.wait_closed()
            log.info("link on port %d stopped", self.port)

    async def _watchdog(self) -> None:
        period = min(self.config.stale_after / 4, 0.02)
        while True:
            await asyncio.sleep(period)
            s = self._latest
            with self._lock:
                connected = self._controller is not None
                was_stale = self._stale
            if was_stale or s is None or not connected:
                continue
            age = self.now() - s.t
            if age > self.config.stale_after:
                with self._lock:
                    self._stale = True
                log.warning("phone stream stale: no frame for %.0f ms", age * 1e3)
                self._emit("on_stale", age)

    def _tapped(self) -> list:
        return self._taps if self._capture is None else [self._capture, *self._taps]

    def _emit(self, name: str, *args: object) -> None:
        for listener in list(self._listeners):
            try:
                getattr(listener, name)(*args)
            except Exception:  # noqa: BLE001 - a user callback must not kill the link
                log.exception("listener %s.%s failed", type(listener).__name__, name)

    def _screen(self, connection: ServerConnection, request):
        """Before the handshake: refuse addresses outside the allow-list (HTTP 403)."""
        if not self._networks:
            return None
        ip = ipaddress.ip_address(connection.remote_address[0])
        if getattr(ip, "ipv4_mapped", None):
            ip = ip.ipv4_mapped
        if any(ip in net for net in self._networks):
            return None
        log.warning("refused %s: not in the allow-list", ip)
        with self._lock:
            self._refused += 1
        return connection.respond(403, "address not allowed\n")

    @staticmethod
    def _peer_of(ws: ServerConnection) -> str:
        addr = ws.remote_address
        host, port = addr[0], addr[1]
        return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"

    def _reserved(self, host: str) -> float:
        """Seconds of grace left during which ``host`` may not take control (0: it may)."""
        if self._grace is None:
            return 0.0
        last, until = self._grace
        left = until - self.now()
        if left <= 0.0 or host == last:
            return 0.0
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            return left
        return 0.0 if any(ip in n for n in self._takeover) else left

    async def _handle(self, ws: ServerConnection) -> None:
        peer = self._peer_of(ws)
        host = str(ws.remote_address[0])
        with self._lock:
            take = self._controller is None
            reserved = self._reserved(host) if take else 0.0
            if reserved > 0.0:
                self._refused += 1
                conn = -2
                take = False
            elif take:
                self._grace = None
                self._controller = ws
                self._conn += 1
                conn = self._conn
                self._peer = peer
            elif self.config.second_phone == "observe" and len(self._observers) < self.config.max_observers:
                self._observers.add(ws)
                conn = 0
            else:
                self._refused += 1
                conn = -1
        if conn == -2:
            log.warning("refused %s: %s (%.1f s left; allow it with takeover)", peer, GRACE_REASON, reserved)
            await ws.close(CLOSE_POLICY, GRACE_REASON)
            return
        if conn == -1:
            log.warning("refused %s: %s", peer, REFUSE_REASON)
            await ws.close(CLOSE_POLICY, REFUSE_REASON)
            return
        if not take:
            await self._observe(ws, peer)
            return
        log.info("phone %s connected (connection %d)", peer, conn)
        key = getattr(ws, "teledex_session", None)
        if key:  # a browser that paired with the token: its key for reconnecting
            try:
                await ws.send(json.dumps({"session": key}))
            except ConnectionClosed:
                pass
        t = self.now()
        for tap in self._tapped():
            tap.event(t, "connect", peer)
        self._emit("on_connect", peer, conn)
        code: int | None = None
        try:
            async for message in ws:
                self._on_frame(message, conn, peer)
        except ConnectionClosed as exc:
            if exc.sent is not None and exc.sent.code == 1009:
                self.drops.count(DropReason.OVERSIZE, "frame over max_frame_bytes; connection closed", peer)
            elif exc.sent is not None and exc.sent.code == 1007:  # the protocol's own close: not UTF-8
                self.drops.count(DropReason.NOT_JSON, "a text frame that is not UTF-8; connection closed (1007)", peer)
            frame = exc.rcvd or exc.sent
            code = frame.code if frame is not None else 1006
        finally:
            if code is None:
                code = ws.close_code
            with self._lock:
                self._controller = None
                self._peer = ""
                was_stale, self._stale = self._stale, True
                # not a clean goodbye (a Wi-Fi blip, a timeout): keep its place for the grace; a goodbye frees it
                ok = code in (1000, 1001) or self.config.reconnect_grace <= 0.0  # 1001: we are stopping
                self._grace = None if ok else (host, self.now() + self.config.reconnect_grace)
            t = self.now()
            for tap in self._tapped():
                tap.event(t, "disconnect", peer, code)
            log.info("phone %s disconnected (code %s)", peer, code)
            self._emit("on_disconnect", peer, conn, code)
            if not was_stale:
                s = self._latest
                self._emit("on_stale", t - s.t if s is not None else math.inf)

    async def _observe(self, ws: ServerConnection, peer: str) -> None:
        log.warning("%s connected as an observer: its frames are ignored (%s)", peer, REFUSE_REASON)
        try:
            async for _ in ws:
                self.drops.count("observer", "frames of an observer are ignored", peer)
        except ConnectionClosed:
            pass
        finally:
            with self._lock:
                self._observers.discard(ws)

    def _on_frame(self, message: str | bytes, conn: int, peer: str) -> None:
        t = self.now()
        if not self._budget.take(t, conn):  # a flood: dropped before any parsing, counted, noted in the capture
            with self._lock:
                self._received += 1
            self.drops.count(DropReason.OVER_RATE, f"over {self.config.max_frame_rate:g} frames/s", peer)
            for tap in self._tapped():
                skipped = getattr(tap, "skipped", None)
                if skipped is not None:
                    skipped(t, DropReason.OVER_RATE.value)
            return
        out = self._parser.parse(message, t, conn, peer)
        for tap in self._tapped():
            tap.frame(t, message, out.message)
        s = out.sample
        if s is None:
            with self._lock:
                self._received += 1
            self.drops.count(out.reason, out.detail, peer)
            return
        if out.hand_dropped is not None:
            self.drops.count(out.hand_dropped, out.detail, peer)
        with self._cond:
            self._received += 1
            self._accepted += 1
            self._arrivals.append(t)
            self._latest = s
            fresh, self._stale = self._stale, False
            self._cond.notify_all()
        if fresh:
            self._emit("on_fresh", s)
        self._emit("on_sample", s)

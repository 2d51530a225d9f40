"""Beyond one machine: the phone's stream, the haptics and the controller's ticks over Zenoh
(``eclipse-zenoh``, pip extra ``zenoh``), every line authenticated.

Key space, under a prefix per robot (``teledex/<robot>``, e.g. ``teledex/arm1``; a plain prefix, no
wildcard: :func:`teledex_rt.link.zauth.check_prefix`):

- ``<prefix>/phone``: the phone server's stream, frames and connection events in arrival order, each a
  trace line (README "Trace format": ``{"t", "msg"}`` or ``{"t", "event", "peer", "code"}``) plus
  ``"v": 2`` (this encoding's version), ``"src"`` (the publishing server's random id), ``"seq"``
  (its sequence number), ``"conn"`` (the number of phone connections the server has published, the
  current one's) and ``"peer"`` (that phone). ``t`` is the server's link clock [s]. A flood's frames that the link dropped
  unread (``over_rate``) are counted at the server and not published.
- ``<prefix>/clock``: a queryable; the query's payload is the asker's nonce, the reply
  ``{"v": 2, "src", "t": <the server's link clock now>, "nonce"}`` (a reply is never valid for another query).
- ``<prefix>/haptics``: ``{"v": 2, "src", "seq", "to": <the followed server's src>, "t": <the server's clock as
  the controller estimates it>, "duration", "intensity", "sharpness"}`` from a controller to the phone
  server, which checks the seal, the address, the freshness and the ranges and asks the phone to vibrate.
- ``<prefix>/ticks``: the controller's TICKS lines (``replay``'s, plus ``q_measured`` / ``dq_measured``
  where the robot has them) with ``"v": 2``: sealed (genuine), without a sequence of their own (a reader
  that must refuse a replay judges the tick's ``t``).

Encoding: every payload is sealed (:class:`~teledex_rt.link.zauth.ZenohSecret`: ``<HMAC-SHA256 hex> <body>``,
the MAC over the key and the body with the robot's pairing secret) and the body is UTF-8 JSON, one object
per Zenoh sample. The JSON is the phone's own format (a frame is passed on as the phone sent it: the
bench's link suite reports its size), every language decodes it without teledex-rt, and the consumer
validates it again with the link's own parser (the network is as hostile as the Wi-Fi).

Safety at the consumer (:class:`ZenohFeed`):

- **Only the paired server.** A line is looked at only after its size (at most the link's frame limit
  plus 1 KiB, checked before anything is copied or decoded) and its seal hold; anything else is dropped and
  counted (``zenoh: not authenticated``, ``zenoh: over the size limit``) and changes nothing: not the
  followed server, not its sequence, not the clock.
- **Never blocks the loop.** Zenoh's callback only checks the size and the seal (an HMAC, microseconds)
  and queues the body of a paired line (a bounded latest-wins inbox: when the reader falls behind the
  oldest are dropped and counted; a stranger's lines never enter it); a reader thread decodes. The control
  loop reads the feed, never the network. A stranger who floods the network still costs CPU and bandwidth
  (on a small machine, the loop's period jitter grows with it): keep strangers off the network with
  Zenoh's TLS, user-password and access control (``--zenoh-config``).
- **Fresh, in order.** Per server, ``seq`` must rise (a replayed or reordered line is dropped; the highest
  ``seq`` of the last 16 servers is kept, so an old server's lines cannot be replayed later either), and a
  line dated more than :data:`MAX_AGE` from now on the estimated clock is dropped (a recording of an old
  session replayed to a restarted controller).
- **Time.** A frame's age is judged on the consumer's clock: the offset to the publisher's link clock is
  estimated NTP-style from ``<prefix>/clock`` queries (offset = t_server - (t_sent + t_back) / 2, the
  estimate of the query with the shortest round trip among the last 20, refreshed every 0.5 s; its error
  is at most half that round trip), and each frame is stamped t_server - offset. A late frame is an old
  frame: the pipeline's stale rule (``stale_after``) applies exactly as for a local phone; frames are
  dropped (counted) until the first estimate.
- **Silence.** A lost Zenoh session, a dead server or a partition means no frames: the stream goes stale
  and the pipeline holds, as for a lost phone. A server that comes back is a new connection: the
  operator re-engages with a fresh press, the mapping re-anchors, nothing jumps. A connection is the
  pair (``src``, ``conn``): when a line of another pair arrives without its connect event (lost on the
  network, sent before the clock was dated, or during another server's ``grace``), the consumer makes
  the disconnect of the old phone and the connect of the new one itself, so the new phone is never
  taken for the old one (it could otherwise start the robot with its button already held).
- **One source.** The first paired server heard on the key is in control; frames from another ``src`` are
  dropped (counted) until the current one has been silent for ``grace`` [s] (a restarted server has a new
  ``src``).

The session (:func:`open_session`): peer mode, multicast scouting off unless asked for (a stranger on the
LAN then does not find the stream without an address), Zenoh's own receive limit on a message
(:data:`RX_MAX_MESSAGE`), and optionally a Zenoh config file for TLS / mTLS, user-password authentication
and access control (docs/security.md).
"""

from __future__ import annotations

import collections
import json
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable

from ..types import LinkEvent
from .trace import LineReader
from .wire import MAX_NESTING, DropCounter, WireLimits, decode_json
from .zauth import ZenohSecret, check_prefix

log = logging.getLogger(__name__)

VERSION = 2
MAX_AGE = 2.0  #: [s] a line dated further than this from now (on the estimated clock) is dropped
MAX_RTT = 0.2  #: [s] a clock reply slower than this is not used (the offset's error is at most half of it)
ENVELOPE = 1024  #: [bytes] a line's allowance beyond the frame limit (the seal, src, seq, t, conn, peer)
RX_MAX_MESSAGE = 256 * 1024  #: [bytes] Zenoh's own limit on a received message (larger: dropped by Zenoh)
INBOX = 256  #: lines the reader may lag behind the network before the oldest are dropped (latest wins)
_KNOWN = 16  #: servers (or controllers) whose highest seq is remembered
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def _library():
    try:
        import zenoh
    except ImportError as exc:
        from ..errors import ConfigError

        raise ConfigError("--zenoh", str(exc), "the zenoh extra installed: pip install 'teledex-rt[zenoh]'") from None
    return zenoh


def _zerror(exc: BaseException) -> str:
    """Zenoh's error in one line: its message (a parse error's ``= expected ...`` line and position) without
    the Rust source location it appends."""
    lines = [x.strip() for x in str(exc).splitlines() if x.strip()]
    if not lines:
        return type(exc).__name__
    where = lines[0][4:] if lines[0].startswith("--> ") else ""
    text = next((x[2:] for x in lines if x.startswith("= ")), lines[0])
    text = text.split(" at /")[0].rstrip(". ")
    return f"{text} at line:column {where}" if where else text


def open_session(connect: tuple[str, ...] = (), listen: tuple[str, ...] = (), scout: bool = False,
                 config_file: str | None = None):
    """A Zenoh session; ``connect``/``listen``: endpoints such as ``tcp/192.168.1.5:7447``;
    ``scout``: find peers on the LAN by Zenoh's multicast scouting (off by default: explicit endpoints only);
    ``config_file``: a Zenoh JSON5 config (TLS, user-password, access control) taken as the base, the
    endpoints given here added to it. Always set: multicast scouting as ``scout`` says, and
    :data:`RX_MAX_MESSAGE` as the receive limit. Peer mode unless the file sets a mode.

    Raises:
        ConfigError: the config file cannot be read, or Zenoh refuses it or an endpoint (one line).
    """
    zenoh = _library()
    from ..errors import ConfigError

    if config_file:
        try:
            c = zenoh.Config.from_file(config_file)
        except Exception as exc:  # noqa: BLE001 - zenoh's own error type: one line naming the file
            raise ConfigError("--zenoh-config", config_file,
                              f"a Zenoh JSON5 config file that Zenoh accepts ({_zerror(exc)})") from None
    else:
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
    def merged(key: str, extra: tuple[str, ...]) -> str:  # the file's endpoints and these
        try:
            have = json.loads(c.get_json(key))
        except Exception:  # noqa: BLE001 - not set
            have = []
        return json.dumps((have if isinstance(have, list) else []) + [e for e in extra if e not in have])

    try:
        if connect:
            c.insert_json5("connect/endpoints", merged("connect/endpoints", connect))
            # a peer that went away (a restarted server, a partition that heals) is dialled again within 1 s
            c.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000,
                                                       "period_increase_factor": 2}))
        if listen:
            c.insert_json5("listen/endpoints", merged("listen/endpoints", listen))
        c.insert_json5("scouting/multicast/enabled", "true" if scout else "false")
        c.insert_json5("transport/link/rx/max_message_size", str(RX_MAX_MESSAGE))
        return zenoh.open(c)
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError: a bad endpoint or a busy port, one line
        raise ConfigError("--zenoh-connect/--zenoh-listen", ", ".join([*connect, *listen]) or config_file or "",
                          f"endpoints Zenoh can open ({_zerror(exc)})") from None


def _dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class _Fresh:
    """Per sender: the highest ``seq`` seen (the last :data:`_KNOWN` senders). Not thread-safe."""

    def __init__(self):
        self._seen: collections.OrderedDict[str, int] = collections.OrderedDict()

    def last(self, src: str) -> int:
        return self._seen.get(src, 0)

    def take(self, src: str, seq: object) -> bool:
        """Whether ``seq`` is an int above the sender's last (then it becomes the last)."""
        if not isinstance(seq, int) or isinstance(seq, bool) or seq <= self._seen.get(src, 0):
            return False
        self._seen[src] = seq
        self._seen.move_to_end(src)
        while len(self._seen) > _KNOWN:
            self._seen.popitem(last=False)
        return True


def open_line(secret: ZenohSecret, key_expr: str, payload: bytes, max_bytes: int) -> dict | str:
    """A sealed line of ``key_expr`` decoded (a dict of this version), or why not (a drop reason): the size
    first, then the seal, then the JSON. For consumers of ``<prefix>/ticks`` too."""
    if len(payload) > max_bytes:
        return "zenoh: over the size limit"
    body = secret.open(key_expr, payload)
    if body is None:
        return "zenoh: not authenticated"
    return _decode(body)


def _decode(body: bytes) -> dict | str:
    """An opened line's body decoded (a dict of this version), or the drop reason."""
    try:
        obj = decode_json(body.decode("utf-8"), MAX_NESTING + 1)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return "zenoh: not JSON"
    if not isinstance(obj, dict) or obj.get("v") != VERSION:
        return "zenoh: not a version-2 line"
    return obj


def _number(obj: dict, key: str) -> bool:
    v = obj.get(key)
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class ZenohPublisher:
    """The phone server's side: a tap of the :class:`~teledex_rt.link.server.LinkServer` that publishes every
    frame and event on ``<prefix>/phone`` (sealed with ``secret``), answers ``<prefix>/clock`` and passes
    authenticated ``<prefix>/haptics`` on. Register with ``link.add_tap(pub)`` before ``link.start()``.

    Attributes:
        drops: Refused haptics requests, per reason (not authenticated, stale, replayed, bad values).
    """

    def __init__(self, session, prefix: str, link, secret: ZenohSecret):
        from .trace import event_line, frame_line

        self._frame_line, self._event_line = frame_line, event_line
        self.prefix, self.link, self.secret = check_prefix(prefix.rstrip("/")), link, secret
        self.src = secrets.token_hex(6)
        self._seq = 0
        self._conn, self._peer = 0, ""  #: the current phone connection's number (connects published) and phone
        self._lock = threading.Lock()
        self.drops = DropCounter()
        self._fresh = _Fresh()
        self._max = getattr(getattr(link, "config", None), "limits", WireLimits()).max_frame_bytes + ENVELOPE
        self._phone_key, self._clock_key = f"{self.prefix}/phone", f"{self.prefix}/clock"
        self._haptics_key = f"{self.prefix}/haptics"
        self._pub = session.declare_publisher(self._phone_key)
        self._clock = session.declare_queryable(self._clock_key, self._on_clock)
        self._haptics = session.declare_subscriber(self._haptics_key, self._on_haptics)

    @property
    def haptics_dropped(self) -> int:
        """Refused haptics requests, all reasons."""
        return sum(self.drops.snapshot().values())

    def _put(self, line: dict) -> None:
        with self._lock:
            self._seq += 1
            if line.get("event") == "connect":
                self._conn, self._peer = self._conn + 1, str(line.get("peer", ""))
            line.update(v=VERSION, src=self.src, seq=self._seq, conn=self._conn)
            line.setdefault("peer", self._peer)
            try:
                self._pub.put(self.secret.seal(self._phone_key, _dumps(line)))
            except ValueError:  # a frame holding inf: the trace keeps its text; so do we
                pass

    def frame(self, t: float, text, message) -> None:
        self._put(self._frame_line(t, text, message))

    def event(self, t: float, kind: str, peer: str, code: int | None = None) -> None:
        self._put(self._event_line(t, kind, peer, code))

    def _on_clock(self, query) -> None:
        try:
            payload = query.payload
            nonce = payload.to_bytes() if payload is not None and len(payload) <= 64 else b""
            if not (8 <= len(nonce) <= 64) or not nonce.isalnum():
                self.drops.count("zenoh: clock query without a nonce")
                return
            body = _dumps({"v": VERSION, "src": self.src, "t": self.link.now(), "nonce": nonce.decode("ascii")})
            query.reply(self._clock_key, self.secret.seal(self._clock_key, body))
        except Exception as exc:  # noqa: BLE001 - hostile input: dropped and counted, never raised here
            self.drops.count("zenoh: clock query failed", str(exc))

    def _on_haptics(self, sample) -> None:
        try:
            if len(sample.payload) > 4096:
                self.drops.count("zenoh: over the size limit", "a haptics request")
                return
            m = open_line(self.secret, self._haptics_key, sample.payload.to_bytes(), 4096)
            if isinstance(m, str):
                self.drops.count(m, "a haptics request")
                return
            if m.get("to") != self.src:  # another server's (or this prefix's previous server's) request
                self.drops.count("zenoh: haptics for another server")
                return
            if not (_number(m, "t") and abs(m["t"] - self.link.now()) <= MAX_AGE):
                self.drops.count("zenoh: haptics too old or undated")
                return
            with self._lock:
                fresh = self._fresh.take(str(m.get("src", "")), m.get("seq"))
            if not fresh:
                self.drops.count("zenoh: haptics repeated or out-of-order")
                return
            self.link.vibrate(float(m["duration"]), float(m.get("intensity", 1.0)), float(m.get("sharpness", 1.0)))
        except Exception as exc:  # noqa: BLE001 - hostile input: dropped and counted, never raised here
            self.drops.count("zenoh: haptics request refused", str(exc))

    def close(self) -> None:
        for h in (self._pub, self._clock, self._haptics):
            try:
                h.undeclare()
            except Exception:  # noqa: BLE001
                pass


class ZenohFeed:
    """The controller's source: the phone stream of ``<prefix>/phone`` as a :class:`~teledex_rt.loop.LinkFeed`
    (samples and events re-stamped on this machine's clock), plus :meth:`vibrate` and :meth:`publish_tick`.

    Args:
        session: An open Zenoh session. prefix: The robot's key prefix (plain: no wildcard).
        secret: The robot's pairing secret (the phone server's ``--zenoh-secret`` file): only lines sealed
            with it are read.
        clock: This machine's monotonic clock [s] (the control loop's).
        grace: [s] of silence after which another (paired) server may take the key.
        limits: Frame validation limits; a line may be ``max_frame_bytes`` + :data:`ENVELOPE` long.
        sink: Where the items go (default a new ``LinkFeed``).

    Attributes:
        drops: Lines dropped, per reason (``zenoh: not authenticated``, ``zenoh: over the size limit``,
            ``zenoh: inbox overflow``, ...), the frames' own validation included.
    """

    def __init__(self, session, prefix: str, secret: ZenohSecret, clock: Callable[[], float] = time.monotonic,
                 grace: float = 3.0, limits: WireLimits | None = None, sink=None):
        from ..loop import LinkFeed

        self.prefix, self.clock, self.grace = check_prefix(prefix.rstrip("/")), clock, float(grace)
        self.session, self.secret = session, secret
        limits = limits or WireLimits()
        self.max_bytes = limits.max_frame_bytes + ENVELOPE
        #: where the items go: a LinkFeed (default), or a RecordingFeed (it also gets each frame's and
        #: event's trace line, re-dated, as from a local link's tap)
        self.feed = sink if sink is not None else LinkFeed(maxlen=1024)
        self._tap = hasattr(self.feed, "frame") and hasattr(self.feed, "event")
        self._sink_lock = threading.Lock()
        self.drops = DropCounter()
        self.reader = LineReader(limits, self.drops)  #: the trace lines' reading (the link's parser and numbering)
        self._lock = threading.Lock()
        self._src: str | None = None
        self._fresh = _Fresh()
        self._remote_conn: object = None  #: the followed server's connection number (``conn``) now
        self._last_heard = -1e9
        self._remote_open = False
        self.offset: float | None = None  #: the followed server's clock - ours [s]
        self.rtt: float | None = None  #: round trip of the estimate in use [s]
        self._probes: dict[str, list[tuple[float, float]]] = {}  #: per server: (round trip, offset)
        self.id = secrets.token_hex(6)  #: this controller's id on ``haptics``
        self._haptics_seq = 0
        self._all = _library().QueryTarget.ALL
        self._stop = threading.Event()
        self._probe_now = threading.Event()  #: a server without a clock estimate was heard: query now
        self._inbox: collections.deque[bytes] = collections.deque()
        self._inbox_ready = threading.Condition(threading.Lock())
        self._phone_key, self._clock_key = f"{self.prefix}/phone", f"{self.prefix}/clock"
        self._haptics_key, self._ticks_key = f"{self.prefix}/haptics", f"{self.prefix}/ticks"
        self._worker = threading.Thread(target=self._read, name="zenoh-feed", daemon=True)
        self._worker.start()
        self._sub = session.declare_subscriber(self._phone_key, self._on_sample)
        self._haptics = session.declare_publisher(self._haptics_key)
        self._ticks = session.declare_publisher(self._ticks_key)
        self._thread = threading.Thread(target=self._sync, name="zenoh-clock", daemon=True)
        self._thread.start()

    # ---- the LinkFeed the loop reads --------------------------------------------------------------
    def wait(self, timeout: float) -> bool:
        return self.feed.wait(timeout)

    def drain(self) -> list:
        return self.feed.drain()

    def ticked(self) -> None:
        self.feed.ticked()

    def now(self) -> float:
        return self.clock()

    # ---- clock -------------------------------------------------------------------------------------
    def _sync(self) -> None:
        while not self._stop.is_set():
            nonce = secrets.token_hex(8)
            t1 = self.clock()
            try:
                # every queryable on the key is asked (Zenoh's default asks only the "best" one: a stranger's
                # queryable declared complete would take every query and leave the follower without a clock)
                for reply in self.session.get(self._clock_key, payload=nonce.encode(), timeout=1.0,
                                              target=self._all):
                    t2 = self.clock()
                    if reply.ok is None:
                        continue
                    m = open_line(self.secret, self._clock_key, reply.ok.payload.to_bytes(), 1024)
                    if isinstance(m, str):
                        self.drops.count(m, "a clock reply")
                        continue
                    if m.get("nonce") != nonce or not _number(m, "t") or not isinstance(m.get("src"), str):
                        self.drops.count("zenoh: clock reply not for this query")
                        continue
                    if t2 - t1 > MAX_RTT:  # a reply held back (or relayed) beyond it: its offset is too uncertain
                        self.drops.count("zenoh: clock reply too slow", f"{(t2 - t1) * 1e3:.0f} ms")
                        continue
                    with self._lock:
                        p = self._probes.setdefault(m["src"], [])
                        p.append((t2 - t1, float(m["t"]) - 0.5 * (t1 + t2)))
                        del p[:-20]
                        if len(self._probes) > _KNOWN:  # servers long gone
                            self._probes.pop(next(iter(self._probes)))
                        self._estimate()
            except Exception as exc:  # noqa: BLE001 - the server is away: no new estimate
                log.debug("clock query: %s", exc)
            self._probe_now.wait(0.5)
            self._probe_now.clear()

    def _estimate(self) -> None:
        """The offset of the followed server (or, before one is followed, of any that answered)."""
        probes = self._probes.get(self._src) if self._src is not None else next(iter(self._probes.values()), None)
        if probes:
            self.rtt, self.offset = min(probes)

    # ---- frames: the network's side (Zenoh's thread) ---------------------------------------------------
    def _on_sample(self, zs) -> None:
        """Zenoh's callback: the size, then the seal (so a stranger's flood never pushes a paired line out of
        the inbox), then the body into the inbox; nothing is decoded here."""
        payload = zs.payload
        if len(payload) > self.max_bytes:
            self.drops.count("zenoh: over the size limit", f"{len(payload)} bytes > {self.max_bytes}")
            return
        data = self.secret.open(self._phone_key, payload.to_bytes())
        if data is None:
            self.drops.count("zenoh: not authenticated")
            return
        with self._inbox_ready:
            if len(self._inbox) >= INBOX:
                self._inbox.popleft()
                self.drops.count("zenoh: inbox overflow", f"the reader is {INBOX} lines behind: the oldest dropped")
            self._inbox.append(data)
            self._inbox_ready.notify()

    def _read(self) -> None:
        """The reader thread: each queued (paired) line's decoding and its place in the stream."""
        while True:
            with self._inbox_ready:
                while not self._inbox and not self._stop.is_set():
                    self._inbox_ready.wait()
                if not self._inbox:
                    return
                data = self._inbox.popleft()
            try:
                self._line(data)
            except Exception as exc:  # noqa: BLE001 - never lose the reader to one line
                self.drops.count("zenoh: line refused", str(exc))

    def _line(self, body: bytes) -> None:
        obj = _decode(body)
        if isinstance(obj, str):
            self.drops.count(obj)
            return
        if not _number(obj, "t") or not isinstance(obj.get("src"), str):
            self.drops.count("zenoh: not a version-2 trace line")
            return
        src, seq = obj["src"], obj.get("seq")
        now = self.clock()
        items = []  # (trace line for a recording sink or None, item or None)
        with self._lock:
            if src != self._src:
                if self._src is not None and now - self._last_heard < self.grace:
                    self.drops.count("zenoh: a second server on the key", f"src {src}; {self._src} is in control")
                    return
                if src not in self._probes:  # its clock is not known yet: its frames cannot be dated
                    self.drops.count("zenoh: no clock estimate yet", f"src {src}")
                    self._probe_now.set()
                    return
                t_new = float(obj["t"]) - min(self._probes[src])[1]
                if abs(t_new - now) > MAX_AGE:  # an old server's line replayed: never followed
                    self.drops.count("zenoh: too old or from the future", f"{now - t_new:+.3f} s, src {src}")
                    return
                if not isinstance(seq, int) or seq <= self._fresh.last(src):
                    self.drops.count("zenoh: repeated or out-of-order", f"seq {seq} of {src}")
                    return
                self._src = src
                self._estimate()
                log.info("zenoh: following server %s on %s", src, self.prefix)
            t = float(obj["t"]) - self.offset  # the publisher's arrival time on our clock
            if abs(t - now) > MAX_AGE:
                self.drops.count("zenoh: too old or from the future", f"{now - t:+.3f} s")
                return
            if not self._fresh.take(src, seq):
                self.drops.count("zenoh: repeated or out-of-order", f"seq {seq} after {self._fresh.last(src)}")
                return
            self._last_heard = now
            items += self._new_connection(src, obj, t)
            it = self.reader.item(dict(obj, t=t))
            if isinstance(it, LinkEvent):
                self._remote_open = it.kind == "connect"
                items.append((("event", t, it.kind, it.peer, it.code), it))
            elif "msg" in obj:
                items.append((("frame", t, obj["msg"]), it))
        with self._sink_lock:  # the tap's line first, then the item (as the local link does)
            for line, it in items:
                if self._tap:
                    if line[0] == "frame":
                        try:
                            self.feed.frame(line[1], json.dumps(line[2], allow_nan=False), line[2])
                        except ValueError:
                            pass
                    else:
                        self.feed.event(*line[1:])
                if isinstance(it, LinkEvent):
                    (self.feed.on_connect(it.peer, it.conn) if it.kind == "connect"
                     else self.feed.on_disconnect(it.peer, it.conn, it.code))
                elif it is not None:
                    self.feed.on_sample(it)

    def _new_connection(self, src: str, obj: dict, t: float) -> list:
        """The events a line of another connection than the current one implies, in order (under the lock):
        the old phone's disconnect if it was open, and the new one's connect when this line is not it."""
        conn = obj.get("conn")
        if (src, conn) == self._remote_conn:
            return []
        self._remote_conn = (src, conn)
        out, r = [], self.reader
        if self._remote_open:  # its disconnect never came (the server died, or the event was lost)
            out.append((("event", t, "disconnect", r.peer, 1006), LinkEvent(t, "disconnect", r.peer, r.conn, 1006)))
            self._remote_open = False
        if obj.get("event") != "connect":  # a frame (or a disconnect) of a connection whose connect was lost
            peer = obj.get("peer")
            it = r.item({"t": t, "event": "connect", "peer": peer if isinstance(peer, str) else ""})
            self._remote_open = True
            out.append((("event", t, "connect", it.peer, None), it))
        return out

    # ---- back to the phone, and out ------------------------------------------------------------------
    def vibrate(self, duration: float = 0.1, intensity: float = 1.0, sharpness: float = 1.0) -> bool:
        """Ask the followed server's phone to vibrate (sealed, addressed to that server's ``src``, dated on its
        clock: a recorded request is never valid for another or a restarted server); False while no server
        is followed (nothing is sent)."""
        with self._lock:
            if self.offset is None or self._src is None:
                return False
            self._haptics_seq += 1
            body = _dumps({"v": VERSION, "src": self.id, "seq": self._haptics_seq, "to": self._src,
                           "t": self.clock() + self.offset, "duration": duration, "intensity": intensity,
                           "sharpness": sharpness})
        self._haptics.put(self.secret.seal(self._haptics_key, body))
        return True

    def publish_tick(self, line: dict) -> None:
        """One TICKS line on ``<prefix>/ticks``, sealed (read it with :func:`open_line`)."""
        self._ticks.put(self.secret.seal(self._ticks_key, _dumps(dict(line, v=VERSION))))

    def close(self) -> None:
        self._stop.set()
        with self._inbox_ready:
            self._inbox_ready.notify_all()
        self._probe_now.set()
        for h in (self._sub, self._haptics, self._ticks):
            try:
                h.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._thread.join(2.0)
        self._worker.join(2.0)

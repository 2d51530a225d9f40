"""Beyond one machine: the phone's stream, the haptics and the controller's ticks over Zenoh
(``eclipse-zenoh``, pip extra ``zenoh``).

Key space, under a prefix per robot (``teledex/<robot>``, e.g. ``teledex/arm1``):

- ``<prefix>/phone``: the phone server's stream, frames and connection events in arrival order, each a
  trace line (README "Trace format": ``{"t", "msg"}`` or ``{"t", "event", "peer", "code"}``) plus
  ``"v": 1`` (this encoding's version), ``"src"`` (the publishing server's random id), ``"seq"``
  (its sequence number), ``"conn"`` (the number of phone connections the server has published, the
  current one's) and ``"peer"`` (that phone). ``t`` is the server's link clock [s]. A flood's frames that the link dropped
  unread (``over_rate``) are counted at the server and not published.
- ``<prefix>/clock``: a queryable answering ``{"v": 1, "src", "t": <the server's link clock now>}``.
- ``<prefix>/haptics``: ``{"v": 1, "duration", "intensity", "sharpness"}`` from a controller to the phone
  server, which checks the ranges and asks the phone to vibrate.
- ``<prefix>/ticks``: the controller's TICKS lines (``replay``'s, plus ``q_measured`` / ``dq_measured``
  where the robot has them) with ``"v": 1``.

Encoding: UTF-8 JSON, one object per Zenoh sample. Not the most compact, but it is the phone's own
format (a frame is passed on as the phone sent it: the bench's link suite reports its size), every
language decodes it without teledex-rt, and the consumer validates it again with the link's own
parser (the network is as hostile as the Wi-Fi).

Safety at the consumer (:class:`ZenohFeed`):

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
- **One source.** The first server heard on the key is in control; frames from another ``src`` are
  dropped (counted) until the current one has been silent for ``grace`` [s].
"""

from __future__ import annotations

import json
import logging
import secrets
import threading
import time
from typing import Callable

from ..types import LinkEvent
from .trace import LineReader
from .wire import MAX_NESTING, DropCounter, WireLimits, decode_json

log = logging.getLogger(__name__)

VERSION = 1


def _library():
    try:
        import zenoh
    except ImportError as exc:
        from ..errors import ConfigError

        raise ConfigError("--zenoh", str(exc), "the zenoh extra installed: pip install 'teledex-rt[zenoh]'") from None
    return zenoh


def open_session(connect: tuple[str, ...] = (), listen: tuple[str, ...] = (), multicast: bool = True):
    """A Zenoh session in peer mode; ``connect``/``listen``: endpoints such as ``tcp/192.168.1.5:7447``;
    ``multicast``: find peers on the LAN by Zenoh's scouting (off for explicit endpoints only)."""
    zenoh = _library()
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
        # a peer that went away (a restarted server, a partition that heals) is dialled again within 1 s
        c.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000,
                                                   "period_increase_factor": 2}))
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("scouting/multicast/enabled", "true" if multicast else "false")
    return zenoh.open(c)


def _dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class ZenohPublisher:
    """The phone server's side: a tap of the :class:`~teledex_rt.link.server.LinkServer` that publishes every
    frame and event on ``<prefix>/phone``, answers ``<prefix>/clock`` and passes ``<prefix>/haptics`` on.
    Register with ``link.add_tap(pub)`` before ``link.start()``."""

    def __init__(self, session, prefix: str, link):
        from .trace import event_line, frame_line

        self._frame_line, self._event_line = frame_line, event_line
        self.prefix, self.link = prefix.rstrip("/"), link
        self.src = secrets.token_hex(6)
        self._seq = 0
        self._conn, self._peer = 0, ""  #: the current phone connection's number (connects published) and phone
        self._lock = threading.Lock()
        self.haptics_dropped = 0
        self._pub = session.declare_publisher(f"{self.prefix}/phone")
        self._clock = session.declare_queryable(f"{self.prefix}/clock", self._on_clock)
        self._haptics = session.declare_subscriber(f"{self.prefix}/haptics", self._on_haptics)

    def _put(self, line: dict) -> None:
        with self._lock:
            self._seq += 1
            if line.get("event") == "connect":
                self._conn, self._peer = self._conn + 1, str(line.get("peer", ""))
            line.update(v=VERSION, src=self.src, seq=self._seq, conn=self._conn)
            line.setdefault("peer", self._peer)
            try:
                self._pub.put(_dumps(line))
            except ValueError:  # a frame holding inf: the trace keeps its text; so do we
                pass

    def frame(self, t: float, text, message) -> None:
        self._put(self._frame_line(t, text, message))

    def event(self, t: float, kind: str, peer: str, code: int | None = None) -> None:
        self._put(self._event_line(t, kind, peer, code))

    def _on_clock(self, query) -> None:
        query.reply(query.key_expr, _dumps({"v": VERSION, "src": self.src, "t": self.link.now()}))

    def _on_haptics(self, sample) -> None:
        try:
            m = decode_json(sample.payload.to_bytes().decode("utf-8"), 4)
            if not isinstance(m, dict) or m.get("v") != VERSION:
                raise ValueError("not a version-1 haptics message")
            self.link.vibrate(float(m["duration"]), float(m.get("intensity", 1.0)), float(m.get("sharpness", 1.0)))
        except Exception as exc:  # noqa: BLE001 - hostile input: dropped and counted, never raised here
            self.haptics_dropped += 1
            log.warning("dropped a haptics request from the network: %s", exc)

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
        session: An open Zenoh session. prefix: The robot's key prefix.
        clock: This machine's monotonic clock [s] (the control loop's).
        grace: [s] of silence after which another server may take the key.
        limits: Frame validation limits.
    """

    def __init__(self, session, prefix: str, clock: Callable[[], float] = time.monotonic, grace: float = 3.0,
                 limits: WireLimits | None = None, sink=None):
        from ..loop import LinkFeed

        self.prefix, self.clock, self.grace = prefix.rstrip("/"), clock, float(grace)
        self.session = session
        #: where the items go: a LinkFeed (default), or a RecordingFeed (it also gets each frame's and
        #: event's trace line, re-dated, as from a local link's tap)
        self.feed = sink if sink is not None else LinkFeed(maxlen=1024)
        self._tap = hasattr(self.feed, "frame") and hasattr(self.feed, "event")
        self._sink_lock = threading.Lock()
        self.drops = DropCounter()
        self.reader = LineReader(limits, self.drops)  #: the trace lines' reading (the link's parser and numbering)
        self._lock = threading.Lock()
        self._src: str | None = None
        self._seq = 0
        self._remote_conn: object = None  #: the followed server's connection number (``conn``) now
        self._last_heard = -1e9
        self._remote_open = False
        self.offset: float | None = None  #: the followed server's clock - ours [s]
        self.rtt: float | None = None  #: round trip of the estimate in use [s]
        self._probes: dict[str, list[tuple[float, float]]] = {}  #: per server: (round trip, offset)
        self._stop = threading.Event()
        self._probe_now = threading.Event()  #: a server without a clock estimate was heard: query now
        self._sub = session.declare_subscriber(f"{self.prefix}/phone", self._on_sample)
        self._haptics = session.declare_publisher(f"{self.prefix}/haptics")
        self._ticks = session.declare_publisher(f"{self.prefix}/ticks")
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
            t1 = self.clock()
            try:
                for reply in self.session.get(f"{self.prefix}/clock", timeout=1.0):
                    t2 = self.clock()
                    if reply.ok is None:
                        continue
                    m = json.loads(reply.ok.payload.to_bytes())
                    if m.get("v") == VERSION and isinstance(m.get("t"), (int, float)) and isinstance(m.get("src"), str):
                        with self._lock:
                            p = self._probes.setdefault(m["src"], [])
                            p.append((t2 - t1, float(m["t"]) - 0.5 * (t1 + t2)))
                            del p[:-20]
                            if len(self._probes) > 16:  # servers long gone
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

    # ---- frames ------------------------------------------------------------------------------------
    def _on_sample(self, zs) -> None:
        try:
            obj = decode_json(zs.payload.to_bytes().decode("utf-8"), MAX_NESTING + 1)
        except (UnicodeDecodeError, ValueError):
            self.drops.count("zenoh: not JSON")
            return
        if not isinstance(obj, dict) or obj.get("v") != VERSION or not isinstance(obj.get("t"), (int, float)):
            self.drops.count("zenoh: not a version-1 trace line")
            return
        src, seq = str(obj.get("src", "")), obj.get("seq")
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
                self._src, self._seq = src, 0
                self._estimate()
                log.info("zenoh: following server %s on %s", src, self.prefix)
            if not isinstance(seq, int) or seq <= self._seq:
                self.drops.count("zenoh: repeated or out-of-order", f"seq {seq} after {self._seq}")
                return
            self._seq = seq
            self._last_heard = now
            t = float(obj["t"]) - self.offset  # the publisher's arrival time on our clock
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
        self._haptics.put(_dumps({"v": VERSION, "duration": duration, "intensity": intensity, "sharpness": sharpness}))
        return True

    def publish_tick(self, line: dict) -> None:
        line = dict(line, v=VERSION)
        self._ticks.put(_dumps(line))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for h in (self._sub, self._haptics, self._ticks):
            try:
                h.undeclare()
            except Exception:  # noqa: BLE001
                pass

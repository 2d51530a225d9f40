"""What the ``teledex-rt`` subcommands share: the link and Zenoh options, the pipeline's options, the phone's
source of a live command (and its teardown), headless rendering, logging.

Light at import (argparse and the standard library): each helper imports what it needs when called, so
building the parser (``teledex-rt --help``) loads no heavy library.
"""

from __future__ import annotations

import argparse
import logging
import time

from ..errors import ConfigError

log = logging.getLogger("teledex_rt.cli")


def setup_logging(verbose: int) -> None:
    """``-v``: INFO, ``-vv``: DEBUG (websockets' own debug lines only at ``-vv``). Every handler redacts
    pairing tokens and session keys (:class:`teledex_rt.link.redact.SecretFilter`), at any verbosity."""
    from ..link.redact import SecretFilter

    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, SecretFilter) for f in handler.filters):
            handler.addFilter(SecretFilter())
    if verbose < 2:
        logging.getLogger("websockets").setLevel(logging.WARNING)


def link_args(p: argparse.ArgumentParser, host_flag: str = "--host", port_flag: str = "--port") -> None:
    """The phone link's options (``serve``, ``sim``, ``run``, ``record``); :func:`link_config` reads them."""
    p.add_argument(host_flag, dest=host_flag.lstrip("-"), default="0.0.0.0", help="bind address (default: every IPv4 interface)")
    p.add_argument(port_flag, dest="port", type=int, default=8888, help="TCP port (default 8888, as the app expects)")
    p.add_argument("--next-free-port", action="store_true", help="if the port is busy, take the next free one")
    p.add_argument("--stale-after", type=float, default=0.2, help="gap [s] after which the stream is stale")
    p.add_argument("--allow", action="append", default=[], metavar="ADDR",
                   help="only accept phones from this address or network (repeatable)")
    p.add_argument("--second-phone", choices=("refuse", "observe"), default="refuse",
                   help="a second phone while one is in control: refuse it, or keep it as an ignored observer")
    p.add_argument("--reconnect-grace", type=float, default=3.0, metavar="S",
                   help="after the phone's connection drops, only its address may take control for S s (default 3)")
    p.add_argument("--takeover", action="append", default=[], metavar="ADDR",
                   help="this address or network may take control during that grace anyway (repeatable)")
    p.add_argument("--web", action="store_true",
                   help="also serve the browser client (any phone, e.g. Android): HTTPS, paired by a one-time token")
    p.add_argument("--web-port", type=int, default=8889, help="the browser client's HTTPS port (default 8889)")
    p.add_argument("--max-frame-rate", type=float, default=240.0, metavar="HZ",
                   help="the phone's frames taken per second; a flood beyond is dropped unread (default 240)")


def live_args(p: argparse.ArgumentParser) -> None:
    """What every live command takes beside the link: ``--capture``, ``--no-qr``, ``--duration``."""
    p.add_argument("--capture", metavar="FILE.jsonl",
                   help="also write the raw phone stream to a trace: a new file (an existing one is refused "
                        "before anything starts, never overwritten or appended to)")
    p.add_argument("--no-qr", action="store_true", help="print the address only, no QR code")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: Ctrl-C)")


def link_config(args: argparse.Namespace, host: str, stale_after: float, capture=None):
    """The LinkConfig of the link options of :func:`link_args` (one mapping for sim, run and record)."""
    from ..link.server import LinkConfig

    return LinkConfig(host=host, port=args.port, stale_after=stale_after, second_phone=args.second_phone,
                      allow=tuple(args.allow), next_free_port=args.next_free_port, capture=capture,
                      reconnect_grace=args.reconnect_grace, takeover=tuple(args.takeover), web=args.web,
                      web_port=args.web_port, max_frame_rate=args.max_frame_rate,
                      # a browser's key opens this robot's server only (serve: its Zenoh prefix)
                      web_scope=getattr(args, "zenoh", None) or getattr(args, "robot", None) or "")


def source_prefix(args: argparse.Namespace) -> str:
    """``--source``: "" for this machine's link, else the Zenoh prefix of ``zenoh:PREFIX`` (checked: a plain
    prefix, before anything is opened or written)."""
    if args.source == "link":
        return ""
    if args.source.startswith("zenoh:") and len(args.source) > len("zenoh:"):
        from ..link.zauth import check_prefix

        return check_prefix(args.source[len("zenoh:"):], "--source")
    raise ConfigError("--source", args.source, "link, or zenoh:PREFIX (the prefix a `serve --zenoh` publishes)")


def zenoh_args(p: argparse.ArgumentParser) -> None:
    """Zenoh's options; :func:`zenoh_session` and :func:`zenoh_secret` read them."""
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh peer to connect to, e.g. tcp/192.168.1.5:7447 (repeatable)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; `serve --zenoh` "
                        "listens on tcp/0.0.0.0:7447 when no endpoint or config is given)")
    p.add_argument("--zenoh-scout", action="store_true",
                   help="Zenoh: also find peers by multicast scouting on the LAN (off by default: with it on, "
                        "a stranger on the LAN finds the stream without knowing an address)")
    p.add_argument("--zenoh-secret", metavar="PATH",
                   help="the robot's pairing secret: the file `serve --zenoh PREFIX` made (copy it to each "
                        "follower, mode 0600), or a folder of them (default ~/.config/teledex-rt/zenoh/)")
    p.add_argument("--zenoh-config", metavar="FILE.json5",
                   help="a Zenoh config file as the base of the session: TLS / mTLS endpoints, user-password "
                        "authentication, access control (docs/security.md)")
    p.add_argument("--no-multicast", action="store_true", help=argparse.SUPPRESS)  # the default now; kept


def zenoh_session(args: argparse.Namespace, serve: bool = False):
    """An open Zenoh session of :func:`zenoh_args`' options (the caller closes it). A follower (``serve``
    False) must be told where the server is: an endpoint, scouting, or a config file.

    Raises:
        ConfigError: no way to find the server, or Zenoh refuses an endpoint or the config (one line).
    """
    from ..link.zbus import DEFAULT_LISTEN, open_session

    connect, listen = tuple(args.zenoh_connect), tuple(args.zenoh_listen)
    if not (connect or listen or args.zenoh_scout or args.zenoh_config):
        if not serve:
            raise ConfigError("--zenoh-connect", "none", "the `serve --zenoh` machine's endpoint (e.g. "
                              "tcp/192.168.1.5:7447), or --zenoh-scout to find it by multicast, or --zenoh-config")
        listen = (DEFAULT_LISTEN,)
    return open_session(connect, listen, scout=args.zenoh_scout, config_file=args.zenoh_config)


def zenoh_secret(args: argparse.Namespace, prefix: str, serve: bool = False):
    """The pairing secret of ``prefix``: made on the server's first start (``serve``), read on a follower."""
    from ..link.zauth import ZenohSecret, secret_file

    path = secret_file(prefix, args.zenoh_secret)
    if serve:
        secret, made = ZenohSecret.create_or_load(path)
        log.info("zenoh: %s the pairing secret %s (fingerprint %s)", "made" if made else "using", path,
                 secret.fingerprint)
        return secret
    secret = ZenohSecret.load(path)
    log.info("zenoh: %s paired by %s (fingerprint %s: the same as the server shows)", prefix, path,
             secret.fingerprint)
    return secret


def pipeline_args(p: argparse.ArgumentParser) -> None:
    """The controller, the filter preset and the rate; :func:`build_pipeline` reads them."""
    p.add_argument("--robot", default="xarm7", help="controller name (controllers/) or .toml path")
    p.add_argument("--filter", default="default", help="filter preset (filters/) or .toml path")
    p.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default: the controller's)")


def build_pipeline(args: argparse.Namespace):
    """The pipeline of :func:`pipeline_args`' options."""
    from ..config import ControllerConfig
    from ..filter import FilterConfig
    from ..pipeline import Pipeline

    return Pipeline(ControllerConfig.load(args.robot), FilterConfig.load(args.filter), rate=args.rate)


def make_robot(args: argparse.Namespace, pipe, host: str | None = None, host_flag: str = "--host"):
    """The (not connected) robot of ``--driver`` for the pipeline's controller (at ``host``, default ``args.host``)."""
    if args.driver == "franka":
        from ..robot.franka import FrankaRobot

        host = args.host if host is None else host
        if not host:
            raise ConfigError(host_flag, host, "the robot's address (required with --driver franka)")
        return FrankaRobot(host, pipe.config.model.joints, pipe.model.lower, pipe.model.upper,
                           realtime=args.realtime, dry_run=args.dry_run)
    if args.driver == "so101":
        from ..robot.feetech import so101_robot

        if not getattr(args, "port_device", ""):
            raise ConfigError("--port", "", "the servo bus's serial device (required with --driver so101), "
                                            "e.g. /dev/ttyACM0")
        return so101_robot(pipe, args.port_device, getattr(args, "calibration", ""), dry_run=args.dry_run)
    if args.dry_run:
        raise ConfigError("--dry-run", True, "--driver franka or so101 (a simulated robot has nothing to protect)")
    from ..sim import sim_robot

    return sim_robot(pipe.config, pipe.dt, connect=False)


def check_start(pipe, robot):
    """The measured joints [rad] (an array), if the controller may start there; else
    :class:`ConfigError`/RobotError."""
    import numpy as np

    from ..robot.base import RobotError

    st = robot.read_state()
    if st.q.shape != (pipe.model.n,):
        raise RobotError(f"the robot reports {st.q.size} joints; the controller {pipe.config.name} has "
                         f"{pipe.model.n}: wrong controller file for this robot")
    ee = pipe.model.kinematics(st.q).position
    ws = pipe.config.workspace
    if np.any(ee < ws.min) or np.any(ee > ws.max):
        raise RobotError(f"the robot's EE is at {np.round(ee, 3).tolist()} m, outside the workspace "
                         f"[{np.round(ws.min, 3).tolist()}, {np.round(ws.max, 3).tolist()}] of {pipe.config.name}: "
                         "move the robot inside (guiding mode) or widen [workspace]")
    return np.array(st.q)


def pairing_line(host: str, port: int, no_qr: bool) -> str:
    """How the phone connects: the QR code and address (or the address alone with ``--no-qr``)."""
    from ..link.net import pairing_address
    from ..session import pairing_text

    addr = pairing_address(host, port)
    return pairing_text(addr) if not no_qr else f"connect to {addr.text}"


def web_text(link, bind_host: str) -> str:
    """The browser client's pairing block: QR code of the page URL (one-time token) and the certificate."""
    from ..link.net import pairing_address, qr_text

    if link.web_port is None:
        return ""
    address = pairing_address(bind_host, link.web_port).text.rsplit(":", 1)[0]
    url = link.web_url(address)
    return (f"\nAny phone's browser (Android: Chrome with ARCore for 6-DoF): scan, or open {url}\n"
            + qr_text(url)
            + f"  the page's certificate is this machine's own (self-signed): the browser asks once to trust it;\n"
            f"  check that its SHA-256 fingerprint is {link.web_fingerprint}\n"
            f"  the token works once: the page keeps a session key for reconnecting (12 h)\n")


class StateNotifier:
    """Sends the pipeline's state to a browser client when it changes (``link.notify_state``)."""

    def __init__(self, link):
        self.link, self.last = link, None

    def __call__(self, tick) -> None:
        key = (tick.status.value, tick.reason)
        if key != self.last and self.link.notify_state(*key):
            self.last = key


class PhoneSource:
    """The phone's stream of a live command (``sim``, ``run``, ``record``) and everything opened for it.

    Either this machine's link (:meth:`from_link`: ``link`` is the server, ``feed`` its listener, the clock
    the link's) or a ``serve --zenoh PREFIX`` elsewhere (:meth:`from_zenoh`: ``zfeed`` follows it over
    ``session`` on this machine's monotonic clock). :meth:`close` undoes exactly what was opened, in order.
    """

    def __init__(self, feed, clock, link=None, zfeed=None, session=None):
        self.feed, self.clock, self.link, self.zfeed, self.session = feed, clock, link, zfeed, session
        self.notify = StateNotifier(link) if link is not None else (lambda tick: None)

    @classmethod
    def from_link(cls, link, feed=None) -> PhoneSource:
        """This machine's link (not started yet), with ``feed`` as its listener (default a ``LinkFeed``)."""
        if feed is None:
            from ..loop import LinkFeed

            feed = link.add_listener(LinkFeed())
        return cls(feed, link.now, link=link)

    @classmethod
    def from_zenoh(cls, args: argparse.Namespace, prefix: str, sink=None) -> PhoneSource:
        """The stream a ``serve --zenoh PREFIX`` publishes (into ``sink`` when given, e.g. a recording feed)."""
        from ..link.zbus import ZenohFeed

        secret = zenoh_secret(args, prefix)  # before the session: a missing secret opens nothing
        session = zenoh_session(args)
        try:
            zfeed = ZenohFeed(session, prefix, secret, clock=time.monotonic, sink=sink)
        except BaseException:
            session.close()
            raise
        return cls(zfeed, time.monotonic, zfeed=zfeed, session=session)

    def start(self, host: str, no_qr: bool, web: bool, say=None) -> int | None:
        """Start the link and tell the operator how to connect (QR, browser client), through ``say`` (a
        line to stdout by default); None for Zenoh."""
        if self.link is None:
            return None
        say = say or (lambda line: print(line, flush=True))
        port = self.link.start()
        say(pairing_line(host, port, no_qr))
        if web:
            say(web_text(self.link, host))
        return port

    def close(self) -> None:
        """Stop the link, or close the Zenoh feed and its session."""
        if self.link is not None:
            self.link.stop()
        if self.zfeed is not None:
            self.zfeed.close()
        if self.session is not None:
            self.session.close()

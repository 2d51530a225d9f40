"""``teledex-rt serve`` (the phone link alone) and ``teledex-rt trace`` (what a trace holds)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from ..paths import out_file
from .common import link_args, link_config, live_args, web_text, zenoh_args, zenoh_secret, zenoh_session


def cmd_serve(args: argparse.Namespace) -> int:
    if args.capture:  # refused before anything starts (the link opens it exclusively: a race is refused too)
        out_file("--capture", args.capture, what="traces")
    secret = None
    if args.zenoh:
        from ..link.zauth import check_prefix

        check_prefix(args.zenoh, "--zenoh")
        secret = zenoh_secret(args, args.zenoh, serve=True)
    from ..link.net import pairing_address
    from ..link.server import LinkServer
    from ..session import pairing_text

    cfg = link_config(args, args.host, args.stale_after, args.capture)
    link = LinkServer(cfg)
    session = pub = None
    if args.zenoh:
        from ..link.zbus import ZenohPublisher

        session = zenoh_session(args, serve=True)
        try:
            pub = ZenohPublisher(session, args.zenoh, link, secret)
        except BaseException:
            session.close()
            raise
        link.add_tap(pub)
    try:
        port = link.start()
    except BaseException:
        if session is not None:
            session.close()
        raise
    addr = pairing_address(args.host, port)
    out = sys.stdout
    if port != args.port and args.port != 0:
        out.write(f"port {args.port} is busy: listening on port {port}\n")
    out.write(pairing_text(addr) if not args.no_qr else f"connect to: {addr.text}\n")
    if args.web:
        out.write(web_text(link, args.host))
    if args.zenoh:
        out.write(f"publishing the phone on Zenoh: {args.zenoh}/phone (clock: {args.zenoh}/clock, "
                  f"haptics from {args.zenoh}/haptics), sealed with the pairing secret {secret.path} "
                  f"(fingerprint {secret.fingerprint}): copy it to each follower (--zenoh-secret, mode 0600)\n")
    if args.capture:
        out.write(f"capturing the raw stream to {args.capture}\n")
    out.flush()
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    tty = out.isatty()
    t_end = time.monotonic() + args.duration if args.duration else float("inf")
    last_line = 0.0
    try:
        while not stop.is_set() and time.monotonic() < t_end:
            stop.wait(0.25)
            line = link.status().line()
            if tty:
                out.write("\r\x1b[2K" + line)
                out.flush()
            elif time.monotonic() - last_line >= args.status_every:
                out.write(line + "\n")
                out.flush()
                last_line = time.monotonic()
    finally:
        link.stop()
        if session is not None:
            pub.close()
            session.close()
        st = link.status()
        out.write(("\n" if tty else "") + f"stopped. {st.accepted} frames taken, drops: {st.drops or 'none'}\n")
        if pub is not None:
            out.write(f"zenoh requests refused: {pub.drops.snapshot() or 'none'}\n")
        out.flush()
    return 0


def cmd_trace(args: argparse.Namespace) -> int:
    from ..link.trace import read_trace
    from ..types import LinkEvent

    reader = read_trace(args.trace, events=True)
    samples = events = hands = new = 0
    t0 = t1 = None
    for item in reader:
        if isinstance(item, LinkEvent):
            events += 1
            print(f"{item.t:9.3f} s  {item.kind:<10} {item.peer}" + (f" code {item.code}" if item.code else ""))
            continue
        samples += 1
        hands += item.has_hand
        new += item.landmarks_new
        t0 = item.t if t0 is None else t0
        t1 = item.t
    span = (t1 - t0) if samples > 1 else 0.0
    print(f"{samples} samples over {span:.2f} s ({samples / span if span else 0:.1f} Hz), "
          f"{hands} with a hand ({new} fresh detections), {events} connection events")
    print(f"dropped: {reader.drops.snapshot() or 'none'}")
    return 0


def add_parsers(sub) -> None:
    s = sub.add_parser("serve", help="run the phone link alone: QR code, then a live status line")
    link_args(s)
    live_args(s)
    s.add_argument("--status-every", type=float, default=5.0, help="status period [s] when not on a terminal")
    s.add_argument("--zenoh", metavar="PREFIX", default="",
                   help="also publish the phone's stream on Zenoh under PREFIX (e.g. teledex/arm1), sealed with the "
                        "robot's pairing secret (made on the first start; docs/security.md)")
    zenoh_args(s)
    s.set_defaults(func=cmd_serve)

    t = sub.add_parser("trace", help="summarise a trace file")
    t.add_argument("trace")
    t.set_defaults(func=cmd_trace)

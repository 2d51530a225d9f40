"""The ``teledex-rt`` command.

    teledex-rt serve [--host H] [--port P] [--capture FILE.jsonl]   the phone link alone, with QR and status
    teledex-rt demo [--speed X] [--out DIR]                          bundled stream -> link -> MuJoCo, headless
    teledex-rt trace FILE.jsonl                                      what a trace holds
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time

from .errors import TeledexError

log = logging.getLogger("teledex_rt.cli")


def _setup_logging(verbose: int) -> None:
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if verbose < 2:
        logging.getLogger("websockets").setLevel(logging.WARNING)


def _link_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="0.0.0.0", help="bind address (default: every IPv4 interface)")
    p.add_argument("--port", type=int, default=8888, help="TCP port (default 8888, as the app expects)")
    p.add_argument("--next-free-port", action="store_true", help="if the port is busy, take the next free one")
    p.add_argument("--stale-after", type=float, default=0.2, help="gap [s] after which the stream is stale")
    p.add_argument("--allow", action="append", default=[], metavar="ADDR",
                   help="only accept phones from this address or network (repeatable)")
    p.add_argument("--second-phone", choices=("refuse", "observe"), default="refuse",
                   help="a second phone while one is in control: refuse it, or keep it as an ignored observer")


def cmd_serve(args: argparse.Namespace) -> int:
    from .link.net import pairing_address
    from .link.server import LinkConfig, LinkServer
    from .session import pairing_text

    cfg = LinkConfig(
        host=args.host, port=args.port, stale_after=args.stale_after, second_phone=args.second_phone,
        allow=tuple(args.allow), next_free_port=args.next_free_port, capture=args.capture,
    )
    link = LinkServer(cfg)
    port = link.start()
    addr = pairing_address(args.host, port)
    out = sys.stdout
    if port != args.port and args.port != 0:
        out.write(f"port {args.port} is busy: listening on port {port}\n")
    out.write(pairing_text(addr) if not args.no_qr else f"connect to: {addr.text}\n")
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
        st = link.status()
        out.write(("\n" if tty else "") + f"stopped. {st.accepted} frames taken, drops: {st.drops or 'none'}\n")
        out.flush()
    return 0


def cmd_trace(args: argparse.Namespace) -> int:
    from .link.trace import LinkEvent, read_trace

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


def cmd_demo(args: argparse.Namespace) -> int:
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"
    from .demo import run_link_demo

    summary = run_link_demo(out_dir=args.out, speed=args.speed, render=not args.no_render)
    print(summary.text())
    return 0 if summary.ok else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teledex-rt", description="Robot-side runtime for phone teleoperation.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: everything)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="run the phone link alone: QR code, then a live status line")
    _link_args(s)
    s.add_argument("--capture", metavar="FILE.jsonl", help="write every frame and connection event to a trace")
    s.add_argument("--no-qr", action="store_true", help="print the address only")
    s.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    s.add_argument("--status-every", type=float, default=5.0, help="status period [s] when not on a terminal")
    s.set_defaults(func=cmd_serve)

    d = sub.add_parser("demo", help="bundled phone stream -> link -> MuJoCo, headless; writes a plot")
    d.add_argument("--speed", type=float, default=1.0, help="playback speed of the bundled 12 s stream")
    d.add_argument("--out", default="demo-out", help="folder for the plot and the rendered frame")
    d.add_argument("--no-render", action="store_true", help="skip the MuJoCo camera frame")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("trace", help="summarise a trace file")
    t.add_argument("trace")
    t.set_defaults(func=cmd_trace)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    try:
        return args.func(args)
    except TeledexError as exc:
        print(f"teledex-rt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

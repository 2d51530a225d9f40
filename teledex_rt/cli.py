"""The ``teledex-rt`` command.

    teledex-rt serve [--host H] [--port P] [--capture FILE.jsonl]   the phone link alone, with QR and status
    teledex-rt sim --robot xarm7                                     phone -> pipeline -> MuJoCo
    teledex-rt replay TRACE --robot xarm7 --out TICKS.jsonl          the pipeline on trace time
    teledex-rt demo [--robot R] [--link] [--out DIR]                 bundled stream -> pipeline -> MuJoCo, headless
    teledex-rt retarget LANDMARKS.npy --hand allegro_right --out Q.npy   hand landmarks -> robot hand joints
    teledex-rt record --robot xarm7 --out demos.hdf5 [--task T]     record demonstrations (live, or --from-trace)
    teledex-rt replay-episode demos.hdf5 --episode N                re-run a recorded episode, compare
    teledex-rt recover demos.hdf5                                   consolidate a killed recording
    teledex-rt export demos.hdf5 --to lerobot --out DIR             a LeRobot dataset
    teledex-rt bench [--quick] [--out DIR] [--check BASELINE.json]  latency and jitter benchmarks
    teledex-rt hardware build [--preset P] --out DIR                 the printable wrist mount: STL/STEP, guide, t_ph.toml
    teledex-rt trace FILE.jsonl                                      what a trace holds
    teledex-rt run --robot fr3 --driver franka --host ROBOT [--trace T] [--out TICKS.jsonl] [--dry-run]
                                                                     phone (or a trace, real time) -> a real arm
    teledex-rt calibrate --driver so101 --port /dev/ttyACM0 --out CAL.json   an SO-101's LeRobot calibration
    teledex-rt robot check MODEL | robot new MODEL --out MY.toml    your own robot: check it, write its controller
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time

from .errors import ConfigError, TeledexError
from .paths import out_file, out_folder

log = logging.getLogger("teledex_rt.cli")


def _setup_logging(verbose: int) -> None:
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if verbose < 2:
        logging.getLogger("websockets").setLevel(logging.WARNING)


def _link_args(p: argparse.ArgumentParser, host_flag: str = "--host", port_flag: str = "--port") -> None:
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


def link_config(args: argparse.Namespace, host: str, stale_after: float, capture=None):
    """The LinkConfig of the link options of :func:`_link_args` (one mapping for sim, run and record)."""
    from .link.server import LinkConfig

    return LinkConfig(host=host, port=args.port, stale_after=stale_after, second_phone=args.second_phone,
                      allow=tuple(args.allow), next_free_port=args.next_free_port, capture=capture,
                      reconnect_grace=args.reconnect_grace, takeover=tuple(args.takeover), web=args.web,
                      web_port=args.web_port, max_frame_rate=args.max_frame_rate)


def source_prefix(args: argparse.Namespace) -> str:
    """``--source``: "" for this machine's link, else the Zenoh prefix of ``zenoh:PREFIX``."""
    if args.source == "link":
        return ""
    if args.source.startswith("zenoh:") and len(args.source) > len("zenoh:"):
        return args.source[len("zenoh:"):]
    raise ConfigError("--source", args.source, "link, or zenoh:PREFIX (the prefix a `serve --zenoh` publishes)")


def zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh peer to connect to, e.g. tcp/192.168.1.5:7447 (repeatable)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    p.add_argument("--no-multicast", action="store_true", help="Zenoh: explicit endpoints only (no LAN scouting)")


def zenoh_session(args: argparse.Namespace):
    from .link.zbus import open_session

    return open_session(tuple(args.zenoh_connect), tuple(args.zenoh_listen), multicast=not args.no_multicast)


def web_text(link, bind_host: str) -> str:
    """The browser client's pairing block: QR code of the page URL (one-time token) and the certificate."""
    from .link.net import pairing_address, qr_text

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


def cmd_serve(args: argparse.Namespace) -> int:
    from .link.net import pairing_address
    from .link.server import LinkServer
    from .session import pairing_text

    cfg = link_config(args, args.host, args.stale_after, args.capture)
    link = LinkServer(cfg)
    session = pub = None
    if args.zenoh:
        from .link.zbus import ZenohPublisher

        session = zenoh_session(args)
        pub = ZenohPublisher(session, args.zenoh, link)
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
                  f"haptics from {args.zenoh}/haptics)\n")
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


def _headless_gl() -> None:
    """Offscreen rendering through EGL when there is no display (and the user chose no backend)."""
    if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def cmd_demo(args: argparse.Namespace) -> int:
    _headless_gl()
    out_folder("--out", args.out)
    if not (0.05 <= args.speed <= 20.0):
        raise ConfigError("--speed", args.speed, "a playback speed in [0.05, 20]")
    if args.link and args.robot != "xarm7":
        raise ConfigError("--robot", args.robot, "xarm7 with --link (the Session demo drives a mocap body, no robot)")
    if args.link and args.video:
        raise ConfigError("--video", args.video, "without --link (the video is the arm demo's MuJoCo scene)")
    if args.link and args.hand:
        raise ConfigError("--hand", True, "without --link (the hand demo is the arm pipeline's)")
    if args.link:
        from .demo import run_link_demo

        summary = run_link_demo(out_dir=args.out, speed=args.speed, render=not args.no_render)
    else:
        from .demo import run_arm_demo

        if args.hand and args.robot != "xarm7":
            raise ConfigError("--hand", True, "with --robot xarm7 (the shipped hand is the Allegro on the xArm7)")
        robot = "xarm7_allegro" if args.hand else args.robot
        summary = run_arm_demo(out_dir=args.out, robot=robot, render=not args.no_render, video=args.video)
    print(summary.text())
    return 0 if summary.ok else 1


def _pipeline(args: argparse.Namespace):
    from .config import ControllerConfig
    from .filter import FilterConfig
    from .pipeline import Pipeline

    return Pipeline(ControllerConfig.load(args.robot), FilterConfig.load(args.filter), rate=args.rate)


def cmd_replay(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from .link.trace import read_trace

    _headless_gl()
    out_file("--out", args.out)
    pipe = _pipeline(args)
    robot = None
    if not args.no_sim:
        from .sim import sim_robot

        robot = sim_robot(pipe.config, pipe.dt)
    from .loop import replay

    items = list(read_trace(args.trace, events=True))
    if not any(not hasattr(it, "kind") for it in items):
        raise ConfigError("trace", args.trace, "a trace with phone samples (this one has none: "
                                               "is it a `serve --capture` file?)")
    video = None
    if args.video:
        if robot is None:
            raise ConfigError("--video", args.video, "without --no-sim (the video is the MuJoCo scene's)")
        from .video import SceneVideo

        video = SceneVideo(args.video, robot)
    times = []
    n = 0
    try:
        with open(args.out, "x", encoding="utf-8") as f:
            for tick in replay(items, pipe, robot=robot, tail=args.tail):
                f.write(json.dumps(tick.to_json(), separators=(",", ":")) + "\n")
                times.append(tick.timings.total)
                n += 1
                if video is not None:
                    if tick.target_pos is not None:
                        robot.set_target(tick.target_pos, tick.ee_quat)
                    video.tick(tick.t)
    finally:
        if video is not None:
            video.close()
    c = pipe.counters
    tt = np.array(times or [0.0]) * 1e6
    print(f"{n} ticks at {pipe.rate:.0f} Hz written to {args.out}; engaged {c.engagements}x, holds {c.holds_text()},"
          f" jumps gated {c.jumps}, IK fallbacks {c.ik_fallbacks}; tick median {np.median(tt):.0f} us,"
          f" p99 {np.percentile(tt, 99):.0f} us", file=sys.stderr)
    if robot is not None:
        robot.disconnect()
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    """Live: phone -> link -> pipeline -> MuJoCo (viewer with a display, else headless)."""
    import numpy as np

    from .link.net import pairing_address
    from .link.server import LinkServer
    from .loop import ControlLoop, LinkFeed
    from .session import pairing_text
    from .sim import sim_robot

    headless = args.headless or not os.environ.get("DISPLAY")
    if headless:
        _headless_gl()
    prefix = source_prefix(args)
    pipe = _pipeline(args)
    robot = sim_robot(pipe.config, pipe.dt)
    link = session = None
    if prefix:  # the phone's server on another machine
        from .link.zbus import ZenohFeed

        session = zenoh_session(args)
        feed = ZenohFeed(session, prefix, clock=time.monotonic)
        clock, status = time.monotonic, (lambda: f"zenoh {prefix}: drops {feed.drops.snapshot() or 'none'}")
        notify = lambda tick: None  # noqa: E731
        print(f"following Zenoh {prefix}/phone", flush=True)
    else:
        link = LinkServer(link_config(args, args.host, pipe.config.supervisor.stale_after, args.capture))
        feed = link.add_listener(LinkFeed())
        port = link.start()
        print(pairing_text(pairing_address(args.host, port)) if not args.no_qr
              else f"connect to {pairing_address(args.host, port).text}")
        if args.web:
            print(web_text(link, args.host), flush=True)
        notify = StateNotifier(link)
        clock, status = link.now, (lambda: link.status().line())
    print(f"robot {pipe.config.name} at {pipe.rate:.0f} Hz; hold the app's button to move it "
          f"(enable: {pipe.config.supervisor.enable})", flush=True)
    loop = ControlLoop(pipe, feed, robot, clock=clock)
    signal.signal(signal.SIGINT, lambda *_: loop.stop_event.set())
    signal.signal(signal.SIGTERM, lambda *_: loop.stop_event.set())
    viewer = None
    if not headless:
        import mujoco.viewer

        viewer = mujoco.viewer.launch_passive(robot.model, robot.data)
    last = [0.0]

    def on_tick(tick):
        notify(tick)
        if tick.target_pos is not None:
            robot.set_target(tick.target_pos, tick.ee_quat)
        if viewer is not None and tick.t - last[0] > 1 / 60:
            viewer.sync()
            last[0] = tick.t
        if tick.t - last[0] > 1.0 and viewer is None:
            last[0] = tick.t
            line = f"{tick.status.value:<8} {tick.reason:<18} | {status()}"
            sys.stdout.write(f"\r\x1b[2K{line}" if sys.stdout.isatty() else line + "\n")  # a log file: one per line
            sys.stdout.flush()

    try:
        stats = loop.run(duration=args.duration or None, on_tick=on_tick)
    finally:
        if link is not None:
            link.stop()
        else:
            feed.close()
            session.close()
        robot.disconnect()
        if viewer is not None:
            viewer.close()
    st = stats.summary()
    c = pipe.counters
    p, _ = pipe.model.fk(pipe.q)
    print(f"\n{st['ticks']} ticks, {st['misses']} deadline misses, period median {st['period_median_s'] * 1e3:.3f} ms,"
          f" p99 {st['period_p99_s'] * 1e3:.3f} ms; {c.samples} samples, engaged {c.engagements}x,"
          f" holds {c.holds_text()}; final EE position {np.round(p, 4).tolist()} m")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    _headless_gl()
    from .bench import SUITES, run

    suites = tuple(args.suite) if args.suite else SUITES
    for name in suites:
        if name not in SUITES:
            raise ConfigError("--suite", name, " | ".join(SUITES))
    return run(args.quick, args.out, suites, args.check)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teledex-rt", description="Robot-side runtime for phone teleoperation.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: everything)")
    from . import __version__

    p.add_argument("--version", action="version", version=f"teledex-rt {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="run the phone link alone: QR code, then a live status line")
    _link_args(s)
    s.add_argument("--capture", metavar="FILE.jsonl", help="write every frame and connection event to a trace")
    s.add_argument("--no-qr", action="store_true", help="print the address only")
    s.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    s.add_argument("--status-every", type=float, default=5.0, help="status period [s] when not on a terminal")
    s.add_argument("--zenoh", metavar="PREFIX", default="",
                   help="also publish the phone's stream on Zenoh under PREFIX (e.g. teledex/arm1)")
    zenoh_args(s)
    s.set_defaults(func=cmd_serve)

    d = sub.add_parser("demo", help="the embedded default: bundled phone stream -> pipeline -> MuJoCo, headless")
    d.add_argument("--robot", default="xarm7", help="controller name or .toml path (default xarm7)")
    d.add_argument("--hand", action="store_true",
                   help="dexterous mode: the Allegro hand on the xArm7, fingers retargeted from the stream's landmarks")
    d.add_argument("--link", action="store_true",
                   help="instead: the stream over a loopback WebSocket into the teledex-compatible Session API")
    d.add_argument("--speed", type=float, default=1.0, help="--link: playback speed of the bundled 12 s stream")
    d.add_argument("--out", default="demo-out", help="folder for the plot and the rendered frame")
    d.add_argument("--no-render", action="store_true", help="skip the MuJoCo camera frame")
    d.add_argument("--video", metavar="FILE.mp4", help="also write a video of the MuJoCo scene (30 fps)")
    d.set_defaults(func=cmd_demo)

    def pipeline_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--robot", default="xarm7", help="controller name (controllers/) or .toml path")
        p.add_argument("--filter", default="default", help="filter preset (filters/) or .toml path")
        p.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default: the controller's)")

    r = sub.add_parser("replay", help="run a trace through the pipeline on trace time; one JSON line per tick")
    r.add_argument("trace")
    pipeline_args(r)
    r.add_argument("--out", required=True, help="TICKS.jsonl to write, a new file (bit-identical on every run)")
    r.add_argument("--tail", type=float, default=1.0, help="seconds ticked after the trace ends")
    r.add_argument("--no-sim", action="store_true", help="do not step a MuJoCo robot alongside")
    r.add_argument("--video", metavar="FILE.mp4", help="also write a video of the MuJoCo scene (30 fps of trace time)")
    r.set_defaults(func=cmd_replay)

    m = sub.add_parser("sim", help="live: phone -> pipeline -> MuJoCo (viewer with a display, else headless)")
    _link_args(m)
    pipeline_args(m)
    m.add_argument("--capture", metavar="FILE.jsonl", help="also record the raw stream")
    m.add_argument("--headless", action="store_true")
    m.add_argument("--no-qr", action="store_true")
    m.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: Ctrl-C)")
    m.add_argument("--source", default="link", metavar="link|zenoh:PREFIX",
                   help="the phone's stream: this machine's link (default) or a `serve --zenoh PREFIX` elsewhere")
    zenoh_args(m)
    m.set_defaults(func=cmd_sim)

    b = sub.add_parser("bench", help="every latency/jitter benchmark: results.json, report.md, plots")
    b.add_argument("--quick", action="store_true", help="short run (CI, under a minute)")
    b.add_argument("--out", default="bench-out", help="output folder")
    b.add_argument("--suite", action="append", help="only these suites (repeatable): link e2e loop arm hand feel franka so101 zenoh")
    b.add_argument("--check", metavar="BASELINE.json", help="fail when a ratio regressed past the baseline's margin")
    b.set_defaults(func=cmd_bench)

    from .hand.cli import add_retarget_parser

    add_retarget_parser(sub)
    from .record.cli import add_record_parsers

    add_record_parsers(sub)
    from .hardware.cli import add_cli as add_hardware_parser

    add_hardware_parser(sub)

    from .onboard import add_robot_parser
    from .run import add_calibrate_parser, add_run_parser

    add_robot_parser(sub)

    add_run_parser(sub)
    add_calibrate_parser(sub)

    t = sub.add_parser("trace", help="summarise a trace file")
    t.add_argument("trace")
    t.set_defaults(func=cmd_trace)
    for sp in sub.choices.values():  # `teledex-rt serve -v` as well as `teledex-rt -v serve`
        sp.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more log output (-vv: everything)")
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

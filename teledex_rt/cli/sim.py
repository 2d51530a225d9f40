"""``teledex-rt demo``, ``replay``, ``sim`` and ``bench``: the pipeline on the bundled stream, on a trace's
time, live into MuJoCo, and the benchmarks."""

from __future__ import annotations

import argparse
import os
import signal
import sys

from ..errors import ConfigError
from ..paths import REPLACE_HELP, out_file, out_folder
from ..video import video_path
from .common import (PhoneSource, build_pipeline, link_args, link_config, live_args, pipeline_args,
                     source_prefix, zenoh_args)


#: the files ``demo`` writes into --out (the arm demo; --link: demo_link.png, demo_scene.png)
DEMO_FILES = ("demo_arm.png", "demo_arm_scene.png", "demo_link.png", "demo_scene.png")


def cmd_demo(args: argparse.Namespace) -> int:
    from ..robot.render import headless_gl

    headless_gl()
    out_folder("--out", args.out, replace=args.replace)
    if not (0.05 <= args.speed <= 20.0):
        raise ConfigError("--speed", args.speed, "a playback speed in [0.05, 20]")
    if args.link and args.robot != "xarm7":
        raise ConfigError("--robot", args.robot, "xarm7 with --link (the Session demo drives a mocap body, no robot)")
    if args.link and args.video:
        raise ConfigError("--video", args.video, "without --link (the video is the arm demo's MuJoCo scene)")
    if args.link and args.hand:
        raise ConfigError("--hand", True, "without --link (the hand demo is the arm pipeline's)")
    if args.video:
        video_path(args.video)
    if args.link:
        from ..demo import run_link_demo

        summary = run_link_demo(out_dir=args.out, speed=args.speed, render=not args.no_render)
    else:
        from ..demo import run_arm_demo

        if args.hand and args.robot != "xarm7":
            raise ConfigError("--hand", True, "with --robot xarm7 (the shipped hand is the Allegro on the xArm7)")
        robot = "xarm7_allegro" if args.hand else args.robot
        summary = run_arm_demo(out_dir=args.out, robot=robot, render=not args.no_render, video=args.video)
    print(summary.text())
    return 0 if summary.ok else 1


def cmd_replay(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from ..link.trace import read_trace
    from ..robot.render import headless_gl

    headless_gl()
    out_file("--out", args.out)
    if args.video:
        video_path(args.video)
    pipe = build_pipeline(args)
    robot = None
    if not args.no_sim:
        from ..sim import sim_robot

        robot = sim_robot(pipe.config, pipe.dt)
    from ..loop import replay

    items = list(read_trace(args.trace, events=True))
    if not any(not hasattr(it, "kind") for it in items):
        raise ConfigError("trace", args.trace, "a trace with phone samples (this one has none: "
                                               "is it a `serve --capture` file?)")
    video = None
    if args.video:
        if robot is None:
            raise ConfigError("--video", args.video, "without --no-sim (the video is the MuJoCo scene's)")
        from ..video import SceneVideo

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
    if args.capture:  # refused before anything loads (the link opens it exclusively: a race is refused too)
        out_file("--capture", args.capture, what="traces")
    import numpy as np

    from ..link.server import LinkServer
    from ..loop import ControlLoop
    from ..sim import sim_robot

    headless = args.headless or not os.environ.get("DISPLAY")
    if headless:
        from ..robot.render import headless_gl

        headless_gl()
    prefix = source_prefix(args)
    pipe = build_pipeline(args)
    robot = sim_robot(pipe.config, pipe.dt)
    try:
        if prefix:  # the phone's server on another machine
            src = PhoneSource.from_zenoh(args, prefix)
            status = lambda: f"zenoh {prefix}: drops {src.feed.drops.snapshot() or 'none'}"  # noqa: E731
            print(f"following Zenoh {prefix}/phone (pairing secret {src.zfeed.secret.fingerprint})", flush=True)
        else:
            src = PhoneSource.from_link(LinkServer(link_config(args, args.host, pipe.config.supervisor.stale_after,
                                                               args.capture)))
            status = lambda: src.link.status().line()  # noqa: E731
            src.start(args.host, args.no_qr, args.web)
    except BaseException:
        robot.disconnect()
        raise
    print(f"robot {pipe.config.name} at {pipe.rate:.0f} Hz; hold the app's button to move it "
          f"(enable: {pipe.config.supervisor.enable})", flush=True)
    loop = ControlLoop(pipe, src.feed, robot, clock=src.clock)
    signal.signal(signal.SIGINT, lambda *_: loop.stop_event.set())
    signal.signal(signal.SIGTERM, lambda *_: loop.stop_event.set())
    viewer = None
    if not headless:
        from ..robot.render import open_viewer

        viewer = open_viewer(robot)
    last = [0.0]

    def on_tick(tick):
        src.notify(tick)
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
        src.close()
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
    from ..robot.render import headless_gl

    headless_gl()
    out_folder("--out", args.out, replace=args.replace, parents=True)
    from ..bench import SUITES, run

    suites = tuple(args.suite) if args.suite else SUITES
    for name in suites:
        if name not in SUITES:
            raise ConfigError("--suite", name, " | ".join(SUITES))
    return run(args.quick, args.out, suites, args.check)


def add_parsers(sub) -> None:
    d = sub.add_parser("demo", help="the embedded default: bundled phone stream -> pipeline -> MuJoCo, headless")
    d.add_argument("--robot", default="xarm7", help="controller name or .toml path (default xarm7)")
    d.add_argument("--hand", action="store_true",
                   help="dexterous mode: the Allegro hand on the xArm7, fingers retargeted from the stream's landmarks")
    d.add_argument("--link", action="store_true",
                   help="instead: the stream over a loopback WebSocket into the teledex-compatible Session API")
    d.add_argument("--speed", type=float, default=1.0, help="--link: playback speed of the bundled 12 s stream")
    d.add_argument("--out", default="demo-out", help="folder for the plot and the rendered frame: empty or new "
                                                      "(default demo-out)")
    d.add_argument("--replace", action="store_true", help=REPLACE_HELP.format(files=", ".join(DEMO_FILES)))
    d.add_argument("--no-render", action="store_true", help="skip the MuJoCo camera frame")
    d.add_argument("--video", metavar="FILE.mp4", help="also write a video of the MuJoCo scene (30 fps)")
    d.set_defaults(func=cmd_demo)

    r = sub.add_parser("replay", help="run a trace through the pipeline on trace time; one JSON line per tick")
    r.add_argument("trace")
    pipeline_args(r)
    r.add_argument("--out", required=True, help="TICKS.jsonl to write, a new file (bit-identical on every run)")
    r.add_argument("--tail", type=float, default=1.0, help="seconds ticked after the trace ends")
    r.add_argument("--no-sim", action="store_true", help="do not step a MuJoCo robot alongside")
    r.add_argument("--video", metavar="FILE.mp4", help="also write a video of the MuJoCo scene (30 fps of trace time)")
    r.set_defaults(func=cmd_replay)

    m = sub.add_parser("sim", help="live: phone -> pipeline -> MuJoCo (viewer with a display, else headless)")
    link_args(m)
    pipeline_args(m)
    live_args(m)
    m.add_argument("--headless", action="store_true")
    m.add_argument("--source", default="link", metavar="link|zenoh:PREFIX",
                   help="the phone's stream: this machine's link (default) or a `serve --zenoh PREFIX` elsewhere")
    zenoh_args(m)
    m.set_defaults(func=cmd_sim)

    b = sub.add_parser("bench", help="every latency/jitter benchmark: results.json, report.md, plots")
    b.add_argument("--quick", action="store_true", help="short run (CI, under a minute)")
    b.add_argument("--out", default="bench-out", help="output folder: empty or new (default bench-out)")
    b.add_argument("--replace", action="store_true",
                   help=REPLACE_HELP.format(files="results.json, report.md and the plots (.png)"))
    b.add_argument("--suite", action="append", help="only these suites (repeatable): link e2e loop arm hand feel franka so101 zenoh")
    b.add_argument("--check", metavar="BASELINE.json", help="fail when a ratio regressed past the baseline's margin")
    b.set_defaults(func=cmd_bench)

"""``teledex-rt record``, ``teledex-rt replay-episode``, ``teledex-rt export``.

Wire into ``teledex_rt/cli.py``'s ``build_parser`` with one line::

    from .record.cli import add_record_parsers; add_record_parsers(sub)

Also runnable alone: ``python -m teledex_rt.record.cli record ...``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from ..errors import ConfigError

log = logging.getLogger(__name__)


def _parse_script(text: str) -> list[tuple[float, str]]:
    out = []
    for part in filter(None, (p.strip() for p in (text or "").split(","))):
        t, _, a = part.partition(":")
        try:
            tv = float(t)
        except ValueError:
            tv = None
        if tv is None or a not in ("start", "stop", "discard", "start_stop", "quit"):
            raise ConfigError("--actions", text, 'comma-separated "T:ACTION", T [s] from the start of the trace (or of '
                              "the live recording), ACTION one of start, stop, discard, start_stop, quit "
                              "(e.g. \"1.0:start,9.5:stop\")")
        if tv < 0:
            raise ConfigError("--actions", text, "times T >= 0 [s] from the start of the trace or the recording")
        out.append((tv, a))
    return out


def _build(args: argparse.Namespace, live: bool = False):
    from ..config import ControllerConfig
    from ..filter import FilterConfig
    from ..pipeline import Pipeline
    from ..sim import sim_robot
    from .episodes import DemoFile
    from .session import env_args, layout_for
    from .settings import RecordSettings

    pipe = Pipeline(ControllerConfig.load(args.robot), FilterConfig.load(args.filter), rate=args.rate)
    op = pipe.config.operator
    reserved = {getattr(op, k): k for k in ("slow", "lock_translation", "lock_rotation", "reanchor", "hand")
                if getattr(op, k)}
    settings = RecordSettings.load(args.record_config, pipe.config.supervisor.enable, reserved)
    q_start = None
    if args.driver == "sim":
        robot = sim_robot(pipe.config, pipe.dt)
    else:  # a real arm: checked against the controller at connect; the pipeline starts where it is
        from ..run import check_start, make_robot

        if settings.cameras.names:
            raise ConfigError("cameras.names", list(settings.cameras.names),
                              "[] with --driver franka (the cameras are the MuJoCo scene's: --driver sim)")
        args.dry_run = False
        robot = make_robot(args, pipe, host=args.robot_host, host_flag="--robot-host")
        robot.connect()
        try:
            q_start = check_start(pipe, robot)
        except BaseException:
            robot.disconnect()
            raise
        pipe.reset(q_start)
    cameras = None
    if settings.cameras.names:
        from .cameras import CameraRig, CameraWorker

        # live: rendered on their own thread, so the cameras never slow the control loop
        cameras = (CameraWorker if live else CameraRig)(robot, settings.cameras, pipe.config.model.ee_frame)
    try:
        demo = DemoFile(args.out, env_args(pipe, args.filter, args.driver, q_start), layout_for(pipe, robot, settings),
                        compression=settings.compression, flush_period=settings.flush_period)
    except BaseException:
        robot.disconnect()
        raise
    return pipe, settings, robot, cameras, demo


def _say(line: str) -> None:
    print(line, flush=True)


def cmd_record(args: argparse.Namespace) -> int:
    """Record episodes: live from the phone, or offline ``--from-trace`` on trace time."""
    from ..cli import _headless_gl

    _headless_gl()
    from .session import Recorder

    script = _parse_script(args.actions)
    if args.from_trace:
        from .session import read_trace_lines, run_offline

        lines = read_trace_lines(args.from_trace)
        if not lines:
            raise ConfigError("--from-trace", args.from_trace, "a trace with phone frames (this one is empty)")
        t0, span = lines[0][0], lines[-1][0] - lines[0][0]
        for t, a in script:  # relative to the trace's start (a capture starts at the server's uptime)
            if t > span + args.tail:
                _say(f"warning: --actions {t:g}:{a} is after the end of the trace ({span:.2f} s + {args.tail:g} s "
                     "tail): it will not happen")
        script = [(t + t0, a) for t, a in script]
        pipe, settings, robot, cameras, demo = _build(args)
        rec = Recorder(pipe, robot, demo, settings, task=args.task, cameras=cameras, script=script, notify=_say)
        try:
            for _ in run_offline(lines, pipe, robot, rec, tail=args.tail):
                pass
        finally:
            summary = rec.finish()
            robot.disconnect()
        _say(summary.text() + f" -> {args.out}")
        return 0 if not summary.error else 1

    from ..link.net import pairing_address
    from ..loop import ControlLoop
    from ..session import pairing_text
    from .operator import KeyboardInput
    from .session import RecordingFeed, RecordingLinkServer

    from ..cli import source_prefix

    prefix = source_prefix(args)
    pipe, settings, robot, cameras, demo = _build(args, live=True)
    feed = RecordingFeed(capture=args.capture)
    link = zfeed = zsession = None
    try:
        if prefix:  # the phone's server is elsewhere: its stream over Zenoh
            import time

            from ..cli import zenoh_session
            from ..link.zbus import ZenohFeed

            zsession = zenoh_session(args)
            zfeed = ZenohFeed(zsession, prefix, sink=feed)
            vibrate, clock = zfeed.vibrate, time.monotonic
        else:
            from ..cli import link_config

            link = RecordingLinkServer(link_config(args, args.host, pipe.config.supervisor.stale_after), feed)
            vibrate, clock = link.vibrate, link.now
    except BaseException:
        demo.close()
        robot.disconnect()
        raise
    keyboard = KeyboardInput() if settings.keyboard else None
    now = clock()  # --actions are seconds from here
    rec = Recorder(pipe, robot, demo, settings, task=args.task, vibrate=vibrate, cameras=cameras,
                   keyboard=keyboard, script=[(t + now, a) for t, a in script], notify=_say)
    loop = ControlLoop(pipe, feed, robot, clock=clock, start_from_measured=False)  # started at connect
    if link is not None:
        try:
            port = link.start()
        except BaseException:
            rec.finish()
            raise
        _say(pairing_text(pairing_address(args.host, port)) if not args.no_qr else f"connect to {pairing_address(args.host, port).text}")
        _say(f"listening on port {port}; recording to {args.out}; task: {args.task or '-'}")
    else:
        _say(f"following Zenoh {prefix}/phone; recording to {args.out}; task: {args.task or '-'}")
    b = settings.buttons
    binds = ", ".join(f"{a} = {bd.text()}" for a, bd in b.bindings.items()) or "none"
    keys = " keys: s start, e end (keep), d discard, q quit;" if keyboard is not None and keyboard.start() else ""
    _say(f"engage: {pipe.config.supervisor.enable}; episode buttons: {binds};{keys} Ctrl-C ends")
    signal.signal(signal.SIGINT, lambda *_: loop.stop_event.set())
    signal.signal(signal.SIGTERM, lambda *_: loop.stop_event.set())

    from ..cli import StateNotifier, web_text

    if args.web and link is not None:
        _say(web_text(link, args.host))
    notify = StateNotifier(link) if link is not None else (lambda tick: None)

    def on_tick(tick):
        notify(tick)
        rec.on_tick(tick, feed.lines, feed.items)
        if tick.target_pos is not None and hasattr(robot, "set_target"):  # MuJoCo's target marker
            robot.set_target(tick.target_pos, tick.ee_quat)
        if rec.quit.is_set():
            loop.stop_event.set()

    try:
        loop.run(duration=args.duration or None, on_tick=on_tick)
    finally:
        if keyboard is not None:
            keyboard.stop()
        if link is not None:
            link.stop()
        else:
            zfeed.close()
            zsession.close()
            feed.close()
        summary = rec.finish()
        robot.disconnect()
    _say(summary.text() + f" -> {args.out}")
    return 0 if not summary.error else 1


def cmd_replay_episode(args: argparse.Namespace) -> int:
    from ..cli import _headless_gl

    _headless_gl()
    from .replay import replay_episode

    rep = replay_episode(args.file, args.episode, video=args.video)
    _say(rep.text())
    return 0 if rep.exact else 1


def cmd_export(args: argparse.Namespace) -> int:
    from .export import export_lerobot

    info = export_lerobot(args.file, args.out, repo_id=args.repo_id, fps=args.fps)
    _say(info)
    return 0


def add_record_parsers(sub) -> None:
    """Add ``record``, ``replay-episode`` and ``export`` to the ``teledex-rt`` subparsers."""
    from ..cli import _link_args

    r = sub.add_parser("record", help="record demonstration episodes (phone buttons / keyboard) into HDF5")
    _link_args(r)
    r.add_argument("--robot", default="xarm7", help="controller name (controllers/) or .toml path")
    r.add_argument("--filter", default="default", help="filter preset (filters/) or .toml path")
    r.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default: the controller's)")
    r.add_argument("--out", required=True, help="the .hdf5 file (robomimic layout; appended to if it exists)")
    r.add_argument("--task", default="", help="task text stored with each episode")
    r.add_argument("--record-config", default=None, metavar="FILE.toml",
                   help="buttons, cameras, haptics (default: teledex_rt/record/defaults.toml)")
    r.add_argument("--from-trace", metavar="TRACE.jsonl", help="offline: the phone stream from a trace, trace time")
    r.add_argument("--actions", default="",
                   help='scheduled episode actions "T:ACTION,...", T [s] from the start of the trace or the recording '
                        '(e.g. "1:start,9:stop")')
    r.add_argument("--tail", type=float, default=1.0, help="--from-trace: seconds ticked after the trace ends")
    r.add_argument("--capture", metavar="FILE.jsonl", help="live: also write the raw stream to a trace")
    r.add_argument("--no-qr", action="store_true")
    r.add_argument("--duration", type=float, default=0.0, help="live: stop after this many seconds (0: Ctrl-C)")
    r.add_argument("--source", default="link", metavar="link|zenoh:PREFIX",
                   help="live: the phone's stream from this machine's link (default) or a `serve --zenoh PREFIX`")
    r.add_argument("--driver", choices=("sim", "franka"), default="sim",
                   help="sim (MuJoCo, default) or franka (a real arm through pylibfranka, measured state recorded)")
    r.add_argument("--robot-host", dest="robot_host", default="", help="--driver franka: the robot's address")
    r.add_argument("--realtime", choices=("enforce", "ignore"), default="enforce",
                   help="--driver franka: libfranka's real-time check (ignore: a simulator only)")
    from ..cli import zenoh_args

    zenoh_args(r)
    r.set_defaults(func=cmd_record)

    p = sub.add_parser("replay-episode", help="re-run an episode's phone stream through the pipeline and compare")
    p.add_argument("file")
    p.add_argument("--episode", type=int, required=True, help="N of data/demo_N")
    p.add_argument("--video", metavar="FILE.mp4", help="also write a video of the replayed episode's MuJoCo scene")
    p.set_defaults(func=cmd_replay_episode)

    e = sub.add_parser("export", help="export a demonstration file (to a LeRobot dataset)")
    e.add_argument("file")
    e.add_argument("--to", choices=("lerobot",), required=True)
    e.add_argument("--out", required=True, help="dataset folder (must not exist)")
    e.add_argument("--repo-id", default="local/teledex", help="LeRobot repo id stored in the dataset")
    e.add_argument("--fps", type=float, default=30.0, help="frames per second of the exported dataset")
    e.set_defaults(func=cmd_export)


def main(argv: list[str] | None = None) -> int:
    """``python -m`` entry: the ``teledex-rt`` command (which includes these subcommands)."""
    from ..cli import main as teledex_main

    return teledex_main(argv)


if __name__ == "__main__":
    sys.exit(main())

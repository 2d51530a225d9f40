"""``teledex-rt record``, ``teledex-rt replay-episode``, ``teledex-rt export``.

Wired into ``teledex_rt/cli/__init__.py``'s ``build_parser`` with::

    from .record.cli import add_record_parsers; add_record_parsers(sub)

Also runnable alone: ``python -m teledex_rt.record.cli record ...``.
"""

from __future__ import annotations

import argparse
import logging
import os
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


def _build(args: argparse.Namespace, live: bool = False, name: str = "", shared=None):
    """The pipeline, settings, robot, cameras and the demo file (or, with ``shared``, the channel of robot
    ``name`` in that :class:`DemoFile`) of one robot."""
    from ..cli.common import build_pipeline
    from ..sim import sim_robot
    from .episodes import DemoFile
    from .session import env_args, layout_for
    from .settings import RecordSettings

    pipe = build_pipeline(args)
    op = pipe.config.operator
    reserved = {getattr(op, k): k for k in ("slow", "lock_translation", "lock_rotation", "reanchor", "hand")
                if getattr(op, k)}
    settings = RecordSettings.load(args.record_config, pipe.config.supervisor.enable, reserved)
    q_start = None
    if args.driver == "sim":
        robot = sim_robot(pipe.config, pipe.dt)
    else:  # a real arm: checked against the controller at connect; the pipeline starts where it is
        from ..cli.common import check_start, make_robot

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
        from ..robot.cameras import CameraRig, CameraWorker

        # live: rendered on their own thread, so the cameras never slow the control loop
        cameras = (CameraWorker if live else CameraRig)(robot, settings.cameras, pipe.config.model.ee_frame)
    try:
        ea, layout = env_args(pipe, args.filter, args.driver, q_start), layout_for(pipe, robot, settings)
        demo = (shared.add_robot(name, ea, layout) if shared is not None else
                DemoFile(args.out, ea, layout, compression=settings.compression, flush_period=settings.flush_period,
                         name=name))
    except BaseException:
        robot.disconnect()
        raise
    return pipe, settings, robot, cameras, demo


def _say(line: str) -> None:
    print(line, flush=True)


def cmd_record(args: argparse.Namespace) -> int:
    """Record episodes: live from the phone, or offline ``--from-trace`` on trace time."""
    from ..robot.render import headless_gl

    if args.capture:  # refused before the recording file is opened (never overwritten)
        from ..paths import out_file

        out_file("--capture", args.capture, what="traces")
    headless_gl()
    script = _parse_script(args.actions)
    sources, robots = args.source or ["link"], args.robot or ["xarm7"]
    if len(sources) > 1 or args.name:
        return _record_robots(args, sources, robots, script)
    if len(robots) > 1:
        raise ConfigError("--robot", " ".join(robots), "one --robot per --source zenoh:PREFIX (several robots are "
                          "recorded from several Zenoh sources), or a single --robot")
    args.source, args.robot = sources[0], robots[0]
    return _record_from_trace(args, script) if args.from_trace else _record_live(args, script)


def _record_from_trace(args: argparse.Namespace, script) -> int:
    """``record --from-trace``: the trace replayed on trace time through the pipeline and MuJoCo robot,
    recorded as if live (``--actions`` relative to the trace's start)."""
    from .session import Recorder, read_trace_lines, run_offline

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


def _record_live(args: argparse.Namespace, script) -> int:
    """``record`` live: this machine's link (or a Zenoh source) -> pipeline -> robot, recorded; Ctrl-C ends."""
    from ..cli.common import PhoneSource, link_config, source_prefix
    from ..loop import ControlLoop
    from .operator import KeyboardInput
    from .session import Recorder, RecordingFeed, RecordingLinkServer

    prefix = source_prefix(args)
    if prefix:  # the pairing secret and a way to the server, before the recording is opened
        from ..cli.common import zenoh_secret, zenoh_session

        zenoh_secret(args, prefix)
        if not (args.zenoh_connect or args.zenoh_listen or args.zenoh_scout or args.zenoh_config):
            zenoh_session(args)  # raises the one-line error naming --zenoh-connect
    pipe, settings, robot, cameras, demo = _build(args, live=True)
    try:
        feed = RecordingFeed(capture=args.capture)  # inside: a refused capture closes the recording too
        if prefix:  # the phone's server is elsewhere: its stream over Zenoh
            src = PhoneSource.from_zenoh(args, prefix, sink=feed)
            vibrate = src.zfeed.vibrate
        else:
            link = RecordingLinkServer(link_config(args, args.host, pipe.config.supervisor.stale_after), feed)
            src, vibrate = PhoneSource.from_link(link, feed), link.vibrate
    except BaseException:
        demo.close()
        robot.disconnect()
        raise
    keyboard = KeyboardInput() if settings.keyboard else None
    now = src.clock()  # --actions are seconds from here
    rec = Recorder(pipe, robot, demo, settings, task=args.task, vibrate=vibrate, cameras=cameras,
                   keyboard=keyboard, script=[(t + now, a) for t, a in script], notify=_say)
    loop = ControlLoop(pipe, feed, robot, clock=src.clock, start_from_measured=False)  # started at connect
    if src.link is not None:
        try:
            port = src.start(args.host, args.no_qr, args.web, say=_say)
        except BaseException:
            rec.finish()
            raise
        _say(f"listening on port {port}; recording to {args.out}; task: {args.task or '-'}")
    else:
        _say(f"following Zenoh {prefix}/phone (pairing secret {src.zfeed.secret.fingerprint}); recording to "
             f"{args.out}; task: {args.task or '-'}")
    b = settings.buttons
    binds = ", ".join(f"{a} = {bd.text()}" for a, bd in b.bindings.items()) or "none"
    keys = " keys: s start, e end (keep), d discard, q quit;" if keyboard is not None and keyboard.start() else ""
    _say(f"engage: {pipe.config.supervisor.enable}; episode buttons: {binds};{keys} Ctrl-C ends")
    signal.signal(signal.SIGINT, lambda *_: loop.stop_event.set())
    signal.signal(signal.SIGTERM, lambda *_: loop.stop_event.set())

    record_tick = _recording_tick(rec, feed, robot, loop)

    def on_tick(tick):
        src.notify(tick)
        record_tick(tick)

    try:
        loop.run(duration=args.duration or None, on_tick=on_tick)
    finally:
        if keyboard is not None:
            keyboard.stop()
        src.close()
        feed.close()  # the link's server closes it too (closing twice is harmless)
        summary = rec.finish()
        robot.disconnect()
    _say(summary.text() + f" -> {args.out}")
    return 0 if not summary.error else 1


def _recording_tick(rec, feed, robot, loop):
    """The live loop's ``on_tick`` for one recorded robot: record the tick with the lines and items fed
    before it, move MuJoCo's target marker, stop the loop when the recorder quits."""

    def on_tick(tick):
        rec.on_tick(tick, feed.lines, feed.items)
        if tick.target_pos is not None and hasattr(robot, "set_target"):  # the marker only: no physics
            robot.set_target(tick.target_pos, tick.ee_quat)
        if rec.quit.is_set():
            loop.stop_event.set()

    return on_tick


def _stations_args(args: argparse.Namespace, sources: list[str], robots: list[str]):
    """The Zenoh prefixes, controller names and robot names of a recording of several robots, checked
    (one line naming the flag on a mismatch)."""
    from ..cli.common import source_prefix
    from .episodes import check_robot_name

    prefixes = []
    for src in sources:
        prefix = source_prefix(argparse.Namespace(source=src))
        if not prefix:
            raise ConfigError("--source", src, "zenoh:PREFIX for every robot of a recording of several (or named) robots (this "
                              "machine's link serves one phone: record it alone)")
        prefixes.append(prefix.rstrip("/"))
    if len(robots) == 1:
        robots = robots * len(sources)
    if len(robots) != len(sources):
        raise ConfigError("--robot", " ".join(robots), f"one --robot for all, or one per --source ({len(sources)})")
    names = args.name or [p.rsplit("/", 1)[-1] for p in prefixes]
    if len(names) != len(sources):
        raise ConfigError("--name", " ".join(names), f"one --name per --source ({len(sources)})")
    for n in names:
        check_robot_name(n)
    if len(set(names)) != len(names) or len(set(prefixes)) != len(prefixes):
        raise ConfigError("--name" if len(set(names)) != len(names) else "--source", " ".join(names),
                          "a distinct name and a distinct Zenoh prefix per robot")
    for flag, value, why in (("--from-trace", args.from_trace, "a recording of one robot"),
                             ("--capture", args.capture, "a recording of one robot (each `serve` can --capture)"),
                             ("--driver", None if args.driver == "sim" else args.driver,
                              "sim when recording several robots in one process (a real arm: record it where it is)")):
        if value:
            raise ConfigError(flag, value, why)
    return prefixes, robots, names


def _build_stations(args: argparse.Namespace, stations_args, zsession, secrets, script):
    """One station per robot (pipeline, MuJoCo robot, Zenoh feed, recorder, control loop) in one shared
    file; on any failure, everything built so far is closed again. Returns (stations, the file)."""
    import time

    from ..link.zbus import ZenohFeed
    from ..loop import ControlLoop
    from .session import Recorder, RecordingFeed

    stations: list[dict] = []
    demo = None
    try:
        for src, prefix, robot_name, name in stations_args:
            a = argparse.Namespace(**vars(args))
            a.robot, a.source = robot_name, src
            pipe, settings, robot, cameras, ch = _build(a, live=True, name=name, shared=demo)
            if demo is None:
                demo, ch = ch, ch.robots[0]
            feed = RecordingFeed()
            st = dict(name=name, prefix=prefix, pipe=pipe, robot=robot, feed=feed, error=None)
            stations.append(st)
            st["zfeed"] = ZenohFeed(zsession, prefix, secrets[prefix], sink=feed)
            now = time.monotonic()
            st["rec"] = Recorder(pipe, robot, ch, settings, task=args.task, vibrate=st["zfeed"].vibrate,
                                 cameras=cameras, script=[(t + now, x) for t, x in script],
                                 notify=lambda line, n=name: _say(f"{n}: {line}"))
            st["loop"] = ControlLoop(pipe, feed, robot, clock=time.monotonic, start_from_measured=False)
    except BaseException:
        for st in stations:
            if "zfeed" in st:
                st["zfeed"].close()
            if "rec" in st:
                st["rec"].finish()
            st["robot"].disconnect()
        if demo is not None:
            demo.close()
        zsession.close()
        raise
    return stations, demo


def _record_robots(args: argparse.Namespace, sources: list[str], robots: list[str], script) -> int:
    """Several robots recorded into one file: each follows its own ``serve --zenoh PREFIX`` with its own
    pipeline and MuJoCo robot on its own thread; the episodes share one numbering and carry the robot's
    name (``robot_name``, ``mask/<name>``)."""
    import threading

    from ..cli.common import zenoh_secret, zenoh_session

    prefixes, robots, names = _stations_args(args, sources, robots)
    if args.zenoh_secret and not os.path.isdir(args.zenoh_secret):  # one file cannot pair several robots
        raise ConfigError("--zenoh-secret", args.zenoh_secret, "a folder holding each robot's secret file "
                          f"({', '.join(p.replace('/', '+') + '.secret' for p in prefixes)}) when recording several")
    secrets = {p: zenoh_secret(args, p) for p in prefixes}  # each robot's own pairing secret, before the file
    zsession = zenoh_session(args)
    stations, demo = _build_stations(args, zip(sources, prefixes, robots, names), zsession, secrets, script)
    for st in stations:
        _say(f"{st['name']}: {st['pipe'].config.name} following Zenoh {st['prefix']}/phone (pairing secret "
             f"{st['zfeed'].secret.fingerprint})")
    _say(f"recording {len(stations)} robots to {args.out}; task: {args.task or '-'}; engage: "
         f"{stations[0]['pipe'].config.supervisor.enable}; episodes from each robot's phone buttons; Ctrl-C ends")

    def stop_all(*_):
        for st in stations:
            st["loop"].stop_event.set()

    signal.signal(signal.SIGINT, stop_all)
    signal.signal(signal.SIGTERM, stop_all)

    def drive(st: dict) -> None:
        loop = st["loop"]
        try:  # this robot's operator quits (or its recording fails): this loop stops, the others go on
            loop.run(duration=args.duration or None, on_tick=_recording_tick(st["rec"], st["feed"], st["robot"], loop))
        except BaseException as exc:  # noqa: BLE001 - reported after every robot stopped
            st["error"] = exc
            stop_all()

    threads = [threading.Thread(target=drive, args=(st,), name=f"record-{st['name']}", daemon=True)
               for st in stations]
    try:
        for th in threads:
            th.start()
        while any(th.is_alive() for th in threads):
            for th in threads:
                th.join(0.2)
    finally:
        stop_all()
        for th in threads:
            th.join(5.0)
        summaries = []
        for st in stations:
            st["zfeed"].close()
            st["feed"].close()
            summaries.append((st["name"], st["rec"].finish()))
            st["robot"].disconnect()
        zsession.close()
        demo.close()
    for name, summary in summaries:
        _say(f"{name}: {summary.text()}")
    _say(f"-> {args.out}")
    for st in stations:
        if st["error"] is not None:
            raise st["error"]
    return 0 if not any(s.error for _, s in summaries) else 1


def cmd_replay_episode(args: argparse.Namespace) -> int:
    from ..robot.render import headless_gl

    headless_gl()
    from .replay import replay_episode

    rep = replay_episode(args.file, args.episode, video=args.video)
    _say(rep.text())
    return 0 if rep.exact else 1


def cmd_recover(args: argparse.Namespace) -> int:
    """Consolidate a recording whose recorder was killed (the one command that rewrites it on request)."""
    import os

    from .episodes import _open_read, recover

    if not os.path.exists(args.file) and not os.path.isdir(os.path.abspath(args.file) + ".parts"):
        raise ConfigError("FILE", args.file, "a recording (.hdf5) that exists")
    done = recover(args.file)
    with _open_read(args.file) as f:
        n = len(f["data"]) if "data" in f else 0
        inc = sorted(f["incomplete"]) if "incomplete" in f else []
    _say(f"{args.file}: {'consolidated' if done else 'nothing to recover (closed cleanly)'}; {n} episodes"
         + (f"; incomplete: {', '.join(inc)}" if inc else ""))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from .export import export_lerobot

    info = export_lerobot(args.file, args.out, repo_id=args.repo_id, fps=args.fps)
    _say(info)
    return 0


def add_record_parsers(sub) -> None:
    """Add ``record``, ``replay-episode`` and ``export`` to the ``teledex-rt`` subparsers."""
    from ..cli.common import link_args, live_args, zenoh_args

    r = sub.add_parser("record", help="record demonstration episodes (phone buttons / keyboard) into HDF5")
    link_args(r)
    r.add_argument("--robot", action="append", default=None,
                   help="controller name (controllers/) or .toml path (default xarm7); repeat, one per --source, "
                        "to record several robots")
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
    live_args(r)  # live only: --capture, --no-qr, --duration
    r.add_argument("--source", action="append", default=None, metavar="link|zenoh:PREFIX",
                   help="live: the phone's stream from this machine's link (default) or a `serve --zenoh PREFIX`; "
                        "repeat (zenoh: only) to record several robots into one file")
    r.add_argument("--name", action="append", default=None,
                   help="several robots: each one's name in the file (robot_name, mask/NAME; default: the last "
                        "part of its prefix, teledex/arm1 -> arm1)")
    r.add_argument("--driver", choices=("sim", "franka"), default="sim",
                   help="sim (MuJoCo, default) or franka (a real arm through pylibfranka, measured state recorded)")
    r.add_argument("--robot-host", dest="robot_host", default="", help="--driver franka: the robot's address")
    r.add_argument("--realtime", choices=("enforce", "ignore"), default="enforce",
                   help="--driver franka: libfranka's real-time check (ignore: a simulator only)")
    zenoh_args(r)
    r.set_defaults(func=cmd_record)

    p = sub.add_parser("replay-episode", help="re-run an episode's phone stream through the pipeline and compare")
    p.add_argument("file")
    p.add_argument("--episode", type=int, required=True, help="N of data/demo_N")
    p.add_argument("--video", metavar="FILE.mp4", help="also write a video of the replayed episode's MuJoCo scene")
    p.set_defaults(func=cmd_replay_episode)

    c = sub.add_parser("recover", help="consolidate a recording whose recorder was killed (keeps every finished episode)")
    c.add_argument("file")
    c.set_defaults(func=cmd_recover)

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

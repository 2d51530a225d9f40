"""``teledex-rt run``: the live phone, or a recorded trace played in real time, through the
pipeline into a robot through its driver.

    teledex-rt run --robot fr3 --driver franka --host 172.16.0.2 [--trace T.jsonl] [--out TICKS.jsonl]
    teledex-rt run --robot fr3 --driver franka --host 172.16.0.2 --dry-run   # connect, read, compute; send nothing
    teledex-rt run --robot so101 --driver so101 --port /dev/ttyACM0 --calibration CAL.json   # an SO-101
    teledex-rt run --robot xarm7 --driver sim --trace T.jsonl                # the same loop on MuJoCo

At connect the driver checks the robot against the controller (joint count, the measured joints
inside the configured limits, the EE inside the workspace) and refuses otherwise; the pipeline
starts from the measured joints. TICKS lines are ``replay``'s plus ``q_measured``, ``dq_measured``
(the robot's reading that cycle), ``sent`` (False in a dry run or while the robot is in a fault)
and, where the driver rate-limited the step to the robot's own limits, ``q_sent``.
Any error is one line on stderr and exit status 2; Ctrl-C brakes to rest, then ends the motion.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys

import numpy as np

from ..errors import ConfigError
from ..paths import out_file
from .common import (PhoneSource, build_pipeline, check_start, link_args, link_config, live_args, make_robot,
                     source_prefix, zenoh_args, zenoh_secret, zenoh_session)

log = logging.getLogger(__name__)

DRIVERS = ("franka", "so101", "sim")


def cmd_run(args: argparse.Namespace) -> int:
    """``teledex-rt run``: the arguments checked before anything connects, then the robot, the phone's
    source, the loop until Ctrl-C (or the trace's end, or ``--duration``), and a summary line."""
    from ..loop import ControlLoop, TraceFeed
    from ..robot.render import headless_gl

    if args.out:  # refused before anything loads or connects (never overwritten)
        out_file("--out", args.out, what="ticks")
    if args.capture:
        out_file("--capture", args.capture, what="traces")
    headless_gl()
    pipe = build_pipeline(args)
    robot = make_robot(args, pipe)
    prefix = source_prefix(args)
    ros_ns = _check_run_args(args, pipe, robot, prefix)
    out = _new_ticks_file(args)
    src = ros = None
    try:
        robot.connect()
        q0 = check_start(pipe, robot)
        pipe.reset(q0)
        src, where = _open_source(args, pipe, prefix)
        if ros_ns is not None:
            ros = _ros2_publisher(args, pipe, src, ros_ns)
        mode = "DRY RUN: nothing is sent" if args.dry_run else f"enable: {pipe.config.supervisor.enable}"
        print(f"{pipe.config.name} via {args.driver} at {pipe.rate:.0f} Hz from {where}; start "
              f"q = {np.round(q0, 3).tolist()} rad; {mode}; Ctrl-C {'brakes and stops' if robot.real else 'stops'}",
              flush=True)
        loop = ControlLoop(pipe, src.feed, robot, clock=src.clock)
        loop.measure = out is not None or ros is not None
        signal.signal(signal.SIGINT, lambda *_: loop.stop_event.set())
        signal.signal(signal.SIGTERM, lambda *_: loop.stop_event.set())
        if isinstance(src.feed, TraceFeed):
            src.feed.start()
        stats = loop.run(duration=args.duration or None, on_tick=_on_tick(args, loop, robot, src, out, ros))
    finally:
        if src is not None and isinstance(src.feed, TraceFeed):
            src.feed.stop()
        if ros is not None:
            ros.close()
        if src is not None:
            src.close()
        robot.disconnect()
        if out is not None:
            empty = out.tell() == 0
            out.close()
            if empty:  # our own new file, and the run ended before a tick: leave no empty file behind
                import os

                os.unlink(args.out)
    st = stats.summary()
    c = pipe.counters
    print(f"{st['ticks']} ticks, {st['misses']} missed periods ({st['lost_cycles']} robot cycles without a command), "
          f"period median {st['period_median_s'] * 1e3:.3f} ms, p99 {st['period_p99_s'] * 1e3:.3f} ms, max "
          f"{st['period_max_s'] * 1e3:.3f} ms; {c.samples} samples, engaged {c.engagements}x, holds {c.holds_text()};"
          f" robot faults {st['faults']}, recovered {st['recoveries']}, rate-limited commands {st['limited']}",
          flush=True)
    if src.zfeed is not None:  # what the network sent that was not followed (strangers, replays, floods)
        print(f"zenoh lines dropped: {src.zfeed.drops.snapshot() or 'none'}", flush=True)
    return 0


def _check_run_args(args: argparse.Namespace, pipe, robot, prefix: str) -> str | None:
    """Everything ``run`` can refuse before a robot is connected; the ROS 2 namespace with ``--ros2``."""
    if robot.rate is not None and args.rate is None and abs(pipe.rate - robot.rate) > 1e-9:
        raise ConfigError("rate", pipe.rate, f"{robot.rate:g} Hz for --driver {args.driver} (controller "
                                             f"{pipe.config.name}: set rate = {robot.rate:g})")
    if args.trace and prefix:
        raise ConfigError("--trace", args.trace, "without --source (a trace is the stream; so is the Zenoh source)")
    if prefix:  # the pairing secret and a way to the server, before a robot is connected
        zenoh_secret(args, prefix)
        if not (args.zenoh_connect or args.zenoh_listen or args.zenoh_scout or args.zenoh_config):
            zenoh_session(args)  # raises the one-line error naming --zenoh-connect
    if not args.ros2:
        return None
    from ..link.ros2 import check_namespace, type_store

    ros_ns = check_namespace(args.ros2_namespace or prefix or f"teledex/{pipe.config.name}")
    if not 0 <= args.ros2_domain <= 232:
        raise ConfigError("--ros2-domain", args.ros2_domain, "a ROS 2 domain id, an integer in [0, 232]")
    type_store()  # the ros2 extra is there, before any robot is connected
    if not (0 < args.ros2_rate <= pipe.rate):
        raise ConfigError("--ros2-rate", args.ros2_rate, f"a rate in (0, {pipe.rate:g}] Hz (the control rate)")
    return ros_ns


def _new_ticks_file(args: argparse.Namespace):
    """``--out``, created new (never over someone's data), or None."""
    if not args.out:
        return None
    out_file("--out", args.out, what="ticks")
    try:
        return open(args.out, "x", encoding="utf-8")
    except OSError as exc:  # raced by another program, or not writable
        raise ConfigError("--out", args.out, f"a new file that can be created ({exc.strerror})") from None


def _open_source(args: argparse.Namespace, pipe, prefix: str) -> tuple[PhoneSource, str]:
    """The phone's stream (Zenoh, a trace in real time, or this machine's link, started) and where it is."""
    if prefix:
        src = PhoneSource.from_zenoh(args, prefix)
        return src, f"Zenoh {prefix}/phone (pairing secret {src.zfeed.secret.fingerprint}; ticks on {prefix}/ticks)"
    if args.trace:
        import time

        from ..link.trace import read_trace
        from ..loop import TraceFeed

        feed = TraceFeed(read_trace(args.trace, events=True), time.monotonic)
        return PhoneSource(feed, time.monotonic), f"trace {args.trace} (real time)"
    from ..link.server import LinkServer

    src = PhoneSource.from_link(LinkServer(link_config(args, args.bind, pipe.config.supervisor.stale_after,
                                                       args.capture)))
    return src, f"the phone (port {src.start(args.bind, args.no_qr, args.web)})"


def _ros2_publisher(args: argparse.Namespace, pipe, src: PhoneSource, ros_ns: str):
    """``--ros2``: the publisher of the commands, on the source's Zenoh session (or a new one, closed with
    the source)."""
    from ..link.ros2 import Ros2Publisher

    if src.session is None:
        src.session = zenoh_session(args)
    ros = Ros2Publisher(src.session, ros_ns, pipe.config.model.joints, pipe.config.model.base_frame,
                        mode=args.ros2, domain=args.ros2_domain, rate=args.ros2_rate)
    print(f"ROS 2 ({args.ros2}): /{ros_ns}/joint_command, joint_states, ee_target, status at "
          f"{args.ros2_rate:g} Hz" + (f" (domain {args.ros2_domain})" if args.ros2 == "rmw" else ""), flush=True)
    return ros


def _on_tick(args: argparse.Namespace, loop, robot, src: PhoneSource, out, ros):
    """The loop's ``on_tick``: the browser's state, ROS 2, the TICKS line (file and Zenoh), the trace's
    end, the status line once a second."""
    from ..loop import TraceFeed

    feed, zfeed = src.feed, src.zfeed
    last = [-1.0]

    def on_tick(tick):
        st, cmd = loop.state, loop.command
        src.notify(tick)
        if ros is not None and not args.dry_run:
            ros.tick(tick, None if st is None else st.q, None if st is None else st.dq)
        if out is not None or zfeed is not None:
            line = tick.to_json()
            if st is not None:
                line["q_measured"] = st.q.tolist()
                line["dq_measured"] = st.dq.tolist()
            line["sent"] = bool(cmd.sent) if cmd is not None else False
            if cmd is not None and cmd.limited:
                line["q_sent"] = cmd.q.tolist()  # the robot's own limits changed the step
            if out is not None:
                out.write(json.dumps(line, separators=(",", ":")) + "\n")
            if zfeed is not None:
                zfeed.publish_tick(line)
        if isinstance(feed, TraceFeed) and feed.done.is_set() and args.duration == 0 \
                and tick.t - feed.end_time > args.tail:
            loop.stop_event.set()
        if tick.t - last[0] >= 1.0 and not args.quiet:
            last[0] = tick.t
            h = robot.health()
            shown = f"{tick.status.value:<8} {tick.reason[:40]:<40}"
            if args.dry_run and cmd is not None:
                shown += f" would send q={np.round(cmd.q, 3).tolist()}"
            print(f"{shown} lost cycles {h.lost_cycles}, limited {h.limited}", file=sys.stderr, flush=True)

    return on_tick


def add_parsers(sub) -> None:
    """``run`` and ``calibrate``."""
    r = sub.add_parser("run", help="live: phone (or a trace in real time) -> pipeline -> a real or simulated robot")
    r.add_argument("--robot", default="fr3", help="controller name (controllers/) or .toml path (default fr3)")
    r.add_argument("--filter", default="default", help="filter preset (filters/) or .toml path")
    r.add_argument("--rate", type=float, default=None, help="control rate [Hz] (default: the controller's)")
    r.add_argument("--driver", choices=DRIVERS, default="franka",
                   help="franka (pylibfranka), so101 (Feetech bus) or sim (MuJoCo)")
    r.add_argument("--host", default="", help="the robot's address (--driver franka)")
    r.add_argument("--port", dest="port_device", default="", metavar="DEVICE",
                   help="--driver so101: the servo bus's serial device, e.g. /dev/ttyACM0")
    r.add_argument("--calibration", default="", metavar="CAL.json",
                   help="--driver so101: the arm's LeRobot calibration file")
    r.add_argument("--realtime", choices=("enforce", "ignore"), default="enforce",
                   help="libfranka's real-time check: enforce (a real robot) or ignore (a simulator only)")
    r.add_argument("--trace", metavar="TRACE.jsonl", help="play this recorded stream in real time instead of the phone")
    r.add_argument("--source", default="link", metavar="link|zenoh:PREFIX",
                   help="the phone's stream: this machine's link (default) or a `serve --zenoh PREFIX` elsewhere")
    r.add_argument("--tail", type=float, default=1.0, help="--trace: seconds run after the trace ends")
    r.add_argument("--out", metavar="TICKS.jsonl", help="write one line per tick (a new file: never overwritten)")
    r.add_argument("--dry-run", action="store_true", help="connect, read and compute, never send a command")
    r.add_argument("--quiet", action="store_true", help="no status line")
    link_args(r, host_flag="--bind", port_flag="--link-port")
    zenoh_args(r)
    r.add_argument("--ros2", choices=("bridge", "rmw"), default="",
                   help="also publish the commands as ROS 2 messages over Zenoh: for zenoh-bridge-ros2dds (bridge) "
                        "or rmw_zenoh (rmw); README 'ROS 2'")
    r.add_argument("--ros2-namespace", default="", metavar="NS",
                   help="the ROS 2 topics' namespace (default: the --source zenoh: prefix, else teledex/<robot>)")
    r.add_argument("--ros2-domain", type=int, default=0, help="--ros2 rmw: the ROS 2 domain id (default 0)")
    r.add_argument("--ros2-rate", type=float, default=100.0, help="--ros2: messages per second per topic [Hz] (default 100)")
    live_args(r)
    r.set_defaults(func=cmd_run)
    _add_calibrate_parser(sub)


def cmd_calibrate(args: argparse.Namespace) -> int:
    """LeRobot's SO-100/SO-101 calibration on the bus at --port, written in LeRobot's format."""
    import select
    import time

    from ..robot.feetech import calibrate

    out_file("--out", args.out, what="calibrations")

    def ask(text: str) -> None:
        print(text, flush=True)
        if not sys.stdin.readline():
            raise ConfigError("stdin", "closed", "Enter pressed at each step")

    def poll_until_enter(text: str, read) -> None:
        print(text, flush=True)
        while True:
            read()
            r, _, _ = select.select([sys.stdin], [], [], 0.02)
            if r:
                if not sys.stdin.readline():
                    raise ConfigError("stdin", "closed", "Enter pressed at each step")
                return
            time.sleep(0.0)

    cal = calibrate(args.port_device, ask, poll_until_enter)
    cal.save(args.out)
    rows = ", ".join(f"{n} [{m.range_min}, {m.range_max}]" for n, m in cal.motors.items())
    print(f"calibration written to {args.out} (LeRobot's format): {rows}", flush=True)
    return 0


def _add_calibrate_parser(sub) -> None:
    c = sub.add_parser("calibrate", help="calibrate an SO-100/SO-101 arm (LeRobot's procedure and file format)")
    c.add_argument("--driver", choices=("so101",), default="so101")
    c.add_argument("--port", dest="port_device", required=True, metavar="DEVICE", help="the servo bus, e.g. /dev/ttyACM0")
    c.add_argument("--out", required=True, metavar="CAL.json", help="the calibration file to write (a new file)")
    c.set_defaults(func=cmd_calibrate)


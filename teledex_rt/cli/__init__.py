"""The ``teledex-rt`` command: a package of subcommand modules sharing :mod:`teledex_rt.cli.common`.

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
import sys

from ..errors import TeledexError
from .common import setup_logging

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The whole command line; each subcommand module adds its own parsers (light imports only)."""
    from .. import __version__
    from ..hand.cli import add_retarget_parser
    from ..hardware.cli import add_cli as add_hardware_parser
    from ..onboard import add_robot_parser
    from ..record.cli import add_record_parsers
    from . import link, run, sim

    p = argparse.ArgumentParser(prog="teledex-rt", description="Robot-side runtime for phone teleoperation.")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: everything)")
    p.add_argument("--version", action="version", version=f"teledex-rt {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    link.add_parsers(sub)  # serve, trace
    sim.add_parsers(sub)  # demo, replay, sim, bench
    add_retarget_parser(sub)
    add_record_parsers(sub)
    add_hardware_parser(sub)
    add_robot_parser(sub)
    run.add_parsers(sub)  # run, calibrate
    for sp in sub.choices.values():  # `teledex-rt serve -v` as well as `teledex-rt -v serve`
        sp.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more log output (-vv: everything)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one command; a :class:`TeledexError` is one line on stderr and exit status 2."""
    args = build_parser().parse_args(argv)
    setup_logging(args.verbose)
    try:
        return args.func(args)
    except TeledexError as exc:
        print(f"teledex-rt: error: {exc}", file=sys.stderr)
        return 2

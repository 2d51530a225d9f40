"""``teledex-rt hardware build [--preset P ...] [--wrist S|M|L] [--phone NAME] [--param K=V ...] --out DIR``.

Wired into ``teledex_rt/cli/__init__.py`` (``build_parser``) with::

    from .hardware.cli import add_cli
    add_cli(sub)

(the parser sets ``func=run_cli``; bad parameters raise :class:`~teledex_rt.errors.ConfigError`,
which ``main`` prints as ``error: ...`` with exit code 2).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from ..errors import ConfigError
from ..paths import REPLACE_HELP, out_folder
from .params import DEFAULT_PRESET, PHONES, WRISTS, MountParams, parse_override, presets

log = logging.getLogger(__name__)

#: what ``build`` writes into --out (``--release``: parts/, one folder per preset, manifest.json, the guide
#: and its pictures), the files ``--replace`` may overwrite
BUILD_FILES = ("<part>.stl, <part>.step, <part>.png, assembly.png, assembly_side.png, t_ph.toml, params.toml, "
               "GUIDE.md; one <preset>/ folder of them each with several presets; --release: parts/, <preset>/, "
               "manifest.json")


def add_cli(subparsers) -> argparse.ArgumentParser:
    """Add ``hardware`` (with sub-command ``build``) to an ``argparse`` subparsers object."""
    h = subparsers.add_parser("hardware", help="the printable wrist-mounted phone mount (STL, STEP, guide, T_PH)")
    hs = h.add_subparsers(dest="hardware_command", required=True)
    b = hs.add_parser(
        "build", help="generate the mount's parts, pictures, assembly guide and t_ph.toml",
        description="Build the four parts of the wrist-mounted phone mount from parameters (needs build123d: "
                    'pip install "teledex-rt[hardware]").')
    b.add_argument("--preset", action="append", metavar="NAME",
                   help=f"<S|M|L>-<phone> (repeatable), or 'all' (default {DEFAULT_PRESET}; see --list)")
    b.add_argument("--wrist", choices=tuple(WRISTS), help="wrist size instead of a preset (150 / 170 / 190 mm)")
    b.add_argument("--phone", choices=tuple(PHONES), help="phone model instead of a preset")
    b.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override one parameter, e.g. camera_distance=160 (repeatable; --list shows them)")
    b.add_argument("--out", default="hardware/build", help="output folder, empty or new (default hardware/build); "
                                                            "one sub-folder per preset when several")
    b.add_argument("--replace", action="store_true", help=REPLACE_HELP.format(files=BUILD_FILES))
    b.add_argument("--no-step", action="store_true", help="skip the STEP files")
    b.add_argument("--no-render", action="store_true", help="skip the pictures (the guide is still written)")
    b.add_argument("--release", action="store_true",
                   help="regenerate the committed set (hardware/stl layout) into --out instead")
    b.add_argument("--list", action="store_true", help="print the presets and every parameter, then exit")
    b.set_defaults(func=run_cli)
    return b


def _targets(args) -> list[tuple[str | None, MountParams]]:
    overrides = dict(parse_override(x) for x in args.param)
    if args.preset and (args.wrist or args.phone):
        raise ConfigError("--preset", args.preset, "either --preset or --wrist/--phone, not both")
    if args.wrist or args.phone:
        wrist, phone = args.wrist or "M", args.phone or "iphone-15"
        return [(f"{wrist}-{phone}", MountParams.from_parts(wrist, phone, **overrides))]
    names = args.preset or [DEFAULT_PRESET]
    if "all" in names:
        names = presets()
    return [(n, MountParams.preset(n, **overrides)) for n in names]


def run_cli(args: argparse.Namespace) -> int:
    """Run ``teledex-rt hardware build``; 0 on success."""
    if args.list:
        print("presets: " + ", ".join(presets()))
        print(MountParams.describe())
        return 0
    out_folder("--out", args.out, replace=args.replace, parents=True)  # before any CAD work
    from .build import build, build_release

    if not args.no_render:
        from ..robot.render import headless_gl

        headless_gl()
    if args.release:
        manifest = build_release(args.out, render=not args.no_render)
        print(f"{len(manifest['files'])} STL files for {len(manifest['presets'])} presets in {args.out}")
        return 0
    targets = _targets(args)
    out = Path(args.out)
    for name, params in targets:
        d = out / name if len(targets) > 1 else out
        res = build(params, d, step=not args.no_step, render=not args.no_render, preset=name)
        print(f"{name}: {len(res.parts)} parts, guide {res.guide}, T_PH {res.t_ph}")
        sys.stdout.flush()
    return 0

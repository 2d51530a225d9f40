"""``teledex-rt retarget LANDMARKS.npy --hand allegro_right --out Q.npy``: offline retargeting.

Wired into ``teledex_rt/cli/__init__.py``'s ``build_parser`` with::

    from .hand.cli import add_retarget_parser; add_retarget_parser(sub)

(the parser sets ``func=cmd_retarget``; errors are :class:`~teledex_rt.TeledexError`, which ``main``
prints with exit code 2).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

import numpy as np

from ..errors import ConfigError

log = logging.getLogger(__name__)


def add_retarget_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``retarget`` subcommand to an ``argparse`` subparsers object."""
    r = subparsers.add_parser(
        "retarget", help="landmarks (N x 21 x 3 .npy) -> robot hand joints (N x n .npy), frame by frame as live",
        description="Retarget recorded MediaPipe hand landmarks to a robot hand (controllers/hands/*.toml).")
    r.add_argument("landmarks", help=".npy of (N, 21, 3) or (21, 3) landmarks [m]")
    r.add_argument("--hand", default="allegro_right", help="hand file name (controllers/hands/) or .toml path "
                                                          "(default allegro_right)")
    r.add_argument("--out", help="write the joints here, a new file (.npy, N x n, float64 [rad]; never overwritten); "
                                 "default: summary only")
    r.add_argument("--frame", choices=("auto", "world", "wrist"), default="auto",
                   help="world: the app's world_landmarks (camera axes); wrist: already in the MANO wrist frame; "
                        "auto (default): wrist when every frame has its wrist at the origin")
    r.add_argument("--rate", type=float, default=None, help="detection rate [Hz] (default: the hand file's)")
    r.add_argument("--scaling", type=float, default=None, help="human -> robot scaling (default: the hand file's)")
    r.add_argument("--calibrate", type=float, default=None, metavar="SECONDS",
                   help="pick the scaling from the first SECONDS of the input (the user's open hand)")
    r.add_argument("--names", action="store_true", help="print the joint names (the columns of --out)")
    r.set_defaults(func=cmd_retarget)
    return r


def _load(path: str) -> np.ndarray:
    if not os.path.isfile(path):
        raise ConfigError("landmarks", path, "an existing .npy file")
    with open(path, "rb") as f:
        if f.read(6) != b"\x93NUMPY":  # numpy takes any other file for a pickle
            raise ConfigError("landmarks", path, "a .npy array of (N, 21, 3) landmarks (this file is not .npy: no "
                              "NumPy header)")
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        why = "it holds Python objects, which are never loaded" if "allow_pickle" in str(exc) else str(exc)
        raise ConfigError("landmarks", path, f"a .npy array of (N, 21, 3) landmarks ({why})") from None
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (21, 3) or len(a) == 0:
        raise ConfigError("landmarks", f"{path} with shape {a.shape}", "(N, 21, 3) or (21, 3) landmarks [m]")
    return a.astype(float)


def _out_path(path: str) -> str:
    """``--out``'s file as NumPy names it (``.npy`` added when missing), a new file in an existing folder."""
    from ..paths import out_file

    return out_file("--out", path if path.endswith(".npy") else path + ".npy", what="joint files")


def detect_frame(seq: np.ndarray) -> str:
    """ "wrist" when every finite frame has its wrist at the origin (1 um), else "world"."""
    w = seq[:, 0]
    ok = np.isfinite(w).all(axis=1)
    return "wrist" if ok.any() and np.abs(w[ok]).max() < 1e-6 else "world"


def cmd_retarget(args: argparse.Namespace) -> int:
    """Run the retargeter over a landmark file; print a summary; optionally save the joints."""
    from .calibrate import calibrate_scaling
    from .config import HandConfig
    from .retarget import Retargeter, RetargetStatus

    out_path = _out_path(args.out) if args.out else None  # refused before any work
    seq = _load(args.landmarks)
    cfg = HandConfig.load(args.hand)
    rt = Retargeter(cfg)
    frame = detect_frame(seq) if args.frame == "auto" else args.frame
    rate = args.rate if args.rate is not None else cfg.input.rate
    if not (np.isfinite(rate) and 1.0 <= rate <= 1000.0):
        raise ConfigError("--rate", rate, "a number in [1, 1000] Hz")
    out = sys.stdout
    if args.calibrate is not None:
        if not args.calibrate > 0:
            raise ConfigError("--calibrate", args.calibrate, "a duration > 0 s")
        k = max(1, int(round(args.calibrate * rate)))
        cal = calibrate_scaling(rt, seq[:k], frame=frame)
        rt.set_scaling(cal.scaling)
        out.write(f"calibrated scaling {cal.scaling:.3f} from {cal.frames} frames "
                  f"(limited by {cal.limiting}: reach {cal.reach.min() * 1e3:.0f}-{cal.reach.max() * 1e3:.0f} mm)\n")
    if args.scaling is not None:
        rt.set_scaling(args.scaling)
    dt = 1.0 / rate
    Q = np.empty((len(seq), rt.n))
    times = np.empty(len(seq))
    pinch = 0
    limited = 0
    for i, p in enumerate(seq):
        t0 = time.perf_counter()
        res = rt.step(p, dt=dt, frame=frame)
        times[i] = time.perf_counter() - t0
        Q[i] = res.q
        pinch += bool(res.pinch)
        limited += res.limited
    viol = int(((Q < rt.lower) | (Q > rt.upper)).sum())
    step = np.abs(np.diff(Q, axis=0)).max() if len(Q) > 1 else 0.0
    bad = rt.counts[RetargetStatus.BAD_INPUT]
    ms = times * 1e3
    out.write(f"{cfg.name}: {len(seq)} frames ({frame} frame, {rate:g} Hz, scaling {rt.scaling:.3f}); "
              f"time per frame median {np.median(ms):.3f} / p99 {np.percentile(ms, 99):.3f} / max {ms.max():.3f} ms; "
              f"limit violations {viol}; largest per-frame step {step:.3f} rad "
              f"(bound {float(np.max(rt.velocity)) * min(dt, cfg.limits.max_dt):.3f}); pinch frames {pinch}; "
              f"velocity-limited frames {limited}; bad frames {bad}\n")
    if args.names:
        out.write("joints: " + ", ".join(rt.joint_names) + "\n")
    if out_path is not None:
        try:
            with open(out_path, "xb") as f:  # exclusively: a file made since the check is refused too
                np.save(f, Q)
        except FileExistsError:
            raise ConfigError("--out", out_path, "a file that does not exist yet (joint files are never "
                                                 "overwritten)") from None
        except OSError as exc:
            raise ConfigError("--out", out_path, f"a file that can be created ({exc.strerror})") from None
        out.write(f"wrote {out_path} ({Q.shape[0]} x {Q.shape[1]} joints [rad])\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m`` entry: the ``teledex-rt`` command (which includes these subcommands)."""
    from ..cli import main as teledex_main

    return teledex_main(argv)


if __name__ == "__main__":
    sys.exit(main())

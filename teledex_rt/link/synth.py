"""Seeded, realistic phone streams for the demo, the tests and the benchmarks.

A stream is a list of ``(t, frame)`` where ``frame`` is exactly what the app
sends. It models what a hand-held phone does: minimum-jerk reaches between
waypoints, physiological tremor (8-12 Hz, sub-millimetre), ARKit tracking
noise, slow wrist rotations, a deadman button held while operating, and the
hand stream at 20 Hz repeated in every pose frame until the next detection.
Optional: one relocalisation jump and one dropout (a gap with no frames).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .phone import app_frame


def bundled_hand() -> np.ndarray:
    """Real MediaPipe world landmarks (N x 21 x 3 [m]) of a human right hand, shipped
    with the package: every other frame (15 fps) of :func:`teledex_rt.data.hand_sequence` ``"world"``."""
    from ..paths import hand_sequence

    return hand_sequence("world")[::2]


@dataclass(frozen=True)
class StreamSpec:
    """What to synthesise.

    Attributes:
        duration: Length [s].
        rate: Pose frame rate [Hz] (the app: about 60).
        seed: Random seed.
        reach: Half-size of the box the waypoints are drawn in [m].
        tremor: Tremor amplitude [m].
        noise: Tracking noise standard deviation [m].
        deadman_from: Time [s] the operator starts holding the button.
        hand: Include the 20 Hz hand stream (landmarks + world_landmarks).
        jump_at: Time [s] of a relocalisation jump (None: no jump).
        jump: The jump's offset [m].
        dropout: ``(start, length)`` [s] of a gap with no frames (None: none).
    """

    duration: float = 12.0
    rate: float = 60.0
    seed: int = 7
    reach: float = 0.12
    tremor: float = 0.0004
    noise: float = 0.0003
    deadman_from: float = 1.0
    hand: bool = True
    jump_at: float | None = None
    jump: tuple[float, float, float] = (0.25, 0.0, 0.1)
    dropout: tuple[float, float] | None = None


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def synthetic_stream(spec: StreamSpec = StreamSpec()) -> list[tuple[float, dict]]:
    """A deterministic app stream for ``spec``: list of (t [s], frame dict)."""
    rng = np.random.default_rng(spec.seed)
    n = int(round(spec.duration * spec.rate))
    t = np.arange(n) / spec.rate
    # Reaches: waypoints every 1.2-2.5 s, minimum-jerk in between, pauses at each.
    knots = [0.0]
    while knots[-1] < spec.duration:
        knots.append(knots[-1] + rng.uniform(1.2, 2.5))
    way = rng.uniform(-spec.reach, spec.reach, size=(len(knots), 3))
    way[0] = 0.0
    rots = rng.uniform(-0.35, 0.35, size=(len(knots), 3))
    rots[0] = 0.0
    seg = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    s = np.clip((t - np.take(knots, seg)) / (np.take(knots, seg + 1) - np.take(knots, seg)) / 0.8, 0, 1)
    blend = _min_jerk(s)[:, None]
    pos = way[seg] + (way[seg + 1] - way[seg]) * blend
    rv = rots[seg] + (rots[seg + 1] - rots[seg]) * blend
    freq = rng.uniform(8, 12, size=3)
    phase = rng.uniform(0, 2 * np.pi, size=3)
    pos = pos + spec.tremor * np.sin(2 * np.pi * freq * t[:, None] + phase)
    pos = pos + rng.normal(0, spec.noise, size=pos.shape)
    if spec.jump_at is not None:
        pos[t >= spec.jump_at] += np.asarray(spec.jump)
    import pinocchio as pin  # (here: importing the link loads no kinematics)

    hand = bundled_hand() if spec.hand else None
    frames: list[tuple[float, dict]] = []
    lm = wlm = None
    for i in range(n):
        if spec.dropout is not None and spec.dropout[0] <= t[i] < spec.dropout[0] + spec.dropout[1]:
            continue
        if hand is not None and i % max(1, int(round(spec.rate / 20))) == 0:  # a detection at ~20 Hz
            k = (i // 3) % len(hand)
            wlm = np.round(hand[k], 6)
            # normalized image coordinates: a plausible projection of the same hand
            lm = np.round(np.column_stack([0.5 + 2.2 * wlm[:, 0], 0.55 + 2.2 * wlm[:, 1], wlm[:, 2] * 0.9]), 6)
        R = pin.exp3(rv[i])
        frame = app_frame(
            np.round(R, 7),
            np.round(pos[i], 6),
            button=bool(t[i] >= spec.deadman_from),
            landmarks=lm,
            world_landmarks=wlm,
        )
        frames.append((float(t[i]), frame))
    return frames


def write_trace(frames: list[tuple[float, dict]], path: str | os.PathLike, peer: str = "127.0.0.1:50000",
                t_connect: float = 0.0) -> None:
    """Write a stream as a trace file (connect, frames, disconnect)."""
    with open(path, "w", encoding="utf-8") as f:
        f.write(json.dumps({"t": t_connect, "event": "connect", "peer": peer}) + "\n")
        for t, msg in frames:
            f.write(json.dumps({"t": round(t_connect + 0.001 + t, 6), "msg": msg}, separators=(",", ":")) + "\n")
        t_end = (frames[-1][0] if frames else 0.0) + t_connect + 0.05
        f.write(json.dumps({"t": round(t_end, 6), "event": "disconnect", "peer": peer, "code": 1000}) + "\n")


def bundled_trace() -> str:
    """Path of the demo trace shipped with the package."""
    return str(resources.files("teledex_rt").joinpath("data/demo_trace.jsonl"))

"""Scaling calibration: pick the human->robot scaling from a few seconds of the user's open hand.

The robot's reach along each [[vectors]] entry is the longest that vector gets
inside the joint limits (sampling, then projected gradient ascent). The user's
open hand gives the longest human vector (a high percentile over the window).
The scaling is the largest one for which no scaled human vector is longer than
the robot can reach, times a margin:

    scaling = margin * min_i reach_i / human_i
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .landmarks import LandmarkError
from .retarget import Retargeter

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate_scaling` found.

    Attributes:
        scaling: The scaling to use (apply with ``Retargeter.set_scaling``).
        reach: Robot reach per vector (k,) [m].
        human: The open hand's vector lengths per vector (k,) [m] (the chosen percentile).
        per_vector: reach / human per vector (k,): the scaling each vector alone would allow.
        limiting: Task link of the vector that sets the scaling.
        frames: Detections used.
    """

    scaling: float
    reach: np.ndarray
    human: np.ndarray
    per_vector: np.ndarray
    limiting: str
    frames: int


def robot_reach(retargeter: Retargeter, samples: int = 2000, steps: int = 40, seed: int = 0) -> np.ndarray:
    """Longest length [m] each of the retargeter's vectors reaches inside the joint limits (k,)."""
    model, vt = retargeter.model, retargeter.vectors
    lo, hi = model.lower, model.upper
    rng = np.random.default_rng(seed)
    Q = np.vstack([model.home, lo, hi, (lo + hi) / 2, rng.uniform(lo, hi, (samples, model.n))])
    best = np.full(vt.k, -1.0)
    best_q = [model.home] * vt.k
    for q in Q:
        lengths = np.linalg.norm(vt.vectors(model.points(q)), axis=1)
        better = lengths > best
        for i in np.flatnonzero(better):
            best[i] = lengths[i]
            best_q[i] = q
    for i in range(vt.k):
        q = best_q[i].copy()
        length = best[i]
        step = 0.2  # [rad]
        for _ in range(steps):
            P, JP = model.points_jacobians(q)
            v = P[vt.task[i]] - P[vt.origin[i]]
            grad = (JP[vt.task[i]] - JP[vt.origin[i]]).T @ v  # d(|v|^2 / 2)/dq
            gn = np.linalg.norm(grad)
            if gn < 1e-12:
                break
            improved = False
            while step > 1e-5:
                q2 = np.clip(q + step * grad / gn, lo, hi)
                l2 = np.linalg.norm(vt.vectors(model.points(q2))[i])
                if l2 > length + 1e-9:
                    q, length, improved = q2, l2, True
                    step *= 1.5
                    break
                step *= 0.5
            if not improved:
                break
        best[i] = length
    return best


def calibrate_scaling(retargeter: Retargeter, landmarks: np.ndarray, *, frame: str | None = None,
                      percentile: float = 100.0, margin: float = 0.98) -> CalibrationResult:
    """The scaling for this user from (N, 21, 3) landmarks of their open hand (a few seconds).

    Args:
        retargeter: The hand (its vectors and limits).
        landmarks: Detections of the open hand, in ``frame``.
        frame: "world" or "wrist" (default the hand file's input.frame).
        percentile: Which percentile of each human vector's length counts as "open" (100: the longest
            seen, so the request never exceeds the reach over the window).
        margin: Fraction of the reach to use, in (0, 1].

    Raises:
        LandmarkError: no usable detection in ``landmarks``.
        ValueError: percentile or margin out of range.
    """
    if not 0.0 < margin <= 1.0:
        raise ValueError(f"margin = {margin!r} is invalid; allowed: (0, 1]")
    if not 0.0 <= percentile <= 100.0:
        raise ValueError(f"percentile = {percentile!r} is invalid; allowed: [0, 100]")
    seq = np.asarray(landmarks, dtype=float)
    if seq.ndim == 2:
        seq = seq[None]
    lengths = []
    for p in seq:
        try:
            h = retargeter.to_wrist(p, frame)
        except LandmarkError:
            continue
        lengths.append(np.linalg.norm(retargeter.vectors.human_vectors(h), axis=1))
    if not lengths:
        raise LandmarkError("calibration: no usable hand detection in the landmarks given")
    human = np.percentile(np.array(lengths), percentile, axis=0)
    reach = robot_reach(retargeter)
    used = retargeter.vectors.weight > 0
    per_vector = np.where(human > 1e-6, reach / np.maximum(human, 1e-6), np.inf)
    candidates = np.where(used, per_vector, np.inf)
    i = int(np.argmin(candidates))
    scaling = float(np.clip(margin * candidates[i], 0.1, 10.0))
    limiting = retargeter.config.vectors[i].task
    log.info("calibrated scaling %.3f (limited by %s: reach %.1f mm, open hand %.1f mm, %d frames)",
             scaling, limiting, reach[i] * 1e3, human[i] * 1e3, len(lengths))
    return CalibrationResult(scaling, reach, human, per_vector, limiting, len(lengths))

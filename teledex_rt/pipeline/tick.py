"""What one control tick gives: :class:`Tick` (the command, the EE, the state), its :class:`Timings`,
and the pipeline's running :class:`Counters`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .supervisor import Status


def rotation_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    out = pin.Quaternion(R).coeffs()[_WXYZ]  # coeffs: x, y, z, w
    if out[0] < 0:
        np.negative(out, out=out)
    return out


_WXYZ = np.array([3, 0, 1, 2])


class Timings(NamedTuple):
    """Per-stage compute time of one tick [s]."""

    trajectory: float = 0.0
    ik: float = 0.0
    qp: float = 0.0
    total: float = 0.0


class Tick(NamedTuple):
    """One control tick's output (base frame); immutable (a named tuple: cheap to build at 1 kHz).

    Attributes:
        t: Tick time [s] (wall clock live, trace time in replay).
        q: Commanded joint positions [rad]. dq: commanded velocities [rad/s].
        ee_pos: EE position at q [m]; ee_quat: its orientation (w, x, y, z).
        target_pos: Reference position the IK tracked [m] (None when not tracking).
        status: idle | tracking | hold. reason: why (for hold/idle).
        ik_fallback: The QP failed this tick and the safe command was used.
        timings: Compute times (not part of the deterministic output).
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    target_pos: np.ndarray | None
    status: Status
    reason: str
    ik_fallback: bool
    timings: Timings = Timings()
    hand_q: np.ndarray | None = None  #: finger joint command [rad] (dexterous mode), else None

    def robot_command(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) for the robot: the arm's, then the hand's (its dq 0: a position command)."""
        if self.hand_q is None:
            return self.q, self.dq
        return np.concatenate([self.q, self.hand_q]), np.concatenate([self.dq, np.zeros(len(self.hand_q))])

    def to_json(self) -> dict:
        """The TICKS line: {"t", "q", "dq", "ee_pos", "ee_quat", "target_pos", "status", "reason"[, "hand_q"]}."""
        out = {
            "t": self.t,
            "q": self.q.tolist(),
            "dq": self.dq.tolist(),
            "ee_pos": self.ee_pos.tolist(),
            "ee_quat": self.ee_quat.tolist(),
            "target_pos": None if self.target_pos is None else self.target_pos.tolist(),
            "status": self.status.value,
            "reason": self.reason,
        }
        if self.hand_q is not None:
            out["hand_q"] = self.hand_q.tolist()
        return out


@dataclass
class Counters:
    """What happened so far (for summaries and tests)."""

    samples: int = 0
    gated: int = 0
    jumps: int = 0
    engagements: int = 0
    holds: dict = field(default_factory=dict)
    ik_fallbacks: int = 0
    trajectory_errors: int = 0
    enable_presses: int = 0  #: released -> pressed edges of the enable input (the robot's fault recovery)

    def holds_text(self) -> str:
        """The holds as a person reads them: "tracking jump x1, stale stream x2" (or "none")."""
        return ", ".join(f"{k} x{v}" for k, v in self.holds.items()) or "none"

"""Vibrations that serve the operator: episode start/stop/discard, entering hold, pressing on a boundary.

:class:`Haptics` watches the pipeline's ticks and the recorder's episode events
and calls a ``vibrate(duration, intensity, sharpness)`` function (normally
:meth:`teledex_rt.link.server.LinkServer.vibrate`, which sends the app's vibration
JSON). The boundary buzz is rate-limited on tick time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..pipeline import Reason, Status, Tick
from .settings import HapticSettings, Pulse

log = logging.getLogger(__name__)

#: hold reasons that buzz (a disconnect cannot reach the phone)
HOLD_REASONS = frozenset({Reason.STALE, Reason.TRACKING_JUMP})


@dataclass(frozen=True)
class Buzz:
    """One vibration sent: tick time [s], what for, and the pulse."""

    t: float
    kind: str
    pulse: Pulse


class Haptics:
    """Sends the configured pulses.

    Args:
        settings: The ``[haptics]`` table.
        workspace: The controller's workspace (``min``, ``max`` [m], ``halfspaces``).
        lower, upper: Joint limits the IK keeps [rad] (margin included).
        vibrate: ``vibrate(duration, intensity, sharpness)``; None: nothing is sent (``sent`` still lists them).
    """

    def __init__(self, settings: HapticSettings, workspace, lower: np.ndarray, upper: np.ndarray,
                 vibrate: Callable[[float, float, float], object] | None = None):
        self.settings = settings
        self.ws = workspace
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self.vibrate = vibrate
        self.sent: list[Buzz] = []
        self._prev_status: Status | None = None
        self._last_boundary = -np.inf

    def _send(self, t: float, kind: str, p: Pulse) -> None:
        if not self.settings.enabled or p.duration <= 0 or p.intensity <= 0:
            return
        self.sent.append(Buzz(t, kind, p))
        if self.vibrate is not None:
            try:
                self.vibrate(p.duration, p.intensity, p.sharpness)
            except Exception:  # noqa: BLE001 - a failed vibration must not stop the control loop
                log.exception("vibrate failed")

    def episode(self, t: float, kind: str) -> None:
        """An episode event: ``kind`` is "start", "stop" or "discard"."""
        self._send(t, kind, getattr(self.settings, kind))

    def near_boundary(self, tick: Tick) -> bool:
        """The EE within ``workspace_margin`` of a wall, or a joint within ``joint_margin`` of its limit."""
        s, p = self.settings, tick.ee_pos
        if (p - self.ws.min < s.workspace_margin).any() or (self.ws.max - p < s.workspace_margin).any():
            return True
        hs = self.ws.halfspaces
        if len(hs):
            n = hs[:, :3]
            if (n @ p - hs[:, 3] > -s.workspace_margin * np.linalg.norm(n, axis=1)).any():
                return True
        q = tick.q
        return bool((q - self.lower < s.joint_margin).any() or (self.upper - q < s.joint_margin).any())

    def on_tick(self, tick: Tick) -> None:
        """Watch one tick: entering hold (stale, jump) and the rate-limited boundary buzz while tracking."""
        st = tick.status
        if st == Status.HOLD and self._prev_status != Status.HOLD and tick.reason in HOLD_REASONS:
            self._send(tick.t, "hold", self.settings.hold)
        self._prev_status = st
        if st == Status.TRACKING and tick.t - self._last_boundary >= self.settings.boundary_period \
                and self.near_boundary(tick):
            self._last_boundary = tick.t
            self._send(tick.t, "boundary", self.settings.boundary)

"""Operator modes from the phone's inputs ([operator] in the controller file): slow motion, locked
translation or rotation, the hand on or off, and re-anchoring, each bound to one of the app's inputs."""

from __future__ import annotations

import logging

from ..config import OperatorSpec
from ..types import Sample

log = logging.getLogger("teledex_rt.pipeline")

MODES = ("slow", "lock_translation", "lock_rotation", "hand")  #: the modes (``reanchor`` is an action)


class OperatorModes:
    """The modes' state and the edges of their inputs, per connection (a new connection's inputs are its
    baseline: a held button at reconnect toggles nothing).

    Args:
        spec: The controller's ``[operator]`` table: for each mode (and ``reanchor``) the input bound
            to it (``"toggle"``, ``"button"``, ``"button_secondary"``) or "" (unbound).

    Attributes:
        modes: mode name -> on (all off at start). The app's latched ``toggle`` sets its mode to its
            state; a button toggles its mode on each press.
    """

    def __init__(self, spec: OperatorSpec):
        self.spec = spec
        self.bound = [(k, getattr(spec, k)) for k in (*MODES[:3], "reanchor", "hand") if getattr(spec, k)]
        self.reset()

    def reset(self) -> None:
        """Every mode off, no input seen."""
        self.modes = {k: False for k in MODES}
        self._prev: dict[str, bool] = {}
        self._conn: int | None = None

    def update(self, s: Sample) -> bool:
        """Read the sample's inputs; True when a mode changed or a re-anchor was asked for."""
        if not self.bound:
            return False
        fresh = s.conn != self._conn
        self._conn = s.conn
        changed = False
        for key, inp in self.bound:
            v = bool(getattr(s, inp))
            was = self._prev.get(inp, v) if not fresh else v  # a new connection: its state is the baseline
            self._prev[inp] = v
            if key == "reanchor":
                if v and not was:
                    changed = True
                continue
            if inp == "toggle":  # the app's latched switch: on = the mode is on
                new = v
            else:
                new = (not self.modes[key]) if (v and not was) else self.modes[key]
            if new != self.modes[key]:
                self.modes[key] = new
                changed = True
                log.info("operator: %s %s", key, "on" if new else "off")
        return changed

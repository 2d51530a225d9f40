"""Episode actions from the phone's inputs (edges, long presses) and from the machine's keyboard.

Phone gestures are judged on sample times (the arrival times of the frames), so
the same stream gives the same actions live and from a trace. A phone that
(re)connects with an input held or the toggle on fires nothing until that input
changes, as the supervisor does for engaging.
"""

from __future__ import annotations

import logging
import os
import queue
import select
import sys
import threading

from ..types import Sample
from .settings import INPUTS, Binding, ButtonSettings

log = logging.getLogger(__name__)

KEYS = {"s": "start", "e": "stop", "d": "discard", "q": "quit"}  #: keyboard bindings


class OperatorActions:
    """Turns the phone inputs of successive samples into episode actions.

    Args:
        settings: The ``[buttons]`` bindings and ``long_press`` [s].
    """

    def __init__(self, settings: ButtonSettings):
        self.settings = settings
        self._by_gesture = {b: a for a, b in settings.bindings.items()}
        self._conn: int | None = None
        self._prev: dict[str, bool] = {}
        self._press_t: dict[str, float | None] = {}
        self._long_fired: dict[str, bool] = {}

    def on_sample(self, s: Sample) -> list[str]:
        """The actions (``start_stop``, ``start``, ``stop``, ``discard``) this sample's inputs fire."""
        out: list[str] = []
        if s.conn != self._conn:  # a new connection: the current input state is the baseline
            self._conn = s.conn
            self._prev = {i: bool(getattr(s, i)) for i in INPUTS}
            self._press_t = {i: None for i in INPUTS}
            self._long_fired = {i: False for i in INPUTS}
            return out
        for inp in INPUTS:
            v = bool(getattr(s, inp))
            was = self._prev[inp]
            self._prev[inp] = v
            short = self._by_gesture.get(Binding(inp, False))
            long = self._by_gesture.get(Binding(inp, True))
            if inp == "toggle":
                if v != was and short:
                    out.append(short)
                continue
            if v and not was:
                self._press_t[inp] = s.t
                self._long_fired[inp] = False
                if short and not long:
                    out.append(short)
            elif v and was and long and not self._long_fired[inp] and self._press_t[inp] is not None \
                    and s.t - self._press_t[inp] >= self.settings.long_press:
                self._long_fired[inp] = True
                out.append(long)
            elif not v and was:
                if short and long and not self._long_fired[inp]:
                    out.append(short)
                self._press_t[inp] = None
        return out


class KeyboardInput:
    """Single keys from the terminal (s start, e end/keep, d discard, q quit) into :attr:`actions`.

    Reads only when stdin is a TTY (cbreak mode, restored on :meth:`stop`); otherwise does nothing.
    """

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stdin
        self.actions: "queue.Queue[str]" = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._saved = None

    def handle_key(self, ch: str) -> str | None:
        """Queue the action of one key; returns it (None: not a bound key)."""
        a = KEYS.get(ch.lower()) if ch else None
        if a is not None:
            self.actions.put(a)
        return a

    def drain(self) -> list[str]:
        out = []
        while True:
            try:
                out.append(self.actions.get_nowait())
            except queue.Empty:
                return out

    def start(self) -> bool:
        """Start reading keys; False when stdin is not a terminal."""
        try:
            if not self.stream.isatty():
                return False
            import termios
            import tty

            fd = self.stream.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
        except (OSError, ValueError, ImportError, AttributeError):
            return False
        self._thread = threading.Thread(target=self._run, name="teledex-keyboard", daemon=True)
        self._thread.start()
        return True

    def _run(self) -> None:
        fd = self.stream.fileno()
        while not self._stop.is_set():
            r, _, _ = select.select([fd], [], [], 0.1)
            if r:
                ch = os.read(fd, 1).decode(errors="ignore")
                if self.handle_key(ch):
                    log.info("key %r: %s", ch, KEYS[ch.lower()])

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(0.5)
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None

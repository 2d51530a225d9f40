"""The robot interface: read the joint state, send a joint command.

A small interface in the spirit of LeRobot's ``Robot``: ``connect()``,
``disconnect()``, ``is_connected``, ``read_state()`` and ``send_command()``, plus
what a real arm adds: ``wait_cycle()`` (a robot that sets the clock, such as a
Franka at 1 kHz, blocks there until its next control cycle: ``clocked`` is True
and ``rate`` is the rate it requires), ``health()`` (faults, lost cycles, limited
commands) and ``recover()`` (clear a recoverable fault). Implementations (MuJoCo,
Franka) fill in four hooks (``_connect``, ``_disconnect``, ``_read_state``,
``_write_command``) and, for a real arm, override ``wait_cycle``/``health``/
``recover``; the safety rules live here, once, for every robot:

- ``send_command`` clamps the requested positions to ``[lower, upper]``; a
  clamped joint gets a zero velocity reference (never push into a limit);
- a request with any non-finite value (NaN, inf) is not sent: the last sent
  position is held with zero velocity, so NaN never reaches the robot;
- ``read_state``/``send_command`` on a robot that is not connected raise
  :class:`RobotError`; ``connect()`` on a connected robot raises too (a second
  connect is almost always a bug, and on real hardware it would re-initialise
  the arm); ``disconnect()`` on a disconnected robot is a no-op, so it is safe
  in ``finally`` blocks. A robot is also a context manager (connect on enter,
  disconnect on exit).

Units: positions [rad] for revolute joints, [m] for prismatic joints;
velocities [rad/s] or [m/s]; times [s].
"""

from __future__ import annotations

import abc
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import ConfigError, TeledexError

log = logging.getLogger(__name__)


class RobotError(TeledexError):
    """The robot cannot do what was asked in its current state (not connected,
    already connected, renderer unavailable...). The message names the fix."""


def _frozen_array(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float, copy=True)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class RobotState:
    """One reading of the joints, in the robot's ``joint_names`` order.

    Attributes:
        t: Time of the reading [s] (simulation time for a simulated robot,
            monotonic time for a real one).
        q: Joint positions, shape (n,) [rad or m]; read-only.
        dq: Joint velocities, shape (n,) [rad/s or m/s]; read-only.
        tau: Measured joint torques, shape (n,) [N m], where the driver has them (else None).
        cycles: Robot control cycles since the previous reading (1 when none was lost; clocked robots).
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray | None = None
    cycles: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "q", _frozen_array(self.q))
        object.__setattr__(self, "dq", _frozen_array(self.dq))
        if self.tau is not None:
            object.__setattr__(self, "tau", _frozen_array(self.tau))
        object.__setattr__(self, "cycles", int(self.cycles))


@dataclass(frozen=True)
class Health:
    """What the robot says about itself (:meth:`Robot.health`).

    Attributes:
        fault: Empty when the robot accepts commands; else one line: what the robot reported
            (its reflex or error names) or why the connection ended.
        recoverable: The fault can be cleared by :meth:`Robot.recover` (a reflex, a limit
            violation); False when the robot is gone (network lost, emergency stop).
        lost_cycles: Control cycles the robot ran without a command from us, since connect.
        limited: Commands changed to respect the robot's own velocity/acceleration/jerk limits.
    """

    fault: str = ""
    recoverable: bool = False
    lost_cycles: int = 0
    limited: int = 0

    @property
    def ok(self) -> bool:
        return not self.fault


@dataclass(frozen=True)
class Command:
    """The command actually sent to the robot by :meth:`Robot.send_command`.

    Attributes:
        q: Position reference, shape (n,) [rad or m], inside ``[lower, upper]``; read-only.
        dq: Velocity reference, shape (n,) [rad/s or m/s]; zero for clamped joints
            and when holding; read-only.
        clamped: True when the request was changed before sending: a position
            outside the limits was clamped, or the request was non-finite.
        held: True when the request was non-finite and the last sent position
            was held instead (``clamped`` is True as well).
        limited: True when the driver changed the step to respect the robot's own velocity,
            acceleration or jerk limits (``q``/``dq`` are what was sent).
        sent: False when nothing reached the robot (it is in a fault, or a dry run).
    """

    q: np.ndarray
    dq: np.ndarray
    clamped: bool
    held: bool = False
    limited: bool = False
    sent: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", _frozen_array(self.q))
        object.__setattr__(self, "dq", _frozen_array(self.dq))
        object.__setattr__(self, "clamped", bool(self.clamped))
        object.__setattr__(self, "held", bool(self.held))
        object.__setattr__(self, "limited", bool(self.limited))
        object.__setattr__(self, "sent", bool(self.sent))


@dataclass
class _RateLimitedLog:
    """At most one log line per key per ``period`` [s], with the count of the silenced ones."""

    period: float = 1.0
    _last: dict = field(default_factory=dict)
    _silenced: dict = field(default_factory=dict)

    def warning(self, key: str, msg: str, *args) -> None:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            self._silenced[key] = self._silenced.get(key, 0) + 1
            return
        n = self._silenced.pop(key, 0)
        self._last[key] = now
        if n:
            log.warning(msg + " (%d more since the last message)", *args, n)
        else:
            log.warning(msg, *args)


class Robot(abc.ABC):
    """A position-controlled robot: ``n`` joints with position limits.

    Subclasses call ``super().__init__(joint_names, lower, upper)`` and implement
    ``_connect``, ``_disconnect``, ``_read_state`` and ``_write_command``. The
    public methods check the connection and make every command safe first.

    One thread owns a robot: the methods are not synchronised.

    Args:
        joint_names: Names of the commanded joints, in command order.
        lower: Lower position limits, shape (n,) [rad or m]; ``-inf`` allowed
            for an unlimited joint.
        upper: Upper position limits, shape (n,) [rad or m]; ``+inf`` allowed.

    Raises:
        ConfigError: empty or duplicate names, limits of the wrong shape, NaN
            limits, or ``lower > upper``.
    """

    #: The command rate this robot requires [Hz] (None: whatever rate the pipeline runs at).
    rate: float | None = None
    #: True for hardware (or a protocol-level simulator of it): the loop reads its state every tick,
    #: watches its faults, and brakes it to rest before stopping.
    real: bool = False
    #: True when the robot sets the clock: :meth:`wait_cycle` blocks until its next control cycle,
    #: and each cycle must be answered by one :meth:`send_command`.
    clocked: bool = False

    def __init__(self, joint_names: Sequence[str], lower: Sequence[float], upper: Sequence[float]):
        names = tuple(joint_names) if not isinstance(joint_names, str) else None
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ConfigError("joint_names", joint_names, "a non-empty sequence of non-empty joint names")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ConfigError("joint_names", joint_names, f"unique names (repeated: {', '.join(dup)})")
        n = len(names)
        lo = self._limits_array("lower", lower, n)
        hi = self._limits_array("upper", upper, n)
        bad = [names[i] for i in range(n) if lo[i] > hi[i]]
        if bad:
            raise ConfigError("lower", lower, f"lower <= upper for every joint (not for: {', '.join(bad)})")
        self._names = names
        self._lower = _frozen_array(lo)
        self._upper = _frozen_array(hi)
        self._connected = False
        self._last: Command | None = None
        self._log = _RateLimitedLog()

    @staticmethod
    def _limits_array(fieldname: str, value, n: int) -> np.ndarray:
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(fieldname, value, f"{n} numbers [rad or m]") from None
        if a.shape != (n,) or np.isnan(a).any():
            raise ConfigError(fieldname, value, f"{n} numbers [rad or m], no NaN (+-inf for an unlimited joint)")
        return a

    # ---- properties -------------------------------------------------------------------------

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the commanded joints, in the order of ``q`` and ``dq``."""
        return self._names

    @property
    def n(self) -> int:
        """Number of commanded joints."""
        return len(self._names)

    @property
    def lower(self) -> np.ndarray:
        """Lower position limits, shape (n,) [rad or m]; read-only."""
        return self._lower

    @property
    def upper(self) -> np.ndarray:
        """Upper position limits, shape (n,) [rad or m]; read-only."""
        return self._upper

    @property
    def is_connected(self) -> bool:
        """True between a successful ``connect()`` and ``disconnect()``."""
        return self._connected

    @property
    def last_command(self) -> Command | None:
        """The last command sent (after ``connect()``: a hold of the position read at connect)."""
        return self._last

    # ---- lifecycle ---------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the robot; afterwards the held command is the position read at connect.

        Raises:
            RobotError: already connected (call ``disconnect()`` first).
        """
        if self._connected:
            raise RobotError(f"{type(self).__name__} is already connected; call disconnect() first")
        self._connect()
        self._connected = True
        try:
            st = self._read_state()
            self._last = Command(q=np.clip(st.q, self._lower, self._upper), dq=np.zeros(self.n), clamped=False)
        except BaseException:
            self.disconnect()
            raise
        log.info("%s connected (%d joints)", type(self).__name__, self.n)

    def disconnect(self) -> None:
        """Close the robot. A no-op when not connected."""
        if not self._connected:
            return
        try:
            self._disconnect()
        finally:
            self._connected = False
            self._last = None
            log.info("%s disconnected", type(self).__name__)

    def __enter__(self) -> "Robot":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()

    def _require_connected(self, what: str) -> None:
        if not self._connected:
            raise RobotError(f"{type(self).__name__}.{what}: the robot is not connected; call connect() first")

    # ---- state and command -------------------------------------------------------------------

    def read_state(self) -> RobotState:
        """The current joint state.

        Raises:
            RobotError: not connected (call ``connect()`` first).
        """
        self._require_connected("read_state()")
        return self._read_state()

    def wait_cycle(self) -> RobotState:
        """The state at the robot's next control cycle: blocks until then on a ``clocked`` robot,
        else the same as :meth:`read_state`. Never raises for a fault the robot reports: that shows
        in :meth:`health` (the loop holds); raises :class:`RobotError` when not connected."""
        return self.read_state()

    def health(self) -> Health:
        """Faults and counters (a simulated robot never faults)."""
        return Health()

    #: length of :meth:`sim_state` (0: the robot has no simulator state)
    sim_state_size: int = 0

    def sim_state(self):
        """The simulator's whole state (MuJoCo: qpos then qvel) for a recording's ``states``, or None
        (a real robot: what it measures is in :meth:`read_state`)."""
        return None

    def recover(self) -> None:
        """Clear a recoverable fault and accept commands again from the measured state.

        Raises:
            RobotError: the fault is not recoverable, or the robot refused.
        """
        h = self.health()
        if h.fault and not h.recoverable:
            raise RobotError(f"{type(self).__name__}: cannot recover from: {h.fault}")

    def send_command(self, q: Sequence[float], dq: Sequence[float] | None = None) -> Command:
        """Send a position (and optional velocity) reference; returns what was actually sent.

        Positions are clamped to ``[lower, upper]`` (``clamped=True``; a clamped
        joint gets ``dq = 0``). If any value of ``q`` or ``dq`` is non-finite the
        request is dropped and the last sent position is held with ``dq = 0``
        (``clamped=True, held=True``; logged at most once per second).

        Args:
            q: Position reference, shape (n,) [rad or m].
            dq: Velocity reference, shape (n,) [rad/s or m/s]; None means zero.

        Raises:
            RobotError: not connected (call ``connect()`` first).
            ConfigError: ``q`` or ``dq`` is not n numbers (a caller bug, not data).
        """
        self._require_connected("send_command()")
        qa = self._command_array("q", q)
        dqa = np.zeros(self.n) if dq is None else self._command_array("dq", dq)
        assert self._last is not None
        if not (np.isfinite(qa).all() and np.isfinite(dqa).all()):
            bad = [self._names[i] for i in range(self.n) if not (math.isfinite(qa[i]) and math.isfinite(dqa[i]))]
            self._log.warning("nonfinite", "non-finite command for %s: holding the last command", ", ".join(bad))
            cmd = Command(q=self._last.q, dq=np.zeros(self.n), clamped=True, held=True)
        else:
            qc = np.clip(qa, self._lower, self._upper)
            changed = qc != qa
            if changed.any():
                dqa = np.where(changed, 0.0, dqa)
                self._log.warning(
                    "clamp", "command outside the joint limits for %s: clamped",
                    ", ".join(self._names[i] for i in np.flatnonzero(changed)),
                )
            cmd = Command(q=qc, dq=dqa, clamped=bool(changed.any()))
        sent = self._write_command(cmd.q, cmd.dq)
        if sent is not None:  # the driver changed it (its rate limits) or could not send it
            cmd = Command(q=sent.q, dq=sent.dq, clamped=cmd.clamped, held=cmd.held, limited=sent.limited,
                          sent=sent.sent)
        self._last = cmd
        return cmd

    def _command_array(self, fieldname: str, value) -> np.ndarray:
        try:
            a = np.array(value, dtype=float, copy=True)
        except (TypeError, ValueError):
            raise ConfigError(f"send_command.{fieldname}", value, f"{self.n} numbers") from None
        if a.shape != (self.n,):
            raise ConfigError(f"send_command.{fieldname}", value, f"{self.n} numbers, shape ({self.n},), "
                              f"in the order {self._names}")
        return a

    # ---- hooks for implementations -----------------------------------------------------------

    @abc.abstractmethod
    def _connect(self) -> None:
        """Open the device (the base class has checked it is not connected)."""

    @abc.abstractmethod
    def _disconnect(self) -> None:
        """Close the device and release its resources."""

    @abc.abstractmethod
    def _read_state(self) -> RobotState:
        """Read the joints (the base class has checked the connection)."""

    @abc.abstractmethod
    def _write_command(self, q: np.ndarray, dq: np.ndarray) -> "Command | None":
        """Send a command that is already finite and inside the limits. Return None when it was
        sent as given, else the :class:`Command` actually sent (``limited``) or not (``sent=False``)."""

"""One exception tree for the package.

Every error raised on purpose by teledex-rt derives from :class:`TeledexError`,
so ``except teledex_rt.TeledexError`` catches all of them. Each message names
what to change: the field and its allowed range, the port and who holds it.
"""

from __future__ import annotations


class TeledexError(Exception):
    """Base class of every error teledex-rt raises on purpose."""


class ConfigError(TeledexError, ValueError):
    """A configuration value is wrong.

    Attributes:
        field: Dotted name of the offending field (``"link.stale_after"``).
        value: The value that was given.
        allowed: Human-readable description of the allowed values.
    """

    def __init__(self, field: str, value: object, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r} is invalid; allowed: {allowed}")


class PortInUseError(TeledexError, OSError):
    """The requested TCP port is held by another socket.

    teledex-rt never frees a port by killing its holder. Choose another port,
    stop the holder yourself, or ask for the next free port
    (``Session(..., next_free_port=True)`` / ``teledex-rt serve --next-free-port``).
    """

    def __init__(self, host: str, port: int, holder: str | None):
        self.host = host
        self.port = port
        self.holder = holder
        who = f"held by {holder}" if holder else "held by another socket (holder unknown)"
        super().__init__(
            f"port {port} on {host} is already in use, {who}. "
            "teledex-rt does not kill other processes: pick another --port, stop that process, "
            "or pass --next-free-port (Session(next_free_port=True)) to take the next free port."
        )


class LinkError(TeledexError):
    """The phone link could not be started or used (not a per-frame problem:
    malformed frames are dropped and counted, never raised)."""


class TraceError(TeledexError):
    """A trace file cannot be read (missing, or a line that is not a trace event)."""

"""teledex-rt: the robot side of phone-based dexterous teleoperation."""

import importlib

from .errors import ConfigError, LinkError, PortInUseError, TeledexError, TraceError

__version__ = "0.1.0"

_WHERE = {"MujocoHandler": "handlers", "LinkConfig": "link", "LinkServer": "link", "Sample": "types",
          "read_trace": "link", "Session": "session"}


def __getattr__(name: str):
    """Lazy: ``import teledex_rt`` (and every stage below it) loads no link server, no MuJoCo until asked;
    ``teledex_rt.Session`` / ``import teledex_rt as teledex`` work as before."""
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ConfigError",
    "LinkConfig",
    "LinkError",
    "LinkServer",
    "MujocoHandler",
    "PortInUseError",
    "Sample",
    "Session",
    "TeledexError",
    "TraceError",
    "read_trace",
]

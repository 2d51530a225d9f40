"""teledex-rt: the robot side of phone-based dexterous teleoperation."""

from .errors import ConfigError, LinkError, PortInUseError, TeledexError, TraceError
from .handlers import MujocoHandler
from .link import LinkConfig, LinkServer, Sample, read_trace
from .session import Session

__version__ = "0.1.0"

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

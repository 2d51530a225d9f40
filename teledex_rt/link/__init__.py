"""The phone link: wire format, validation, the WebSocket server, traces."""

from .server import LinkConfig, LinkListener, LinkServer, LinkStatus
from .trace import LinkEvent, TraceReader, TraceWriter, read_trace
from .wire import DropReason, FrameParser, ParseOutcome, Sample, WireLimits

__all__ = [
    "DropReason",
    "FrameParser",
    "LinkConfig",
    "LinkEvent",
    "LinkListener",
    "LinkServer",
    "LinkStatus",
    "ParseOutcome",
    "Sample",
    "TraceReader",
    "TraceWriter",
    "WireLimits",
    "read_trace",
]

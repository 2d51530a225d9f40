"""The phone link: wire format, validation, the WebSocket server, traces.

Lazy: ``wire`` (Sample, the parser) and ``trace`` (LinkEvent, traces) are the neutral types every stage
may import; the server (websockets) loads only when ``LinkServer`` & co. are asked for.
"""

import importlib

_WHERE = {"LinkConfig": "server", "LinkListener": "server", "LinkServer": "server", "LinkStatus": "server",
          "LinkEvent": "trace", "TraceReader": "trace", "TraceWriter": "trace", "read_trace": "trace",
          "DropReason": "wire", "FrameParser": "wire", "ParseOutcome": "wire", "Sample": "wire", "WireLimits": "wire"}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_WHERE)

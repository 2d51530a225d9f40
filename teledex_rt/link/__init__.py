"""The phone link: wire format, validation, the WebSocket server, traces.

Lazy: ``wire`` (the parser) and ``trace`` (traces) load numpy only; ``Sample`` and ``LinkEvent`` are
:mod:`teledex_rt.types`' (the neutral types every stage imports), named here too; the server
(websockets) loads only when ``LinkServer`` & co. are asked for.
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

"""No pairing token or session key of the browser client ever reaches a log, at any verbosity.

Two layers, so that neither a new log line of ours nor one of websockets' own debug lines (``< GET
/ws?session=...``, ``> TEXT '{"session": ...}'``) can carry one:

- :func:`remember` registers every secret this process issues or accepts (the one-time token of a start,
  each session key it hands out or admits); :func:`redact` replaces each of them, and anything shaped like
  one in the link's protocol (``token=``, ``session=``, ``#t=``, ``"session": "..."``), with ``[redacted]``.
- :class:`RedactingLogger` wraps the logger the link hands to ``websockets.serve`` (``logger=``): every
  record websockets makes is rendered and redacted before it is a record, whatever handlers the program
  installed. :class:`SecretFilter` does the same on a handler; ``teledex-rt``'s own logging setup
  (``setup_logging``) puts it on every handler it logs through.

Standard library only: it loads with the command line's logging setup.
"""

from __future__ import annotations

import logging
import re
import threading
import traceback

REDACTED = "[redacted]"

_lock = threading.Lock()
_secrets: set[str] = set()
_pattern: re.Pattern | None = None

# the protocol's own places for a secret: query or fragment parameters, and the JSON field the key travels in
# (a value already blanked is left as it is: redacting twice, the logger's then a handler's, changes nothing)
_SHAPES = re.compile(r"(?i)((?:(?<![A-Za-z0-9_])(?:token|session)|#t)=)(?!\[redacted\])[^&\s'\"#;,)\]]+"
                     r"|(\"(?:session|token)\"\s*:\s*\")(?!\[redacted\]\")[^\"]*")


def remember(secret: str) -> None:
    """Never log ``secret`` (a token or a key this process issued or accepted)."""
    global _pattern
    if not secret:
        return
    with _lock:
        if secret in _secrets:
            return
        _secrets.add(secret)
        _pattern = re.compile("|".join(re.escape(s) for s in sorted(_secrets, key=len, reverse=True)))


def redact(text: str) -> str:
    """``text`` with every value in a secret's place, and every remembered secret anywhere else, replaced
    by [redacted]. Idempotent: ``redact(redact(t)) == redact(t)``."""
    text = _SHAPES.sub(lambda m: (m.group(1) or m.group(2)) + REDACTED, text)
    pattern = _pattern
    if pattern is not None:
        text = pattern.sub(REDACTED, text)
    return text


def _render(msg: object, args: tuple) -> str:
    try:
        return str(msg) % args if args else str(msg)
    except (TypeError, ValueError, KeyError):
        return " ".join([str(msg), *map(str, args)])


class SecretFilter(logging.Filter):
    """A handler's filter: the record's message (and its traceback) redacted; the record is kept."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = _render(record.msg, record.args or ())
        clean = redact(text)
        if clean != text or record.args:
            record.msg, record.args = clean, None
        if record.exc_info and not record.exc_text:
            record.exc_text = "".join(traceback.format_exception(*record.exc_info)).rstrip("\n")
        if record.exc_text:
            record.exc_text = redact(record.exc_text)
        if record.stack_info:
            record.stack_info = redact(record.stack_info)
        return True


class RedactingLogger(logging.LoggerAdapter):
    """A logger for ``websockets.serve(logger=...)``: each message is rendered and redacted before it is
    logged (a traceback too, appended to the message), so no handler ever sees a secret."""

    def __init__(self, logger: logging.Logger):
        super().__init__(logger, {})

    def log(self, level, msg, *args, exc_info=None, stack_info=False, stacklevel=1, extra=None, **kwargs):
        if not self.isEnabledFor(level):
            return
        text = _render(msg, args)
        if exc_info:
            if exc_info is True or not isinstance(exc_info, (tuple, BaseException)):
                import sys

                exc_info = sys.exc_info()
            if isinstance(exc_info, BaseException):
                exc_info = (type(exc_info), exc_info, exc_info.__traceback__)
            if exc_info[0] is not None:
                text += "\n" + "".join(traceback.format_exception(*exc_info)).rstrip("\n")
        self.logger.log(level, "%s", redact(text), stack_info=stack_info, stacklevel=stacklevel + 1, extra=extra)

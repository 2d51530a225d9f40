"""Pairing over Zenoh: the per-robot secret a ``serve --zenoh PREFIX`` makes, and the authentication of every
line on the robot's keys with it (HMAC-SHA256, :mod:`hmac` of the standard library).

The secret (32 random bytes) lives in one file per prefix, ``$XDG_CONFIG_HOME/teledex-rt/zenoh/<prefix>.secret``
(``/`` in the prefix written ``+``), mode 0600, created on the server's first start and kept, so a restarted
server is still paired. A follower on another machine is given a copy of that file (``--zenoh-secret FILE``,
or a folder of such files); both sides print the secret's fingerprint so the operator can compare them. The
secret itself is never logged and never travels on the network.

A sealed payload is ``<64 hex digits of the MAC> <body>`` where the MAC is HMAC-SHA256(secret,
``teledex-rt/zenoh/2`` NUL key NUL body) and ``key`` the full key expression the line is put on (so a line
of one key is never valid on another, nor one robot's on another robot's). :meth:`ZenohSecret.open` checks
the MAC (in constant time) before anything is decoded: a line without the secret is never parsed.
Freshness (replay, reordering) is the reader's: every body carries ``src``, ``seq`` and a time
(:mod:`teledex_rt.link.zbus`).
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import os
import re
import secrets
import stat
from pathlib import Path

from ..errors import ConfigError

#: What a key prefix may be: chunks of letters, digits, ``_``, ``-`` and ``.`` joined by single ``/``
#: (no wildcard ``*``, no ``$``/``?``/``#``, no empty chunk, no leading or trailing ``/``), at most 200 characters.
PREFIX_RE = re.compile(r"[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*")
PREFIX_ALLOWED = ("a Zenoh key prefix: chunks of letters, digits, '_', '-' or '.' joined by single '/', no "
                  "wildcard or empty chunk, at most 200 characters (e.g. teledex/arm1)")
MAC_HEX = 64  #: hex digits of the MAC at the start of a sealed payload
_CONTEXT = b"teledex-rt/zenoh/2"
SECRET_BYTES = 32


def check_prefix(prefix: str, field: str = "--zenoh") -> str:
    """``prefix`` if it is a plain key prefix (:data:`PREFIX_RE`), else :class:`ConfigError` naming ``field``."""
    if not isinstance(prefix, str) or len(prefix) > 200 or not PREFIX_RE.fullmatch(prefix) \
            or any(c in (".", "..") for c in prefix.split("/")):
        raise ConfigError(field, prefix, PREFIX_ALLOWED)
    return prefix


def secrets_dir() -> Path:
    """``$XDG_CONFIG_HOME/teledex-rt/zenoh`` (default ``~/.config/teledex-rt/zenoh``); not created here."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "teledex-rt" / "zenoh"


def secret_file(prefix: str, where: str | os.PathLike | None = None) -> Path:
    """The secret file of ``prefix``: ``where`` itself when it names a file, ``where/<prefix>.secret`` when it is
    a folder, the default folder (:func:`secrets_dir`) when None."""
    name = check_prefix(prefix).replace("/", "+") + ".secret"
    if where is None:
        return secrets_dir() / name
    p = Path(where).expanduser()
    return p / name if p.is_dir() else p


class ZenohSecret:
    """One robot's pairing secret: seals and opens the lines of its keys.

    Attributes:
        path: The file it was read from (None when made in memory).
        fingerprint: 8 hex digits of a hash of the secret (``3f2a-9c1b``), to compare both sides by eye;
            it does not reveal the secret.
    """

    def __init__(self, key: bytes, path: Path | None = None):
        if not isinstance(key, bytes) or len(key) != SECRET_BYTES:
            raise ConfigError("zenoh secret", f"{len(key) if isinstance(key, bytes) else key!r} bytes",
                              f"{SECRET_BYTES} bytes")
        self._key, self.path = key, path
        h = hashlib.sha256(b"teledex-rt fingerprint\0" + key).hexdigest()
        self.fingerprint = f"{h[:4]}-{h[4:8]}"

    def __repr__(self) -> str:  # never the key
        return f"ZenohSecret(fingerprint={self.fingerprint}, path={self.path})"

    @classmethod
    def generate(cls) -> ZenohSecret:
        """A new random secret, in memory (tests, a single process)."""
        return cls(secrets.token_bytes(SECRET_BYTES))

    # ---- the file ----------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike, field: str = "--zenoh-secret") -> ZenohSecret:
        """The secret in ``path``; one-line :class:`ConfigError` naming ``field`` when the file is missing, a
        symbolic link, not this user's, readable by others, in a folder others can write, or not a secret
        file. Opened once without following links and checked on the open file (nothing can be swapped in
        between)."""
        p = Path(path)
        try:
            fd = os.open(p, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
        except FileNotFoundError:
            raise ConfigError(field, str(p), "the secret file `serve --zenoh PREFIX` wrote on the phone server's "
                              "machine (it prints where): copy it here, mode 0600") from None
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise ConfigError(field, str(p), "a secret file itself, not a symbolic link") from None
            raise ConfigError(field, str(p), f"a readable secret file ({exc.strerror})") from None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise ConfigError(field, str(p), "a secret file, not a folder or device")
            if st.st_uid != os.geteuid():
                raise ConfigError(field, str(p), f"a file this user owns (it is uid {st.st_uid}'s)")
            if st.st_mode & 0o077:
                raise ConfigError(field, str(p), f"a file only its owner can read (it is "
                                  f"{stat.S_IMODE(st.st_mode):04o}): chmod 600 {p}")
            try:
                folder = os.stat(p.parent)
            except OSError as exc:
                raise ConfigError(field, str(p), f"a file in a folder that can be read ({exc.strerror})") from None
            if folder.st_mode & 0o022:
                raise ConfigError(field, str(p), f"a file in a folder only its owner can write (it is "
                                  f"{stat.S_IMODE(folder.st_mode):04o}): chmod 700 {p.parent}")
            with os.fdopen(os.dup(fd), "rb") as f:
                raw = f.read(4 * SECRET_BYTES + 16)
        except OSError as exc:
            raise ConfigError(field, str(p), f"a readable secret file ({exc.strerror})") from None
        finally:
            os.close(fd)
        try:
            key = bytes.fromhex(raw.decode("ascii").strip())
            if len(key) != SECRET_BYTES:
                raise ValueError
        except (ValueError, UnicodeDecodeError):
            raise ConfigError(field, str(p), f"a secret file holding {2 * SECRET_BYTES} hex digits (this one is "
                              "damaged: delete it on the server to make a new one, then copy it to every "
                              "follower again)") from None
        return cls(key, p)

    @classmethod
    def create_or_load(cls, path: str | os.PathLike, field: str = "--zenoh-secret") -> tuple[ZenohSecret, bool]:
        """The secret in ``path``, made first (0600, written whole then linked into place, so neither a kill
        nor a second server starting at the same moment leaves a partial file) if there is none.
        Returns (secret, True if it was made now)."""
        p = Path(path)
        if p.exists():
            return cls.load(p, field), False
        try:
            p.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        except OSError as exc:
            raise ConfigError(field, str(p), f"a file in a folder that can be made ({exc.strerror})") from None
        tmp = p.with_name(f".{p.name}.{secrets.token_hex(4)}.tmp")
        key = secrets.token_bytes(SECRET_BYTES)
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            try:
                with os.fdopen(fd, "w", encoding="ascii") as f:
                    f.write(key.hex() + "\n")
                    f.flush()
                    os.fsync(f.fileno())
                try:
                    os.link(tmp, p)  # never replaces: a file made meanwhile by another server wins
                    made = True
                except FileExistsError:
                    made = False
            finally:
                tmp.unlink(missing_ok=True)
        except OSError as exc:
            raise ConfigError(field, str(p), f"a secret file that can be made here ({exc.strerror}; the folder must "
                              "be writable, on a file system with hard links)") from None
        return (cls(key, p), True) if made else (cls.load(p, field), False)

    # ---- lines -------------------------------------------------------------------------------------
    def _mac(self, key_expr: str, body: bytes) -> bytes:
        return hmac.new(self._key, _CONTEXT + b"\0" + key_expr.encode() + b"\0" + body, hashlib.sha256).digest()

    def seal(self, key_expr: str, body: bytes) -> bytes:
        """``body`` as the payload to put on ``key_expr``: the MAC's hex digits, a space, the body."""
        return self._mac(key_expr, body).hex().encode() + b" " + body

    def open(self, key_expr: str, payload: bytes) -> bytes | None:
        """The body of a payload sealed with this secret for ``key_expr``; None for anything else (no MAC, a
        wrong one, another key's, another secret's). Nothing of the body is looked at before the MAC holds."""
        if len(payload) < MAC_HEX + 1 or payload[MAC_HEX:MAC_HEX + 1] != b" ":
            return None
        try:
            mac = bytes.fromhex(payload[:MAC_HEX].decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            return None
        body = payload[MAC_HEX + 1:]
        return body if hmac.compare_digest(mac, self._mac(key_expr, body)) else None

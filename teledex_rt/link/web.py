"""The browser client's side of the link: HTTPS, the page, and pairing by a one-time token.

Any phone with a recent browser (Chrome on Android with ARCore for 6-DoF; any browser for
orientation only) opens ``https://IP:WEB_PORT/#t=TOKEN`` from the QR code. The page and every asset
it uses ship inside the package (``teledex_rt/web/``: the LAN has no internet, no CDN is used).

- **Certificate**: a self-signed ECDSA P-256 certificate made once per install with ``cryptography``
  and kept in the user's config dir (``$XDG_CONFIG_HOME/teledex-rt/web/``, else ``~/.config/...``),
  for the machine's addresses; its SHA-256 fingerprint is shown so the operator can compare it with
  the one the browser shows when it asks, once, to trust it. Made under a lock (``.lock``, ``flock``:
  servers started at once make one pair), each file written whole (a temporary file, fsync,
  ``os.replace``; the key 0600), the certificate before the key: a start cut short leaves at most a
  certificate without its key, which the next start replaces. A damaged file (a key without its
  certificate, a truncated or empty file, a pair that does not match) stops the start with one line
  naming the file and what to delete (:class:`~teledex_rt.errors.LinkError`).
- **Pairing**: the QR carries a one-time token (128 bits) in the URL's fragment (never sent in a page
  request). The page's WebSocket (``wss://.../ws?token=...``) must present it; the first connection
  that does gets a session key (sent to the page, kept in its sessionStorage) and the token is spent.
  Reconnections (a reload, a Wi-Fi blip, the server restarted) present the session key.
- **A key opens only the server that issued it**: a server is identified by its config dir, its bind
  address, its web port (the bound one) and its scope (``LinkConfig.web_scope``: what it serves, e.g.
  the controller's name). Its keys are kept in its own file (``sessions-<id>.json``, 0600, 12 h),
  hashed together with that identity: a key of another server (another port, robot or install) is
  refused exactly like an unknown one (``sessions.json`` of earlier versions, whose keys were bound to no
  server, is never read: those pages scan the QR code once more). Anything else, a spent or an old token
  included, is refused before the handshake (HTTP 403), counted like a stranger. The server binds its
  port first, then loads its keys (a WebSocket arriving in between is refused, 503).
- **Secrets are never logged**: every token and key this process issues or accepts is registered with
  :mod:`teledex_rt.link.redact`, whose logger (handed to websockets) and handler filter blank them, and
  anything in their place, in every record, websockets' own ``-vv`` lines included.
- **Origin**: a page from another site in the operator's browser cannot use the socket: the
  handshake's Origin must be this server's own.

The iOS app's plain ``ws://IP:PORT`` keeps working beside it on the link's own port.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import hashlib
import ipaddress
import json
import logging
import mimetypes
import os
import secrets
import ssl
import tempfile
import threading
import time
from http import HTTPStatus
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from ..errors import LinkError
from .redact import remember

log = logging.getLogger(__name__)

SESSION_HOURS = 12.0
WS_PATH = "/ws"
_ASSETS = ("index.html", "app.js", "style.css")
_RETRUST = "each browser then asks once more to trust the new certificate"


def config_dir() -> Path:
    """``$XDG_CONFIG_HOME/teledex-rt/web`` (default ``~/.config/teledex-rt/web``), created 0700."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    d = Path(base) / "teledex-rt" / "web"
    try:
        d.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        raise LinkError(f"cannot make the browser client's config dir {d}: {exc.strerror or exc}: "
                        "set XDG_CONFIG_HOME to a writable directory") from None
    return d


@contextlib.contextmanager
def _locked(directory: Path):
    """Hold ``directory/.lock`` (``flock``, exclusive): one process at a time makes or reads the pair."""
    path = directory / ".lock"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    except OSError as exc:
        raise LinkError(f"cannot open the browser client's lock file {path}: {exc.strerror or exc}: "
                        f"make {directory} writable for this user") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes, mode: int) -> None:
    """Write ``path`` whole or not at all: a temporary file beside it (``mode``), fsync, ``os.replace``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _addresses() -> list[str]:
    from .net import interfaces

    return [i.address for i in interfaces()]


def _damaged(what: str, path: Path, why: str, other: Path | None) -> LinkError:
    fix = f"delete it and {other}" if other is not None else "delete it"
    return LinkError(f"the browser client's {what} {path} is damaged ({why}): {fix} to make a new pair ({_RETRUST})")


def _make_pair(cert_path: Path, key_path: Path) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "teledex-rt on this machine")])
    sans: list = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for a in _addresses():
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(a)))
        except ValueError:
            pass
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(days=1))
            .not_valid_after(now + datetime.timedelta(days=3650))
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .sign(key, hashes.SHA256()))
    # the certificate first: a start cut short between the two leaves a certificate without its key,
    # which the next start replaces (a key without its certificate is never left behind by us)
    write_atomic(cert_path, cert.public_bytes(serialization.Encoding.PEM), 0o644)
    write_atomic(key_path, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                             serialization.NoEncryption()), 0o600)
    log.info("made the web client's certificate in %s", cert_path.parent)


def _read(what: str, path: Path, other: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise LinkError(f"cannot read the browser client's {what} {path}: {exc.strerror or exc}: "
                        f"make it readable for this user, or delete it and {other} to make a new pair "
                        f"({_RETRUST})") from None


def ensure_certificate(directory: Path) -> tuple[Path, Path, str]:
    """The install's certificate and key (made on first use), and the certificate's SHA-256 fingerprint.

    Raises:
        LinkError: a damaged file (named, with what to delete), or the directory is not writable.
    """
    from cryptography import x509
    from cryptography.exceptions import UnsupportedAlgorithm
    from cryptography.hazmat.primitives import hashes, serialization

    cert_path, key_path = directory / "cert.pem", directory / "key.pem"
    with _locked(directory):
        for stale in directory.glob(".*.pem.*.tmp"):  # scratch of a write cut short (writers hold the lock)
            with contextlib.suppress(OSError):
                stale.unlink()
        has_cert, has_key = cert_path.exists(), key_path.exists()
        if has_key and not has_cert:
            raise LinkError(f"the browser client's key {key_path} has no certificate beside it ({cert_path} is "
                            f"missing): delete {key_path} to make a new pair ({_RETRUST})")
        if has_cert and not has_key:
            log.warning("the browser client's certificate %s has no key beside it (a first start cut short?): "
                        "making a new pair", cert_path)
        if not has_key:
            try:
                _make_pair(cert_path, key_path)
            except OSError as exc:
                raise LinkError(f"cannot write the browser client's certificate in {directory}: "
                                f"{exc.strerror or exc}: make it writable for this user") from None
        cert_pem = _read("certificate", cert_path, key_path)
        key_pem = _read("key", key_path, cert_path)
    try:
        cert = x509.load_pem_x509_certificate(cert_pem)
    except ValueError:
        raise _damaged("certificate", cert_path, "empty" if not cert_pem.strip() else "not a whole PEM certificate",
                       key_path) from None
    try:
        key = serialization.load_pem_private_key(key_pem, password=None)
    except (ValueError, TypeError, UnsupportedAlgorithm):
        raise _damaged("key", key_path, "empty" if not key_pem.strip() else "not a whole unencrypted PEM key",
                       cert_path) from None
    spki = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    if cert.public_key().public_bytes(*spki) != key.public_key().public_bytes(*spki):
        raise LinkError(f"the browser client's certificate {cert_path} and key {key_path} do not belong together: "
                        f"delete both to make a new pair ({_RETRUST})")
    fp = cert.fingerprint(hashes.SHA256()).hex(":").upper()
    return cert_path, key_path, fp


def tls_context(directory: Path) -> tuple[ssl.SSLContext, str]:
    cert, key, fp = ensure_certificate(directory)
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        ctx.load_cert_chain(cert, key)
    except (ssl.SSLError, OSError) as exc:
        raise LinkError(f"the browser client's certificate {cert} and key {key} cannot be used ({exc}): "
                        f"delete both to make a new pair ({_RETRUST})") from None
    return ctx, fp


def server_identity(host: str, port: int, scope: str = "") -> str:
    """What a session key is bound to, beside the config dir: the bind address, the (bound) web port and
    the scope (what the server serves, e.g. the controller's name)."""
    return f"{host}:{int(port)}/{scope}"


def sessions_path(directory: Path, identity: str) -> Path:
    """The file of the session keys of the server ``identity`` in the config dir ``directory``."""
    return directory / f"sessions-{hashlib.sha256(_salt(directory, identity)).hexdigest()[:16]}.json"


def _salt(directory: Path, identity: str) -> bytes:
    return f"teledex-rt web session\0{Path(directory).resolve()}\0{identity}\0".encode()


class Pairing:
    """The one-time token of this start and the session keys of paired pages: the keys of this server's
    identity only (config dir, bind address, web port, scope), persisted hashed with it in its own file."""

    def __init__(self, directory: Path, identity: str = ""):
        self.identity = identity
        self._salt = _salt(directory, identity)
        self.path = sessions_path(directory, identity)
        self._lock = threading.Lock()
        self.token = secrets.token_urlsafe(16)
        remember(self.token)
        self._spent: set[str] = set()
        # scratch of a save cut short: this server's own (its port is bound: no other server has its identity)
        for stale in Path(directory).glob(f".{self.path.name}.*.tmp"):
            with contextlib.suppress(OSError):
                stale.unlink()
        self._sessions = self._load()

    def _h(self, key: str) -> str:
        return hashlib.sha256(self._salt + key.encode()).hexdigest()

    def _load(self) -> dict:
        """The live sessions of the file; none when there is no file.

        Raises:
            LinkError: the file cannot be read or is not what :meth:`_save` writes (named, with the fix).
        """
        fix = "delete it (phones paired with this server then scan its QR code again)"
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return {}
        except OSError as exc:
            raise LinkError(f"cannot read the browser client's sessions {self.path}: {exc.strerror or exc}: "
                            f"make it readable for this user, or {fix}") from None
        try:
            data = json.loads(raw)
            if data["server"] != self.identity:
                raise ValueError("another server's")
            now = time.time()
            sessions = {str(k): float(v) for k, v in data["sessions"].items()}
            if not all(len(k) == 64 for k in sessions):
                raise ValueError("not a key hash")
        except (ValueError, KeyError, TypeError, AttributeError):
            raise LinkError(f"the browser client's sessions file {self.path} is damaged (not the JSON teledex-rt "
                            f"writes): {fix}") from None
        return {k: v for k, v in sessions.items() if v > now}

    def _save(self) -> None:
        data = json.dumps({"server": self.identity, "sessions": self._sessions}).encode()
        try:
            write_atomic(self.path, data, 0o600)
        except OSError as exc:
            log.warning("cannot save the browser client's sessions to %s (%s): the paired phone stays paired "
                        "until this server stops", self.path, exc.strerror or exc)

    def admit(self, token: str | None, session: str | None) -> tuple[bool, str | None, str]:
        """Whether a handshake may proceed: (ok, new session key or None, why not).

        A key this server's identity did not issue (another port, robot or install) is refused exactly like
        an unknown key."""
        with self._lock:
            now = time.time()
            if session:
                exp = self._sessions.get(self._h(session))
                if exp is not None and exp > now:
                    remember(session)
                    return True, None, ""
                return False, None, "unknown or expired session"
            if token and secrets.compare_digest(token, self.token) and token not in self._spent:
                self._spent.add(token)
                key = secrets.token_urlsafe(24)
                remember(key)
                self._sessions[self._h(key)] = now + SESSION_HOURS * 3600.0
                self._sessions = {k: v for k, v in self._sessions.items() if v > now}
                self._save()
                return True, key, ""
            return False, None, "spent pairing token" if token in self._spent else "no valid pairing token"


def asset(name: str) -> bytes:
    return resources.files("teledex_rt").joinpath("web", name).read_bytes()


class WebFront:
    """``process_request`` of the HTTPS server: the page's files, and the WebSocket's pairing check."""

    def __init__(self, pairing: Pairing | None, on_refused):
        self.pairing = pairing  # None: the server is not ready yet (every WebSocket is refused)
        self.on_refused = on_refused
        self._files = {f"/{n}": asset(n) for n in _ASSETS}
        self._files["/"] = self._files["/index.html"]

    def __call__(self, connection, request):
        url = urlsplit(request.path)
        upgrade = "websocket" in request.headers.get("Upgrade", "").lower()
        if not upgrade:
            if url.path == "/favicon.ico":
                return connection.respond(HTTPStatus.NO_CONTENT, "")
            body = self._files.get(url.path)
            if body is None:
                return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")
            resp = connection.respond(HTTPStatus.OK, "")
            resp.body = body
            for h in ("Content-Type", "Content-Length"):
                del resp.headers[h]
            ctype = mimetypes.guess_type(url.path if url.path != "/" else "/index.html")[0] or "text/plain"
            resp.headers["Content-Type"] = ctype + ("; charset=utf-8" if ctype.startswith("text/") or
                                                    ctype.endswith("javascript") else "")
            resp.headers["Content-Length"] = str(len(body))
            resp.headers["Cache-Control"] = "no-store"
            resp.headers["Content-Security-Policy"] = ("default-src 'self'; connect-src 'self' wss:; "
                                                       "img-src 'self' data:; frame-ancestors 'none'")
            resp.headers["X-Content-Type-Options"] = "nosniff"
            return resp
        if url.path != WS_PATH:
            return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")
        host = request.headers.get("Host", "")
        origin = request.headers.get("Origin")
        if origin != f"https://{host}":
            self.on_refused(f"web: origin {origin!r} is not this server's")
            return connection.respond(HTTPStatus.FORBIDDEN, "origin not allowed\n")
        if self.pairing is None:
            return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE, "starting: try again\n")
        q = parse_qs(url.query)
        ok, key, why = self.pairing.admit((q.get("token") or [None])[0], (q.get("session") or [None])[0])
        if not ok:
            self.on_refused(f"web: {why}")
            return connection.respond(HTTPStatus.FORBIDDEN, f"{why}: scan the QR code again\n")
        connection.teledex_session = key
        connection.teledex_web = True
        return None


def page_url(address: str, port: int, token: str) -> str:
    return f"https://{address}:{port}/#t={token}"

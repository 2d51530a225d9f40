"""The browser client's side of the link: HTTPS, the page, and pairing by a one-time token.

Any phone with a recent browser (Chrome on Android with ARCore for 6-DoF; any browser for
orientation only) opens ``https://IP:WEB_PORT/#t=TOKEN`` from the QR code. The page and every asset
it uses ship inside the package (``teledex_rt/web/``: the LAN has no internet, no CDN is used).

- **Certificate**: a self-signed ECDSA P-256 certificate made once per install with ``cryptography``
  and kept in the user's config dir (``$XDG_CONFIG_HOME/teledex-rt/web/``, else ``~/.config/...``),
  for the machine's addresses; its SHA-256 fingerprint is shown so the operator can compare it with
  the one the browser shows when it asks, once, to trust it.
- **Pairing**: the QR carries a one-time token (128 bits) in the URL's fragment (never sent in a page
  request, so it is in no log). The page's WebSocket (``wss://.../ws?token=...``) must present it;
  the first connection that does gets a session key (sent to the page, kept in its sessionStorage)
  and the token is spent. Reconnections (a Wi-Fi blip, the server restarted) present the session
  key; keys are kept hashed in the config dir for 12 h. Anything else, a spent or an old token
  included, is refused before the handshake (HTTP 403), counted like a stranger.
- **Origin**: a page from another site in the operator's browser cannot use the socket: the
  handshake's Origin must be this server's own.

The iOS app's plain ``ws://IP:PORT`` keeps working beside it on the link's own port.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import json
import logging
import mimetypes
import os
import secrets
import ssl
import threading
import time
from http import HTTPStatus
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

log = logging.getLogger(__name__)

SESSION_HOURS = 12.0
WS_PATH = "/ws"
_ASSETS = ("index.html", "app.js", "style.css")


def config_dir() -> Path:
    """``$XDG_CONFIG_HOME/teledex-rt/web`` (default ``~/.config/teledex-rt/web``), created 0700."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    d = Path(base) / "teledex-rt" / "web"
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    return d


def _addresses() -> list[str]:
    from .net import interfaces

    return [i.address for i in interfaces()]


def ensure_certificate(directory: Path) -> tuple[Path, Path, str]:
    """The install's certificate and key (made on first use), and the certificate's SHA-256 fingerprint."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    cert_path, key_path = directory / "cert.pem", directory / "key.pem"
    if not (cert_path.is_file() and key_path.is_file()):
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
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption()))
        with open(cert_path, "wb") as f:
            f.write(cert.public_bytes(serialization.Encoding.PEM))
        log.info("made the web client's certificate in %s", directory)
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    fp = cert.fingerprint(hashes.SHA256()).hex(":").upper()
    return cert_path, key_path, fp


def tls_context(directory: Path) -> tuple[ssl.SSLContext, str]:
    cert, key, fp = ensure_certificate(directory)
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.load_cert_chain(cert, key)
    return ctx, fp


def _h(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


class Pairing:
    """The one-time token of this start and the session keys of paired pages (persisted, hashed)."""

    def __init__(self, directory: Path):
        self.path = directory / "sessions.json"
        self._lock = threading.Lock()
        self.token = secrets.token_urlsafe(16)
        self._spent: set[str] = set()
        self._sessions = self._load()

    def _load(self) -> dict:
        try:
            data = json.loads(self.path.read_text())
            now = time.time()
            return {k: float(v) for k, v in data.items() if float(v) > now}
        except (OSError, ValueError, AttributeError, TypeError):
            return {}

    def _save(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # our own scratch file
        with os.fdopen(fd, "w") as f:
            json.dump(self._sessions, f)
        os.replace(tmp, self.path)

    def admit(self, token: str | None, session: str | None) -> tuple[bool, str | None, str]:
        """Whether a handshake may proceed: (ok, new session key or None, why not)."""
        with self._lock:
            now = time.time()
            if session:
                exp = self._sessions.get(_h(session))
                if exp is not None and exp > now:
                    return True, None, ""
                return False, None, "unknown or expired session"
            if token and secrets.compare_digest(token, self.token) and token not in self._spent:
                self._spent.add(token)
                key = secrets.token_urlsafe(24)
                self._sessions[_h(key)] = now + SESSION_HOURS * 3600.0
                self._sessions = {k: v for k, v in self._sessions.items() if v > now}
                self._save()
                return True, key, ""
            return False, None, "spent pairing token" if token in self._spent else "no valid pairing token"


def asset(name: str) -> bytes:
    return resources.files("teledex_rt").joinpath("web", name).read_bytes()


class WebFront:
    """``process_request`` of the HTTPS server: the page's files, and the WebSocket's pairing check."""

    def __init__(self, pairing: Pairing, on_refused):
        self.pairing = pairing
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

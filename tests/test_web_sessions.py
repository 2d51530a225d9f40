"""The browser client's session keys and files, with real servers on loopback and real WebSocket clients
(what the page does, without a browser): a key opens only the server that issued it, no token or key is
ever logged (the real CLI at -vv), the certificate, key and sessions files are written whole, and a damaged
one stops ``serve --web`` with one line."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import queue
import re
import signal
import ssl
import subprocess
import sys
import threading

import pytest
from conftest import free_port, wait_until
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from teledex_rt.errors import LinkError
from teledex_rt.link import web
from teledex_rt.link.phone import app_frame
from teledex_rt.link.redact import (
    REDACTED,
    RedactingLogger,
    SecretFilter,
    redact,
    remember,
)
from teledex_rt.link.server import LinkConfig, LinkListener, LinkServer

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def cfgdir(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    return tmp_path / "config" / "teledex-rt" / "web"


def _tls() -> ssl.SSLContext:
    tls = ssl.create_default_context()
    tls.check_hostname, tls.verify_mode = False, ssl.CERT_NONE
    return tls


def _open(port: int, query: str):
    """A WebSocket as the page opens it (its own Origin), with ``query`` (``token=...`` or ``session=...``)."""
    return connect(f"wss://127.0.0.1:{port}/ws?{query}", ssl=_tls(), origin=f"https://127.0.0.1:{port}",
                   open_timeout=10, close_timeout=2)


def _pair(port: int, token: str) -> str:
    """Pair with the token: the session key the server sends first."""
    with _open(port, f"token={token}") as ws:
        return json.loads(ws.recv(timeout=10))["session"]


def _refusal(port: int, query: str) -> tuple[int, bytes]:
    with pytest.raises(InvalidStatus) as e:
        _open(port, query).close()
    return e.value.response.status_code, e.value.response.body


class Samples(LinkListener):
    def __init__(self):
        self.n = 0

    def on_sample(self, s):
        self.n += 1


def _server(web_port: int, scope: str = "arm", host: str = "127.0.0.1") -> LinkServer:
    link = LinkServer(LinkConfig(host=host, port=0, web=True, web_port=web_port, web_scope=scope))
    link.samples = link.add_listener(Samples())
    link.start()
    return link


# ---------------------------------------------------------------- a key opens only the server that issued it
def test_a_key_opens_only_the_server_that_issued_it_and_survives_its_restart(cfgdir, monkeypatch):
    pa, pb = free_port(), free_port()
    a = _server(pa)
    links = [a]
    try:
        key = _pair(pa, a.pairing.token)
        unknown = _refusal(pa, "session=" + "x" * 32)  # what a key nobody issued gets
        assert unknown[0] == 403
        with _open(pa, f"session={key}"):  # its own server admits it (a reload)
            pass
        # another port, same config dir and scope, running at the same time: refused like an unknown key
        b = _server(pb)
        links.append(b)
        before = b.status().refused
        assert _refusal(pb, f"session={key}") == unknown
        assert b.status().refused == before + 1  # counted like a stranger
        b.stop()
        a.stop()
        # the same port, another scope (another robot on this machine): refused
        c = _server(pa, scope="gripper")
        links.append(c)
        assert _refusal(pa, f"session={key}") == unknown and c.status().refused == 1
        c.stop()
        # the same port and scope, another bind address: refused
        d = _server(pa, host="0.0.0.0")
        links.append(d)
        assert _refusal(pa, f"session={key}") == unknown and d.status().refused == 1
        d.stop()
        # the same port and scope, another install (config dir): refused
        monkeypatch.setenv("XDG_CONFIG_HOME", str(cfgdir.parent.parent.parent / "other-config"))
        e = _server(pa)
        links.append(e)
        assert _refusal(pa, f"session={key}") == unknown and e.status().refused == 1
        e.stop()
        monkeypatch.setenv("XDG_CONFIG_HOME", str(cfgdir.parent.parent))
        # the issuing server restarted (same port, same scope, same install): admitted, and it steers
        a2 = _server(pa)
        links.append(a2)
        assert a2.pairing.token != a.pairing.token  # a new start, a new token; the key still works
        with _open(pa, f"session={key}") as ws:
            for i in range(5):
                ws.send(json.dumps(app_frame(position=(0.01 * i, 0, 0))))
            assert wait_until(lambda: a2.samples.n >= 5, timeout=10)
        assert a2.status().refused == 0
        # the file: the issuing server's own (the others paired nothing), 0600, the key hashed with its identity
        [path] = cfgdir.glob("sessions-*.json")
        assert path == web.sessions_path(cfgdir, web.server_identity("127.0.0.1", pa, "arm"))
        assert oct(path.stat().st_mode & 0o777) == "0o600"
        saved = json.loads(path.read_text())
        assert saved["server"] == f"127.0.0.1:{pa}/arm" and len(saved["sessions"]) == 1
        assert key not in path.read_text() and hashlib.sha256(key.encode()).hexdigest() not in saved["sessions"]
        assert not list(cfgdir.glob(".*.tmp"))
    finally:
        for link in links:
            link.stop()


def test_the_old_sessions_file_is_ignored(cfgdir):
    """``sessions.json`` of the previous format (unbound keys, plain hashes) is never read: its keys open
    nothing, a damaged one stops nothing."""
    old_key = "k" * 32
    cfgdir.mkdir(parents=True)
    (cfgdir / "sessions.json").write_text(json.dumps({hashlib.sha256(old_key.encode()).hexdigest(): 4e9}))
    port = free_port()
    link = _server(port)
    try:
        assert _refusal(port, f"session={old_key}")[0] == 403
        key = _pair(port, link.pairing.token)
        with _open(port, f"session={key}"):
            pass
    finally:
        link.stop()
    (cfgdir / "sessions.json").write_bytes(b"\x00garbage{")
    link = _server(port)
    try:
        with _open(port, f"session={key}"):
            pass
    finally:
        link.stop()


def test_a_damaged_sessions_file_stops_the_start_and_frees_the_ports(cfgdir):
    port = free_port()
    path = web.sessions_path(web.config_dir(), web.server_identity("127.0.0.1", port, "arm"))
    path.write_text('{"server": "127.0.0.1:1/arm", "sessions": {}}')  # another server's (a copied file)
    with pytest.raises(LinkError, match="sessions file .* is damaged.*delete it"):
        _server(port)
    path.unlink()
    _server(port).stop()  # the port was given back


def test_a_save_cut_short_leaves_the_old_file_and_no_scratch(tmp_path, monkeypatch):
    path = tmp_path / "sessions-x.json"
    web.write_atomic(path, b"old", 0o600)

    def boom(*a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(web.os, "replace", boom)
    with pytest.raises(OSError):
        web.write_atomic(path, b"new", 0o600)
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sessions-x.json"]


# ---------------------------------------------------------------- no secret in any log record
class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.lines: list[str] = []

    def emit(self, record):
        self.lines.append(self.format(record))


@pytest.fixture
def records():
    logger = logging.getLogger("test.redact")
    h = _Records()
    h.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(h)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False
    yield logger, h
    logger.removeHandler(h)


def test_redact_blanks_websockets_own_debug_lines(records):
    """websockets' real request-line and frame lines (its sans-I/O server, no network), through the
    RedactingLogger the link hands it: no token or key, remembered or not."""
    from websockets.frames import Frame, Opcode
    from websockets.server import ServerProtocol

    logger, h = records
    token, key, unseen = "Tok3n_" + "a" * 16, "K3y-" + "b" * 28, "N0tRemembered" + "c" * 19
    remember(token)
    remember(key)
    proto = ServerProtocol(logger=logging.LoggerAdapter(RedactingLogger(logger), {"websocket": None}))
    proto.receive_data(f"GET /ws?token={token}&x=1 HTTP/1.1\r\nHost: 127.0.0.1:8889\r\nUpgrade: websocket\r\n"
                       f"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                       f"Sec-WebSocket-Version: 13\r\nReferer: https://127.0.0.1:8889/#t={unseen}\r\n\r\n".encode())
    [request] = proto.events_received()
    proto.send_response(proto.accept(request))
    proto.send_text(json.dumps({"session": key}).encode())
    proto.send_text(json.dumps({"session": unseen}).encode())
    proto.send_text(json.dumps({"session": unseen * 8, "pad": "p" * 400}).encode())  # elided by websockets
    text = "\n".join(h.lines)
    assert "< GET /ws?token=[redacted]&x=1 HTTP/1.1" in text
    assert "#t=[redacted]" in text
    assert '> TEXT \'{"session": "[redacted]"}\'' in text
    long = str(Frame(Opcode.TEXT, json.dumps({"session": unseen * 8, "pad": "p" * 400}).encode()))
    assert "..." in long and unseen[:20] in long  # websockets elides it: the part of the key left is blanked
    assert unseen[:8] not in redact(long) and "[682 bytes]" in text
    for s in (token, key, unseen, unseen[:12], key[-12:]):
        assert s not in text
    for line in h.lines:  # a handler's SecretFilter after the logger changes nothing
        assert redact(line) == line, line
    # the shapes alone, on lines websockets writes
    for line, secret in ((f"< GET /ws?session={unseen} HTTP/1.1", unseen),
                         (f"> TEXT '{{\"session\": \"{unseen}\"}}' [46 bytes]", unseen),
                         (f"https://10.0.0.2:8889/#t={unseen}", unseen),
                         (f"x {Frame(Opcode.TEXT, json.dumps({'session': unseen}).encode())!s}", unseen)):
        assert secret not in redact(line) and REDACTED in redact(line), line
    assert redact("< GET /ws HTTP/1.1") == "< GET /ws HTTP/1.1"  # nothing else is touched
    assert redact("sessions 3, tokens none") == "sessions 3, tokens none"


def test_the_filter_and_the_logger_blank_tracebacks_and_arguments(records):
    logger, h = records
    secret = "S3cret" + "d" * 20
    remember(secret)
    RedactingLogger(logger).debug("key %s here", secret)
    try:
        raise ValueError(f"bad key {secret}")
    except ValueError:
        RedactingLogger(logger).exception("failed")
    f = SecretFilter()
    rec = logging.LogRecord("x", logging.ERROR, __file__, 1, "got %r", (secret,), None)
    assert f.filter(rec) and secret not in rec.getMessage()
    try:
        raise RuntimeError(secret)
    except RuntimeError:
        rec = logging.LogRecord("x", logging.ERROR, __file__, 1, "boom", None, sys.exc_info())
    f.filter(rec)
    assert secret not in logging.Formatter().format(rec)
    text = "\n".join(h.lines)
    assert "key [redacted] here" in text and "ValueError: bad key [redacted]" in text and secret not in text


class _Lines:
    """A child's stream read on a thread: each line as it comes (wait for one, no polling)."""

    def __init__(self, stream):
        self.all: list[str] = []
        self._q: queue.Queue = queue.Queue()
        self._t = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._t.start()

    def _read(self, stream):
        for line in stream:
            self.all.append(line)
            self._q.put(line)
        self._q.put(None)

    def wait_for(self, pred, timeout=30.0) -> str:
        while True:
            line = self._q.get(timeout=timeout)
            if line is None:
                raise AssertionError("the process ended: " + "".join(self.all))
            if pred(line):
                return line

    def join(self):
        self._t.join(10)
        return "".join(self.all)


def test_serve_web_vv_logs_no_token_and_no_key(cfgdir):
    """The real CLI at -vv (websockets' own debug lines on): a page pairs with the token, reconnects with
    its key and steers; the app's port is asked with the token too. Log records (stderr) carry neither
    secret; stdout, the operator's screen, shows the token only in the page URL it prints to be opened."""
    web_port = free_port()
    env = dict(os.environ, XDG_CONFIG_HOME=str(cfgdir.parent.parent), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "teledex_rt.cli", "serve", "--web", "-vv", "--host", "127.0.0.1",
                             "--port", "0", "--web-port", str(web_port), "--status-every", "0.5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    out, err = _Lines(proc.stdout), _Lines(proc.stderr)
    try:
        url_line = out.wait_for(lambda s: "#t=" in s)
        token = url_line.split("#t=", 1)[1].split()[0]
        err.wait_for(lambda s: "browser client on https://" in s)
        app_port = int(err.wait_for(lambda s: "link listening on" in s).split(":")[-1])
        key = _pair(web_port, token)
        assert _refusal(web_port, f"token={token}")[0] == 403  # spent
        with _open(web_port, f"session={key}") as ws:
            done = threading.Event()

            def steer():  # the page's cadence (50 Hz) until the operator's screen shows the frames taken
                i = 0
                while not done.wait(0.02):
                    ws.send(json.dumps(app_frame(position=(0.001 * i, 0, 0), button=True)))
                    i += 1

            sender = threading.Thread(target=steer, daemon=True)
            sender.start()
            try:
                out.wait_for(lambda s: (m := re.search(r"\|\s*([\d.]+) fps", s)) is not None and float(m[1]) > 0)
            finally:
                done.set()
                sender.join(10)
        with connect(f"ws://127.0.0.1:{app_port}/?token={token}&session={key}", open_timeout=10):
            pass
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    stdout, stderr = out.join(), err.join()
    assert rc == 0, stderr
    # -vv did log websockets' request lines and frames, in which the secrets were blanked
    assert "websockets.server" in stderr and "> TEXT" in stderr and "< GET /ws?token=[redacted]" in stderr
    assert "< GET /ws?session=[redacted]" in stderr and "< GET /?token=[redacted]&session=[redacted]" in stderr
    assert token not in stderr and key not in stderr
    # stdout: the key never; the token only in the URL of the pairing block, printed for the operator
    assert key not in stdout
    with_token = [s for s in stdout.splitlines() if token in s]
    assert with_token == [url_line.rstrip("\n")], with_token
    assert url_line.rstrip().endswith(f"https://127.0.0.1:{web_port}/#t={token}")
    assert "stopped. " in stdout and "stopped. 0 frames" not in stdout


# ---------------------------------------------------------------- damaged files: one line, exit 2
def _pem_pair(cfgdir):
    cfgdir.mkdir(parents=True, exist_ok=True)
    cert, key, _ = web.ensure_certificate(cfgdir)
    return cert, key


def _damage(case: str, cfgdir, port: int):
    if case == "sessions":
        cfgdir.mkdir(parents=True, exist_ok=True)
        path = web.sessions_path(cfgdir, web.server_identity("127.0.0.1", port, ""))
        path.write_bytes(b'{"server": "127.0.0.1:')  # cut short
        return path, "delete it"
    cert, key = _pem_pair(cfgdir)
    if case == "truncated cert":
        data = cert.read_bytes()
        cert.write_bytes(data[: len(data) // 2])
        return cert, f"delete it and {key}"
    if case == "empty key":
        key.write_bytes(b"")
        return key, f"delete it and {cert}"
    if case == "key without cert":
        cert.unlink()
        return key, f"delete {key}"
    if case == "another pair's key":
        other = cfgdir.parent / "other"
        other.mkdir()
        key.write_bytes(web.ensure_certificate(other)[1].read_bytes())
        return cert, "delete both"
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["truncated cert", "empty key", "key without cert", "another pair's key",
                                  "sessions"])
def test_serve_web_with_a_damaged_file_says_which_in_one_line(case, cfgdir):
    port = free_port()
    path, fix = _damage(case, cfgdir, port)
    env = dict(os.environ, XDG_CONFIG_HOME=str(cfgdir.parent.parent))
    r = subprocess.run([sys.executable, "-m", "teledex_rt.cli", "serve", "--web", "--host", "127.0.0.1", "--port", "0",
                        "--web-port", str(port), "--duration", "30", "--no-qr"], capture_output=True, text=True,
                       timeout=60, env=env, cwd=ROOT, check=False)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith("teledex-rt: error: the browser client's") and str(path) in lines[0]
    assert fix in lines[0], lines[0]


def test_a_certificate_without_its_key_is_replaced(cfgdir, caplog):
    _, key = _pem_pair(cfgdir)
    fp0 = web.ensure_certificate(cfgdir)[2]
    key.unlink()  # a first start cut short between the two files
    with caplog.at_level(logging.WARNING, "teledex_rt.link.web"):
        fp1 = web.ensure_certificate(cfgdir)[2]
    assert fp1 != fp0 and "has no key beside it" in caplog.text
    assert web.ensure_certificate(cfgdir)[2] == fp1


_FIRST_START = """
import json, sys
from pathlib import Path
from teledex_rt.link import web
print("ready", flush=True)
sys.stdin.readline()  # go: every process is loaded and waiting
cert, key, fp = web.ensure_certificate(Path(sys.argv[1]))
print(json.dumps(fp), flush=True)
"""


def test_servers_started_at_once_make_one_pair(tmp_path):
    d = tmp_path / "web"
    d.mkdir(mode=0o700)
    n = 4
    procs = [subprocess.Popen([sys.executable, "-c", _FIRST_START, str(d)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT) for _ in range(n)]
    try:
        for p in procs:  # all loaded (cryptography imported) before any starts
            assert p.stdout.readline().strip() == "ready", p.stderr.read()
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        results = [p.communicate(timeout=60) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert all(p.returncode == 0 for p in procs), [e for _, e in results]
    fps = {json.loads(o) for o, _ in results}
    assert len(fps) == 1
    assert sorted(x.name for x in d.iterdir()) == [".lock", "cert.pem", "key.pem"]  # one pair, no scratch
    assert oct((d / "key.pem").stat().st_mode & 0o777) == "0o600"
    assert web.ensure_certificate(d)[2] == fps.pop()

"""Zenoh's own security under teledex-rt's sealed lines, through ``--zenoh-config``: TLS with mutual
certificates (mTLS), user-password authentication and access control, on real sessions. The configs are the
ones docs/security.md shows (written here as JSON, which JSON5 reads); the certificates are made here."""

from __future__ import annotations

import datetime
import ipaddress
import json
import signal
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("zenoh")

from conftest import connect_phone, free_port
from test_zenoh import CLI, Output, follower, stream_until

from teledex_rt.link.phone import app_frame
from teledex_rt.link.zbus import open_session


def _pki(d) -> None:
    """A CA, and certificates it signs for ``robot``, ``operator`` and ``guest`` (localhost); a ``rogue`` one
    signed by another CA."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)

    def name(cn):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def make(cn, issuer, issuer_key, ca=False):
        key = ec.generate_private_key(ec.SECP256R1())
        b = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(name(issuer)).public_key(key.public_key())
             .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(days=1))
             .not_valid_after(now + datetime.timedelta(days=30)))
        if ca:
            b = b.add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        else:
            b = b.add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                             x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                                critical=False)
        cert = b.sign(issuer_key or key, hashes.SHA256())
        (d / f"{cn}.key").write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                        serialization.NoEncryption()))
        (d / f"{cn}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        return key

    ca = make("ca", "ca", None, ca=True)
    for cn in ("robot", "operator", "guest"):
        make(cn, "ca", ca)
    other = make("other-ca", "other-ca", None, ca=True)
    make("rogue", "other-ca", other)


def _config(d, me: str, port: int, user: str, password: str, listen: bool = False, ca: str = "ca") -> str:
    """A Zenoh config of ``me`` (docs/security.md's shape): TLS with mTLS, user-password; the robot's side
    also listens, holds the user dictionary and the access control (only ``operator`` and ``robot`` may use
    ``teledex/**``)."""
    tls = {"root_ca_certificate": str(d / f"{ca}.pem"), "enable_mtls": True}
    cfg: dict = {"transport": {"link": {"tls": tls}, "auth": {"usrpwd": {"user": user, "password": password}}}}
    if listen:
        tls.update(listen_private_key=str(d / f"{me}.key"), listen_certificate=str(d / f"{me}.pem"))
        cfg["listen"] = {"endpoints": [f"tls/localhost:{port}"]}
        cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(d / "users.txt")
        cfg["access_control"] = {
            "enabled": True, "default_permission": "deny",
            "rules": [{"id": "teledex", "permission": "allow", "flows": ["ingress", "egress"],
                       "messages": ["put", "declare_subscriber", "query", "declare_queryable", "reply"],
                       "key_exprs": ["teledex/**"]}],
            "subjects": [{"id": "paired", "usernames": ["robot", "operator"]}],
            "policies": [{"rules": ["teledex"], "subjects": ["paired"]}]}
    else:
        tls.update(connect_private_key=str(d / f"{me}.key"), connect_certificate=str(d / f"{me}.pem"))
        cfg["connect"] = {"endpoints": [f"tls/localhost:{port}"]}
    path = d / f"{me}-{user}-{password}-{ca}.json5"
    path.write_text(json.dumps(cfg, indent=1))
    return str(path)


@pytest.fixture
def pki(tmp_path):
    d = tmp_path / "pki"
    d.mkdir()
    _pki(d)
    (d / "users.txt").write_text("robot:robot-pw\noperator:operator-pw\nguest:guest-pw\n")
    return d


def test_only_a_peer_with_the_ca_s_certificate_the_password_and_the_acl_s_blessing_is_heard(pki):
    """Every peer subscribes to the robot's key, then the robot publishes until the operator (the positive
    control, connected the same way at the same time) has heard it many times: no stranger heard one, and
    those refused at the transport never even had a peer."""
    port = free_port()
    robot = open_session(config_file=_config(pki, "robot", port, "robot", "robot-pw", listen=True))
    peers = {"operator": ("operator", "operator", "operator-pw", "ca"),
             "no client certificate": ("rogue", "operator", "operator-pw", "ca"),
             "a certificate of another CA": ("rogue", "operator", "operator-pw", "other-ca"),
             "a wrong password": ("operator", "operator", "wrong", "ca"),
             "a user the ACL does not allow": ("guest", "guest", "guest-pw", "ca")}
    sessions, heard, new = {}, {why: 0 for why in peers}, threading.Condition()

    def hear(why):
        def on(_sample):
            with new:
                heard[why] += 1
                new.notify_all()
        return on

    try:
        for why, (me, user, pw, ca) in peers.items():
            path = _config(pki, me, port, user, pw, ca=ca)
            if why == "no client certificate":
                cfg = json.loads(Path(path).read_text())
                tls = cfg["transport"]["link"]["tls"]
                del tls["connect_private_key"], tls["connect_certificate"]
                Path(path).write_text(json.dumps(cfg))
            try:
                sessions[why] = open_session(config_file=path)
            except Exception:  # noqa: BLE001, S112 - refused at open: it can hear nothing
                continue
            sessions[why].declare_subscriber("teledex/arm1/phone", hear(why))
        with new:
            k = 0
            while heard["operator"] < 20:
                k += 1
                robot.put("teledex/arm1/phone", b"line")
                new.wait(0.05)
                assert k < 1200, f"the operator never heard the robot: {heard}"
        assert {why: n for why, n in heard.items() if why != "operator" and n} == {}
        for why in ("no client certificate", "a certificate of another CA", "a wrong password"):
            assert why not in sessions or not list(sessions[why].info.peers_zid()), why
        assert list(sessions["a user the ACL does not allow"].info.peers_zid())  # connected, and still deaf
    finally:
        for s in sessions.values():
            s.close()
        robot.close()


def test_serve_and_run_over_tls_with_mtls_and_a_password(pki, tmp_path, monkeypatch):
    """The product path: `serve --zenoh P --zenoh-config` and `run --source zenoh:P --zenoh-config`."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    prefix, port, zport = "teledex/arm1", free_port(), free_port()
    out = tmp_path / "ticks.jsonl"
    server = subprocess.Popen(CLI + ["serve", "--host", "127.0.0.1", "--port", str(port), "--no-qr", "--zenoh", prefix,
                                     "--zenoh-config", _config(pki, "robot", zport, "robot", "robot-pw", listen=True)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    s_out = Output(server)
    s_out.wait_for("fingerprint")
    ctrl, c_out = follower(prefix, ["--zenoh-config", _config(pki, "operator", zport, "operator", "operator-pw")], out)
    R = np.eye(3)
    try:
        phone = connect_phone(port, server)
        stream_until(phone, c_out, prefix)
        phone.play([app_frame(R, [0, 0.04 * min(1.0, i / 60), 0], button=True) for i in range(150)])
        phone.close()
        ctrl.send_signal(signal.SIGINT)
        ctrl.wait(timeout=30)
    finally:
        ctrl.kill()
        server.kill()
    assert ctrl.returncode == 0, c_out.text()[-3000:]
    ticks = [json.loads(x) for x in out.read_text().splitlines()]
    ee = np.array([k["ee_pos"] for k in ticks])
    k0 = [k["status"] for k in ticks].index("tracking")
    np.testing.assert_allclose(ee[-1] - ee[k0], [0, 0, 0.04], atol=0.008)

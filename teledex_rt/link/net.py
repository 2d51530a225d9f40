"""Network helpers for pairing: interface addresses, who holds a port, the QR text.

Nothing here sends a packet: addresses come from the interface table, not from
"connect a UDP socket to a public address" tricks.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
from dataclasses import dataclass

import psutil

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Interface:
    """An up, non-loopback IPv4 interface a phone could reach.

    Attributes:
        name: OS name of the interface ("en0", "wlan0", "eth0").
        address: Its IPv4 address.
        private: True for RFC 1918 / link-local addresses (a LAN).
    """

    name: str
    address: str
    private: bool


_VIRTUAL_PREFIXES = ("docker", "br-", "veth", "virbr", "vmnet", "vboxnet", "utun", "tailscale", "zt")


def interfaces() -> list[Interface]:
    """Up, non-loopback IPv4 interfaces, likely phone-facing ones (private, physical) first."""
    try:
        addrs = psutil.net_if_addrs()
        stats = psutil.net_if_stats()
    except (OSError, RuntimeError) as exc:  # sandboxed or exotic systems
        log.debug("cannot list interfaces: %s", exc)
        return []
    out = []
    for name, entries in addrs.items():
        st = stats.get(name)
        if st is not None and not st.isup:
            continue
        for a in entries:
            if a.family != socket.AF_INET:
                continue
            ip = ipaddress.IPv4Address(a.address)
            if ip.is_loopback or ip.is_unspecified:
                continue
            out.append(Interface(name, a.address, ip.is_private))
    out.sort(key=lambda i: (not i.private, i.name.startswith(_VIRTUAL_PREFIXES), i.name))
    return out


@dataclass(frozen=True)
class PairingAddress:
    """What the QR code will carry.

    Attributes:
        text: "IP:PORT", the exact text the app expects.
        others: Other interfaces a phone might be on (for the operator's hint).
        warning: Why this address may not work (or "").
    """

    text: str
    others: tuple[Interface, ...]
    warning: str = ""


def pairing_address(bind_host: str, port: int) -> PairingAddress:
    """Choose the "IP:PORT" the phone should dial for a server bound to ``bind_host``."""
    if bind_host not in ("", "0.0.0.0", "::"):
        try:
            if ipaddress.ip_address(bind_host).is_loopback:
                return PairingAddress(
                    f"{bind_host}:{port}", (), "bound to loopback: a phone cannot reach it; use --host 0.0.0.0"
                )
        except ValueError:  # a host name
            pass
        return PairingAddress(f"{bind_host}:{port}", ())
    found = interfaces()
    if not found:
        return PairingAddress(f"127.0.0.1:{port}", (), "no network interface found: a phone cannot reach this machine")
    return PairingAddress(f"{found[0].address}:{port}", tuple(found[1:]))


def port_holder(port: int) -> str | None:
    """Describe the process listening on TCP ``port`` ("pid 123 (python3 server.py)"), if it can be found."""
    try:
        conns = psutil.net_connections(kind="tcp")
    except (psutil.AccessDenied, OSError, RuntimeError):
        return None
    for c in conns:
        if c.status == psutil.CONN_LISTEN and c.laddr and c.laddr.port == port:
            if c.pid is None:
                return "a process of another user (pid not visible)"
            try:
                p = psutil.Process(c.pid)
                cmd = " ".join(p.cmdline()[:4]) or p.name()
            except (psutil.Error, OSError):
                cmd = "?"
            return f"pid {c.pid} ({cmd})"
    return None


def qr_text(text: str) -> str:
    """The QR code of ``text`` drawn with terminal block characters."""
    import io

    import segno

    buf = io.StringIO()
    segno.make(text, error="l", micro=False).terminal(out=buf, compact=True, border=2)
    return buf.getvalue()

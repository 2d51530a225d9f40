"""Shared fixtures: a real link on loopback and real WebSocket phones."""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

from teledex_rt.link import LinkConfig, LinkServer
from teledex_rt.link.phone import ScriptedPhone, app_frame
from teledex_rt.paths import data_file, hand_sequence

os.environ.setdefault("MUJOCO_GL", "egl")

#: The real hand recordings the package ships (teledex_rt/data): nothing outside the repo is read.
DATA = str(data_file(""))


_GIVEN: set[int] = set()  #: ports handed out in this test process: never handed out twice


def free_port() -> int:
    """A loopback TCP port nothing listens on now, and not one this process was given before (two
    servers of one test, started one after the other, never get the same port)."""
    while True:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in _GIVEN:
            _GIVEN.add(port)
            return port


def connect_phone(port: int, proc=None, timeout: float = 30.0) -> ScriptedPhone:
    """A scripted phone connected to a server on ``port`` that is starting up (``proc``: its process, whose
    error output is shown if it exits first)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(err or out)
        try:
            return ScriptedPhone(f"ws://127.0.0.1:{port}").connect()
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"no server came up on port {port}")


def wait_until(pred, timeout: float = 3.0, period: float = 0.005) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(period)
    return pred()


@pytest.fixture
def make_link():
    links = []

    def make(**kw) -> LinkServer:
        kw.setdefault("host", "127.0.0.1")
        kw.setdefault("port", 0)
        link = LinkServer(LinkConfig(**kw))
        link.start()
        links.append(link)
        return link

    yield make
    for link in links:
        link.stop()


@pytest.fixture
def link(make_link) -> LinkServer:
    return make_link()


@pytest.fixture
def make_phone():
    phones = []

    def make(port: int, **kw) -> ScriptedPhone:
        phone = ScriptedPhone(f"ws://127.0.0.1:{port}/", **kw).connect()
        phones.append(phone)
        return phone

    yield make
    for p in phones:
        p.close()


@pytest.fixture(scope="session")
def hand_world() -> np.ndarray:
    return hand_sequence("world")


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def frame(i: int = 0, **kw) -> dict:
    """A valid app frame whose content encodes i (position x = i mm, yaw = i mrad)."""
    kw.setdefault("button", True)
    return app_frame(rot_z(i * 1e-3), [i * 1e-3, 0.01, -0.02], **kw)

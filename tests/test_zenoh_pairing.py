"""The Zenoh path's pairing and its refusals: the per-robot secret (made once, 0600, never partial, shared
by servers started at once), the seal, and the one-line errors of a bad prefix, a missing or exposed
secret and a follower told no way to the server, before anything is opened or written."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytest.importorskip("zenoh")

from teledex_rt.errors import ConfigError  # noqa: E402
from teledex_rt.link.zauth import ZenohSecret, check_prefix  # noqa: E402

CLI = [sys.executable, "-m", "teledex_rt.cli"]


def _cli(args, cfg, cwd=None, timeout=120):
    env = dict(os.environ, XDG_CONFIG_HOME=str(cfg), MUJOCO_GL="egl")
    return subprocess.run(CLI + args, capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd)


def _one_line(r, *words) -> None:
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize("prefix", ["a/**", "/", "a//b", "a?b", "teledex/*/phone", "a/", "$x", "a/../b", ""])
def test_a_prefix_with_a_wildcard_or_an_empty_chunk_is_refused(prefix):
    with pytest.raises(ConfigError) as e:
        check_prefix(prefix)
    assert "--zenoh" in str(e.value) and "wildcard" in str(e.value)


@pytest.mark.parametrize("argv", [["serve", "--zenoh", "a/**", "--no-qr", "--duration", "0.1"],
                                  ["serve", "--zenoh", "a//b", "--no-qr", "--duration", "0.1"],
                                  ["run", "--robot", "xarm7", "--driver", "sim", "--source", "zenoh:a?b"],
                                  ["record", "--robot", "xarm7", "--source", "zenoh:/", "--out", "new.hdf5"]])
def test_the_cli_refuses_a_bad_prefix_in_one_line_and_writes_nothing(tmp_path, argv):
    work = tmp_path / "work"
    work.mkdir()
    r = _cli(argv, tmp_path / "config", cwd=work)
    _one_line(r, "--zenoh" if argv[0] == "serve" else "--source")
    assert not list(work.iterdir())  # no recording, no lock, no capture
    assert not (tmp_path / "config").exists()  # and no secret made for it


def test_a_follower_without_the_secret_or_a_way_to_the_server_is_told_in_one_line(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    base = ["record", "--robot", "xarm7", "--source", "zenoh:teledex/arm1", "--out", "new.hdf5"]
    _one_line(_cli(base + ["--zenoh-connect", "tcp/127.0.0.1:1"], tmp_path / "config", cwd=work),
              "--zenoh-secret", "serve --zenoh")
    ZenohSecret.create_or_load(tmp_path / "config" / "teledex-rt" / "zenoh" / "teledex+arm1.secret")  # as serve makes it
    _one_line(_cli(base, tmp_path / "config", cwd=work), "--zenoh-connect", "--zenoh-scout")
    assert not list(work.iterdir())


def test_the_secret_is_made_once_private_and_whole_and_an_exposed_or_damaged_one_is_refused(tmp_path):
    path = tmp_path / "zenoh" / "teledex+arm1.secret"
    a, made = ZenohSecret.create_or_load(path)
    b, again = ZenohSecret.create_or_load(path)
    assert made and not again and a.fingerprint == b.fingerprint
    assert (path.stat().st_mode & 0o777) == 0o600 and not [p for p in path.parent.iterdir() if p != path]
    assert a.fingerprint not in path.read_text() and path.read_text().strip() not in repr(a)
    line = a.seal("teledex/arm1/phone", b'{"v": 2}')
    assert b.open("teledex/arm1/phone", line) == b'{"v": 2}'
    assert b.open("teledex/arm2/phone", line) is None  # another robot's key: never valid there
    assert ZenohSecret.generate().open("teledex/arm1/phone", line) is None
    tampered = line[:-2] + b"3}"
    assert a.open("teledex/arm1/phone", tampered) is None
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        ZenohSecret.load(path)
    os.chmod(path, 0o600)
    link = tmp_path / "zenoh" / "link.secret"
    link.symlink_to(path)
    with pytest.raises(ConfigError, match="not a symbolic link"):
        ZenohSecret.load(link)  # another user's file could be behind it
    link.unlink()
    os.chmod(path.parent, 0o777)
    with pytest.raises(ConfigError, match="chmod 700"):
        ZenohSecret.load(path)  # anyone could swap the file
    os.chmod(path.parent, 0o700)
    path.write_text("not hex\n")
    with pytest.raises(ConfigError, match="damaged"):
        ZenohSecret.load(path)


def test_servers_started_at_once_share_one_secret(tmp_path):
    """Four processes make the same robot's secret at the same moment (released together by one line on
    stdin): one file, every process holds the same key, nothing partial left beside it."""
    path = tmp_path / "zenoh" / "teledex+arm1.secret"
    code = ("import sys; from teledex_rt.link.zauth import ZenohSecret; print('ready', flush=True); "
            f"sys.stdin.readline(); print(ZenohSecret.create_or_load({str(path)!r})[0].fingerprint)")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for _ in range(4)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    prints = {p.communicate(timeout=60)[0].strip() for p in procs}
    assert len(prints) == 1 and prints == {ZenohSecret.load(path).fingerprint}
    assert [p.name for p in path.parent.iterdir()] == [path.name]


def test_a_bad_zenoh_config_or_endpoint_is_one_line(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: ")
    for extra, flag in ((["--zenoh-config", str(bad)], "--zenoh-config"),
                        (["--zenoh-config", str(tmp_path / "none.json5")], "--zenoh-config"),
                        (["--zenoh-listen", "tcp/999.0.0.1:1"], "--zenoh-listen")):
        r = _cli(["serve", "--zenoh", "teledex/arm1", "--no-qr", "--duration", "0.1", "--port", "0"] + extra,
                 tmp_path / "config")
        _one_line(r, flag)
        assert "/root/.cargo" not in r.stderr and "lib.rs" not in r.stderr

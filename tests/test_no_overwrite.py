"""Nothing is ever overwritten (issue 27): every command that writes a file refuses an existing one, and
every command that writes a folder refuses a non-empty one unless ``--replace`` (then only its own files
are overwritten, nothing deleted). The refusal is one line on stderr naming the flag, exit status 2,
before any heavy work, and leaves the folder exactly as it was.

The commands are real subprocesses (as a user runs them); :data:`CASES` is the one list of them, and
:func:`test_every_file_writing_option_has_a_case` fails when a command gains an output option without one.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import pytest

from conftest import frame, wait_until
from teledex_rt.errors import ConfigError, TraceError
from teledex_rt.link import LinkConfig, LinkServer, read_trace
from teledex_rt.paths import data_file, out_folder

CLI = [sys.executable, "-m", "teledex_rt.cli"]
TRACE = str(data_file("demo_trace.jsonl"))
LANDMARKS = str(data_file("human_hand_world_landmarks.npy"))

#: the options through which a command writes a file or a folder
WRITING = ("--out", "--capture", "--video")
SENTINEL = b"someone's data \x00\xff: never overwritten\n"
OLD = 1_000_000_000  # the sentinels' mtime [s]: any write moves it to now

F = "{file}"  # an existing file holding SENTINEL (named held<suffix> for the case's suffix)
D = "{dir}"  # an existing folder holding one file

# (command, flag, arguments, suffix of the existing file): every file-writing option of `teledex-rt`, each
# pointed at something that exists, with arguments that would otherwise run (or fail only much later)
CASES = [
    ("serve", "--capture", ["serve", "--host", "127.0.0.1", "--port", "0", "--no-qr", "--duration", "0.1",
                            "--capture", F], ".jsonl"),
    ("sim", "--capture", ["sim", "--robot", "xarm7", "--headless", "--host", "127.0.0.1", "--port", "0", "--no-qr",
                          "--duration", "0.1", "--capture", F], ".jsonl"),
    ("replay", "--out", ["replay", TRACE, "--no-sim", "--out", F], ".jsonl"),
    ("replay", "--video", ["replay", TRACE, "--out", "new.jsonl", "--video", F], ".mp4"),
    ("demo", "--out", ["demo", "--no-render", "--out", D], ""),
    ("demo", "--video", ["demo", "--no-render", "--out", "new-demo", "--video", F], ".mp4"),
    ("retarget", "--out", ["retarget", LANDMARKS, "--out", F], ".npy"),
    ("record", "--out", ["record", "--from-trace", TRACE, "--out", F], ".hdf5"),
    ("record", "--capture", ["record", "--out", "new.hdf5", "--host", "127.0.0.1", "--port", "0", "--no-qr",
                             "--duration", "0.1", "--capture", F], ".jsonl"),
    ("replay-episode", "--video", ["replay-episode", "missing.hdf5", "--episode", "0", "--video", F], ".mp4"),
    ("export", "--out", ["export", "missing.hdf5", "--to", "lerobot", "--out", D], ""),
    ("bench", "--out", ["bench", "--quick", "--suite", "link", "--out", D], ""),
    ("hardware build", "--out", ["hardware", "build", "--no-render", "--no-step", "--out", D], ""),
    ("robot new", "--out", ["robot", "new", "missing.urdf", "--out", F], ".toml"),
    ("run", "--out", ["run", "--driver", "sim", "--robot", "xarm7", "--trace", TRACE, "--out", F], ".jsonl"),
    ("run", "--capture", ["run", "--driver", "sim", "--robot", "xarm7", "--bind", "127.0.0.1", "--link-port", "0",
                          "--no-qr", "--duration", "0.1", "--capture", F], ".jsonl"),
    ("calibrate", "--out", ["calibrate", "--port", "/dev/teledex-no-such-bus", "--out", F], ".json"),
]

#: ``record --out`` appends episodes to an existing recording by design: what it refuses is a file that is
#: not one (the message names the file, which is positional elsewhere, not the flag)
APPENDS = {("record", "--out")}
def _commands(parser: argparse.ArgumentParser, prefix: str = ""):
    """(command, parser) of every subcommand, nested ones (``hardware build``) by their full name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                full = f"{prefix} {name}".strip()
                yield full, sub
                yield from _commands(sub, full)


def test_every_file_writing_option_has_a_case():
    from teledex_rt.cli import build_parser

    found = {(cmd, opt) for cmd, p in _commands(build_parser()) for a in p._actions for opt in a.option_strings
             if opt in WRITING}
    listed = {(cmd, flag) for cmd, flag, _, _ in CASES}
    assert found - listed == set(), "a command writes a file through an option CASES does not try"
    assert listed - found == set(), "CASES names an option the command line does not have"
    assert {"serve", "sim", "run", "record"} <= {cmd for cmd, flag in found if flag == "--capture"}
    # the commands that write a folder of their own files take --replace (export's folder is LeRobot's: never)
    replace = {cmd for cmd, p in _commands(build_parser()) if "--replace" in p._option_string_actions}
    assert replace == {"demo", "bench", "hardware build"}


def _snapshot(root):
    """Every path under ``root`` with its size, mtime and (files) content."""
    snap = {}
    for p in sorted(root.rglob("*")):
        st = p.stat()
        snap[str(p.relative_to(root))] = (st.st_mtime_ns, st.st_size, p.read_bytes() if p.is_file() else None)
    return snap


@pytest.mark.parametrize("command, flag, argv, suffix",
                         [pytest.param(*c, id=f"{c[0]} {c[1]}") for c in CASES])
def test_an_existing_output_is_refused_and_left_alone(tmp_path, command, flag, argv, suffix):
    held = tmp_path / f"held{suffix}"
    held.write_bytes(SENTINEL)
    full = tmp_path / "full"
    full.mkdir()
    (full / "mine.txt").write_bytes(SENTINEL)
    for p in (held, full / "mine.txt", full):
        os.utime(p, (OLD, OLD))
    before = _snapshot(tmp_path)
    args = [str(held) if a == F else str(full) if a == D else a for a in argv]
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("DISPLAY", None)
    r = subprocess.run(CLI + args, check=False, capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("teledex-rt: error: "), r.stderr
    assert "Traceback" not in r.stderr
    if (command, flag) not in APPENDS:
        assert flag in lines[0], lines[0]
    assert _snapshot(tmp_path) == before  # the sentinel's bytes and mtime, and not one new file or folder
    assert held.read_bytes() == SENTINEL and held.stat().st_mtime_ns == OLD * 10**9


def test_demo_replace_overwrites_only_its_own_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_bytes(SENTINEL)  # someone's
    (out / "demo_link.png").write_bytes(b"an old demo plot")  # the demo's own, from an earlier run
    for p in out.iterdir():
        os.utime(p, (OLD, OLD))
    env = dict(os.environ, MUJOCO_GL="egl")
    r = subprocess.run(CLI + ["demo", "--link", "--speed", "3", "--no-render", "--replace", "--out", str(out)],
                       check=False, capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["demo_link.png", "notes.txt"]  # nothing added, nothing deleted
    assert (out / "notes.txt").read_bytes() == SENTINEL and (out / "notes.txt").stat().st_mtime_ns == OLD * 10**9
    assert (out / "demo_link.png").read_bytes().startswith(b"\x89PNG")  # its own file: written anew
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_out_folder_takes_a_new_or_empty_folder_and_refuses_one_that_holds_something(tmp_path):
    assert out_folder("--out", str(tmp_path / "new")) == str(tmp_path / "new")
    assert out_folder("--out", str(tmp_path)) == str(tmp_path)  # empty
    assert out_folder("--out", str(tmp_path / "a" / "b"), parents=True)
    with pytest.raises(ConfigError, match="does not exist"):
        out_folder("--out", str(tmp_path / "a" / "b"))
    (tmp_path / "x").write_text("x")
    with pytest.raises(ConfigError, match=r"--out .*holds 1 entry, e.g. 'x'.*--replace"):
        out_folder("--out", str(tmp_path))
    assert out_folder("--out", str(tmp_path), replace=True) == str(tmp_path)
    with pytest.raises(ConfigError, match="this is a file"):
        out_folder("--out", str(tmp_path / "x"), replace=True)
    with pytest.raises(ConfigError, match="is a file"):
        out_folder("--out", str(tmp_path / "x" / "y"), parents=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]  # a check makes nothing


# ---- the link's capture: a new file; a restarted server appends to its own ---------------------------

def _send_one(link: LinkServer, i: int, make_phone) -> None:
    """One phone connects, sends frame ``i``, which the link takes, and leaves; returns when the link saw it go."""
    last = link.status().accepted
    phone = make_phone(link.port)
    phone.send(frame(i))
    assert wait_until(lambda: link.status().accepted > last, timeout=5)
    phone.close()
    assert wait_until(lambda: not link.connected, timeout=5)


def test_a_restarted_link_appends_to_its_own_capture_and_a_fresh_one_refuses_it(tmp_path, make_phone):
    cap = tmp_path / "cap.jsonl"
    link = LinkServer(LinkConfig(host="127.0.0.1", port=0, capture=str(cap)))
    try:
        link.start()
        _send_one(link, 1, make_phone)
        link.stop()
        first = cap.read_bytes()
        assert first.count(b"\n") >= 3  # connect, the frame, disconnect
        link.start()  # the same server again: its own capture goes on
        _send_one(link, 2, make_phone)
    finally:
        link.stop()
    both = cap.read_bytes()
    assert both.startswith(first) and len(both) > len(first)  # appended, nothing of the first run rewritten
    xs = [round(s.position[0] * 1e3) for s in read_trace(cap) if hasattr(s, "seq")]
    assert xs == [1, 2]
    items = list(read_trace(cap, events=True))
    assert [it.kind for it in items if hasattr(it, "kind")] == ["connect", "disconnect"] * 2
    ts = [it.t for it in items]
    assert ts == sorted(ts)  # the restarted server's clock ran on

    before = (both, cap.stat().st_mtime_ns)
    fresh = LinkServer(LinkConfig(host="127.0.0.1", port=0, capture=str(cap)))
    with pytest.raises(TraceError, match="--capture.*exists.*never overwritten"):
        fresh.start()
    assert not fresh.running
    assert (cap.read_bytes(), cap.stat().st_mtime_ns) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap.jsonl"]


def test_a_link_that_fails_to_start_leaves_no_capture_file(tmp_path, make_link):
    from teledex_rt import PortInUseError

    busy = make_link()
    cap = tmp_path / "cap.jsonl"
    link = LinkServer(LinkConfig(host="127.0.0.1", port=busy.port, capture=str(cap)))
    with pytest.raises(PortInUseError):
        link.start()
    assert not cap.exists()
    assert list(tmp_path.iterdir()) == []

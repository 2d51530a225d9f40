"""Every mistake a newcomer made (issue 17) gets one line naming the input and what is allowed, a non-zero
exit, and no traceback; and nothing the user gave is overwritten."""

import os
import subprocess
import sys

import pytest

from teledex_rt.paths import data_file

CLI = [sys.executable, "-m", "teledex_rt.cli"]
TRACE = str(data_file("demo_trace.jsonl"))


def _run(args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run(CLI + args, capture_output=True, text=True, timeout=120, cwd=cwd, env=env)


@pytest.fixture
def files(tmp_path):
    (tmp_path / "binary.dat").write_bytes(b"\x00\x01\xff\xfe binary")
    (tmp_path / "empty.jsonl").write_text("")
    (tmp_path / "reversed.jsonl").write_text('{"t": 5.0, "event": "connect", "peer": "a"}\n'
                                             '{"t": 1.0, "msg": {"position": [0, 0, 0]}}\n')
    (tmp_path / "text.hdf5").write_text("not hdf5")
    (tmp_path / "out.jsonl").write_text("someone's ticks\n")
    return tmp_path


CASES = [
    (["trace", "binary.dat"], "binary.dat is not a trace"),
    (["replay", "binary.dat", "--out", "o.jsonl", "--no-sim"], "not a trace"),
    (["replay", "empty.jsonl", "--out", "o.jsonl", "--no-sim"], "has none"),
    (["replay", "reversed.jsonl", "--out", "o.jsonl", "--no-sim"], "reversed.jsonl:2"),
    (["replay-episode", "missing.hdf5", "--episode", "0"], "no such file"),
    (["record", "--from-trace", TRACE, "--out", "nodir/x.hdf5"], "the folder"),
    (["replay-episode", "text.hdf5", "--episode", "0"], "not an HDF5 recording"),
    (["replay", TRACE, "--out", ".", "--no-sim"], "--out"),
    (["replay", TRACE, "--out", "nodir/x.jsonl", "--no-sim"], "does not exist"),
    (["replay", TRACE, "--out", "o.jsonl", "--rate", "0", "--no-sim"], "--rate"),
    (["replay", TRACE, "--out", "o.jsonl", "--rate", "-5", "--no-sim"], "--rate"),
    (["replay", TRACE, "--out", "o.jsonl", "--robot", "missing.toml", "--no-sim"], "no such file"),
    (["demo", "--link", "--speed", "0"], "--speed"),
    (["demo", "--hand", "--robot", "panda"], "--hand"),
    (["demo", "--link", "--robot", "panda"], "--robot"),
    (["demo", "--out", "out.jsonl"], "this is a file"),
    (["run", "--driver", "sim", "--robot", "xarm7", "--trace", TRACE, "--out", "out.jsonl"], "never overwritten"),
    (["replay", TRACE, "--out", "out.jsonl", "--no-sim"], "never overwritten"),
    (["replay", TRACE, "--out", "v.jsonl", "--video", "out.jsonl"], "never overwritten"),
    (["replay", TRACE, "--out", "v2.jsonl", "--no-sim", "--video", "v.mp4"], "--no-sim"),
    (["run", "--driver", "sim", "--robot", "xarm7", "--source", "zenoh:"], "--source"),
    (["run", "--driver", "sim", "--robot", "xarm7", "--source", "zenoh:a", "--trace", TRACE], "--trace"),
    (["retarget", "binary.dat", "--hand", "allegro_right", "--out", "q.npy"], "not .npy: no NumPy header"),
    (["record", "--source", "zenoh:lab/a", "--source", "link", "--out", "x.hdf5"], "--source = 'link'"),
    (["record", "--source", "zenoh:lab/a", "--source", "zenoh:lab/b", "--robot", "xarm7", "--robot", "so100",
      "--robot", "panda", "--out", "x.hdf5"], "one --robot for all, or one per --source (2)"),
    (["record", "--source", "zenoh:lab/a", "--source", "zenoh:lab/a", "--out", "x.hdf5"], "a distinct name"),
    (["record", "--source", "zenoh:lab/a", "--source", "zenoh:lab/train", "--out", "x.hdf5"], "robot name = 'train'"),
    (["record", "--robot", "xarm7", "--robot", "so100", "--out", "x.hdf5"], "one --robot per --source"),
    (["run", "--driver", "sim", "--robot", "xarm7", "--trace", TRACE, "--ros2", "bridge", "--ros2-namespace",
      "my-arm"], "--ros2-namespace = 'my-arm'"),
    (["run", "--driver", "sim", "--robot", "xarm7", "--trace", TRACE, "--ros2", "rmw", "--ros2-rate", "0"],
     "--ros2-rate"),
    (["recover", "missing.hdf5"], "FILE = 'missing.hdf5'"),
]


@pytest.mark.parametrize("args,words", CASES, ids=[" ".join(c[0][:2]) + f" {i}" for i, c in enumerate(CASES)])
def test_a_mistake_is_one_line(args, words, files):
    before = (files / "out.jsonl").read_bytes()
    r = _run(args, files)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    errors = [x for x in r.stderr.splitlines() if x.startswith("teledex-rt: error:")]
    assert len(errors) == 1 and words in errors[0], r.stderr
    assert (files / "out.jsonl").read_bytes() == before


def test_version_and_verbose_on_a_subcommand(files):
    r = _run(["--version"], files)
    assert r.returncode == 0 and r.stdout.startswith("teledex-rt ")
    r = _run(["serve", "-v", "--port", "0", "--duration", "0.1", "--no-qr"], files)
    assert r.returncode == 0, r.stderr

"""Issue 18.1: the recorder never loses a kept episode. A crash-point sweep: a recording process is killed
(os._exit, no clean-up at all) before and after each of its storage steps (every rename, replace and
removal), on a file that already holds episodes; then recovery runs. Every episode that was there before,
and every one whose keep() returned, must be in the file, whole."""

import json
import os
import shutil
import subprocess
import sys

import h5py
import pytest

SCRIPT = r"""
import json, os, shutil, sys
import numpy as np
K = int(sys.argv[2])
import teledex_rt.record.episodes as E
calls = [0]

def step(fn):
    def w(*a, **k):
        calls[0] += 1
        n = calls[0]
        if n == K:
            os._exit(9)  # killed before this step
        r = fn(*a, **k)
        if n == -K:
            os._exit(9)  # killed right after it
        return r
    return w

for name in ("replace", "unlink", "rename", "rmdir"):
    setattr(os, name, step(getattr(os, name)))
shutil.rmtree = step(shutil.rmtree)
log = open(sys.argv[3], "a")
layout = E.EpisodeLayout(n=2)
demo = E.DemoFile(sys.argv[1], {"env_name": "test"}, layout)
for e in range(3):
    ep = demo.begin({"task": f"e{e}"})
    for k in range(20):
        z = np.zeros(2)
        ep.add_tick(E.TickRecord(t=k * 0.01, joint_pos=z, joint_vel=z, ee_pos=np.zeros(3), ee_quat=np.array([1.0, 0, 0, 0]),
                                 target_pos=None, status="tracking", action=z))
    if e == 1:
        demo.discard()
    else:
        i = demo.keep()
        log.write(f"demo_{i}\n")
        log.flush()
        os.fsync(log.fileno())
demo.close()
print(json.dumps({"calls": calls[0]}))
"""


def _record(path, k, log):
    return subprocess.run([sys.executable, "-c", SCRIPT, str(path), str(k), str(log)], capture_output=True, text=True,
                          timeout=120)


def _episodes(path) -> dict:
    with h5py.File(path, "r") as f:
        return {d: int(f["data"][d]["obs/t"].shape[0]) for d in f["data"]}


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    d = tmp_path_factory.mktemp("base")
    path = d / "demos.hdf5"
    r = _record(path, 0, d / "kept.txt")
    assert r.returncode == 0, r.stderr
    assert _episodes(path) == {"demo_0": 20, "demo_1": 20}
    shutil.copy(path, d / "count.hdf5")
    r = _record(d / "count.hdf5", 0, d / "count.txt")  # the steps of a session on an existing file
    assert r.returncode == 0, r.stderr
    return path, json.loads(r.stdout)["calls"]


def test_a_kill_at_any_storage_step_loses_no_kept_episode(baseline, tmp_path):
    from teledex_rt.record.episodes import recover

    base, steps = baseline
    assert steps >= 10
    failures = []
    for k in [*range(1, steps + 1), *range(-1, -steps - 1, -1)]:
        path, log = tmp_path / f"k{k}.hdf5", tmp_path / f"k{k}.txt"
        shutil.copy(base, path)
        r = _record(path, k, log)
        assert r.returncode == 9, (k, r.returncode, r.stderr[-500:])
        kept = log.read_text().split() if log.exists() else []
        recover(path)
        recover(path)  # idempotent
        got = _episodes(path)
        # the two old ones, under their names, and one new per keep that returned (numbered after them)
        want = {"demo_0": 20, "demo_1": 20, **{d: 20 for d in kept}}
        if any(got.get(d) != n for d, n in want.items()):
            failures.append((k, kept, got))
        assert not os.path.exists(str(path) + ".parts")
    assert not failures, failures


def test_a_refused_start_leaves_nothing_that_a_later_run_would_take_for_the_recording(baseline, tmp_path):
    """18.1 (a)/(c): the file held by another program, or not an episode file: refused, twice, untouched."""
    from teledex_rt.record.episodes import EpisodeLayout, DemoFile, RecordingError, recover

    not_ours = tmp_path / "notes.hdf5"
    not_ours.write_text("someone's notes, not a recording")
    for _ in range(2):
        with pytest.raises(RecordingError):
            DemoFile(str(not_ours), {}, EpisodeLayout(n=2))
        assert not os.path.exists(str(not_ours) + ".parts")
        assert not_ours.read_text() == "someone's notes, not a recording"
    base, _ = baseline
    path = tmp_path / "demos.hdf5"
    shutil.copy(base, path)
    os.makedirs(str(path) + ".parts")  # an empty folder a killed start left (older versions did)
    assert recover(path) is False
    assert _episodes(path) == {"demo_0": 20, "demo_1": 20}

"""ROS 2 over Zenoh: the controller's commands as a ROS 2 subscriber would receive them, on real Zenoh
sessions: rmw_zenoh's key expressions (with the type hashes ROS 2 Jazzy publishes), its attachment, and
the CDR bytes decoded by hand (not by the library that wrote them)."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("zenoh")
pytest.importorskip("rosbags")

from teledex_rt.errors import ConfigError  # noqa: E402
from teledex_rt.link.phone import app_frame  # noqa: E402
from teledex_rt.link.ros2 import Ros2Publisher, check_namespace  # noqa: E402
from teledex_rt.link.synth import write_trace  # noqa: E402
from teledex_rt.link.zbus import open_session  # noqa: E402
from conftest import free_port  # noqa: E402

CLI = [sys.executable, "-m", "teledex_rt.cli"]
# the hashes ROS 2 Jazzy itself gives these types (`ros2 topic info -v`; rmw_zenoh's design document for String)
JOINT_STATE = "sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
POSE_STAMPED = "geometry_msgs::msg::dds_::PoseStamped_/RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
STRING = "std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


class Cdr:
    """A hand reader of little-endian CDR (alignment counted from after the 4-byte encapsulation header)."""

    def __init__(self, data: bytes):
        assert data[:4] == b"\x00\x01\x00\x00", data[:4]  # CDR, little-endian
        self.b, self.k = data[4:], 0

    def _take(self, fmt: str, size: int):
        self.k += -self.k % size
        v = struct.unpack_from("<" + fmt, self.b, self.k)
        self.k += struct.calcsize(fmt)
        return v

    def u32(self) -> int:
        return self._take("I", 4)[0]

    def i32(self) -> int:
        return self._take("i", 4)[0]

    def f64(self) -> float:
        return self._take("d", 8)[0]

    def string(self) -> str:
        n = self.u32()
        s = self.b[self.k:self.k + n]
        self.k += n
        assert s.endswith(b"\x00")
        return s[:-1].decode()

    def header(self):
        sec, nsec = self.i32(), self.u32()
        return sec * 1_000_000_000 + nsec, self.string()

    def joint_state(self):
        stamp, frame = self.header()
        names = [self.string() for _ in range(self.u32())]
        pos = [self.f64() for _ in range(self.u32())]
        vel = [self.f64() for _ in range(self.u32())]
        eff = [self.f64() for _ in range(self.u32())]
        assert self.k == len(self.b)
        return stamp, names, pos, vel, eff

    def pose_stamped(self):
        stamp, frame = self.header()
        return stamp, frame, [self.f64() for _ in range(7)]


def test_run_publishes_its_commands_as_rmw_zenoh_topics(tmp_path):
    """`run --ros2 rmw`: every joint command a ROS 2 subscriber receives is exactly one of the ticks'
    commands, in order, with the controller's joint names; the EE pose while tracking; the status; each
    sample with rmw_zenoh's attachment (sequence 1, 2, ..., the stamp, a 16-byte id)."""
    trace, ticks = tmp_path / "t.jsonl", tmp_path / "ticks.jsonl"
    R = np.eye(3)
    frames = [(k / 60, app_frame(R, [0, 0.04 * min(1.0, max(0, k - 40) / 60), 0], button=k >= 20)) for k in range(200)]
    write_trace(frames, trace)
    z = free_port()
    sub = open_session(connect=(f"tcp/127.0.0.1:{z}",))
    got = {"cmd": [], "pose": [], "status": []}

    def keep(name):
        return lambda s: got[name].append((bytes(s.payload.to_bytes()), None if s.attachment is None
                                           else bytes(s.attachment.to_bytes()), str(s.key_expr)))

    subs = [sub.declare_subscriber(f"0/teledex/xarm7/joint_command/{JOINT_STATE}", keep("cmd")),
            sub.declare_subscriber(f"0/teledex/xarm7/ee_target/{POSE_STAMPED}", keep("pose")),
            sub.declare_subscriber(f"0/teledex/xarm7/status/{STRING}", keep("status"))]
    t0 = time.time_ns()
    r = subprocess.run(CLI + ["run", "--robot", "xarm7", "--driver", "sim", "--trace", str(trace), "--out", str(ticks),
                              "--ros2", "rmw", "--ros2-rate", "500", "--zenoh-listen", f"tcp/127.0.0.1:{z}",
                              "--quiet", "--no-qr", "--link-port", str(free_port())],
                       capture_output=True, text=True, timeout=120, env=dict(os.environ, MUJOCO_GL="egl"))
    time.sleep(0.3)
    for s in subs:
        s.undeclare()
    sub.close()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ROS 2 (rmw): /teledex/xarm7/joint_command" in r.stdout
    lines = [json.loads(x) for x in ticks.read_text().splitlines()]
    assert len(got["cmd"]) > 200, len(got["cmd"])  # 4.3 s of ticks at up to 500 Hz, once the session met
    seqs, last = [], -1
    for payload, att, key in got["cmd"]:
        stamp, names, pos, vel, eff = Cdr(payload).joint_state()
        assert names == [f"joint{i}" for i in range(1, 8)] and eff == []
        k = max(last, 0)  # exactly a tick's command, bit for bit, in the ticks' order
        while k < len(lines) and (lines[k]["q"] != pos or lines[k]["dq"] != vel):
            k += 1
        assert k < len(lines), (pos, vel)
        last = k
        seq, ts, n, gid = struct.unpack("<qqB16s", att)
        assert len(att) == 33 and n == 16 and abs(ts - stamp) == 0 and t0 < ts < time.time_ns()
        seqs.append(seq)
    assert seqs[0] >= 1 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    moved = [Cdr(p).pose_stamped() for p, _, _ in got["pose"]]
    assert moved and all(f == "link_base" for _, f, _ in moved)
    # the pose while tracking followed the phone 4 cm up: from the EE where tracking began (the ticks', as
    # the subscriber may meet the session after the first ones) to the last pose it received, a tick's EE
    engaged = next(x for x in lines if x["status"] == "tracking")
    assert any(np.allclose(moved[-1][2][:3], x["ee_pos"], atol=1e-9) for x in lines)
    z_up = moved[-1][2][2] - engaged["ee_pos"][2]
    assert 0.03 < z_up < 0.045, z_up
    status = [Cdr(p).string() for p, _, _ in got["status"]]
    assert "tracking" in status and status[-1] == "hold: disconnect"  # the trace ends with the phone leaving


def test_bridge_keys_are_the_topic_names_and_nothing_unsafe_is_sent():
    """For zenoh-bridge-ros2dds the key is the topic name (no type, no attachment); a NaN command is never
    published; names and rates are checked with the field named."""
    from teledex_rt.pipeline import Status, Tick

    s = open_session()
    got = []
    sub = s.declare_subscriber("lab/arm2/joint_command", lambda x: got.append((bytes(x.payload.to_bytes()), x.attachment)))
    pub = Ros2Publisher(s, "/lab/arm2", ["a", "b"], "base", mode="bridge", rate=1000)
    assert pub.keys["joint_command"] == "lab/arm2/joint_command" and pub.keys["ee_target"] == "lab/arm2/ee_target"
    tick = Tick(1.0, np.array([0.5, -0.25]), np.array([0.1, 0.0]), np.zeros(3), np.array([1.0, 0, 0, 0]), None,
                Status.HOLD, "stale stream", False)
    pub.tick(tick)
    time.sleep(0.2)
    pub.tick(tick._replace(q=np.array([np.nan, 0.0])))
    time.sleep(0.2)
    pub.close()
    sub.undeclare()
    s.close()
    assert len(got) == 1 and got[0][1] is None
    _, names, pos, vel, _ = Cdr(got[0][0]).joint_state()
    assert names == ["a", "b"] and pos == [0.5, -0.25] and vel == [0.1, 0.0]
    with pytest.raises(ConfigError, match="--ros2-namespace = 'arm-1'"):
        check_namespace("arm-1")
    with pytest.raises(ConfigError, match="--ros2-rate = 0"):
        Ros2Publisher(None, "a", [], "b", rate=0)

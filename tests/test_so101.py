"""The SO-101 driver end to end: a scripted phone over the real link -> pipeline -> the Feetech SDK and
pyserial -> an emulated STS3215 bus on a pseudo-terminal (teledex_rt.robot.feetech_sim), with faults."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("scservo_sdk")
pytest.importorskip("serial")

from teledex_rt import ConfigError  # noqa: E402
from teledex_rt.config import ControllerConfig  # noqa: E402
from teledex_rt.ik import KinematicModel  # noqa: E402
from conftest import connect_phone, free_port  # noqa: E402
from teledex_rt.link.phone import app_frame  # noqa: E402
from teledex_rt.robot.feetech import SO101_MOTORS, Calibration, SO101Robot  # noqa: E402
from teledex_rt.robot.feetech_sim import EmulatedBus  # noqa: E402

CLI = [sys.executable, "-m", "teledex_rt.cli"]
# a LeRobot SO-101 follower calibration, as LeRobot writes it (ranges in ticks, offsets applied in the servos)
LEROBOT = {
    "shoulder_pan": {"id": 1, "drive_mode": 0, "homing_offset": -1470, "range_min": 758, "range_max": 3292},
    "shoulder_lift": {"id": 2, "drive_mode": 0, "homing_offset": 157, "range_min": 812, "range_max": 3283},
    "elbow_flex": {"id": 3, "drive_mode": 0, "homing_offset": 1105, "range_min": 887, "range_max": 3209},
    "wrist_flex": {"id": 4, "drive_mode": 0, "homing_offset": -1834, "range_min": 925, "range_max": 3170},
    "wrist_roll": {"id": 5, "drive_mode": 0, "homing_offset": 116, "range_min": 0, "range_max": 4095},
    "gripper": {"id": 6, "drive_mode": 0, "homing_offset": 1383, "range_min": 2031, "range_max": 3503},
}
START = [0.0, -1.0, 1.0, 0.5, 0.0]  # [rad], inside so101.toml's limits and workspace


@pytest.fixture
def cal_file(tmp_path):
    path = tmp_path / "so101_follower.json"
    with open(path, "w") as f:
        json.dump(LEROBOT, f, indent=4)  # exactly LeRobot's writer
    return path


@pytest.fixture(scope="module")
def so101():
    cfg = ControllerConfig.load("so101")
    return cfg, KinematicModel(cfg.model, cfg.limits)


def bus_at(q, cal: Calibration) -> EmulatedBus:
    """An emulated arm whose present positions read the joint angles ``q`` [rad] (gripper mid-range)."""
    pos = {cal.motors[n].id: cal.to_ticks(n, q[i]) for i, n in enumerate(list(SO101_MOTORS)[:5])}
    g = cal.motors["gripper"]
    pos[g.id] = (g.range_min + g.range_max) // 2
    bus = EmulatedBus(positions=pos)
    for n, m in cal.motors.items():  # the homing offsets live in the servos (calibration wrote them)
        s = bus.servos[m.id]
        off = m.homing_offset
        s.table[31] = (abs(off) | (0x800 if off < 0 else 0)) & 0xFF
        s.table[32] = ((abs(off) | (0x800 if off < 0 else 0)) >> 8) & 0xFF
        s.raw = pos[m.id] + off
    return bus


def run_cli(bus: EmulatedBus, cal_file, *extra: str, port: int | None = None) -> subprocess.Popen:
    args = ["run", "--robot", "so101", "--driver", "so101", "--port", bus.port, "--calibration", str(cal_file),
            "--quiet", "--no-qr", "--bind", "127.0.0.1"]
    if port is not None:
        args += ["--link-port", str(port)]
    return subprocess.Popen(CLI + args + list(extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MUJOCO_GL="egl"))




def read_ticks(path) -> list[dict]:
    return [json.loads(x) for x in open(path, encoding="utf-8")]


# ---- calibration -----------------------------------------------------------------------------------

def test_a_lerobot_calibration_file_round_trips_byte_for_byte(cal_file, tmp_path):
    cal = Calibration.load(cal_file)
    assert cal.motors["elbow_flex"].range_max == 3209 and cal.motors["shoulder_pan"].homing_offset == -1470
    out = tmp_path / "again.json"
    cal.save(out)
    assert out.read_bytes() == cal_file.read_bytes()
    with pytest.raises(ConfigError, match="never overwritten"):
        cal.save(out)  # someone's calibration is never replaced
    assert out.read_bytes() == cal_file.read_bytes()


@pytest.mark.parametrize("motor,field,value,match", [
    ("elbow_flex", "range_min", 3300, "range_max"),
    ("wrist_flex", "id", 1, "different id"),
    ("gripper", "drive_mode", 2, "drive_mode"),
    ("shoulder_lift", "homing_offset", "157", "an integer"),
])
def test_a_bad_calibration_field_is_named(motor, field, value, match, tmp_path):
    bad = json.loads(json.dumps(LEROBOT))
    bad[motor][field] = value
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(ConfigError, match=match):
        Calibration.load(path)


def test_a_range_that_disagrees_with_the_controller_is_refused_naming_the_joint(so101, tmp_path):
    cfg, model = so101
    narrow = json.loads(json.dumps(LEROBOT))
    narrow["elbow_flex"]["range_min"], narrow["elbow_flex"]["range_max"] = 1200, 2900  # +-1.30 rad < the 1.64 allowed
    path = tmp_path / "narrow.json"
    path.write_text(json.dumps(narrow, indent=4))
    with pytest.raises(ConfigError, match="elbow_flex"):
        SO101Robot("/dev/null", Calibration.load(path), cfg.model.joints, model.lower, model.upper)
    with bus_at(START, Calibration(LEROBOT)) as bus:  # the same through `run`: one line, nothing moves
        r = subprocess.run(CLI + ["run", "--robot", "so101", "--driver", "so101", "--port", bus.port, "--calibration",
                                  str(path), "--no-qr"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert r.stderr.strip().count("\n") == 0 and "elbow_flex" in r.stderr and "calibrated range" in r.stderr
        assert not any(bus.torque(i) for i in range(1, 7))


def test_calibrate_follows_lerobots_procedure_and_writes_its_format(tmp_path):
    """`teledex-rt calibrate`: torque off, the middle pose (homing offsets), then the ranges moved by hand."""
    with EmulatedBus(positions={i: 1000 + 300 * i for i in range(1, 7)}) as bus:
        out = tmp_path / "cal.json"
        proc = subprocess.Popen(CLI + ["calibrate", "--driver", "so101", "--port", bus.port, "--out", str(out)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert "middle of its range" in proc.stdout.readline()
            assert not any(bus.torque(i) for i in range(1, 7))  # limp: moved by hand
            proc.stdin.write("\n")
            proc.stdin.flush()
            assert "whole range" in proc.stdout.readline()
            for i in range(1, 7):  # each joint by hand: 600 ticks down, 700 up from the middle (2047),
                for p in np.linspace(2047, 2047 - 600, 15).tolist() + np.linspace(2047 - 600, 2047 + 700, 30).tolist():
                    bus.move(i, p)
                    time.sleep(0.1 if p in (2047 - 600, 2047 + 700) else 0.005)  # a moment at each end
            time.sleep(0.1)
            proc.stdin.write("\n")
            proc.stdin.flush()
            stdout, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
        assert proc.returncode == 0, err
        cal = json.loads(out.read_text())
    assert list(cal) == list(SO101_MOTORS)
    for i, (name, m) in enumerate(cal.items(), start=1):
        assert m["id"] == i and m["drive_mode"] == 0
        assert m["homing_offset"] == 1000 + 300 * i - 2047  # the middle pose reads 2047
        assert abs(m["range_min"] - (2047 - 600)) <= 2 and abs(m["range_max"] - (2047 + 700)) <= 2
    assert Calibration.load(out).to_json() == out.read_text()


# ---- the run -----------------------------------------------------------------------------------------

def _inside_calibration(ticks: list[dict], cal: Calibration) -> bool:
    qm = np.array([t["q_measured"] for t in ticks])
    for i, n in enumerate(list(SO101_MOTORS)[:5]):
        lo, hi = cal.range_rad(n)
        if qm[:, i].min() < lo or qm[:, i].max() > hi:
            return False
    return True


def test_the_phone_drives_the_so101_inside_its_calibrated_ranges(so101, cal_file, tmp_path):
    cfg, model = so101
    cal = Calibration.load(cal_file)
    port = free_port()
    out = tmp_path / "ticks.jsonl"
    with bus_at(START, cal) as bus:
        proc = run_cli(bus, cal_file, "--out", str(out), "--duration", "7", port=port)
        try:
            phone = connect_phone(port, proc)
            R = np.eye(3)
            phone.play([app_frame(R, [0, 0, 0])] * 20)
            phone.play([app_frame(R, [0, 0.06 * min(1.0, i / 60), 0], button=True) for i in range(150)])  # 3 cm up
            phone.play([app_frame(R, [0.5, 0.6, 0.4], button=True)] * 3)  # a jump
            time.sleep(0.4)  # a gap
            phone.play([app_frame(R, [0, 0.06 + min(1.0, i / 30), 0], button=True) for i in range(60)])  # far
            phone.send('{"position": [NaN, 0, 0], "rotation": [[1,0,0],[0,1,0],[0,0,1]]}')
            phone.play([app_frame(R, [0.3 * np.sin(i / 3), 0.06, 0], button=True) for i in range(200)], rate=1000)
            phone.play([app_frame(R, [0, 0.06, 0])] * 10)
            phone.close()
            _, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
        assert proc.returncode == 0, err
        ticks = read_ticks(out)
        assert _inside_calibration(ticks, cal)
        unsent = [t["reason"] for t in ticks if not t["sent"]]
        assert not unsent, unsent[:3]
        status = [t["status"] for t in ticks]
        k = status.index("tracking") + 240  # 2.4 s into tracking at 100 Hz: the calm 3 cm done
        qm = np.array([t["q_measured"] for t in ticks])
        up = model.kinematics(qm[k]).position - model.kinematics(qm[0]).position
        np.testing.assert_allclose(up, [0.0, 0.0, 0.03], atol=0.008)  # scale 0.5 of the phone's 6 cm
        assert np.abs(np.array(ticks[-1]["dq"])).max() == 0.0  # at rest at the end
        assert bus.torque(1)  # still holding (an SO-101 with torque off falls)


@pytest.mark.parametrize("fault", ["silent", "corrupt", "overload"])
def test_a_servo_fault_holds_with_the_reason_and_commands_nothing(fault, cal_file, tmp_path):
    cal = Calibration.load(cal_file)
    port = free_port()
    out = tmp_path / "ticks.jsonl"
    with bus_at(START, cal) as bus:
        proc = run_cli(bus, cal_file, "--out", str(out), "--duration", "4", port=port)
        try:
            phone = connect_phone(port, proc)
            R = np.eye(3)
            phone.play([app_frame(R, [0, 0, 0])] * 20)
            phone.play([app_frame(R, [0, 0.06 * min(1.0, i / 60), 0], button=True) for i in range(60)])
            if fault == "silent":
                bus.silence(3)
            elif fault == "corrupt":
                bus.corrupt(1)
            else:
                bus.set_status(2, 32)
            time.sleep(0.05)
            goals = {i: bus.servos[i]._get(42) for i in range(1, 7)}
            phone.play([app_frame(R, [0, 0.06 + 0.04 * min(1.0, i / 60), 0], button=True) for i in range(90)])
            goals_after = {i: bus.servos[i]._get(42) for i in range(1, 7)}
            phone.close()
            _, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
    assert proc.returncode == 0, err
    ticks = read_ticks(out)
    reasons = [t["reason"] for t in ticks]
    held = [i for i, r in enumerate(reasons) if r.startswith("robot: ")]
    assert held, reasons[-1]
    words = {"silent": "servo 3 (elbow_flex) did not answer", "corrupt": "corrupted status packet",
             "overload": "servo 2 (shoulder_lift): overload"}[fault]
    assert words in reasons[held[0]]
    assert not any(ticks[i]["sent"] for i in range(held[0], len(ticks)))
    assert goals_after == goals  # nothing written to the bus after the fault (still moving phone)
    assert _inside_calibration(ticks, cal)


def test_unplugging_the_adapter_ends_the_run_with_one_line(cal_file, tmp_path):
    cal = Calibration.load(cal_file)
    from teledex_rt.paths import data_file

    bus = bus_at(START, cal)
    out = tmp_path / "ticks.jsonl"
    proc = run_cli(bus, cal_file, "--trace", str(data_file("demo_trace.jsonl")), "--out", str(out))
    try:
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and (not out.exists() or out.stat().st_size < 20_000):
            time.sleep(0.05)
        assert proc.poll() is None
        bus.close()
        t0 = time.monotonic()
        _, err = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 2 and "Traceback" not in err
    lines = [x for x in err.splitlines() if x.startswith("teledex-rt: error:")]
    assert len(lines) == 1 and "servo bus" in lines[0] and "gone" in lines[0], err
    assert elapsed < 2.0


def test_dry_run_reads_the_arm_and_never_enables_torque(cal_file, tmp_path):
    cal = Calibration.load(cal_file)
    port = free_port()
    out = tmp_path / "ticks.jsonl"
    with bus_at(START, cal) as bus:
        proc = run_cli(bus, cal_file, "--out", str(out), "--duration", "3", "--dry-run", port=port)
        try:
            phone = connect_phone(port, proc)
            R = np.eye(3)
            phone.play([app_frame(R, [0, 0, 0])] * 20)
            phone.play([app_frame(R, [0, 0.06 * min(1.0, i / 60), 0], button=True) for i in range(90)])
            torque = [bus.torque(i) for i in range(1, 7)]
            phone.close()
            _, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
    assert proc.returncode == 0, err
    ticks = read_ticks(out)
    assert not any(torque) and not any(t["sent"] for t in ticks)
    q = np.array([t["q"] for t in ticks])
    assert np.abs(q[-1] - q[0]).max() > 0.02  # the commands were computed

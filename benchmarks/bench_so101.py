"""The SO-101 driver's own cost per tick: one sync write of the goals and one sync read of the present
block of six STS3215 servos, through the vendor SDK and pyserial, over the emulated bus on a
pseudo-terminal (teledex_rt.robot.feetech_sim, a thread of this process: no wire time, so this is the
software's share, the emulator's included; a real
bus adds ~1.4 ms of bytes at 1 Mbit/s and the USB adapter's turnaround, see teledex_rt/robot/feetech.py).

Anchor in the same run: the same exchange written directly against the SDK (no driver: no
calibration, no checks, no fault handling), so the ratio is what the driver's safety costs.

    python benchmarks/bench_so101.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import time

import numpy as np

SEED = 0
NAMES = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"]


def _stats(t) -> dict:
    a = np.array(t) * 1e6
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}


def run(quick: bool = False) -> dict:
    try:
        import scservo_sdk as sdk
    except ImportError as exc:
        return {"suite": "so101", "config": {}, "results": [], "table": f"skipped: {exc} (pip install -e '.[test]')",
                "headline": {}}
    from teledex_rt.robot.feetech import Calibration, SO101Robot
    from teledex_rt.robot.feetech_sim import EmulatedBus

    n = 300 if quick else 3000
    rng = np.random.default_rng(SEED)
    cal = Calibration({m: {"id": i + 1, "drive_mode": 0, "homing_offset": 0, "range_min": 600, "range_max": 3500}
                       for i, m in enumerate(NAMES + ["gripper"])})
    lo, hi = [-2.0] * 5, [2.0] * 5
    with EmulatedBus() as bus:
        robot = SO101Robot(bus.port, cal, NAMES, lo, hi)
        robot.connect()
        q0 = robot.read_state().q
        ours = []
        for k in range(n):
            q = q0 + 0.05 * np.sin(k / 50 + rng.uniform(0, 0.01, 5))
            t0 = time.perf_counter()
            robot.send_command(q)
            robot.read_state()
            ours.append(time.perf_counter() - t0)
        robot.disconnect()
        port = sdk.PortHandler(bus.port)
        port.openPort()
        port.setBaudRate(1_000_000)
        ph = sdk.PacketHandler(0)
        bare = []
        for k in range(n):
            t0 = time.perf_counter()
            w = sdk.GroupSyncWrite(port, ph, 42, 2)
            for i in range(1, 7):
                w.addParam(i, [0x00, 0x08])
            w.txPacket()
            r = sdk.GroupSyncRead(port, ph, 56, 11)
            for i in range(1, 7):
                r.addParam(i)
            r.txRxPacket()
            bare.append(time.perf_counter() - t0)
        port.closePort()
    o, b = _stats(ours), _stats(bare)
    ratio = o["median"] / b["median"]
    table = "\n".join([
        "| exchange (6 servos, emulated bus) | median / p99 / max [us] |", "|---|---|",
        f"| SO101Robot: send_command + read_state | {o['median']:.0f} / {o['p99']:.0f} / {o['max']:.0f} |",
        f"| bare SDK: sync write + sync read | {b['median']:.0f} / {b['p99']:.0f} / {b['max']:.0f} |",
        f"| ratio (driver / bare) | x{ratio:.2f} |"])
    return {"suite": "so101", "config": {"servos": 6, "ticks": n, "seed": SEED, "bus": "emulated, pty"},
            "results": [{"driver_us": o, "bare_us": b}], "table": table,
            "ratios": {"so101_exchange_driver_over_bare_sdk": ratio},
            "headline": {"so101_exchange_median_us": o["median"], "so101_exchange_p99_us": o["p99"]}}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__)

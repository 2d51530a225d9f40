"""The extra latency of one Zenoh hop, quiet and under a stranger's flood: a scripted phone (its own process,
app frames at 60 Hz) -> the link (``LinkServer`` with a ``ZenohPublisher`` tap) -> Zenoh (two peer sessions,
loopback TCP, every line sealed with the pairing secret) -> ``ZenohFeed``.

Per frame: link arrival -> sample available to a local listener (the loopback link alone, the same
run's anchor) and -> sample available from the ZenohFeed on the other session (seal checked, re-validated,
re-dated on the consumer's clock). Both on this machine's monotonic clock. Reported: median / p99 / max [us]
of each and of the difference (the hop), in two phases of the same run: quiet, and while a third session
(a stranger without the secret, its own process, connected to both) floods the keys: 300 000-landmark
messages (6 MB) and 1 MB ``raw`` lines (both over Zenoh's receive limit) at 2 Hz each, 100 KB junk at 100 Hz
and forged lines at 1 kHz. Beside it a 500 Hz
"control loop" thread in the consumer's process (``sleep`` 2 ms, as a loop would wait) reports its period
(median / p99 / max [ms]): a stall of the consumer's process (a payload decoded under the GIL) shows there.

    python benchmarks/bench_zenoh.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time

import numpy as np

SEED = 0
_PHONE = r"""
import sys, time, numpy as np
from teledex_rt.link.phone import ScriptedPhone, app_frame
n, port, first = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
with ScriptedPhone(f"ws://127.0.0.1:{port}") as ph:
    ph.play([app_frame(np.eye(3), [0.001 * (first + i), 0, 0], button=True) for i in range(n)], rate=60)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(a) -> dict:
    a = np.asarray(a) * 1e6
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}


_STRANGER = r"""
import json, sys, time, numpy as np
from teledex_rt.link.phone import app_frame
from teledex_rt.link.zauth import ZenohSecret
from teledex_rt.link.zbus import open_session
prefix, connect = sys.argv[1], tuple(sys.argv[2:])
s = open_session(connect=connect)
pub = s.declare_publisher(f"{prefix}/phone")
forged = ZenohSecret.generate()
huge = json.dumps({"v": 2, "t": 0.0, "src": "x", "seq": 1, "msg": dict(
    app_frame(np.eye(3), [0, 0.1, 0], button=True), world_landmarks=[[0.01, 0.02, 0.03]] * 300_000)}).encode()
junk = np.random.default_rng(0).bytes(100_000)
raw = json.dumps({"v": 2, "t": 0.0, "src": "x", "seq": 2, "raw": "x" * 1_000_000}).encode()
sent = {"huge": 0, "raw_1MB": 0, "junk": 0, "forged": 0}
print("ready", flush=True)
sys.stdin.readline()  # go
k = 0
import select
while not select.select([sys.stdin], [], [], 0)[0]:  # until told to stop
    k += 1
    line = json.dumps({"v": 2, "t": time.monotonic(), "src": "x", "seq": 10 ** 9 + k, "conn": 1,
                       "msg": app_frame(np.eye(3), [0, 0.1, 0], button=True)}).encode()
    pub.put(forged.seal(f"{prefix}/phone", line))
    sent["forged"] += 1
    if k % 10 == 0:
        pub.put(junk)
        sent["junk"] += 1
    if k % 500 == 0:
        pub.put(huge)
        sent["huge"] += 1
    if k % 500 == 250:
        pub.put(raw)
        sent["raw_1MB"] += 1
    time.sleep(0.001)
s.close()
print(json.dumps(sent), flush=True)
"""


def run(quick: bool = False) -> dict:
    try:
        import zenoh  # noqa: F401
    except ImportError as exc:
        return {"suite": "zenoh", "config": {}, "results": [], "table": f"skipped: {exc} (pip install -e '.[test]')",
                "headline": {}}
    from teledex_rt.link.server import LinkConfig, LinkListener, LinkServer
    from teledex_rt.link.zauth import ZenohSecret
    from teledex_rt.link.zbus import ZenohFeed, ZenohPublisher, open_session

    n = 300 if quick else 1800
    za, zb = _free_port(), _free_port()
    a = open_session(listen=(f"tcp/127.0.0.1:{za}",))
    b = open_session(connect=(f"tcp/127.0.0.1:{za}",), listen=(f"tcp/127.0.0.1:{zb}",))
    secret = ZenohSecret.generate()
    link = LinkServer(LinkConfig(host="127.0.0.1", port=0))
    local: dict[int, float] = {}

    class Local(LinkListener):
        def on_sample(self, s):
            local[s.seq] = (s.t, time.monotonic())

    link.add_listener(Local())
    pub = ZenohPublisher(a, "teledex/bench", link, secret)
    link.add_tap(pub)
    port = link.start()
    feed = ZenohFeed(b, "teledex/bench", secret)
    remote: list[tuple[float, float, float]] = []
    periods: list[tuple[float, float]] = []  # (when, the 500 Hz thread's period [s])
    stop = threading.Event()

    def consume():
        while not stop.is_set():
            if feed.wait(0.05):
                now = time.monotonic()
                for it in feed.drain():
                    if hasattr(it, "seq"):
                        remote.append((float(it.position[0]), it.t, now))

    loop_on = threading.Event()  # the 500 Hz thread runs in the phases that measure it

    def ticker():
        while not stop.is_set():
            if not loop_on.wait(0.05):
                continue
            last = time.monotonic()
            while loop_on.is_set() and not stop.is_set():
                time.sleep(0.002)
                now = time.monotonic()
                periods.append((now, now - last))
                last = now

    threads = [threading.Thread(target=consume, daemon=True), threading.Thread(target=ticker, daemon=True)]
    for th in threads:
        th.start()
    t_end = time.monotonic() + 5
    while feed.offset is None and time.monotonic() < t_end:
        time.sleep(0.05)
    phases = {}
    for name in ("quiet", "quiet, 500 Hz thread", "flood, 500 Hz thread"):
        sent, flooder = {}, None
        (loop_on.set if "500 Hz" in name else loop_on.clear)()
        if name.startswith("flood"):  # the stranger: its own process (its own work never stalls ours)
            flooder = subprocess.Popen([sys.executable, "-c", _STRANGER, "teledex/bench", f"tcp/127.0.0.1:{za}",
                                        f"tcp/127.0.0.1:{zb}"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                       text=True)
            assert flooder.stdout.readline().strip() == "ready"
            flooder.stdin.write("go\n")
            flooder.stdin.flush()
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-c", _PHONE, str(n), str(port), str(len(local))], check=True, timeout=120)
        time.sleep(0.3)
        if flooder is not None:
            out, _ = flooder.communicate("stop\n", timeout=30)
            sent = json.loads(out.strip().splitlines()[-1])
        phases[name] = (t0, time.monotonic(), sent)
    stop.set()
    for th in threads:
        th.join(1)
    feed.close()
    pub.close()
    link.stop()
    a.close()
    b.close()
    drops = feed.drops.snapshot()
    t0 = link.clock_origin
    arrivals = sorted(t_link + t0 for t_link, _ in local.values())
    results, rows = [], []
    for name, (p0, p1, sent) in phases.items():
        lat_local = [got - (t_link + t0) for t_link, got in local.values() if p0 <= t_link + t0 <= p1]
        lat_remote = []
        for x, _t_feed, got in remote:
            k = int(round(x / 0.001))
            if 0 <= k < len(arrivals) and p0 <= arrivals[k] <= p1:
                lat_remote.append(got - arrivals[k])
        lo, zr = _stats(lat_local), _stats(lat_remote)
        hop = {k: zr[k] - lo[k] for k in ("median", "p99")}
        per = np.array([dt for t, dt in periods if p0 <= t <= p1]) * 1e3
        tick = ({"median": float(np.median(per)), "p99": float(np.percentile(per, 99)), "max": float(per.max())}
                if per.size else None)
        results.append({"phase": name, "local_us": lo, "zenoh_us": zr, "hop_us": hop, "tick_ms": tick, "sent": sent})
        rows.append(f"| {name}{' (' + ', '.join(f'{v} {k}' for k, v in sent.items()) + ')' if sent else ''} | "
                    f"{lo['n']} / {zr['n']} | {lo['median']:.0f} / {lo['p99']:.0f} | {zr['median']:.0f} / "
                    f"{zr['p99']:.0f} / {zr['max']:.0f} | {hop['median']:.0f} / {hop['p99']:.0f} | "
                    + (f"{tick['median']:.2f} / {tick['p99']:.2f} / {tick['max']:.2f} |" if tick else "- |"))
    q, ql, f = results
    table = "\n".join([
        "| phase (60 Hz app frames, loopback) | frames local / over Zenoh | local listener: median / p99 [us] | "
        "ZenohFeed (one hop): median / p99 / max [us] | the hop: median / p99 [us] | 500 Hz thread's period: "
        "median / p99 / max [ms] |",
        "|---|---|---|---|---|---|", *rows,
        f"\nthe stranger's lines dropped at the feed: {drops}"])
    return {"suite": "zenoh", "config": {"frames": n, "rate_hz": 60, "seed": SEED,
                                        "zenoh": "two peer sessions, tcp/127.0.0.1, multicast off, sealed lines"},
            "results": results, "table": table,
            "headline": {"zenoh_hop_median_us": q["hop_us"]["median"], "zenoh_hop_p99_us": q["hop_us"]["p99"],
                         "zenoh_flood_hop_median_us": f["hop_us"]["median"],
                         "zenoh_flood_hop_p99_us": f["hop_us"]["p99"],
                         "zenoh_quiet_tick_max_ms": ql["tick_ms"]["max"],
                         "zenoh_flood_tick_max_ms": f["tick_ms"]["max"],
                         "zenoh_flood_tick_p99_ratio": f["tick_ms"]["p99"] / ql["tick_ms"]["p99"]},
            "ratios": {"zenoh_flood_hop_p99": f["hop_us"]["p99"] / ql["hop_us"]["p99"]}}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__)

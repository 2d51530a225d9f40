"""The extra latency of one Zenoh hop: a scripted phone (its own process, app frames at 60 Hz) -> the link
(``LinkServer`` with a ``ZenohPublisher`` tap) -> Zenoh (two peer sessions, loopback TCP) -> ``ZenohFeed``.

Per frame: link arrival -> sample available to a local listener (the loopback link alone, the same
run's anchor) and -> sample available from the ZenohFeed on the other session (re-validated, re-dated
on the consumer's clock). Both on this machine's monotonic clock. Reported: median / p99 / max [us]
of each and of the difference (the hop).

    python benchmarks/bench_zenoh.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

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
n, port = int(sys.argv[1]), int(sys.argv[2])
with ScriptedPhone(f"ws://127.0.0.1:{port}") as ph:
    ph.play([app_frame(np.eye(3), [0.001 * i, 0, 0], button=True) for i in range(n)], rate=60)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stats(a) -> dict:
    a = np.asarray(a) * 1e6
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}


def run(quick: bool = False) -> dict:
    try:
        import zenoh  # noqa: F401
    except ImportError as exc:
        return {"suite": "zenoh", "config": {}, "results": [], "table": f"skipped: {exc} (pip install -e '.[test]')",
                "headline": {}}
    from teledex_rt.link.server import LinkConfig, LinkListener, LinkServer
    from teledex_rt.link.zbus import ZenohFeed, ZenohPublisher, open_session

    n = 300 if quick else 1800
    zport = _free_port()
    a = open_session(listen=(f"tcp/127.0.0.1:{zport}",), multicast=False)
    b = open_session(connect=(f"tcp/127.0.0.1:{zport}",), multicast=False)
    link = LinkServer(LinkConfig(host="127.0.0.1", port=0))
    local: dict[int, float] = {}

    class Local(LinkListener):
        def on_sample(self, s):
            local[s.seq] = (s.t, time.monotonic())

    link.add_listener(Local())
    pub = ZenohPublisher(a, "teledex/bench", link)
    link.add_tap(pub)
    port = link.start()
    feed = ZenohFeed(b, "teledex/bench")
    remote: list[tuple[float, float, float]] = []
    stop = threading.Event()

    def consume():
        while not stop.is_set():
            if feed.wait(0.05):
                now = time.monotonic()
                for it in feed.drain():
                    if hasattr(it, "seq"):
                        remote.append((float(it.position[0]), it.t, now))

    th = threading.Thread(target=consume, daemon=True)
    th.start()
    t_end = time.monotonic() + 5
    while feed.offset is None and time.monotonic() < t_end:
        time.sleep(0.05)
    subprocess.run([sys.executable, "-c", _PHONE, str(n), str(port)], check=True, timeout=120)
    time.sleep(0.3)
    stop.set()
    th.join(1)
    feed.close()
    pub.close()
    link.stop()
    a.close()
    b.close()
    t0 = link.clock_origin
    # the link's arrival time (its clock) -> our monotonic clock
    arr_local = [(t_link + t0, got) for t_link, got in local.values()]
    lat_local = [got - arr for arr, got in arr_local]
    arrivals = sorted(t_link + t0 for t_link, _ in local.values())
    lat_remote = []
    for x, t_feed, got in remote:
        k = int(round(x / 0.001))
        if 0 <= k < len(arrivals):
            lat_remote.append(got - arrivals[k])
    lo, zr = _stats(lat_local), _stats(lat_remote)
    hop = {k: zr[k] - lo[k] for k in ("median", "p99")}
    table = "\n".join([
        "| path (60 Hz app frames, loopback) | frames | link arrival -> sample available: median / p99 / max [us] |",
        "|---|---|---|",
        f"| local listener (the link alone) | {lo['n']} | {lo['median']:.0f} / {lo['p99']:.0f} / {lo['max']:.0f} |",
        f"| ZenohFeed on another session (one hop) | {zr['n']} | {zr['median']:.0f} / {zr['p99']:.0f} / {zr['max']:.0f} |",
        f"| the hop (difference) | | {hop['median']:.0f} / {hop['p99']:.0f} / - |"])
    return {"suite": "zenoh", "config": {"frames": n, "rate_hz": 60, "seed": SEED,
                                        "zenoh": "two peer sessions, tcp/127.0.0.1, multicast off"},
            "results": [{"local_us": lo, "zenoh_us": zr, "hop_us": hop}], "table": table,
            "headline": {"zenoh_hop_median_us": hop["median"], "zenoh_hop_p99_us": hop["p99"]}}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__)

"""End to end on loopback: phone frame sent -> first control tick whose command reflects it.

A scripted app client in a separate process sends frames (deadman released,
then held, then a slow seeded reach) at 60 Hz, then as a 1 kHz flood. This
process runs the real link, the xArm7 pipeline and the live 500 Hz
ControlLoop against the MuJoCo robot. For each frame the pipeline consumed,
latency = end of the tick that consumed it - the client's send time
(both on CLOCK_MONOTONIC). Under the flood the link takes at most its
max_frame_rate (240 frames/s) and drops the rest unread (counted); what it
takes reaches the loop through a bounded queue: memory before and after is
reported.

    python benchmarks/bench_e2e.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import psutil

SEED = 11

CLIENT = r"""
import json, sys, time
import numpy as np
from teledex_rt.link.phone import ScriptedPhone, app_frame
port, rate, n, seed = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
rng = np.random.default_rng(seed)
goal = rng.uniform(-0.05, 0.05, 3)
frames = []
for i in range(n):
    s = min(1.0, i / max(1, n - 1))
    p = goal * (10 * s**3 - 15 * s**4 + 6 * s**5)
    frames.append(json.dumps(app_frame(np.eye(3), p.tolist(), button=i >= 10)))
sent = []
with ScriptedPhone(f"ws://127.0.0.1:{port}/") as phone:
    time.sleep(0.2)
    phone.play(frames, rate, sent_at=sent)
    time.sleep(0.3)
print(json.dumps(sent))
"""


def _run(rate: float, n: int) -> dict:
    from teledex_rt.config import ControllerConfig
    from teledex_rt.link import LinkConfig, LinkServer, Sample
    from teledex_rt.loop import ControlLoop, LinkFeed
    from teledex_rt.pipeline import Pipeline
    from teledex_rt.sim import sim_robot

    pipe = Pipeline(ControllerConfig.load("xarm7"))
    robot = sim_robot(pipe.config, pipe.dt)
    link = LinkServer(LinkConfig(host="127.0.0.1", port=0, stale_after=pipe.config.supervisor.stale_after))
    feed = link.add_listener(LinkFeed())
    port = link.start()
    loop = ControlLoop(pipe, feed, robot, clock=link.now)
    # frame number (1, 2, ... as sent) of each sample: a flood's frames beyond the link's budget are
    # dropped unread, so a sample's seq is not its frame's number
    frame_of: dict[int, int] = {}
    counted = [0]
    on_frame = link._on_frame

    def numbered(message, conn, peer):
        counted[0] += 1
        before = link._parser.last_seq
        on_frame(message, conn, peer)
        if link._parser.last_seq != before:
            frame_of[link._parser.last_seq] = counted[0]

    link._on_frame = numbered
    pending: list[int] = []
    reflected: dict[int, float] = {}
    orig = pipe.feed_many

    def feed_many(items, flush=True):
        items = list(items)
        orig(items, flush)
        pending.extend(s.seq for s in items if isinstance(s, Sample))

    pipe.feed_many = feed_many

    def on_tick(tick):
        if pending:
            now = time.monotonic()
            for seq in pending:
                reflected[seq] = now
            pending.clear()

    th = threading.Thread(target=lambda: loop.run(on_tick=on_tick), daemon=True)
    rss0 = psutil.Process().memory_info().rss
    th.start()
    out = subprocess.run([sys.executable, "-c", CLIENT, str(port), str(rate), str(n), str(SEED)],
                         capture_output=True, text=True, timeout=600)
    loop.stop_event.set()
    th.join(5)
    rss1 = psutil.Process().memory_info().rss
    link.stop()
    robot.disconnect()
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    sent = json.loads(out.stdout.strip().splitlines()[-1])
    drops = link.status().drops
    lat = np.array([(reflected[s] - sent[frame_of[s] - 1]) * 1e6 for s in sorted(reflected)
                    if s in frame_of and frame_of[s] - 1 < len(sent)])
    return {
        "rate_hz": rate,
        "frames_sent": n,
        "frames_consumed": len(reflected),
        "dropped_over_rate": int(drops.get("over_rate", 0)),
        "engaged": pipe.counters.engagements,
        "latency_us": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                       "max": float(lat.max()), "n": int(len(lat))},
        "rss_growth_mb": (rss1 - rss0) / 1e6,
        "queue_overflow": feed.overflow,
        "loop_misses": loop.stats.misses,
        "samples": {"latency_us": lat.round(1).tolist()},
    }


def run(quick: bool = False) -> dict:
    n60, nflood = (240, 2000) if quick else (1200, 10000)
    _run(60.0, 60)  # warm-up
    results = [_run(60.0, n60), _run(1000.0, nflood)]
    rows = ["| stream | frames sent / consumed / dropped unread (over the link's 240/s) | sent -> tick reflecting it: "
            "median / p99 / max [us] | RSS growth [MB] | loop misses |", "|---|---|---|---|---|"]
    for r in results:
        lt = r["latency_us"]
        rows.append(f"| {r['rate_hz']:.0f} Hz | {r['frames_sent']} / {r['frames_consumed']} / {r['dropped_over_rate']} | "
                    f"{lt['median']:.0f} / "
                    f"{lt['p99']:.0f} / {lt['max']:.0f} | {r['rss_growth_mb']:+.1f} | {r['loop_misses']} |")
    return {"suite": "e2e", "config": {"robot": "xarm7", "filter": "default", "control_rate_hz": 500, "seed": SEED,
                                      "client": "separate process, app frames, deadman pressed from frame 10"},
            "results": results, "table": "\n".join(rows),
            "headline": {"e2e_latency_p99_us": results[0]["latency_us"]["p99"]}}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__)

"""Phone-link latency: frame arrival -> sample available to a waiting thread.

A scripted phone in a separate process (as a real phone is a separate device)
sends app frames with a hand (about 3 KB each) over loopback, at the app's
60 Hz and as a 1 kHz flood. In this process a consumer thread blocks in
``LinkServer.wait_for_sample`` and stamps each wake-up. Reported, median / p99
/ max over every frame the consumer saw:

- arrival -> available: the link's arrival stamp to the consumer's wake-up
  (parse, validation, publication, thread hand-off);
- sent -> available: the phone's send call to the consumer's wake-up
  (adds loopback and the WebSocket stack).

Baseline, same process, same client: a bare ``websockets`` server that only
``json.loads`` each frame and notifies the consumer (no validation, no
policy). The ratio ours / bare shows what validation and safety cost.
Memory: this process's RSS before and after the flood. Our link runs with
``max_frame_rate = 2000`` here, so the flood's every frame is parsed (the
per-frame work is what this suite measures; by default a flood beyond 240
frames/s is dropped unread: the e2e suite).

    python benchmarks/bench_link.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import psutil

from teledex_rt.link import LinkConfig, LinkServer

CLIENT = r"""
import json, sys, time
import numpy as np
from teledex_rt.link.phone import ScriptedPhone, app_frame
from teledex_rt.link.synth import bundled_hand
port, rate, n = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
hand = bundled_hand()
frames = []
for i in range(n):
    w = hand[(i // 3) % len(hand)]
    frames.append(json.dumps(app_frame(np.eye(3), [i * 1e-6, 0.0, 0.0], button=True, world_landmarks=w,
                                       landmarks=w + 0.5)))
sent = []
with ScriptedPhone(f"ws://127.0.0.1:{port}/") as phone:
    time.sleep(0.2)
    phone.play(frames, rate, sent_at=sent)
    time.sleep(0.3)
print(json.dumps(sent))
"""


class _Bare:
    """Baseline: websockets + json.loads + notify, nothing else."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.latest: tuple[int, float] | None = None
        self.seq = 0
        self.port = 0
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self) -> int:
        threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True).start()
        self._ready.wait(5)
        return self.port

    async def _main(self) -> None:
        from websockets.asyncio.server import serve

        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()

        async def handler(ws):
            async for message in ws:
                t = time.monotonic()
                json.loads(message)
                with self.cond:
                    self.seq += 1
                    self.latest = (self.seq, t)
                    self.cond.notify_all()

        async with serve(handler, "127.0.0.1", 0, compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    def wait(self, after: int, timeout: float):
        with self.cond:
            ok = self.cond.wait_for(lambda: self.latest is not None and self.latest[0] > after, timeout)
            return self.latest if ok else None

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)


def _run(kind: str, rate: float, n: int) -> dict:
    if kind == "ours":
        # every frame parsed, also in the flood: this suite measures the per-frame work (the default
        # max_frame_rate of 240/s would drop most of a flood unread; the e2e suite shows that)
        link = LinkServer(LinkConfig(host="127.0.0.1", port=0, max_frame_rate=2000.0))
        port = link.start()
        origin = link.clock_origin

        def wait(after: int):
            s = link.wait_for_sample(after, 2.0)
            return None if s is None else (s.seq, origin + s.t)

        stop = link.stop
    else:
        bare = _Bare()
        port = bare.start()

        def wait(after: int):
            return bare.wait(after, 2.0)

        stop = bare.stop
    seen: list[tuple[int, float, float]] = []  # seq, arrival, available

    def consume() -> None:
        last = 0
        while last < n:
            got = wait(last)
            if got is None:
                break
            now = time.monotonic()
            seen.append((got[0], got[1], now))
            last = got[0]

    rss0 = psutil.Process().memory_info().rss
    th = threading.Thread(target=consume)
    th.start()
    out = subprocess.run([sys.executable, "-c", CLIENT, str(port), str(rate), str(n)], capture_output=True,
                         text=True, timeout=600, env=dict(os.environ, PYTHONHASHSEED="0"))
    th.join(5)
    stop()
    rss1 = psutil.Process().memory_info().rss
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    sent = json.loads(out.stdout.strip().splitlines()[-1])
    if not seen:
        raise RuntimeError(f"{kind} link: no frame reached the consumer within 2 s of {n} sent at {rate:g} Hz")
    seq = np.array([s for s, _, _ in seen], dtype=int)
    arr = np.array([a for _, a, _ in seen])
    avail = np.array([v for _, _, v in seen])
    a2v = (avail - arr) * 1e6
    s2v = (avail - np.array(sent)[seq - 1]) * 1e6
    return {
        "kind": kind,
        "rate_hz": rate,
        "frames_sent": n,
        "frames_taken": int(seq.max()) if len(seq) else 0,
        "consumer_wakeups": len(seen),
        "arrival_to_available_us": _stats(a2v),
        "sent_to_available_us": _stats(s2v),
        "rss_growth_mb": (rss1 - rss0) / 1e6,
        "samples": {"arrival_to_available_us": a2v[:: max(1, len(a2v) // 4000)].round(1).tolist()},
    }


def _stats(x: np.ndarray) -> dict:
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max()), "n": len(x)}


def _frames(n: int) -> list[str]:
    from teledex_rt.link.phone import app_frame
    from teledex_rt.link.synth import bundled_hand

    hand = bundled_hand()
    R = np.eye(3) + 1e-7  # float32-like rounding, as the app sends
    return [json.dumps(app_frame(R, [i * 1e-6, 0.0, 0.0], button=True, world_landmarks=hand[(i // 3) % len(hand)],
                                 landmarks=hand[(i // 3) % len(hand)] + 0.5)) for i in range(n)]


def compare_teledex(n: int) -> dict:
    """Per-frame handling, in process, same frames: teledex 0.0.7 (json.loads + _process_data) vs ours
    (strict parse + validation + the Session's teledex-shaped copy). Not end to end: what each does per frame."""
    import time as _t

    from teledex_rt.link.wire import FrameParser

    texts = _frames(n)
    out: dict = {"frames": n}
    parser = FrameParser()
    ours = []
    from teledex_rt.session import Session

    sess = Session(port=0, show_qr=False)
    for k, t in enumerate(texts):
        a = _t.perf_counter()
        smp = parser.parse(t, 0.0, 1).sample
        sess._data(smp, np.zeros(3), None)
        ours.append(_t.perf_counter() - a)
    out["ours_us"] = _stats(np.array(ours[100:]) * 1e6)
    try:
        import teledex  # noqa: F401  (0.0.7 from PyPI: the package the app's users have)
        from teledex.main import Session as TSession
    except Exception as exc:  # noqa: BLE001
        out["teledex"] = f"teledex not installed ({exc}): pip install teledex==0.0.7"
        return out
    ts = TSession.__new__(TSession)  # no server, no port killing: only its per-frame path
    TSession.__init__(ts, port=0, show_qr=False)
    theirs = []
    for t in texts:
        a = _t.perf_counter()
        ts._process_data(json.loads(t))
        ts._call_handlers()
        theirs.append(_t.perf_counter() - a)
    out["teledex_us"] = _stats(np.array(theirs[100:]) * 1e6)
    out["ratio_median_ours_over_teledex"] = out["ours_us"]["median"] / out["teledex_us"]["median"]
    # what teledex lets through: count frames our validation drops, fed to it
    bad = ['{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [NaN, 0, 0]}',
           '{"rotation": [[2,0,0],[0,2,0],[0,0,2]], "position": [0, 0, 0]}',
           '{"rotation": [[1,0,0],[0,1,0],[0,0,1]], "position": [1e300, 0, 0]}']
    passed = 0
    for b in bad:
        try:
            ts._process_data(json.loads(b))
            passed += 1
        except Exception:  # noqa: BLE001
            pass
    out["teledex_accepts_bad_frames"] = f"{passed} of {len(bad)} (NaN position, scaled rotation, 1e300 m)"
    return out


def run(quick: bool = False) -> dict:
    n60, nflood = (300, 2000) if quick else (1800, 10000)
    _run("ours", 200.0, 100)  # warm-up (imports, first connection)
    results = []
    for rate, n in ((60.0, n60), (1000.0, nflood)):
        for kind in ("bare", "ours"):
            results.append(_run(kind, rate, n))
    rows = ["| stream | server | frames sent / taken / consumer wake-ups | arrival->available median / p99 / max [us] "
            "| sent->available median / p99 / max [us] | RSS growth [MB] |", "|---|---|---|---|---|---|"]
    for r in results:
        a, s = r["arrival_to_available_us"], r["sent_to_available_us"]
        rows.append(
            f"| {r['rate_hz']:.0f} Hz | {r['kind']} | {r['frames_sent']} / {r['frames_taken']} / {r['consumer_wakeups']} "
            f"| {a['median']:.0f} / {a['p99']:.0f} / {a['max']:.0f} | {s['median']:.0f} / {s['p99']:.0f} / "
            f"{s['max']:.0f} | {r['rss_growth_mb']:+.1f} |"
        )
    ratios = {}
    for rate in (60.0, 1000.0):
        ours = next(r for r in results if r["kind"] == "ours" and r["rate_hz"] == rate)
        bare = next(r for r in results if r["kind"] == "bare" and r["rate_hz"] == rate)
        ratios[f"link_{rate:.0f}hz_sent_to_available_p99_ours_over_bare"] = (
            ours["sent_to_available_us"]["p99"] / bare["sent_to_available_us"]["p99"])
        ratios[f"link_{rate:.0f}hz_sent_to_available_median_ours_over_bare"] = (
            ours["sent_to_available_us"]["median"] / bare["sent_to_available_us"]["median"])
    rows.append("")
    rows += [f"- {k}: x{v:.2f}" for k, v in ratios.items()]
    cmp = compare_teledex(1000 if quick else 5000)
    if "teledex_us" in cmp:
        rows.append(f"- per-frame handling in process (same frames): ours {cmp['ours_us']['median']:.0f} us median / "
                    f"{cmp['ours_us']['p99']:.0f} p99, teledex 0.0.7 {cmp['teledex_us']['median']:.0f} / "
                    f"{cmp['teledex_us']['p99']:.0f}: ours/teledex x{cmp['ratio_median_ours_over_teledex']:.2f} "
                    f"(ours validates every field; teledex accepts {cmp['teledex_accepts_bad_frames']})")
        ratios["frame_handling_median_ours_over_teledex"] = cmp["ratio_median_ours_over_teledex"]
    else:
        rows.append(f"- {cmp['teledex']}")
    ours60 = next(r for r in results if r["kind"] == "ours" and r["rate_hz"] == 60.0)
    return {"suite": "link", "config": {"frames": "app frames with a hand (~3 KB), bundled real landmarks",
                                       "client": "separate process", "baseline": "bare websockets + json.loads"},
            "results": results, "teledex_0_0_7": cmp, "ratios": ratios, "table": "\n".join(rows),
            "headline": {"link_arrival_to_available_p99_us": ours60["arrival_to_available_us"]["p99"]}}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__)

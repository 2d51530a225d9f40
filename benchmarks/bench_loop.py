"""Control-loop jitter: the real fixed-rate ControlLoop at 500 and 1000 Hz, live, on the wall clock.

The loop runs the whole xArm7 pipeline (idle: no phone, so every tick is the
brake QP path — the tick cost is reported beside) against the MuJoCo robot for
a fixed duration. Reported: period error (actual period - nominal) median, p99
and max [us], deadline misses (a period over 1.5x nominal) and their rate, the
sleeping strategy and its CPU cost (process CPU time / wall time).

    python benchmarks/bench_loop.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import time

import numpy as np

SEED = 0
STRATEGY = "time.sleep to 200 us before each absolute deadline, then busy-wait (ControlLoop spin=0.0002)"


def _run(rate: float, duration: float) -> dict:
    from teledex_rt.config import ControllerConfig
    from teledex_rt.loop import ControlLoop, LinkFeed
    from teledex_rt.pipeline import Pipeline
    from teledex_rt.sim import sim_robot

    pipe = Pipeline(ControllerConfig.load("xarm7"), rate=rate)
    robot = sim_robot(pipe.config, pipe.dt)
    loop = ControlLoop(pipe, LinkFeed(), robot, clock=time.monotonic)
    ticks = []
    cpu0, wall0 = time.process_time(), time.monotonic()
    stats = loop.run(duration=duration, on_tick=lambda t: ticks.append(t.timings.total))
    cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    robot.disconnect()
    per = np.array(stats.periods)
    err = (per - 1.0 / rate) * 1e6
    tick = np.array(ticks) * 1e6
    return {
        "rate_hz": rate,
        "duration_s": duration,
        "ticks": stats.ticks,
        "period_error_us": {"median": float(np.median(err)), "p99": float(np.percentile(err, 99)),
                            "max": float(err.max()), "n": int(len(err))},
        "misses": stats.misses,
        "miss_rate": stats.misses / max(1, stats.ticks),
        "tick_us": {"median": float(np.median(tick)), "p99": float(np.percentile(tick, 99))},
        "cpu_fraction": cpu / wall,
        "strategy": STRATEGY,
        "samples": {"period_error_us": err[:: max(1, len(err) // 4000)].round(1).tolist()},
    }


def run(quick: bool = False) -> dict:
    duration = 2.0 if quick else 10.0
    results = [_run(rate, duration) for rate in (500.0, 1000.0)]
    rows = ["| rate | ticks | period error median / p99 / max [us] | misses (rate) | tick median / p99 [us] | CPU |",
            "|---|---|---|---|---|---|"]
    for r in results:
        e = r["period_error_us"]
        rows.append(f"| {r['rate_hz']:.0f} Hz | {r['ticks']} | {e['median']:.0f} / {e['p99']:.0f} / {e['max']:.0f} | "
                    f"{r['misses']} ({100 * r['miss_rate']:.2f} %) | {r['tick_us']['median']:.0f} / "
                    f"{r['tick_us']['p99']:.0f} | {100 * r['cpu_fraction']:.0f} % |")
    return {"suite": "loop", "config": {"robot": "xarm7", "seed": SEED, "duration_s": duration, "strategy": STRATEGY,
                                       "inputs": "no phone: idle ticks (brake QP path) + MuJoCo step"},
            "results": results, "table": "\n".join(rows),
            "headline": {"loop_1khz_period_error_p99_us": results[1]["period_error_us"]["p99"],
                         "loop_1khz_miss_rate": results[1]["miss_rate"]}}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__, "strategy: " + STRATEGY)

"""The real loop against a libfranka-protocol robot: teledex-rt's ControlLoop -> FrankaRobot
(pylibfranka, libfranka's own client) -> franky-sim (MuJoCo FR3 at 1 kHz, another process).

A scripted phone over the real WebSocket link (a thread of this process, loopback) presses the
deadman and moves 5 cm side to side at 0.5 Hz, then steps 3 cm. Reported:

- the 1 kHz loop as the robot clocks it: period error (wall period - 1 ms) median / p99 / max [us],
  missed periods (over 1.5 ms) and robot cycles that got no command (libfranka's own count);
- phone -> measured motion: the best-fit delay of the measured EE path (forward kinematics of the
  joints the robot reports) behind the phone's path (the frames as sent, mapped to the robot's
  axes), beside the same for the commanded EE (the pipeline's share; the rest is the robot's servo,
  here franky-sim's joint PD in MuJoCo), and for the step the time from the frame's send to the
  measured EE moving 1 mm.

franky-sim is a Python server on the same 2 cores: its own period jitter is in these figures
(a real FR3's control box runs its 1 kHz in hardware). Needs the test extra (pylibfranka, franky-sim).

    python benchmarks/bench_franka.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import threading
import time

import numpy as np

SEED = 0
HOST = "127.0.61.2"


def _phone(url: str, sent: list, stop: threading.Event, amp: float, duration: float, step_at: float,
           clock, connected: threading.Event) -> None:
    from teledex_rt.link.phone import ScriptedPhone, app_frame

    R = np.eye(3)
    with ScriptedPhone(url, open_timeout=30.0) as phone:
        connected.set()
        for _ in range(20):  # released first: engaging needs a press
            phone.send(app_frame(R, [0, 0, 0]))
            time.sleep(1 / 60)
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            t = time.monotonic() - t0
            if t > duration:
                break
            x = amp * np.sin(2 * np.pi * 0.5 * t) if t < step_at else 0.03  # the phone's +x: robot -y
            sent.append((clock(), x))
            phone.send(app_frame(R, [x, 0, 0], button=True))
            k += 1
            time.sleep(max(0.0, t0 + k / 60 - time.monotonic()))


def _run(duration: float) -> dict:
    from teledex_rt.config import ControllerConfig
    from teledex_rt.feel import lag_fit
    from teledex_rt.link.server import LinkConfig, LinkServer
    from teledex_rt.loop import ControlLoop, LinkFeed
    from teledex_rt.pipeline import Pipeline
    from teledex_rt.robot import franka_sim
    from teledex_rt.robot.franka import FrankaRobot

    sim = franka_sim.start(HOST)
    try:
        pipe = Pipeline(ControllerConfig.load("fr3"))
        robot = FrankaRobot(HOST, pipe.config.model.joints, pipe.model.lower, pipe.model.upper, realtime="ignore")
        robot.connect()
        link = LinkServer(LinkConfig(host="127.0.0.1", port=0, stale_after=pipe.config.supervisor.stale_after))
        feed = link.add_listener(LinkFeed())
        port = link.start()
        loop = ControlLoop(pipe, feed, robot, clock=link.now)
        rows = []

        def on_tick(tick):
            st = loop.state
            rows.append((tick.t, st.q.copy(), tick.status.value, tick.ee_pos.copy()))

        sent: list = []
        stop, connected = threading.Event(), threading.Event()
        step_at = duration - 2.0
        th = threading.Thread(target=_phone, args=(f"ws://127.0.0.1:{port}", sent, stop, 0.05, duration, step_at, link.now,
                                                   connected), daemon=True)
        th.start()
        # the phone connects before the 1 kHz loop starts: on a slow machine the loop leaves the link's
        # thread too little time to finish a handshake within a phone's usual timeout
        if not connected.wait(30.0):
            raise RuntimeError("the scripted phone could not connect to the link in 30 s")
        try:
            stats = loop.run(duration=duration + 1.0, on_tick=on_tick)
        finally:
            stop.set()
            th.join(2)
            link.stop()
            robot.disconnect()
    finally:
        sim.kill()
        sim.wait()
    per = (np.array(stats.periods) - 1e-3) * 1e6
    t = np.array([r[0] for r in rows])
    ee = np.array([pipe.model.kinematics(r[1]).position for r in rows])
    tracking = np.array([r[2] == "tracking" for r in rows])
    ee_cmd = np.array([r[3] for r in rows])
    ts = np.array([s[0] for s in sent])
    xs = np.array([s[1] for s in sent])
    t_step = ts[np.argmax(ts >= ts[0] + step_at)] if (ts >= ts[0] + step_at).any() else None
    # the sinusoid while tracking, after the first second; the robot's -y follows the phone's +x
    sel_in = (ts > ts[0] + 1.0) & (ts < ts[0] + step_at - 0.1)
    sel_out = tracking & (t > ts[0] + 1.0) & (t < ts[0] + step_at - 0.1)
    fit = lag_fit(ts[sel_in], np.c_[xs[sel_in], 0 * xs[sel_in], 0 * xs[sel_in]], t[sel_out],
                  np.c_[-ee[sel_out, 1], 0 * ee[sel_out, 1], 0 * ee[sel_out, 1]], max_lag=0.3)
    fit_cmd = lag_fit(ts[sel_in], np.c_[xs[sel_in], 0 * xs[sel_in], 0 * xs[sel_in]], t[sel_out],
                      np.c_[-ee_cmd[sel_out, 1], 0 * ee_cmd[sel_out, 1], 0 * ee_cmd[sel_out, 1]], max_lag=0.3)
    step_latency = None
    if t_step is not None:
        k0 = np.searchsorted(t, t_step)
        y0 = ee[k0, 1]
        moved = np.flatnonzero(np.abs(ee[k0:, 1] - y0) > 0.001)
        step_latency = float(t[k0 + moved[0]] - t_step) if moved.size else None
    return {"duration_s": duration, "ticks": stats.ticks, "misses": stats.misses, "lost_cycles": stats.lost_cycles,
            "miss_rate": stats.misses / max(1, stats.ticks), "limited": stats.limited,
            "period_error_us": {"median": float(np.median(per)), "p99": float(np.percentile(per, 99)),
                                "max": float(per.max()), "n": int(per.size)},
            "lag_ms": 1e3 * fit.lag, "lag_command_ms": 1e3 * fit_cmd.lag, "step_first_mm_ms": None if step_latency is None else 1e3 * step_latency,
            "samples": {"period_error_us": per[:: max(1, per.size // 4000)].round(1).tolist()}}


def run(quick: bool = False) -> dict:
    try:
        import franky_sim  # noqa: F401
        import pylibfranka  # noqa: F401
    except ImportError as exc:
        return {"suite": "franka", "config": {}, "results": [], "table": f"skipped: {exc} (pip install -e '.[test]')",
                "headline": {}}
    r = _run(6.0 if quick else 20.0)
    e = r["period_error_us"]
    step = "-" if r["step_first_mm_ms"] is None else f"{r['step_first_mm_ms']:.0f}"
    table = "\n".join([
        "| loop | ticks | period error median / p99 / max [us] | missed periods (rate) | robot cycles without a command "
        "| rate-limited | phone -> commanded EE lag [ms] | phone -> measured EE lag [ms] "
        "| 3 cm step: send -> measured 1 mm [ms] |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| FR3 1 kHz (franky-sim) | {r['ticks']} | {e['median']:.0f} / {e['p99']:.0f} / {e['max']:.0f} | {r['misses']} "
        f"({100 * r['miss_rate']:.2f} %) | {r['lost_cycles']} | {r['limited']} | {r['lag_command_ms']:.0f} | "
        f"{r['lag_ms']:.0f} | {step} |"])
    return {"suite": "franka", "config": {"robot": "fr3", "filter": "default", "driver": "pylibfranka", "seed": SEED,
                                         "server": "franky-sim (MuJoCo), separate process, loopback",
                                         "phone": "thread of the bench process, 60 Hz, 5 cm at 0.5 Hz then a 3 cm step"},
            "results": [r], "table": table,
            "headline": {"franka_period_error_p99_us": e["p99"], "franka_miss_rate": r["miss_rate"],
                         "franka_lag_ms": r["lag_ms"]}}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__)

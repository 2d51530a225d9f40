"""Feel: the lag the arm adds to the operator's hand, the tremor it lets through, the overshoot at a stop.

Method (teledex_rt.feel): the bundled feel stream (``feel_stream()``: 20 s at 60 Hz, seeded; per axis a sum of
sinusoids of 0.2-1.5 Hz within +-7 cm and +-0.3 rad, band-limited 7-12 Hz tremor of 0.6 mm / 4 mrad RMS,
white tracking noise 0.3 mm / 1 mrad, 1 ms arrival jitter) is written as a trace and replayed on trace time
through the whole xArm7 pipeline (link parser, filter preset, mapping, ruckig reference, IK QP) at 500 Hz.

- added lag [ms]: the delay that best fits the commanded EE path to the phone path after a rigid fit
  (rotation + translation per delay: the mapping is not assumed); orientation the same on rotation vectors.
- tremor cut [x]: 7-12 Hz power of the phone path over that of the EE path (Welch, at the phone's times).
- overshoot [mm]: ``stop_stream()``, an 8 cm reach of 0.5 s (minimum jerk: how a hand stops) then still,
  no noise; how far the EE goes past where the hand came to rest, along the reach.

The anchor, in the same run on the same stream: the 1-euro filter (Casiez et al., CHI 2012; PyPI
``OneEuroFilter``, the ``bench`` extra) on each position coordinate at several settings, its output taken
as the EE path (a robot that follows it perfectly: no trajectory or IK lag counted against it).

    python benchmarks/bench_feel.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import logging
import os
import tempfile

import numpy as np

PRESETS = ("reactive", "default", "smooth")
ROBOT = "xarm7"
#: 1-euro settings (min cutoff [Hz], beta [s/m]); d_cutoff 1 Hz, the authors' default
EURO = ((1.0, 100.0), (8.0, 10.0), (5.0, 20.0), (5.0, 5.0), (1.5, 5.0), (1.0, 1.0))
_TRACKING = "tracking"


def _items(stream) -> list:
    """The stream through the real trace writer and reader (the live link's parser)."""
    from teledex_rt.link.synth import write_trace
    from teledex_rt.link.trace import read_trace

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "feel.jsonl")
        write_trace(stream.frames(), path)
        return list(read_trace(path, events=True))


def _replay(items, preset: str) -> dict:
    from teledex_rt.config import ControllerConfig
    from teledex_rt.filter import FilterConfig
    from teledex_rt.loop import replay
    from teledex_rt.pipeline import Pipeline

    pipe = Pipeline(ControllerConfig.load(ROBOT), FilterConfig.load(preset))
    t, p, q = [], [], []
    for tick in replay(items, pipe, tail=0.3):
        if tick.status.value == _TRACKING:
            t.append(tick.t)
            p.append(tick.ee_pos)
            q.append(tick.ee_quat)
    return {"t": np.array(t), "p": np.array(p), "q": np.array(q), "trajectory_errors": pipe.counters.trajectory_errors,
            "ik_fallbacks": pipe.counters.ik_fallbacks}


def _phone(items):
    from teledex_rt.link.wire import Sample

    s = [i for i in items if isinstance(i, Sample)]
    return np.array([x.t for x in s]), np.array([x.position for x in s]), np.array([x.rotation for x in s])


def _quat_to_R(q: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    return np.array([pin.Quaternion(w, x, y, z).toRotationMatrix() for w, x, y, z in q])


def measure(preset: str, stream_items, stop_items) -> dict:
    from teledex_rt import feel

    ts, ps, Rs = _phone(stream_items)
    run = _replay(stream_items, preset)
    m = (ts >= run["t"][0]) & (ts <= run["t"][-1])
    lag = feel.lag_fit(ts[m], ps[m], run["t"], run["p"])
    cut = feel.tremor_cut(ts[m], ps[m], run["t"], run["p"])
    r_phone, r_ee = feel.rotvec_path(Rs[m]), feel.rotvec_path(_quat_to_R(run["q"]))
    lag_r = feel.lag_fit(ts[m], r_phone, run["t"], r_ee)
    cut_r = feel.tremor_cut(ts[m], r_phone, run["t"], r_ee)
    # the stop: the reach's direction in the base frame from the rigid fit of the stop run itself
    ts2, ps2, _ = _phone(stop_items)
    run2 = _replay(stop_items, preset)
    m2 = (ts2 >= run2["t"][0]) & (ts2 <= run2["t"][-1])
    fit2 = feel.lag_fit(ts2[m2], ps2[m2], run2["t"], run2["p"], max_lag=0.2)
    direction = fit2.rotation @ (ps2[-1] - ps2[0])
    t_stop = 1.0  # stop_stream(): the reach ends at start 0.5 + duration 0.5 s
    over = feel.overshoot(run2["t"], run2["p"], t_stop, run2["p"][-1], direction)
    return {"preset": preset, "lag_ms": 1e3 * lag.lag, "fit_rms_mm": 1e3 * lag.rms, "tremor_cut": cut,
            "lag_rotation_ms": 1e3 * lag_r.lag, "tremor_cut_rotation": cut_r, "overshoot_mm": 1e3 * over,
            "trajectory_errors": run["trajectory_errors"] + run2["trajectory_errors"],
            "ik_fallbacks": run["ik_fallbacks"] + run2["ik_fallbacks"]}


def euro(stream, min_cutoff: float, beta: float) -> dict | None:
    """The 1-euro filter on each position coordinate of the phone stream, its output as the EE path."""
    try:
        from OneEuroFilter import OneEuroFilter
    except ImportError:
        return None
    from teledex_rt import feel

    t, p = stream.t, stream.position
    f = [OneEuroFilter(60.0, mincutoff=min_cutoff, beta=beta, dcutoff=1.0) for _ in range(3)]
    out = np.array([[f[k](float(x[k]), float(ti)) for k in range(3)] for ti, x in zip(t, p)])
    m = t > 1.0
    lag = feel.lag_fit(t[m], p[m], t[m], out[m])
    # a robot following it perfectly: its output held until the next sample
    return {"min_cutoff_hz": min_cutoff, "beta": beta, "lag_ms": 1e3 * lag.lag,
            "tremor_cut": feel.tremor_cut(t[m], p[m], t[m], out[m])}


def run(quick: bool = False) -> dict:
    from teledex_rt import feel

    logging.getLogger("teledex_rt").setLevel(logging.ERROR)
    spec = feel.FeelSpec(duration=8.0) if quick else feel.FeelSpec()
    stream = feel.feel_stream(spec)
    items, stop_items = _items(stream), _items(feel.stop_stream())
    ours = [measure(p, items, stop_items) for p in PRESETS]
    # default as the moving target alone (prediction.feedforward = 1): what its feedforward trades
    from teledex_rt.filter import FILTERS_DIR

    with tempfile.TemporaryDirectory() as d:
        alone = os.path.join(d, "default_feedforward_1.toml")
        with open(alone, "w", encoding="utf-8") as f:
            f.write((FILTERS_DIR / "default.toml").read_text().replace("\nfeedforward = 0.8", "\nfeedforward = 1.0"))
        row = measure(alone, items, stop_items)
    row["preset"] = "default, feedforward = 1"
    ours.append(row)
    anchors = [a for a in (euro(stream, mc, b) for mc, b in EURO) if a is not None]
    rows = ["| pipeline | added lag [ms] | tremor cut [x] | orientation lag [ms] | orientation cut [x] | "
            "overshoot at a stop [mm] | rigid-fit residual [mm] |", "|---|---|---|---|---|---|---|"]
    for r in ours:
        rows.append(f"| {r['preset']} (whole pipeline, {ROBOT}) | {r['lag_ms']:.1f} | {r['tremor_cut']:.1f} | "
                    f"{r['lag_rotation_ms']:.1f} | {r['tremor_cut_rotation']:.1f} | {r['overshoot_mm']:.2f} | "
                    f"{r['fit_rms_mm']:.2f} |")
    for a in anchors:
        rows.append(f"| 1-euro min_cutoff {a['min_cutoff_hz']:g} Hz, beta {a['beta']:g} (filter alone) | "
                    f"{a['lag_ms']:.1f} | {a['tremor_cut']:.1f} | | | | |")
    if not anchors:
        rows.append("| 1-euro anchor | not installed (`pip install -e .[bench]`) | | | | | |")
    head = {}
    for r in ours:
        if r["preset"] not in PRESETS:
            continue
        for k in ("lag_ms", "tremor_cut", "lag_rotation_ms", "overshoot_mm"):
            head[f"feel_{r['preset']}_{k}"] = r[k]
    return {"suite": "feel",
            "config": {"robot": ROBOT, "stream": f"feel_stream(FeelSpec(duration={spec.duration:g}, seed={spec.seed}))",
                       "stop": "stop_stream(): 8 cm in 0.5 s, minimum jerk", "presets": ", ".join(PRESETS),
                       "anchor": "OneEuroFilter " + ", ".join(f"({a:g}, {b:g})" for a, b in EURO)},
            "results": ours, "anchors": anchors, "table": "\n".join(rows), "headline": head}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__, "")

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

Against the operator's intent (what they mean, which the pipeline never sees), on the family of
``feel.intent_family()`` (8 streams of 20 s: tracking noise 0.3 / 0.8 / 1.5 mm x tremor 0.3 / 1.5 mm, and
reaches of 2 and 10 cm; a comb of voluntary frequencies 0.125-2 Hz from rest, discrete amplitude-modulated
plus band-limited tremor, 2 ms jitter, 2 % of the frames lost; position and orientation):

- lag to intent [ms] and EE-vs-intent [mm]: the best delay and rigid fit of the voluntary path onto the
  EE path, and its RMS residual; "x raw" is that RMS over the raw phone stream's own (what a robot that
  followed the phone perfectly would show: 1).
- gain at each voluntary frequency [1] and its phase lag [ms]: the EE path's amplitude at the frequency
  over the phone path's (rotated back by the rigid fit), a least-squares fit of every frequency of the comb
  at once over the last 16 s. Read against the phone's path, not the intent, so the noise's own share at
  the frequency is in both and cancels: the pipeline's gain, as a Bode plot (``feel_bode.png``).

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
        import OneEuroFilter  # noqa: F401
    except ImportError:
        return None
    from teledex_rt import feel

    t, p = stream.t, stream.position
    out = _euro_path(t, p, min_cutoff, beta)
    m = t > 1.0
    lag = feel.lag_fit(t[m], p[m], t[m], out[m])
    # a robot following it perfectly: its output held until the next sample
    return {"min_cutoff_hz": min_cutoff, "beta": beta, "lag_ms": 1e3 * lag.lag,
            "tremor_cut": feel.tremor_cut(t[m], p[m], t[m], out[m])}


def _euro_path(t: np.ndarray, p: np.ndarray, min_cutoff: float, beta: float) -> np.ndarray:
    """The 1-euro filter (d_cutoff 1 Hz) on each coordinate of the position samples ``p`` at times ``t``."""
    from OneEuroFilter import OneEuroFilter

    f = [OneEuroFilter(60.0, mincutoff=min_cutoff, beta=beta, dcutoff=1.0) for _ in range(3)]
    return np.array([[f[k](float(x[k]), float(ti)) for k in range(3)] for ti, x in zip(t, p)])


def _variant(folder: str, name: str, old: str, new: str) -> str:
    """A copy of filters/default.toml in ``folder`` with the line ``old`` replaced by ``new``; its path."""
    from teledex_rt.filter import FILTERS_DIR

    text = (FILTERS_DIR / "default.toml").read_text()
    assert f"\n{old}\n" in text, f"filters/default.toml: no line {old!r}"
    path = os.path.join(folder, name)
    with open(path, "w", encoding="utf-8") as f:
        f.write(text.replace(f"\n{old}\n", f"\n{new}\n"))
    return path


# the paths of one intent stream: (t, EE position path, EE rotation-vector path or None)
def _pipeline_paths(stream, preset: str):
    """The whole pipeline with a filter preset (name or path)."""
    from teledex_rt import feel

    run = _replay(_items(stream), preset)
    return run["t"], run["p"], feel.rotvec_path(_quat_to_R(run["q"]))


def _filter_paths(stream, preset: str):
    """The filter alone, read at 500 Hz as the arm would read it (no trajectory, no IK)."""
    from teledex_rt import feel
    from teledex_rt.filter import FilterConfig, PoseFilter

    t, p = stream.t, stream.position
    f = PoseFilter(FilterConfig.load(preset))
    t_out, pos, rot, k = [], [], [], 0
    for tk in np.arange(t[0], t[-1], 0.002):
        while k < len(t) and t[k] <= tk:
            f.update(t[k], p[k], stream.rotation[k])
            k += 1
        e = f.predict(tk)
        t_out.append(tk), pos.append(e.position), rot.append(e.rotation)
    return np.array(t_out), np.array(pos), feel.rotvec_path(np.array(rot))


def _raw_paths(stream):
    """The raw phone stream, as if a robot followed it perfectly."""
    from teledex_rt import feel

    return stream.t, stream.position, feel.rotvec_path(stream.rotation)


def intent_measure(stream, t, p, rv) -> dict:
    """The intent measures of one output path (see the module docstring)."""
    from teledex_rt import feel

    raw = feel.intent_error(stream, stream.t, stream.position)
    fit = feel.intent_error(stream, t, p)
    phone = feel.lag_fit(stream.t, stream.position, t, p)
    m = (stream.t >= t[0]) & (stream.t <= t[-1])
    out = {"lag_ms": 1e3 * fit.lag, "intent_mm": 1e3 * fit.rms, "raw_mm": 1e3 * raw.rms, "x_raw": fit.rms / raw.rms,
           "tremor_cut": feel.tremor_cut(stream.t[m], stream.position[m], t, p),
           "bode": [tuple(r) for r in feel.frequency_response(stream.t, stream.position, t, p, stream.frequencies,
                                                              phone.rotation)]}
    if rv is not None:
        r_phone = feel.rotvec_path(stream.rotation)
        raw_r = feel.intent_error(stream, stream.t, r_phone, rotation=True)
        fit_r = feel.intent_error(stream, t, rv, rotation=True)
        phone_r = feel.lag_fit(stream.t, r_phone, t, rv)
        out.update({"lag_rotation_ms": 1e3 * fit_r.lag, "x_raw_rotation": fit_r.rms / raw_r.rms,
                    "tremor_cut_rotation": feel.tremor_cut(stream.t[m], r_phone[m], t, rv),
                    "bode_rotation": [tuple(r) for r in feel.frequency_response(
                        stream.t, r_phone, t, rv, stream.frequencies_rotation, phone_r.rotation)]})
    return out


def _summary(runs: list[dict]) -> dict:
    """The worst of each intent measure over the family (and the family-mean Bode plot)."""
    g = [b[1] for r in runs for b in r["bode"]]
    out = {"lag_ms_max": max(r["lag_ms"] for r in runs), "tremor_cut_min": min(r["tremor_cut"] for r in runs),
           "x_raw_max": max(r["x_raw"] for r in runs), "gain_min": min(g), "gain_max": max(g),
           "bode_mean": [(f, float(np.mean([r["bode"][i][1] for r in runs])),
                          float(np.mean([r["bode"][i][2] for r in runs]))) for i, (f, *_) in enumerate(runs[0]["bode"])]}
    if "bode_rotation" in runs[0]:
        gr = [b[1] for r in runs for b in r["bode_rotation"]]
        out.update({"lag_rotation_ms_max": max(r["lag_rotation_ms"] for r in runs),
                    "tremor_cut_rotation_min": min(r["tremor_cut_rotation"] for r in runs),
                    "x_raw_rotation_max": max(r["x_raw_rotation"] for r in runs),
                    "gain_rotation_min": min(gr), "gain_rotation_max": max(gr)})
    return out


def intent(quick: bool = False) -> dict:
    """Every preset, the raw phone and the 1-euro settings on the intent family (quick: its noisiest stream)."""
    from teledex_rt import feel

    family = feel.intent_family()
    if quick:
        family = [family[5]]
    streams = [(name, feel.intent_stream(spec)) for name, spec in family]
    rows = []
    with tempfile.TemporaryDirectory() as d:
        smoothed = _variant(d, "default_smoothing_16ms.toml", "lag = 0.0", "lag = 0.016")  # the smoother on
        # (label, role: the preset's name, "variant" or None for an anchor, the paths of a stream)
        who = [(f"{p} (whole pipeline, {ROBOT})", p, lambda st, p=p: _pipeline_paths(st, p)) for p in PRESETS]
        who += [(f"default, smoothing.lag = 16 ms (whole pipeline, {ROBOT})", "variant",
                 lambda st: _pipeline_paths(st, smoothed)),
                ("default: the filter alone (no trajectory, no IK)", "variant", lambda st: _filter_paths(st, "default")),
                ("default, smoothing.lag = 16 ms: the filter alone", "variant", lambda st: _filter_paths(st, smoothed)),
                ("raw phone stream", None, _raw_paths)]
        try:
            import OneEuroFilter  # noqa: F401

            who += [(f"1-euro min_cutoff {mc:g} Hz, beta {b:g} (filter alone)", None,
                     lambda st, mc=mc, b=b: (st.t, _euro_path(st.t, st.position, mc, b), None)) for mc, b in EURO]
        except ImportError:
            pass
        for label, role, paths in who:
            runs = []
            for name, st in streams:
                r = intent_measure(st, *paths(st))
                r["stream"] = name
                runs.append(r)
            rows.append({"who": label, "preset": role, "runs": runs, **_summary(runs)})
    return {"family": [name for name, _ in family], "rows": rows}


def _intent_table(res: dict) -> str:
    lines = ["| pipeline | lag to intent, worst [ms] | tremor cut, worst [x] | EE-vs-intent, worst [x raw] | "
             "gain 0.125-2 Hz, min / max | orientation: lag [ms], cut [x], x raw, gain min / max |",
             "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        rot = (f"{r['lag_rotation_ms_max']:.1f}, {r['tremor_cut_rotation_min']:.1f}, {r['x_raw_rotation_max']:.2f}, "
               f"{r['gain_rotation_min']:.3f} / {r['gain_rotation_max']:.3f}") if "gain_rotation_min" in r else ""
        lines.append(f"| {r['who']} | {r['lag_ms_max']:.1f} | {r['tremor_cut_min']:.1f} | {r['x_raw_max']:.2f} | "
                     f"{r['gain_min']:.3f} / {r['gain_max']:.3f} | {rot} |")
    lines += ["", "Per stream (position; EE-vs-intent [mm] and x raw, lag [ms], cut [x], largest gain):", "",
              "| pipeline | " + " | ".join(r["stream"] for r in res["rows"][0]["runs"]) + " |",
              "|---|" + "---|" * len(res["rows"][0]["runs"])]
    for r in res["rows"]:
        lines.append(f"| {r['who']} | " + " | ".join(
            f"{x['intent_mm']:.2f} mm ({x['x_raw']:.2f}), {x['lag_ms']:.0f} ms, {x['tremor_cut']:.0f}x, "
            f"{max(b[1] for b in x['bode']):.2f}" for x in r["runs"]) + " |")
    return "\n".join(lines)


def run(quick: bool = False) -> dict:
    from teledex_rt import feel

    logging.getLogger("teledex_rt").setLevel(logging.ERROR)
    spec = feel.FeelSpec(duration=8.0) if quick else feel.FeelSpec()
    stream = feel.feel_stream(spec)
    items, stop_items = _items(stream), _items(feel.stop_stream())
    ours = [measure(p, items, stop_items) for p in PRESETS]
    # default as the moving target alone (prediction.feedforward = 1): what its feedforward trades
    with tempfile.TemporaryDirectory() as d:
        row = measure(_variant(d, "default_feedforward_1.toml", "feedforward = 0.8", "feedforward = 1.0"), items,
                      stop_items)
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
    res = intent(quick)
    rows += ["", "### Against the operator's intent (the intent family)", "", _intent_table(res)]
    head = {}
    for r in res["rows"]:
        if r["preset"] in PRESETS:
            for k in ("lag_ms_max", "tremor_cut_min", "x_raw_max", "gain_max"):
                head[f"feel_intent_{r['preset']}_{k}"] = r[k]
    for r in ours:
        if r["preset"] not in PRESETS:
            continue
        for k in ("lag_ms", "tremor_cut", "lag_rotation_ms", "overshoot_mm"):
            head[f"feel_{r['preset']}_{k}"] = r[k]
    return {"suite": "feel",
            "config": {"robot": ROBOT, "intent_family": "feel.intent_family()" + (" (its noisiest stream)" if quick else ""),
                       "stream": f"feel_stream(FeelSpec(duration={spec.duration:g}, seed={spec.seed}))",
                       "stop": "stop_stream(): 8 cm in 0.5 s, minimum jerk", "presets": ", ".join(PRESETS),
                       "anchor": "OneEuroFilter " + ", ".join(f"({a:g}, {b:g})" for a, b in EURO)},
            "results": ours, "anchors": anchors, "intent": res, "table": "\n".join(rows), "headline": head}


if __name__ == "__main__":
    from _common import main

    main(run, __doc__, "")

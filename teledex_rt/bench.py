"""``teledex-rt bench``: every benchmark suite in one run, with a report and a regression gate.

Suites live in ``benchmarks/bench_<name>.py`` of the checkout; each has
``run(quick) -> dict`` with ``suite``, ``config`` (seed, trace, robot,
presets), ``table`` (markdown), ``headline`` (the figures the README quotes),
optional ``ratios`` (ours / a baseline measured in the same run: lower is
better) and optional ``results[*].samples`` (raw timings for the plots).

Outputs in ``--out DIR``: ``results.json``, ``report.md``, ``*.png``.
``--check baseline.json`` fails (exit 1) when a ratio regressed past the
baseline's margin; absolute times are never compared.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import platform
import sys
import time
from pathlib import Path

from .errors import ConfigError
from .paths import resource_dir

log = logging.getLogger(__name__)

BENCH_DIR = resource_dir("benchmarks")
SUITES = ("link", "e2e", "loop", "arm", "hand", "feel", "franka", "so101", "zenoh")


def _load(name: str):
    path = BENCH_DIR / f"bench_{name}.py"
    if not path.is_file():
        return None
    modname = f"teledex_bench_{name}"
    spec = importlib.util.spec_from_file_location(modname, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[modname] = mod  # dataclasses look their module up there
    sys.path.insert(0, str(BENCH_DIR))
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(BENCH_DIR))
    return mod if hasattr(mod, "run") else None


def machine() -> dict:
    import numpy

    info = {"python": sys.version.split()[0], "platform": platform.platform(), "cores": os.cpu_count(),
            "processor": platform.processor() or platform.machine(), "numpy": numpy.__version__}
    try:
        import psutil

        info["memory_gb"] = round(psutil.virtual_memory().total / 1e9, 1)
    except ImportError:
        pass
    for pkg in ("pin", "proxsuite", "ruckig", "filterpy", "mujoco", "websockets"):
        try:
            info[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            pass
    return info


def _plots(out: Path, results: dict) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    import numpy as np

    files = []

    def save(fig, name: str, dpi: int) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=dpi)
        plt.close(fig)
        files.append(str(out / name))

    series = []  # (suite, label, values, anchor?, group key for the colour)
    for name, res in results.items():
        rows = res.get("results", []) if isinstance(res.get("results"), list) else []
        scalings = [r["scaling"] for r in rows if "scaling" in r]
        for i, r in enumerate(rows):
            if scalings and r.get("scaling") not in (None, scalings[0]):
                continue  # the hand suite: one scaling (the first) keeps the panel readable
            if "anchor_samples" in r and i:
                continue  # the arm suite: one robot (the first), likewise
            if r.get("tick_samples_us"):
                series.append((name, f"ours, full tick, {r['robot']}", np.asarray(r["tick_samples_us"], float),
                               False, "tick", "time_us"))
            for label, vals in (r.get("anchor_samples") or {}).items():
                series.append((name, f"{label}, IK step, {r['robot']}", np.asarray(vals, float), True, label, "time_us"))
            for key, vals in (r.get("samples") or {}).items():
                who = str(r.get("kind") or r.get("method") or "ours")
                where = [str(r[k]).split(" (")[0] for k in ("robot", "sequence") if r.get(k)]
                if r.get("rate_hz"):
                    where.append(f"{r['rate_hz']:.0f} Hz")
                if key == "ik_step_us":
                    where.insert(0, "IK step")
                label = f"{who}" + (f", {', '.join(where)}" if where else "")
                anchor = not who.startswith("ours")
                series.append((name, label, np.asarray(vals, float), anchor, ", ".join(where), key))
    panels = [n for n in dict.fromkeys(s[0] for s in series) if n != "loop"]
    if panels:
        fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), squeeze=False)
        for ax, name in zip(axes[0], panels):
            mine = [s for s in series if s[0] == name]
            groups = list(dict.fromkeys(s[4] for s in mine))
            colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
            for _, label, v, anchor, group, _key in mine:
                v = np.sort(v)
                c = colours[groups.index(group) % len(colours)]
                ls = "--" if anchor else ("-" if "vectors" not in label else ":")
                ax.plot(v, np.linspace(0, 1, len(v)), label=label, lw=1.4, color=c, ls=ls)
            ax.set_xscale("log")
            ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))  # 10, 20, 50, ...
            ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel(f"{mine[0][5].replace('_us', '')} [us] (log)")
            ax.set_ylabel("fraction of samples")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=7, loc="lower right" if name == "hand" else "best")
            sc = [r.get("scaling") for r in results[name].get("results", []) if r.get("scaling")]
            has_anchor = any(s[3] for s in mine)
            ax.set_title(name + (f" (scaling {sc[0]:g})" if sc else "") + (": dashed = anchor" if has_anchor else ""),
                         fontsize=10)
        fig.suptitle("teledex-rt bench: latency and compute CDFs (same run)")
        save(fig, "latency_cdf.png", 100)
        loop = [(label, v) for name, label, v, *_ in series if name == "loop"]
        if loop:
            fig, ax = plt.subplots(figsize=(9, 4))
            for label, v in loop:
                ax.plot(np.arange(len(v)), v, lw=0.6, label=label)
            ax.set_xlabel("tick (subsampled)")
            ax.set_ylabel("period error [us]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            ax.set_title("teledex-rt bench: control-loop period error over time")
            save(fig, "loop_period.png", 110)
    feel = results.get("feel", {})
    if feel.get("results"):
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        anchors = sorted(feel.get("anchors", []), key=lambda a: a["lag_ms"])
        if anchors:
            ax.plot([a["lag_ms"] for a in anchors], [a["tremor_cut"] for a in anchors], "o--", color="grey",
                    label="1-euro filter alone, several settings (anchor)")
        for r in feel["results"]:
            ax.plot(r["lag_ms"], r["tremor_cut"], "s", ms=8, label=f"teledex-rt {r['preset']} (whole pipeline)")
        ax.axvline(0.0, color="k", lw=0.5)
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))  # 1, 2, 5, 10, ...
        ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("added lag behind the phone [ms] (negative: ahead)")
        ax.set_ylabel("tremor power cut, 7-12 Hz [x] (log)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        ax.set_title("feel: lag against tremor cut (up and left is better)", fontsize=10)
        save(fig, "feel.png", 110)
    rows = feel.get("intent", {}).get("rows", [])
    if rows:
        fig, (ax_g, ax_p) = plt.subplots(1, 2, figsize=(11, 4.4))
        for r in rows:
            if r["who"].startswith("raw"):
                continue  # its gain is 1 by definition
            f, g, lag = (np.array(c) for c in zip(*r["bode_mean"]))
            anchor = r["preset"] is None
            kw = {"color": "grey", "ls": "--", "lw": 0.9, "alpha": 0.7} if anchor else {"lw": 1.8, "marker": "o", "ms": 4}
            ax_g.plot(f, g, label=r["who"], **kw)
            ax_p.plot(f, 1e3 * lag, label=r["who"], **kw)
        ax_g.axhspan(0.95, 1.05, color="green", alpha=0.08, label="within 5 %")
        for ax in (ax_g, ax_p):
            ax.set_xscale("log")
            ax.set_xticks([0.125, 0.25, 0.5, 1.0, 2.0])
            ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel("voluntary frequency [Hz] (log)")
            ax.grid(alpha=0.3, which="both")
        ax_g.set_ylabel("gain, EE over phone [1]")
        ax_p.set_ylabel("phase lag as a delay [ms]")
        ax_g.legend(fontsize=6.5)
        ax_g.set_title("gain (1: the reach as meant; over 1: exaggerated)", fontsize=10)
        ax_p.set_title("lag at each frequency (flat: the shape kept)", fontsize=10)
        fig.suptitle("feel: position response over the intent family (mean of its streams; dashed = 1-euro anchor)")
        save(fig, "feel_bode.png", 110)
    return files


def replay_digest(robot: str = "xarm7") -> str:
    """sha256 (first 16 hex) of the TICKS lines of the bundled trace replayed on trace time."""
    import hashlib

    from .config import ControllerConfig
    from .link.synth import bundled_trace
    from .link.trace import read_trace
    from .loop import replay
    from .pipeline import Pipeline

    h = hashlib.sha256()
    for tick in replay(list(read_trace(bundled_trace(), events=True)), Pipeline(ControllerConfig.load(robot))):
        h.update(json.dumps(tick.to_json(), separators=(",", ":")).encode())
    return h.hexdigest()[:16]


def check(results: dict, baseline_path: str) -> list[str]:
    """Regressions of ratios against a baseline file: ``{"margin": 0.5, "ratios": {name: value}}``.

    A ratio regresses when it exceeds ``baseline * (1 + margin)`` (ratios are ours / a same-run
    baseline, lower is better). Missing ratios are reported, not failed (a suite may be skipped).
    """
    try:
        with open(baseline_path) as f:
            base = json.load(f)
        margin = float(base.get("margin", 0.5))
        ref = dict(base["ratios"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError("--check", baseline_path, f'a JSON file {{"margin": 0.5, "ratios": {{...}}}} ({exc})') from None
    current = {}
    for res in results.values():
        current.update(res.get("ratios", {}))
    failures = []
    for name, value in ref.items():
        if name not in current:
            log.warning("baseline ratio %s was not measured in this run", name)
            continue
        if current[name] > value * (1.0 + margin):
            failures.append(f"{name}: {current[name]:.2f} > baseline {value:.2f} x (1 + {margin})")
    return failures


def run(quick: bool, out_dir: str, suites: tuple[str, ...] = SUITES, check_path: str | None = None,
        stream=sys.stdout) -> int:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    t0 = time.monotonic()
    for name in suites:
        stream.write(f"running {name}...\n")
        stream.flush()
        ts = time.monotonic()
        try:
            mod = _load(name)
            if mod is None:
                results[name] = {"suite": name, "skipped": f"benchmarks/bench_{name}.py not found"}
                continue
            res = mod.run(quick)
        except Exception as exc:  # noqa: BLE001 - one suite failing must not hide the others
            log.exception("suite %s failed", name)
            res = {"suite": name, "error": f"{type(exc).__name__}: {exc}"}
        res["wall_s"] = time.monotonic() - ts
        results[name] = res
    digest = replay_digest()
    doc = {"machine": machine(), "quick": quick, "wall_s": time.monotonic() - t0, "replay_digest": digest,
           "suites": results}
    with open(out / "results.json", "w") as f:
        json.dump(doc, f, indent=1, default=float)
    files = _plots(out, results)
    lines = [f"# teledex-rt bench{' (quick)' if quick else ''}", "",
             "Machine: " + ", ".join(f"{k} {v}" for k, v in doc["machine"].items()), "",
             f"Wall time: {doc['wall_s']:.0f} s", "",
             f"Deterministic inputs: the bundled trace replayed through the xarm7 pipeline gives the command "
             f"stream sha256 {digest} (the same on every run and machine with the same package versions).", ""]
    head = {}
    for name, res in results.items():
        lines.append(f"## {name}")
        lines.append("")
        if "table" in res:
            cfg = res.get("config")
            if cfg:
                lines.append("Inputs: " + ", ".join(f"{k}: {v}" for k, v in cfg.items()))
                lines.append("")
            lines.append(res["table"])
            head.update(res.get("headline", {}))
        else:
            lines.append(res.get("error") or res.get("skipped") or "no table")
        lines.append("")
    if head:
        lines += ["## Headline figures", ""] + [f"- {k}: {v:.4g}" if isinstance(v, float) else f"- {k}: {v}"
                                                for k, v in head.items()] + [""]
    lines += [f"![{Path(p).stem}]({Path(p).name})" for p in files]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    stream.write("\n".join(lines) + "\n")
    stream.write(f"\nwrote {out / 'results.json'}, {out / 'report.md'}" + "".join(f", {p}" for p in files) + "\n")
    rc = 0
    if any("error" in r for r in results.values()):
        rc = 1
    if check_path:
        failures = check(results, check_path)
        if failures:
            stream.write("REGRESSION:\n" + "\n".join(f"  {x}" for x in failures) + "\n")
            rc = 1
        else:
            ratios = {k for r in results.values() for k in r.get("ratios", {})}
            with open(check_path) as f:
                ref = set(json.load(f).get("ratios", {}))
            compared = len(ratios & ref)
            if compared == 0:
                stream.write(f"no ratio of {check_path} was measured in this run: nothing compared\n")
                rc = 1
            else:
                stream.write(f"{compared} of {len(ref)} ratios of {check_path} measured, all within the margins\n")
    return rc

"""Hand retargeting: teledex-rt's constrained retargeter against dex-retargeting, same hand, same vectors.

Input: the two real sequences of ``teledex_rt/data`` (one video of a human right hand, 621 frames at
30 fps): ``human_hand_world_landmarks.npy`` (raw MediaPipe world landmarks, camera axes: converted to
the MANO wrist frame by ``teledex_rt.hand.landmarks_to_wrist``, inside our timed call) and
``human_joint_right.npy`` (already in the wrist frame).

Hand: the Allegro right hand of example-robot-data (``controllers/hands/allegro_right.toml``): four
vectors from the virtual "wrist" frame (palm_link - 95 mm along z, dex-urdf's wrist) to the tips
link_15.0_tip (thumb), link_3.0_tip, link_7.0_tip, link_11.0_tip, matched to scaling x the human
wrist->tip vectors (MediaPipe 4, 8, 12, 16).

Methods, in the same process, one after the other, each after a warm-up pass:

- ``ours``: ``Retargeter.step`` as shipped (pinch on, velocity limit = the URDF's 7 rad/s);
- ``ours, vectors only``: the same with the pinch off and no velocity limit: dex-retargeting's
  conditions, for the error comparison;
- ``dex-retargeting``: ``dex_retargeting`` (``pip install dex_retargeting``; it needs ``torch``
  and ``six`` at import) vector retargeting (nlopt SLSQP, Huber loss, its default normal_delta
  4e-3), ``low_pass_alpha = -1`` (its low-pass filter off: the optimizer's own answer), on the same
  URDF with the same wrist frame added as a fixed link, the same 4 vectors and the same scaling.
  Its input is the wrist-frame vectors (its conversion is not timed).

Per frame: compute time (``time.perf_counter`` around the call) median / p99 / max [ms]; fingertip
vector error |v_robot(q) - scaling x v_human| [mm] over the 4 vectors and all frames (our
Pinocchio FK for every method); joint-limit violations (joint values outside the URDF limits,
strictly); the largest per-frame joint step [rad]; the robot thumb-index tip-frame distance [mm]
over the frames where the human's is under 25 mm (the pinch; 24 mm = the 12 mm fingertip spheres
touch). Scalings: the shipped 1.2, dex-retargeting's shipped 1.6 for this hand, and the one
``calibrate_scaling`` picks from the first 2 s of the world sequence.

    python benchmarks/bench_hand.py [--quick] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import importlib.metadata
import json
import logging
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SEQUENCES = (("world landmarks (camera axes)", "human_hand_world_landmarks.npy", "world"),
             ("wrist frame (published)", "human_joint_right.npy", "wrist"))
HAND = "allegro_right"
PINCH_BELOW = 0.025  # human thumb-index distance of a pinch [m]
TIP_CONTACT = 0.024  # tip-frame distance at which the Allegro's 12 mm fingertip spheres touch [m]


# ----------------------------------------------------------------------------- helpers
def stats(a, scale: float = 1.0) -> dict:
    a = np.asarray(a, dtype=float).ravel() * scale
    if a.size == 0:
        return {"n": 0, "median": math.nan, "p99": math.nan, "max": math.nan}
    return {"n": int(a.size), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def version(pkg: str) -> str | None:
    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return None


def dex_available() -> str | None:
    """None when dex-retargeting imports, else what is missing."""
    try:
        import dex_retargeting.optimizer  # noqa: F401  (imports torch and nlopt)
        from dex_retargeting.retargeting_config import RetargetingConfig  # noqa: F401  (imports six via yourdfpy)
    except Exception as exc:  # noqa: BLE001 - any import failure means "not available"
        return f"{type(exc).__name__}: {exc}"
    return None


def dex_urdf(rt) -> str:
    """Our URDF with the hand file's extra frames as fixed links, meshes absolute: the same model for dex."""
    import pinocchio as pin

    from teledex_rt.models import urdf_with_absolute_meshes

    text = urdf_with_absolute_meshes(rt.model.path)
    extra = []
    for f in rt.config.frames:
        rpy = pin.rpy.matrixToRpy(f.rotation)
        extra.append(f'<link name="{f.name}"/><joint name="{f.name}_fixed_joint" type="fixed">'
                     f'<parent link="{f.parent}"/><child link="{f.name}"/>'
                     f'<origin xyz="{f.xyz[0]} {f.xyz[1]} {f.xyz[2]}" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/></joint>')
    text = text.replace("</robot>", "\n".join(extra) + "\n</robot>")
    d = tempfile.mkdtemp(prefix="teledex-bench-hand-")
    path = os.path.join(d, os.path.basename(rt.model.path))
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path


class DexRunner:
    """dex-retargeting's vector retargeting configured like our hand file."""

    def __init__(self, rt, scaling: float, urdf: str):
        from dex_retargeting.retargeting_config import RetargetingConfig

        vt = rt.vectors
        self.human = vt.human.T  # (2, k)
        cfg = RetargetingConfig.from_dict(dict(
            type="vector", urdf_path=urdf,
            target_origin_link_names=[v.origin for v in rt.config.vectors],
            target_task_link_names=[v.task for v in rt.config.vectors],
            target_link_human_indices=self.human.tolist(),
            scaling_factor=float(scaling), low_pass_alpha=-1))
        self.retargeting = cfg.build()
        names = list(self.retargeting.joint_names)
        self.perm = np.array([names.index(j) for j in rt.joint_names])

    def reset(self) -> None:
        self.retargeting.reset()

    def __call__(self, h: np.ndarray) -> np.ndarray:
        ref = h[self.human[1]] - h[self.human[0]]
        return self.retargeting.retarget(ref)

    def ours_order(self, q) -> np.ndarray:
        return np.asarray(q, dtype=float)[self.perm]


def evaluate(rt, Q: np.ndarray, H: np.ndarray, times: np.ndarray, scaling: float) -> dict:
    """Error, limits, smoothness and pinch figures of joints Q (N, n) for wrist-frame landmarks H."""
    s0 = rt.scaling
    rt.set_scaling(scaling)
    err = np.array([rt.vector_errors(q, h) for q, h in zip(Q, H)])
    rt.set_scaling(s0)
    over = np.maximum(rt.lower - Q, Q - rt.upper)
    tips = (rt.config.pinch.thumb, rt.config.pinch.fingers[0])
    robot_d = np.array([np.linalg.norm(np.subtract(*rt.model.frame_positions(tips, q))) for q in Q])
    human_d = np.linalg.norm(H[:, 8] - H[:, 4], axis=1)
    pinch = human_d < PINCH_BELOW
    return {
        "time_ms": stats(times, 1e3),
        "error_mm": stats(err, 1e3),
        "error_mm_per_vector_p99": [float(x) for x in np.percentile(err * 1e3, 99, axis=0)],
        "limit_violations": int((over > 0).sum()),
        "max_overshoot_rad": float(max(0.0, over.max())),
        "max_step_rad": float(np.abs(np.diff(Q, axis=0)).max()),
        "pinch_frames": int(pinch.sum()),
        "pinch_human_mm": stats(human_d[pinch], 1e3),
        "pinch_robot_mm": stats(robot_d[pinch], 1e3),
        "samples": {"time_us": (np.asarray(times) * 1e6).round(1).tolist()},
    }


def time_ours(rt, seq: np.ndarray, frame: str) -> tuple[np.ndarray, np.ndarray]:
    rt.reset()
    for p in seq[:60]:  # warm-up
        rt.step(p, frame=frame)
    rt.reset()
    gc.collect()
    Q = np.empty((len(seq), rt.n))
    times = np.empty(len(seq))
    for i, p in enumerate(seq):
        t0 = time.perf_counter()
        res = rt.step(p, frame=frame)
        times[i] = time.perf_counter() - t0
        Q[i] = res.q
    return Q, times


def time_dex(dex: DexRunner, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    for h in H[:60]:
        dex(h)
    dex.reset()
    gc.collect()
    Q = np.empty((len(H), len(dex.perm)))
    times = np.empty(len(H))
    for i, h in enumerate(H):
        t0 = time.perf_counter()
        q = dex(h)
        times[i] = time.perf_counter() - t0
        Q[i] = dex.ours_order(q)
    return Q, times


# ----------------------------------------------------------------------------- the suite
def bench(quick: bool = False) -> dict:
    from teledex_rt.hand import HandConfig, Retargeter, calibrate_scaling
    from teledex_rt.paths import data_file

    logging.getLogger("teledex_rt").setLevel(logging.ERROR)  # "velocity above the URDF's" of the unlimited variant
    cfg = HandConfig.load(HAND)
    shipped = Retargeter(cfg)
    free_cfg = dataclasses.replace(
        cfg, pinch=dataclasses.replace(cfg.pinch, enabled=False),
        limits=dataclasses.replace(cfg.limits, velocity=np.full(len(cfg.model.joints), 1e3)))
    free = Retargeter(free_cfg)
    seqs = []
    for label, fname, frame in SEQUENCES:
        seq = np.load(data_file(fname))
        H = np.array([shipped.to_wrist(p, frame) for p in seq])
        seqs.append((label, fname, frame, seq, H))
    cal = calibrate_scaling(shipped, seqs[0][3][: int(2 * cfg.input.rate)], frame="world")
    scalings = [cfg.solver.scaling] if quick else [cfg.solver.scaling, 1.6, round(cal.scaling, 3)]
    missing = dex_available()
    urdf = dex_urdf(shipped) if missing is None else None
    results = []
    for scaling in scalings:
        for label, fname, frame, seq, H in seqs:
            for name, rt in (("ours", shipped), ("ours, vectors only", free)):
                rt.set_scaling(scaling)
                Q, times = time_ours(rt, seq, frame)
                r = evaluate(shipped, Q, H, times, scaling)
                results.append({"method": name, "sequence": label, "scaling": scaling, **r})
            if missing is None:
                dex = DexRunner(shipped, scaling, urdf)
                Q, times = time_dex(dex, H)
                r = evaluate(shipped, Q, H, times, scaling)
                results.append({"method": "dex-retargeting", "sequence": label, "scaling": scaling, **r})
    shipped.set_scaling(cfg.solver.scaling)
    return {"results": results, "calibration": {"scaling": cal.scaling, "limiting": cal.limiting,
                                                "reach_mm": (cal.reach * 1e3).round(1).tolist(),
                                                "open_hand_mm": (cal.human * 1e3).round(1).tolist()},
            "missing": missing, "quick": quick}


def markdown(doc: dict) -> str:
    L = ["| scaling | sequence | method | time per frame median / p99 / max [ms] | vector error median / p99 [mm] "
         "| limit violations (max overshoot) | largest step [rad] | pinch: robot thumb-index median / max [mm] |",
         "|---|---|---|---|---|---|---|---|"]
    for r in doc["results"]:
        t, e, p = r["time_ms"], r["error_mm"], r["pinch_robot_mm"]
        ov = f" ({r['max_overshoot_rad']:.1e} rad)" if r["limit_violations"] else ""
        L.append(f"| {r['scaling']:g} | {r['sequence']} | {r['method']} | {t['median']:.3f} / {t['p99']:.3f} / "
                 f"{t['max']:.3f} | {e['median']:.2f} / {e['p99']:.1f} | {r['limit_violations']}{ov} | "
                 f"{r['max_step_rad']:.3f} | {p['median']:.1f} / {p['max']:.1f} ({r['pinch_frames']} frames) |")
    L.append("")
    for line in speedups(doc):
        L.append(f"- {line}")
    c = doc["calibration"]
    L.append(f"- calibrate_scaling (first 2 s of the world sequence): {c['scaling']:.3f}, limited by {c['limiting']} "
             f"(reach {c['reach_mm']} mm vs open hand {c['open_hand_mm']} mm)")
    if doc["missing"]:
        L.append(f"- dex-retargeting not measured: {doc['missing']} (pip install dex_retargeting torch six)")
    L.append(f"- pinch: frames where the human thumb-index distance < {PINCH_BELOW * 1e3:.0f} mm; the fingertip "
             f"spheres touch at {TIP_CONTACT * 1e3:.0f} mm between tip frames")
    L.append(f"- machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}, "
             + ", ".join(f"{p} {version(p)}" for p in ("numpy", "pin", "daqp", "dex_retargeting", "torch", "nlopt")
                         if version(p)))
    return "\n".join(L) + "\n"


def speedups(doc: dict) -> list[str]:
    out = []
    rows = {(r["method"], r["sequence"], r["scaling"]): r for r in doc["results"]}
    for (m, seqname, s), r in rows.items():
        d = rows.get(("dex-retargeting", seqname, s))
        if m != "ours" or d is None:
            continue
        out.append(f"scaling {s:g}, {seqname}: dex-retargeting / ours: median x{d['time_ms']['median'] / r['time_ms']['median']:.1f}, "
                   f"p99 x{d['time_ms']['p99'] / r['time_ms']['p99']:.1f}, max x{d['time_ms']['max'] / r['time_ms']['max']:.1f}")
    return out


def run(quick: bool = False) -> dict:
    """The suite for ``teledex-rt bench``: table, headline figures, ratios (ours / dex-retargeting)."""
    doc = bench(quick)
    headline, ratios = {}, {}
    s0 = doc["results"][0]["scaling"]
    for r in doc["results"]:
        if r["scaling"] != s0:
            continue
        key = "world" if r["sequence"].startswith("world") else "wrist"
        tag = {"ours": "ours", "ours, vectors only": "ours_vectors", "dex-retargeting": "dex"}[r["method"]]
        headline[f"hand_{key}_{tag}_p99_ms"] = r["time_ms"]["p99"]
        headline[f"hand_{key}_{tag}_error_p99_mm"] = r["error_mm"]["p99"]
        headline[f"hand_{key}_{tag}_limit_violations"] = r["limit_violations"]
    for r in doc["results"]:
        if r["scaling"] == s0 and r["method"] == "ours":
            d = next((x for x in doc["results"] if x["method"] == "dex-retargeting" and x["scaling"] == s0
                      and x["sequence"] == r["sequence"]), None)
            if d:
                key = "world" if r["sequence"].startswith("world") else "wrist"
                ratios[f"hand_{key}_p99_ours_over_dex"] = r["time_ms"]["p99"] / d["time_ms"]["p99"]
    return {"suite": "hand", "config": {"hand": HAND, "sequences": ", ".join(f for _, f, _ in SEQUENCES),
                                       "scalings": ", ".join(f"{s:g}" for s in sorted({r['scaling'] for r in doc['results']})),
                                       "anchor": "dex-retargeting " + (version("dex_retargeting") or "(not installed)")},
            "results": doc["results"], "calibration": doc["calibration"], "missing": doc["missing"],
            "table": markdown(doc), "headline": headline, "ratios": ratios}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the shipped scaling only (CI)")
    ap.add_argument("--json", help="write the results here (and the table next to it, .md)")
    args = ap.parse_args()
    out = run(args.quick)
    print(out["table"])
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1, default=float)
        with open(path.with_suffix(".md"), "w", encoding="utf-8") as f:
            f.write(out["table"])
        print(f"wrote {path} and {path.with_suffix('.md')}")


if __name__ == "__main__":
    main()

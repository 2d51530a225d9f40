"""The embedded demo: the bundled phone stream, sent over a real loopback
WebSocket, drives a MuJoCo mocap body through the `teledex`-compatible API.

No phone needed. Headless: it writes a plot (phone vs body path, stale spans
shaded) and a rendered camera frame, and returns a summary.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

SCENE = """
<mujoco model="teledex-rt link demo">
  <option timestep="0.002"/>
  <visual><headlight ambient="0.4 0.4 0.4"/><global offwidth="960" offheight="720"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".85 .85 .85" rgb2=".7 .7 .7" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <texture type="skybox" builtin="gradient" rgb1=".55 .65 .8" rgb2=".15 .15 .2" width="64" height="64"/>
  </asset>
  <worldbody>
    <light pos="0 -0.5 2.5" dir="0 0.2 -1"/>
    <geom name="floor" type="plane" size="2 2 0.05" material="grid"/>
    <geom name="desk" type="box" pos="0 0.25 0.35" size="0.35 0.2 0.35" rgba=".55 .45 .35 1"/>
    <body name="phone" mocap="true" pos="0 0 1.0">
      <geom name="phone_body" type="box" size="0.036 0.075 0.004" rgba=".1 .1 .12 1"/>
      <geom name="screen" type="box" pos="0 0 0.0041" size="0.033 0.07 0.0002" rgba=".2 .5 .9 1"/>
      <site name="x" type="cylinder" pos="0.04 0 0" zaxis="1 0 0" size="0.003 0.04" rgba="1 0 0 1"/>
      <site name="y" type="cylinder" pos="0 0.04 0" zaxis="0 1 0" size="0.003 0.04" rgba="0 1 0 1"/>
      <site name="z" type="cylinder" pos="0 0 0.04" size="0.003 0.04" rgba="0 0 1 1"/>
    </body>
  </worldbody>
</mujoco>
"""

ORIGIN = np.array([0.0, 0.0, 1.0])  #: where the phone's calibration pose sits in the scene [m]


@dataclass
class DemoSummary:
    """What the demo saw. ``ok`` is False when the link did not deliver the stream."""

    sent: int = 0
    accepted: int = 0
    drops: dict = field(default_factory=dict)
    stale_spans: list = field(default_factory=list)
    max_step: float = 0.0
    track_err: float = 0.0
    track_err_median: float = 0.0
    wall: float = 0.0
    files: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.accepted > 0 and self.accepted >= 0.95 * self.sent

    def text(self) -> str:
        spans = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in self.stale_spans) or "none"
        lines = [
            "teledex-rt demo: bundled phone stream -> loopback WebSocket -> Session -> MuJoCo mocap body",
            f"  frames sent {self.sent}, taken {self.accepted}, dropped {self.drops or 'none'}",
            f"  stale spans flagged (stream gaps > stale_after): {spans}",
            f"  body vs phone (sampled every 10 ms): median |error| {self.track_err_median * 1e3:.2f} mm, max "
            f"{self.track_err * 1e3:.2f} mm (the body is stepped just before the phone is read: up to one frame "
            f"apart); largest step {self.max_step * 1e3:.1f} mm (the stream's 0.27 m relocalisation jump, which the "
            "`teledex` API follows raw, as the original does; the arm pipeline gates it)",
            f"  wall time {self.wall:.1f} s",
        ]
        lines += [f"  wrote {f}" for f in self.files]
        return "\n".join(lines)


def run_link_demo(out_dir: str = "demo-out", speed: float = 1.0, render: bool = True,
                  trace: str | None = None) -> DemoSummary:
    """Run the demo; see the module docstring. ``speed`` scales playback of the trace."""
    from .handlers.mujoco import MujocoHandler
    from .link.phone import play_trace
    from .link.synth import bundled_trace
    from .robot.render import MjcfScene
    from .session import Session

    trace = trace or bundled_trace()
    os.makedirs(out_dir, exist_ok=True)
    scene = MjcfScene(SCENE)
    model, data = scene.model, scene.data
    lock = threading.Lock()
    session = Session(port=0, host="127.0.0.1", show_qr=False)
    handler = MujocoHandler(model, data, lock=lock)
    handler.link_body("phone", position_origin=ORIGIN)
    session.add_handler(handler)
    summary = DemoSummary()
    t_start = time.perf_counter()
    port = session.start()
    sent: list[int] = []
    player = threading.Thread(
        target=lambda: sent.append(play_trace(trace, f"ws://127.0.0.1:{port}/", speed=speed)), daemon=True
    )
    player.start()
    rec_t, rec_body, rec_phone, rec_stale = [], [], [], []
    body_id = model.body("phone").mocapid[0]
    next_rec = 0.0
    t0 = time.perf_counter()
    while player.is_alive() or time.perf_counter() - t0 < 0.3:
        with lock:
            scene.step()
            body = data.mocap_pos[body_id].copy()
        now = time.perf_counter() - t0
        if now >= next_rec:
            d = session.get_latest_data()
            rec_t.append(now)
            rec_body.append(body)
            rec_phone.append(ORIGIN + d["position"] if d["position"] is not None else ORIGIN.copy())
            rec_stale.append(bool(d["stale"]))
            next_rec += 0.01
        time.sleep(0.002)
    player.join()
    st = session.status()
    session.stop()
    summary.wall = time.perf_counter() - t_start
    summary.sent = sent[0] if sent else 0
    summary.accepted = st.accepted
    summary.drops = st.drops
    t = np.array(rec_t)
    body = np.array(rec_body)
    phone = np.array(rec_phone)
    stale = np.array(rec_stale)
    # stale spans after the first frame (before it, "stale" only means "not connected yet")
    first = int(np.argmax(~stale)) if (~stale).any() else len(stale)
    spans = []
    i = first
    while i < len(stale):
        if stale[i]:
            j = i
            while j < len(stale) and stale[j]:
                j += 1
            if j < len(stale):  # the final span is the disconnect at the end
                spans.append((t[i], t[j - 1]))
            i = j
        else:
            i += 1
    summary.stale_spans = spans
    live = ~stale
    if live.any():
        e = np.linalg.norm(body[live] - phone[live], axis=1)
        summary.track_err, summary.track_err_median = float(e.max()), float(np.median(e))
    if len(body) > 1:
        summary.max_step = float(np.linalg.norm(np.diff(body, axis=0), axis=1).max())
    summary.files.append(_plot(os.path.join(out_dir, "demo_link.png"), t, body, phone, stale))
    if render:
        summary.files.append(_render(os.path.join(out_dir, "demo_scene.png"), scene))
    return summary


def _plot(path: str, t: np.ndarray, body: np.ndarray, phone: np.ndarray, stale: np.ndarray) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(t, phone[:, k] - ORIGIN[k], color="0.6", lw=3, label="phone (get_latest_data)")
        ax.plot(t, body[:, k] - ORIGIN[k], color="C0", lw=1.2, label="MuJoCo mocap body")
        ymin, ymax = ax.get_ylim()
        ax.fill_between(t, ymin, ymax, where=stale, color="C3", alpha=0.15, lw=0, label="flagged stale")
        ax.set_ylim(ymin, ymax)
        ax.set_ylabel(f"{'xyz'[k]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[0].set_title("teledex-rt demo: bundled phone stream over loopback WebSocket into MuJoCo")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _render(path: str, scene) -> str:
    """A 640 x 480 PNG of the link demo's :class:`~teledex_rt.robot.render.MjcfScene` as it stands, at ``path``."""
    from PIL import Image

    from .robot.render import FreeCamera

    camera = FreeCamera(lookat=(0.0, 0.0, 0.95), distance=1.6, azimuth=135.0, elevation=-25.0)
    Image.fromarray(scene.render(camera, width=640, height=480)).save(path)
    return path


# ----------------------------------------------------------------------------- the arm pipeline demo
@dataclass
class ArmDemoSummary:
    """What the pipeline did with the bundled stream."""

    robot: str = ""
    ticks: int = 0
    rate: float = 0.0
    status_time: dict = field(default_factory=dict)
    holds: dict = field(default_factory=dict)
    jumps: int = 0
    gated: int = 0
    engagements: int = 0
    track_err_mm: tuple = (0.0, 0.0, 0.0)
    sim_err_rad: float = 0.0
    joint_margin_rad: float = 0.0
    workspace_margin_mm: float = 0.0
    tick_us: tuple = (0.0, 0.0)
    lag_ms: float = math.nan  #: best-fit delay of the EE path behind the phone path [ms] (teledex_rt.feel)
    ik_fallbacks: int = 0
    digest: str = ""
    files: list = field(default_factory=list)
    hand: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        hand_ok = not self.hand or self.hand["limit_violations"] == 0
        return self.ticks > 0 and self.joint_margin_rad >= 0.0 and self.engagements > 0 and hand_ok

    def text(self) -> str:
        st = ", ".join(f"{k} {v:.1f} s" for k, v in self.status_time.items())
        holds = ", ".join(f"{k} x{v}" for k, v in self.holds.items()) or "none"
        lines = [
            f"teledex-rt demo: bundled phone stream -> filter -> mapping -> ruckig -> IK QP -> MuJoCo {self.robot}"
            f" at {self.rate:.0f} Hz (trace time)",
            f"  {self.ticks} ticks: {st}; engaged {self.engagements}x; holds: {holds}",
            f"  tracking jumps gated: {self.jumps} (samples gated {self.gated}); IK fallbacks {self.ik_fallbacks}",
            f"  EE vs reference while tracking: median {self.track_err_mm[0]:.2f} mm, p99 {self.track_err_mm[1]:.2f} mm,"
            f" max {self.track_err_mm[2]:.2f} mm; MuJoCo joints vs command: max {self.sim_err_rad:.4f} rad",
            f"  closest to a joint limit: {self.joint_margin_rad:.3f} rad; to a workspace wall: "
            f"{self.workspace_margin_mm:.1f} mm",
            f"  added lag, EE path vs the phone's (best-fit delay over the longest tracking stretch): "
            f"{self.lag_ms:.1f} ms",
            f"  tick compute (filter excluded): median {self.tick_us[0]:.0f} us, p99 {self.tick_us[1]:.0f} us",
            f"  command stream digest: {self.digest}",
        ]
        if self.hand:
            h = self.hand
            lines.insert(-1, f"  hand ({h['name']}, {h['joints']} joints): {h['detections']} detections retargeted,"
                             f" retarget median {h['retarget_us'][0]:.0f} us / p99 {h['retarget_us'][1]:.0f} us;"
                             f" limit violations {h['limit_violations']}; largest finger step per tick"
                             f" {h['max_step_rad']:.4f} rad; closest thumb-index {h['min_pinch_mm']:.1f} mm")
        lines += [f"  wrote {f}" for f in self.files]
        return "\n".join(lines)


def _added_lag_ms(rows: list, items: list) -> float:
    """The feel suite's added lag (teledex_rt.feel.lag_fit) over the longest uninterrupted tracking run
    (each re-engagement anchors the mapping anew, so one rigid fit holds only within a run)."""
    from .feel import lag_fit
    from .types import Sample
    from .pipeline import Status

    best, start = (0, 0), None
    for i, r in enumerate([*rows, None]):
        on = r is not None and r[3] == Status.TRACKING
        if on and start is None:
            start = i
        elif not on and start is not None:
            best, start = max(best, (start, i), key=lambda b: b[1] - b[0]), None
    t = np.array([rows[i][0] for i in range(*best)])
    if len(t) < 500:  # under a second of tracking: no meaningful fit
        return math.nan
    smp = [x for x in items if isinstance(x, Sample) and t[0] <= x.t <= t[-1]]
    try:
        fit = lag_fit(np.array([x.t for x in smp]), np.array([x.position for x in smp]), t,
                      np.array([rows[i][1] for i in range(*best)]), max_lag=0.2)
    except ValueError:
        return math.nan
    return 1e3 * fit.lag


def run_arm_demo(out_dir: str = "demo-out", robot: str = "xarm7", render: bool = True,
                 trace: str | None = None, filter_name: str = "default", video: str | None = None) -> ArmDemoSummary:
    """The embedded default: bundled stream through the whole pipeline into headless MuJoCo
    (``video``: also an MP4 of the scene, see :mod:`teledex_rt.video`)."""
    import hashlib
    import json

    from .config import ControllerConfig
    from .filter import FilterConfig
    from .link.synth import bundled_trace
    from .link.trace import read_trace
    from .loop import replay
    from .pipeline import Pipeline, Status
    from .sim import sim_robot

    os.makedirs(out_dir, exist_ok=True)
    cfg = ControllerConfig.load(robot)
    pipe = Pipeline(cfg, FilterConfig.load(filter_name))
    sim = sim_robot(cfg, pipe.dt)
    items = list(read_trace(trace or bundled_trace(), events=True))
    digest = hashlib.sha256()
    rows = []
    hand_times: list[float] = []
    from .hand.retarget import RetargetStatus

    if pipe.hand is not None:  # time the retargeter on the detections it solves
        step = pipe.hand.step

        def timed_step(*a, **k):
            res = step(*a, **k)
            if res.status == RetargetStatus.OK:
                hand_times.append(res.compute_time)
            return res

        pipe.hand.step = timed_step
    frame = None
    t_render = 5.0 + items[0].t
    movie = None
    if video:
        from .video import SceneVideo

        movie = SceneVideo(video, sim)
    from .types import Sample

    samples = [x for x in items if isinstance(x, Sample)]
    phone = []  # (t, position, rotation): each raw phone sample mapped into the base frame, while tracking
    j = 0
    for tick in replay(items, pipe, robot=sim):
        while j < len(samples) and samples[j].t <= tick.t:  # the samples fed before this tick
            if tick.status == Status.TRACKING and pipe.mapping.anchor is not None:
                p_m, R_m = pipe.mapping.target(samples[j].position, samples[j].rotation)
                phone.append((samples[j].t, p_m, R_m))
            j += 1
        digest.update(json.dumps(tick.to_json(), separators=(",", ":")).encode())
        if tick.target_pos is not None:
            sim.set_target(tick.target_pos, tick.ee_quat)
        if movie is not None:
            movie.tick(tick.t)
        meas = sim.read_state().q[: len(tick.q)]
        rows.append((tick.t, tick.ee_pos, tick.target_pos, tick.status, tick.q, meas, tick.timings.total,
                     tick.hand_q, tick.ee_quat))
        if render and frame is None and tick.t >= t_render and tick.status == Status.TRACKING:
            frame = sim.render(width=640, height=480)
    if movie is not None:
        movie.close()
    s = _arm_summary(robot, rows, pipe, items, hand_times)
    s.digest = digest.hexdigest()[:16]
    ws = cfg.workspace
    s.files.append(_plot_arm(os.path.join(out_dir, "demo_arm.png"), rows, robot, s.lag_ms, phone, ws))
    if frame is not None:
        from PIL import Image

        path = os.path.join(out_dir, "demo_arm_scene.png")
        Image.fromarray(frame).save(path)
        s.files.append(path)
    sim.disconnect()
    return s


def _arm_summary(robot: str, rows: list, pipe, items: list, hand_times: list[float]) -> ArmDemoSummary:
    """The demo's figures from its ticks' rows (see run_arm_demo) and the pipeline's counters."""
    from .hand.retarget import RetargetStatus
    from .pipeline import Status

    s = ArmDemoSummary(robot=robot, ticks=len(rows), rate=pipe.rate)
    dt = pipe.dt
    for st in Status:
        s.status_time[st.value] = sum(dt for r in rows if r[3] == st)
    c = pipe.counters
    s.holds, s.jumps, s.gated, s.engagements, s.ik_fallbacks = dict(c.holds), c.jumps, c.gated, c.engagements, c.ik_fallbacks
    err = np.array([np.linalg.norm(r[1] - r[2]) for r in rows if r[2] is not None]) * 1e3
    if len(err):
        s.track_err_mm = (float(np.median(err)), float(np.percentile(err, 99)), float(err.max()))
    q = np.array([r[4] for r in rows])
    s.sim_err_rad = float(np.abs(np.array([r[5] for r in rows]) - q).max())
    m = pipe.model
    s.joint_margin_rad = float(min((q - m.lower).min(), (m.upper - q).min()))
    ee = np.array([r[1] for r in rows])
    ws = pipe.config.workspace
    s.workspace_margin_mm = float(min((ee - ws.min).min(), (ws.max - ee).min()) * 1e3)
    tt = np.array([r[6] for r in rows]) * 1e6
    s.tick_us = (float(np.median(tt)), float(np.percentile(tt, 99)))
    s.lag_ms = _added_lag_ms(rows, items)
    if pipe.hand is not None:
        hq = np.array([r[7] for r in rows])
        h = pipe.hand
        s.hand = {
            "name": h.config.name, "joints": h.n,
            "detections": int(h.counts[RetargetStatus.OK]),
            "limit_violations": int(((hq < h.lower - 1e-12) | (hq > h.upper + 1e-12)).sum()),
            "max_step_rad": float(np.abs(np.diff(hq, axis=0)).max()),
            "min_pinch_mm": float(min(h.pinch_distances(q)[0] for q in hq[:: 25]) * 1e3),
            "retarget_us": (float(np.median(hand_times) * 1e6), float(np.percentile(hand_times, 99) * 1e6))
            if hand_times else (0.0, 0.0),
        }
    return s


def _plot_arm(path: str, rows: list, robot: str, lag_ms: float = math.nan, phone: list = (), workspace=None) -> str:
    """Position (x, y, z), orientation and error panels (and the fingers in dexterous mode): the raw phone
    path mapped into the base frame (dots: what the operator did, tremor, noise and the relocalisation jump
    included), the reference the IK tracked, the EE; the workspace walls near the path; hold and idle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pinocchio as pin

    t = np.array([r[0] for r in rows])
    ee = np.array([r[1] for r in rows])
    ref = np.array([r[2] if r[2] is not None else np.full(3, np.nan) for r in rows])
    status = [r[3].value for r in rows]
    tracking = np.array([s == "tracking" for s in status])
    hand = rows[0][7] is not None
    n_ax = 5 + hand
    fig, axes = plt.subplots(n_ax, 1, figsize=(9, 2.0 * n_ax + 0.5), sharex=True,
                             gridspec_kw={"height_ratios": [1.3, 1.3, 1.3, 1.0, 0.9] + [1.0] * hand})
    pt = np.array([x[0] for x in phone]) if len(phone) else np.zeros(0)
    pp = np.array([x[1] for x in phone]) if len(phone) else np.zeros((0, 3))

    def spans(ax):
        ymin, ymax = ax.get_ylim()
        for name, color in (("hold", "C3"), ("idle", "0.5")):
            ax.fill_between(t, ymin, ymax, where=[s == name for s in status], color=color, alpha=0.15, lw=0,
                            label=name)
        ax.set_ylim(ymin, ymax)
        ax.grid(alpha=0.3)

    for k, ax in enumerate(axes[:3]):
        ax.plot(pt, pp[:, k], ".", color="0.35", ms=1.6, label="phone, mapped (raw samples)")
        ax.plot(t, ref[:, k], color="C1", lw=2.5, alpha=0.6, label="reference (filter + mapping + ruckig)")
        ax.plot(t, ee[:, k], color="C0", lw=1.0, label="EE (IK command)")
        lo, hi = ax.get_ylim()
        if workspace is not None:
            for wall, name in ((workspace.min[k], "min"), (workspace.max[k], "max")):
                if lo - 0.3 * (hi - lo) <= wall <= hi + 0.3 * (hi - lo):  # a wall near the path: drawn
                    ax.axhline(wall, color="k", ls="--", lw=0.9, label="workspace wall")
        spans(ax)
        ax.set_ylabel(f"{'xyz'[k]} [m]")
    # orientation: rotation from the EE's at the first tracking tick, base frame (rotation vector) [deg]
    k0 = int(np.argmax(tracking)) if tracking.any() else 0
    R0 = pin.Quaternion(*rows[k0][8]).toRotationMatrix() if len(rows[k0]) > 8 else np.eye(3)

    def rv(R):
        return np.degrees(pin.log3(R @ R0.T))

    ee_rv = np.array([rv(pin.Quaternion(*r[8]).toRotationMatrix()) for r in rows])
    ax = axes[3]
    if len(phone):
        ph_rv = np.array([rv(x[2]) for x in phone])
        for c in range(3):
            ax.plot(pt, ph_rv[:, c], ".", color=f"C{c + 2}", ms=1.2, alpha=0.5)
    for c in range(3):
        ax.plot(t, np.where(tracking | (np.arange(len(t)) >= k0), ee_rv[:, c], np.nan), color=f"C{c + 2}", lw=1.0,
                label=f"EE {'xyz'[c]}")
    spans(ax)
    ax.set_ylabel("rotation [deg]")
    ax.legend(loc="upper right", fontsize=7, ncol=6, title="EE (lines) and phone (dots), from the EE at engagement",
              title_fontsize=7)
    # errors while tracking
    ax = axes[4]
    err_ref = np.where(tracking, np.linalg.norm(ee - ref, axis=1), np.nan) * 1e3
    ax.plot(t, err_ref, color="C0", lw=0.9, label="|EE - reference| (the IK's tracking)")
    if len(phone):
        ee_at = np.array([np.interp(pt, t, ee[:, c]) for c in range(3)]).T
        e_ph = np.linalg.norm(ee_at - pp, axis=1) * 1e3
        ax.plot(pt, e_ph, ".", color="0.35", ms=1.6, label="|EE - phone| (tremor and noise removed, lag)")
        big = e_ph > 50.0
        if big.any():
            ax.plot(pt[big], e_ph[big], "x", color="C3", ms=6, label="phone samples gated (a jump: not followed)")
    ax.set_yscale("log")
    ax.set_ylim(1e-2, 500)
    spans(ax)
    ax.set_ylabel("error [mm]")
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    if hand:
        hq = np.array([r[7] for r in rows])
        for j, name in ((1, "index flex"), (5, "middle flex"), (13, "thumb")):
            axes[5].plot(t, hq[:, j], lw=1.0, label=f"joint {j} ({name})")
        axes[5].set_ylabel("finger [rad]")
        axes[5].grid(alpha=0.3)
        axes[5].legend(loc="upper right", fontsize=7, ncol=3)
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[1:3]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    axes[0].legend(handles, labels, loc="upper right", fontsize=7, ncol=3)
    lag = "" if not math.isfinite(lag_ms) else f"; added lag vs the phone {lag_ms:.1f} ms"
    axes[0].set_title(f"teledex-rt demo: bundled phone stream -> {robot} (base frame{lag})")
    axes[-1].set_xlabel("trace time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

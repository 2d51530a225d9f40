"""The recorder: a pipeline + robot tick loop that writes episodes, live or from a trace.

Every tick the recorder gets the tick's output and the phone frames and
connection events fed to the pipeline just before it, as trace lines (the
``teledex-rt serve --capture`` format). It logs all of them for the session
(so ``replay-episode`` can re-run the pipeline bit for bit), turns the phone's
inputs and the keyboard into episode actions, writes the open episode, and
sends the haptic pulses.

Live, :class:`RecordingLinkServer` taps the link exactly where ``--capture``
does (the same lines, the same arrival times) and :class:`RecordingFeed` hands
each sample to the control loop together with its lines, so the log says which
frames reached the pipeline before which tick.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np

from .. import __version__ as _version
from ..link.server import LinkConfig, LinkServer
from ..link.trace import TraceWriter, event_line, frame_line, line_items, line_text, read_trace_objects
from ..link.wire import MAX_NESTING, WireLimits, decode_json
from ..types import LinkEvent, Sample
from ..loop import LinkFeed
from ..pipeline import Pipeline, Tick
from .episodes import DemoFile, EpisodeLayout, RecordingError, TickRecord, sha256_file
from .haptics import Haptics
from .operator import KeyboardInput, OperatorActions
from .settings import RecordSettings

log = logging.getLogger(__name__)

Line = tuple  # (t [s], trace line JSON text)


# ------------------------------------------------------------------------------------------- trace lines
def parse_lines(lines: Sequence[Line], limits: WireLimits | None = None) -> list:
    """For each trace line, the pipeline item it gives (a Sample, a LinkEvent) or None (dropped frame).

    The same parser and the same connection numbering as :func:`teledex_rt.read_trace`, so the items are
    the very samples the live link produced.
    """
    return list(line_items([decode_json(text, MAX_NESTING + 1) for _, text in lines], limits))


def read_trace_lines(path: str | os.PathLike) -> list[Line]:
    """Every line of a trace file as (t, JSON text) (:func:`~teledex_rt.link.trace.read_trace_objects`:
    the same checks as ``replay``; a cut-off last line is ignored)."""
    return [(obj["t"], line_text(obj)) for obj in read_trace_objects(path)]


# ------------------------------------------------------------------------------------------- live tap
#: dropped frames whose lines wait for the next accepted item (10 s of the app's 60 Hz)
MAX_PENDING_FRAMES = 600


class RecordingFeed(LinkFeed):
    """A :class:`LinkFeed` that also keeps, with each sample or event, its trace lines.

    It is both the link's capture (``frame``/``event``/``close``, called on the link thread where the
    capture is) and a listener. Dropped frames' lines ride with the next accepted item; at most
    :data:`MAX_PENDING_FRAMES` of them (the latest) wait for one, so a client sending only frames the link
    drops cannot grow the recorder's memory or file without bound (the ``--capture`` trace keeps them all;
    :attr:`omitted` counts the ones left out). Events are always kept.
    """

    def __init__(self, capture: str | os.PathLike | None = None):
        super().__init__(maxlen=1 << 20)
        self._pending: list[Line] = []
        self._pending_frames = 0
        self.omitted = 0  #: dropped frames' lines left out of the recording (kept in the capture)
        self._writer = TraceWriter(capture) if capture else None
        self.lines: list[Line] = []  #: lines of the items applied before this tick (control thread)
        self.items: list = []  #: the samples and events applied before this tick

    # capture interface (link thread)
    def frame(self, t: float, text, message) -> None:
        self._pend_frame(t, frame_line(t, text, message))
        if self._writer is not None:
            self._writer.frame(t, text, message)

    def _pend_frame(self, t: float, obj: dict) -> None:
        """A frame's line waits for the next accepted item; past MAX_PENDING_FRAMES the oldest frame
        line goes (events stay)."""
        self._pending.append((t, line_text(obj)))
        self._pending_frames += 1
        if self._pending_frames > MAX_PENDING_FRAMES:
            self._prune()

    def _prune(self) -> None:
        """The oldest frame line goes (events stay)."""
        for k, (_, line) in enumerate(self._pending):
            if not line.split(",", 1)[1].startswith('"event"'):  # {"t":..,"event": : an event's line
                del self._pending[k]
                break
        self._pending_frames -= 1
        self.omitted += 1

    def skipped(self, t: float, reason: str) -> None:
        """A frame the link dropped unread (a flood): its line, as the capture writes it."""
        self._pend_frame(t, {"t": t, "skipped": reason})
        if self._writer is not None:
            self._writer.skipped(t, reason)

    def event(self, t: float, kind: str, peer: str, code: int | None = None) -> None:
        self._pending.append((t, line_text(event_line(t, kind, peer, code))))
        if self._writer is not None:
            self._writer.event(t, kind, peer, code)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    # listener (link thread)
    def _pair(self, item) -> None:
        lines, self._pending = self._pending, []
        self._pending_frames = 0
        self._put((lines, item))

    def on_sample(self, sample: Sample) -> None:
        self._pair(sample)

    def on_connect(self, peer: str, conn: int) -> None:
        t = self._pending[-1][0] if self._pending else 0.0
        self._pair(LinkEvent(t, "connect", peer, conn))

    def on_disconnect(self, peer: str, conn: int, code: int | None) -> None:
        t = self._pending[-1][0] if self._pending else 0.0
        self._pair(LinkEvent(t, "disconnect", peer, conn, code))

    # control thread
    def drain(self) -> list:
        """The items that arrived since the last drain; they (and their lines) are also kept in
        :attr:`items` / :attr:`lines` until the loop's next tick has been handled (:meth:`ticked`)."""
        pairs = super().drain()
        items = [item for _, item in pairs]
        self.lines.extend(ln for lines, _ in pairs for ln in lines)
        self.items.extend(items)
        return items

    def ticked(self) -> None:
        self.lines = []
        self.items = []


class RecordingLinkServer(LinkServer):
    """A :class:`LinkServer` that taps every frame and event into a :class:`RecordingFeed` (also a listener).

    Pass ``capture`` to the feed, not to ``LinkConfig`` (which must have ``capture=None``).
    """

    def __init__(self, config: LinkConfig, feed: RecordingFeed):
        if config.capture is not None:
            raise RecordingError("RecordingLinkServer: give the capture path to RecordingFeed(capture=...)")
        super().__init__(config)
        self.add_tap(feed)  # every frame and event, with the arrival time the capture file would record
        self.add_listener(feed)
        self.feed = feed

    def stop(self, timeout: float = 3.0) -> None:
        super().stop(timeout)
        self.feed.close()


# ------------------------------------------------------------------------------------------- recorder
def filter_file(name_or_path: str) -> str:
    """The .toml path of a filter preset name or path (as :meth:`FilterConfig.load` resolves it)."""
    from ..filter import FILTERS_DIR

    s = str(name_or_path)
    return os.path.abspath(s) if s.endswith(".toml") else str(FILTERS_DIR / f"{s}.toml")


def env_args(pipeline: Pipeline, filter_name: str = "default", driver: str = "sim", q_start=None) -> dict:
    """What ``data.attrs["env_args"]`` holds: robot, controller and filter files with sha256, rate, version,
    the driver ("sim": MuJoCo, "franka": a real or protocol-simulated arm) and the joints the pipeline
    started from [rad] (None: the controller's home)."""
    cfg = pipeline.config
    fpath = filter_file(filter_name)
    return {
        "env_name": f"teledex-rt/{cfg.name}", "type": "teledex-rt",
        "env_kwargs": {
            "robot": cfg.name, "controller_file": cfg.path, "controller_sha256": sha256_file(cfg.path),
            "filter": str(filter_name), "filter_file": fpath, "filter_sha256": sha256_file(fpath),
            "rate": pipeline.rate, "joints": list(cfg.model.joints),
            "hand_joints": list(pipeline.hand.joint_names) if pipeline.hand is not None else [],
            "teledex_rt_version": _version, "driver": driver,
            "q_start": None if q_start is None else [float(v) for v in q_start],
        },
    }


@dataclass
class RecorderSummary:
    """What a recording did."""

    ticks: int = 0
    kept: list = field(default_factory=list)  #: (demo number, samples)
    discarded: int = 0
    buzzes: dict = field(default_factory=dict)
    error: str = ""

    def text(self) -> str:
        kept = ", ".join(f"demo_{i} ({n} samples)" for i, n in self.kept) or "none"
        s = f"{self.ticks} ticks; episodes kept: {kept}; discarded: {self.discarded}; haptics: {self.buzzes or 'none'}"
        return s + (f"; ERROR: {self.error}" if self.error else "")


class Recorder:
    """Records episodes from the ticks of a pipeline driving a robot.

    Args:
        pipeline: The pipeline (fresh).
        robot: Its connected robot (a :class:`MujocoRobot` gives ``states`` and cameras).
        demo: The open :class:`DemoFile` (None: nothing written, actions and haptics only).
        settings: The recording settings.
        task: Task text stored in each episode's ``task`` attribute.
        vibrate: ``vibrate(duration, intensity, sharpness)`` (the link's), or None.
        cameras: A :class:`CameraRig` or None.
        keyboard: A :class:`KeyboardInput` or None.
        script: Scheduled actions ``[(t [s], action)]`` (offline recording, tests).
        notify: Called with one line per episode event (default: the log).
    """

    def __init__(self, pipeline: Pipeline, robot, demo: DemoFile | None, settings: RecordSettings, task: str = "",
                 vibrate: Callable | None = None, cameras=None, keyboard: KeyboardInput | None = None,
                 script: Sequence[tuple[float, str]] = (), notify: Callable[[str], None] | None = None):
        self.notify = notify or log.info
        self.pipeline, self.robot, self.demo, self.settings, self.task = pipeline, robot, demo, settings, task
        self.cameras = cameras
        self.keyboard = keyboard
        self.script = collections.deque(sorted(script))
        self.actions = OperatorActions(settings.buttons)
        self.haptics = Haptics(settings.haptics, pipeline.config.workspace, pipeline.model.lower,
                               pipeline.model.upper, vibrate)
        self.summary = RecorderSummary()
        self.quit = threading.Event()
        self._next_image = -np.inf
        self._episode_t0 = -np.inf
        self._images = 0
        self._failed = False

    @property
    def recording(self) -> bool:
        return self.demo is not None and self.demo.episode is not None

    def _state(self) -> np.ndarray | None:
        """The robot's simulator state (MuJoCo qpos | qvel) through the Robot interface; None on a real arm."""
        return self.robot.sim_state() if self.robot.sim_state_size else None

    def _act(self, t: float, action: str) -> None:
        if self.demo is None or self._failed:
            return
        if action == "quit":
            self.quit.set()
            return
        if action == "start_stop":
            action = "stop" if self.recording else "start"
        if action == "start" and not self.recording:
            self.demo.begin({"task": self.task, "model_file": self.pipeline.config.path,
                             "robot": self.pipeline.config.name, "tick_start": self.demo.session.n_ticks - 1,
                             "t_start": t})
            self._next_image = -np.inf
            self._episode_t0 = t
            self._images = 0
            self.haptics.episode(t, "start")
            self.notify(f"episode demo_{self.demo.episode.index} started at t={t:.3f} s")
        elif action == "stop" and self.recording:
            n = self.demo.episode.num_samples
            extra = {}
            if self.cameras is not None:
                span = t - self._episode_t0
                achieved = self._images / span if span > 0 else 0.0
                extra["camera_rate_achieved"] = achieved
                want = self.settings.cameras.rate
                if span > 2.0 / want and achieved < 0.8 * want:
                    self.notify(f"warning: cameras at {achieved:.1f} Hz of the {want:g} Hz asked: rendering cannot "
                                "keep up (lower [cameras] rate, width or height); the control loop was not slowed")
            i = self.demo.keep(extra)
            self.summary.kept.append((i, n))
            self.haptics.episode(t, "stop")
            self.notify(f"episode demo_{i} kept: {n} samples")
        elif action == "discard" and self.recording:
            self.demo.discard()
            self.summary.discarded += 1
            self.haptics.episode(t, "discard")
            self.notify("episode discarded")

    def on_tick(self, tick: Tick, lines: Sequence[Line], items: Iterable = ()) -> None:
        """Record one tick; ``lines`` were fed to the pipeline before it, ``items`` are their samples/events."""
        self.summary.ticks += 1
        try:
            self._on_tick(tick, lines, items)
        except RecordingError as exc:  # the robot keeps running safely; no more recording
            if not self._failed:
                log.error("%s", exc)
                self.summary.error = str(exc)
                self._failed = True
                self.quit.set()

    def _on_tick(self, tick: Tick, lines: Sequence[Line], items: Iterable) -> None:
        demo = self.demo
        if demo is not None and not self._failed:
            demo.session.add_tick(tick.t, lines)
        acts: list[str] = []
        for it in items:
            if isinstance(it, Sample):
                acts += self.actions.on_sample(it)
        while self.script and self.script[0][0] <= tick.t:
            acts.append(self.script.popleft()[1])
        if self.keyboard is not None:
            acts += self.keyboard.drain()
        if self.recording:
            for tl, text in lines:
                demo.episode.add_phone(tl, text)
        for a in acts:  # a started episode begins with this tick (and holds the frame that started it)
            was = self.recording
            self._act(tick.t, a)
            if self.recording and not was:
                for tl, text in lines:
                    demo.episode.add_phone(tl, text)
        self.haptics.on_tick(tick)
        if not self.recording:
            if demo is not None and not self._failed and demo.session.n_ticks % 500 == 0:
                demo.session.flush()
            return
        ep = demo.episode
        st = self.robot.read_state()
        q_cmd, _ = tick.robot_command()
        n = self.pipeline.model.n
        ep.add_tick(TickRecord(t=tick.t, joint_pos=np.asarray(st.q[:n]), joint_vel=np.asarray(st.dq[:n]),
                               ee_pos=tick.ee_pos, ee_quat=tick.ee_quat, target_pos=tick.target_pos,
                               status=tick.status.value, action=np.array(q_cmd), state=self._state(),
                               hand_q=tick.hand_q))
        if self.cameras is not None and tick.t >= self._next_image:
            self._next_image = tick.t + 1.0 / self.settings.cameras.rate if np.isfinite(self._next_image) \
                else tick.t + 1.0 / self.settings.cameras.rate
            if hasattr(self.cameras, "request"):  # live: rendered off the control thread, collected below
                self.cameras.request(tick.t)
            else:  # offline: in step, so the recording is the same on every run
                for name, img in self.cameras.render_all().items():
                    ep.add_image(name, tick.t, img)
                self._images += 1
        if hasattr(self.cameras, "collect"):
            for t_img, images in self.cameras.collect():
                if t_img >= self._episode_t0:  # not a frame of the state before this episode began
                    for name, img in images.items():
                        ep.add_image(name, t_img, img)
                    self._images += 1
        if ep.due(tick.t):
            demo.session.flush()
            ep.flush(tick.t)

    def finish(self) -> RecorderSummary:
        """Close the file (an open episode is kept as incomplete) and return the summary."""
        self.summary.buzzes = dict(collections.Counter(b.kind for b in self.haptics.sent))
        if self.demo is not None:
            self.demo.close()
        if self.cameras is not None:
            self.cameras.close()
        return self.summary


def layout_for(pipeline: Pipeline, robot, settings: RecordSettings) -> EpisodeLayout:
    m = len(pipeline.hand.joint_names) if pipeline.hand is not None else 0
    cams = tuple((c, settings.cameras.height, settings.cameras.width) for c in settings.cameras.names)
    size = int(robot.sim_state_size)  # the states' width: nq + nv (stored as nq = size, nv = 0)
    return EpisodeLayout(n=pipeline.model.n, m=m, nq=size, nv=0, cameras=cams)


def run_offline(lines: Sequence[Line], pipeline: Pipeline, robot, recorder: Recorder, tail: float = 1.0,
                on_tick: Callable[[Tick], None] | None = None) -> Iterator[Tick]:
    """Tick ``pipeline`` on trace time over trace ``lines`` (the schedule of :func:`teledex_rt.loop.replay`),
    commanding ``robot`` and recording every tick."""
    items = parse_lines(lines)
    fed = [i for i, it in enumerate(items) if it is not None]
    if not fed:
        return
    dt = pipeline.dt
    t0, t_end = items[fed[0]].t, items[fed[-1]].t + tail
    clocked = getattr(robot, "clocked", False)  # a real arm: each tick waits for its cycle (real time)
    i, k = 0, 0
    stopping = False
    while not recorder.quit.is_set():
        t = t0 + k * dt
        if t > t_end and not stopping:
            if not clocked:
                break
            stopping = True  # a real arm ends at rest: brake first
            pipeline.halt("stopping")
        if clocked:
            robot.wait_cycle()
            fault = robot.health().fault
            if fault:
                recorder.summary.error = f"robot: {fault}"
                log.error("%s: recording stopped", recorder.summary.error)
                break
        start = i
        while i < len(lines) and lines[i][0] <= t:
            i += 1
        pipeline.feed_many(items[start:i])
        tick = pipeline.tick(t)
        robot.send_command(*tick.robot_command())
        if tick.target_pos is not None and hasattr(robot, "set_target"):
            robot.set_target(tick.target_pos, tick.ee_quat)  # the marker only: no effect on the physics
        recorder.on_tick(tick, lines[start:i], [x for x in items[start:i] if x is not None])
        if on_tick is not None:
            on_tick(tick)
        yield tick
        k += 1
        if stopping and (not tick.dq.any() or t > t_end + 3.0):
            break

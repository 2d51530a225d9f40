"""The fixed-rate control loop. It takes a clock: the wall clock live, trace time in replay.

Replay feeds a trace's samples and events to the pipeline in order, each before
the first tick at or after its arrival time, and ticks at exactly
``t0 + k / rate``: the output is a function of the trace and the configs only,
so two replays are bit-identical.

Live, :class:`ControlLoop` sleeps to absolute deadlines (``time.sleep`` to
within ``spin`` of the deadline, then a short busy-wait) and counts deadline
misses; samples arrive from the link thread through a bounded queue. The
sample-rate work (the filter update, the mapping, the new trajectory target) is
done in the period's slack, as samples arrive, never between a deadline and
the command it owes: a tick computes and sends its command, then the loop waits
for the next deadline, filtering each sample the moment it arrives, until
``guard`` before that deadline, and gives the trajectory the latest target then, or, when the
phone's frame is late, the filter's prediction to the deadline (a sample arriving later is applied
right after the next command). A tick's time is its deadline (what the slack prepared for; a late
tick is at most ten periods behind, then the missed deadlines are skipped). Replay
applies every sample before the first tick at or after its arrival, the same
way (filtered one by one, the latest target, or a late frame's prediction, given once before each
tick).

A robot that sets the clock (``robot.clocked``: a Franka's 1 kHz) replaces the
sleep: each period ends in ``robot.wait_cycle()``, which returns at the robot's
next cycle with its measured state, and the command follows at once. The
pipeline starts from that measured state. A fault the robot reports halts the
pipeline (hold, the reason shown) until the operator presses the enable input
again, which runs the robot's recovery; a robot that is gone ends the run
(:class:`~teledex_rt.robot.base.RobotError`). Stopping (Ctrl-C, ``duration``)
brakes to rest first, then returns.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np

from .link.server import LinkListener
from .types import LinkEvent, Sample
from .pipeline import Pipeline, Tick

log = logging.getLogger(__name__)


def replay(items: Iterable[Sample | LinkEvent], pipeline: Pipeline, robot=None, tail: float = 1.0,
           on_tick: Callable[[Tick], None] | None = None) -> Iterator[Tick]:
    """Run ``pipeline`` on trace time over ``items`` (from ``read_trace(path, events=True)``).

    Args:
        items: Samples and link events in arrival order.
        pipeline: A freshly reset pipeline.
        robot: Optional :class:`teledex_rt.robot.Robot` commanded each tick.
        tail: Seconds [s] ticked after the last item (to show the robot coming to rest).

    Yields:
        One :class:`Tick` per control period.
    """
    items = list(items)
    if not items:
        return
    dt = pipeline.dt
    t0 = items[0].t
    t_end = items[-1].t + tail
    i = 0
    k = 0
    while True:
        t = t0 + k * dt
        if t > t_end:
            break
        j = i
        while j < len(items) and items[j].t <= t:
            j += 1
        if j > i:
            pipeline.feed_many(items[i:j])
            i = j
        pipeline.flush_target(t)  # the tick's missed-frame rule before it, as the live loop does in its slack
        tick = pipeline.tick(t)
        if robot is not None:
            robot.send_command(*tick.robot_command())
        if on_tick is not None:
            on_tick(tick)
        yield tick
        k += 1


class LinkFeed(LinkListener):
    """Moves samples and events from the link thread to the control loop (bounded, in order)."""

    def __init__(self, maxlen: int = 256):
        self._q: collections.deque = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self._ready = threading.Event()  # set while items are waiting
        self.overflow = 0

    def _put(self, item) -> None:
        with self._lock:
            if len(self._q) == self._q.maxlen:
                self.overflow += 1  # the oldest is dropped: the loop stalled for a long time
            self._q.append(item)
            self._ready.set()

    def wait(self, timeout: float) -> bool:
        """Block until an item is waiting or ``timeout`` [s] has passed; True when one is."""
        return self._ready.wait(timeout)

    def ticked(self) -> None:
        """Called by the loop after each tick (a feed that keeps per-tick state resets it here)."""

    def on_sample(self, sample: Sample) -> None:
        self._put(sample)

    def on_connect(self, peer: str, conn: int) -> None:
        self._put(LinkEvent(0.0, "connect", peer, conn))

    def on_disconnect(self, peer: str, conn: int, code: int | None) -> None:
        self._put(LinkEvent(0.0, "disconnect", peer, conn, code))

    def drain(self) -> list:
        with self._lock:
            items = list(self._q)
            self._q.clear()
            self._ready.clear()
        return items


class TraceFeed(LinkFeed):
    """A recorded trace played in real time as if it came from the link: each item is put at its
    trace time (shifted to start at :meth:`start`) on ``clock``, with its time re-stamped on it."""

    def __init__(self, items: Iterable[Sample | LinkEvent], clock: Callable[[], float], maxlen: int = 256):
        super().__init__(maxlen)
        self.items = list(items)
        self.clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.done = threading.Event()  #: set once the last item was put
        self.end_time: float | None = None  #: clock time of the last item [s], once known

    def start(self) -> None:
        self._thread = threading.Thread(target=self._play, name="trace-feed", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    def _play(self) -> None:
        if not self.items:
            self.done.set()
            return
        offset = self.clock() - self.items[0].t
        self.end_time = self.items[-1].t + offset
        for it in self.items:
            at = it.t + offset
            while not self._stop.is_set():
                left = at - self.clock()
                if left <= 0:
                    break
                self._stop.wait(min(left, 0.05))
            if self._stop.is_set():
                return
            self._put(dataclasses.replace(it, t=at))
        self.done.set()


@dataclass
class LoopStats:
    """Period statistics of a live run.

    Attributes:
        ticks: Commands sent. misses: periods longer than 1.5 control periods (and, on a clocked
        robot, the robot's cycles that got no command). periods: wall-clock periods [s].
        lost_cycles: Robot cycles without a command (clocked robots). limited: commands the driver
        rate-limited. faults: faults the robot reported; recoveries: faults cleared.
    """

    ticks: int = 0
    misses: int = 0
    periods: list | None = None
    lost_cycles: int = 0
    limited: int = 0
    faults: int = 0
    recoveries: int = 0

    def summary(self) -> dict:
        p = np.array(self.periods or [0.0])
        return {"ticks": self.ticks, "misses": self.misses,
                "period_median_s": float(np.median(p)), "period_p99_s": float(np.percentile(p, 99)),
                "period_max_s": float(p.max()), "lost_cycles": self.lost_cycles, "limited": self.limited,
                "faults": self.faults, "recoveries": self.recoveries}


class ControlLoop:
    """Runs a pipeline live at its rate against the link and a robot.

    Args:
        pipeline: The pipeline.
        feed: The :class:`LinkFeed` registered on the link.
        robot: The robot to command.
        clock: Seconds, monotonic; must be the link's clock (sample times are on it).
        spin: Busy-wait this long before each deadline [s] (sleep granularity).
        guard: No sample is applied later than this before a deadline [s]: the sample-rate work
            (filter update, mapping, new target; up to a few hundred us) never delays a command.
    """

    def __init__(self, pipeline: Pipeline, feed: LinkFeed, robot, clock: Callable[[], float],
                 spin: float = 0.0002, guard: float = 0.0005, stop_timeout: float = 3.0,
                 start_from_measured: bool = True):
        self.pipeline, self.feed, self.robot, self.clock, self.spin = pipeline, feed, robot, clock, spin
        self.guard = guard
        self.stop_timeout = stop_timeout  #: [s] braking to rest on stop, at most
        #: a clocked robot: reset the pipeline at the joints measured when control starts (False: the
        #: caller did, from the state read at connect, and recorded it)
        self.start_from_measured = start_from_measured
        self.stats = LoopStats(periods=[])
        self.stop_event = threading.Event()
        self.state = None  #: the robot's last measured state (clocked robots; others when ``measure``)
        self.measure = False  #: read the state after each command of an unclocked robot (``run --out``)
        self.command = None  #: the last command sent (what the robot got)

    def run(self, duration: float | None = None, on_tick: Callable[[Tick], None] | None = None) -> LoopStats:
        """Run until ``stop_event`` or ``duration`` [s]; a real robot (``robot.real``) brakes to rest first,
        its state is read and its faults watched every tick.

        While it runs, Python's thread switch interval is at most half a control period (5 ms by
        default): a loop busy for whole periods (a slow machine, a 1 kHz robot) otherwise holds the GIL
        for 5 ms at a time, and the link's thread, which gives it up at every read and write, gets it
        back once per 5 ms: a frame then takes tens of ms to arrive and the stream goes stale while the
        phone streams (measured: gaps of 0.3-0.5 s with the FR3 at 1 kHz on a slow machine, none at
        0.5 ms)."""
        interval = sys.getswitchinterval()
        sys.setswitchinterval(min(interval, max(1e-4, 0.5 * self.pipeline.dt)))
        try:
            return self._run(duration, on_tick)
        finally:
            sys.setswitchinterval(interval)

    def _run(self, duration: float | None, on_tick: Callable[[Tick], None] | None) -> LoopStats:
        self._stop_at = None
        self._faulted = False
        self._presses = 0
        if getattr(self.robot, "clocked", False):
            return self._run_clocked(duration, on_tick)
        real = getattr(self.robot, "real", False)
        dt = self.pipeline.dt
        start = self.clock()
        k = 0
        last = None
        while real or not self.stop_event.is_set():
            deadline = start + k * dt
            if not real and duration is not None and deadline - start > duration:
                break
            # the slack: each sample applied as it arrives, until the guard before the deadline
            self._apply(deadline - self.guard)
            # one plan per period, for the latest sample or a missed frame's prediction, still in the slack
            self.pipeline.flush_target(deadline)
            now = self.clock()
            if deadline - now > self.spin:
                time.sleep(deadline - now - self.spin)
            while self.clock() < deadline:
                pass
            now = self.clock()
            if last is not None:
                self.stats.periods.append(now - last)
                if now - last > 1.5 * dt:
                    self.stats.misses += 1
            last = now
            tick = self.pipeline.tick(deadline)  # the tick's time is its deadline: what the slack prepared
            self.command = self.robot.send_command(*tick.robot_command())
            if self.measure or real:
                self.state = self.robot.read_state()
            if on_tick is not None:
                on_tick(tick)
            self.feed.ticked()
            self.stats.ticks += 1
            k += 1
            if real and self._supervise(tick, self.clock(), start, duration):
                break
            if now - deadline > 10 * dt:  # far behind: skip the missed deadlines instead of bursting
                k = int((now - start) / dt) + 1
        return self.stats

    def _supervise(self, tick: Tick, now: float, start: float, duration: float | None) -> bool:
        """A real robot's faults (halt; a fresh press of the enable input recovers) and the stop
        (brake to rest first). True when the loop is done."""
        pipe, robot, stats = self.pipeline, self.robot, self.stats
        if self._stop_at is not None and (not tick.dq.any() or now - self._stop_at > self.stop_timeout):
            return True
        h = robot.health()
        if h.fault and not self._faulted:
            self._faulted = True
            stats.faults += 1
            self._presses = pipe.counters.enable_presses
            pipe.halt(f"robot: {h.fault}")
            log.error("robot fault: %s; release the enable input and press it once to recover", h.fault)
        elif (self._faulted and h.recoverable and pipe.counters.enable_presses > self._presses
              and self._stop_at is None):
            self._presses = pipe.counters.enable_presses
            try:
                robot.recover()
            except Exception as exc:  # the robot refused: stay halted, the next press tries again
                log.error("%s", exc)
            else:
                self._faulted = False
                stats.recoveries += 1
                pipe.resume(robot.read_state().q)
                log.info("robot recovered; press the enable input again to move")
        if self._stop_at is None and (self.stop_event.is_set() or (duration is not None and now - start > duration)):
            self._stop_at = now
            pipe.halt("stopping")
        return False

    def _apply(self, until: float) -> None:
        """Apply samples as they arrive until ``until`` (clock time). What has arrived already is
        applied even when no time is left: a loop that runs late (a loaded machine, a slow driver)
        must not starve the pipeline of samples, or it holds for want of a phone that is there."""
        items = self.feed.drain()
        if items:
            self.pipeline.feed_many(items, flush=False)
        while True:
            left = until - self.clock()
            if left <= 0.0 or not self.feed.wait(left):
                break
            self.pipeline.feed_many(self.feed.drain(), flush=False)

    def _slack(self, until: float) -> None:
        """Apply samples as they arrive until ``until`` (clock time), then plan once."""
        self._apply(until)
        self.pipeline.flush_target()

    def _run_clocked(self, duration: float | None, on_tick: Callable[[Tick], None] | None) -> LoopStats:
        from .errors import ConfigError

        pipe, robot, stats = self.pipeline, self.robot, self.stats
        dt = pipe.dt
        if robot.rate is not None and abs(robot.rate - pipe.rate) > 1e-9:
            raise ConfigError("rate", pipe.rate, f"{robot.rate:g} Hz, the rate {type(robot).__name__} requires "
                                                 "(set rate in the controller file or --rate)")
        st = robot.wait_cycle()  # control starts here, from the measured joints
        if self.start_from_measured:
            pipe.reset(st.q)
        start = last = self.clock()
        while True:
            tick = pipe.tick(self.clock())
            self.command = robot.send_command(*tick.robot_command())
            self.state = st
            if self.command.limited:
                stats.limited += 1
            if on_tick is not None:
                on_tick(tick)
            self.feed.ticked()
            stats.ticks += 1
            if self._supervise(tick, self.clock(), start, duration):
                break
            self._slack(last + dt - self.guard)
            st = robot.wait_cycle()
            now = self.clock()
            stats.periods.append(now - last)
            stats.lost_cycles += st.cycles - 1
            if now - last > 1.5 * dt or st.cycles > 1:
                stats.misses += 1
            last = now
        return stats


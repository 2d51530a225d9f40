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
``guard`` before that deadline, and gives the trajectory the latest target then
(a sample arriving later is applied right after the next command). Replay
applies every sample before the first tick at or after its arrival, the same
way (filtered one by one, the latest target given once per tick).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np

from .link.server import LinkListener
from .link.trace import LinkEvent
from .link.wire import Sample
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


@dataclass
class LoopStats:
    """Period statistics of a live run."""

    ticks: int = 0
    misses: int = 0
    periods: list | None = None

    def summary(self) -> dict:
        p = np.array(self.periods or [0.0])
        return {"ticks": self.ticks, "misses": self.misses,
                "period_median_s": float(np.median(p)), "period_p99_s": float(np.percentile(p, 99)),
                "period_max_s": float(p.max())}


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
                 spin: float = 0.0002, guard: float = 0.0005):
        self.pipeline, self.feed, self.robot, self.clock, self.spin = pipeline, feed, robot, clock, spin
        self.guard = guard
        self.stats = LoopStats(periods=[])
        self.stop_event = threading.Event()

    def run(self, duration: float | None = None, on_tick: Callable[[Tick], None] | None = None) -> LoopStats:
        dt = self.pipeline.dt
        start = self.clock()
        k = 0
        last = None
        while not self.stop_event.is_set():
            deadline = start + k * dt
            if duration is not None and deadline - start > duration:
                break
            # the slack: each sample applied as it arrives, until the guard before the deadline
            while True:
                left = deadline - self.guard - self.clock()
                if left <= 0.0 or not self.feed.wait(left):
                    break
                self.pipeline.feed_many(self.feed.drain(), flush=False)
            self.pipeline.flush_target()  # one plan per period, for the latest sample, still in the slack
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
            tick = self.pipeline.tick(now)
            self.robot.send_command(*tick.robot_command())
            if on_tick is not None:
                on_tick(tick)
            self.feed.ticked()
            self.stats.ticks += 1
            k += 1
            if now - deadline > 10 * dt:  # far behind: skip the missed deadlines instead of bursting
                k = int((now - start) / dt) + 1
        return self.stats

"""The live control loop on a loaded machine: a loop that runs late still follows the phone."""

import threading
import time

import numpy as np
from conftest import wait_until

from teledex_rt.config import ControllerConfig
from teledex_rt.link import Sample
from teledex_rt.loop import ControlLoop, LinkFeed
from teledex_rt.pipeline import Pipeline, Status
from teledex_rt.sim import sim_robot


def _sample(t, seq, p, button):
    return Sample(t=t, seq=seq, conn=1, rotation=np.eye(3), position=np.asarray(p, float), button=button)


def test_a_loop_that_is_always_late_still_applies_the_samples_and_follows():
    """The slack before each deadline is where samples are applied. With no slack at all (a guard longer
    than the period: what a loaded machine or a slow driver gives every period) the samples that have
    arrived are still applied once per period; the old loop applied none and held 'waiting for the phone'
    with the phone streaming (the FR3 tests on a slow machine)."""
    cfg = ControllerConfig.load("xarm7")
    pipe = Pipeline(cfg)
    robot = sim_robot(cfg, pipe.dt)
    feed = LinkFeed()
    loop = ControlLoop(pipe, feed, robot, clock=time.monotonic, guard=2.0 * pipe.dt)  # never any slack
    runner = threading.Thread(target=loop.run, daemon=True)
    runner.start()
    ee0 = None
    try:
        feed.on_connect("127.0.0.1:1", 1)
        seq = 0
        for _ in range(10):  # released first: engaging needs a press
            seq += 1
            feed.on_sample(_sample(time.monotonic(), seq, [0, 0, 0], False))
            time.sleep(1 / 60)
        t0 = time.monotonic()
        assert wait_until(lambda: pipe.counters.samples >= 10, timeout=5.0), pipe.counters.samples
        # pressed: 3 cm along the phone's x over 0.5 s, then held there
        while pipe.status != Status.TRACKING or time.monotonic() - t0 < 1.5:
            seq += 1
            s = min(1.0, (time.monotonic() - t0) / 0.5)
            feed.on_sample(_sample(time.monotonic(), seq, [0.03 * s, 0, 0], True))
            if ee0 is None and pipe.status == Status.TRACKING:
                ee0 = pipe.model.kinematics(pipe.q).position.copy()
            if time.monotonic() - t0 > 10.0:
                break
            time.sleep(1 / 60)
    finally:
        loop.stop_event.set()
        runner.join(5)
        robot.disconnect()
    assert ee0 is not None, f"never tracked: {pipe.status.value}, {pipe.reason}, samples {pipe.counters.samples}"
    moved = np.linalg.norm(pipe.model.kinematics(pipe.q).position - ee0)
    assert moved > 0.01, moved  # it followed the phone (a few cm), not held

"""The arm pipeline itself: samples -> filter -> mapping -> trajectory -> IK -> joint command.

:class:`Pipeline` is clock-free: samples and link events are fed in order
(:meth:`on_sample`, :meth:`on_event`) and :meth:`tick` is called at control
rate with the tick's time. Live, the loop passes each tick's deadline on the wall clock; in replay
it passes trace time, so a replayed trace gives bit-identical output. :meth:`flush_target` with the
coming tick's time, in the period's slack, leaves the tick nothing to plan.

The supervisor is part of it: states ``idle`` (not engaged, at rest),
``tracking`` and ``hold`` (braking to rest within the limits, then holding).
Stale stream, disconnect, deadman release and gated tracking jumps lead to
``hold``; recovery re-anchors the mapping, so resuming never jumps.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pinocchio as pin

from ..config import ControllerConfig
from ..errors import ConfigError
from ..filter import FilterConfig, FilterStatus, PoseFilter
from ..ik import DiffIK, IKStatus, KinematicModel
from ..mapping import Mapping
from ..trajectory import CartesianTrajectory, TrajectoryStatus
from ..types import LinkEvent, Sample
from .operator import OperatorModes
from .supervisor import FRAME_PERIOD, HALT, TARGET_STEP, TRANSITIONS, Reason, Status
from .tick import Counters, Tick, Timings, rotation_to_quat_wxyz

log = logging.getLogger("teledex_rt.pipeline")


class Pipeline:
    """The whole arm pipeline for one robot.

    Args:
        config: Controller file (robot, limits, workspace, gains, mapping, supervisor).
        filter_config: Filter preset (default: ``filters/default.toml``).
        rate: Control rate [Hz] (default: the controller file's).
    """

    def __init__(self, config: ControllerConfig, filter_config: FilterConfig | None = None,
                 rate: float | None = None):
        self.config = config
        if rate is not None and (isinstance(rate, bool) or not isinstance(rate, (int, float))
                                 or not math.isfinite(rate) or not 50.0 <= rate <= 4000.0):
            raise ConfigError("--rate", rate, "a control rate in [50, 4000] Hz (or none: the controller file's)")
        self.rate = float(config.rate if rate is None else rate)
        self.dt = 1.0 / self.rate
        self.model = KinematicModel(config.model, config.limits)
        home_ee = self.model.kinematics(np.asarray(self.model.home, float)).position
        ws = config.workspace
        if np.any(home_ee < ws.min) or np.any(home_ee > ws.max):
            # the first engagement would drive the arm into the box: refuse the file instead
            raise ConfigError("workspace", f"min {np.round(ws.min, 4).tolist()}, max {np.round(ws.max, 4).tolist()}",
                              f"a box that contains the EE position at home, {np.round(home_ee, 4).tolist()} m "
                              f"(base frame): widen [workspace] or change [model] home")
        self.ik = DiffIK(self.model, config, self.dt)
        self.filter_config = filter_config or FilterConfig.load("default")
        self.trajectory = CartesianTrajectory(config.trajectory, self.dt)
        self.mapping = Mapping(config.mapping)
        self.filter = PoseFilter(self.filter_config)
        self.sup = config.supervisor
        self.operator = OperatorModes(config.operator)
        self.hand = None
        if config.hand is not None:
            from ..hand import Retargeter
            from ..sim import resolve_hand_config

            self.hand = Retargeter.from_config(resolve_hand_config(config))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray | None = None) -> None:
        """Back to idle at q (default home), at rest."""
        self.q = np.array(self.model.home if q is None else q, dtype=float)
        self.dq = np.zeros(self.model.n)
        self.status = Status.IDLE
        self.reason: str = Reason.WAITING
        self._conn: int | None = None
        self._connected = False
        self._enable_prev = False
        self._need_edge = self.sup.enable != "always"
        self._last_accept_t: float | None = None
        self._last_sample_t: float | None = None
        self._last_predict_t = -math.inf
        self._prepared = False  #: flush_target(t) applied the coming tick's missed-frame rule
        self._t_tick: float | None = None  #: time of the last tick [s]: the trajectory's state is at it
        self._pending = None  #: (t, estimate, moving) of the latest sample's target, not yet given
        self._jump_until: float | None = None
        self._target: tuple[np.ndarray, np.ndarray] | None = None
        self._enabled = False
        self._halted = ""  #: set by halt(): hold, and never engage, until resume()
        self.mapping.release()
        self.filter.reset()
        self.ik.reset()
        self.counters = Counters()
        self.operator.reset()
        self._apply_modes()
        self.hand_q: np.ndarray | None = None
        if self.hand is not None:
            self.hand.reset()
            self.hand_q = np.array(self.hand.home)
            self._hand_target = self.hand_q.copy()
            self._hand_step = self.hand.velocity * self.dt  # per-tick limit of the finger command [rad]

    def halt(self, reason: str) -> None:
        """Hold (brake to rest) and never engage until :meth:`resume`: the robot stopped itself
        (a reflex), or the run is ending. ``reason`` shows as the tick's reason."""
        self._halted = reason
        self._hold(reason, halt=True)

    def resume(self, q: np.ndarray) -> None:
        """After :meth:`halt`: continue from the measured joints ``q`` [rad] at rest; engaging needs
        a fresh press of the enable input (nothing moves by itself)."""
        self._halted = ""
        self.q = np.array(q, dtype=float)
        self.dq = np.zeros(self.model.n)
        self.ik.reset()
        self._go(Status.IDLE, Reason.RESUMED)
        self._need_edge = self.sup.enable != "always"

    @property
    def halted(self) -> str:
        """The reason given to :meth:`halt` ("" when not halted)."""
        return self._halted

    def _enable(self, s: Sample) -> bool:
        mode = self.sup.enable
        return True if mode == "always" else (s.toggle if mode == "toggle" else s.button)

    def _go(self, status: Status, reason: str, halt: bool = False) -> None:
        """The one way the supervisor changes state: a transition of :data:`TRANSITIONS` (any other is a
        bug of this module: it raises, also under ``python -O``)."""
        allowed = TRANSITIONS.get((self.status, status), ())
        if not ((halt and HALT in allowed) or reason in allowed):
            raise RuntimeError(f"supervisor: no transition {self.status.value} -> {status.value} for {reason!r} "
                               "in TRANSITIONS")
        self.status, self.reason = status, reason

    def _hold(self, reason: str, halt: bool = False) -> None:
        if self.status != Status.HOLD or self.reason != reason:
            log.info("hold: %s", reason)
            self.counters.holds[reason] = self.counters.holds.get(reason, 0) + 1
        self._go(Status.HOLD, reason, halt)
        self.mapping.release()
        self._target = None
        self._pending = None

    def _engage(self, t: float) -> None:
        est = self.filter.predict(t)
        if est is None:
            return
        ee = self.model.kinematics(self.q)
        self.mapping.engage(est.position, est.rotation, ee.position, ee.rotation)
        self.trajectory.reset(ee.position, ee.rotation, ee.jacobian @ self.dq)
        self._target = (ee.position, ee.rotation)
        self._pending = None
        self._go(Status.TRACKING, Reason.NONE)
        self.counters.engagements += 1
        log.info("tracking (anchored at t=%.3f s)", t)

    def _set_target(self, t: float, est, moving: bool = True) -> None:
        """The filter's estimate at time t [s] (a FilterUpdate or FilterEstimate) as the moving EE target
        of the trajectory, at the time of its current state (the last tick): the estimate extrapolated
        to that time (with its velocities and accelerations), then the mapping applied to it and to
        its extrapolations TARGET_STEP before and after, so the target's velocity comes out of the
        mapping itself, the workspace projection to all three (a target pressed onto a wall does not
        move through it). ``moving=False``: the pose alone, at rest. The trajectory gets the target's
        velocity, not its acceleration: the filter's acceleration at 60 Hz is too noisy to chase at the
        jerk limit."""
        lead = self._t_tick - t if self._t_tick is not None else 0.0  # the state's time minus the pose's

        def mapped(d: float) -> tuple[np.ndarray, np.ndarray]:
            p = est.position + d * est.velocity + (0.5 * d * d) * est.acceleration
            R = est.rotation.dot(pin.exp3(d * est.angular_velocity + (0.5 * d * d) * est.angular_acceleration))
            p, R = self.mapping.target(p, R)
            return self.ik.workspace.project(p), R

        p, R = mapped(lead)
        self._target = (p, R)
        if not moving:
            self.trajectory.set_target(p, R)
            return
        h = TARGET_STEP
        (p0, R0), (p2, R2) = mapped(lead - h), mapped(lead + h)
        ff = self.filter_config.prediction_feedforward
        v = (p2 - p0) * (0.5 / h * ff)
        w = (pin.log3(R.T.dot(R2)) - pin.log3(R.T.dot(R0))) * (0.5 / h * ff)  # body frame of R
        self.trajectory.set_target(p, R, v, w)

    # ------------------------------------------------------------------ inputs
    def on_event(self, event: LinkEvent) -> None:
        """A connect/disconnect of the controlling phone."""
        if event.kind == "disconnect":
            self._connected = False
            if self.status == Status.TRACKING:
                self._hold(Reason.DISCONNECT)
            elif self.status == Status.IDLE:
                self._go(Status.IDLE, Reason.PHONE_DISCONNECTED)
        elif event.kind == "connect":
            self._connected = True

    def feed(self, item: Sample | LinkEvent | None) -> None:
        """One item of the link's stream, in arrival order: a sample or a connect/disconnect
        (None, a frame the link dropped, is ignored)."""
        self.feed_many((item,))

    def feed_many(self, items, flush: bool = True) -> None:
        """Items of the link's stream, in arrival order, that arrived before the same tick: each sample
        goes through the filter and the supervisor; the trajectory is given the latest target once
        (its plan costs tens of us: under a flood of frames, once per tick, not per frame).
        ``flush=False``: keep that target for :meth:`flush_target` (the live loop applies samples as
        they arrive and plans once before the deadline)."""
        for item in items:
            if isinstance(item, LinkEvent):
                self.on_event(item)
            elif item is not None:
                self._on_sample(item)
                self._operator(item)
        if flush:
            self.flush_target()

    def on_sample(self, s: Sample) -> None:
        """One accepted phone sample, in arrival order."""
        self.feed_many((s,))

    def flush_target(self, t: float | None = None) -> None:
        """Give the trajectory the latest sample's target, if one is waiting (see :meth:`feed_many`).

        With ``t``, the time [s] of the coming tick: also apply the missed-frame rule for that tick now
        (no frame for 1.5 of the app's frame periods: the filter's prediction to ``t`` becomes the
        target), and sample the trajectory's reference for it (:meth:`CartesianTrajectory.prepare`:
        it depends on the plan only, not on the robot's state), so the tick itself plans and samples
        nothing: from the deadline to the command, only the state's work (the IK) is left. The wall-clock
        loop calls this in the period's slack; a tick not prepared so does both itself, with the same
        result.
        """
        pending, self._pending = self._pending, None
        if pending is not None and self.status == Status.TRACKING:
            self._set_target(*pending)
        if t is not None:
            self._predict_missed(t)
            self._prepared = True
            if self.status == Status.TRACKING and not self._stale(t):
                self.trajectory.prepare()  # the tick at t tracks (it holds only on stale): its reference

    def _stale(self, t: float) -> bool:
        """The stream is stale at t [s]: no accepted sample yet, or none for ``stale_after``."""
        last = self._last_accept_t
        return last is None or t - last > self.sup.stale_after

    def _predict_missed(self, t: float) -> None:
        """The missed-frame rule at t [s]: while tracking and not yet stale, a frame later than 1.5 of the
        app's frame periods is followed by the prediction, at the phone's frame rate (ruckig
        interpolates between targets; re-planning every tick would only cost time)."""
        if self.status != Status.TRACKING:
            return
        if (not self._stale(t) and self._last_sample_t is not None
                and t - self._last_sample_t > 1.5 * FRAME_PERIOD and t - self._last_predict_t >= FRAME_PERIOD):
            self._last_predict_t = t
            est = self.filter.predict(t)
            if est is not None and est.predicted:
                self._set_target(t, est)

    @property
    def modes(self) -> dict[str, bool]:
        """The operator modes (``slow``, ``lock_translation``, ``lock_rotation``, ``hand``) -> on."""
        return self.operator.modes

    def _apply_modes(self) -> None:
        m = self.modes
        self.mapping.speed = self.config.operator.slow_scale if m["slow"] else 1.0
        self.mapping.hold_translation = m["lock_translation"]
        self.mapping.hold_rotation = m["lock_rotation"]

    def _operator(self, s: Sample) -> None:
        """[operator] bindings: modes and re-anchoring from the phone's inputs."""
        if self.operator.update(s):
            self._apply_modes()
            if self.status == Status.TRACKING:  # re-anchor: the new mode starts from here, no jump
                self._engage(s.t)

    def _on_sample(self, s: Sample) -> None:
        self.counters.samples += 1
        if s.conn != self._conn:  # a new connection: fresh filter, and re-engagement needs an edge
            self._conn = s.conn
            self._connected = True
            self.filter.reset()
            # engaging needs the enable input seen released, then pressed, on this connection:
            # a phone that (re)connects with the button held never starts the robot by itself
            self._need_edge = self.sup.enable != "always"
            self._enable_prev = self.sup.enable != "always"
            if self.status == Status.TRACKING:
                self._hold(Reason.RECONNECT)
        self._last_sample_t = s.t
        if self.hand is not None:  # every sample: repeats are cheap, a lost hand holds then opens slowly
            self._hand_target = self.hand.retarget_sample(s)
        enabled = self._enable(s)
        rising = enabled and not self._enable_prev
        self._enable_prev = enabled
        self._enabled = enabled
        if rising:
            self._need_edge = False
            self.counters.enable_presses += 1
        upd = self.filter.update(s.t, s.position, s.rotation)
        if upd.status == FilterStatus.GATED:
            self.counters.gated += 1
            if self.status == Status.TRACKING and self.filter.initialized:
                # a sample the filter does not believe: stop extrapolating the motion, brake to the
                # pose predicted for now (when in doubt, hold still; a jump is confirmed or not next)
                est = self.filter.predict(s.t)
                if est is not None:
                    self._pending = (s.t, est, False)
            return
        self._last_accept_t = s.t
        if upd.status == FilterStatus.JUMP:
            self.counters.jumps += 1
            self._jump_until = s.t + self.sup.jump_hold
            if self.status == Status.TRACKING:
                self._hold(Reason.TRACKING_JUMP)
            return
        if self.status == Status.TRACKING:
            if not enabled:
                self._hold(Reason.DEADMAN_RELEASED if self.sup.enable == "button" else Reason.DISENGAGED)
                return
            if upd.status == FilterStatus.INIT:  # the filter restarted after a gap: re-anchor there
                self._engage(s.t)
                return
            self._pending = (s.t, upd, True)

    # ------------------------------------------------------------------ the tick
    def _maybe_engage(self, t: float) -> None:
        if (self.status == Status.TRACKING or not self._enabled or self._need_edge or not self._connected
                or self._halted):
            return
        if self._jump_until is not None and t < self._jump_until:
            return
        if self._stale(t):
            return
        self._jump_until = None
        self._engage(t)

    def tick(self, t: float) -> Tick:
        """One control period at time t [s]. Never raises, never returns NaN."""
        t0 = time.perf_counter()
        prepared, self._prepared = self._prepared, False
        if self.status == Status.TRACKING:
            if self._stale(t):
                self._hold(Reason.STALE)
            elif not prepared:  # no flush_target(t) in the slack: the missed-frame rule here
                self._predict_missed(t)
        else:
            self._maybe_engage(t)
        t1 = time.perf_counter()
        target_pos = None
        if self.status == Status.TRACKING:
            ref = self.trajectory.step()
            if ref.status == TrajectoryStatus.ERROR:
                self.counters.trajectory_errors += 1
            self.ik.frame_task.set_target(ref.position, ref.rotation, ref.twist)
            target_pos = ref.position
            t2 = time.perf_counter()
            res = self.ik.step(self.q, self.dq, tracking=True)
        else:
            t2 = time.perf_counter()
            res = self.ik.step(self.q, self.dq, tracking=False)
            if self.status == Status.HOLD and self.reason == Reason.DEADMAN_RELEASED and not res.dq.any():
                self._go(Status.IDLE, Reason.DEADMAN_RELEASED)
        if res.status == IKStatus.FALLBACK:
            self.counters.ik_fallbacks += 1
        self.q, self.dq = res.q, res.dq
        ee_p, ee_R = self.model.fk(self.q)
        if self.hand is not None and self.modes["hand"]:
            self._hand_target = self.hand.home + 0.75 * (self.hand.upper - self.hand.home)  # closed
        if self.hand is not None and self.status == Status.TRACKING:
            # the fingers follow only while tracking; the retargeter output (at the landmarks' ~20 Hz) is
            # spread over the control ticks within the hand's velocity limits
            self.hand_q = self.hand_q + np.clip(self._hand_target - self.hand_q, -self._hand_step, self._hand_step)
        self._t_tick = t
        t3 = time.perf_counter()
        return Tick(
            t=t, q=self.q, dq=self.dq, ee_pos=ee_p, ee_quat=rotation_to_quat_wxyz(ee_R), target_pos=target_pos,
            status=self.status, reason=self.reason, ik_fallback=res.status == IKStatus.FALLBACK,
            timings=Timings(trajectory=t2 - t1, ik=t3 - t2, qp=res.solve_time, total=t3 - t0),
            hand_q=None if self.hand_q is None else self.hand_q,
        )

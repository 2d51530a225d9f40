"""The arm pipeline: samples -> filter -> mapping -> trajectory -> IK -> joint command.

:class:`Pipeline` is clock-free: samples and link events are fed in order
(:meth:`on_sample`, :meth:`on_event`) and :meth:`tick` is called at control
rate with the tick's time. Live, the loop passes the wall clock; in replay it
passes trace time, so a replayed trace gives bit-identical output.

The supervisor is part of it: states ``idle`` (not engaged, at rest),
``tracking`` and ``hold`` (braking to rest within the limits, then holding).
Stale stream, disconnect, deadman release and gated tracking jumps lead to
``hold``; recovery re-anchors the mapping, so resuming never jumps.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .config import ControllerConfig
from .errors import ConfigError
from .filter import FilterConfig, FilterStatus, PoseFilter
from .ik import DiffIK, IKStatus, KinematicModel
from .mapping import Mapping
from .trajectory import CartesianTrajectory, TrajectoryStatus
from .types import LinkEvent, Sample

log = logging.getLogger(__name__)


FRAME_PERIOD = 1.0 / 60.0  #: [s] the app's pose rate (ARKit): a sample later than 1.5 of these is missed
TARGET_STEP = 0.01  #: [s] the target's velocity is mapped as the difference of two mapped poses this far apart


class Status(str, enum.Enum):
    IDLE = "idle"
    TRACKING = "tracking"
    HOLD = "hold"


class Reason(enum.StrEnum):
    """Why the supervisor is in its state (the tick's ``reason``). A :meth:`Pipeline.halt` carries the
    robot's own text instead (its fault, or "stopping")."""

    NONE = ""
    WAITING = "waiting for the phone"
    PHONE_DISCONNECTED = "phone disconnected"
    RESUMED = "resumed: press to move"
    DEADMAN_RELEASED = "deadman released"
    DISENGAGED = "disengaged"
    TRACKING_JUMP = "tracking jump"
    STALE = "stale stream"
    DISCONNECT = "disconnect"
    RECONNECT = "reconnect"


_HOLDS = frozenset({Reason.DEADMAN_RELEASED, Reason.DISENGAGED, Reason.TRACKING_JUMP, Reason.STALE, Reason.DISCONNECT,
                    Reason.RECONNECT})
HALT = "halt"  #: in TRANSITIONS: a halt's own text
#: every transition the supervisor makes, (from, to) -> the reasons it gives; nothing else happens
TRANSITIONS: dict[tuple[Status, Status], frozenset] = {
    (Status.IDLE, Status.IDLE): frozenset({Reason.PHONE_DISCONNECTED, Reason.RESUMED}),
    (Status.IDLE, Status.TRACKING): frozenset({Reason.NONE}),  # a press (an edge), the stream fresh
    (Status.HOLD, Status.TRACKING): frozenset({Reason.NONE}),  # a press after the hold
    (Status.TRACKING, Status.TRACKING): frozenset({Reason.NONE}),  # re-anchored (a restarted filter, a mode)
    (Status.TRACKING, Status.HOLD): _HOLDS | {HALT},
    (Status.HOLD, Status.HOLD): _HOLDS | {HALT},  # another reason while braking
    (Status.IDLE, Status.HOLD): frozenset({HALT}),
    (Status.HOLD, Status.IDLE): frozenset({Reason.DEADMAN_RELEASED, Reason.RESUMED}),  # at rest; after a halt
}


def rotation_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix."""
    out = pin.Quaternion(R).coeffs()[_WXYZ]  # coeffs: x, y, z, w
    if out[0] < 0:
        np.negative(out, out=out)
    return out


_WXYZ = np.array([3, 0, 1, 2])


class Timings(NamedTuple):
    """Per-stage compute time of one tick [s]."""

    trajectory: float = 0.0
    ik: float = 0.0
    qp: float = 0.0
    total: float = 0.0


class Tick(NamedTuple):
    """One control tick's output (base frame); immutable (a named tuple: cheap to build at 1 kHz).

    Attributes:
        t: Tick time [s] (wall clock live, trace time in replay).
        q: Commanded joint positions [rad]. dq: commanded velocities [rad/s].
        ee_pos: EE position at q [m]; ee_quat: its orientation (w, x, y, z).
        target_pos: Reference position the IK tracked [m] (None when not tracking).
        status: idle | tracking | hold. reason: why (for hold/idle).
        ik_fallback: The QP failed this tick and the safe command was used.
        timings: Compute times (not part of the deterministic output).
    """

    t: float
    q: np.ndarray
    dq: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    target_pos: np.ndarray | None
    status: Status
    reason: str
    ik_fallback: bool
    timings: Timings = Timings()
    hand_q: np.ndarray | None = None  #: finger joint command [rad] (dexterous mode), else None

    def robot_command(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) for the robot: the arm's, then the hand's (its dq 0: a position command)."""
        if self.hand_q is None:
            return self.q, self.dq
        return np.concatenate([self.q, self.hand_q]), np.concatenate([self.dq, np.zeros(len(self.hand_q))])

    def to_json(self) -> dict:
        """The TICKS line: {"t", "q", "dq", "ee_pos", "ee_quat", "target_pos", "status", "reason"[, "hand_q"]}."""
        out = {
            "t": self.t,
            "q": self.q.tolist(),
            "dq": self.dq.tolist(),
            "ee_pos": self.ee_pos.tolist(),
            "ee_quat": self.ee_quat.tolist(),
            "target_pos": None if self.target_pos is None else self.target_pos.tolist(),
            "status": self.status.value,
            "reason": self.reason,
        }
        if self.hand_q is not None:
            out["hand_q"] = self.hand_q.tolist()
        return out


@dataclass
class Counters:
    """What happened so far (for summaries and tests)."""

    samples: int = 0
    gated: int = 0
    jumps: int = 0
    engagements: int = 0
    holds: dict = field(default_factory=dict)
    ik_fallbacks: int = 0
    trajectory_errors: int = 0
    enable_presses: int = 0  #: released -> pressed edges of the enable input (the robot's fault recovery)

    def holds_text(self) -> str:
        """The holds as a person reads them: "tracking jump x1, stale stream x2" (or "none")."""
        return ", ".join(f"{k} x{v}" for k, v in self.holds.items()) or "none"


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
        self.hand = None
        if config.hand is not None:
            from .hand import Retargeter
            from .sim import resolve_hand_config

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
        self._op_prev: dict[str, bool] = {}
        self._op_conn: int | None = None
        self.modes = {"slow": False, "lock_translation": False, "lock_rotation": False, "hand": False}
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
        """The one way the supervisor changes state: a transition of :data:`TRANSITIONS`."""
        assert (halt and HALT in TRANSITIONS.get((self.status, status), ())) or \
            reason in TRANSITIONS.get((self.status, status), ()), (self.status, status, reason)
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
        jerk limit (measured with the feel suite: more wobble, and a spurious lead)."""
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

    def flush_target(self) -> None:
        """Give the trajectory the latest sample's target, if one is waiting (see :meth:`feed_many`)."""
        pending, self._pending = self._pending, None
        if pending is not None and self.status == Status.TRACKING:
            self._set_target(*pending)

    def _apply_modes(self) -> None:
        m = self.modes
        self.mapping.speed = self.config.operator.slow_scale if m["slow"] else 1.0
        self.mapping.hold_translation = m["lock_translation"]
        self.mapping.hold_rotation = m["lock_rotation"]

    def _operator(self, s: Sample) -> None:
        """[operator] bindings: modes and re-anchoring from the phone's inputs (edges per connection)."""
        op = self.config.operator
        bound = [(k, getattr(op, k)) for k in ("slow", "lock_translation", "lock_rotation", "reanchor", "hand")
                 if getattr(op, k)]
        if not bound:
            return
        fresh = s.conn != self._op_conn
        self._op_conn = s.conn
        changed = False
        for key, inp in bound:
            v = bool(getattr(s, inp))
            was = self._op_prev.get(inp, v) if not fresh else v  # a new connection: its state is the baseline
            self._op_prev[inp] = v
            if key == "reanchor":
                if v and not was:
                    changed = True
                continue
            if inp == "toggle":  # the app's latched switch: on = the mode is on
                new = v
            else:
                new = (not self.modes[key]) if (v and not was) else self.modes[key]
            if new != self.modes[key]:
                self.modes[key] = new
                changed = True
                log.info("operator: %s %s", key, "on" if new else "off")
        if changed:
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
        if self._last_accept_t is None or t - self._last_accept_t > self.sup.stale_after:
            return
        self._jump_until = None
        self._engage(t)

    def tick(self, t: float) -> Tick:
        """One control period at time t [s]. Never raises, never returns NaN."""
        t0 = time.perf_counter()
        if self.status == Status.TRACKING:
            last = self._last_accept_t
            if last is None or t - last > self.sup.stale_after:
                self._hold(Reason.STALE)
            elif (self._last_sample_t is not None and t - self._last_sample_t > 1.5 * FRAME_PERIOD
                  and t - self._last_predict_t >= FRAME_PERIOD):
                # a missed frame: follow the prediction, at the phone's frame rate (ruckig
                # interpolates between targets; re-planning every tick would only cost time)
                self._last_predict_t = t
                est = self.filter.predict(t)
                if est is not None and est.predicted:
                    self._set_target(t, est)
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
            # the fingers follow only while tracking; the 20-30 Hz retargeter output is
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

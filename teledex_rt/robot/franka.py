"""A Franka (FR3, Panda) as a :class:`~teledex_rt.robot.base.Robot`, through ``pylibfranka``.

Why pylibfranka (Franka Robotics' own binding of libfranka, pip extra ``franka``) and not
franky: the pipeline already is the trajectory generator (ruckig) and the IK, and pylibfranka's
``ActiveControl`` gives exactly the 1 kHz ``readOnce``/``writeOnce`` exchange, so what the robot
receives each millisecond is the pipeline's joint command and nothing in between plans again
(franky would put a second ruckig between the two and hide what was sent).

The robot sets the clock (``clocked``, ``rate = 1000``): :meth:`FrankaRobot.wait_cycle` blocks
in ``readOnce`` until the robot's next cycle, and each cycle is answered by one
:meth:`~teledex_rt.robot.base.Robot.send_command`. Joint position control starts at the first
``wait_cycle`` after :meth:`connect`, from the measured position (libfranka's start requirement
q_c = q, dq_c = 0), never from a configured home.

Safety, in this order for every command:

1. the base class: finite, clamped into the controller's position limits;
2. here: the step is rate-limited to the robot's own velocity, acceleration and jerk limits
   (the FR3's 2.62-5.26 rad/s, 10 rad/s^2, 5000 rad/s^3 by default: Franka's "necessary
   conditions", whose violation aborts the motion), from the last commands sent, the way
   libfranka's ``limitRate`` does it; a changed step is ``Command.limited`` and counted;
3. the robot's own reflexes (collision, limits, communication): libfranka raises, the
   driver records the fault (:meth:`health`), sends nothing more, keeps reading the state, and
   :meth:`recover` runs libfranka's automatic error recovery when the operator asks for it.

A lost connection (the robot switched off, the cable pulled, the controller gone) is a fault
that is not recoverable: the run ends.

Units: [rad], [rad/s], [rad/s^2], [rad/s^3], [N m], [s].
"""

from __future__ import annotations

import logging
import time
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from .base import Command, Health, Robot, RobotError, RobotState

log = logging.getLogger(__name__)

#: Franka Research 3 limits (Franka's "Limits for Franka Research 3"): velocity [rad/s],
#: acceleration [rad/s^2], jerk [rad/s^3] per joint. The rate limiter keeps a small margin below.
FR3_VELOCITY = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
FR3_ACCELERATION = (10.0,) * 7
FR3_JERK = (5000.0,) * 7
_MARGIN = 0.98  #: fraction of the robot's limits the rate limiter allows

_REALTIME = ("enforce", "ignore")
_BAD_MODES = ("Reflex", "UserStopped", "AutomaticErrorRecovery", "Guiding")


def _library():
    try:
        import pylibfranka
    except ImportError as exc:
        raise RobotError(f"the Franka driver needs pylibfranka ({exc}); install it with: "
                         "pip install 'teledex-rt[franka]'") from None
    return pylibfranka


def _errors_text(errors) -> str:
    """The names of the errors set in a pylibfranka ``Errors`` (empty string when none)."""
    names = [n for n in dir(errors) if not n.startswith("_")]
    on = [n for n in names if isinstance(getattr(errors, n, False), bool) and getattr(errors, n)]
    return ", ".join(on)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


class FrankaRobot(Robot):
    """A Franka arm at ``host`` streaming joint positions at 1 kHz.

    Args:
        host: The robot's address (the control box's FCI address; franky-sim prints its own).
        joint_names: The seven commanded joints, in order (the controller file's).
        lower, upper: Position limits [rad] (the controller's, margin included).
        velocity, acceleration, jerk: The robot's own limits per joint [rad/s, rad/s^2,
            rad/s^3] for the rate limiter (default: the FR3's).
        realtime: ``"enforce"`` (default: libfranka refuses to run without a real-time kernel,
            as a real robot needs) or ``"ignore"`` (a simulator, or a test bench; never next to people).
        dry_run: Connect and read, never start control: commands are computed and returned
            (``sent=False``) but nothing reaches the robot.

    Raises:
        ConfigError: not seven joints, a bad ``realtime``, or limits of the wrong shape.
    """

    rate = 1000.0
    clocked = True
    real = True

    def __init__(self, host: str, joint_names: Sequence[str], lower: Sequence[float], upper: Sequence[float],
                 velocity: Sequence[float] = FR3_VELOCITY, acceleration: Sequence[float] = FR3_ACCELERATION,
                 jerk: Sequence[float] = FR3_JERK, realtime: str = "enforce", dry_run: bool = False):
        super().__init__(joint_names, lower, upper)
        if self.n != 7:
            raise ConfigError("model.joints", list(joint_names), "the seven joints of a Franka arm")
        if not isinstance(host, str) or not host.strip():
            raise ConfigError("--host", host, "the robot's address, e.g. 172.16.0.2")
        if realtime not in _REALTIME:
            raise ConfigError("--realtime", realtime, " | ".join(_REALTIME))
        lim = {}
        for name, v in (("velocity", velocity), ("acceleration", acceleration), ("jerk", jerk)):
            a = np.asarray(v, dtype=float)
            if a.shape != (7,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise ConfigError(f"franka.{name}", v, "seven positive numbers")
            lim[name] = a * _MARGIN
        self._vmax, self._amax, self._jmax = lim["velocity"], lim["acceleration"], lim["jerk"]
        self.host, self.realtime, self.dry_run = host.strip(), realtime, bool(dry_run)
        self._fr = None  # the pylibfranka module
        self._robot = None
        self._ctrl = None
        self._state = None  # the last pylibfranka RobotState
        self._fault = ""
        self._recoverable = False
        self._lost = 0
        self._limited = 0
        self._v = np.zeros(7)  # velocity and acceleration of the commands sent [rad/s, rad/s^2]
        self._a = np.zeros(7)
        self._q_sent: np.ndarray | None = None
        self._cycle_t = 0.0

    # ---- lifecycle ---------------------------------------------------------------------------

    def _connect(self) -> None:
        fr = _library()
        rt = fr.RealtimeConfig.kEnforce if self.realtime == "enforce" else fr.RealtimeConfig.kIgnore
        try:
            self._robot = fr.Robot(self.host, rt)
            s = self._robot.read_once()
        except Exception as exc:  # pylibfranka raises its own NetworkException / IncompatibleVersion
            self._robot = None
            raise RobotError(f"cannot reach the Franka at {self.host}: {_one_line(exc)} (is the robot on, FCI "
                             "activated in Desk, and this machine on its network?)") from None
        try:
            self._check_start(s)
        except BaseException:
            self._robot = None
            raise
        self._state = s
        self._fr = fr
        self._fault, self._recoverable = "", False
        self._lost = self._limited = 0
        self._cycle_t = time.monotonic()

    def _check_start(self, s) -> None:
        q = np.asarray(s.q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise RobotError(f"the Franka at {self.host} reports {q.size} joint positions, not 7 finite ones")
        mode = getattr(s.robot_mode, "name", str(s.robot_mode))
        if mode in _BAD_MODES:
            errs = _errors_text(s.current_errors) or _errors_text(s.last_motion_errors) or "no error named"
            raise RobotError(f"the Franka at {self.host} is in mode {mode} ({errs}): clear it in Desk "
                             "(unlock the brakes, release the stop, acknowledge the error), then run again")
        out = [f"{self.joint_names[i]} {q[i]:.4f} not in [{self.lower[i]:.4f}, {self.upper[i]:.4f}]"
               for i in range(7) if not self.lower[i] <= q[i] <= self.upper[i]]
        if out:
            raise RobotError(f"the Franka at {self.host} is outside the controller's joint limits: "
                             f"{'; '.join(out)} rad; move it inside (guiding mode or Desk) and run again")

    def _disconnect(self) -> None:
        try:
            if self._ctrl is not None and not self._fault:
                self._finish()
        finally:
            self._ctrl = None
            self._robot = None
            self._fr = None

    def _finish(self) -> None:
        """End the motion at the last command sent (the loop has braked it to rest)."""
        q = self._q_sent if self._q_sent is not None else np.asarray(self._state.q, float)
        try:
            cmd = self._fr.JointPositions(q.tolist())
            cmd.motion_finished = True
            self._ctrl.writeOnce(cmd)
        except Exception as exc:
            log.warning("Franka: ending the motion: %s", _one_line(exc))

    def _start_control(self) -> None:
        fr = self._fr
        try:
            self._ctrl = self._robot.start_joint_position_control(fr.ControllerMode.JointImpedance)
        except Exception as exc:
            msg = _one_line(exc)
            if "realtime" in msg.lower() or "real-time" in msg.lower():
                raise RobotError(f"libfranka refuses to control the Franka without a real-time kernel ({msg}): "
                                 "use a PREEMPT_RT kernel, or --realtime ignore on a simulator") from None
            raise RobotError(f"the Franka at {self.host} refused joint position control: {msg}") from None
        self._q_sent = None  # set from the first state under control (libfranka: start at q_c = q)
        self._v[:] = 0.0
        self._a[:] = 0.0

    # ---- the cycle -----------------------------------------------------------------------------

    def _to_state(self, s, cycles: int = 1) -> RobotState:
        return RobotState(t=float(s.time.to_sec()) if hasattr(s.time, "to_sec") else float(s.time),
                          q=np.asarray(s.q, float), dq=np.asarray(s.dq, float), tau=np.asarray(s.tau_J, float),
                          cycles=cycles)

    def _read_state(self) -> RobotState:
        return self._to_state(self._state)

    def wait_cycle(self) -> RobotState:
        """Block until the robot's next cycle (1 ms) and return its measured state.

        Starts joint position control at the first call (not in a dry run, not in a fault). A
        reflex or error the robot reports becomes :meth:`health`'s fault; the state is then read
        without control (still at the robot's rate).

        Raises:
            RobotError: not connected, or the robot is gone (the connection timed out or closed).
        """
        self._require_connected("wait_cycle()")
        if self._ctrl is None and not self._fault and not self.dry_run:
            self._start_control()
        cycles = 1
        try:
            if self._ctrl is not None:
                s, d = self._ctrl.readOnce()
                cycles = max(1, int(round(d.to_sec() * 1000.0)))
            else:
                s = self._robot.read_once()
        except Exception as exc:
            self._on_error(exc)
            if not self._recoverable:
                raise RobotError(self._fault) from None
            try:
                s = self._robot.read_once()
            except Exception as exc2:
                self._fault, self._recoverable = f"connection to the Franka at {self.host} lost: " \
                                                 f"{_one_line(exc2)}", False
                raise RobotError(self._fault) from None
        self._lost += cycles - 1
        self._state = s
        if self._ctrl is not None and self._q_sent is None:
            self._q_sent = np.asarray(s.q, float).copy()
        return self._to_state(s, cycles)

    def _on_error(self, exc: BaseException) -> None:
        """Record what ended control: the connection (not recoverable: libfranka's 1 s receive
        timeout has already passed) or a reflex/error the robot reports (recoverable)."""
        fr = self._fr
        self._ctrl = None
        msg = _one_line(exc)
        if isinstance(exc, getattr(fr, "NetworkException", ())) or "network" in type(exc).__name__.lower():
            self._fault, self._recoverable = f"connection to the Franka at {self.host} lost: {msg}", False
        else:
            errs = ""
            try:
                st = self._robot.read_once()
                errs = _errors_text(st.last_motion_errors) or _errors_text(st.current_errors)
            except Exception as exc2:
                self._fault, self._recoverable = (f"connection to the Franka at {self.host} lost: "
                                                  f"{_one_line(exc2)}"), False
            else:
                self._fault, self._recoverable = f"the Franka stopped: {errs or msg}", True
        log.error("%s", self._fault)

    def _write_command(self, q: np.ndarray, dq: np.ndarray) -> Command | None:
        if self._ctrl is None:  # a dry run, or a fault: nothing is sent
            return Command(q=q, dq=dq, clamped=False, sent=False)
        qs = self._limit(q)
        limited = not np.array_equal(qs, q)
        if limited:
            self._limited += 1
        try:
            self._ctrl.writeOnce(self._fr.JointPositions(qs.tolist()))
        except Exception as exc:
            self._on_error(exc)
            return Command(q=qs, dq=self._v, clamped=False, limited=limited, sent=False)
        return Command(q=qs, dq=self._v.copy(), clamped=False, limited=limited) if limited else None

    def _limit(self, q: np.ndarray) -> np.ndarray:
        """The step from the last command toward ``q``, within the robot's velocity, acceleration and
        jerk limits (per joint, the velocity's change limited by jerk, then by the acceleration the
        remaining velocity headroom allows), then inside the position limits."""
        dt = 1.0 / self.rate
        last = self._q_sent
        v_req = (q - last) / dt
        jerk = np.clip(((v_req - self._v) / dt - self._a) / dt, -self._jmax, self._jmax)
        a = self._a + jerk * dt
        a_hi = np.minimum(self._jmax / self._amax * (self._vmax - self._v), self._amax)
        a_lo = np.maximum(self._jmax / self._amax * (-self._vmax - self._v), -self._amax)
        a = np.clip(a, a_lo, a_hi)
        v = self._v + a * dt
        qs = np.clip(last + v * dt, self.lower, self.upper)
        if np.allclose(qs, q, rtol=0.0, atol=1e-12):
            qs = np.array(q, dtype=float)
        v = (qs - last) / dt
        self._a = (v - self._v) / dt
        self._v = v
        self._q_sent = qs
        return qs

    # ---- health ----------------------------------------------------------------------------------

    def health(self) -> Health:
        return Health(fault=self._fault, recoverable=self._recoverable, lost_cycles=self._lost,
                      limited=self._limited)

    def recover(self) -> None:
        """libfranka's automatic error recovery; control restarts at the next cycle from the measured state.

        Raises:
            RobotError: not connected, not recoverable, or the robot refused.
        """
        self._require_connected("recover()")
        super().recover()
        if not self._fault:
            return
        try:
            self._robot.automatic_error_recovery()
            self._state = self._robot.read_once()
        except Exception as exc:
            raise RobotError(f"the Franka refused to recover: {_one_line(exc)}; clear the error in Desk") from None
        log.info("Franka: recovered from: %s", self._fault)
        self._fault, self._recoverable = "", False
        self._last = Command(q=np.clip(np.asarray(self._state.q, float), self.lower, self.upper),
                             dq=np.zeros(7), clamped=False)


def franka_robot(config, host: str, realtime: str = "enforce", dry_run: bool = False) -> FrankaRobot:
    """A (not yet connected) :class:`FrankaRobot` for a controller config (its joints and limits)."""
    from ..ik import KinematicModel

    model = KinematicModel(config.model, config.limits)
    return FrankaRobot(host, config.model.joints, model.lower, model.upper, realtime=realtime, dry_run=dry_run)

"""Jerk-limited Cartesian reference at control rate (ruckig, online), tracking a moving target.

Six coordinates: EE position [m] and the orientation as a rotation vector
[rad] about a reference rotation R_ref (re-based when it grows past 1 rad, so
the rotation vector stays far from its singularity at pi).

The target is a *moving* pose: where the hand is and how fast it moves
(:meth:`CartesianTrajectory.set_target` with a velocity), extrapolated at that
velocity until the next one arrives. ruckig plans in the target's moving frame:
its state is the error ``e = x - x_T(t)`` (and its rates) and its target is
``e = 0`` at rest, with the velocity bounds shifted by the target's velocity
(``-v_max - v_T <= de/dt <= v_max - v_T``), so the reference ``x = x_T + e``
keeps every configured velocity, acceleration and jerk limit exactly while it
converges onto the moving target instead of planning to stop at each sample (a
stop-at-every-sample plan trails a moving hand by about ``v / 2a + a / j``).
A target velocity beyond the limits is clamped: the reference then saturates
at the limits and catches up, time-optimally, once the hand slows.

Like ruckig itself, :meth:`step` returns a result code and never raises in the
real-time path.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

from .config import TrajectorySpec

log = logging.getLogger(__name__)

REBASE_ANGLE = 1.0  #: [rad] rotation vector norm past which R_ref is moved to the current orientation
_OK = (Result.Working, Result.Finished)
_TINY_POSITION = 1e-12  #: [m, rad] errors below this are zero for ruckig
_TINY_RATE = 1e-9  #: [m/s, rad/s, m/s^2, rad/s^2] rates below this are zero for ruckig


class TrajectoryStatus(enum.Enum):
    WORKING = "working"  #: moving toward the target
    FINISHED = "finished"  #: at the target, at rest
    ERROR = "error"  #: ruckig refused the input: the reference holds (brakes) and it is counted


class Reference(NamedTuple):
    """The Cartesian reference of one tick (base frame).

    Attributes:
        position: (3,) [m]. rotation: (3, 3).
        twist: (6,) [m/s, rad/s] (angular part in the base frame).
        status: Result of this tick.
        compute_time: ruckig's own calculation time [s] (0 when it only sampled).
    """

    position: np.ndarray
    rotation: np.ndarray
    twist: np.ndarray
    status: TrajectoryStatus
    compute_time: float


class CartesianTrajectory:
    """Online trajectory generation toward a moving pose target.

    Args:
        spec: Limits (validated in the controller file).
        dt: Control period [s].
    """

    def __init__(self, spec: TrajectorySpec, dt: float):
        self.dt = dt
        self._otg = Ruckig(6, dt)
        self._inp = InputParameter(6)
        self._traj = Trajectory(6)  # ruckig's plan of the error to the frame, from the frame's origin
        self._e = ([0.0] * 6, [0.0] * 6, [0.0] * 6)  # the error state at the state's time (ruckig's lists)
        self._plan_result = Result.Finished
        self._plan_time = 0.0  #: [s] computation time of the last plan (reported once, by the next step)
        inp = self._inp
        self._vmax = np.array([spec.max_velocity] * 3 + [spec.max_angular_velocity] * 3)
        self._amax = np.array([spec.max_acceleration] * 3 + [spec.max_angular_acceleration] * 3)
        #: the largest target velocity / acceleration followed: under the limits, so ruckig keeps a
        #: margin to correct the error while moving with the target
        self._v_follow = 0.98 * self._vmax
        self._a_follow = 0.9 * self._amax
        inp.max_velocity = self._vmax.tolist()
        inp.min_velocity = (-self._vmax).tolist()
        inp.max_acceleration = self._amax.tolist()
        inp.min_acceleration = (-self._amax).tolist()
        inp.max_jerk = [spec.max_jerk] * 3 + [spec.max_angular_jerk] * 3
        inp.target_position = [0.0] * 6  # e = 0: on the moving frame, at its rates
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6
        self._R_ref = np.eye(3)
        # the target as given (base frame; angular rates in the body frame of R), at the state's time then
        self._target = (np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
        # the target's parabola in coordinates about R_ref: x0 + v0 tau + a0 tau^2 / 2, tau the state's
        # time since it was given
        self._x0, self._v0, self._a0 = np.zeros(6), np.zeros(6), np.zeros(6)
        self._tau = 0.0
        # the frame ruckig's error state is relative to (the parabola's state at the last re-framing)
        self._xF, self._vF, self._aF = np.zeros(6), np.zeros(6), np.zeros(6)
        self._tauF = 0.0  #: line time of the frame's origin [s]
        self._dirty = True  # the target (or R_ref) changed: re-frame before the next update
        self._parabola = False
        # the state (coordinates about R_ref, their first and second rates): ruckig's error state plus the
        # frame, made absolute only where needed (a new target, a re-base); held here in between
        self._x, self._dx, self._ddx = np.zeros(6), np.zeros(6), np.zeros(6)
        self._fresh = True  # _x, _dx, _ddx hold the state (else: ruckig's input + the frame)
        self._r_norm = 0.0  #: |rotation vector| of the state [rad]
        self._ahead = None  #: the next period's sample, prepared (see prepare), or None
        self.errors = 0
        self.ready = False

    # ------------------------------------------------------------------ the target
    def _coordinates(self) -> None:
        """The given target as a parabola in coordinates about R_ref (rates and accelerations clamped)."""
        self._ahead = None  # a prepared reference was of the old target
        self._state()  # the state, made absolute before the target's time restarts
        p, R, v, w, a, al = self._target
        r = pin.log3(self._R_ref.T.dot(R))
        Jl = pin.Jlog3(pin.exp3(r))  # body angular rates -> rotation-vector rates
        rate = np.concatenate([v, Jl.dot(w)])
        acc = np.concatenate([a, Jl.dot(al)])
        np.clip(rate, -self._v_follow, self._v_follow, out=rate)
        np.clip(acc, -self._a_follow, self._a_follow, out=acc)
        rate[np.abs(rate) < _TINY_RATE] = 0.0
        acc[np.abs(acc) < _TINY_RATE] = 0.0
        self._x0, self._v0, self._a0 = np.concatenate([p, r]), rate, acc
        self._tau = 0.0
        self._dirty = True
        # a parabola's bounds change as it goes: ruckig is re-framed every tick; a line's do not (ruckig
        # plans once per target, then samples its own trajectory)
        self._parabola = bool(acc.any())

    def _frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The parabola's state at the state's time; its velocity kept inside the follow limits (where it
        would leave them, it goes on at the limit, without acceleration)."""
        tau = self._tau
        v = self._v0 + self._a0 * tau
        x = self._x0 + self._v0 * tau + (0.5 * tau * tau) * self._a0
        a = self._a0
        out = np.abs(v) > self._v_follow
        if out.any():
            v = np.clip(v, -self._v_follow, self._v_follow)
            a = np.where(out, 0.0, a)
        return x, v, a

    def _state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The state (x, dx, ddx) as absolute coordinates about R_ref."""
        if not self._fresh:
            e, de, dde = self._e
            s = self._tau - self._tauF  # time on the frame
            aF = self._aF
            self._x = np.array(e) + self._xF + self._vF * s + (0.5 * s * s) * aF
            self._dx = np.array(de) + self._vF + aF * s
            self._ddx = np.array(dde) + aF
            self._fresh = True
        return self._x, self._dx, self._ddx

    def _reframe(self) -> None:
        """Express the state as ruckig's error to the frame at the state's time (the frame: the target's
        state then, moving on at constant velocity, or acceleration, from there)."""
        self._xF, self._vF, self._aF = xF, vF, aF = self._frame()
        self._pF, self._vFdt = xF.copy(), vF * self.dt  # the line's position at the state's time; its step
        self._tauF = self._tau
        self._dirty = False
        x, dx, ddx = self._state()
        e, de, dde = x - xF, dx - vF, ddx - aF
        inp = self._inp
        # ruckig fails on denormal-sized values (e.g. 1e-19 rad/s left by a rotation at rest): snap them
        inp.current_position = np.where(np.abs(e) < _TINY_POSITION, 0.0, e).tolist()
        inp.current_velocity = np.where(np.abs(de) < _TINY_RATE, 0.0, de).tolist()
        inp.current_acceleration = np.where(np.abs(dde) < _TINY_RATE, 0.0, dde).tolist()
        # the bounds of x's rates, as bounds of e's: the frame's velocity changes by aF dt within the tick
        margin = np.abs(aF) * self.dt
        inp.min_velocity = (-self._vmax - vF + margin).tolist()
        inp.max_velocity = (self._vmax - vF - margin).tolist()
        inp.min_acceleration = (-self._amax - aF).tolist()
        inp.max_acceleration = (self._amax - aF).tolist()
        t0 = time.perf_counter()
        self._plan_result = self._calculate()
        self._plan_time = time.perf_counter() - t0

    def reset(self, position: np.ndarray, rotation: np.ndarray, twist: np.ndarray | None = None) -> None:
        """Start from this pose (and twist [m/s, rad/s], default rest), target = here, at rest."""
        self._otg = Ruckig(6, self.dt)  # no state from before the reset
        self._ahead = None
        self._R_ref = rotation.copy()
        tw = np.zeros(6) if twist is None else np.asarray(twist, float)
        # rotation vector rate at r = 0 equals the body angular velocity
        self._x = np.concatenate([position, np.zeros(3)])
        self._dx = np.concatenate([tw[:3], rotation.T @ tw[3:]])
        self._ddx = np.zeros(6)
        self._fresh = True
        self._r_norm = 0.0
        z = np.zeros(3)
        self._target = (position.copy(), rotation.copy(), z, z, z, z)
        self._coordinates()
        self._reframe()
        self.ready = True

    def set_target(self, position: np.ndarray, rotation: np.ndarray, velocity: np.ndarray | None = None,
                   angular_velocity: np.ndarray | None = None, acceleration: np.ndarray | None = None,
                   angular_acceleration: np.ndarray | None = None) -> None:
        """The pose to move to (base frame), as it is at the time of the current state (the last tick's
        output), and how it moves from there: ``velocity`` [m/s] and ``acceleration`` [m/s^2] (base
        frame), ``angular_velocity`` [rad/s] and ``angular_acceleration`` [rad/s^2] (body frame of
        ``rotation``), default at rest. The reference converges onto the pose extrapolated with these
        rates until the next call."""
        z = np.zeros(3)
        self._target = (position, rotation, z if velocity is None else velocity,
                        z if angular_velocity is None else angular_velocity, z if acceleration is None else acceleration,
                        z if angular_acceleration is None else angular_acceleration)
        self._coordinates()
        self._reframe()  # plan here, at sample rate: the ticks that follow only sample the plan

    def hold(self) -> None:
        """Brake to rest where the reference is (jerk-limited): the target becomes the current pose, at rest."""
        p, R = self.current_pose()
        self.set_target(p, R)

    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        x = self._state()[0]
        return x[:3].copy(), self._R_ref @ pin.exp3(x[3:])

    def _rebase(self) -> None:
        self._state()
        r = self._x[3:].copy()
        # new reference = current orientation; express the rotation-vector rate as the body
        # angular velocity (Jexp at r) and the acceleration approximately the same way
        Jr = pin.Jexp3(r)
        self._R_ref = self._R_ref @ pin.exp3(r)
        self._x[3:] = 0.0
        self._dx[3:] = Jr @ self._dx[3:]
        self._ddx[3:] = Jr @ self._ddx[3:]
        # the target moved along its parabola since it was given: restart it at the state's time
        p, R, v, w, a, al = self._target
        tau = self._tau
        self._target = (p + v * tau + (0.5 * tau * tau) * a, R @ pin.exp3(w * tau + (0.5 * tau * tau) * al),
                        v + a * tau, w + al * tau, a, al)
        self._coordinates()

    def _calculate(self):
        try:
            return self._otg.calculate(self._inp, self._traj)
        except RuckigError as exc:  # the Python binding raises where C++ returns an error code
            log.debug("ruckig: %s", exc)
            return Result.Error

    def prepare(self) -> None:
        """Sample the next period's reference now (the live loop calls this in the period's slack): the
        next :meth:`step` returns it, unless the target or the state changes first (then :meth:`step`
        samples itself). Changes nothing :meth:`step` would not: the same reference either way. Only a
        plan to sample is prepared (not a re-base, a re-framing or a refused plan: those stay in
        :meth:`step`)."""
        self._ahead = None
        if self._r_norm < REBASE_ANGLE and not self._dirty and not self._parabola and self._plan_result in _OK:
            self._ahead = self._sample(TrajectoryStatus.WORKING)

    def step(self) -> Reference:
        """Advance one control period. Only samples ruckig's plan, except where the target or the frame
        changed since the last step (the plan is made where the target is set: at sample rate); a
        reference :meth:`prepare` sampled is only taken."""
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            ahead = self._advance()
            if isinstance(ahead, Reference):  # refused, and braking could not be planned either
                return ahead
        ref, e, pF, r_norm = ahead
        self._e = e  # the new state: ruckig's error state at the state's time (+ the line's position)
        self._fresh = False
        self._tau += self.dt
        if pF is not None:
            self._pF = pF
        self._r_norm = r_norm
        self._plan_time = 0.0
        return ref

    def _advance(self):
        """The period's re-base, re-framing and refusal handling, then :meth:`_sample`."""
        if self._r_norm >= REBASE_ANGLE:
            self._rebase()
        if self._dirty or self._parabola:
            self._reframe()
        res = self._plan_result
        status = TrajectoryStatus.WORKING
        if res not in _OK:
            self.errors += 1
            log.warning("ruckig refused the input (%s): holding", res)
            # brake: the target at rest where the state is (the next tick can succeed)
            p, R = self.current_pose()
            self.set_target(p, R)
            if self._plan_result not in _OK:
                self._state()
                self._dx[:] = 0.0
                self._ddx[:] = 0.0
                self._plan_result = Result.Finished
                self._dirty = True
                return Reference(p, R, np.zeros(6), TrajectoryStatus.ERROR, 0.0)
            status = TrajectoryStatus.ERROR
        return self._sample(status)

    def _sample(self, status: TrajectoryStatus):
        """The plan one period on from the state: (the Reference, ruckig's error state then, the line's
        position then or None on a parabola, |rotation vector|), nothing changed yet."""
        s_ = self._tau + self.dt - self._tauF  # time on the frame of the new state
        e3 = e, de, _ = self._traj.at_time(s_)
        if status is TrajectoryStatus.WORKING and s_ >= self._traj.duration:
            status = TrajectoryStatus.FINISHED
        pos = np.array(e)
        twist = np.array(de)
        pF = None
        if self._parabola:
            aF = self._aF
            pos += self._xF + self._vF * s_ + (0.5 * s_ * s_) * aF
            twist += self._vF + aF * s_
        else:
            pF = self._pF + self._vFdt  # the line's position, one tick on (cheaper than x + v s)
            pos += pF
            twist += self._vF
        r = pos[3:]
        R = self._R_ref.dot(pin.exp3(r))  # .dot: cheaper than @ on 3 x 3
        twist[3:] = R.dot(pin.Jexp3(r).dot(twist[3:]))  # rotation-vector rate -> base-frame angular velocity
        return Reference(pos[:3], R, twist, status, self._plan_time), e3, pF, math.hypot(r[0], r[1], r[2])

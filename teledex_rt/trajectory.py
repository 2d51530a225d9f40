"""Jerk-limited Cartesian reference at control rate (ruckig, online).

Six coordinates: EE position [m] and the orientation as a rotation vector
[rad] about a reference rotation R_ref (re-based when it grows past 1 rad, so
the rotation vector stays far from its singularity at pi). Each tick moves the
reference toward the latest target within velocity, acceleration and jerk
limits; the IK tracks the result. Like ruckig itself, :meth:`step` returns a
result code and never raises in the real-time path.
"""

from __future__ import annotations

import enum
import logging
import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError

from .config import TrajectorySpec

log = logging.getLogger(__name__)

REBASE_ANGLE = 1.0  #: [rad] rotation vector norm past which R_ref is moved to the current orientation
_OK = (Result.Working, Result.Finished)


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
        self._out = OutputParameter(6)
        inp = self._inp
        inp.max_velocity = [spec.max_velocity] * 3 + [spec.max_angular_velocity] * 3
        inp.max_acceleration = [spec.max_acceleration] * 3 + [spec.max_angular_acceleration] * 3
        inp.max_jerk = [spec.max_jerk] * 3 + [spec.max_angular_jerk] * 3
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6
        self._R_ref = np.eye(3)
        self._target_p = np.zeros(3)
        self._target_R = np.eye(3)
        self.errors = 0
        self.ready = False
        self._r_norm = 0.0  #: |rotation vector| of the current state [rad]
        self._dirty = True  # the target (or R_ref) changed since it was last given to ruckig

    def reset(self, position: np.ndarray, rotation: np.ndarray, twist: np.ndarray | None = None) -> None:
        """Start from this pose (and twist [m/s, rad/s], default rest), target = here."""
        self._otg = Ruckig(6, self.dt)  # no state from before the reset
        self._R_ref = rotation.copy()
        tw = np.zeros(6) if twist is None else np.asarray(twist, float)
        tw = np.where(np.abs(tw) < 1e-9, 0.0, tw)  # ruckig fails on denormal-sized velocities
        # rotation vector rate at r = 0 equals the body angular velocity
        w_body = rotation.T @ tw[3:]
        inp = self._inp
        inp.current_position = [*position, 0.0, 0.0, 0.0]
        inp.current_velocity = [*tw[:3], *w_body]
        inp.current_acceleration = [0.0] * 6
        self._target_p = position.copy()
        self._target_R = rotation.copy()
        self._dirty = True
        self._r_norm = 0.0
        self.ready = True

    def set_target(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """The pose to move to (base frame)."""
        self._target_p = position
        self._target_R = rotation
        self._dirty = True

    def hold(self) -> None:
        """Brake to rest where the reference is (jerk-limited): the target becomes the current pose."""
        p, R = self.current_pose()
        self.set_target(p, R)

    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        cp = self._inp.current_position
        return np.array(cp[:3]), self._R_ref @ pin.exp3(np.array(cp[3:]))

    def _rebase(self) -> None:
        inp = self._inp
        r = np.array(inp.current_position[3:])
        # new reference = current orientation; express the rotation-vector rate as the body
        # angular velocity (Jexp at r) and the acceleration approximately the same way
        Jr = pin.Jexp3(r)
        self._R_ref = self._R_ref @ pin.exp3(r)
        inp.current_position = [*inp.current_position[:3], 0.0, 0.0, 0.0]
        inp.current_velocity = [*inp.current_velocity[:3], *(Jr @ np.array(inp.current_velocity[3:]))]
        inp.current_acceleration = [*inp.current_acceleration[:3], *(Jr @ np.array(inp.current_acceleration[3:]))]
        self._r_norm = 0.0
        self._dirty = True

    def _update(self):
        try:
            return self._otg.update(self._inp, self._out)
        except RuckigError as exc:  # the Python binding raises where C++ returns an error code
            log.debug("ruckig: %s", exc)
            return Result.Error

    def step(self) -> Reference:
        """Advance one control period."""
        if self._r_norm >= REBASE_ANGLE:  # |r| of the current state (kept below)
            self._rebase()
        inp, out = self._inp, self._out
        if self._dirty:  # unchanged input: ruckig only samples its trajectory (no recalculation)
            r_target = pin.log3(self._R_ref.T.dot(self._target_R))
            inp.target_position = [*self._target_p, *r_target]
            self._dirty = False
        res = self._update()
        if res not in _OK:
            self.errors += 1
            log.warning("ruckig refused the input (%s): holding", res)
            # brake: keep the state, aim at it (the next tick can succeed)
            inp.target_position = list(inp.current_position)
            self._dirty = True
            res = self._update()
            if res not in _OK:
                inp.current_velocity = [0.0] * 6
                inp.current_acceleration = [0.0] * 6
                p, R = self.current_pose()
                return Reference(p, R, np.zeros(6), TrajectoryStatus.ERROR, 0.0)
            status = TrajectoryStatus.ERROR
        else:
            status = TrajectoryStatus.WORKING if res == Result.Working else TrajectoryStatus.FINISHED
        ct = out.calculation_duration * 1e-6 if out.new_calculation else 0.0
        out.pass_to_input(inp)
        new = out.new_position
        pos = np.array(new)
        twist = np.array(out.new_velocity)
        r = pos[3:]
        self._r_norm = math.hypot(new[3], new[4], new[5])
        R = self._R_ref.dot(pin.exp3(r))  # .dot: cheaper than @ on 3 x 3
        twist[3:] = R.dot(pin.Jexp3(r).dot(twist[3:]))  # rotation-vector rate -> base-frame angular velocity
        return Reference(pos[:3], R, twist, status, ct)


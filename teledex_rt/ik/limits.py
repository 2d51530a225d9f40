"""The IK's hard limits: each a :class:`Limit` giving ``lower <= G dq <= upper`` for one tick (joint
position with a braking margin, velocity, acceleration and jerk, the workspace's walls)."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from ..config import WorkspaceSpec
from ..errors import ConfigError
from ..types import readonly as _readonly
from .tasks import Configuration


@dataclass(frozen=True)
class Inequalities:
    """Constraints from one limit: ``lower <= G dq <= upper`` (G None: a box on dq)."""

    G: np.ndarray | None
    lower: np.ndarray
    upper: np.ndarray


class Limit(abc.ABC):
    """A hard constraint on the next joint velocity."""

    @abc.abstractmethod
    def compute_qp_inequalities(self, configuration: Configuration, dt: float) -> Inequalities:
        """Constraints for a step of dt [s]."""


class JointVelocityLimit(Limit):
    """|dq| <= v_max [rad/s]."""

    def __init__(self, velocity: np.ndarray):
        self.velocity = velocity
        self._lower = _readonly(-velocity)

    def compute_qp_inequalities(self, configuration: Configuration, dt: float) -> Inequalities:
        return Inequalities(None, self._lower, self.velocity)


class JointAccelerationLimit(Limit):
    """|dq - dq_prev| <= a_max dt, and with a jerk limit j_max also
    |(dq - dq_prev) / dt - ddq_prev| <= j_max dt (a real arm such as a Franka aborts a motion whose
    commanded jerk exceeds its limit).

    Raises:
        ConfigError: a non-positive or non-finite acceleration or jerk limit.
    """

    def __init__(self, acceleration: np.ndarray, jerk: np.ndarray | None = None):
        for name, v in (("limits.acceleration", acceleration), ("limits.jerk", jerk)):
            if v is not None and not (np.all(np.isfinite(v)) and np.all(np.asarray(v) > 0)):
                raise ConfigError(name, np.asarray(v).tolist(), "positive finite numbers")
        self.acceleration = acceleration
        self.jerk = jerk
        self._dt, self._step, self._jstep = None, None, None

    def window(self, ddq: np.ndarray | None, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on dq - dq_prev [rad/s] this tick, given the previous tick's acceleration ``ddq``."""
        if dt != self._dt:
            self._dt, self._step = dt, self.acceleration * dt
            self._jstep = None if self.jerk is None else self.jerk * dt * dt
            self._neg = -self._step
        if self.jerk is None:
            return self._neg, self._step
        a = np.zeros_like(self._step) if ddq is None else ddq * dt
        return np.maximum(self._neg, a - self._jstep), np.minimum(self._step, a + self._jstep)

    def compute_qp_inequalities(self, configuration: Configuration, dt: float) -> Inequalities:
        lo, hi = self.window(configuration.ddq, dt)
        return Inequalities(None, configuration.dq + lo, configuration.dq + hi)


class JointPositionLimit(Limit):
    """q + dq dt within [lower, upper], and |dq| small enough to brake before the limit.

    Braking bound: dq <= sqrt(a d) with d the distance to the limit. Decelerating
    at a/2 in continuous time, it stays feasible together with the
    acceleration limit in discrete time (the next tick's bounds always overlap).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, acceleration: np.ndarray):
        self.lower, self.upper, self.acceleration = lower, upper, acceleration
        self._acc2 = np.concatenate([acceleration, acceleration])
        n = len(lower)
        # distances to the limits, up then down, in one affine map: d = S q + c
        self._S = np.vstack([-np.eye(n), np.eye(n)])
        self._c = np.concatenate([upper, -lower])

    def compute_qp_inequalities(self, configuration: Configuration, dt: float) -> Inequalities:
        n = len(self.lower)
        d = self._S @ configuration.q
        d += self._c
        np.maximum(d, 0.0, out=d)
        r = np.sqrt(self._acc2 * d)
        np.minimum(r, d * (1.0 / dt), out=r)
        return Inequalities(None, -r[n:], r[:n])


class WorkspaceLimit(Limit):
    """EE position in a box and half-spaces (base frame), linearised: p + Jp dq dt.

    Near a wall the EE speed toward it is bounded by sqrt(2 a d) (a the
    assumed Cartesian deceleration), so the accelerating joints can stop in time.
    Outside the box (e.g. started there) motion further out is forbidden.
    """

    def __init__(self, spec: WorkspaceSpec):
        self.min, self.max = spec.min, spec.max
        hs = spec.halfspaces
        norms = np.linalg.norm(hs[:, :3], axis=1, keepdims=True) if len(hs) else np.zeros((0, 1))
        self.normals = hs[:, :3] / norms if len(hs) else np.zeros((0, 3))
        self.offsets = hs[:, 3] / norms[:, 0] if len(hs) else np.zeros(0)
        self.brake = spec.brake_acceleration
        self.rows = 3 + len(hs)
        k = len(hs)
        # distances to every wall (max faces, half-spaces, min faces) in one affine map: d = S p + c
        self._S = np.vstack([-np.eye(3), -self.normals, np.eye(3)])
        self._c = np.concatenate([self.max, self.offsets, -self.min])
        self._G_rows = np.vstack([np.eye(3), self.normals])  # C = G_rows @ Jp
        self._lower = np.full(3 + k, -np.inf)  # half-spaces: one-sided

    def compute_qp_inequalities(self, configuration: Configuration, dt: float) -> Inequalities:
        p = configuration.ee.position
        Jp = configuration.ee.jacobian[:3]
        k = self.rows - 3
        d = self._S @ p
        d += self._c
        np.maximum(d, 0.0, out=d)
        rate = d * (2.0 * self.brake)  # braking-rate bound sqrt(2 a d), and reaching the wall in one tick
        np.sqrt(rate, out=rate)
        d *= 1.0 / dt
        np.minimum(rate, d, out=rate)
        if not k:
            return Inequalities(Jp, -rate[3:], rate[:3])
        lower = self._lower.copy()
        np.negative(rate[3 + k:], out=lower[:3])
        return Inequalities(self._G_rows @ Jp, lower, rate[: 3 + k])

    def walls(self) -> np.ndarray:
        """(6 + k, 4) rows [s | c]: the distance to each wall d = s . p + c [m] (max faces, the k
        half-spaces, min faces), the compiled step's form of this limit."""
        return np.hstack([self._S, self._c[:, None]])

    def contains(self, p: np.ndarray, tol: float = 0.0) -> bool:
        return bool((p >= self.min - tol).all() and (p <= self.max + tol).all()
                    and (self.normals @ p <= self.offsets + tol).all())

    def project(self, p: np.ndarray) -> np.ndarray:
        """Nearest point of the box, then pushed inside each half-space (a safe target)."""
        p = np.clip(p, self.min, self.max)
        for n, d in zip(self.normals, self.offsets):
            over = n @ p - d
            if over > 0:
                p = np.clip(p - over * n, self.min, self.max)
        return p

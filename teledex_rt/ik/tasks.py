"""The IK's objectives: a read-only :class:`Configuration` of one tick, :class:`Task` (least squares in
the task's coordinates), the frame task (EE pose, log coordinates) and the posture task."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..errors import ConfigError
from ..types import readonly as _readonly
from . import kernel as ik_kernel
from .model import EEKinematics


class Configuration(NamedTuple):
    """Read-only state the tasks and limits see in one tick.

    Attributes:
        q: Joint positions (n,) [rad].
        dq: Joint velocities of the previous tick (n,) [rad/s].
        ee: EE kinematics at q.
        ddq: Joint accelerations of the previous tick (n,) [rad/s^2] (None: at rest; the jerk limit's).
    """

    q: np.ndarray
    dq: np.ndarray
    ee: EEKinematics
    ddq: np.ndarray | None = None


@dataclass(frozen=True)
class Objective:
    """A task's share of the QP cost: 1/2 dq^T H dq + c^T dq (up to a constant)."""

    H: np.ndarray
    c: np.ndarray


def nonnegative(name: str, value):
    """``value`` (a number or an array) when finite and >= 0, else a ConfigError naming ``name``."""
    a = np.asarray(value, dtype=float)
    if not (np.all(np.isfinite(a)) and np.all(a >= 0.0)):
        raise ConfigError(name, value, "finite numbers >= 0")
    return value


class Task(abc.ABC):
    """A least-squares objective (J dq - e)^T W (J dq - e), W = diag(weight).

    A task added to :attr:`DiffIK.tasks` takes part in every step (``ik.tasks = (*ik.tasks, task)``):
    the frame and posture tasks are assembled by the compiled kernel, any other through its own
    :meth:`compute_qp_objective`, added to the same QP."""

    weight: np.ndarray

    @abc.abstractmethod
    def compute_error(self, configuration: Configuration) -> np.ndarray:
        """Desired velocity of the task coordinates (k,)."""

    @abc.abstractmethod
    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        """(k, n)."""

    def compute_qp_objective(self, configuration: Configuration) -> Objective:
        """H = J^T W J, c = -J^T W e (the cost's factor 2 dropped for every task alike)."""
        J = self.compute_jacobian(configuration)
        WJ = self.weight[:, None] * J
        return Objective(J.T @ WJ, -(self.compute_error(configuration) @ WJ))


class FrameTask(Task):
    """EE pose tracking: the EE moves at the feedforward twist plus gain * pose error.

    The error coordinates are the position error [m] and e = log3(R_target R^T) [rad] (a rotation
    vector in the base frame). Their Jacobian: the linear rows of the EE Jacobian, and
    ``Jlog3(E) J_w`` for the angular rows (E = R_target R^T; Pinocchio's ``Jlog3``, the derivative
    of log3 under a right perturbation); the target's angular velocity w_ff moves e at
    ``Jlog3(E)^T w_ff``. So the task asks d e / dt = -gain e exactly, and at e = 0 it is the twist.

    Args:
        position_weight, orientation_weight: Weights of the linear and angular rows.
        gain: Feedback gain [1/s] (limited to 1/dt by the caller).

    Attributes:
        terms: What the compiled step reads of this task (read-only, float64, the layout
            ``ik_kernel.FRAME_*``: target position, feedforward, weights, gain), kept current by
            :meth:`set_target` and the setters.
    """

    def __init__(self, position_weight: float, orientation_weight: float, gain: float):
        self._terms = np.zeros(ik_kernel.FRAME_SIZE)
        self.terms = self._terms.view()
        self.terms.flags.writeable = False
        self._p, self._ff, self._w, self._g = ik_kernel.frame_views(self.terms)  # read-only views ...
        self._set_p, self._set_ff, self._set_w, self._set_g = ik_kernel.frame_views(self._terms)  # ... writable
        self.weight = np.array([position_weight] * 3 + [orientation_weight] * 3)
        self.gain = gain
        self.set_target(np.zeros(3), np.eye(3))

    def set_target(self, position: np.ndarray, rotation: np.ndarray, twist: np.ndarray | None = None) -> None:
        """Target pose (base frame: position [m], rotation matrix) and feedforward twist [m/s, rad/s]
        (None: at rest). The position and twist are copied; the rotation is kept as given."""
        if getattr(position, "shape", None) != (3,):
            position = np.asarray(position, dtype=float).reshape(3)
        self._set_p[:] = position
        if twist is None:
            self._set_ff[:] = 0.0
        else:
            if getattr(twist, "shape", None) != (6,):
                twist = np.asarray(twist, dtype=float).reshape(6)
            self._set_ff[:] = twist
        R = np.asarray(rotation, dtype=float)
        self._R = R if R.shape == (3, 3) else R.reshape(3, 3)

    @property
    def target_position(self) -> np.ndarray:
        """(3,) [m] (set with :meth:`set_target`; a read-only view: copy it to keep it)."""
        return self._p

    @property
    def target_rotation(self) -> np.ndarray:
        """(3, 3) (set with :meth:`set_target`)."""
        return self._R

    @property
    def feedforward(self) -> np.ndarray:
        """(6,) [m/s, rad/s] (set with :meth:`set_target`; a read-only view)."""
        return self._ff

    def orientation_error(self, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(e = log3(R_target R^T) [rad], Jlog3(R_target R^T)) for the EE's rotation R."""
        E = self._R.dot(rotation.T)
        return pin.log3(E), pin.Jlog3(E)

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        e, jlog = self.orientation_error(configuration.ee.rotation)
        out = np.concatenate((self.target_position - configuration.ee.position, e))
        out *= self.gain
        out[:3] += self.feedforward[:3]
        out[3:] += jlog.T @ self.feedforward[3:]
        return out

    @property
    def weight(self) -> np.ndarray:
        """(6,) weights of the linear and angular rows (read-only: assign a new array to change them)."""
        return self._w

    @weight.setter
    def weight(self, value) -> None:
        w = nonnegative("FrameTask.weight", np.array(value, dtype=float).reshape(6))
        self._set_w[:] = w

    @property
    def gain(self) -> float:
        """Feedback gain [1/s]."""
        return float(self._g[0])

    @gain.setter
    def gain(self, value: float) -> None:
        self._set_g[0] = float(nonnegative("FrameTask.gain", value))

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        J = configuration.ee.jacobian.copy()
        J[3:] = self.orientation_error(configuration.ee.rotation)[1] @ J[3:]
        return J


class PostureTask(Task):
    """Pull toward a posture: desired dq = gain * (q_home - q).

    Attributes:
        terms: What the compiled step reads of this task (read-only, float64, the layout
            ``ik_kernel.posture_layout``: home, weights, gain), kept current by the setters
            (and :attr:`home` is a view of it: ``task.home[3] = 0.5`` takes effect).
    """

    def __init__(self, home: np.ndarray, weight: float, gain: float):
        n = self._n = len(home)
        self._ih, self._iw, self._ig, size = ik_kernel.posture_layout(n)
        self._terms = np.zeros(size)
        self.terms = self._terms.view()
        self.terms.flags.writeable = False
        self._eye = _readonly(np.eye(n))
        self.home = home
        self.gain = gain
        self.weight = np.full(n, weight)

    @property
    def home(self) -> np.ndarray:
        """(n,) posture target [rad] (assigning copies it as float64; a view of :attr:`terms`)."""
        return self._terms[self._ih:self._iw]

    @home.setter
    def home(self, value) -> None:
        self._terms[self._ih:self._iw] = np.array(value, dtype=float).reshape(self._n)

    @property
    def weight(self) -> np.ndarray:
        """(n,) weights per joint (read-only: assign a new array to change them)."""
        return self.terms[self._iw:self._ig]

    @weight.setter
    def weight(self, value) -> None:
        self._terms[self._iw:self._ig] = nonnegative("PostureTask.weight", np.array(value, dtype=float).reshape(self._n))
        self._H = _readonly(np.diag(self.weight))

    @property
    def gain(self) -> float:
        """Posture gain [1/s]."""
        return float(self.terms[self._ig])

    @gain.setter
    def gain(self, value: float) -> None:
        self._terms[self._ig] = float(nonnegative("PostureTask.gain", value))

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        return self.gain * (self.home - configuration.q)

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        return self._eye

    def compute_qp_objective(self, configuration: Configuration) -> Objective:
        # J = I: H = W (constant), c = -W e = W gain (q - home)
        c = configuration.q - self.home
        c *= self.weight * self.gain
        return Objective(self._H, c)

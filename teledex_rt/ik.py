"""Differential IK: one QP over joint velocities per control tick.

Structure follows pink/mink: a read-only :class:`Configuration` (q, previous dq,
EE kinematics), small :class:`Task` classes (``compute_error`` /
``compute_jacobian``) making the cost, small :class:`Limit` classes
(``compute_qp_inequalities(configuration, dt)``) making HARD constraints:

- joint position limits as velocity bounds with a braking margin,
- joint velocity limits, joint acceleration limits,
- a workspace box and half-spaces on the EE position, linearised per tick,
  with a braking margin so the wall can always be respected.

These objects define the QP (:meth:`DiffIK.problem`); in the control path the
same numbers come from one compiled call (:mod:`teledex_rt.ik_kernel`, tested
equal). The QP is solved by proxsuite's dense solver (warm-started, tight eps) in the
hot path; :meth:`QPProblem.solve_reference` solves the same problem through
qpsolvers (daqp) as the solver-agnostic reference the tests cross-check. A
failed or infeasible solve degrades to a safe command (decelerate within the
limits), never NaN, and is counted.
"""

from __future__ import annotations

import abc
import enum
import logging
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from . import ik_kernel
from .config import ControllerConfig, LimitSpec, ModelSpec, WorkspaceSpec
from .errors import ConfigError, TeledexError
from .models import find_frame, find_model, load_pinocchio

log = logging.getLogger(__name__)


class SolverError(TeledexError):
    """The QP backend is missing or misbehaves (not raised in the control path)."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """A slice for contiguous increasing indices, else the index array itself."""
    if len(idx) and (np.diff(idx) == 1).all():
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


# ----------------------------------------------------------------------------- kinematics
class EEKinematics(NamedTuple):
    """End-effector pose and Jacobian in the base frame.

    The records of the control path (this, :class:`Configuration`, :class:`IKResult`) are
    named tuples: immutable like a frozen dataclass, built in a third of its time.

    Attributes:
        position: (3,) [m].
        rotation: (3, 3).
        jacobian: (6, n): rows [linear [m/s]; angular [rad/s]] per joint velocity, base frame.
    """

    position: np.ndarray
    rotation: np.ndarray
    jacobian: np.ndarray


class KinematicModel:
    """Pinocchio kinematics of the controlled joints (the others held at fixed values).

    Only 1-DoF joints (revolute, prismatic) can be controlled.

    Attributes:
        n: Number of controlled joints.
        joint_names: Their names.
        lower, upper: Position limits [rad or m] (URDF unless overridden, shrunk by the margin).
        velocity: Velocity limits [rad/s].
        acceleration: Acceleration limits [rad/s^2].
        home: Home configuration of the controlled joints.
    """

    def __init__(self, spec: ModelSpec, limits: LimitSpec):
        path = find_model(spec.source, spec.base_dir)
        model = load_pinocchio(path)
        self.path = path
        names = [model.names[i] for i in range(1, model.njoints)]
        for jn in spec.joints:
            if jn not in names:
                raise ConfigError("model.joints", jn, f"a joint of {path}: {', '.join(names)}")
            j = model.joints[model.getJointId(jn)]
            if j.nq != 1 or j.nv != 1:
                raise ConfigError("model.joints", jn, "a revolute, continuous or prismatic joint (1 DoF)")
        q0 = pin.neutral(model)
        for jn, val in spec.locked.items():
            if jn not in names:
                raise ConfigError(f"model.locked.{jn}", val, f"a joint of {path}: {', '.join(names)}")
            q0[model.joints[model.getJointId(jn)].idx_q] = val
        # the other joints fixed at their values in Pinocchio's reduced model: its configuration is
        # then just the controlled joints (a panda's fingers: two joints less in every FK). Where
        # Pinocchio cannot reduce a model (so100: a joint and a link share a name) the full one
        # serves, the other joints held at their values in every call (_full).
        others = [model.getJointId(nm) for nm in names if nm not in spec.joints]
        if others:
            try:
                model = pin.buildReducedModel(model, others, q0)
                q0 = pin.neutral(model)
            except ValueError as exc:
                log.debug("%s: no reduced model (%s); the full one with the others held", path, exc)
        idx_q = [model.joints[model.getJointId(jn)].idx_q for jn in spec.joints]
        idx_v = [model.joints[model.getJointId(jn)].idx_v for jn in spec.joints]
        self.idx_q = np.array(idx_q)
        self.idx_v = np.array(idx_v)
        # a slice where the joints are contiguous (the usual case): a view, no fancy-index copy
        self._sel_q = _as_slice(self.idx_q)
        self._sel_v = _as_slice(self.idx_v)
        self.n = len(idx_q)
        whole = slice(0, self.n)
        self._direct = model.nq == model.nv == self.n and self._sel_q == whole and self._sel_v == whole
        self.joint_names = tuple(spec.joints)
        self._q_full = q0  # reused by _full
        ee_parent = find_frame(model, spec.ee_frame, "model.ee_frame")
        f = model.frames[ee_parent]
        placement = f.placement * pin.SE3(np.eye(3), np.asarray(spec.ee_offset, float))
        self.ee_frame = model.addFrame(pin.Frame("teledex_ee", f.parentJoint, ee_parent, placement, pin.FrameType.OP_FRAME))
        self.base_frame = find_frame(model, spec.base_frame, "model.base_frame") if spec.base_frame else 0
        self.model = model
        self.data = model.createData()
        self._oMf_ee = self.data.oMf[self.ee_frame]  # a reference into data: follows each FK
        # limits of the controlled joints
        lo = model.lowerPositionLimit[self.idx_q].copy()
        hi = model.upperPositionLimit[self.idx_q].copy()
        if limits.lower is not None:
            lo = limits.lower.copy()
        if limits.upper is not None:
            hi = limits.upper.copy()
        bad = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo <= 2 * limits.margin)
        if bad.any():
            j = int(np.argmax(bad))
            raise ConfigError("limits.lower/upper", [float(lo[j]), float(hi[j])],
                              f"finite limits wider than 2 x margin for joint {self.joint_names[j]} (set them in [limits])")
        self.lower = _readonly(lo + limits.margin)
        self.upper = _readonly(hi - limits.margin)
        if limits.velocity is not None:
            vel = limits.velocity.copy()
        else:
            vel = model.velocityLimit[self.idx_v] * limits.velocity_scale
            if not (np.isfinite(vel) & (vel > 0)).all():
                raise ConfigError("limits.velocity", vel.tolist(), "positive limits (the URDF has none: set them)")
        self.velocity = _readonly(vel)
        self.acceleration = _readonly(limits.acceleration.copy())
        #: joint jerk limits [rad/s^3], or None (not limited)
        self.jerk = None if limits.jerk is None else _readonly(limits.jerk.copy())
        home = spec.home
        if home is None:
            home = np.clip(np.zeros(self.n), self.lower, self.upper)
        if ((home < self.lower) | (home > self.upper)).any():
            j = int(np.argmax((home < self.lower) | (home > self.upper)))
            raise ConfigError("model.home", home.tolist(),
                              f"inside the limits (joint {self.joint_names[j]}: [{self.lower[j]:.3f}, {self.upper[j]:.3f}] rad, margin included)")
        self.home = _readonly(np.array(home, dtype=float))
        self._last_key: bytes | None = None
        self._last: EEKinematics | None = None
        self._T_base_inv = None
        if self.base_frame:
            pin.framesForwardKinematics(model, self.data, self._full(self.home))
            T = self.data.oMf[self.base_frame].inverse()
            if not T.isIdentity(1e-12):  # skip the change of frame when the base is the model root
                self._T_base_inv = T
                R6 = np.zeros((6, 6))
                R6[:3, :3] = R6[3:, 3:] = T.rotation
                self._R_base_inv6 = R6

    def _full(self, q: np.ndarray) -> np.ndarray:
        qf = self._q_full  # reused buffer: Pinocchio copies what it needs
        qf[self._sel_q] = q
        return qf

    def kinematics(self, q: np.ndarray) -> EEKinematics:
        """EE pose and Jacobian at q (one Pinocchio pass; the last result is reused for the same q)."""
        key = q.tobytes()  # exact: the same bits give the same kinematics
        if key == self._last_key:
            return self._last
        k = self._kinematics(q)
        self._last_key, self._last = key, k
        return k

    def _kinematics(self, q: np.ndarray) -> EEKinematics:
        # q as it is where the model has just the controlled joints (0.3 us less), unless it is
        # not an array (Pinocchio refuses lists): else placed in the full configuration
        direct = self._direct and type(q) is np.ndarray
        qf = q if direct else self._full(q)
        Jf = pin.computeFrameJacobian(self.model, self.data, qf, self.ee_frame, pin.LOCAL_WORLD_ALIGNED)
        M = self._oMf_ee
        J = Jf if direct else Jf[:, self._sel_v]
        if self._T_base_inv is not None:
            M = self._T_base_inv * M
            J = self._R_base_inv6 @ J
        T = M.homogeneous  # a copy (M.translation/rotation alias Pinocchio's data)
        return EEKinematics(T[:3, 3], T[:3, :3], J)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """EE (position [m], rotation) at q, base frame."""
        k = self.kinematics(q)
        return k.position, k.rotation


# ----------------------------------------------------------------------------- configuration, tasks, limits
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


def _nonnegative(name: str, value):
    """``value`` (a number or an array) when finite and >= 0, else a ConfigError naming ``name``."""
    a = np.asarray(value, dtype=float)
    if not (np.all(np.isfinite(a)) and np.all(a >= 0.0)):
        from .errors import ConfigError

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
        self._p = self.terms[ik_kernel.FRAME_TARGET:ik_kernel.FRAME_TARGET + 3]
        self._ff = self.terms[ik_kernel.FRAME_FEEDFORWARD:ik_kernel.FRAME_FEEDFORWARD + 6]
        self.weight = np.array([position_weight] * 3 + [orientation_weight] * 3)
        self.gain = gain
        self.set_target(np.zeros(3), np.eye(3))

    def set_target(self, position: np.ndarray, rotation: np.ndarray, twist: np.ndarray | None = None) -> None:
        """Target pose (base frame: position [m], rotation matrix) and feedforward twist [m/s, rad/s]
        (None: at rest). The position and twist are copied; the rotation is kept as given."""
        t = self._terms
        if getattr(position, "shape", None) != (3,):
            position = np.asarray(position, dtype=float).reshape(3)
        t[ik_kernel.FRAME_TARGET:ik_kernel.FRAME_TARGET + 3] = position
        if twist is None:
            t[ik_kernel.FRAME_FEEDFORWARD:ik_kernel.FRAME_FEEDFORWARD + 6] = 0.0
        else:
            if getattr(twist, "shape", None) != (6,):
                twist = np.asarray(twist, dtype=float).reshape(6)
            t[ik_kernel.FRAME_FEEDFORWARD:ik_kernel.FRAME_FEEDFORWARD + 6] = twist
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
        return self.terms[ik_kernel.FRAME_WEIGHT:ik_kernel.FRAME_WEIGHT + 6]

    @weight.setter
    def weight(self, value) -> None:
        w = _nonnegative("FrameTask.weight", np.array(value, dtype=float).reshape(6))
        self._terms[ik_kernel.FRAME_WEIGHT:ik_kernel.FRAME_WEIGHT + 6] = w

    @property
    def gain(self) -> float:
        """Feedback gain [1/s]."""
        return float(self.terms[ik_kernel.FRAME_GAIN])

    @gain.setter
    def gain(self, value: float) -> None:
        self._terms[ik_kernel.FRAME_GAIN] = float(_nonnegative("FrameTask.gain", value))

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
        self._terms[self._iw:self._ig] = _nonnegative("PostureTask.weight", np.array(value, dtype=float).reshape(self._n))
        self._H = _readonly(np.diag(self.weight))

    @property
    def gain(self) -> float:
        """Posture gain [1/s]."""
        return float(self.terms[self._ig])

    @gain.setter
    def gain(self, value: float) -> None:
        self._terms[self._ig] = float(_nonnegative("PostureTask.gain", value))

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        return self.gain * (self.home - configuration.q)

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        return self._eye

    def compute_qp_objective(self, configuration: Configuration) -> Objective:
        # J = I: H = W (constant), c = -W e = W gain (q - home)
        c = configuration.q - self.home
        c *= self.weight * self.gain
        return Objective(self._H, c)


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


# ----------------------------------------------------------------------------- the QP
@dataclass(frozen=True)
class QPProblem:
    """min 1/2 x^T H x + g^T x  s.t.  l <= C x <= u,  lb <= x <= ub."""

    H: np.ndarray
    g: np.ndarray
    C: np.ndarray
    l: np.ndarray
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    def solve_reference(self, solver: str = "daqp") -> np.ndarray | None:
        """Solve with qpsolvers (the solver-agnostic reference); None if it fails."""
        import qpsolvers

        finite_u = np.isfinite(self.u)
        finite_l = np.isfinite(self.l)
        G = np.vstack([self.C[finite_u], -self.C[finite_l]])
        h = np.concatenate([self.u[finite_u], -self.l[finite_l]])
        try:
            return qpsolvers.solve_qp(self.H, self.g, G, h, lb=self.lb, ub=self.ub, solver=solver)
        except Exception as exc:  # noqa: BLE001 - any backend failure means "no reference"
            log.debug("reference solve failed: %s", exc)
            return None


class IKStatus(enum.Enum):
    OK = "ok"  #: solved
    FALLBACK = "fallback"  #: solver failed or infeasible: decelerating within the limits


class IKResult(NamedTuple):
    """One tick of the IK.

    Attributes:
        dq: Joint velocity to apply for dt (n,) [rad/s], within every limit.
        q: q + dq dt (n,) [rad], within the position limits.
        status: OK or FALLBACK.
        solve_time: Time spent in the QP solver [s].
        compute_time: Time spent in the whole step [s].
    """

    dq: np.ndarray
    q: np.ndarray
    status: IKStatus
    solve_time: float
    compute_time: float


class DiffIK:
    """The differential-IK QP for one robot (validated once; the step never raises).

    Args:
        model: The robot's kinematics.
        config: The controller file (weights, gains, workspace).
        dt: Control period [s].
    """

    def __init__(self, model: KinematicModel, config: ControllerConfig, dt: float):
        from proxsuite import proxqp

        self.model = model
        self.dt = dt
        ik = config.ik
        self.frame_task = FrameTask(ik.position_weight, ik.orientation_weight, min(ik.gain, 1.0 / dt))
        self.posture_task = PostureTask(model.home, ik.posture_weight, ik.posture_gain)
        self._damping = float(_nonnegative("ik.damping", ik.damping))
        self._hold_deceleration = float(_nonnegative("ik.hold_deceleration", ik.hold_deceleration))
        self.workspace = WorkspaceLimit(config.workspace)
        self.box_limits: tuple[Limit, ...] = (
            JointVelocityLimit(model.velocity),
            JointAccelerationLimit(model.acceleration, model.jerk),
            JointPositionLimit(model.lower, model.upper, model.acceleration),
        )
        n = model.n
        self._n = n
        self._zero3 = _readonly(np.zeros(3))
        self._eye3 = _readonly(np.eye(3))
        self._pack_constants()  # the compiled kernels' constants (see ik_kernel.assemble) ...
        # ... and their output, one buffer (proxsuite copies what it is given). One set of
        # inequality rows for proxsuite: the k workspace rows, then the joint box as identity
        # rows (2.6 us a solve faster than proxsuite's own box argument here). H, g, C, lu and
        # the row slices below are views of it.
        k = self.workspace.rows
        self._out, self._H, self._g, self._C, self._lu = ik_kernel.pack_outputs(n, k + n)
        self._C[k:] = np.eye(n)
        self._l_all, self._u_all = self._lu
        self._C_ws = self._C[:k]
        self._l, self._u = self._lu[0, :k], self._lu[1, :k]
        self._lb, self._ub = self._lu[0, k:], self._lu[1, k:]
        self._proxqp = proxqp
        self._SOLVED = proxqp.QPSolverOutput.PROXQP_SOLVED
        self.reset()
        # The same QP with slack on the workspace rows: used only when the hard one is infeasible
        # (the joints cannot brake the EE in time; joint limits stay hard, the wall is missed by
        # the least the physics allows). Penalty: SLACK_WEIGHT * ||s||^2 + SLACK_WEIGHT * sum(s).
        k = self.workspace.rows
        self._qp_soft = proxqp.dense.QP(n + k, 0, 2 * k, True)
        self._qp_soft.settings.eps_abs = 1e-7  # the 1e6 slack weight makes 1e-9 needlessly hard
        self._qp_soft.settings.eps_rel = 0.0
        self._qp_soft.settings.max_iter = 1000
        self._qp_soft.settings.verbose = False
        self._eye = _readonly(np.eye(n))
        self._tasks: tuple[Task, ...] = (self.frame_task, self.posture_task)
        self._limits: tuple[Limit, ...] = (*self.box_limits, self.workspace)
        self._compose()
        self.failures = 0
        self.soft_solves = 0
        self.solves = 0

    def _pack_constants(self) -> None:
        m = self.model
        self._const = ik_kernel.pack_constants(self.dt, m.upper, m.lower, m.acceleration, m.velocity,
                                               self.workspace.walls(), self._damping,
                                               self.dt * self._hold_deceleration, self.workspace.brake)

    @property
    def damping(self) -> float:
        """Weight of || dq ||^2 in the cost (>= 0)."""
        return self._damping

    @damping.setter
    def damping(self, value: float) -> None:
        self._damping = float(_nonnegative("DiffIK.damping", value))
        self._pack_constants()

    @property
    def hold_deceleration(self) -> float:
        """While holding, the share of each joint's acceleration limit the brake uses, in [0, 1]."""
        return self._hold_deceleration

    @hold_deceleration.setter
    def hold_deceleration(self, value: float) -> None:
        self._hold_deceleration = float(_nonnegative("DiffIK.hold_deceleration", value))
        self._pack_constants()

    def reset(self) -> None:
        """Forget the warm start (a fresh solver): replays start identical."""
        self._qp = self._proxqp.dense.QP(self.model.n, 0, self.workspace.rows + self.model.n, False)
        s = self._qp.settings
        # Tolerances: proxsuite's default eps_abs 1e-5 can return the previous (warm) solution
        # unchanged. 1e-9 absolute, plus 1e-12 relative (at weights of 1e6 the residuals stall
        # near 1e-9 on an exact solution).
        s.eps_abs = 1e-9
        s.eps_rel = 1e-12
        # The primal proximal step rho (default 1e-6): a warm-started iteration leaves a dual
        # residual of about rho * |change of dq|, so at 1e-6 most ticks need a second iteration
        # (~5 us) to reach eps_abs; at 1e-9 one does it, nearer the exact solution (H >= damping
        # > 0 keeps the factorisation well posed). With so small a step the residuals alone can
        # pass a wrong active set (every joint at its bound: 7e-3 rad/s off daqp on random
        # states): the duality-gap test closes that, at no measurable cost.
        s.default_rho = self.PROX_RHO
        s.check_duality_gap = True
        s.eps_duality_gap_abs = 1e-8
        s.eps_duality_gap_rel = 1e-9
        s.max_iter = 200
        s.initial_guess = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        s.verbose = False
        self._initialized = False
        self._dq_prev: np.ndarray | None = None  #: the dq of the previous step (its acceleration: the jerk limit)

    def configuration(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray | None = None) -> Configuration:
        return Configuration(q, dq, self.model.kinematics(q), ddq)

    def previous_acceleration(self, dq: np.ndarray) -> np.ndarray | None:
        """The joint acceleration [rad/s^2] that brought the previous step to ``dq`` (None after reset)."""
        return None if self._dq_prev is None else (dq - self._dq_prev) * (1.0 / self.dt)

    @property
    def tasks(self) -> tuple[Task, ...]:
        """The QP's objectives. Assign a new tuple to change them (checked then, not in the step):
        ``ik.tasks = (*ik.tasks, MyTask())``."""
        return self._tasks

    @tasks.setter
    def tasks(self, value) -> None:
        self._replace("_tasks", value)

    def _replace(self, attr: str, value) -> None:
        """Set ``attr`` to ``tuple(value)`` and compose; a definition error leaves it as it was."""
        old = getattr(self, attr)
        setattr(self, attr, tuple(value))
        try:
            self._compose()
        except BaseException:
            setattr(self, attr, old)
            raise

    @property
    def limits(self) -> tuple[Limit, ...]:
        """Its hard limits. Assign a new tuple to add one (a box on dq: its G None); the built-in ones
        (the robot's own joint limits and the workspace) cannot be removed."""
        return self._limits

    @limits.setter
    def limits(self, value) -> None:
        self._replace("_limits", value)

    def _compose(self) -> None:
        """What the step assembles, from :attr:`tasks` and :attr:`limits` (at each assignment of either)."""
        for t in self.tasks:
            if not isinstance(t, Task):
                from .errors import ConfigError

                raise ConfigError("DiffIK.tasks", t, "Task objects (compute_qp_objective)")
        builtin = (*self.box_limits, self.workspace)
        for lim in builtin:
            if not any(lim is x for x in self.limits):
                from .errors import ConfigError

                raise ConfigError("DiffIK.limits", type(lim).__name__, "every built-in limit kept (the robot's own "
                                  "position, velocity, acceleration limits and the workspace): add, do not remove")
        extra_limits = tuple(x for x in self.limits if x not in builtin)
        home = self.configuration(self.model.home, np.zeros(self.model.n)) if extra_limits else None
        for lim in extra_limits:
            if not isinstance(lim, Limit) or lim.compute_qp_inequalities(home, self.dt).G is not None:
                from .errors import ConfigError

                raise ConfigError("DiffIK.limits", lim, "Limit objects whose inequalities are a box on dq (G None); "
                                  "walls in Cartesian space: [workspace] halfspaces")
        self._extra_tasks = tuple(t for t in self.tasks if t is not self.frame_task and t is not self.posture_task)
        self._extra_limits = extra_limits
        # a built-in task taken out of the tuple: the kernel reads zero weights for it
        self._frame_terms = self.frame_task.terms if self.frame_task in self.tasks else _readonly(
            np.zeros(ik_kernel.FRAME_SIZE))
        self._posture_terms = self.posture_task.terms if self.posture_task in self.tasks else _readonly(
            np.zeros(self.posture_task.terms.size))

    def _extras(self, configuration: Configuration, tracking: bool) -> None:
        """The other tasks' objectives and the other limits' boxes, into the assembled QP."""
        if tracking:
            for t in self._extra_tasks:
                obj = t.compute_qp_objective(configuration)
                self._H += obj.H
                self._g += obj.c
        for lim in self._extra_limits:
            ineq = lim.compute_qp_inequalities(configuration, self.dt)  # a box on dq (checked in _compose)
            lo, hi = np.maximum(self._lb, ineq.lower), np.minimum(self._ub, ineq.upper)
            ok = lo <= hi  # an empty box: the robot's own limits win
            self._lb[ok], self._ub[ok] = lo[ok], hi[ok]

    def _box(self, configuration: Configuration) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on dq: the intersection of the three joint limits (``box_limits``).

        Where the state left the feasible set (started outside the limits, or a real robot
        lagging) the bounds cross: there the acceleration limit wins and the joint heads back
        as fast as allowed.
        """
        vel, acc, pos = (lim.compute_qp_inequalities(configuration, self.dt) for lim in self.box_limits)
        slo, shi = np.maximum(vel.lower, pos.lower), np.minimum(vel.upper, pos.upper)  # where the joint may go
        lo, hi = np.maximum(slo, acc.lower), np.minimum(shi, acc.upper)
        bad = lo > hi
        x = np.clip(np.clip(0.0, slo, np.maximum(slo, shi)), acc.lower, acc.upper)
        return np.where(bad, x, lo), np.where(bad, x, hi)

    def problem(self, configuration: Configuration, tracking: bool = True) -> QPProblem:
        """The QP of this tick from its definitions: the tasks' objectives and the limits' inequalities.

        Cost: sum over tasks of || sqrt(W) (J dq - e) ||^2 + damping || dq ||^2 (tracking False:
        || dq ||^2 in a box of gentler deceleration, i.e. brake toward rest). The control path
        computes the same numbers in one compiled call (:meth:`compiled_problem`; tests compare).
        """
        if tracking:
            H, g = self.damping * self._eye, np.zeros(self.model.n)
            for task in self.tasks:
                obj = task.compute_qp_objective(configuration)
                H = H + obj.H
                g = g + obj.c
        else:
            H = self._eye
            g = np.zeros(self.model.n)
        lb, ub = self._box(configuration)
        if not tracking:
            d = self.model.acceleration * self.dt * self.hold_deceleration
            lb = np.minimum(np.maximum(lb, configuration.dq - d), ub)
            ub = np.maximum(np.minimum(ub, configuration.dq + d), lb)
        for lim in self._extra_limits:
            ineq = lim.compute_qp_inequalities(configuration, self.dt)
            lo, hi = np.maximum(lb, ineq.lower), np.minimum(ub, ineq.upper)
            lb, ub = np.where(lo <= hi, lo, lb), np.where(lo <= hi, hi, ub)
        ws = self.workspace.compute_qp_inequalities(configuration, self.dt)
        return QPProblem(H, g, ws.G, ws.lower, ws.upper, lb, ub)

    def _assemble(self, configuration: Configuration, tracking: bool) -> None:
        """The compiled QP assembly into the solver buffers."""
        self._assemble_at(configuration.q, configuration.dq, configuration.ee, tracking, configuration.ddq)

    def _assemble_at(self, q: np.ndarray, dq: np.ndarray, ee: EEKinematics, tracking: bool,
                     ddq: np.ndarray | None) -> None:
        if tracking:
            rot_err, jlog = self.frame_task.orientation_error(ee.rotation)
        else:
            rot_err, jlog = self._zero3, self._eye3
        dv_lo, dv_hi = self.box_limits[1].window(ddq, self.dt)
        ik_kernel.assemble(ee.jacobian, ee.position, rot_err, jlog, q, dq, dv_lo, dv_hi, tracking,
                           self._frame_terms, self._posture_terms, self._const, self._out)
        if self._extra_tasks or self._extra_limits:
            self._extras(Configuration(q, dq, ee, ddq), tracking)

    def compiled_problem(self, configuration: Configuration, tracking: bool = True) -> QPProblem:
        """The QP the control path solves (compiled assembly; equal to :meth:`problem`), as copies."""
        self._assemble(configuration, tracking)
        l = self._l.copy()
        l[l <= -ik_kernel.BIG] = -np.inf
        return QPProblem(self._H.copy(), self._g.copy(), self._C_ws.copy(), l, self._u.copy(),
                         self._lb.copy(), self._ub.copy())

    def step(self, q: np.ndarray, dq: np.ndarray, tracking: bool = True) -> IKResult:
        """One QP; the frame task's target must be set before. Never raises, never NaN."""
        t0 = time.perf_counter()
        ddq = None if self.model.jerk is None else self.previous_acceleration(dq)
        self._dq_prev = dq.copy() if self.model.jerk is not None else None
        self._assemble_at(q, dq, self.model.kinematics(q), tracking, ddq)
        lb, ub = self._lb, self._ub
        t1 = time.perf_counter()
        x = None
        if not tracking:
            # braking: the velocity nearest to rest in the (gentler) box, exact (0 once at rest),
            # unless it would push the EE through a wall: then the QP decides
            x = np.clip(0.0, lb, ub)
            Cx = self._C_ws @ x
            if (Cx > self._u).any() or (Cx < self._l).any():
                x = None
        if x is None:
            x = self._solve()
        t2 = time.perf_counter()
        status = IKStatus.OK
        q_next, dq_next = np.empty(self._n), np.empty(self._n)
        if x is None or not ik_kernel.integrate(x, lb, ub, q, self.dt, self._const, q_next, dq_next):  # _integrate inline
            status = IKStatus.FALLBACK
            self.failures += 1
            # decelerate: the velocity nearest to rest within the box (acceleration limits included)
            if not self._integrate(np.clip(0.0, lb, ub), lb, ub, q, q_next, dq_next):
                x = np.zeros(self.model.n)  # a NaN state: hold still
                self._integrate(x, x, x, np.nan_to_num(q), q_next, dq_next)
        return IKResult(dq_next, q_next, status, t2 - t1, time.perf_counter() - t0)

    def _integrate(self, x, lb, ub, q, q_next, dq_next) -> bool:
        """x clipped to [lb, ub], integrated for dt from q within the position limits (compiled)."""
        return ik_kernel.integrate(x, lb, ub, q, self.dt, self._const, q_next, dq_next)

    SLACK_WEIGHT = 1e6
    PROX_RHO = 1e-9  #: proxsuite's primal proximal parameter for the hard QP (see reset)

    def _solve(self) -> np.ndarray | None:
        """Solve the assembled QP: hard workspace, else soft (joint limits always hard)."""
        x = self._solve_hard()
        if x is None:
            l = np.where(self._l <= -ik_kernel.BIG, -np.inf, self._l)
            x = self._solve_soft(QPProblem(self._H, self._g, self._C_ws, l, self._u, self._lb, self._ub))
            if x is not None:
                self.soft_solves += 1
        return x

    def _solve_soft(self, p: QPProblem) -> np.ndarray | None:
        n, k = len(p.g), len(p.l)
        H = np.zeros((n + k, n + k))
        H[:n, :n] = p.H
        H[n:, n:] = self.SLACK_WEIGHT * np.eye(k)
        g = np.concatenate([p.g, np.full(k, self.SLACK_WEIGHT)])
        I = np.eye(k)
        C = np.block([[p.C, -I], [p.C, I]])  # C dq - s <= u ;  C dq + s >= l
        big = 1e20
        l = np.concatenate([np.full(k, -big), np.maximum(p.l, -big)])
        u = np.concatenate([np.minimum(p.u, big), np.full(k, big)])
        lb = np.concatenate([p.lb, np.zeros(k)])
        ub = np.concatenate([p.ub, np.full(k, big)])
        qp = self._qp_soft
        try:
            qp.init(H, g, None, None, C, l, u, lb, ub)
            qp.solve()
        except Exception as exc:  # noqa: BLE001 - never raise in the control path
            log.warning("proxsuite failed (soft workspace): %s", exc)
            return None
        if qp.results.info.status != self._SOLVED:
            return None
        x = qp.results.x[:n]
        tol = 1e-6
        if not np.isfinite(x).all() or (x < p.lb - tol).any() or (x > p.ub + tol).any():
            return None
        return x.copy()

    def _solve_hard(self) -> np.ndarray | None:
        self.solves += 1
        qp = self._qp
        H, g, C, l, u = self._H, self._g, self._C, self._l_all, self._u_all
        try:
            if not self._initialized:
                qp.init(H, g, None, None, C, l, u)
                # the results' info and x follow the solver's memory: fetched once (~0.3 us each)
                self._info, self._x = qp.results.info, qp.results.x
                self._initialized = True
            else:
                qp.update(H, g, None, None, C, l, u)  # the preconditioner kept (0.2 us less than by keyword)
            qp.solve()
        except Exception as exc:  # noqa: BLE001 - never raise in the control path
            log.warning("proxsuite failed: %s", exc)
            self._initialized = False
            return None
        info = self._info
        if info.status != self._SOLVED:
            log.debug("proxsuite status %s after %d iterations", info.status, info.iter)
            self._initialized = False  # start cold next time
            return None
        # accept only an x that satisfies the hard constraints up to 1e-6: proxsuite's primal
        # residual is the largest violation of its rows (workspace and joint box), unscaled (the
        # tests check it against the constraints); NaN fails the comparison, and integrate()
        # refuses NaN in x
        if not info.pri_res <= 1e-6:
            log.debug("proxsuite: rejected x (primal residual %.3g)", info.pri_res)
            return None
        return self._x  # a view of the solver's memory: used before the next solve

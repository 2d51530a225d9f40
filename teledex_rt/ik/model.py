"""The robot's kinematics for the IK: the Pinocchio model of the controlled chain, its limits resolved
(URDF or controller file, margins), the end effector's pose and Jacobian in the base frame."""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..config import LimitSpec, ModelSpec
from ..errors import ConfigError
from ..models import find_frame, find_model, load_pinocchio
from ..types import readonly as _readonly

log = logging.getLogger(__name__)


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """A slice for contiguous increasing indices, else the index array itself."""
    if len(idx) and (np.diff(idx) == 1).all():
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx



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


def _controlled_model(model, spec: ModelSpec, path: str):
    """The model whose configuration is the controlled joints (checked: each a joint of ``path`` with one
    DoF; locked joints at their values), and its neutral configuration."""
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
    return model, q0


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
        model, q0 = _controlled_model(model, spec, path)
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
        self._set_limits(model, limits)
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

    def _set_limits(self, model, limits: LimitSpec) -> None:
        """The controlled joints' limits: position (the file's, else the URDF's, less the margin),
        velocity (the file's, else the URDF's scaled), acceleration and jerk (the file's)."""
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
        # q as it is where the model has just the controlled joints (no copy), unless it is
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

"""Pinocchio kinematics of a URDF hand: commanded joints, mimic (coupled) joints, point Jacobians.

The commanded joints ``q`` (n,) map to the full Pinocchio configuration by
``q_full = base + E q``: a mimic joint ``m = a * s + b`` of a commanded source
``s`` gets row ``a`` in E and ``b`` in base; joints neither commanded nor
mimic are held at fixed ("locked") values. Position limits of mimic joints
become limits of their source, so one box on ``q`` keeps every joint of the
URDF inside its limits.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

from ..errors import ConfigError
from ..models import ModelError, find_frame, find_model, load_pinocchio
from ..types import readonly as _readonly
from .config import HandConfig

log = logging.getLogger(__name__)


def urdf_mimic_tags(path: str) -> dict[str, tuple[str, float, float]]:
    """``{joint: (source, multiplier, offset)}`` from the URDF's <mimic> tags."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ModelError(f"cannot read {path}: {exc}") from exc
    out = {}
    for j in root.iter("joint"):
        m = j.find("mimic")
        if m is not None and j.get("name") and m.get("joint"):
            out[j.get("name")] = (m.get("joint"), float(m.get("multiplier", 1.0)), float(m.get("offset", 0.0)))
    return out


def _add_frames(model, frames) -> None:
    """The config's extra frames (a parent link/frame and an offset [m] and rotation from it) added to ``model``.

    Raises:
        ConfigError: a name the model already uses, or an unknown parent.
    """
    for fs in frames:
        if any(f.name == fs.name for f in model.frames):
            raise ConfigError(f"frames.{fs.name}", fs.name, "a name not already used by a link or frame of the model")
        parent = find_frame(model, fs.parent, f"frames.{fs.name}.parent")
        pf = model.frames[parent]
        placement = pf.placement * pin.SE3(fs.rotation, np.asarray(fs.xyz, float))
        model.addFrame(pin.Frame(fs.name, pf.parentJoint, parent, placement, pin.FrameType.OP_FRAME))


def _check_commanded(spec, path: str, names: list[str], one_dof: list[str]) -> None:
    """The commanded joints (``model.joints``) checked: 1-DoF joints of the model.

    Raises:
        ConfigError: an unknown joint (the model's are listed) or one of several DoF.
    """
    for jn in spec.joints:
        if jn not in names:
            raise ConfigError("model.joints", jn, f"a joint of {path}: {', '.join(names)}")
        if jn not in one_dof:
            raise ConfigError("model.joints", jn, "a revolute, continuous or prismatic joint (1 DoF)")


def _mimic_map(spec, path: str, one_dof: list[str]) -> dict[str, tuple[str, float, float]]:
    """``{joint: (source, multiplier, offset [rad])}``: the URDF's <mimic> tags (with ``model.urdf_mimic``)
    overridden by ``model.mimic``, on 1-DoF joints only.

    Raises:
        ModelError: the URDF cannot be read. ConfigError: a ``model.mimic`` joint or source that is not a 1-DoF
            joint, or a commanded joint that is a mimic joint.
    """
    mimic = urdf_mimic_tags(path) if spec.urdf_mimic else {}
    for ms in spec.mimic:
        for field, jn in ((f"model.mimic.{ms.joint}", ms.joint), (f"model.mimic.{ms.joint}.source", ms.source)):
            if jn not in one_dof:
                raise ConfigError(field, jn, f"a 1-DoF joint of {path}: {', '.join(one_dof)}")
        mimic[ms.joint] = (ms.source, ms.multiplier, ms.offset)
    for jn in spec.joints:
        if jn in mimic:
            raise ConfigError("model.joints", jn, f"a joint that is not a mimic joint (it follows {mimic[jn][0]}): drop it from the list")
    return {k: v for k, v in mimic.items() if k in one_dof}


def _resolve_mimic(jn: str, mimic: dict[str, tuple[str, float, float]], depth: int = 0) -> tuple[str, float, float]:
    """Root (non-mimic) source of jn: jn = a * root + b (b [rad]).

    Raises:
        ConfigError: a cycle of mimic joints.
    """
    if jn not in mimic:
        return jn, 1.0, 0.0
    if depth > len(mimic):
        raise ConfigError(f"model.mimic.{jn}", mimic[jn], "an acyclic chain of mimic joints")
    src, a, b = mimic[jn]
    root, a2, b2 = _resolve_mimic(src, mimic, depth + 1)
    return root, a * a2, a * b2 + b


def _locked_values(model, locked: dict, one_dof: list[str], col: dict[str, int], mimic: dict) -> dict[str, float]:
    """``{joint: value [rad or m]}`` of the 1-DoF joints neither commanded (``col``) nor mimic: ``model.locked``,
    else 0 clipped to the joint's limits.

    Raises:
        ConfigError: a ``model.locked`` joint that is commanded, mimic or not a 1-DoF joint.
    """
    for jn, val in locked.items():
        if jn not in one_dof or jn in col or jn in mimic:
            raise ConfigError(f"model.locked.{jn}", val,
                              f"a 1-DoF joint of the URDF that is neither commanded nor mimic: "
                              f"{', '.join(j for j in one_dof if j not in col and j not in mimic) or '(none)'}")
    lo_u = model.lowerPositionLimit
    hi_u = model.upperPositionLimit
    locked_val = {}
    for jn in one_dof:
        if jn in col or jn in mimic:
            continue
        iq = model.joints[model.getJointId(jn)].idx_q
        locked_val[jn] = locked.get(jn, float(np.clip(0.0, lo_u[iq], hi_u[iq])))
    return locked_val


def _coupling(model, n: int, one_dof: list[str], col: dict[str, int], mimic: dict, locked_val: dict[str, float]):
    """``(base, E, mimic_in_use)`` of ``q_full = base + E q`` for ``n`` commanded joints (see the module docstring): ``base`` (nq,)
    [rad or m] holds the locked values and the mimic offsets, ``E`` (nv, n) the mimic multipliers; a mimic
    joint whose root source is locked is fixed in ``base``. ``mimic_in_use``: ``{joint: (commanded root,
    a, b)}``.

    Raises:
        ConfigError: a cycle of mimic joints.
    """
    base = pin.neutral(model)
    E = np.zeros((model.nv, n))
    for jn, v in locked_val.items():
        base[model.joints[model.getJointId(jn)].idx_q] = v
    in_use = {}
    for jn in one_dof:
        j = model.joints[model.getJointId(jn)]
        if jn in col:
            E[j.idx_v, col[jn]] = 1.0
        elif jn in mimic:
            root, a, b = _resolve_mimic(jn, mimic)
            if root in col:
                E[j.idx_v, col[root]] = a
                base[j.idx_q] = b
                in_use[jn] = (root, a, b)
            else:
                base[j.idx_q] = a * locked_val.get(root, 0.0) + b
    return base, E, in_use


class HandModel:
    """The hand's kinematics restricted to its commanded joints.

    Attributes:
        n: Number of commanded joints.
        joint_names: Their names (the order of every q).
        full_joint_names: Every 1-DoF joint of the URDF, Pinocchio order (the order of :meth:`full_q`).
        lower, upper: Position limits of the commanded joints [rad] (mimic limits and the margin included).
        velocity: Velocity limits [rad/s].
        home: Open pose [rad], inside the limits.
        mimic: ``{joint: (source, multiplier, offset)}`` in use.
    """

    def __init__(self, config: HandConfig):
        spec = config.model
        path = find_model(spec.source, spec.base_dir)
        model = load_pinocchio(path)
        self.path = path
        names = [model.names[i] for i in range(1, model.njoints)]
        one_dof = [jn for jn in names if model.joints[model.getJointId(jn)].nq == 1 and model.joints[model.getJointId(jn)].nv == 1]
        _add_frames(model, config.frames)

        # ---- commanded, mimic, locked joints
        _check_commanded(spec, path, names, one_dof)
        mimic = _mimic_map(spec, path, one_dof)
        self.model = model
        self.data = model.createData()
        self.n = len(spec.joints)
        self.joint_names = tuple(spec.joints)
        self.full_joint_names = tuple(one_dof)
        self._full_idx_q = np.array([model.joints[model.getJointId(jn)].idx_q for jn in one_dof])
        col = {jn: i for i, jn in enumerate(spec.joints)}
        locked_val = _locked_values(model, spec.locked, one_dof, col, mimic)
        self._base, self._E, self.mimic = _coupling(model, self.n, one_dof, col, mimic, locked_val)
        self._idx_q = np.array([model.joints[model.getJointId(jn)].idx_q for jn in spec.joints])
        self._idx_v = np.array([model.joints[model.getJointId(jn)].idx_v for jn in spec.joints])
        self._plain = not self.mimic  # no coupling: columns of the full Jacobian are enough
        self._q_full = self._base.copy()

        # ---- limits and home
        lo, hi, vel_urdf = self._joint_limits(config.limits, col)
        self.lower = _readonly(lo)
        self.upper = _readonly(hi)
        self.velocity = _readonly(self._velocity_limits(config.limits, vel_urdf))
        self.home = _readonly(self._checked_home(spec.home, lo, hi))

        self._R_base_T, self._t_base = self._base_placement(spec.base_frame, col)
        self._points: list[int] = []
        self._moving: np.ndarray = np.zeros(0, dtype=bool)
        self._names: list[str] = []

    def _joint_limits(self, lim, col: dict[str, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(lower, upper, velocity)`` of the commanded joints: position limits [rad], the URDF's (or the
        file's), then every mimic child's, then the margin; the URDF's velocity limits [rad/s], narrowed by
        every mimic child's.

        Raises:
            ConfigError: a non-finite or empty range.
        """
        model = self.model
        lo_u = model.lowerPositionLimit
        hi_u = model.upperPositionLimit
        lo = (lim.lower if lim.lower is not None else lo_u[self._idx_q]).copy()
        hi = (lim.upper if lim.upper is not None else hi_u[self._idx_q]).copy()
        vel_urdf = model.velocityLimit[self._idx_v].copy()
        for jn, (root, a, b) in self.mimic.items():
            iq = model.joints[model.getJointId(jn)].idx_q
            k = col[root]
            if a == 0.0:
                continue
            l2, h2 = (lo_u[iq] - b) / a, (hi_u[iq] - b) / a
            if a < 0:
                l2, h2 = h2, l2
            lo[k] = max(lo[k], l2)
            hi[k] = min(hi[k], h2)
            vm = model.velocityLimit[model.joints[model.getJointId(jn)].idx_v]
            if np.isfinite(vm) and vm > 0:
                vel_urdf[k] = min(vel_urdf[k], vm / abs(a)) if vel_urdf[k] > 0 else vm / abs(a)
        lo = lo + lim.margin
        hi = hi - lim.margin
        bad = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi < lo)
        if bad.any():
            j = int(np.argmax(bad))
            raise ConfigError("limits.lower/upper", [float(lo[j]), float(hi[j])],
                              f"finite limits with lower <= upper (margin {lim.margin} rad, mimic joints included) "
                              f"for joint {self.joint_names[j]}: set them in [limits]")
        return lo, hi, vel_urdf

    def _velocity_limits(self, lim, vel_urdf: np.ndarray) -> np.ndarray:
        """The velocity limits [rad/s]: the file's (a warning where above the URDF's ``vel_urdf``), else the URDF's.

        Raises:
            ConfigError: no limits in the file and a joint without a positive one in the URDF.
        """
        urdf_ok = np.isfinite(vel_urdf) & (vel_urdf > 0)
        if lim.velocity is None:
            if not urdf_ok.all():
                j = int(np.argmin(urdf_ok))
                raise ConfigError("limits.velocity", None,
                                  f"positive limits [rad/s]: the URDF has none for joint {self.joint_names[j]}")
            return vel_urdf.copy()
        vel = lim.velocity.copy()
        over = urdf_ok & (vel > vel_urdf)
        if over.any():
            j = int(np.argmax(over))
            log.warning("limits.velocity %.3g rad/s exceeds the URDF's %.3g rad/s for joint %s (and maybe others)",
                        vel[j], vel_urdf[j], self.joint_names[j])
        return vel

    def _checked_home(self, home, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The home pose [rad] (a copy): ``model.home``, else 0 clipped to the limits ``lo``, ``hi`` [rad].

        Raises:
            ConfigError: a home outside the limits.
        """
        home = home if home is not None else np.clip(np.zeros(self.n), lo, hi)
        outside = (home < lo) | (home > hi)
        if outside.any():
            j = int(np.argmax(outside))
            raise ConfigError("model.home", home.tolist(),
                              f"inside the limits (joint {self.joint_names[j]}: [{lo[j]:.4f}, {hi[j]:.4f}] rad)")
        return np.array(home, dtype=float)

    def _base_placement(self, base_frame: str, col: dict[str, int]):
        """``(R_T, t)``: the transposed rotation and the translation [m] of the base frame in the world, or
        ``(None, None)`` for none or an identity placement. The base frame is fixed to the universe, or a
        subtree's root whose ancestors are all held (a hand inside an arm's URDF: the arm's joints are
        locked, so the palm does not move either).

        Raises:
            ConfigError: an unknown frame, or one a commanded or mimic joint moves.
        """
        if not base_frame:
            return None, None
        model = self.model
        fb = find_frame(model, base_frame, "model.base_frame")
        j, moving = model.frames[fb].parentJoint, []
        while j > 0:
            jn = model.names[j]
            if jn in col or jn in self.mimic:
                moving.append(jn)
            j = model.parents[j]
        if moving:
            raise ConfigError("model.base_frame", base_frame,
                              "a frame no commanded joint moves (the palm, or the root link); "
                              f"it moves with {', '.join(moving)}")
        pin.framesForwardKinematics(model, self.data, self._base)
        M = self.data.oMf[fb]
        if M.isIdentity(1e-12):
            return None, None
        return M.rotation.T.copy(), M.translation.copy()

    # ------------------------------------------------------------------ joints
    def full_q(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration (nq,) of commanded joints q (n,) [rad] (mimic and locked joints filled in)."""
        qf = self._q_full
        if self._plain:
            qf[self._idx_q] = q
        else:
            qf[:] = self._base + self._E @ q  # nq == nv for the 1-DoF joints involved
        return qf

    def full_joints(self, q: np.ndarray) -> np.ndarray:
        """Values [rad] of :attr:`full_joint_names` for commanded joints q (a copy)."""
        return self.full_q(q)[self._full_idx_q].copy()

    def full_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """URDF limits of :attr:`full_joint_names` [rad]."""
        return (self.model.lowerPositionLimit[self._full_idx_q].copy(),
                self.model.upperPositionLimit[self._full_idx_q].copy())

    # ------------------------------------------------------------------ points
    def add_point(self, name: str, field: str) -> int:
        """Register a link/frame whose position the solver needs; returns its row in :meth:`points`."""
        if name in self._names:
            return self._names.index(name)
        fid = find_frame(self.model, name, field)
        self._names.append(name)
        self._points.append(fid)
        # a frame on the universe (the palm of a fixed hand) never moves: no Jacobian to compute
        self._moving = np.array([self.model.frames[f].parentJoint != 0 for f in self._points])
        self._moving_ids = [f for f, mv in zip(self._points, self._moving) if mv]
        self._moving_rows = np.flatnonzero(self._moving)
        self._moving_pairs = list(zip(self._moving_rows.tolist(), self._moving_ids))
        pin.framesForwardKinematics(self.model, self.data, self._base)
        self._P = np.array([self.data.oMf[f].translation for f in self._points])  # static rows stay valid
        self._J = np.zeros((len(self._points), 3, self.n))
        return len(self._points) - 1

    def point_joints(self, row: int) -> np.ndarray:
        """Boolean mask (n,) of the commanded joints that move registered point ``row``."""
        f = self.model.frames[self._points[row]]
        mask = np.zeros(self.n, dtype=bool)
        for jid in self.model.supports[f.parentJoint]:
            if jid == 0:
                continue
            iv = self.model.joints[jid].idx_v
            if iv >= 0 and self.model.joints[jid].nv:
                mask |= np.abs(self._E[iv:iv + self.model.joints[jid].nv]).sum(axis=0) != 0
        return mask

    @property
    def point_names(self) -> tuple[str, ...]:
        return tuple(self._names)

    def _to_base(self, P: np.ndarray, J: np.ndarray | None):
        if self._R_base_T is None:
            return P, J
        P = (P - self._t_base) @ self._R_base_T.T
        if J is not None:
            J = np.einsum("ij,kjn->kin", self._R_base_T, J)
        return P, J

    def frame_positions(self, names, q: np.ndarray) -> np.ndarray:
        """Positions (len(names), 3) [m] of any links/frames at q, base frame (not registered with the solver).

        Raises:
            ConfigError: an unknown name (the message lists the frames).
        """
        ids = [find_frame(self.model, nm, "frame") for nm in names]
        pin.framesForwardKinematics(self.model, self.data, self.full_q(q))
        P = np.array([self.data.oMf[f].translation for f in ids]).reshape(len(ids), 3)
        return self._to_base(P, None)[0]

    def points(self, q: np.ndarray) -> np.ndarray:
        """Positions (k, 3) [m] of the registered points in the base frame at q."""
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, self.full_q(q))
        P = np.array([pin.updateFramePlacement(m, d, f).translation for f in self._points])
        return self._to_base(P, None)[0]

    @property
    def moving_rows(self) -> np.ndarray:
        """Rows of :meth:`points` that move with the joints (the others are fixed to the base)."""
        return self._moving_rows

    def points_moving_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (k, 3) [m] and the Jacobians (km, 3, n) [m/rad] of the :attr:`moving_rows` only.

        The solver's hot path (no zero rows for the fixed points). The position array is a
        buffer reused by the next call.
        """
        P, Jm = self._moving_pass(q)
        Jm = Jm[:, :, self._idx_v] if self._plain else Jm @ self._E
        if self._R_base_T is not None:
            return self._to_base(P, Jm)
        return P, Jm

    def _moving_pass(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One Pinocchio pass: every point's position into the buffer, and the moving points'
        Jacobians (km, 3, nv) over all model velocities, world-aligned."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, self.full_q(q))
        P = self._P
        ufp = pin.updateFramePlacement
        gfj = pin.getFrameJacobian
        lwa = pin.LOCAL_WORLD_ALIGNED
        Jm = []
        for row, f in self._moving_pairs:
            P[row] = ufp(m, d, f).translation
            Jm.append(gfj(m, d, f, lwa)[:3])
        return P, np.array(Jm).reshape(len(Jm), 3, m.nv)

    def points_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (k, 3) [m] and their Jacobians (k, 3, n) [m/rad] w.r.t. the commanded joints, base frame.

        Both arrays are buffers reused by the next call: copy them to keep them.
        """
        P, Jm = self._moving_pass(q)
        J = self._J
        if len(Jm):
            J[self._moving_rows] = Jm[:, :, self._idx_v] if self._plain else Jm @ self._E
        return self._to_base(P, J)

"""A simulated robot: a MuJoCo model stepped by its commands.

Each :meth:`MujocoRobot.send_command` sets the position actuators' ``ctrl`` to
``q`` (and the velocity actuators' to ``dq``) and steps the physics for
``control_dt`` (``round(control_dt / timestep)`` steps), so simulated time
advances exactly with the commands: the control loop is the clock.

Thread-safety: one thread owns a ``MujocoRobot`` (its model, data and renderer);
nothing is locked. Share it across threads only under your own lock.

Rendering is offscreen through :class:`teledex_rt.robot.render.Offscreen`; without a display set
``MUJOCO_GL=egl`` before ``mujoco`` is first imported (the tests and the demo do).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from .base import Robot, RobotError, RobotState
from .mujoco_scene import HOME_KEY, SCENE_CAMERA, TARGET_BODY, position_actuator_name, velocity_actuator_name
from .render import Offscreen

log = logging.getLogger(__name__)


def _find_actuator(m, joint_id: int, preferred: str, kind: str) -> int:
    """Id of the position (``kind="pos"``) or velocity (``"vel"``) servo on a joint, or -1."""
    import mujoco

    aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, preferred)
    candidates = ([aid] if aid >= 0 else []) + list(range(m.nu))
    for a in candidates:
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or m.actuator_trnid[a, 0] != joint_id:
            continue
        if m.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED or m.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE:
            continue
        g, b = m.actuator_gainprm[a, 0], m.actuator_biasprm[a]
        if m.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_AFFINE or g == 0:
            continue
        if kind == "pos" and math.isclose(b[1], -g) and b[0] == 0:
            return a
        if kind == "vel" and b[0] == 0 and b[1] == 0 and math.isclose(b[2], -g):
            return a
    return -1


class MujocoRobot(Robot):
    """A :class:`Robot` simulated by MuJoCo, usually on a model from
    :func:`teledex_rt.robot.mujoco_scene.build_scene`.

    Args:
        model: The :class:`mujoco.MjModel`. Each joint in ``joint_names`` needs a
            position servo (``build_scene`` adds ``pos_<joint>``); a velocity servo
            (``vel_<joint>``) is optional and receives ``dq``.
        joint_names: The commanded hinge/slide joints, in command order.
        control_dt: Time one command is applied for [s]; a whole multiple of
            ``model.opt.timestep`` (within 1e-9 s).
        lower: Lower position limits [rad or m]; default: the joint ranges (the
            position actuators' ``ctrlrange`` where tighter), ``-inf`` for an
            unlimited joint. Must lie inside that default.
        upper: Upper position limits [rad or m]; same rules.

    One thread owns a ``MujocoRobot``: nothing is locked (see the module docstring).

    Raises:
        ConfigError: unknown joints (the valid names are listed), a joint without a
            position servo, a ``control_dt`` that is not a multiple of the timestep,
            limits outside the model's.
    """

    def __init__(self, model, joint_names: Sequence[str], control_dt: float,
                 lower: Sequence[float] | None = None, upper: Sequence[float] | None = None):
        import mujoco

        if not isinstance(model, mujoco.MjModel):
            raise ConfigError("model", type(model).__name__, "a mujoco.MjModel (see build_scene)")
        names = tuple(joint_names) if not isinstance(joint_names, str) else ()
        if not names:
            raise ConfigError("joint_names", joint_names, "a non-empty sequence of joint names")
        one_dof = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        valid = [model.joint(j).name for j in range(model.njnt) if int(model.jnt_type[j]) in one_dof]
        jids, pos_ids, vel_ids = [], [], []
        for name in names:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) if isinstance(name, str) else -1
            if jid < 0 or int(model.jnt_type[jid]) not in one_dof:
                raise ConfigError("joint_names", name, f"a hinge or slide joint of the model: {', '.join(valid)}")
            a = _find_actuator(model, jid, position_actuator_name(name), "pos")
            if a < 0:
                raise ConfigError("joint_names", name, "joints that have a position actuator "
                                  "(build the model with teledex_rt.robot.build_scene)")
            jids.append(jid)
            pos_ids.append(a)
            vel_ids.append(_find_actuator(model, jid, velocity_actuator_name(name), "vel"))

        ts = float(model.opt.timestep)
        try:
            cdt = float(control_dt)
        except (TypeError, ValueError):
            cdt = float("nan")
        steps = round(cdt / ts) if math.isfinite(cdt) and cdt > 0 else 0
        if steps < 1 or abs(steps * ts - cdt) > 1e-9:
            raise ConfigError("control_dt", control_dt, f"a positive whole multiple of the model timestep {ts:g} s")

        lo_m = np.full(len(names), -np.inf)
        hi_m = np.full(len(names), np.inf)
        for i, (jid, a) in enumerate(zip(jids, pos_ids)):
            if model.jnt_limited[jid]:
                lo_m[i], hi_m[i] = model.jnt_range[jid]
            if model.actuator_ctrllimited[a]:
                lo_m[i] = max(lo_m[i], model.actuator_ctrlrange[a, 0])
                hi_m[i] = min(hi_m[i], model.actuator_ctrlrange[a, 1])
        lo = lo_m if lower is None else lower
        hi = hi_m if upper is None else upper
        super().__init__(names, lo, hi)
        if (self.lower < lo_m - 1e-12).any() or (self.upper > hi_m + 1e-12).any():
            raise ConfigError("lower/upper", (list(self.lower), list(self.upper)),
                              f"inside the model's limits lower >= {list(lo_m)}, upper <= {list(hi_m)}")

        self._model = model
        self._data = None
        self._renderer = None
        self._control_dt = steps * ts
        self._steps = steps
        self._qadr = np.array([model.jnt_qposadr[j] for j in jids])
        self._vadr = np.array([model.jnt_dofadr[j] for j in jids])
        self._pos_ids = np.array(pos_ids)
        has_vel = np.array([v >= 0 for v in vel_ids])
        self._vel_rows = np.flatnonzero(has_vel)
        self._vel_ids = np.array([v for v in vel_ids if v >= 0], dtype=int)
        self._kinematics_stale = True
        self._warn_count = 0

    # ---- properties -------------------------------------------------------------------------

    @property
    def model(self):
        """The :class:`mujoco.MjModel`."""
        return self._model

    @property
    def data(self):
        """The :class:`mujoco.MjData` (None when not connected); owned by this robot's thread."""
        return self._data

    @property
    def control_dt(self) -> float:
        """Simulated time one command lasts [s]."""
        return self._control_dt

    @property
    def substeps(self) -> int:
        """Physics steps per command."""
        return self._steps

    # ---- Robot hooks ---------------------------------------------------------------------------

    def _connect(self) -> None:
        import mujoco

        m = self._model
        d = mujoco.MjData(m)
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY)
        if key >= 0:
            mujoco.mj_resetDataKeyframe(m, d, key)
        else:
            mujoco.mj_resetData(m, d)
        # hold where the robot is, so ctrl agrees with the base class's held command
        d.ctrl[self._pos_ids] = np.clip(d.qpos[self._qadr], self.lower, self.upper)
        d.ctrl[self._vel_ids] = 0.0
        mujoco.mj_forward(m, d)
        self._data = d
        self._kinematics_stale = False
        self._warn_count = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)

    def _disconnect(self) -> None:
        if self._renderer is not None:
            try:
                self._renderer.close()
            finally:
                self._renderer = None
        self._data = None

    @property
    def sim_state_size(self) -> int:
        return int(self._model.nq + self._model.nv)

    def sim_state(self):
        """MuJoCo's qpos then qvel (a copy)."""
        import numpy as np

        return np.concatenate([self._data.qpos, self._data.qvel])

    def _read_state(self) -> RobotState:
        d = self._data
        return RobotState(t=d.time, q=d.qpos[self._qadr], dq=d.qvel[self._vadr])

    def _write_command(self, q: np.ndarray, dq: np.ndarray) -> None:
        import mujoco

        m, d = self._model, self._data
        d.ctrl[self._pos_ids] = q
        d.ctrl[self._vel_ids] = dq[self._vel_rows]
        for _ in range(self._steps):
            mujoco.mj_step(m, d)
        self._kinematics_stale = True
        bad = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        if bad != self._warn_count or not np.isfinite(d.qpos).all():
            self._warn_count = bad
            raise RobotError(
                f"the MuJoCo simulation diverged at t={d.time:.4f} s (MuJoCo reset the state); the gains are "
                f"too stiff for the timestep {m.opt.timestep:g} s: lower kp, add armature or shorten the timestep; "
                "then disconnect() and connect() again")

    # ---- MuJoCo extras -------------------------------------------------------------------------

    def _forward(self) -> None:
        import mujoco

        if self._kinematics_stale:
            mujoco.mj_forward(self._model, self._data)
            self._kinematics_stale = False

    def set_target(self, pos: Sequence[float], quat_wxyz: Sequence[float] | None = None) -> None:
        """Move the ``target`` mocap marker to ``pos`` [m] (world) with orientation ``quat_wxyz``
        (unit quaternion, w first; None keeps the current one).

        Raises:
            RobotError: not connected, or the model has no ``target`` mocap body.
            ConfigError: ``pos`` is not 3 finite numbers or ``quat_wxyz`` not 4 with a non-zero norm.
        """
        self._require_connected("set_target()")
        m = self._model
        import mujoco

        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TARGET_BODY)
        if bid < 0 or m.body_mocapid[bid] < 0:
            raise RobotError(f"the model has no {TARGET_BODY!r} mocap body: "
                             "build it with build_scene(..., marker=True)")
        p = np.asarray(pos, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ConfigError("set_target.pos", pos, "3 finite numbers [m]")
        mid = m.body_mocapid[bid]
        self._data.mocap_pos[mid] = p
        if quat_wxyz is not None:
            qa = np.asarray(quat_wxyz, dtype=float)
            norm = float(np.linalg.norm(qa)) if qa.shape == (4,) else float("nan")
            if not (math.isfinite(norm) and norm > 1e-9):
                raise ConfigError("set_target.quat_wxyz", quat_wxyz, "4 finite numbers (w, x, y, z), non-zero norm")
            self._data.mocap_quat[mid] = qa / norm
        self._kinematics_stale = True

    def ee_position(self, name: str) -> np.ndarray:
        """World position [m], shape (3,), of a site (looked up first) or a body.

        Raises:
            RobotError: not connected.
            ConfigError: no site or body of that name (the valid names are listed).
        """
        import mujoco

        self._require_connected("ee_position()")
        m = self._model
        self._forward()
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name) if isinstance(name, str) else -1
        if sid >= 0:
            return self._data.site_xpos[sid].copy()
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name) if isinstance(name, str) else -1
        if bid >= 0:
            return self._data.xpos[bid].copy()
        sites = [m.site(i).name for i in range(m.nsite)]
        bodies = [m.body(i).name for i in range(m.nbody)]
        raise ConfigError("ee_position.name", name, f"a site ({', '.join(sites) or 'none'}) "
                          f"or a body ({', '.join(bodies)})")

    def render(self, camera: str | int = SCENE_CAMERA, width: int = 640, height: int = 480) -> np.ndarray:
        """An offscreen image of the current state, shape (height, width, 3), uint8.

        Args:
            camera: A camera name, a camera id, or -1 for MuJoCo's free camera.
            width: Image width [px], at most the model's ``offwidth``.
            height: Image height [px], at most the model's ``offheight``.

        Raises:
            RobotError: not connected, or no OpenGL context (set ``MUJOCO_GL=egl``; on Debian
                ``apt-get install libegl1``).
            ConfigError: unknown camera (the names are listed) or a size over the model's offscreen buffer.
        """
        import mujoco

        self._require_connected("render()")
        m = self._model
        cams = [m.camera(i).name for i in range(m.ncam)]
        if isinstance(camera, str):
            cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam < 0:
                raise ConfigError("render.camera", camera, f"a camera of the model: {', '.join(cams) or 'none'} "
                                  "(or -1 for the free camera)")
        elif isinstance(camera, (int, np.integer)) and -1 <= int(camera) < m.ncam:
            cam = int(camera)
        else:
            raise ConfigError("render.camera", camera, f"a camera name ({', '.join(cams) or 'none'}), "
                              f"an id below {m.ncam}, or -1")
        offw, offh = int(m.vis.global_.offwidth), int(m.vis.global_.offheight)
        for fname, v, lim in (("render.width", width, offw), ("render.height", height, offh)):
            if not isinstance(v, (int, np.integer)) or not 1 <= int(v) <= lim:
                raise ConfigError(fname, v, f"an integer in [1, {lim}] (the model's offscreen buffer)")
        r = self._renderer
        if r is not None and (r.width, r.height) != (int(width), int(height)):
            r.close()
            self._renderer = r = None
        if r is None:
            self._renderer = r = Offscreen(m, int(width), int(height))
        self._forward()
        return r.render(self._data, cam)


@dataclass(frozen=True)
class SceneContacts:
    """What :func:`scene_contacts` found.

    Attributes:
        floor_z: Height of the scene's ``floor`` geom, world z [m] (negative: the floor was put below the
            robot's root, e.g. under a humanoid's legs); None when the model has no ``floor`` geom.
        pairs: The pairs of bodies in contact, each pair's names sorted (``"world"`` for the world body),
            the pairs sorted.
    """

    floor_z: float | None
    pairs: tuple[tuple[str, str], ...]


def scene_contacts(robot: MujocoRobot) -> SceneContacts:
    """The floor's height and the contacts of a connected robot's scene in its current state (after
    ``connect()``: the home keyframe), kinematics and contacts recomputed first (``mj_forward``; simulated
    time does not advance). Onboarding's MuJoCo check (``teledex-rt robot``) reads it at home.

    Raises:
        RobotError: not connected.
    """
    import mujoco

    robot._require_connected("scene_contacts()")
    m, d = robot.model, robot.data
    mujoco.mj_forward(m, d)
    fid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    pairs = set()
    for c in d.contact[:d.ncon]:
        b1, b2 = m.body(m.geom_bodyid[c.geom1]).name, m.body(m.geom_bodyid[c.geom2]).name
        pairs.add(tuple(sorted((b1 or "world", b2 or "world"))))
    return SceneContacts(floor_z=float(m.geom_pos[fid][2]) if fid >= 0 else None, pairs=tuple(sorted(pairs)))

"""Build a MuJoCo scene around any robot model (URDF or MJCF).

:func:`build_scene` loads the robot, then adds with :class:`mujoco.MjSpec`:

- a checkered floor plane, a gradient skybox and two directional lights;
- per commanded joint ``j``: a position actuator ``pos_j`` (gain ``kp``,
  ``ctrlrange`` = the joint range) and a velocity actuator ``vel_j`` (gain
  ``kv``), so the joint torque is ``kp (q_ref - q) + kv (dq_ref - dq)``;
  the velocity term is integrated implicitly (integrator ``implicitfast``);
- per other hinge/slide joint of the robot that no actuator drives (panda
  fingers, so100 gripper): a position actuator ``hold_j`` holding its home
  value (critically damped, ``dampratio=1``, gain ``min(kp)`` capped for
  stability);
- a mocap body ``target`` (translucent sphere and three short RGB axes, no
  collision) to show the end-effector target;
- a fixed camera ``scene`` framing the robot at its home pose;
- a keyframe ``home``: ``qpos`` = ``home_q`` on the commanded joints (the model's
  ``qpos0`` elsewhere), ``ctrl`` holding that pose, the target at the tip of
  the commanded chain.

Gravity stays on; a URDF's root link is welded to the world (MuJoCo's URDF
import adds no free joint). A URDF is prepared for MuJoCo first:
``package://``, ``file://`` and relative mesh paths become absolute; a mesh
MuJoCo cannot read (``.dae``...) is swapped for the STL of the same name in the
model's ``collision`` mesh folder (``meshes/visual/link0.dae`` ->
``meshes/collision/link0.stl``), or next to it, or the link's own collision
mesh, else that geom is dropped (logged); visual geoms are kept
(``discardvisual="false"``), inertias fixed (``balanceinertia="true"``; one with an eigenvalue <= 0 made a small positive diagonal, logged), static
bodies kept (``fusestatic="false"``, so frames like ``panda_hand_tcp`` exist);
URDF ``effort`` limits become joint actuator-force limits [N m or N]; collision
geoms of a link that has visual geoms are moved to group 3 (hidden in
renders). Self-collision is off by default for a URDF (``self_collision``):
the convex hulls MuJoCo uses for link meshes overlap at the joints of these
models (panda link5/link7, so100 base/shoulder at rest); the robot still
collides with the floor and with anything else added to the scene. An MJCF
(``.xml``) is taken as is (its own collision setup, groups and limits) plus the
same additions; its actuators on commanded joints are replaced by ours.
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from ..models import ModelError, find_model, resolve_uri, urdf_with_absolute_meshes

log = logging.getLogger(__name__)

TARGET_BODY = "target"
SCENE_CAMERA = "scene"
HOME_KEY = "home"

_READABLE_MESH = (".stl", ".obj", ".msh")
_COMPILER = {"discardvisual": "false", "balanceinertia": "true", "fusestatic": "false", "strippath": "false"}
# an explicit position gain is stable with a semi-implicit step when omega * dt = sqrt(kp / I) * dt is small
_STABLE_OMEGA_DT = 0.5


def position_actuator_name(joint: str) -> str:
    """Name of the position actuator :func:`build_scene` adds for a commanded joint."""
    return f"pos_{joint}"


def velocity_actuator_name(joint: str) -> str:
    """Name of the velocity actuator :func:`build_scene` adds for a commanded joint."""
    return f"vel_{joint}"


def hold_actuator_name(joint: str) -> str:
    """Name of the position actuator holding a joint that is not commanded."""
    return f"hold_{joint}"


# ---- argument checks --------------------------------------------------------------------------


def _per_joint(fieldname: str, value, n: int, *, positive: bool, unit: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is not None and a.ndim == 0:
        a = np.full(n, float(a))
    ok = a is not None and a.shape == (n,) and np.isfinite(a).all() and ((a > 0).all() if positive else (a >= 0).all())
    if not ok:
        sign = "> 0" if positive else ">= 0"
        raise ConfigError(fieldname, value, f"a finite number {sign} {unit} or {n} of them (one per joint)")
    return a


def _check_names(joint_names) -> tuple[str, ...]:
    names = tuple(joint_names) if not isinstance(joint_names, str) else ()
    if not names or not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
        raise ConfigError("joint_names", joint_names, "a non-empty sequence of unique joint names")
    return names


# ---- loading ----------------------------------------------------------------------------------


def _mesh_alternative(fn: str, link_collision_meshes: Sequence[str]) -> str | None:
    """A readable mesh to use instead of ``fn`` (a format MuJoCo cannot read), or None."""
    folder, base = os.path.split(fn)
    stem = os.path.splitext(base)[0]
    candidates = []
    for ext in (".stl", ".STL", ".obj"):
        candidates.append(os.path.join(os.path.dirname(folder), "collision", stem + ext))
        candidates.append(os.path.join(folder, stem + ext))
    candidates += [c for c in link_collision_meshes if os.path.splitext(c)[1].lower() in _READABLE_MESH]
    for c in candidates:
        if os.path.isfile(c):
            return c
    return None


def prepare_urdf(path: str) -> tuple[str, dict[str, float]]:
    """The URDF's text made loadable by MuJoCo, and its joint effort limits.

    See the module docstring for what is changed.

    Returns:
        ``(xml_text, efforts)``: the URDF text and ``{joint name: effort limit [N m or N]}``
        for joints with a positive ``<limit effort=...>``.

    Raises:
        ModelError: the file is not XML or its root is not ``<robot>``.
    """
    text = urdf_with_absolute_meshes(path)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ModelError(f"cannot load robot model {path}: not valid XML ({e})") from None
    if root.tag != "robot":
        raise ModelError(f"cannot load robot model {path}: the root element is <{root.tag}>, a URDF has <robot>")
    base_dir = os.path.dirname(os.path.abspath(path))
    for link in root.findall("link"):
        coll = [resolve_uri(m.get("filename", ""), base_dir) for m in link.findall("collision/geometry/mesh")]
        for kind in ("visual", "collision"):
            for el in list(link.findall(kind)):
                mesh = el.find("geometry/mesh")
                if mesh is None:
                    continue
                fn = resolve_uri(mesh.get("filename", ""), base_dir)
                if os.path.splitext(fn)[1].lower() in _READABLE_MESH:
                    mesh.set("filename", fn)
                    continue
                alt = _mesh_alternative(fn, coll)
                if alt is not None:
                    log.debug("link %s: %s mesh %s -> %s", link.get("name"), kind, fn, alt)
                    mesh.set("filename", alt)
                else:
                    log.warning("link %s: MuJoCo cannot read the %s mesh %s and no STL/OBJ of that name was "
                                "found: that %s geom is dropped", link.get("name"), kind, fn, kind)
                    link.remove(el)
    for link in root.findall("link"):
        _repair_inertia(link)
    efforts: dict[str, float] = {}
    for joint in root.findall("joint"):
        lim = joint.find("limit")
        try:
            effort = float(lim.get("effort", "0")) if lim is not None else 0.0
        except ValueError:
            effort = 0.0
        if effort > 0 and math.isfinite(effort) and joint.get("name"):
            efforts[joint.get("name")] = effort
    mj = root.find("mujoco")
    if mj is None:
        mj = ET.Element("mujoco")
        root.insert(0, mj)
    comp = mj.find("compiler")
    if comp is None:
        comp = ET.SubElement(mj, "compiler")
    for k, v in _COMPILER.items():
        comp.set(k, v)
    return ET.tostring(root, encoding="unicode"), efforts


def _repair_inertia(link) -> None:
    """A URDF inertia MuJoCo rejects (an eigenvalue <= 0: Tiago's antenna links) made a small positive
    diagonal, logged. ``balanceinertia`` repairs the triangle inequality only."""
    el = link.find("inertial/inertia")
    if el is None:
        return
    try:
        v = {k: float(el.get(k, "0")) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
        mass = float(link.find("inertial/mass").get("value", "0")) if link.find("inertial/mass") is not None else 0.0
    except ValueError:
        return
    I = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]], [v["ixz"], v["iyz"], v["izz"]]])
    eig = np.linalg.eigvalsh(I) if np.all(np.isfinite(I)) else np.array([-1.0])
    full = any(v[k] != 0.0 for k in ("ixy", "ixz", "iyz"))  # MuJoCo checks a full inertia's eigenvalues
    if mass <= 0.0 or eig.min() > 1e-12 or (not full and eig.min() >= 0.0):
        return
    d = max(float(np.trace(I)) / 3.0, mass * 1e-4, 1e-6)  # a 1 cm radius of gyration at least
    for k in ("ixx", "iyy", "izz"):
        el.set(k, repr(d))
    for k in ("ixy", "ixz", "iyz"):
        el.set(k, "0")
    log.warning("link %s: inertia with eigenvalues %s, which MuJoCo rejects, repaired to %.3g kg m^2 on the "
                "diagonal", link.get("name"), np.round(eig, 9).tolist(), d)


def _model_kind(path: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext == ".urdf":
        return "urdf"
    try:
        for _, el in ET.iterparse(path, events=("start",)):
            tag = el.tag
            break
        else:
            tag = ""
    except ET.ParseError as e:
        raise ModelError(f"cannot load robot model {path}: not valid XML ({e})") from None
    if tag == "robot":
        return "urdf"
    if tag == "mujoco":
        return "mjcf"
    raise ModelError(f"cannot load robot model {path}: root element <{tag}> is neither <robot> (URDF) "
                     "nor <mujoco> (MJCF)")


def load_spec(path: str):
    """``(spec, kind, efforts)``: the model as an :class:`mujoco.MjSpec`, ``"urdf"`` or ``"mjcf"``,
    and the URDF effort limits (empty for MJCF).

    Raises:
        ModelError: the file is missing or MuJoCo cannot load it (MuJoCo's message included).
    """
    import mujoco

    kind = _model_kind(path)
    efforts: dict[str, float] = {}
    try:
        if kind == "urdf":
            text, efforts = prepare_urdf(path)
            spec = mujoco.MjSpec.from_string(text)
        else:
            spec = mujoco.MjSpec.from_file(path)
    except (ValueError, RuntimeError, OSError) as e:
        raise ModelError(f"cannot load robot model {path}: MuJoCo says: {e}") from None
    return spec, kind, efforts


def _compile(spec, path: str):
    try:
        return spec.compile()
    except (ValueError, RuntimeError) as e:
        raise ModelError(f"cannot load robot model {path}: MuJoCo says: {e}") from None


# ---- geometry helpers -------------------------------------------------------------------------


def _robot_points(m, d, roots: set[int], moving_only: bool = False) -> np.ndarray:
    """World corners [m], shape (k, 3), of the bounding boxes of the geoms of the trees rooted at ``roots``
    (``moving_only``: not of the root bodies themselves, which are welded to the world)."""
    import mujoco

    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    pts = []
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        if m.body_rootid[b] not in roots or m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        if moving_only and m.body_parentid[b] == 0:
            continue
        aabb = m.geom_aabb[g]
        corners = aabb[:3] + signs * aabb[3:]
        pts.append(d.geom_xpos[g] + corners @ d.geom_xmat[g].reshape(3, 3).T)
    if not pts:
        return np.array([[-0.2, -0.2, 0.0], [0.2, 0.2, 0.4]])
    return np.concatenate(pts)


def look_at_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of a MuJoCo camera at ``pos`` [m] looking at ``target`` [m], z up."""
    import mujoco

    z = np.asarray(pos, float) - np.asarray(target, float)
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, z]).flatten())
    return quat


def _framing_distance(points: np.ndarray, look: np.ndarray, az: float, el: float, fovy: float, aspect: float,
                      margin: float = 1.05) -> float:
    """Distance [m] from ``look`` at which a camera at azimuth ``az``, elevation ``el`` [rad], looking
    at ``look``, with vertical field of view ``fovy`` [deg] and width/height ``aspect``, sees all ``points``."""
    z = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    tan_v = math.tan(math.radians(fovy) / 2)
    tan_h = tan_v * aspect
    r = points - look
    depth = r @ z
    dist = max(float(np.max(depth + np.abs(r @ x) / tan_h)), float(np.max(depth + np.abs(r @ y) / tan_v)))
    return margin * max(dist, 0.1)


def _chain_tip(m, body: int) -> int:
    """The tip frame after ``body``: descend into its one child without a joint while there is one
    (preferring a frame without geoms), e.g. xarm link7 -> link_eef, panda link7 -> ... -> panda_hand_tcp."""
    while True:
        children = [b for b in range(m.nbody) if m.body_parentid[b] == body and b != body and m.body_jntnum[b] == 0]
        if len(children) > 1:
            children = [b for b in children if m.body_geomnum[b] == 0]
        if len(children) != 1:
            return body
        body = children[0]


# ---- the scene --------------------------------------------------------------------------------


@dataclass
class _RobotAtHome:
    """The robot as first compiled (``m0``) and posed at home (``d0``): what the additions are sized from.

    ``jids``: the ids in ``m0`` of the commanded joints ``names`` (command order), at ``home`` [rad or m];
    ``held``: the ids of the robot's other hinge/slide joints that no actuator of the model drives;
    ``roots``: the root bodies of the commanded trees; ``qpos_home``: the home configuration (nq,)
    [rad or m]; ``inertia``: the diagonal (nv,) of the joint-space inertia at home, armature included
    [kg m^2 or kg].
    """

    m0: object
    d0: object
    names: tuple[str, ...]
    home: np.ndarray
    jids: list[int]
    held: list[int]
    roots: set[int]
    qpos_home: np.ndarray
    inertia: np.ndarray


def build_scene(
    urdf_path: str,
    joint_names: Sequence[str],
    home_q: Sequence[float],
    *,
    kp: float | Sequence[float],
    kv: float | Sequence[float],
    marker: bool = True,
    floor: bool = True,
    cameras: bool = True,
    armature: float | Sequence[float] | None = None,
    self_collision: bool = False,
    timestep: float | None = None,
    floor_height: float | None = None,
):
    """A compiled :class:`mujoco.MjModel`: the robot plus floor, lights, actuators, target marker,
    camera and ``home`` keyframe (see the module docstring).

    Args:
        urdf_path: A URDF (``.urdf``) or MJCF (``.xml``) path, or anything
            :func:`teledex_rt.models.find_model` takes (``"erd:panda_description/urdf/panda.urdf"``).
        joint_names: The commanded joints (hinge [rad] or slide [m]), in command order.
        home_q: Home positions of those joints [rad or m], inside their ranges.
        kp: Position gain [N m/rad or N/m], one for all or one per joint.
        kv: Velocity gain [N m s/rad or N s/m], one for all or one per joint
            (added to the model's own joint damping).
        marker: Add the ``target`` mocap body.
        floor: Add the floor plane.
        floor_height: Its height [m] (world = the model's root). None: z = 0, unless a moving part of the
            robot is more than 2 cm lower at home (a humanoid's legs under a pelvis root): then 1 cm under it.
        cameras: Add the ``scene`` camera.
        armature: Reflected motor inertia to set on the commanded joints
            [kg m^2 or kg], one or one per joint; None keeps the model's. A stiff
            gain on a light link (wrists) needs it to be stable at the timestep:
            a warning is logged when ``sqrt(kp / inertia) * timestep > 0.5``.
        self_collision: URDF only: let the robot's links collide with each other.
        timestep: Physics timestep [s]; None keeps the model's (MuJoCo's default 0.002 for a URDF).

    Raises:
        ModelError: the file is missing or MuJoCo cannot load it (the file and MuJoCo's message).
        ConfigError: an unknown or multi-DoF joint (the valid names are listed), ``home_q``
            outside the joint range, non-positive gains, name clashes with the additions.
    """
    import mujoco  # noqa: F401 - without MuJoCo, fail here, before the argument checks

    names, home, kp_a, kv_a, arm_a = _check_arguments(urdf_path, joint_names, home_q, kp, kv, armature, timestep)
    path = find_model(urdf_path)
    spec, kind, efforts = load_spec(path)
    r = _robot_at_home(_compile(spec, path), names, home, path)
    dt = float(timestep) if timestep is not None else float(r.m0.opt.timestep)

    _set_physics_options(spec, timestep)
    if kind == "urdf":
        _set_urdf_collisions(spec, self_collision)
        _set_effort_limits(spec, efforts)
    _set_armature_and_check_gains(spec, r, kp_a, arm_a, dt)
    _add_servos(spec, r, kp_a, kv_a)
    _add_hold_servos(spec, r, kp_a, dt)

    points = _robot_points(r.m0, r.d0, r.roots)
    lo, hi = points.min(axis=0), points.max(axis=0)
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.05)
    _set_visual(spec)
    _add_lights(spec, center)
    if floor:
        _add_floor(spec, r, radius, floor_height)
    tip = _chain_tip(r.m0, int(r.m0.jnt_bodyid[r.jids[-1]]))
    tip_pos = r.d0.xpos[tip].copy()
    if marker:
        _add_target(spec, tip_pos, radius)
    if cameras:
        _add_scene_camera(spec, points, center)

    _reset_keyframes(spec)
    m = _compile(spec, path)
    _fill_home_keyframe(m, r, tip_pos if marker else None)
    log.info("scene for %s: %d commanded joints, %d held, timestep %g s, %d actuators",
             os.path.basename(path), len(names), len(r.held), m.opt.timestep, m.nu)
    return m


# ---- the scene: the robot at home -------------------------------------------------------------


def _check_arguments(urdf_path, joint_names, home_q, kp, kv, armature, timestep):
    """:func:`build_scene`'s arguments checked: ``(names, home, kp, kv, armature)``, the last four arrays of
    one value per joint (home [rad or m], kp [N m/rad or N/m], kv [N m s/rad or N s/m], armature
    [kg m^2 or kg] or None).

    Raises:
        ConfigError: the first argument that is not valid (names, home_q, gains, armature, timestep [s], path).
    """
    names = _check_names(joint_names)
    n = len(names)
    try:
        home = np.asarray(home_q, dtype=float)
    except (TypeError, ValueError):
        home = None
    if home is None or home.shape != (n,) or not np.isfinite(home).all():
        raise ConfigError("home_q", home_q, f"{n} finite numbers [rad or m], one per joint of {names}")
    kp_a = _per_joint("kp", kp, n, positive=True, unit="[N m/rad]")
    kv_a = _per_joint("kv", kv, n, positive=False, unit="[N m s/rad]")
    arm_a = None if armature is None else _per_joint("armature", armature, n, positive=False, unit="[kg m^2]")
    if timestep is not None and not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and timestep > 0):
        raise ConfigError("timestep", timestep, "a positive number of seconds (e.g. 0.001 or 0.002)")
    if not isinstance(urdf_path, str) or not urdf_path:
        raise ConfigError("urdf_path", urdf_path, "a URDF or MJCF path")
    return names, home, kp_a, kv_a, arm_a


def _is_one_dof(m, jid: int) -> bool:
    """Whether joint ``jid`` of ``m`` is a hinge [rad] or a slide [m]."""
    import mujoco

    return int(m.jnt_type[jid]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def _robot_at_home(m0, names: tuple[str, ...], home: np.ndarray, path: str) -> _RobotAtHome:
    """The commanded joints ``names`` found in the compiled robot ``m0`` and checked, the joints to hold,
    and ``m0`` posed at ``home`` [rad or m].

    Raises:
        ConfigError: see :func:`_commanded_joints`.
    """
    jids = _commanded_joints(m0, names, home, path)
    roots = {int(m0.body_rootid[m0.jnt_bodyid[j]]) for j in jids}
    driven = _driven_joints(m0)
    held = [j for j in range(m0.njnt)
            if _is_one_dof(m0, j) and j not in jids and j not in driven
            and int(m0.body_rootid[m0.jnt_bodyid[j]]) in roots]
    d0, qpos_home, inertia = _pose_at_home(m0, jids, home, held)
    return _RobotAtHome(m0=m0, d0=d0, names=names, home=home, jids=jids, held=held, roots=roots,
                        qpos_home=qpos_home, inertia=inertia)


def _commanded_joints(m0, names: tuple[str, ...], home: np.ndarray, path: str) -> list[int]:
    """The ids in ``m0`` of the commanded joints ``names``, in that order.

    Raises:
        ConfigError: a name that is not a hinge or slide joint of the model (the valid ones are listed), or
            a ``home`` value [rad or m] outside its joint's range.
    """
    import mujoco

    valid = [m0.joint(j).name for j in range(m0.njnt) if _is_one_dof(m0, j)]
    jids = []
    for name in names:
        jid = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0 or not _is_one_dof(m0, jid):
            raise ConfigError("joint_names", name, f"a hinge or slide joint of {os.path.basename(path)}: "
                              f"{', '.join(valid) or '(none)'}")
        jids.append(jid)
    for i, jid in enumerate(jids):
        lo, hi = m0.jnt_range[jid]
        if m0.jnt_limited[jid] and not (lo - 1e-9 <= home[i] <= hi + 1e-9):
            raise ConfigError(f"home_q[{i}]", float(home[i]), f"inside the range of {names[i]}: [{lo:.6g}, {hi:.6g}]")
    return jids


def _driven_joints(m0) -> set[int]:
    """Ids of the joints some actuator of the model already drives (directly or through a tendon)."""
    import mujoco

    driven: set[int] = set()
    for a in range(m0.nu):
        trn, tid = int(m0.actuator_trntype[a]), m0.actuator_trnid[a, 0]
        if trn in (int(mujoco.mjtTrn.mjTRN_JOINT), int(mujoco.mjtTrn.mjTRN_JOINTINPARENT)):
            driven.add(int(tid))
        elif trn == mujoco.mjtTrn.mjTRN_TENDON:
            for w in range(m0.tendon_adr[tid], m0.tendon_adr[tid] + m0.tendon_num[tid]):
                if int(m0.wrap_type[w]) == mujoco.mjtWrap.mjWRAP_JOINT:
                    driven.add(int(m0.wrap_objid[w]))
    return driven


def _pose_at_home(m0, jids: list[int], home: np.ndarray, held: list[int]):
    """``(d0, qpos_home, inertia)``: ``m0``'s data at home, for inertias, framing and the target's start;
    the home configuration (nq,) [rad or m] (``home`` on ``jids``, ``qpos0`` clipped to the range on the
    held joints); and the diagonal (nv,) of the joint-space inertia there, armature included [kg m^2 or kg]."""
    import mujoco

    d0 = mujoco.MjData(m0)
    qpos_home = m0.qpos0.copy()
    for i, jid in enumerate(jids):
        qpos_home[m0.jnt_qposadr[jid]] = home[i]
    for jid in held:
        adr = m0.jnt_qposadr[jid]
        if m0.jnt_limited[jid]:
            qpos_home[adr] = np.clip(qpos_home[adr], *m0.jnt_range[jid])
    d0.qpos[:] = qpos_home
    mujoco.mj_forward(m0, d0)
    full = np.zeros((m0.nv, m0.nv))
    try:
        mujoco.mj_fullM(m0, d0, full)  # mujoco >= 4: (m, d, dst)
    except TypeError:
        mujoco.mj_fullM(m0, full, d0.qM)  # mujoco 3: (m, dst, M)
    inertia = np.diag(full).copy()
    return d0, qpos_home, inertia


# ---- the scene: physics and actuators ---------------------------------------------------------


def _set_physics_options(spec, timestep: float | None) -> None:
    """The physics ``timestep`` [s] where given, and the ``implicitfast`` integrator in place of Euler."""
    import mujoco

    if timestep is not None:
        spec.option.timestep = float(timestep)
    if spec.option.integrator == mujoco.mjtIntegrator.mjINT_EULER:
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def _set_urdf_collisions(spec, self_collision: bool) -> None:
    """A URDF's collision geoms: in group 3 where their body has visual geoms, and not colliding with the
    robot's other links unless ``self_collision``."""
    for body in spec.bodies:
        geoms = list(body.geoms)
        has_visual = any(g.contype == 0 and g.conaffinity == 0 for g in geoms)
        for g in geoms:
            if g.contype == 0 and g.conaffinity == 0:
                continue
            if has_visual:
                g.group = 3
            if not self_collision:  # robot-robot: (2 & 1) | (2 & 1) = 0; robot-anything else (1/1): 1
                g.contype, g.conaffinity = 2, 1


def _set_effort_limits(spec, efforts: dict[str, float]) -> None:
    """The URDF ``effort`` limits [N m or N] as the joints' actuator-force limits."""
    import mujoco

    for jname, effort in efforts.items():
        js = spec.joint(jname)
        if js is not None:
            js.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
            js.actfrcrange = [-effort, effort]


def _set_armature_and_check_gains(spec, r: _RobotAtHome, kp_a: np.ndarray, arm_a: np.ndarray | None,
                                  dt: float) -> None:
    """The commanded joints' armature ``arm_a`` [kg m^2 or kg] where given; a warning for each position
    gain ``kp_a`` [N m/rad or N/m] that may be unstable with the inertia at home at timestep ``dt`` [s]."""
    m0 = r.m0
    for i, name in enumerate(r.names):
        dof = m0.jnt_dofadr[r.jids[i]]
        inert = r.inertia[dof]
        if arm_a is not None:
            inert += arm_a[i] - m0.dof_armature[dof]
            spec.joint(name).armature = float(arm_a[i])
        if inert > 0 and math.sqrt(kp_a[i] / inert) * dt > _STABLE_OMEGA_DT:
            log.warning("joint %s: kp=%g with inertia %.3g at timestep %g s may be unstable "
                        "(sqrt(kp/I)*dt = %.2f > %.1f): add armature=, lower kp or the timestep",
                        name, kp_a[i], inert, dt, math.sqrt(kp_a[i] / inert) * dt, _STABLE_OMEGA_DT)


def _add_servos(spec, r: _RobotAtHome, kp_a: np.ndarray, kv_a: np.ndarray) -> None:
    """The model's actuators on the commanded joints replaced by ours: ``pos_j`` (gain ``kp_a`` [N m/rad or
    N/m], the joint range as ctrlrange) and ``vel_j`` (gain ``kv_a`` [N m s/rad or N s/m])."""
    import mujoco

    for act in list(spec.actuators):
        if act.trntype == mujoco.mjtTrn.mjTRN_JOINT and act.target in r.names:
            log.info("replacing the model's actuator %r on joint %s", act.name, act.target)
            spec.delete(act)
    for i, name in enumerate(r.names):
        jid = r.jids[i]
        limited = bool(r.m0.jnt_limited[jid])
        a = spec.add_actuator(name=position_actuator_name(name), target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=float(kp_a[i]))
        _set_ctrlrange(a, r.m0, jid, limited)
        v = spec.add_actuator(name=velocity_actuator_name(name), target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        v.set_to_velocity(kv=float(kv_a[i]))


def _add_hold_servos(spec, r: _RobotAtHome, kp_a: np.ndarray, dt: float) -> None:
    """A critically damped ``hold_j`` position actuator per held joint, gain ``min(kp_a)`` [N m/rad or N/m]
    capped at ``0.25 * inertia / dt**2`` (inertia at home, timestep ``dt`` [s]) for stability."""
    import mujoco

    m0 = r.m0
    for jid in r.held:
        jname = m0.joint(jid).name
        inert = r.inertia[m0.jnt_dofadr[jid]]
        k = float(min(kp_a.min(), 0.25 * inert / dt**2)) if inert > 0 else float(kp_a.min())
        a = spec.add_actuator(name=hold_actuator_name(jname), target=jname, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=k, dampratio=1.0)
        _set_ctrlrange(a, m0, jid, bool(m0.jnt_limited[jid]))
        log.info("joint %s is not commanded: held at its home value by %s (kp=%.3g)", jname,
                 hold_actuator_name(jname), k)


def _set_ctrlrange(act, m0, jid: int, limited: bool) -> None:
    """The actuator's ctrlrange: joint ``jid``'s range [rad or m] where ``limited``, else unlimited."""
    import mujoco

    if limited:
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [float(x) for x in m0.jnt_range[jid]]
    else:
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE


# ---- the scene: looks -------------------------------------------------------------------------


def _set_visual(spec) -> None:
    """Offscreen size (1920 x 1080 at least), headlight, shadow quality and a gradient skybox (unless the
    model has one)."""
    import mujoco

    vis = spec.visual
    vis.global_.offwidth = max(vis.global_.offwidth, 1920)
    vis.global_.offheight = max(vis.global_.offheight, 1080)
    vis.headlight.ambient = [0.25, 0.25, 0.25]
    vis.headlight.diffuse = [0.35, 0.35, 0.35]
    vis.headlight.specular = [0.1, 0.1, 0.1]
    vis.quality.shadowsize = max(vis.quality.shadowsize, 4096)
    vis.map.shadowclip = max(vis.map.shadowclip, 3.0)  # the directional shadow map covers the floor: no speckles
    if not any(t.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX for t in spec.textures):
        spec.add_texture(name="teledex_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.45, 0.6, 0.75],
                         rgb2=[0.05, 0.07, 0.1], width=512, height=3072)


def _add_lights(spec, center: np.ndarray) -> None:
    """A key light (casting shadows) and a fill light, directional, placed around ``center`` [m]."""
    import mujoco

    wb = spec.worldbody
    wb.add_light(name="teledex_key_light", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                 pos=list(center + [1.0, -1.0, 3.0]), dir=[-0.3, 0.3, -1.0],
                 diffuse=[0.7, 0.7, 0.7], specular=[0.3, 0.3, 0.3], castshadow=True)
    wb.add_light(name="teledex_fill_light", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                 pos=list(center + [-1.0, 1.0, 2.0]), dir=[0.5, -0.5, -0.6],
                 diffuse=[0.3, 0.3, 0.3], specular=[0.0, 0.0, 0.0], castshadow=False)


def _add_floor(spec, r: _RobotAtHome, radius: float, floor_height: float | None) -> None:
    """The checkered floor plane, its size and tiles scaled with the robot's ``radius`` [m], at
    ``floor_height`` [m], or (None) at z = 0 unless a moving part of the robot is lower at home."""
    import mujoco

    spec.add_texture(name="teledex_checker", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, mark=mujoco.mjtMark.mjMARK_EDGE,
                     rgb1=[0.32, 0.36, 0.42], rgb2=[0.22, 0.25, 0.3], markrgb=[0.6, 0.6, 0.6],
                     width=512, height=512)
    mat = spec.add_material(name="teledex_floor", texrepeat=[1.0, 1.0], texuniform=True, reflectance=0.15)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "teledex_checker"
    size = max(2.0, 6 * radius)
    # texuniform: one checker tile per metre / texrepeat; scale the tiles with the robot
    tile = max(0.1, round(radius, 1))
    mat.texrepeat = [1.0 / tile, 1.0 / tile]
    z = floor_height
    if z is None:  # the root's own geoms do not count: welded to the world, MuJoCo never collides them with it
        low = float(_robot_points(r.m0, r.d0, r.roots, moving_only=True)[:, 2].min())
        z = 0.0 if low > -0.02 else low - 0.01
        if z < 0.0:
            log.info("the robot reaches %.3f m below its root at home: the floor is put under it, at z = %.3f m "
                     "([sim] floor_height sets it)", -low, z)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[size, size, 0.05],
                            material="teledex_floor", pos=[0.0, 0.0, z])


def _add_target(spec, tip_pos: np.ndarray, radius: float) -> None:
    """The ``target`` mocap body at ``tip_pos`` [m]: a translucent sphere and three RGB axes, sized with the
    robot's ``radius`` [m], no collision.

    Raises:
        ConfigError: the model has a body of that name.
    """
    import mujoco

    if spec.body(TARGET_BODY) is not None:
        raise ConfigError("marker", True, f"a model without a body named {TARGET_BODY!r} (or marker=False)")
    r = float(np.clip(0.05 * radius, 0.008, 0.03))
    tb = spec.worldbody.add_body(name=TARGET_BODY, mocap=True, pos=list(tip_pos))
    nocoll = dict(contype=0, conaffinity=0, group=2, density=0.0)
    tb.add_geom(name="target_sphere", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[r, 0, 0],
                rgba=[1.0, 0.55, 0.1, 0.35], **nocoll)
    for axis, rgba in zip(np.eye(3), ([0.9, 0.1, 0.1, 1], [0.1, 0.8, 0.1, 1], [0.1, 0.3, 0.95, 1])):
        tb.add_geom(name=f"target_{'xyz'[int(np.argmax(axis))]}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    fromto=[0, 0, 0, *(2.5 * r * axis)], size=[0.12 * r, 0, 0], rgba=rgba, **nocoll)


def _add_scene_camera(spec, points: np.ndarray, center: np.ndarray) -> None:
    """The fixed ``scene`` camera (45 deg field of view, azimuth 35 deg, elevation 22 deg) looking at
    ``center`` [m] from where it sees all of the robot's ``points`` [m] at home.

    Raises:
        ConfigError: the model has a camera of that name.
    """
    if spec.camera(SCENE_CAMERA) is not None:
        raise ConfigError("cameras", True, f"a model without a camera named {SCENE_CAMERA!r} (or cameras=False)")
    fovy = 45.0
    az, el = math.radians(35.0), math.radians(22.0)
    look = center.copy()
    pos = look + _framing_distance(points, look, az, el, fovy, aspect=4 / 3) * np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    spec.worldbody.add_camera(name=SCENE_CAMERA, pos=list(pos), quat=list(look_at_quat(pos, look)), fovy=fovy)


# ---- the scene: the home keyframe -------------------------------------------------------------


def _reset_keyframes(spec) -> None:
    """An empty ``home`` keyframe in place of the model's; the ctrl of its other keyframes dropped (the
    actuators changed). Its values are filled in on the compiled model (:func:`_fill_home_keyframe`)."""
    old = spec.key(HOME_KEY)
    if old is not None:
        spec.delete(old)
    for k in spec.keys:
        if len(k.ctrl):  # actuators changed: an old keyframe's ctrl no longer fits
            log.info("keyframe %r: ctrl dropped (the actuators changed)", k.name)
            k.ctrl = []
    spec.add_key(name=HOME_KEY)


def _fill_home_keyframe(m, r: _RobotAtHome, tip_pos: np.ndarray | None) -> None:
    """The compiled scene's ``home`` keyframe: the home qpos [rad or m] on the commanded and held joints,
    zero qvel, ctrl holding that pose, and the target (where there is one) at ``tip_pos`` [m]."""
    import mujoco

    m0 = r.m0
    k = m.key(HOME_KEY).id
    qpos = m.qpos0.copy()
    for jid0 in list(r.jids) + r.held:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, m0.joint(jid0).name)
        qpos[m.jnt_qposadr[jid]] = r.qpos_home[m0.jnt_qposadr[jid0]]
    m.key_qpos[k] = qpos
    m.key_qvel[k] = 0.0
    ctrl = m.key_ctrl[k]
    for i, name in enumerate(r.names):
        ctrl[m.actuator(position_actuator_name(name)).id] = r.home[i]
        ctrl[m.actuator(velocity_actuator_name(name)).id] = 0.0
    for jid0 in r.held:
        jname = m0.joint(jid0).name
        ctrl[m.actuator(hold_actuator_name(jname)).id] = r.qpos_home[m0.jnt_qposadr[jid0]]
    if tip_pos is not None:
        mid = m.body(TARGET_BODY).mocapid[0]
        m.key_mpos[k, 3 * mid:3 * mid + 3] = tip_pos
        m.key_mquat[k, 4 * mid:4 * mid + 4] = [1.0, 0.0, 0.0, 0.0]

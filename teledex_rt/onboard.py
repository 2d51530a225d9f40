"""Your own robot: ``teledex-rt robot check MODEL`` and ``teledex-rt robot new MODEL --out my_robot.toml``.

In the spirit of MoveIt's setup assistant, from a URDF or MJCF (a path, or ``erd:`` for example-robot-data):

- the controlled chain: the 1-DoF joints from the base frame (default the model's root link) to the EE frame
  (default the deepest link, a ``tcp``/``tool``/``ee``-like name first), their limits and velocities;
  continuous joints are taken as revolute within their URDF ``<limit>`` or +-2 pi
  (:func:`teledex_rt.models.continuous_as_revolute`); every other joint is held (``[model.locked]``);
- a home: the zero configuration where it is inside the limits and well-conditioned, else the most
  manipulable of 3000 seeded samples that hold the EE in front of and above the base, away from the limits;
- the reach (the farthest EE of those samples from the base), a workspace box around the EE at home whose
  corners and face centres the arm reaches (checked by a damped least-squares IK within the limits;
  shrunk where not), above the floor;
- the Cartesian speed, acceleration and angular speed the joints can deliver at home in every direction
  (least-norm joint rates against their limits), from which the trajectory limits are set at half of that;
- MuJoCo: the scene loads (inertias repaired by MuJoCo's ``balanceinertia``), contacts at home (a link in
  the floor, or an MJCF's self-collisions), and whether the servos hold home (a humanoid's legs pushed by
  the floor, a servo too weak for gravity);
- problems named: no velocity limit, mimic tags naming missing joints, a floating root, a home outside the
  limits.

Every figure is computed from the model by the command; nothing is hand-tuned per robot.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError

log = logging.getLogger(__name__)

_EE_HINTS = ("tcp", "tool", "ee", "end_effector", "endeffector", "flange", "hand", "gripper", "wrist")
SAMPLES = 3000
SEED = 0
VELOCITY_SCALE = 0.5  #: the controller file's [limits] velocity_scale
ACCELERATION = 10.0  #: the controller file's [limits] acceleration [rad/s^2]
DEFAULT_VELOCITY = 1.0  #: [rad/s] written for a joint whose model states none


@dataclass
class Finding:
    """One thing ``robot check`` noticed: ``level`` is "error" (the controller would not run safely),
    "warning" (it runs; look at it) or "note"."""

    level: str
    text: str

    def line(self) -> str:
        return f"{self.level.upper():7s} {self.text}"


@dataclass
class ModelReport:
    """What :func:`inspect_model` found: every field of a starting controller file, and the findings."""

    source: str
    path: str
    base_frame: str
    ee_frame: str
    joints: list[str]
    kinds: list[str]
    lower: np.ndarray  #: [rad or m]
    upper: np.ndarray
    velocity: np.ndarray  #: [rad/s or m/s]; DEFAULT_VELOCITY where the model states none
    locked: dict[str, float]
    home: np.ndarray
    ee_home: np.ndarray  #: EE position at home, base frame [m]
    reach: float  #: [m]
    workspace_min: np.ndarray
    workspace_max: np.ndarray
    speed: float  #: Cartesian speed deliverable at home in every direction [m/s]
    acceleration: float  #: [m/s^2]
    angular_speed: float  #: [rad/s]
    gravity: np.ndarray  #: gravity torque at home plus dry friction, per joint [N m or N]
    inertia: np.ndarray = None  #: joint-space inertia at home, the diagonal [kg m^2 or kg]
    findings: list[Finding] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not any(f.level == "error" for f in self.findings)

    def text(self) -> str:
        rows = [f"{self.source}: {len(self.joints)} controlled joints from {self.base_frame} to {self.ee_frame}"]
        for j, k, lo, hi, v, q in zip(self.joints, self.kinds, self.lower, self.upper, self.velocity, self.home):
            rows.append(f"  {j:28s} {k:10s} [{lo:+.3f}, {hi:+.3f}]  v {v:.3g}  home {q:+.3f}")
        if self.locked:
            rows.append("  held: " + ", ".join(f"{j} = {v:g}" for j, v in self.locked.items()))
        p = self.ee_home
        rows.append(f"EE at home: ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m; reach {self.reach:.3f} m")
        rows.append("workspace box (reached at its corners and face centres): "
                    f"min {np.round(self.workspace_min, 3).tolist()}, max {np.round(self.workspace_max, 3).tolist()} m")
        rows.append(f"deliverable at home, every direction (velocity x {VELOCITY_SCALE:g}, {ACCELERATION:g} rad/s^2): "
                    f"{self.speed:.3f} m/s, {self.acceleration:.2f} m/s^2, {self.angular_speed:.2f} rad/s")
        rows += [f.line() for f in self.findings] or ["no problems found"]
        return "\n".join(rows)


# ------------------------------------------------------------------------------------------ the model
def _depth(model, j: int) -> int:
    d = 0
    while j > 0:
        j = model.parents[j]
        d += 1
    return d


def _default_ee(model) -> int:
    import pinocchio as pin

    bodies = [i for i, f in enumerate(model.frames) if f.type in (pin.FrameType.BODY, pin.FrameType.OP_FRAME)]
    deepest = max(_depth(model, model.frames[i].parentJoint) for i in bodies)
    tips = [i for i in bodies if _depth(model, model.frames[i].parentJoint) == deepest]
    for hint in _EE_HINTS:
        named = [i for i in tips if hint in model.frames[i].name.lower()]
        if named:
            return named[-1]
    return tips[-1]


def _urdf_problems(path: str, chain: list[str]) -> list[Finding]:
    """Mimic tags naming missing joints; continuous joints of the chain (and whether they state a range)."""
    if not path.endswith(".urdf"):
        return []
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError):
        return []
    names = {j.get("name") for j in root.iter("joint")}
    out = []
    for j in root.iter("joint"):
        if j.get("type") == "continuous" and j.get("name") in chain:
            lim = j.find("limit")
            stated = lim is not None and lim.get("lower") is not None and lim.get("upper") is not None
            out.append(Finding("note" if stated else "warning",
                               f"joint {j.get('name')} is continuous: taken as revolute within "
                               + ("its URDF <limit>" if stated else "+-2 pi (it states no range)")
                               + "; narrow it with [limits] lower/upper where cables or hoses must not wind up"))
    for j in root.iter("joint"):
        m = j.find("mimic")
        if m is not None and m.get("joint") not in names:
            out.append(Finding("warning", f"joint {j.get('name')} mimics {m.get('joint')!r}, which the URDF does not "
                                          "have: the mimic is ignored (fix or remove the <mimic> tag)"))
    return out


class _Chain:
    """FK and Jacobians of the chain in the base frame, on the full Pinocchio model."""

    def __init__(self, model, base: int, ee: int, joints: list[int], q_full: np.ndarray):
        import pinocchio as pin

        self.pin, self.model, self.data = pin, model, model.createData()
        self.base, self.ee, self.q = base, ee, q_full.copy()
        self.iq = np.array([model.joints[j].idx_q for j in joints])
        self.iv = np.array([model.joints[j].idx_v for j in joints])

    def set(self, q: np.ndarray) -> None:
        self.q[self.iq] = q
        pin = self.pin
        pin.forwardKinematics(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)

    def pose(self):
        Tb = self.data.oMf[self.base]
        return Tb.inverse() * self.data.oMf[self.ee]

    def jacobian(self) -> np.ndarray:
        """(6, n) [linear; angular] of the EE point, in the base frame's axes."""
        pin = self.pin
        pin.computeJointJacobians(self.model, self.data, self.q)
        J = pin.getFrameJacobian(self.model, self.data, self.ee, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, self.iv]
        Rb = self.data.oMf[self.base].rotation.T
        return np.vstack([Rb @ J[:3], Rb @ J[3:]])


def _deliverable(J: np.ndarray, limit: np.ndarray) -> float:
    """The least, over 26 directions, of the largest rate along that direction whose least-norm joint
    rates stay within ``limit`` (per joint)."""
    dirs = [np.array(d, float) for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)]
    P = np.linalg.pinv(J)
    best = np.inf
    for d in dirs:
        u = (d - 1.0) / np.linalg.norm(d - 1.0)
        dq = P @ u
        if np.linalg.norm(J @ dq - u) > 1e-6:  # a direction the arm cannot move in at all
            return 0.0
        best = min(best, float(np.min(limit / np.maximum(np.abs(dq), 1e-12))))
    return best


def _reach_point(ch: _Chain, q0: np.ndarray, target: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 tol: float = 0.003) -> bool:
    """Damped least squares on the position from ``q0``, clamped to [lo, hi]: reached within ``tol`` [m]?"""
    q = q0.copy()
    for _ in range(200):
        ch.set(q)
        e = target - ch.pose().translation
        if np.linalg.norm(e) < tol:
            return True
        J = ch.jacobian()[:3]
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), np.clip(e, -0.05, 0.05))
        q = np.clip(q + dq, lo, hi)
    return False


def inspect_model(source: str, ee: str = "", base: str = "") -> ModelReport:
    """Look at a robot model and propose a controller for it (see the module docstring).

    Args:
        source: A URDF/MJCF path or ``erd:<package>/<path>``. ee: The EE frame (default: the deepest
            link). base: The base frame (default: the model's root link).

    Raises:
        ModelError: the model cannot be found or loaded. ConfigError: a named frame is not in it.
    """
    import pinocchio as pin

    from .models import find_frame, find_model, load_pinocchio

    path = find_model(source)
    model = load_pinocchio(path)
    names = [model.names[i] for i in range(1, model.njoints)]
    findings = _joint_kind_problems(model, names)
    bodies = [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY]
    base_id = find_frame(model, base, "--base") if base else bodies[0]
    ee_id = find_frame(model, ee, "--ee") if ee else _default_ee(model)
    if not ee:
        findings.append(Finding("note", f"EE frame: {model.frames[ee_id].name} (the deepest link; --ee FRAME "
                                        "to choose another)"))
    chain = _chain_joints(model, base_id, ee_id)
    jnames = [model.names[j] for j in chain]
    kinds = [model.joints[j].shortname().replace("JointModel", "") for j in chain]
    lo, hi, vel = _chain_limits(model, chain, jnames, findings)
    findings += _urdf_problems(path, jnames)
    q_full, locked = _held_joints(model, names, chain)
    ch = _Chain(model, base_id, ee_id, chain, q_full)
    home, reach = _choose_home(ch, lo, hi, findings)
    ch.set(home)
    ee_home = ch.pose().translation.copy()
    speed, accel, ang = _deliverable_at_home(ch, vel, findings)
    neg, pos = _workspace_box(ch, home, ee_home, reach, lo, hi, findings)
    gravity, inertia = _gravity_and_inertia(ch, chain)
    return ModelReport(
        source=source, path=path, base_frame=model.frames[base_id].name, ee_frame=model.frames[ee_id].name,
        joints=jnames, kinds=kinds, lower=lo, upper=hi, velocity=vel, locked=locked, home=np.asarray(home, float),
        ee_home=ee_home, reach=reach, workspace_min=np.round(ee_home - neg, 3), workspace_max=np.round(ee_home + pos, 3),
        speed=speed, acceleration=accel, angular_speed=ang, gravity=gravity, inertia=inertia, findings=findings)


def _joint_kind_problems(model, names: list[str]) -> list[Finding]:
    """A floating root (an error) and multi-DoF joints (held, a warning) among the joints ``names``."""
    findings: list[Finding] = []
    for jn in names:
        jm = model.joints[model.getJointId(jn)]
        kind = jm.shortname()
        if kind in ("JointModelFreeFlyer", "JointModelPlanar"):  # a floating root
            findings.append(Finding("error", f"joint {jn} is a floating root ({kind}): teledex-rt drives "
                                             "fixed-base arms; remove the free joint or weld the root to the world"))
        elif jm.nq > 2:  # a ball joint: not controllable here
            findings.append(Finding("warning", f"joint {jn} is a {kind} (several DoF): held, never controlled"))
    return findings


def _chain_joints(model, base_id: int, ee_id: int) -> list[int]:
    """The controlled chain: the ids of the 1-DoF joints between frames ``base_id`` and ``ee_id``, base first.

    Raises:
        ConfigError: no such joint (the EE does not move relative to the base).
    """
    path_ee, j = [], model.frames[ee_id].parentJoint
    while j > 0:
        path_ee.append(j)
        j = model.parents[j]
    j, path_base = model.frames[base_id].parentJoint, set()
    while j > 0:
        path_base.add(j)
        j = model.parents[j]
    chain = [j for j in reversed(path_ee) if j not in path_base and model.joints[j].nq == 1 and model.joints[j].nv == 1]
    if not chain:
        raise ConfigError("--ee", model.frames[ee_id].name, f"a frame that moves relative to "
                                                           f"{model.frames[base_id].name} (no joint between them)")
    return chain


def _chain_limits(model, chain: list[int], jnames: list[str], findings: list[Finding]):
    """``(lower, upper, velocity)`` of the chain's joints from the model [rad or m, rad/s or m/s]: +-pi where
    it states no position limits and :data:`DEFAULT_VELOCITY` where no velocity limit, each with a warning."""
    iq = np.array([model.joints[j].idx_q for j in chain])
    lo, hi = model.lowerPositionLimit[iq].copy(), model.upperPositionLimit[iq].copy()
    unbounded = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo > 1e3) | (hi <= lo)
    for k in np.flatnonzero(unbounded):
        findings.append(Finding("warning", f"joint {jnames[k]} has no position limits in the model: +-pi written "
                                           "([limits] lower/upper: set the real ones)"))
        lo[k], hi[k] = -math.pi, math.pi
    vel = model.velocityLimit[[model.joints[j].idx_v for j in chain]].copy()
    for k in np.flatnonzero(~(vel > 0) | ~np.isfinite(vel)):
        findings.append(Finding("warning", f"joint {jnames[k]} has no velocity limit in the model: "
                                           f"{DEFAULT_VELOCITY:g} written ([limits] velocity: set the real one)"))
        vel[k] = DEFAULT_VELOCITY
    return lo, hi, vel


def _held_joints(model, names: list[str], chain: list[int]) -> tuple[np.ndarray, dict[str, float]]:
    """``(q_full, locked)``: every 1-DoF joint off the chain held at 0, or mid-range where 0 is outside its
    limits [rad or m]; the full configuration with them, and ``{joint: value}`` rounded for the file."""
    import pinocchio as pin

    q_full = pin.neutral(model)
    locked: dict[str, float] = {}
    for jn in names:
        jid = model.getJointId(jn)
        jm = model.joints[jid]
        if jid in chain or jm.nq != 1:
            continue
        a, b = model.lowerPositionLimit[jm.idx_q], model.upperPositionLimit[jm.idx_q]
        v = 0.0 if not (np.isfinite(a) and np.isfinite(b)) or a <= 0.0 <= b else float(0.5 * (a + b))
        q_full[jm.idx_q] = v
        locked[jn] = round(v, 6)
    return q_full, locked


def _manipulability(Jv: np.ndarray) -> float:
    """Yoshikawa's manipulability sqrt(det(J J^T)) of a position Jacobian (3, n) [m/rad]."""
    return math.sqrt(max(0.0, float(np.linalg.det(Jv @ Jv.T))))


def _choose_home(ch: _Chain, lo: np.ndarray, hi: np.ndarray, findings: list[Finding]) -> tuple[np.ndarray, float]:
    """``(home, reach)``: the zero configuration where it is inside the limits, well-conditioned and above the
    base, else (noted) the most manipulable of :data:`SAMPLES` seeded samples that hold the EE in front of and
    above the base, away from the limits [rad or m]; and the farthest EE of the samples from the base [m]."""
    n = len(lo)
    span = hi - lo
    sample_lo = np.maximum(lo, -math.pi)
    sample_hi = np.minimum(hi, math.pi)
    rng = np.random.default_rng(SEED)
    Q = rng.uniform(sample_lo, sample_hi, size=(SAMPLES, n))
    P = np.empty((SAMPLES, 3))
    W = np.empty(SAMPLES)
    for k, q in enumerate(Q):
        ch.set(q)
        P[k] = ch.pose().translation
        W[k] = _manipulability(ch.jacobian()[:3])
    reach = float(np.max(np.linalg.norm(P, axis=1)))
    radial = np.hypot(P[:, 0], P[:, 1])
    inner = ((Q - lo) > 0.1 * span) & ((hi - Q) > 0.1 * span)
    good = (P[:, 2] > 0.15 * reach) & (radial > 0.3 * reach) & (radial < 0.75 * reach) & inner.all(axis=1)
    zero = np.zeros(n)
    ch.set(zero)
    p0 = ch.pose().translation
    w0 = _manipulability(ch.jacobian()[:3])
    best = int(np.argmax(np.where(good, W, -1.0))) if good.any() else int(np.argmax(W))
    zero_ok = (np.all(zero > lo + 0.05 * span) and np.all(zero < hi - 0.05 * span) and w0 >= 0.5 * W[best]
               and p0[2] > 0.1 * reach)
    home = zero if zero_ok else np.round(Q[best], 4)
    if not zero_ok:
        findings.append(Finding("note", "home: the zero configuration is outside the limits or near a singularity; "
                                        "the most manipulable sampled pose is written (edit [model] home to your "
                                        "robot's ready pose)"))
    return home, reach


def _deliverable_at_home(ch: _Chain, vel: np.ndarray, findings: list[Finding]) -> tuple[float, float, float]:
    """``(speed [m/s], acceleration [m/s^2], angular speed [rad/s])`` the EE gets in every direction at the
    chain's current pose (home) with the joints at :data:`VELOCITY_SCALE` of ``vel`` [rad/s] and
    :data:`ACCELERATION`; an error where it cannot move in every direction."""
    n = len(vel)
    J = ch.jacobian()
    speed = _deliverable(J[:3], VELOCITY_SCALE * vel)
    accel = _deliverable(J[:3], np.full(n, ACCELERATION))
    ang = _deliverable(J[3:], VELOCITY_SCALE * vel) if n >= 6 else \
        float(np.min(VELOCITY_SCALE * vel))  # fewer than 6 joints: not every rotation exists; a plain bound
    if speed <= 0.0:
        findings.append(Finding("error", "at home the EE cannot move in every direction (a singular pose, or fewer "
                                         "than 3 joints): choose another home or EE frame"))
    return speed, accel, ang


def _workspace_box(ch: _Chain, home: np.ndarray, ee_home: np.ndarray, reach: float, lo: np.ndarray,
                   hi: np.ndarray, findings: list[Finding]) -> tuple[np.ndarray, np.ndarray]:
    """``(neg, pos)``: the half-sizes [m] of the workspace box below and above ``ee_home`` [m] along each axis:
    around home, above the floor, shrunk until its corners and face centres are reached within the limits
    ``lo``, ``hi`` [rad or m] (a warning if 6 rounds do not do it)."""
    h = np.full(3, float(np.clip(0.3 * reach, 0.05, 0.3)))
    neg, pos = h.copy(), h.copy()
    neg[2] = min(neg[2], max(0.0, ee_home[2] - 0.05))  # at least 5 cm above the base's floor
    span = hi - lo
    margin = np.minimum(0.02, 0.05 * span)
    qlo, qhi = lo + margin, hi - margin
    for _ in range(6):
        failed = np.zeros(3, bool), np.zeros(3, bool)
        for d in np.ndindex(3, 3, 3):
            o = np.array(d) - 1
            if not o.any() or (np.count_nonzero(o) not in (1, 3)):
                continue  # the face centres and the corners
            target = ee_home + np.where(o > 0, pos, -neg) * np.abs(o)
            if not _reach_point(ch, home, target, qlo, qhi):
                failed[0][:] |= o < 0
                failed[1][:] |= o > 0
        if not failed[0].any() and not failed[1].any():
            break
        neg = np.where(failed[0], 0.75 * neg, neg)
        pos = np.where(failed[1], 0.75 * pos, pos)
    else:
        findings.append(Finding("warning", "the workspace box could not be made fully reachable in 6 rounds: "
                                           "check [workspace] min/max"))
    return neg, pos


def _gravity_and_inertia(ch: _Chain, chain: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(gravity, inertia)`` per chain joint at the chain's configuration ``ch.q``: what a position servo holds
    still, gravity plus the joint's dry friction [N m or N], and the joint-space inertia's diagonal
    [kg m^2 or kg]; zeros for a model without inertias."""
    pin, model = ch.pin, ch.model
    gravity, inertia = np.zeros(len(chain)), np.zeros(len(chain))
    iv = [model.joints[j].idx_v for j in chain]
    try:
        # what a position servo holds still: gravity, plus the joint's dry friction (URDF <dynamics friction>)
        gravity = np.abs(pin.computeGeneralizedGravity(model, ch.data, ch.q)[iv]) + np.abs(model.friction[iv])
        inertia = np.diag(pin.crba(model, ch.data, ch.q))[iv].copy()
    except Exception as exc:  # noqa: BLE001 - a model without inertias: the default gains stay
        log.debug("gravity: %s", exc)
    return gravity, inertia


# ------------------------------------------------------------------------------------------ the file
def _fmt(v) -> str:
    return "[" + ", ".join(f"{float(x):.6g}" for x in v) + "]"


def controller_text(r: ModelReport, name: str) -> str:
    """A controller file (TOML) for the report's robot: every value from the model, with its reason."""
    vmax = round(float(np.clip(0.5 * r.speed, 0.02, 0.5)), 3)
    amax = round(float(np.clip(0.5 * r.acceleration, 0.1, 3.0)), 2)
    wmax = round(float(np.clip(0.5 * r.angular_speed, 0.1, 2.5)), 2)
    # gravity sags a servo by < 5 mrad, and each joint has >= 8 Hz of bandwidth for its own inertia at home
    inertia = r.inertia if r.inertia is not None else np.zeros(len(r.joints))
    kp = np.round(np.maximum.reduce([np.full(len(r.joints), 50.0), 200.0 * r.gravity,
                                     inertia * (2 * math.pi * 8.0) ** 2]), -1)
    arm = np.round(np.maximum(0.01, kp * 4e-5), 4)  # sqrt(kp / armature) * 2 ms stays < 0.35: stable
    kv = np.round(4.0 * np.sqrt(kp * (arm + inertia)), 2)  # damping ratio ~2: overdamped
    yaw = math.atan2(r.ee_home[1], r.ee_home[0]) - math.pi / 2  # the operator behind the robot, facing its reach
    six = len(r.joints) >= 6
    locked = "".join(f"{j} = {v:g}\n" for j, v in r.locked.items())
    vel = "" if np.all(r.velocity != DEFAULT_VELOCITY) else f"velocity = {_fmt(VELOCITY_SCALE * r.velocity)}   # [rad/s]\n"
    return f'''# {name}: written by `teledex-rt robot new {r.source}` from the model itself; edit freely.
# `teledex-rt robot check {r.source}` explains each value. Units: rad, m, s.
name = "{name}"
rate = 500.0                 # control rate [Hz], in [50, 4000]

[model]
source = "{r.source}"
base_frame = "{r.base_frame}"
ee_frame = "{r.ee_frame}"
ee_offset = [0.0, 0.0, 0.0]  # [m], in ee_frame
joints = [{", ".join(f'"{j}"' for j in r.joints)}]
home = {_fmt(r.home)}   # [rad]; EE at home ({r.ee_home[0]:.3f}, {r.ee_home[1]:.3f}, {r.ee_home[2]:.3f}) m

[model.locked]               # joints not controlled, held at these values
{locked}
[limits]
margin = 0.02                # kept away from the position limits [rad]
velocity_scale = {VELOCITY_SCALE}         # of the model's velocity limits
{vel}acceleration = {ACCELERATION}          # [rad/s^2] per joint

[workspace]
# around the EE at home; its corners and face centres are reached within the joint limits
min = {_fmt(r.workspace_min)}   # [m], base frame
max = {_fmt(r.workspace_max)}
brake_acceleration = {round(min(1.5, 0.5 * amax), 2)}   # [m/s^2]

[trajectory]
# half of what the joints deliver at home in every direction ({r.speed:.3f} m/s, {r.acceleration:.2f} m/s^2,
# {r.angular_speed:.2f} rad/s)
max_velocity = {vmax}           # [m/s]
max_acceleration = {amax}       # [m/s^2]
max_jerk = {round(25 * amax, 1)}              # [m/s^3]
max_angular_velocity = {wmax}   # [rad/s]
max_angular_acceleration = {round(8 * wmax, 1)}   # [rad/s^2]
max_angular_jerk = {round(100 * wmax, 1)}     # [rad/s^3]

[ik]
position_weight = 1.0
orientation_weight = {0.2 if six else 0.02}      # {"6+ joints" if six else "fewer than 6 joints: orientation only as far as it goes"}
posture_weight = 1e-3
posture_gain = 1.0           # [1/s]
damping = 1e-5
gain = 40.0                  # [1/s]
hold_deceleration = 0.5

[mapping]
frame = "paper"
# the operator stands behind the robot facing its reach (azimuth of the EE at home)
alignment_rpy = [1.57079633, 0.0, {yaw:.8f}]
scale = 1.0
rotation_scale = 1.0
lock_position = []
lock_rotation = false

[supervisor]
enable = "button"
stale_after = 0.2            # [s]
jump_hold = 0.5              # [s]

[sim]                        # MuJoCo servos (teledex-rt sim/replay/demo), from the gravity torque and inertia at home
kp = {_fmt(kp)}   # [N m/rad]
kv = {_fmt(kv)}   # [N m s/rad]
armature = {_fmt(arm)}   # [kg m^2]
'''


def check_mujoco(config, findings: list[Finding]) -> None:
    """Load ``config``'s robot in MuJoCo; note contacts at home and whether the servos hold it for 1 s."""
    from .sim import sim_robot

    dropped: list[str] = []
    repaired: list[str] = []

    class _Meshes(logging.Handler):  # the scene's one line per unreadable mesh, summed up here
        def emit(self, record):
            if "cannot read" in record.getMessage():
                dropped.append(record.getMessage())
            elif "MuJoCo rejects, repaired" in record.getMessage():
                repaired.append(record.getMessage().split(":")[0].replace("link ", ""))

    scene_log = logging.getLogger("teledex_rt.robot.mujoco_scene")
    handler, propagate = _Meshes(), scene_log.propagate
    scene_log.addHandler(handler)
    scene_log.propagate = False
    try:
        robot = sim_robot(config, 0.002)
    except Exception as exc:  # noqa: BLE001 - reported, not raised: that is what the check is for
        findings.append(Finding("error", f"MuJoCo cannot load the robot: {exc}"))
        return
    finally:
        scene_log.removeHandler(handler)
        scene_log.propagate = propagate
    if repaired:
        findings.append(Finding("warning", f"inertias MuJoCo rejects (an eigenvalue <= 0) repaired for the scene: "
                                           f"{', '.join(repaired)} (fix them in the model)"))
    if dropped:
        kinds = sorted({m.split("mesh ")[1].split(" and ")[0].rsplit(".", 1)[-1] for m in dropped if "mesh " in m})
        findings.append(Finding("warning", f"MuJoCo cannot read {len(dropped)} of the model's meshes ({', '.join(kinds)}"
                                           "; it reads STL, OBJ, MSH) and no STL of the same name exists: those geoms "
                                           "are left out of the scene (invisible, no collisions); convert them to STL"))
    try:
        from .robot.mujoco_robot import scene_contacts

        scene = scene_contacts(robot)
        if scene.floor_z is not None and scene.floor_z < 0.0:
            findings.append(Finding("note", f"a part of the robot is {-scene.floor_z:.2f} m below its root at home "
                                            "(a humanoid's legs): MuJoCo's floor is put under it ([sim] floor_height)"))
        if scene.pairs:
            findings.append(Finding("warning", "MuJoCo contacts at home: " + ", ".join(f"{a}-{b}" for a, b in scene.pairs)
                                    + " (a link in the floor or in another link: the servos fight them)"))
        home = np.asarray(config.model.home, float)
        worst = 0.0
        for _ in range(500):
            robot.send_command(home, np.zeros(len(home)))
            worst = max(worst, float(np.max(np.abs(robot.read_state().q[:len(home)] - home))))
        if worst > 0.02:
            findings.append(Finding("warning", f"MuJoCo's servos do not hold home: {worst:.3f} rad off within 1 s "
                                               "(contacts, or [sim] kp too low for gravity)"))
        else:
            findings.append(Finding("note", f"MuJoCo loads it and holds home within {worst * 1e3:.1f} mrad"))
    finally:
        robot.disconnect()


# ------------------------------------------------------------------------------------------ the command
def _load_text(text: str, folder: str):
    """A ControllerConfig from TOML text, written into ``folder`` (its relative paths resolve there)."""
    import os
    import tempfile

    from .config import ControllerConfig

    fd, tmp = tempfile.mkstemp(suffix=".toml", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        return ControllerConfig.load(tmp)
    finally:
        os.unlink(tmp)


def _source(model: str) -> str:
    import os

    return model if model.startswith(("erd:", "package://")) else os.path.abspath(model)


def cmd_robot(args) -> int:
    import os
    import re
    import tempfile

    from .paths import out_file

    if args.action == "new":  # refused before the model is read
        out_file("--out", args.out, what="controller files")
    source = _source(args.model)
    report = inspect_model(source, ee=args.ee, base=args.base)
    if args.action == "new":
        name = args.name or re.sub(r"[^A-Za-z0-9_]+", "_", os.path.splitext(os.path.basename(args.out))[0])
        text = controller_text(report, name)
        config = _load_text(text, os.path.dirname(os.path.abspath(args.out)))  # it loads, or the check says why
        check_mujoco(config, report.findings)
        try:
            with open(args.out, "x", encoding="utf-8") as f:  # exclusively: a file made since the check is refused
                f.write(text)
        except FileExistsError:
            raise ConfigError("--out", args.out, "a file that does not exist yet (controller files are never "
                                                 "overwritten)") from None
        print(report.text(), flush=True)
        print(f"wrote {args.out}: try it with `teledex-rt replay teledex_rt/data/demo_trace.jsonl --robot {args.out} "
              f"--out ticks.jsonl` or `teledex-rt sim --robot {args.out}`", flush=True)
        return 0 if report.ok else 1
    try:
        config = _load_text(controller_text(report, "check"), tempfile.gettempdir())
        check_mujoco(config, report.findings)
    except ConfigError as exc:
        report.findings.append(Finding("error", f"the proposed controller does not load: {exc}"))
    print(report.text(), flush=True)
    return 0 if report.ok else 1


def add_robot_parser(sub) -> None:
    r = sub.add_parser("robot", help="your own robot: check a URDF/MJCF, write a starting controller file")
    rs = r.add_subparsers(dest="action", required=True)
    for action, text in (("check", "what the model holds, and its problems"),
                         ("new", "write a controller file (.toml) for the model")):
        p = rs.add_parser(action, help=text)
        p.add_argument("model", help="URDF or MJCF path, or erd:<package>/<file> (example-robot-data)")
        p.add_argument("--ee", default="", help="the end-effector frame (default: the deepest link)")
        p.add_argument("--base", default="", help="the base frame (default: the model's root link)")
        if action == "new":
            p.add_argument("--out", required=True, metavar="FILE.toml", help="the controller file to write (a new file)")
            p.add_argument("--name", default="", help="the controller's name (default: the file's name)")
        p.set_defaults(func=cmd_robot)

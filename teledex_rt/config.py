"""Controller files (``controllers/*.toml``): one per robot, validated once on load.

Every error names the dotted field, the value and the allowed range; unknown
keys are errors too (a typo must not be silently ignored). See
``controllers/xarm7.toml`` for the documented format.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError
from .paths import resource_dir

CONTROLLERS_DIR = resource_dir("controllers")


def _presets(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.toml")) if folder.is_dir() else []


def number_text(x: float) -> str:
    """A number as a short text: 1e-06 -> "1e-6", 1000.0 -> "1000", math.pi -> "pi"."""
    if x == math.pi:
        return "pi"
    return re.sub(r"e\+?(-?)0*(\d)", r"e\1\2", f"{x:g}")


def check_number(name: str, value: object, lo: float, hi: float, unit: str = "", lo_open: bool = False) -> float:
    """``value`` as a float when it is a finite number (not a bool) in [lo, hi] (``lo_open``: (lo, hi]),
    else a ConfigError naming ``name``, the value and the range (with its unit). The one number check
    of every config file (controllers, filters, recording settings)."""
    ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
          and (value > lo if lo_open else value >= lo) and value <= hi)
    if not ok:
        raise ConfigError(name, value, f"a number in {'(' if lo_open else '['}{number_text(lo)}, {number_text(hi)}]"
                                       f"{' ' + unit if unit else ''}")
    return float(value)


def check_integer(name: str, value: object, lo: int, hi: int, unit: str = "") -> int:
    """``value`` when it is an int (not a bool) in [lo, hi], else a ConfigError naming ``name``."""
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise ConfigError(name, value, f"an integer in [{lo}, {hi}]{' ' + unit if unit else ''}")
    return value


def load_toml(name_or_path: str | os.PathLike, folder: Path, what: str) -> tuple[dict, Path]:
    """Read ``folder/<name>.toml`` or a path ending in .toml."""
    s = os.fspath(name_or_path)
    given_path = s.endswith(".toml") or os.sep in s
    path = Path(s) if given_path else folder / f"{s}.toml"
    if not path.is_file():
        if given_path:
            why = "a directory, not a file" if path.is_dir() else "no such file"
            raise ConfigError(what, s, f"a .toml file that exists ({why}), or one of "
                                       f"{', '.join(map(repr, _presets(folder)))} (in {folder})")
        raise ConfigError(what, s, f"one of {', '.join(map(repr, _presets(folder))) or '(none found)'} (in {folder}) "
                                   "or a path to a .toml file")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f), path
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(what, str(path), f"valid TOML ({exc})") from None


class Table:
    """Typed, range-checked access to one TOML table; reports unknown keys."""

    def __init__(self, data: dict, prefix: str):
        if not isinstance(data, dict):
            raise ConfigError(prefix, data, "a TOML table")
        self.data = data
        self.prefix = prefix
        self.used: set[str] = set()
        self.tables: set[str] = set()  #: the keys read as sub-tables (named [key] in messages)

    def _name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def sub(self, key: str) -> "Table":
        self.used.add(key)
        self.tables.add(key)
        return Table(self.data.get(key, {}), self._name(key))

    def has(self, key: str) -> bool:
        return key in self.data

    def number(self, key: str, default: float | None, lo: float, hi: float, unit: str = "",
               lo_open: bool = False) -> float:
        self.used.add(key)
        return check_number(self._name(key), self.data.get(key, default), lo, hi, unit, lo_open)

    def integer(self, key: str, default: int, lo: int, hi: int, unit: str = "") -> int:
        self.used.add(key)
        return check_integer(self._name(key), self.data.get(key, default), lo, hi, unit)

    def string(self, key: str, default: str | None, choices: tuple[str, ...] | None = None) -> str:
        self.used.add(key)
        v = self.data.get(key, default)
        if not isinstance(v, str) or (choices is not None and v not in choices):
            raise ConfigError(self._name(key), v, " | ".join(f'"{c}"' for c in choices) if choices else "a string")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        self.used.add(key)
        v = self.data.get(key, default)
        if not isinstance(v, bool):
            raise ConfigError(self._name(key), v, "true or false")
        return v

    def strings(self, key: str, default: list[str] | None) -> tuple[str, ...]:
        self.used.add(key)
        v = self.data.get(key, default)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise ConfigError(self._name(key), v, "a list of strings")
        return tuple(v)

    def vector(self, key: str, default: Any, n: int | None, lo: float = -math.inf, hi: float = math.inf,
               unit: str = "") -> np.ndarray | None:
        """A list of n numbers in [lo, hi] (n None: any length). A scalar default broadcasts."""
        self.used.add(key)
        v = self.data.get(key, default)
        if v is None:
            return None
        if isinstance(v, (int, float)) and not isinstance(v, bool) and n is not None:
            v = [v] * n
        allowed = f"a list of {n if n is not None else 'N'} numbers in [{lo}, {hi}]{' ' + unit if unit else ''}"
        if not isinstance(v, list) or (n is not None and len(v) != n) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v
        ):
            raise ConfigError(self._name(key), v, allowed)
        a = np.array(v, dtype=float)
        if not np.isfinite(a).all() or (a < lo).any() or (a > hi).any():
            raise ConfigError(self._name(key), v, allowed)
        return a

    def matrix(self, key: str, default: Any, rows: int | None, cols: int) -> np.ndarray:
        self.used.add(key)
        v = self.data.get(key, default)
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.ndim != 2 or a.shape[1] != cols or (rows is not None and a.shape[0] != rows) \
                or not np.isfinite(a).all():
            raise ConfigError(self._name(key), v, f"a list of {rows or 'N'} lists of {cols} numbers")
        return a

    def finish(self) -> None:
        """Raise on keys nobody asked for."""
        extra = sorted(set(self.data) - self.used)
        if extra:
            known = ", ".join(f"[{k}]" if k in self.tables else k for k in sorted(self.used))
            raise ConfigError(self._name(extra[0]), self.data[extra[0]],
                              f"a known key of [{self.prefix or 'top level'}]: {known}")


def mount_offset(mount: str, base_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """T_PH of a printed wrist mount as (hand_offset [m], hand_rpy [rad]).

    ``mount``: a preset of ``teledex-rt hardware`` (e.g. ``"M-iphone-15"``), or a path (relative to
    the controller file) to the ``params.toml`` of a build or to its ``t_ph.toml``. Computed from the
    mount's geometry with numpy only: no CAD library needed.

    Raises:
        ConfigError: an unknown preset, a missing or invalid file.
    """
    import pinocchio as pin

    from .hardware import MountParams, presets, t_ph
    from .hardware.tph import is_t_ph, t_ph_from_toml

    if mount.endswith(".toml"):
        path = Path(mount) if os.path.isabs(mount) else base_dir / mount
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError("mapping.mount", mount, f"a readable params.toml or t_ph.toml ({exc})") from None
        try:
            T = t_ph_from_toml(data) if is_t_ph(data) else t_ph(MountParams(**data))  # the file read once
        except TypeError as exc:  # a key that is no MountParams field
            raise ConfigError("mapping.mount", mount, f"a params.toml of teledex-rt hardware ({exc})") from None
    else:
        if mount not in presets():
            raise ConfigError("mapping.mount", mount, f"a mount preset ({', '.join(presets())}) or a .toml path")
        T = t_ph(MountParams.preset(mount))
    return T[:3, 3].copy(), pin.rpy.matrixToRpy(T[:3, :3])


def rpy_matrix(rpy) -> np.ndarray:
    """Rotation from roll, pitch, yaw [rad] (URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll)): Pinocchio's
    ``rpy.rpyToMatrix`` (imported here: the CLI's parser loads no Pinocchio)."""
    import pinocchio as pin

    return pin.rpy.rpyToMatrix(*(float(v) for v in rpy))


@dataclass(frozen=True)
class ModelSpec:
    """[model]: where the robot comes from and which frames matter."""

    source: str  #: path, package://..., or "erd:<robot>_description/urdf/<file>.urdf" (example-robot-data)
    base_dir: str  #: folder relative paths are resolved against (the controller file's)
    base_frame: str  #: frame the workspace and the EE pose are expressed in
    ee_frame: str  #: end-effector frame
    ee_offset: np.ndarray  #: EE point in ee_frame [m]
    joints: tuple[str, ...]  #: controlled joints (others are held at home)
    home: np.ndarray  #: home of the controlled joints [rad or m]
    locked: dict  #: values [rad or m] of the other joints (default 0)


@dataclass(frozen=True)
class LimitSpec:
    """[limits]: per controlled joint; position defaults from the URDF."""

    lower: np.ndarray | None  #: [rad] (None: URDF)
    upper: np.ndarray | None  #: [rad] (None: URDF)
    margin: float  #: kept away from position limits [rad]
    velocity: np.ndarray | None  #: [rad/s] (None: URDF velocity times velocity_scale)
    velocity_scale: float  #: fraction of the URDF velocity limit used when velocity is not given
    acceleration: np.ndarray  #: [rad/s^2]
    jerk: np.ndarray | None = None  #: [rad/s^3] (None: not limited; a real arm that checks it needs it)


@dataclass(frozen=True)
class WorkspaceSpec:
    """[workspace]: the EE position stays in this box (and half-spaces), base frame."""

    min: np.ndarray  #: [m]
    max: np.ndarray  #: [m]
    halfspaces: np.ndarray  #: rows [nx, ny, nz, d]: n . p <= d [m]
    brake_acceleration: float  #: Cartesian deceleration assumed near a wall [m/s^2]


@dataclass(frozen=True)
class TrajectorySpec:
    """[trajectory]: ruckig limits of the Cartesian reference."""

    max_velocity: float  #: [m/s]
    max_acceleration: float  #: [m/s^2]
    max_jerk: float  #: [m/s^3]
    max_angular_velocity: float  #: [rad/s]
    max_angular_acceleration: float  #: [rad/s^2]
    max_angular_jerk: float  #: [rad/s^3]


@dataclass(frozen=True)
class IKSpec:
    """[ik]: weights and gains of the differential-IK QP."""

    position_weight: float  #: [1/m^2]-ish relative weight of the EE position error
    orientation_weight: float  #: relative weight of the EE orientation error
    posture_weight: float  #: pull toward home in the nullspace
    posture_gain: float  #: [1/s] rate of the posture pull
    damping: float  #: Levenberg-Marquardt damping on dq
    gain: float  #: [1/s] feedback gain on the pose error
    hold_deceleration: float  #: fraction of the acceleration limit used to brake in hold


@dataclass(frozen=True)
class MappingSpec:
    """[mapping]: phone motion -> EE motion."""

    frame: str  #: "paper": T_EE = T_EE0 (T_PR dT T_PR^-1); "world": deltas in the AR world frame
    alignment: np.ndarray  #: T_PR rotation (3x3) from rpy [rad]
    scale: float  #: position scaling
    rotation_scale: float  #: rotation sensitivity (scales the rotation angle)
    lock_position: tuple[str, ...]  #: base-frame axes whose position is locked ("x", "y", "z")
    lock_rotation: bool  #: keep the anchor orientation
    hand_offset: np.ndarray | None  #: T_PH translation [m] (wrist-mounted mode), None: off
    hand_rotation: np.ndarray  #: T_PH rotation (3x3) from rpy [rad]


@dataclass(frozen=True)
class SupervisorSpec:
    """[supervisor]: when the robot may follow the phone."""

    enable: str  #: "always" | "toggle" | "button"
    stale_after: float  #: [s] no sample for this long -> hold
    jump_hold: float  #: [s] hold after a gated jump before re-anchoring


@dataclass(frozen=True)
class SimSpec:
    """[sim]: the MuJoCo scene's servos (not used on a real robot)."""

    kp: np.ndarray  #: position gain per joint [N m/rad]
    kv: np.ndarray  #: velocity gain per joint [N m s/rad]
    armature: np.ndarray  #: rotor inertia added per joint [kg m^2]
    #: the floor's height in the base frame [m]; None: z = 0, or under the robot where a part of it is
    #: lower at home (a humanoid whose root is the pelvis: its legs would stand in the floor)
    floor_height: float | None = None


OPERATOR_INPUTS = ("button", "toggle", "button_secondary")


@dataclass(frozen=True)
class OperatorSpec:
    """[operator]: phone inputs bound to pipeline actions ("" = unbound).

    A "toggle" binding follows the app's latched switch (on = active); a button binding flips
    the mode on each press. Every change re-anchors, so nothing jumps.
    """

    slow: str  #: slow mode: position scaling x slow_scale
    slow_scale: float  #: [-] in [0.05, 1]
    lock_translation: str  #: hold the EE position (rotation still follows)
    lock_rotation: str  #: hold the EE orientation (position still follows)
    reanchor: str  #: each press re-anchors the mapping at the current phone and EE poses
    hand: str  #: close / open the hand (or gripper) instead of retargeting


@dataclass(frozen=True)
class HandMountSpec:
    """[hand]: a dexterous hand on the arm's flange, driven by the retargeter."""

    config: str  #: hand file: controllers/hands/<name>.toml or a path
    parent: str  #: arm link the hand's root is fixed to
    xyz: np.ndarray  #: mount offset [m] in the parent link
    rpy: np.ndarray  #: mount rotation [rad]
    kp: float  #: MuJoCo servo gain of the finger joints [N m/rad]
    kv: float  #: [N m s/rad]
    armature: float  #: [kg m^2]


@dataclass(frozen=True)
class ControllerConfig:
    """A whole controller file."""

    name: str
    path: str
    model: ModelSpec
    limits: LimitSpec
    workspace: WorkspaceSpec
    trajectory: TrajectorySpec
    ik: IKSpec
    mapping: MappingSpec
    supervisor: SupervisorSpec
    sim: SimSpec
    rate: float  #: control rate [Hz]
    hand: HandMountSpec | None = None
    operator: OperatorSpec = OperatorSpec("", 0.3, "", "", "", "")

    @staticmethod
    def load(name_or_path: str | os.PathLike) -> "ControllerConfig":
        """Load ``controllers/<name>.toml`` or a .toml path: each section read by its own reader below,
        every key checked, an unknown key an error.

        Raises:
            ConfigError: naming the field, the value and the allowed range.
        """
        data, path = load_toml(name_or_path, CONTROLLERS_DIR, "robot")
        top = Table(data, "")
        name = top.string("name", path.stem)
        rate = top.number("rate", 500.0, 50.0, 4000.0, "Hz")
        here = path.parent
        model = _section(top, "model", _read_model, str(here))
        n = len(model.joints)
        limits = _section(top, "limits", _read_limits, n)
        workspace = _section(top, "workspace", _read_workspace)
        trajectory = _section(top, "trajectory", _read_trajectory)
        ik = _section(top, "ik", _read_ik)
        mapping = _section(top, "mapping", _read_mapping, here)
        supervisor = _section(top, "supervisor", _read_supervisor)
        sim = _section(top, "sim", _read_sim, n)
        hand = _section(top, "hand", _read_hand) if top.has("hand") else None
        operator = _section(top, "operator", _read_operator, supervisor.enable)
        top.finish()
        return ControllerConfig(name, str(path), model, limits, workspace, trajectory, ik, mapping, supervisor,
                                sim, rate, hand, operator)


def _section(top: Table, key: str, read, *args):
    """``read(table, *args)`` of the ``[key]`` table; then no key of it may be left unread."""
    t = top.sub(key)
    spec = read(t, *args)
    t.finish()
    return spec


def _read_model(t: Table, base_dir: str) -> ModelSpec:
    """[model]: the model file, frames, joints, home [rad], locked joints [rad or m]."""
    joints = t.strings("joints", None)
    if not joints:
        raise ConfigError("model.joints", joints, "at least one joint name")
    locked = _section(t, "locked", lambda lt: {k: lt.number(k, None, -100.0, 100.0, "rad or m") for k in list(lt.data)})
    return ModelSpec(
        source=t.string("source", None),
        base_dir=base_dir,
        base_frame=t.string("base_frame", ""),
        ee_frame=t.string("ee_frame", None),
        ee_offset=t.vector("ee_offset", [0.0, 0.0, 0.0], 3, -1.0, 1.0, "m"),
        joints=joints,
        home=t.vector("home", None, len(joints), -100.0, 100.0, "rad"),
        locked=locked,
    )


def _read_limits(t: Table, n: int) -> LimitSpec:
    """[limits]: the joints' position [rad], velocity [rad/s], acceleration [rad/s^2], jerk [rad/s^3]."""
    return LimitSpec(
        lower=t.vector("lower", None, n, -100.0, 100.0, "rad"),
        upper=t.vector("upper", None, n, -100.0, 100.0, "rad"),
        margin=t.number("margin", 0.02, 0.0, 0.5, "rad"),
        velocity=t.vector("velocity", None, n, 1e-3, 50.0, "rad/s"),
        velocity_scale=t.number("velocity_scale", 0.5, 0.01, 1.0),
        acceleration=t.vector("acceleration", 10.0, n, 1e-2, 1000.0, "rad/s^2"),
        jerk=t.vector("jerk", None, n, 1.0, 1e6, "rad/s^3"),
    )


def _read_workspace(t: Table) -> WorkspaceSpec:
    """[workspace]: the box [m], half-spaces [nx, ny, nz, d], the braking deceleration [m/s^2]."""
    wmin = t.vector("min", None, 3, -10.0, 10.0, "m")
    wmax = t.vector("max", None, 3, -10.0, 10.0, "m")
    if (wmin >= wmax).any():
        raise ConfigError("workspace.max", wmax.tolist(), f"greater than workspace.min = {wmin.tolist()} on every axis")
    hs = t.matrix("halfspaces", [[0.0, 0.0, 0.0, 1.0]], None, 4) if t.has("halfspaces") else np.zeros((0, 4))
    if len(hs) and (np.linalg.norm(hs[:, :3], axis=1) < 1e-9).any():
        raise ConfigError("workspace.halfspaces", hs.tolist(), "rows [nx, ny, nz, d] with a non-zero normal")
    return WorkspaceSpec(wmin, wmax, hs, t.number("brake_acceleration", 1.5, 0.05, 50.0, "m/s^2"))


def _read_trajectory(t: Table) -> TrajectorySpec:
    """[trajectory]: the Cartesian reference's velocity, acceleration and jerk limits."""
    return TrajectorySpec(
        max_velocity=t.number("max_velocity", 0.8, 1e-3, 5.0, "m/s"),
        max_acceleration=t.number("max_acceleration", 3.0, 1e-2, 100.0, "m/s^2"),
        max_jerk=t.number("max_jerk", 80.0, 1e-1, 5000.0, "m/s^3"),
        max_angular_velocity=t.number("max_angular_velocity", 2.5, 1e-3, 20.0, "rad/s"),
        max_angular_acceleration=t.number("max_angular_acceleration", 20.0, 1e-2, 500.0, "rad/s^2"),
        max_angular_jerk=t.number("max_angular_jerk", 250.0, 1e-1, 20000.0, "rad/s^3"),
    )


def _read_ik(t: Table) -> IKSpec:
    """[ik]: the tasks' weights and gains [1/s], the damping, the hold's deceleration share."""
    return IKSpec(
        position_weight=t.number("position_weight", 1.0, 0.0, 1e6),
        orientation_weight=t.number("orientation_weight", 0.2, 0.0, 1e6),
        posture_weight=t.number("posture_weight", 1e-3, 0.0, 1e3),
        posture_gain=t.number("posture_gain", 1.0, 0.0, 100.0, "1/s"),
        damping=t.number("damping", 1e-5, 1e-12, 1.0),
        gain=t.number("gain", 40.0, 0.0, 1000.0, "1/s"),
        hold_deceleration=t.number("hold_deceleration", 0.5, 0.01, 1.0),
    )


def _read_mapping(t: Table, here: Path) -> MappingSpec:
    """[mapping]: the phone's frame to the robot's base: frame, alignment [rad], scales, locks, the hand
    offset [m] and rotation [rad] (or a mount's)."""
    locks = t.strings("lock_position", [])
    for ax in locks:
        if ax not in ("x", "y", "z"):
            raise ConfigError("mapping.lock_position", list(locks), 'a list of "x", "y", "z"')
    ho = t.vector("hand_offset", None, 3, -2.0, 2.0, "m")
    hand_rpy = t.vector("hand_rpy", [0.0, 0.0, 0.0], 3, -7.0, 7.0, "rad")
    mount = t.string("mount", "")
    if mount:
        if ho is not None or "hand_rpy" in t.data:
            raise ConfigError("mapping.mount", mount, "either mount or hand_offset/hand_rpy, not both")
        ho, hand_rpy = mount_offset(mount, here)
    return MappingSpec(
        frame=t.string("frame", "paper", ("paper", "world")),
        alignment=rpy_matrix(t.vector("alignment_rpy", [0.0, 0.0, 0.0], 3, -7.0, 7.0, "rad")),
        scale=t.number("scale", 1.0, 0.01, 10.0),
        rotation_scale=t.number("rotation_scale", 1.0, 0.0, 5.0),
        lock_position=locks,
        lock_rotation=t.boolean("lock_rotation", False),
        hand_offset=ho,
        hand_rotation=rpy_matrix(hand_rpy),
    )


def _read_supervisor(t: Table) -> SupervisorSpec:
    """[supervisor]: the enable input, the stale gap [s], the hold after a jump [s]."""
    return SupervisorSpec(
        enable=t.string("enable", "button", ("always", "toggle", "button")),
        stale_after=t.number("stale_after", 0.2, 0.01, 10.0, "s"),
        jump_hold=t.number("jump_hold", 0.5, 0.0, 10.0, "s"),
    )


def _read_sim(t: Table, n: int) -> SimSpec:
    """[sim]: MuJoCo's servo gains, armature, floor height [m]."""
    return SimSpec(
        kp=t.vector("kp", 2000.0, n, 1e-3, 1e6, "N m/rad"),
        kv=t.vector("kv", 100.0, n, 0.0, 1e5, "N m s/rad"),
        armature=t.vector("armature", 0.1, n, 0.0, 100.0, "kg m^2"),
        floor_height=t.number("floor_height", 0.0, -10.0, 10.0, "m") if "floor_height" in t.data else None,
    )


def _read_hand_sim(hs: Table) -> dict:
    return dict(kp=hs.number("kp", 3.0, 1e-4, 1e5, "N m/rad"), kv=hs.number("kv", 0.1, 0.0, 1e4, "N m s/rad"),
                armature=hs.number("armature", 0.001, 0.0, 10.0, "kg m^2"))


def _read_hand(t: Table) -> HandMountSpec:
    """[hand]: a hand on the arm: its file, the parent link, the mount pose [m, rad], its MuJoCo gains."""
    return HandMountSpec(
        config=t.string("config", None),
        parent=t.string("parent", None),
        xyz=t.vector("xyz", [0.0, 0.0, 0.0], 3, -1.0, 1.0, "m"),
        rpy=t.vector("rpy", [0.0, 0.0, 0.0], 3, -7.0, 7.0, "rad"),
        **_section(t, "sim", _read_hand_sim),
    )


def _read_operator(t: Table, enable: str) -> OperatorSpec:
    """[operator]: the app's inputs bound to modes, each input at most once and never the enable input."""
    binds: dict[str, str] = {}
    for key in ("slow", "lock_translation", "lock_rotation", "reanchor", "hand"):
        v = t.string(key, "", ("", *OPERATOR_INPUTS))
        if v and v == enable:
            raise ConfigError(f"operator.{key}", v, f'an input other than "{v}" (it engages the robot: [supervisor] enable)')
        if v and v in binds.values():
            other = next(k for k, b in binds.items() if b == v)
            raise ConfigError(f"operator.{key}", v, f"an input not already bound to operator.{other}")
        binds[key] = v
    return OperatorSpec(slow=binds["slow"], slow_scale=t.number("slow_scale", 0.3, 0.05, 1.0),
                        lock_translation=binds["lock_translation"], lock_rotation=binds["lock_rotation"],
                        reanchor=binds["reanchor"], hand=binds["hand"])

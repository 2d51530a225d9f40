"""Hand files (``controllers/hands/*.toml``): one per robot hand, validated once on load.

Every error names the dotted field, the value and the allowed range; unknown
keys are errors. Names of links and joints are checked against the URDF when
the :class:`~teledex_rt.hand.Retargeter` is built (the error then lists the
valid names). See ``controllers/hands/allegro_right.toml`` for the documented
format and ``controllers/hands/README.md`` for the recipe to add a hand.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import CONTROLLERS_DIR, Table, load_toml, rpy_matrix
from ..errors import ConfigError
from ..models import check_model_path

#: Where ``HandConfig.load("allegro_right")`` looks.
HANDS_DIR = CONTROLLERS_DIR / "hands"


@dataclass(frozen=True)
class FrameSpec:
    """[frames.NAME]: an extra frame rigidly attached to a link (a virtual wrist, a fingertip pad)."""

    name: str
    parent: str  #: link (or frame) of the URDF it is attached to
    xyz: np.ndarray  #: position in the parent [m]
    rotation: np.ndarray  #: orientation in the parent (3x3, from rpy [rad])


@dataclass(frozen=True)
class MimicSpec:
    """[model.mimic.NAME]: joint NAME = multiplier * source + offset (adds to / overrides the URDF's mimic tags)."""

    joint: str
    source: str
    multiplier: float
    offset: float  #: [rad or m]


@dataclass(frozen=True)
class HandModelSpec:
    """[model]: where the hand comes from and which joints are commanded."""

    source: str  #: path, package://..., or "erd:<robot>_description/urdf/<file>.urdf"
    base_dir: str  #: folder relative paths are resolved against (the hand file's)
    base_frame: str  #: frame the vectors are expressed in ("" = the model's root); no commanded joint may move it
    #: (in a URDF of an arm and its hand, the palm: the arm's joints are held at model.locked, default 0)
    joints: tuple[str, ...]  #: commanded (independent) joints, in output order
    home: np.ndarray | None  #: open pose [rad]: start, and where a lost hand opens to (None: 0 clipped)
    locked: dict  #: values [rad or m] of URDF joints neither commanded nor mimic (default 0 clipped)
    mimic: tuple[MimicSpec, ...]  #: coupled joints declared here
    urdf_mimic: bool  #: also use the URDF's <mimic> tags


@dataclass(frozen=True)
class InputSpec:
    """[input]: what the landmarks are."""

    handedness: str  #: "right" | "left": the human hand that drives this robot hand
    frame: str  #: "world": MediaPipe world landmarks (camera axes); "wrist": already in the MANO wrist frame
    rate: float  #: nominal detection rate [Hz]: the time step when none is given
    wrist_rotation: np.ndarray  #: MANO wrist axes expressed in the robot's base frame (3x3, from rpy [rad])


@dataclass(frozen=True)
class VectorSpec:
    """[[vectors]]: robot vector origin->task matched to scaling * human vector a->b."""

    origin: str  #: robot link or frame
    task: str  #: robot link or frame
    human: tuple[int, int]  #: MediaPipe landmark indices (from, to)
    weight: float  #: relative weight [1/m^2]


@dataclass(frozen=True)
class SolverSpec:
    """[retarget]: the Gauss-Newton / QP solver."""

    scaling: float  #: robot vector = scaling * human vector
    iterations: int  #: Gauss-Newton steps (QPs) per frame for the ideal joints (the fixed budget)
    command_iterations: int  #: further steps when the velocity limit holds the command back
    regularization: float  #: weight of ||q - q_previous||^2 [m^2/rad^2]
    damping: float  #: Levenberg-Marquardt damping on each step [m^2/rad^2]
    tolerance: float  #: stop early when a step is below this [rad]
    trust_radius: float  #: first trust-region radius of each Gauss-Newton run [rad]
    seeds: int  #: size of the restart table (0: no restarts)
    restart_above: float  #: a finger whose error stays above this may restart from the table [m]
    qp_solver: str  #: "daqp" | "proxsuite": the box-QP backend
    qp_max_iter: int  #: QP solver iteration cap per step


@dataclass(frozen=True)
class PinchSpec:
    """[pinch]: close thumb and finger when the human's are close (with hysteresis)."""

    enabled: bool
    thumb: str  #: robot thumb tip link or frame
    human_thumb: int  #: MediaPipe index of the thumb tip (4)
    fingers: tuple[str, ...]  #: robot finger tip links or frames
    human_fingers: tuple[int, ...]  #: their MediaPipe tip indices
    close_below: float  #: human thumb-finger distance that starts a pinch [m]
    open_above: float  #: human distance that ends it [m] (> close_below: hysteresis)
    distance: float  #: robot thumb-finger frame distance targeted while pinching [m]
    weight: float  #: weight of the pinch vector [1/m^2]


@dataclass(frozen=True)
class HandLimitSpec:
    """[limits]: per commanded joint; positions from the URDF unless given."""

    lower: np.ndarray | None  #: [rad] (None: URDF)
    upper: np.ndarray | None  #: [rad] (None: URDF)
    margin: float  #: kept away from the position limits [rad]
    velocity: np.ndarray | None  #: [rad/s]: per-frame step <= velocity * dt (None: the URDF's)
    max_dt: float  #: longest time step the velocity bound uses [s]


@dataclass(frozen=True)
class LostSpec:
    """[lost]: what the fingers do when the hand is not seen (or the input is bad)."""

    hold: float  #: keep the last fingers this long [s]
    open_velocity: float  #: then move toward home at this speed [rad/s] (0: hold forever)


@dataclass(frozen=True)
class HandConfig:
    """A whole hand file."""

    name: str
    path: str
    model: HandModelSpec
    frames: tuple[FrameSpec, ...]
    input: InputSpec
    vectors: tuple[VectorSpec, ...]
    solver: SolverSpec
    pinch: PinchSpec
    limits: HandLimitSpec
    lost: LostSpec

    @staticmethod
    def load(name_or_path: str | os.PathLike) -> "HandConfig":
        """Load ``controllers/hands/<name>.toml`` or a .toml path.

        Raises:
            ConfigError: naming the field, the value and the allowed range.
        """
        data, path = load_toml(name_or_path, HANDS_DIR, "hand")
        return HandConfig.from_dict(data, path)

    @staticmethod
    def from_dict(data: dict, path: str | os.PathLike = "<dict>") -> "HandConfig":
        """Validate an already-parsed hand file (``path`` anchors relative model paths): one reader per
        section, each through :class:`~teledex_rt.config.Table` (unknown keys refused per section)."""
        path = Path(path)
        top = Table(data, "")
        name = top.string("name", path.stem)
        model = _model_section(top.sub("model"), path)
        frames = _frames_section(top.sub("frames"))
        inp = _input_section(top.sub("input"))
        vectors = _vectors_section(top, data.get("vectors"))
        solver = _retarget_section(top.sub("retarget"))
        pinch = _pinch_section(top.sub("pinch"))
        limits = _limits_section(top.sub("limits"), len(model.joints))
        lost = _lost_section(top.sub("lost"))
        top.finish()
        return HandConfig(name, str(path), model, frames, inp, vectors, solver, pinch, limits, lost)


def _model_section(t: Table, path: Path) -> HandModelSpec:
    joints = t.strings("joints", None)
    if not joints or len(set(joints)) != len(joints):
        raise ConfigError("model.joints", list(joints), "a non-empty list of distinct joint names")
    n = len(joints)
    locked_t = t.sub("locked")
    locked = {k: locked_t.number(k, None, -100.0, 100.0, "rad or m") for k in list(locked_t.data)}
    mimic_t = t.sub("mimic")
    mimic = []
    for jn in list(mimic_t.data):
        m = mimic_t.sub(jn)
        mimic.append(MimicSpec(jn, m.string("source", None), m.number("multiplier", 1.0, -100.0, 100.0),
                               m.number("offset", 0.0, -100.0, 100.0, "rad or m")))
        m.finish()
    model = HandModelSpec(
        source=check_model_path("model.source", t.data.get("source")),
        base_dir=str(path.parent),
        base_frame=t.string("base_frame", ""),
        joints=joints,
        home=t.vector("home", None, n, -100.0, 100.0, "rad"),
        locked=locked,
        mimic=tuple(mimic),
        urdf_mimic=t.boolean("urdf_mimic", True),
    )
    t.used.add("source")
    t.finish()
    return model


def _frames_section(frames_t: Table) -> tuple[FrameSpec, ...]:
    frames = []
    for fn in list(frames_t.data):
        f = frames_t.sub(fn)
        frames.append(FrameSpec(fn, f.string("parent", None), f.vector("xyz", [0.0, 0.0, 0.0], 3, -2.0, 2.0, "m"),
                                rpy_matrix(f.vector("rpy", [0.0, 0.0, 0.0], 3, -7.0, 7.0, "rad"))))
        f.finish()
    return tuple(frames)


def _input_section(t: Table) -> InputSpec:
    inp = InputSpec(
        handedness=t.string("handedness", "right", ("right", "left")),
        frame=t.string("frame", "world", ("world", "wrist")),
        rate=t.number("rate", 30.0, 1.0, 1000.0, "Hz"),
        wrist_rotation=rpy_matrix(t.vector("wrist_rpy", [0.0, 0.0, 0.0], 3, -7.0, 7.0, "rad")),
    )
    t.finish()
    return inp


def _vectors_section(top: Table, raw) -> tuple[VectorSpec, ...]:
    top.used.add("vectors")
    if not isinstance(raw, list) or not raw or not all(isinstance(v, dict) for v in raw):
        raise ConfigError("vectors", raw, "a non-empty array of tables [[vectors]] with origin, task, human, weight")
    vectors = []
    for i, v in enumerate(raw):
        vt = Table(v, f"vectors[{i}]")
        human = _landmark_pair(vt, "human")
        vectors.append(VectorSpec(vt.string("origin", None), vt.string("task", None), human,
                                  vt.number("weight", 1.0, 0.0, 1e6, "1/m^2")))
        vt.finish()
    if not any(v.weight > 0 for v in vectors):
        raise ConfigError("vectors[].weight", [v.weight for v in vectors], "at least one positive weight")
    return tuple(vectors)


def _retarget_section(t: Table) -> SolverSpec:
    solver = SolverSpec(
        scaling=t.number("scaling", 1.0, 0.1, 10.0),
        iterations=t.integer("iterations", 4, 1, 50),
        command_iterations=t.integer("command_iterations", 1, 0, 50),
        regularization=t.number("regularization", 1e-3, 0.0, 1e3, "m^2/rad^2"),
        damping=t.number("damping", 1e-6, 1e-12, 1.0, "m^2/rad^2"),
        tolerance=t.number("tolerance", 1e-4, 0.0, 1.0, "rad"),
        trust_radius=t.number("trust_radius", 1.0, 1e-3, 10.0, "rad"),
        seeds=t.integer("seeds", 256, 0, 100_000),
        restart_above=t.number("restart_above", 0.01, 0.0, 1.0, "m"),
        qp_solver=t.string("qp_solver", "daqp", ("daqp", "proxsuite")),
        qp_max_iter=t.integer("qp_max_iter", 100, 1, 10000),
    )
    t.finish()
    return solver


def _pinch_section(t: Table) -> PinchSpec:
    enabled = t.boolean("enabled", False)
    fingers = t.strings("fingers", [])
    human_fingers = _landmarks(t, "human_fingers", [])
    if len(fingers) != len(human_fingers):
        raise ConfigError("pinch.human_fingers", list(human_fingers),
                          f"one MediaPipe index per pinch.fingers entry ({len(fingers)})")
    close_below = t.number("close_below", 0.025, 0.0, 0.2, "m")
    open_above = t.number("open_above", 0.035, 0.0, 0.3, "m")
    if open_above < close_below:
        raise ConfigError("pinch.open_above", open_above, f">= pinch.close_below = {close_below} m (hysteresis)")
    pinch = PinchSpec(
        enabled=enabled,
        thumb=t.string("thumb", "" if not enabled else None),
        human_thumb=t.integer("human_thumb", 4, 0, 20),
        fingers=fingers,
        human_fingers=human_fingers,
        close_below=close_below,
        open_above=open_above,
        distance=t.number("distance", 0.0, 0.0, 0.2, "m"),
        weight=t.number("weight", 10.0, 0.0, 1e6, "1/m^2"),
    )
    if enabled and not fingers:
        raise ConfigError("pinch.fingers", [], "at least one finger tip link when pinch.enabled = true")
    t.finish()
    return pinch


def _limits_section(t: Table, n: int) -> HandLimitSpec:
    limits = HandLimitSpec(
        lower=t.vector("lower", None, n, -100.0, 100.0, "rad"),
        upper=t.vector("upper", None, n, -100.0, 100.0, "rad"),
        margin=t.number("margin", 0.0, 0.0, 0.5, "rad"),
        velocity=t.vector("velocity", None, n, 1e-3, 1000.0, "rad/s"),
        max_dt=t.number("max_dt", 0.1, 1e-3, 10.0, "s"),
    )
    t.finish()
    return limits


def _lost_section(t: Table) -> LostSpec:
    lost = LostSpec(
        hold=t.number("hold", 0.5, 0.0, 3600.0, "s"),
        open_velocity=t.number("open_velocity", 0.5, 0.0, 100.0, "rad/s"),
    )
    t.finish()
    return lost


def _landmarks(t: Table, key: str, default) -> tuple[int, ...]:
    t.used.add(key)
    v = t.data.get(key, default)
    if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 20 for x in v):
        raise ConfigError(t._name(key), v, "a list of MediaPipe landmark indices in [0, 20]")
    return tuple(v)


def _landmark_pair(t: Table, key: str) -> tuple[int, int]:
    v = _landmarks(t, key, None) if key in t.data else None
    if v is None or len(v) != 2 or v[0] == v[1]:
        raise ConfigError(t._name(key), t.data.get(key), "two distinct MediaPipe landmark indices [from, to] in [0, 20]")
    return v[0], v[1]


def hand_presets() -> list[str]:
    """Names of the hand files in ``controllers/hands``."""
    return sorted(p.stem for p in HANDS_DIR.glob("*.toml")) if HANDS_DIR.is_dir() else []

"""Parameters of the wrist-mounted phone mount: one frozen, validated dataclass.

Every field has a unit, a default and an allowed range (see :data:`FIELDS` or
``MountParams.describe()``); a bad value raises :class:`~teledex_rt.errors.ConfigError`
naming the field, the value and the range. Besides the per-field ranges,
construction runs the geometric checks of :func:`teledex_rt.hardware.layout.check`
(the whole hand in the front camera's view, the phone clear of the forearm).

Presets are ``<wrist>-<phone>``, e.g. ``"M-iphone-15"``: wrist sizes S/M/L
(:data:`WRISTS`) times phone models (:data:`PHONES`). Phone dimensions are the
bare phone as Apple specifies it; **a case is not assumed** (with a thin case,
add its thickness to ``phone_width/length/thickness``). Camera positions are
approximate (about +-2 mm, read off product drawings) and given in the phone's
screen view: origin at the phone body's centre, x toward the right edge, y
toward the top edge (the end with the front camera) [mm]. Check them against
your phone and override them (``--param rear_camera_x=...``) if they differ.

This module and :mod:`.layout` / :mod:`.tph` need numpy and the standard
library only: software reads a mount's T_PH without any CAD library.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from ..config import check_number
from ..errors import ConfigError

__all__ = ["MountParams", "Phone", "Screw", "PHONES", "WRISTS", "SCREWS", "FIELDS", "presets", "DEFAULT_PRESET"]

DEFAULT_PRESET = "M-iphone-15"

#: wrist circumference presets [mm]
WRISTS: dict[str, float] = {"S": 150.0, "M": 170.0, "L": 190.0}


@dataclass(frozen=True)
class Phone:
    """A phone model. All lengths [mm]; points in the screen view from the body centre (x right, y up)."""

    width: float
    length: float
    thickness: float
    rear_camera: tuple[float, float]  #: rear main (wide) camera lens centre: ARKit's origin
    front_camera: tuple[float, float]  #: front camera lens centre
    bump: tuple[float, float, float, float]  #: rear camera plateau x0, y0, x1, y1 (kept uncovered)


_IPHONE_15 = Phone(71.5, 146.7, 7.8, (23.0, 60.5), (7.0, 65.3), (1.75, 39.35, 30.75, 68.35))
#: phone presets (approximate camera positions, see the module docstring)
PHONES: dict[str, Phone] = {
    "iphone-13": _IPHONE_15,
    "iphone-14": _IPHONE_15,
    "iphone-15": _IPHONE_15,
    "iphone-15-pro": Phone(70.6, 146.6, 8.25, (22.3, 60.3), (7.0, 65.2), (-6.2, 31.8, 30.8, 68.8)),
    "iphone-15-pro-max": Phone(76.7, 159.9, 8.25, (24.35, 65.95), (7.0, 71.8), (-7.15, 34.45, 33.85, 75.45)),
    "iphone-se": Phone(67.3, 138.4, 7.3, (24.15, 59.7), (-10.0, 59.2), (18.65, 42.2, 29.65, 65.2)),
}


@dataclass(frozen=True)
class Screw:
    """ISO 4762 socket head cap screw and its printed seats [mm]."""

    d: float  #: nominal diameter
    clearance: float  #: clearance hole diameter
    head_d: float  #: head diameter
    head_h: float  #: head height
    insert_hole: float  #: heat-set insert pocket diameter (the insert's outer diameter is ~0.2-0.6 larger)
    insert_len: float  #: heat-set insert length
    nut_af: float  #: hex nut width across flats
    nut_h: float  #: hex nut height


SCREWS: dict[str, Screw] = {
    "M2.5": Screw(2.5, 2.9, 4.5, 2.5, 3.6, 4.0, 5.0, 2.0),
    "M3": Screw(3.0, 3.4, 5.5, 3.0, 4.0, 5.7, 5.5, 2.4),
    "M4": Screw(4.0, 4.5, 7.0, 4.0, 5.6, 8.1, 7.0, 3.2),
}


def _f(default, unit: str, lo=None, hi=None, doc: str = "", choices: tuple = ()):
    return field(default=default, metadata={"unit": unit, "range": (lo, hi), "doc": doc, "choices": choices})


@dataclass(frozen=True)
class MountParams:
    """Every dimension of the mount. Lengths [mm], angles [deg]. Validated on construction.

    Frames (see :mod:`teledex_rt.hardware.layout`): assembly frame M on the forearm axis at the
    wrist adapter's mid-plane, x distal (toward the fingers), z dorsal, y = z x x.
    """

    # the arm and the hand
    wrist_circumference: float = _f(170.0, "mm", 120.0, 230.0, "circumference where the adapter sits (S 150, M 170, L 190)")
    padding: float = _f(1.5, "mm", 0.0, 6.0, "radial allowance between skin and adapter (sleeve, foam tape)")
    wrist_offset: float = _f(60.0, "mm", 20.0, 150.0, "adapter mid-plane -> wrist joint centre, along the forearm")
    hand_length: float = _f(190.0, "mm", 100.0, 250.0, "wrist -> fingertips (the region that must be in view)")
    hand_width: float = _f(90.0, "mm", 50.0, 130.0, "width of the in-view region (palm + spread fingers)")
    hand_height: float = _f(20.0, "mm", -30.0, 60.0, "height of the hand's dorsal surface above the forearm axis")
    # the phone
    phone_width: float = _f(71.5, "mm", 50.0, 95.0, "bare phone width (add a case's thickness yourself)")
    phone_length: float = _f(146.7, "mm", 100.0, 185.0, "bare phone length")
    phone_thickness: float = _f(7.8, "mm", 5.0, 14.0, "bare phone thickness, without the camera bump")
    phone_clearance: float = _f(0.6, "mm", 0.1, 2.0, "gap per side between phone and pocket")
    rear_camera_x: float = _f(23.0, "mm", -50.0, 50.0, "rear main camera, screen view from the body centre (approx.)")
    rear_camera_y: float = _f(60.5, "mm", -95.0, 95.0, "rear main camera, toward the top edge (approx.)")
    front_camera_x: float = _f(7.0, "mm", -50.0, 50.0, "front camera, screen view from the body centre (approx.)")
    front_camera_y: float = _f(65.3, "mm", -95.0, 95.0, "front camera, toward the top edge (approx.)")
    bump_x0: float = _f(1.75, "mm", -50.0, 50.0, "rear camera plateau, left edge (screen view)")
    bump_y0: float = _f(39.35, "mm", -95.0, 95.0, "rear camera plateau, lower edge")
    bump_x1: float = _f(30.75, "mm", -50.0, 50.0, "rear camera plateau, right edge")
    bump_y1: float = _f(68.35, "mm", -95.0, 95.0, "rear camera plateau, upper edge")
    window_margin: float = _f(2.0, "mm", 0.5, 10.0, "back plate window around the camera plateau")
    # the view
    camera_distance: float = _f(150.0, "mm", 80.0, 400.0, "front camera -> aim point (palm centre)")
    camera_tilt: float = _f(30.0, "deg", 0.0, 80.0, "front camera axis below the forearm axis (0: along it, 90: down)")
    camera_fov: float = _f(65.0, "deg", 30.0, 120.0, "front camera field of view (full cone angle, conservative)")
    aim_along: float = _f(55.0, "mm", 0.0, 250.0, "wrist -> aim point (palm centre) along the hand")
    # fasteners, strap, structure
    screw: str = _f("M3", "", doc="screw size (ISO 4762 socket head)", choices=tuple(SCREWS))
    fastener: str = _f("insert", "", doc="heat-set inserts or captive hex nuts", choices=("insert", "nut"))
    strap_width: float = _f(25.0, "mm", 10.0, 50.0, "hook-and-loop strap width (20 or 25 are standard)")
    strap_thickness: float = _f(3.0, "mm", 1.0, 6.0, "strap slot gap (a double-sided strap folded is ~3 mm)")
    strap_clearance: float = _f(1.0, "mm", 0.2, 3.0, "strap slot length = strap_width + this")
    wall: float = _f(3.0, "mm", 2.0, 8.0, "wall thickness of every part")
    lip_overlap: float = _f(1.5, "mm", 0.5, 4.0, "lips over the phone's long edges, inward from the edge")
    lip_thickness: float = _f(2.0, "mm", 1.2, 4.0, "thickness of those lips")

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            meta = f.metadata
            if meta["choices"]:
                if v not in meta["choices"]:
                    raise ConfigError(f.name, v, " | ".join(meta["choices"]))
                continue
            object.__setattr__(self, f.name, check_number(f.name, v, *meta["range"], meta["unit"]))
        from .layout import check  # the geometric checks (numpy only)

        check(self)

    # ---- presets -------------------------------------------------------------------------------
    @classmethod
    def preset(cls, name: str = DEFAULT_PRESET, **overrides) -> "MountParams":
        """Parameters of preset ``"<S|M|L>-<phone>"`` (see :func:`presets`), with field overrides."""
        wrist, _, phone = name.partition("-")
        if wrist not in WRISTS or phone not in PHONES:
            raise ConfigError("preset", name, ", ".join(presets()))
        return cls.from_parts(wrist, phone, **overrides)

    @classmethod
    def from_parts(cls, wrist: str = "M", phone: str = "iphone-15", **overrides) -> "MountParams":
        """Parameters for a wrist size (S/M/L) and a phone model, with field overrides."""
        if wrist not in WRISTS:
            raise ConfigError("wrist", wrist, " | ".join(WRISTS))
        if phone not in PHONES:
            raise ConfigError("phone", phone, " | ".join(PHONES))
        p = PHONES[phone]
        kw = dict(
            wrist_circumference=WRISTS[wrist], phone_width=p.width, phone_length=p.length,
            phone_thickness=p.thickness, rear_camera_x=p.rear_camera[0], rear_camera_y=p.rear_camera[1],
            front_camera_x=p.front_camera[0], front_camera_y=p.front_camera[1],
            bump_x0=p.bump[0], bump_y0=p.bump[1], bump_x1=p.bump[2], bump_y1=p.bump[3],
        )
        names = {f.name for f in dataclasses.fields(cls)}
        for k in overrides:
            if k not in names:
                raise ConfigError(k, overrides[k], f"a MountParams field: {', '.join(sorted(names))}")
        kw.update(overrides)
        return cls(**kw)

    def replace(self, **changes) -> "MountParams":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    # ---- text ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_toml(self, header: str = "") -> str:
        """Every parameter as ``key = value   # [unit] doc`` lines (loads back with ``MountParams(**toml)``)."""
        lines = [f"# {x}" for x in header.splitlines()] if header else []
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            val = f'"{v}"' if isinstance(v, str) else repr(round(v, 6))
            unit = f"[{f.metadata['unit']}] " if f.metadata["unit"] else ""
            lines.append(f"{f.name} = {val}   # {unit}{f.metadata['doc']}")
        return "\n".join(lines) + "\n"

    @staticmethod
    def describe() -> str:
        """One line per field: name, default, unit, range or choices, meaning."""
        out = []
        for f in dataclasses.fields(MountParams):
            m = f.metadata
            rng = " | ".join(m["choices"]) if m["choices"] else f"[{m['range'][0]:g}, {m['range'][1]:g}] {m['unit']}"
            out.append(f"{f.name} = {f.default!r}  ({rng}): {m['doc']}")
        return "\n".join(out)


#: field name -> (unit, (lo, hi) or None, choices)
FIELDS = {f.name: (f.metadata["unit"], f.metadata["range"], f.metadata["choices"]) for f in dataclasses.fields(MountParams)}


def presets() -> list[str]:
    """Every preset name, ``<wrist>-<phone>``."""
    return [f"{w}-{p}" for w in WRISTS for p in PHONES]


def parse_override(text: str) -> tuple[str, object]:
    """``"camera_distance=230"`` -> ``("camera_distance", 230.0)`` (typed by the field).

    Raises:
        ConfigError: not ``name=value``, an unknown field, or a number that does not parse.
    """
    name, eq, value = text.partition("=")
    name, value = name.strip(), value.strip()
    if not eq or name not in FIELDS:
        raise ConfigError("--param", text, f"NAME=VALUE with NAME one of {', '.join(FIELDS)}")
    if FIELDS[name][2]:
        return name, value
    try:
        return name, float(value)
    except ValueError:
        raise ConfigError(name, value, f"a number [{FIELDS[name][0]}]") from None

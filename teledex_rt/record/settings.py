"""The recording settings file (``teledex_rt/record/defaults.toml`` or ``--record-config PATH``).

Validated once, on load, with :class:`teledex_rt.config.Table`: every error names
the dotted key, the value and the allowed range; an unknown key is an error.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from ..config import Table
from ..errors import ConfigError

DEFAULTS_PATH = Path(__file__).resolve().parent / "defaults.toml"
INPUTS = ("button", "toggle", "button_secondary")
ACTIONS = ("start_stop", "start", "stop", "discard")
CAMERAS = ("scene", "wrist")


@dataclass(frozen=True)
class Binding:
    """One phone gesture: ``input`` ("button" | "toggle" | "button_secondary"), ``long`` press or not."""

    input: str
    long: bool = False

    def text(self) -> str:
        return self.input + (":long" if self.long else "")


@dataclass(frozen=True)
class ButtonSettings:
    """[buttons]: action name -> :class:`Binding` (unbound actions absent); ``long_press`` [s]."""

    bindings: dict
    long_press: float


@dataclass(frozen=True)
class CameraSettings:
    """[cameras]: names recorded, rate [Hz], image size [px], wrist camera geometry [m]."""

    names: tuple[str, ...]
    rate: float
    width: int
    height: int
    wrist_distance: float
    wrist_look_ahead: float
    wrist_side: float


@dataclass(frozen=True)
class Pulse:
    """One vibration: duration [s], intensity and sharpness in [0, 1]."""

    duration: float
    intensity: float
    sharpness: float


@dataclass(frozen=True)
class HapticSettings:
    """[haptics]: pulses per event (None: off), boundary rate limit [s] and margins [m], [rad]."""

    enabled: bool
    start: Pulse
    stop: Pulse
    discard: Pulse
    hold: Pulse
    boundary: Pulse
    boundary_period: float
    workspace_margin: float
    joint_margin: float


@dataclass(frozen=True)
class RecordSettings:
    """A whole recording settings file."""

    path: str
    buttons: ButtonSettings
    keyboard: bool
    cameras: CameraSettings
    flush_period: float
    compression: int
    haptics: HapticSettings

    @staticmethod
    def load(path: str | os.PathLike | None = None, supervisor_enable: str = "button",
             reserved: dict[str, str] | None = None) -> "RecordSettings":
        """Load ``path`` (None: the defaults) on top of the defaults.

        Args:
            path: A .toml file; keys it omits take the defaults' values.
            supervisor_enable: The controller's ``[supervisor] enable`` ("button" | "toggle" | "always"):
                that input engages the robot and may not be bound to an episode action.
            reserved: Inputs the controller's [operator] table binds (input -> action): not bindable either.

        Raises:
            ConfigError: naming the key, the value and the allowed range.
        """
        data, src = _merged(path)
        top = Table(data, "")
        buttons = _buttons_section(top.sub("buttons"), supervisor_enable, reserved)
        t = top.sub("keyboard")
        keyboard = t.boolean("enabled", True)
        t.finish()
        cameras = _cameras_section(top.sub("cameras"))
        t = top.sub("storage")
        flush_period = t.number("flush_period", 0.5, 0.05, 1.0, "s")
        compression = t.integer("compression", 4, 0, 9)
        t.finish()
        haptics = _haptics_section(top.sub("haptics"))
        top.finish()
        return RecordSettings(src, buttons, keyboard, cameras, flush_period, compression, haptics)


def _merged(path: str | os.PathLike | None) -> tuple[dict, str]:
    """The defaults' tables with ``path``'s on top (a table merged key by key), and the source's name."""
    with open(DEFAULTS_PATH, "rb") as f:
        data = tomllib.load(f)
    src = str(DEFAULTS_PATH)
    if path is not None:
        p = Path(os.fspath(path))
        if not p.is_file():
            raise ConfigError("record-config", str(p), "an existing .toml file (see teledex_rt/record/defaults.toml)")
        try:
            with open(p, "rb") as f:
                user = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("record-config", str(p), f"valid TOML ({exc})") from None
        for k, v in user.items():
            if isinstance(v, dict) and isinstance(data.get(k), dict):
                data[k] = {**data[k], **v}
            else:
                data[k] = v
        src = str(p)
    return data, src


def _buttons_section(t: Table, supervisor_enable: str, reserved: dict[str, str] | None) -> ButtonSettings:
    long_press = t.number("long_press", 1.0, 0.2, 5.0, "s")
    bindings: dict[str, Binding] = {}
    for action in ACTIONS:
        text = t.string(action, "")
        if not text:
            continue
        inp, _, mod = text.partition(":")
        if inp not in INPUTS or mod not in ("", "long") or (mod == "long" and inp == "toggle"):
            raise ConfigError(f"buttons.{action}", text,
                              '"" or one of "button", "toggle", "button_secondary", optionally with ":long" '
                              '(not for the latched toggle)')
        if inp == supervisor_enable:
            raise ConfigError(f"buttons.{action}", text,
                              f'an input other than "{inp}": the controller engages the robot with it '
                              "([supervisor] enable)")
        if reserved and inp in reserved:
            raise ConfigError(f"buttons.{action}", text,
                              f'an input other than "{inp}": the controller binds it to operator.{reserved[inp]}')
        b = Binding(inp, mod == "long")
        for other, ob in bindings.items():
            if ob == b:
                raise ConfigError(f"buttons.{action}", text, f"a gesture not already bound to {other!r}")
        bindings[action] = b
    t.finish()
    return ButtonSettings(bindings, long_press)


def _cameras_section(t: Table) -> CameraSettings:
    names = t.strings("names", [])
    for n in names:
        if n not in CAMERAS:
            raise ConfigError("cameras.names", list(names), 'a list of "scene", "wrist"')
    if len(set(names)) != len(names):
        raise ConfigError("cameras.names", list(names), "names without repeats")
    cameras = CameraSettings(
        names=names,
        rate=t.number("rate", 10.0, 0.5, 60.0, "Hz"),
        width=t.integer("width", 160, 16, 1280),
        height=t.integer("height", 120, 16, 960),
        wrist_distance=t.number("wrist_distance", 0.02, 0.0, 1.0, "m"),
        wrist_look_ahead=t.number("wrist_look_ahead", 0.20, 0.01, 1.0, "m"),
        wrist_side=t.number("wrist_side", 0.08, -1.0, 1.0, "m"),
    )
    t.finish()
    return cameras


def _haptics_section(t: Table) -> HapticSettings:
    def pulse(key: str) -> Pulse:
        v = t.vector(key, None, 3, 0.0, 5.0)
        if v[1] > 1.0 or v[2] > 1.0:
            raise ConfigError(f"haptics.{key}", v.tolist(),
                              "[duration s in [0, 5], intensity in [0, 1], sharpness in [0, 1]]")
        return Pulse(float(v[0]), float(v[1]), float(v[2]))

    haptics = HapticSettings(
        enabled=t.boolean("enabled", True),
        start=pulse("start"), stop=pulse("stop"), discard=pulse("discard"), hold=pulse("hold"),
        boundary=pulse("boundary"),
        boundary_period=t.number("boundary_period", 0.25, 0.05, 10.0, "s"),
        workspace_margin=t.number("workspace_margin", 0.005, 0.0, 0.1, "m"),
        joint_margin=t.number("joint_margin", 0.05, 0.0, 0.5, "rad"),
    )
    t.finish()
    return haptics

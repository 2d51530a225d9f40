"""T_PH, the phone -> hand transform a mount implies, and its TOML snippet for ``controllers/``.

T_PH = inv(T_MP) T_MH with the frames of :mod:`.layout`: P is ARKit's phone frame (origin at the
rear main camera on the back face, x right, y up, z out of the screen), H the hand frame (origin
at the wrist joint centre, x toward the fingers, z dorsal). The controller's ``[mapping]`` keys
``hand_offset`` [m] and ``hand_rpy`` [rad] (URDF roll-pitch-yaw, R = Rz(yaw) Ry(pitch) Rx(roll),
as :func:`teledex_rt.config.rpy_matrix`) hold it, and the pipeline tracks T_AH = T_AP T_PH.

numpy, and Pinocchio's roll-pitch-yaw: no CAD library needed.
"""

from __future__ import annotations

import os
import tomllib

import numpy as np

from ..config import rpy_matrix
from ..errors import ConfigError
from .layout import layout
from .params import MountParams

__all__ = ["t_ph", "t_ph_toml", "load_t_ph", "t_ph_from_keys", "t_ph_from_toml", "is_t_ph"]


def t_ph(params: MountParams) -> np.ndarray:
    """T_PH of the mount (4x4; translation [m], as the controller files use)."""
    lay = layout(params)
    T = np.linalg.inv(lay.T_MP) @ lay.T_MH
    T[:3, 3] *= 1e-3
    return T


def _rpy(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw [rad], R = Rz(yaw) Ry(pitch) Rx(roll): Pinocchio's ``rpy.matrixToRpy``."""
    import pinocchio as pin

    return pin.rpy.matrixToRpy(np.asarray(R, float))


def t_ph_from_keys(hand_offset, hand_rpy) -> np.ndarray:
    """4x4 from the controller keys (``hand_offset`` [m], ``hand_rpy`` [rad])."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(np.asarray(hand_rpy, float))
    T[:3, 3] = np.asarray(hand_offset, float)
    return T


def t_ph_toml(params: MountParams, preset: str | None = None) -> str:
    """The snippet: comments on where it comes from, then the two keys to paste into ``[mapping]``."""
    T = t_ph(params)
    off = T[:3, 3]
    rpy = _rpy(T[:3, :3])
    name = preset or "custom parameters"
    return (
        f"# T_PH (phone -> hand) of the printed teledex-rt wrist mount, preset {name}:\n"
        f"#   wrist_circumference = {params.wrist_circumference:g} mm, phone {params.phone_width:g} x "
        f"{params.phone_length:g} x {params.phone_thickness:g} mm,\n"
        f"#   camera_distance = {params.camera_distance:g} mm, camera_tilt = {params.camera_tilt:g} deg, "
        f"wrist_offset = {params.wrist_offset:g} mm (all parameters: params.toml).\n"
        "# P: ARKit's phone frame (rear main camera; x right, y up, z out of the screen);\n"
        "# H: wrist joint centre (x toward the fingers, z out of the back of the hand).\n"
        "# In the [mapping] table of your controller file (controllers/<robot>.toml): either\n"
        f"#   mount = \"{preset or 'path/to/params.toml'}\"   (T_PH computed from the mount), or paste the two lines below;\n"
        "# and set alignment_rpy for the hand frame ([0, 0, 0]: operator facing the way the robot faces, palm down).\n"
        "# The phone's play in its pocket is +-phone_clearance; camera positions are approximate.\n"
        f"hand_offset = [{off[0]:.6f}, {off[1]:.6f}, {off[2]:.6f}]   # [m]\n"
        f"hand_rpy = [{rpy[0]:.8f}, {rpy[1]:.8f}, {rpy[2]:.8f}]   # [rad]\n"
    )


def load_t_ph(path: str | os.PathLike) -> np.ndarray:
    """Read a ``t_ph.toml`` snippet back as a 4x4 (translation [m]).

    Raises:
        ConfigError: the file is missing, not TOML, or lacks the keys.
    """
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("t_ph", os.fspath(path), "an existing t_ph.toml") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("t_ph", os.fspath(path), f"valid TOML ({exc})") from None
    return t_ph_from_toml(data)


def is_t_ph(data: dict) -> bool:
    """Whether parsed TOML is a T_PH snippet (keys, or a ``[mapping]`` table holding them)."""
    return "hand_offset" in data.get("mapping", data)


def t_ph_from_toml(data: dict) -> np.ndarray:
    """4x4 from a parsed ``t_ph.toml`` (its keys, or a ``[mapping]`` table holding them).

    Raises:
        ConfigError: a key is missing or not 3 numbers.
    """
    data = data.get("mapping", data)
    for key in ("hand_offset", "hand_rpy"):
        v = data.get(key)
        if not isinstance(v, list) or len(v) != 3 or not all(isinstance(x, (int, float)) for x in v):
            raise ConfigError(f"t_ph.{key}", v, "a list of 3 numbers")
    return t_ph_from_keys(data["hand_offset"], data["hand_rpy"])

"""`teledex`'s MujocoHandler: make MuJoCo bodies, sites or geoms follow the phone.

Same names, options and maths as ``teledex.MujocoHandler``. Added:

- an unknown name raises :class:`ConfigError` listing the valid names (``teledex``
  silently linked id -1, i.e. the world body);
- ``lock``: pass the ``threading.Lock`` you hold around ``mj_step`` and the
  handler writes under it, so the simulation never sees a half-written pose.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..errors import ConfigError

_KINDS = {0: "body", 1: "site", 2: "geom"}


@dataclass
class LinkedFrame:
    """A MuJoCo frame driven by the phone pose.

    The pose applied is ``post_transform @ P @ pre_transform`` where ``P`` has
    rotation ``R_phone @ rotation_origin`` and translation
    ``scale * p_phone + position_origin`` [m], then clipped to
    ``position_limits`` [m] (3x2). A mocap body gets ``mocap_pos``/``mocap_quat``;
    other bodies, sites and geoms get their model ``pos``/``quat``.
    """

    id: int
    frame_type: int
    scale: float
    position_origin: np.ndarray
    rotation_origin: np.ndarray
    post_transform: np.ndarray
    pre_transform: np.ndarray
    position_limits: np.ndarray | None
    toggle_fn: Callable[[], Any] | None
    button_fn: Callable[[], Any] | None
    vibrate_fn: Callable[[], bool] | None
    disable_pos: bool
    disable_rot: bool
    last_toggle: bool = False

    def pose(self, latest_data: dict) -> np.ndarray | None:
        """The 4x4 pose this frame should take for ``latest_data`` (None without data)."""
        if latest_data.get("rotation") is None or latest_data.get("position") is None:
            return None
        pose = np.eye(4)
        pose[:3, :3] = np.asarray(latest_data["rotation"]) @ self.rotation_origin
        pose[:3, 3] = np.asarray(latest_data["position"]) * self.scale + self.position_origin
        pose = self.post_transform @ pose @ self.pre_transform
        if self.position_limits is not None:
            pose[:3, 3] = np.clip(pose[:3, 3], self.position_limits[:, 0], self.position_limits[:, 1])
        return pose

    def update(self, model: Any, data: Any, latest_data: dict, mujoco: Any, lock: Any = None) -> bool:
        """Apply the phone pose; returns True when this frame asks for a vibration."""
        pose = self.pose(latest_data)
        if pose is None:
            return False
        toggle = latest_data.get("toggle")
        if toggle is not None and self.toggle_fn is not None and toggle != self.last_toggle:
            self.toggle_fn()
            self.last_toggle = toggle
        if latest_data.get("button") and self.button_fn is not None:
            self.button_fn()
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, pose[:3, :3].flatten())
        with lock if lock is not None else _NOLOCK:
            self._write(model, data, pose[:3, 3], quat)
        if self.vibrate_fn is not None:
            return bool(self.vibrate_fn())
        return False

    def _write(self, model: Any, data: Any, pos: np.ndarray, quat: np.ndarray) -> None:
        if self.frame_type == 0:
            mocap_id = model.body(self.id).mocapid[0]
            if mocap_id != -1:
                target_pos, target_quat = data.mocap_pos[mocap_id], data.mocap_quat[mocap_id]
            else:
                target_pos, target_quat = model.body_pos[self.id], model.body_quat[self.id]
        elif self.frame_type == 1:
            target_pos, target_quat = model.site_pos[self.id], model.site_quat[self.id]
        else:
            target_pos, target_quat = model.geom_pos[self.id], model.geom_quat[self.id]
        if not self.disable_rot:
            target_quat[:] = quat
        if not self.disable_pos:
            target_pos[:] = pos


class _NoLock:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


_NOLOCK = _NoLock()


def _matrix(name: str, value: Any, shape: tuple[int, ...], default: np.ndarray) -> np.ndarray:
    if value is None:
        return default
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != shape or not np.isfinite(a).all():
        raise ConfigError(name, value, f"a finite array of shape {shape}")
    return a


class MujocoHandler:
    """Handler for MuJoCo: add it to a :class:`Session` and link frames to the phone.

    Example::

        session = teledex_rt.Session()
        handler = teledex_rt.MujocoHandler(model, data)
        session.add_handler(handler)
        handler.link_body("eef_target")
        session.start()

    Args:
        model, data: ``mujoco.MjModel`` and ``mujoco.MjData``.
        lock: Optional lock the handler holds while writing (hold it around ``mj_step``).
    """

    def __init__(self, model: Any, data: Any, lock: threading.Lock | None = None):
        import mujoco

        self.mujoco = mujoco
        self.model = model
        self.data = data
        self.lock = lock
        self.linked_frames: list[LinkedFrame] = []

    def update(self, session: Any, latest_data: dict) -> bool:
        """Called by the session on new data; returns True when a vibration is wanted."""
        should_vibrate = False
        for frame in self.linked_frames:
            if frame.update(self.model, self.data, latest_data, self.mujoco, self.lock):
                should_vibrate = True
        return should_vibrate

    def _link(self, kind: int, name: str, scale: float = 1.0, position_origin: Any = None,
              rotation_origin: Any = None, post_transform: Any = None, pre_transform: Any = None,
              position_limits: Any = None, toggle_fn: Callable | None = None, button_fn: Callable | None = None,
              vibrate_fn: Callable | None = None, disable_pos: bool = False, disable_rot: bool = False) -> LinkedFrame:
        obj = (self.mujoco.mjtObj.mjOBJ_BODY, self.mujoco.mjtObj.mjOBJ_SITE, self.mujoco.mjtObj.mjOBJ_GEOM)[kind]
        fid = self.mujoco.mj_name2id(self.model, obj, name)
        if fid < 0:
            count = (self.model.nbody, self.model.nsite, self.model.ngeom)[kind]
            names = [self.mujoco.mj_id2name(self.model, obj, i) for i in range(count)]
            valid = ", ".join(repr(n) for n in names if n) or "none (name them in the MJCF)"
            raise ConfigError(f"link_{_KINDS[kind]}.name", name, f"a {_KINDS[kind]} name of this model: {valid}")
        if not isinstance(scale, (int, float)) or not np.isfinite(scale):
            raise ConfigError(f"link_{_KINDS[kind]}.scale", scale, "a finite number")
        limits = None
        if position_limits is not None:
            limits = _matrix("position_limits", position_limits, (3, 2), np.zeros((3, 2)))
            if (limits[:, 0] > limits[:, 1]).any():
                raise ConfigError("position_limits", position_limits, "rows [min, max] [m] with min <= max")
        frame = LinkedFrame(
            id=fid,
            frame_type=kind,
            scale=float(scale),
            position_origin=_matrix("position_origin", position_origin, (3,), np.zeros(3)),
            rotation_origin=_matrix("rotation_origin", rotation_origin, (3, 3), np.eye(3)),
            post_transform=_matrix("post_transform", post_transform, (4, 4), np.eye(4)),
            pre_transform=_matrix("pre_transform", pre_transform, (4, 4), np.eye(4)),
            position_limits=limits,
            toggle_fn=toggle_fn,
            button_fn=button_fn,
            vibrate_fn=vibrate_fn,
            disable_pos=bool(disable_pos),
            disable_rot=bool(disable_rot),
        )
        self.linked_frames.append(frame)
        return frame

    def link_body(self, name: str, *args: Any, **options: Any) -> LinkedFrame:
        """Link a body (a mocap body gets mocap_pos/quat). Options as ``teledex``:
        scale, position_origin, rotation_origin, post_transform, pre_transform,
        position_limits, toggle_fn, button_fn, vibrate_fn, disable_pos, disable_rot."""
        return self._link(0, name, *args, **options)

    def link_site(self, name: str, *args: Any, **options: Any) -> LinkedFrame:
        """Link a site (its model pos/quat). Options as :meth:`link_body`."""
        return self._link(1, name, *args, **options)

    def link_geom(self, name: str, *args: Any, **options: Any) -> LinkedFrame:
        """Link a geom (its model pos/quat). Options as :meth:`link_body`."""
        return self._link(2, name, *args, **options)

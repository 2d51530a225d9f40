"""Camera images of the MuJoCo scene: the fixed ``scene`` camera and a ``wrist`` camera riding on the EE.

The wrist camera is a free MuJoCo camera placed each frame ``wrist_distance`` behind the EE point
along the tool (z) axis of the EE body and ``wrist_side`` to its side (EE y axis), looking at the
point ``wrist_look_ahead`` ahead of the EE along the tool axis (no roll: MuJoCo's free camera keeps z up).
Rendering never changes the simulation (it only recomputes kinematics with ``mj_forward``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ConfigError
from .mujoco_scene import SCENE_CAMERA
from .render import FreeCamera, Offscreen, name_id, new_data

if TYPE_CHECKING:  # the recording's settings type, for the annotations only (this room does not import record/)
    from ..record.settings import CameraSettings



class CameraRig:
    """Offscreen renders of a connected :class:`teledex_rt.robot.MujocoRobot`.

    Args:
        robot: The connected MuJoCo robot (its model and data are read, never written, except kinematics).
        settings: The ``[cameras]`` table.
        ee_body: Name of the EE body for the wrist camera (falls back to the body of the last commanded joint).

    Raises:
        ConfigError: a ``scene`` camera the model lacks, or a size over the model's offscreen buffer.
        RobotError: no OpenGL context (:class:`teledex_rt.robot.render.Offscreen`).
    """

    def __init__(self, robot, settings: CameraSettings, ee_body: str = ""):
        self.robot, self.settings = robot, settings
        m = robot.model
        bid = name_id(m, "body", ee_body) if ee_body else -1
        if bid < 0:
            bid = int(m.jnt_bodyid[name_id(m, "joint", robot.joint_names[-1])])
        self.ee_body = bid
        if "scene" in settings.names and name_id(m, "camera", SCENE_CAMERA) < 0:
            raise ConfigError("cameras.names", list(settings.names), "cameras of the model (it has no 'scene')")
        offw, offh = int(m.vis.global_.offwidth), int(m.vis.global_.offheight)
        if settings.width > offw or settings.height > offh:
            raise ConfigError("cameras.width/height", [settings.width, settings.height],
                              f"at most the model's offscreen buffer {offw} x {offh}")
        self.renderer = Offscreen(m, settings.width, settings.height)

    @property
    def names(self) -> tuple[str, ...]:
        return self.settings.names

    def _wrist_camera(self) -> FreeCamera:
        """The wrist camera where the EE stands now (see the module docstring)."""
        d = self.robot.data
        p = d.xpos[self.ee_body]
        R = d.xmat[self.ee_body].reshape(3, 3)
        s = self.settings
        eye = p - s.wrist_distance * R[:, 2] + s.wrist_side * R[:, 1]  # behind the flange, to its side
        look = p + s.wrist_look_ahead * R[:, 2]
        v = look - eye
        dist = float(np.linalg.norm(v))
        f = v / dist
        return FreeCamera(lookat=look, distance=dist, azimuth=math.degrees(math.atan2(f[1], f[0])),
                          elevation=math.degrees(math.asin(float(np.clip(f[2], -1.0, 1.0)))))

    def render_all(self) -> dict[str, np.ndarray]:
        """One (H, W, 3) uint8 image per configured camera, of the current state."""
        d = self.robot.data
        self.renderer.forward(d)
        return {name: self.renderer.render(d, self._wrist_camera() if name == "wrist" else SCENE_CAMERA)
                for name in self.settings.names}

    def close(self) -> None:
        self.renderer.close()


class _View:
    """A model and a private MjData: what a :class:`CameraRig` reads, on the camera thread."""

    def __init__(self, model, data, joint_names):
        self.model, self.data, self.joint_names = model, data, joint_names


class CameraWorker:
    """A :class:`CameraRig` on its own thread, for live recording: the control thread only snapshots the
    state (:meth:`request`: qpos and the target marker copied); the worker renders it into its own
    MjData (MuJoCo releases the GIL while it renders), the latest request winning when it is busy
    (:attr:`skipped` counts the ones that were replaced), and :meth:`collect` hands the finished images
    back with the time of the state they show. Rendering with software EGL is slow (a frame takes longer
    than many control periods): on the control thread it would set the control loop's rate.

    Raises:
        RobotError / ConfigError: as :class:`CameraRig` (raised here, from the worker's start).
    """

    def __init__(self, robot, settings: CameraSettings, ee_body: str = ""):
        import collections
        import threading

        self.robot, self.settings, self.names = robot, settings, settings.names
        self._cond = threading.Condition()
        self._pending = None
        self._done = collections.deque()
        self._stop = False
        self.requested = self.rendered = self.skipped = 0
        self._error: BaseException | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ee_body,), name="cameras", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise self._error

    def request(self, t: float) -> None:
        """Snapshot the robot's state at tick time ``t`` [s] for the next render (control thread)."""
        d = self.robot.data
        snap = (t, d.qpos.copy(), d.mocap_pos.copy(), d.mocap_quat.copy())
        with self._cond:
            if self._pending is not None:
                self.skipped += 1
            self._pending = snap
            self.requested += 1
            self._cond.notify()

    def collect(self) -> list:
        """The images rendered since the last call: [(t, {camera: (H, W, 3) uint8})]."""
        with self._cond:
            out = list(self._done)
            self._done.clear()
        return out

    def _run(self, ee_body: str) -> None:
        try:
            m = self.robot.model
            d = new_data(m)
            rig = CameraRig(_View(m, d, self.robot.joint_names), self.settings, ee_body)
        except BaseException as exc:  # noqa: BLE001 - re-raised by __init__
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._pending is not None or self._stop)
                    if self._stop:
                        return
                    (t, qpos, mpos, mquat), self._pending = self._pending, None
                d.qpos[:] = qpos
                d.mocap_pos[:] = mpos
                d.mocap_quat[:] = mquat
                images = rig.render_all()
                with self._cond:
                    self._done.append((t, images))
                    self.rendered += 1
        finally:
            rig.close()

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(5.0)

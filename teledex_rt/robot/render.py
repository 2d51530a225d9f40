"""Pictures of MuJoCo scenes: offscreen renders, small MJCF scenes, the interactive viewer.

Outside the simulated robot, whatever draws a MuJoCo scene draws it through here (the demo, the
recorder's cameras, the hardware pictures): see docs/architecture.md, "the rooms".

- :class:`FreeCamera`: MuJoCo's free camera (look-at point, distance, azimuth, elevation);
- :class:`Offscreen`: one offscreen renderer of a model, pictures of an MjData's state;
- :class:`MjcfScene`: a model compiled from MJCF text with its own data, to step and picture;
- :func:`name_id`, :func:`new_data`: a named object's id, a fresh MjData;
- :func:`open_viewer`: MuJoCo's interactive window on a :class:`~teledex_rt.robot.MujocoRobot`;
- :func:`headless_gl`: EGL when there is no display.

``mujoco`` is imported only when one of these is made or called, never by importing this module.
Without a display MuJoCo renders only with ``MUJOCO_GL=egl`` set before it is first imported.

Thread-safety: an :class:`Offscreen` (and its GL context) belongs to the thread that made it.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .base import RobotError

__all__ = ["FreeCamera", "MjcfScene", "Offscreen", "headless_gl", "name_id", "new_data", "open_viewer"]

log = logging.getLogger(__name__)


def headless_gl() -> None:
    """Offscreen rendering through EGL when there is no display: sets ``MUJOCO_GL=egl`` unless the
    user chose a backend (``MUJOCO_GL``) or there is a display (``DISPLAY``). It takes effect only
    before ``mujoco`` is first imported."""
    if not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


@dataclass(frozen=True)
class FreeCamera:
    """MuJoCo's free camera (no roll: it keeps the world's z up).

    Attributes:
        lookat: The point looked at, world frame [m], 3 numbers.
        distance: From the camera to ``lookat`` [m].
        azimuth: Direction of view about the world z axis [deg] (0: looking along +x).
        elevation: Direction of view above the horizontal [deg] (negative: looking down).
    """

    lookat: Sequence[float]
    distance: float
    azimuth: float
    elevation: float


def name_id(model, kind: str, name: str) -> int:
    """Id of the ``kind`` object called ``name`` in ``model`` (a :class:`mujoco.MjModel`), -1 if none.

    Args:
        kind: MuJoCo's object type in lower case: ``"body"``, ``"joint"``, ``"geom"``, ``"site"``,
            ``"camera"``, ``"actuator"``, ``"key"``, ...
    """
    import mujoco

    return int(mujoco.mj_name2id(model, getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}"), name))


def new_data(model):
    """A fresh :class:`mujoco.MjData` of ``model`` (its initial state: ``qpos0``, time 0 s)."""
    import mujoco

    return mujoco.MjData(model)


class Offscreen:
    """An offscreen renderer of one model: (height, width, 3) uint8 RGB pictures of an MjData's state.

    Args:
        model: The :class:`mujoco.MjModel`.
        width: Picture width [px], at most the model's offscreen buffer (``<global offwidth>``).
        height: Picture height [px], at most ``offheight``.

    Raises:
        RobotError: no OpenGL context (without a display set ``MUJOCO_GL=egl`` before importing
            mujoco; on Debian ``apt-get install libegl1``), or a size over the offscreen buffer.

    Use it as a context manager or :meth:`close` it; one thread uses it (see the module docstring).
    """

    def __init__(self, model, width: int, height: int):
        import mujoco

        try:
            self._renderer = mujoco.Renderer(model, height=int(height), width=int(width))
        except Exception as e:  # noqa: BLE001 - the GL backends raise various types
            raise RobotError(f"cannot create a MuJoCo renderer ({type(e).__name__}: {e}); without a display set "
                             "MUJOCO_GL=egl before importing mujoco (Debian: apt-get install libegl1)") from None
        self._model = model
        self._free = mujoco.MjvCamera()
        self._free.type = mujoco.mjtCamera.mjCAMERA_FREE

    @property
    def width(self) -> int:
        """Picture width [px]."""
        return int(self._renderer.width)

    @property
    def height(self) -> int:
        """Picture height [px]."""
        return int(self._renderer.height)

    def forward(self, data) -> None:
        """Recompute ``data``'s kinematics (``mj_forward``: body, camera and marker poses from its qpos and
        mocap poses) so a picture shows its current state; simulated time does not advance."""
        import mujoco

        mujoco.mj_forward(self._model, data)

    def render(self, data, camera: str | int | FreeCamera = -1) -> np.ndarray:
        """A picture of ``data`` as its kinematics stand (see :meth:`forward`), shape (height, width, 3), uint8
        (a new array).

        Args:
            data: The :class:`mujoco.MjData` of this renderer's model.
            camera: A camera of the model (name or id), -1 for MuJoCo's default free camera, or a
                :class:`FreeCamera`.
        """
        if isinstance(camera, FreeCamera):
            c = self._free
            c.lookat[:] = camera.lookat
            c.distance = camera.distance
            c.azimuth = camera.azimuth
            c.elevation = camera.elevation
            camera = c
        self._renderer.update_scene(data, camera=camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        """Free the GL context and buffers."""
        self._renderer.close()

    def __enter__(self) -> Offscreen:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class MjcfScene:
    """A MuJoCo model compiled from MJCF text, with its own :class:`mujoco.MjData`: a small scene to step and
    to picture (the link demo's mocap phone, the hardware's parts). Not a :class:`Robot`: no servos, no limits.

    Args:
        xml: The MJCF text (file names in it absolute, or relative to the working directory).

    Attributes:
        model: The :class:`mujoco.MjModel`.
        data: Its :class:`mujoco.MjData` (initial state).

    Raises:
        ValueError: MuJoCo rejects the MJCF (its message says where).
    """

    def __init__(self, xml: str):
        import mujoco

        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)

    def step(self) -> None:
        """Advance the physics by one timestep (``model.opt.timestep`` [s])."""
        import mujoco

        mujoco.mj_step(self.model, self.data)

    def render(self, camera: str | int | FreeCamera, width: int, height: int) -> np.ndarray:
        """A picture of the current state (kinematics recomputed first), shape (height, width, 3), uint8.

        Args:
            camera: As :meth:`Offscreen.render`.
            width: Picture width [px], at most the model's ``offwidth``.
            height: Picture height [px], at most the model's ``offheight``.

        Raises:
            RobotError: as :class:`Offscreen`.
        """
        with Offscreen(self.model, width, height) as r:
            r.forward(self.data)
            return r.render(self.data, camera)


def open_viewer(robot):
    """MuJoCo's interactive window on a connected :class:`~teledex_rt.robot.MujocoRobot` (its model and data).

    Returns the passive viewer (``mujoco.viewer.launch_passive``): the caller keeps stepping the robot and
    calls its ``sync()`` to redraw (``teledex-rt sim --viewer``: at most every 1/60 s of tick time) and
    ``close()`` at the end. Needs a display.
    """
    import mujoco.viewer

    return mujoco.viewer.launch_passive(robot.model, robot.data)

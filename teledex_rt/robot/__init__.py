"""The robot stage: a small interface (read state, send command) and its MuJoCo implementation.

- :class:`Robot` (``connect``, ``disconnect``, ``is_connected``, ``read_state``,
  ``send_command``), :class:`RobotState`, :class:`Command`, :class:`RobotError`;
- :func:`build_scene`: any URDF/MJCF robot in a MuJoCo scene with position servos;
- :class:`MujocoRobot`: that scene as a :class:`Robot`;
- :class:`teledex_rt.robot.franka.FrankaRobot`: a Franka (FR3, Panda) through pylibfranka
  (import it from its module: the pip extra ``franka``).

``mujoco`` itself is imported only when a scene is built or a MujocoRobot made.
"""

from __future__ import annotations

from .base import Command, Health, Robot, RobotError, RobotState
from .mujoco_robot import MujocoRobot
from .mujoco_scene import build_scene

__all__ = ["Command", "Health", "MujocoRobot", "Robot", "RobotError", "RobotState", "build_scene"]

"""The MuJoCo robot of a controller file: same URDF as the IK, servos from its [sim] table."""

from __future__ import annotations

import math

from .config import ControllerConfig
from .models import find_model


def sim_robot(config: ControllerConfig, control_dt: float, connect: bool = True):
    """A connected :class:`teledex_rt.robot.MujocoRobot` for ``config`` stepping ``control_dt`` [s] per command."""
    from .robot.mujoco_robot import MujocoRobot
    from .robot.mujoco_scene import build_scene

    path = find_model(config.model.source, config.model.base_dir)
    substeps = max(1, math.ceil(control_dt / 0.002 - 1e-9))  # physics step <= 2 ms, dividing the period
    model = build_scene(path, config.model.joints, config.model.home, kp=config.sim.kp, kv=config.sim.kv,
                        armature=config.sim.armature, timestep=control_dt / substeps)
    robot = MujocoRobot(model, config.model.joints, control_dt)
    if connect:
        robot.connect()
    return robot

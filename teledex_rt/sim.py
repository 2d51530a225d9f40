"""The MuJoCo robot of a controller file: same URDF as the IK, servos from its [sim] table."""

from __future__ import annotations

import math

import os

import numpy as np

from .config import ControllerConfig
from .models import compose_urdf, find_model


def resolve_hand_config(config: ControllerConfig) -> str:
    """The [hand] config as a name (controllers/hands/) or a path relative to the controller file."""
    c = config.hand.config
    if c.endswith(".toml") and not os.path.isabs(c):
        return os.path.join(os.path.dirname(config.path), c)
    return c


def sim_robot(config: ControllerConfig, control_dt: float, connect: bool = True, start=None):
    """A connected :class:`teledex_rt.robot.MujocoRobot` for ``config`` stepping ``control_dt`` [s] per command,
    starting at ``start`` (the arm joints [rad]; default the controller's home)."""
    from .robot.mujoco_robot import MujocoRobot
    from .robot.mujoco_scene import build_scene

    path = find_model(config.model.source, config.model.base_dir)
    joints = list(config.model.joints)
    home = np.asarray(config.model.home if start is None else start, float)
    kp, kv, arm = config.sim.kp, config.sim.kv, config.sim.armature
    if config.hand is not None:  # the hand on the flange: one composed URDF, arm joints then hand joints
        from .hand import Retargeter

        h = config.hand
        hand = Retargeter.from_config(resolve_hand_config(config))
        hand_urdf = find_model(hand.config.model.source, hand.config.model.base_dir)
        path = compose_urdf(path, hand_urdf, h.parent, h.xyz, h.rpy, name=config.name)
        m = len(hand.joint_names)
        joints += list(hand.joint_names)
        home = np.concatenate([home, hand.home])
        kp = np.concatenate([kp, np.full(m, h.kp)])
        kv = np.concatenate([kv, np.full(m, h.kv)])
        arm = np.concatenate([arm, np.full(m, h.armature)])
    substeps = max(1, math.ceil(control_dt / 0.002 - 1e-9))  # physics step <= 2 ms, dividing the period
    model = build_scene(path, joints, home, kp=kp, kv=kv, armature=arm, timestep=control_dt / substeps,
                        floor_height=config.sim.floor_height)
    robot = MujocoRobot(model, joints, control_dt)
    if connect:
        robot.connect()
    return robot

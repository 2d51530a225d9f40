"""Handlers a :class:`teledex_rt.Session` calls on new data."""

from .mujoco import LinkedFrame, MujocoHandler

__all__ = ["LinkedFrame", "MujocoHandler"]

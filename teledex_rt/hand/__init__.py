"""The dexterous hand: landmarks -> MANO wrist frame -> constrained fingertip-vector retargeter.

    from teledex_rt.hand import Retargeter
    rt = Retargeter.from_config("allegro_right")        # controllers/hands/allegro_right.toml
    q = rt.retarget(sample.world_landmarks)              # (16,) [rad], never raises
"""

import importlib

_WHERE = {
    "CalibrationResult": "calibrate", "calibrate_scaling": "calibrate", "robot_reach": "calibrate",
    "HANDS_DIR": "config", "HandConfig": "config", "hand_presets": "config", "HandModel": "kinematics",
    "LandmarkError": "landmarks", "WristFrame": "landmarks", "landmarks_to_wrist": "landmarks",
    "landmarks_to_wrist_sequence": "landmarks", "wrist_frame": "landmarks",
    "RetargetResult": "retarget", "Retargeter": "retarget", "RetargetStatus": "retarget",
}


def __getattr__(name: str):
    """Lazy: the hand's CLI parser loads no Pinocchio; ``from teledex_rt.hand import Retargeter`` works as before."""
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_WHERE)

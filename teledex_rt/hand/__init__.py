"""The dexterous hand: landmarks -> MANO wrist frame -> constrained fingertip-vector retargeter.

    from teledex_rt.hand import Retargeter
    rt = Retargeter.from_config("allegro_right")        # controllers/hands/allegro_right.toml
    q = rt.retarget(sample.world_landmarks)              # (16,) [rad], never raises
"""

from .calibrate import CalibrationResult, calibrate_scaling, robot_reach
from .config import HANDS_DIR, HandConfig, hand_presets
from .kinematics import HandModel
from .landmarks import (
    LandmarkError,
    WristFrame,
    landmarks_to_wrist,
    landmarks_to_wrist_sequence,
    wrist_frame,
)
from .retarget import RetargetResult, Retargeter, RetargetStatus

__all__ = [
    "CalibrationResult",
    "HANDS_DIR",
    "HandConfig",
    "HandModel",
    "LandmarkError",
    "RetargetResult",
    "RetargetStatus",
    "Retargeter",
    "WristFrame",
    "calibrate_scaling",
    "hand_presets",
    "landmarks_to_wrist",
    "landmarks_to_wrist_sequence",
    "robot_reach",
    "wrist_frame",
]

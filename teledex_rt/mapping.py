"""Phone pose -> EE target pose: the paper's reset/clutch mapping.

With T_AP0 the phone pose at the anchor (reset or re-engagement) and T_AP the
current one, dT = inv(T_AP0) T_AP, and

    paper:  T_EE = T_EE0 (T_PR dT T_PR^-1),   T_PR = R_EE0^T A

where A (``mapping.alignment_rpy``) says how the phone's axes lie in the robot
base frame (how the operator stands). Conjugating by T_PR makes the target at
the anchor equal T_EE0 exactly, so (re)engaging never jumps; with the EE at its
anchor orientation it is the paper's ``T_EE0 T_PR dT`` motion expressed in the
EE frame. ``world`` mode applies the phone's displacement in the AR world
frame (rotated by A) instead. Position scaling, rotation sensitivity, per-axis
position locks, a rotation lock and the wrist-mounted offset T_PH
(T_AH = T_AP T_PH) are applied here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .config import MappingSpec

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class Anchor:
    """Poses captured at (re)engagement: phone (or hand) and EE, base frame for the EE."""

    phone_position: np.ndarray
    phone_rotation: np.ndarray
    ee_position: np.ndarray
    ee_rotation: np.ndarray


class Mapping:
    """The clutch mapping of one controller file. Not thread-safe: one pipeline owns it."""

    def __init__(self, spec: MappingSpec):
        self.spec = spec
        self.anchor: Anchor | None = None
        self._lock_idx = [_AXES[a] for a in spec.lock_position]
        # operator modes at run time (re-anchor after changing them, so nothing jumps)
        self.speed = 1.0  #: extra position scaling (slow mode: 0.3)
        self.hold_translation = False  #: keep the anchor position
        self.hold_rotation = False  #: keep the anchor orientation
        self._T_PH = None
        if spec.hand_offset is not None:
            self._T_PH = (spec.hand_rotation, np.asarray(spec.hand_offset, float))

    def _hand(self, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """T_AH = T_AP T_PH in wrist-mounted mode, else the phone pose itself."""
        if self._T_PH is None:
            return p, R
        R_ph, p_ph = self._T_PH
        return p + R @ p_ph, R @ R_ph

    def engage(self, phone_position: np.ndarray, phone_rotation: np.ndarray,
               ee_position: np.ndarray, ee_rotation: np.ndarray) -> None:
        """Anchor: from now on the target moves as the phone moves from this pose."""
        p, R = self._hand(phone_position, phone_rotation)
        self.anchor = Anchor(p.copy(), R.copy(), ee_position.copy(), ee_rotation.copy())

    def release(self) -> None:
        self.anchor = None

    def target(self, phone_position: np.ndarray, phone_rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """EE target (position [m], rotation) in the base frame for the current phone pose.

        Raises:
            RuntimeError: not engaged (a programming error, not a runtime condition).
        """
        a = self.anchor
        if a is None:
            raise RuntimeError("Mapping.target() before engage()")
        s = self.spec
        p, R = self._hand(phone_position, phone_rotation)
        A = s.alignment
        if s.frame == "paper":
            dp_local = a.phone_rotation.T @ (p - a.phone_position)  # dT's translation, phone anchor frame
            dR = a.phone_rotation.T @ R  # dT's rotation
            # T_EE0 T_PR dT T_PR^-1 with T_PR = R_EE0^T A:  translation R_EE0 T_PR dp = A dp
            dp_base = A @ dp_local
            rv = pin.log3(dR)
            dR_base = pin.exp3(s.rotation_scale * (A @ rv))  # A dR A^T, angle scaled
        else:  # world: displacement in the AR world frame
            dp_base = A @ (p - a.phone_position)
            rv = pin.log3(R @ a.phone_rotation.T)
            dR_base = pin.exp3(s.rotation_scale * (A @ rv))
        pos = a.ee_position + (s.scale * self.speed) * dp_base
        for i in self._lock_idx:
            pos[i] = a.ee_position[i]
        if self.hold_translation:
            pos = a.ee_position.copy()
        rot = a.ee_rotation if (s.lock_rotation or self.hold_rotation) else dR_base @ a.ee_rotation
        return pos, rot

"""What the pose filter reports: the status of an update, why a sample was gated, the filtered sample
and the estimate at any time."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class FilterStatus(enum.Enum):
    """What :meth:`PoseFilter.update` did with a sample."""

    INIT = "init"  #: the filter (re)started at this sample: first sample, or after a gap > restart_after
    ACCEPTED = "accepted"  #: the sample was filtered in
    GATED = "gated"  #: the sample was rejected; the estimate did not follow it
    JUMP = "jump"  #: gated samples confirmed a real jump; the filter restarted at the new place


class GateReason(enum.Enum):
    """Why a sample was GATED."""

    INVALID = "invalid"  #: non-finite values, wrong shapes, or a rotation that is not one
    TIME = "time"  #: non-finite time, or not later than the previous sample
    POSITION = "position"  #: position innovation > gate.position
    ROTATION = "rotation"  #: rotation innovation > gate.rotation
    MAHALANOBIS = "mahalanobis"  #: normalised innovation > gate.mahalanobis


@dataclass(frozen=True, eq=False)
class FilterUpdate:
    """The result of :meth:`PoseFilter.update`.

    Attributes:
        status: What was done with the sample.
        t: The sample's time [s] (0.0 when it was not a finite number).
        position: The filtered position [m], shape (3,) (a new array). For GATED: the
            estimate predicted to ``t`` (as :meth:`PoseFilter.predict`); before the
            first sample: zeros (check :attr:`PoseFilter.initialized`).
        rotation: The filtered orientation, 3x3 rotation matrix (a new array); for
            GATED as ``position`` (identity before the first sample).
        velocity: Estimated linear velocity [m/s], shape (3,).
        angular_velocity: Estimated body-frame angular velocity [rad/s], shape (3,).
        innovation_position: Norm of measurement minus prediction [m] (0 for INIT and
            invalid samples; for JUMP the size of the jump).
        innovation_rotation: Angle between measurement and prediction [rad].
        mahalanobis: The larger of the position and orientation squared normalised
            innovations ``y^T S^-1 y`` [1] (0 for INIT and invalid samples).
        mahalanobis_position: The position's squared normalised innovation [1].
        mahalanobis_rotation: The orientation's squared normalised innovation [1].
        reason: Why the sample was GATED (None otherwise).
        compute_time: Time spent in :meth:`PoseFilter.update` [s] (``time.perf_counter``).
        acceleration: Estimated linear acceleration [m/s^2], shape (3,).
        angular_acceleration: Estimated body-frame angular acceleration [rad/s^2], shape (3,).
    """

    status: FilterStatus
    t: float
    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    innovation_position: float = 0.0
    innovation_rotation: float = 0.0
    mahalanobis: float = 0.0
    mahalanobis_position: float = 0.0
    mahalanobis_rotation: float = 0.0
    reason: GateReason | None = None
    compute_time: float = 0.0
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True, eq=False)
class FilterEstimate:
    """The result of :meth:`PoseFilter.predict`.

    Attributes:
        t: The time asked for [s].
        position: Predicted position [m], shape (3,).
        rotation: Predicted orientation, 3x3 rotation matrix.
        velocity: Velocity used for the prediction [m/s] (zeros once held).
        angular_velocity: Body-frame angular velocity used [rad/s] (zeros once held).
        age: Time since the last accepted sample [s] (``inf`` for a non-finite ``t``).
        predicted: True when the pose was extrapolated beyond the last accepted sample.
        held: True when ``age`` > ``prediction.max_gap``: the pose is held at the
            prediction made ``max_gap`` after the last accepted sample.
        acceleration: Acceleration used [m/s^2] (zeros once held).
        angular_acceleration: Body-frame angular acceleration used [rad/s^2] (zeros once held).
    """

    t: float
    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    age: float
    predicted: bool
    held: bool
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))

"""The pose filter of the arm pipeline: phone pose samples in, smoothed target pose out.

Phone pose samples arrive at about 60 Hz at irregular times. :class:`PoseFilter`
runs two Kalman filters (``filterpy``'s ``predict``/``update``), one for the
position and one for the orientation, each the same model on the three axes
(so the three share one covariance: one recursion serves all three):

- the voluntary motion: constant acceleration ``[x, v, a]`` driven by
  continuous white jerk, so that a variable sample interval ``dt`` is handled
  exactly;
- the tremor (``tremor_noise > 0``): two damped oscillators over the tremor
  band (7-12 Hz), whose sum adds to the measurement. It is estimated beside the
  voluntary motion and left out of every output: the hand's tremor is removed
  without the delay a low-pass filter of the same strength would add.

Position: state ``x = p [m]``, measurement ``p``. Orientation: an error-state
filter. A reference rotation ``R_hat`` is kept; ``x`` is the body-frame angle
error ``theta [rad]`` (with ``omega [rad/s]``, ``alpha [rad/s^2]``). Each step
predicts, folds the predicted ``theta`` into ``R_hat`` (``R_hat = R_hat @
exp(theta)``, ``theta = 0``), measures ``z = log(R_hat^T R_meas)``, updates,
and folds the corrected ``theta`` into ``R_hat`` again. Rotation matrices are
never averaged.

Gating: a sample whose innovation is larger than the gate (absolute size in
metres / radians, or the chi-square test on the normalised innovation) is
rejected (:attr:`FilterStatus.GATED`) and the estimate does not follow it. When
``gate.confirm`` consecutive gated samples agree with each other, the jump is
real (an ARKit relocalisation): :attr:`FilterStatus.JUMP` is returned and the
filter restarts at the new place, so the caller re-anchors its mapping instead
of letting the robot follow the jump.

Dropouts: across a gap up to ``prediction.max_gap`` the pose is predicted from
the velocities and accelerations, beyond it held. After a gap longer than
``prediction.restart_after`` the velocities are meaningless and the operator
may have moved anywhere (or ARKit relocalised while tracking was lost): the next
sample restarts the filter and is reported as :attr:`FilterStatus.INIT`, the
same as the first sample. **A caller re-anchors its mapping on INIT and on JUMP.**

The real-time path (:meth:`PoseFilter.update`, :meth:`PoseFilter.predict`)
never raises and never returns NaN: bad input is reported as GATED.

Presets are TOML files in ``filters/`` (``default``, ``smooth``, ``reactive``);
see :class:`FilterConfig`.

The package: :mod:`.schema` (:class:`FilterConfig`, the presets), :mod:`.results` (statuses, updates,
estimates), :mod:`.pose_filter` (:class:`PoseFilter`).
"""

from .pose_filter import PoseFilter
from .results import FilterEstimate, FilterStatus, FilterUpdate, GateReason
from .schema import FILTERS_DIR, FilterConfig

__all__ = ["FILTERS_DIR", "FilterConfig", "FilterEstimate", "FilterStatus", "FilterUpdate", "GateReason", "PoseFilter"]

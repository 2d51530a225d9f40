"""The pose filter itself: phone pose samples in, smoothed target pose out.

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
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pinocchio as pin
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update

from .results import FilterEstimate, FilterStatus, FilterUpdate, GateReason
from .schema import FilterConfig

log = logging.getLogger("teledex_rt.filter")


def _rotation_angle(R: np.ndarray) -> float:
    """The angle [rad] of a rotation matrix, in [0, pi] (Pinocchio's log3: the package's one SO(3) toolkit)."""
    return float(np.linalg.norm(pin.log3(R)))


_EYE3 = np.eye(3)
_EYE3.flags.writeable = False
_ORTHO_TOL = 1e-3  # largest |R^T R - I| entry accepted as a rotation
_MAX_COORD = 1e4  # [m] a position coordinate beyond this is invalid (the link's own limit is 10 m)


class _Channel:
    """One channel of the filter (position, or the orientation's error state), the same model on each of
    the three axes: a constant-acceleration voluntary motion ``[x, v, a]`` driven by white jerk of
    density ``q_density``, plus (``tremor_density > 0``) two damped oscillators, each a rotating phasor
    ``[c, s]`` driven by white noise, whose ``c`` adds to the measurement: ``z = x + c1 + c2 + noise``.

    The three axes share the model and the noise, hence the covariance: one (n, n) covariance and one
    gain serve all three, and the state is an (n, 3) matrix (a column per axis). filterpy does the
    covariance algebra (``predict`` and the Joseph-form ``update``); the gain is applied to the three
    columns here.
    """

    def __init__(self, meas_std: float, q_density: float, tremor_density: float, band: tuple[float, float],
                 v_std0: float):
        self.n = n = 3 + (4 if tremor_density > 0.0 else 0)
        self.q = q_density**2  # power spectral density of the white jerk
        self.qt = tremor_density**2
        width = band[1] - band[0]
        self.omega = (2.0 * math.pi * (band[0] + 0.25 * width), 2.0 * math.pi * (band[1] - 0.25 * width))
        self.sigma = math.pi * 0.5 * width  # [1/s] decay: a half-power width of half the band [Hz]
        self.H = np.zeros((1, n))
        self.H[0, 0] = 1.0
        self.H[0, 3::2] = 1.0
        self.R = np.array([[meas_std**2]])
        self.F = np.eye(n)
        self.Q = np.zeros((n, n))
        # initial covariance: the measurement's for the pose, wide ones for the rates (the acceleration's:
        # the velocity's reached in 0.25 s), the tremor's stationary spread (q / 2 sigma) for the oscillators
        self.P0 = np.diag([meas_std**2, v_std0**2, (4.0 * v_std0) ** 2] + [self.qt / (2.0 * self.sigma)] * (n - 3))
        self._k1 = np.zeros((n, 1))
        self.X = np.zeros((n, 3))
        self.P = self.P0.copy()

    def set(self, dt_mean: float, dt: float) -> None:
        """F and Q over a step of dt [s]; the voluntary mean is propagated over dt_mean (<= dt)."""
        F, Q, q = self.F, self.Q, self.q
        d2 = dt * dt
        d3 = d2 * dt
        F[0, 1] = F[1, 2] = dt_mean
        F[0, 2] = 0.5 * dt_mean * dt_mean
        Q[0, 0] = q * d3 * d2 / 20.0
        Q[0, 1] = Q[1, 0] = q * d2 * d2 / 8.0
        Q[0, 2] = Q[2, 0] = q * d3 / 6.0
        Q[1, 1] = q * d3 / 3.0
        Q[1, 2] = Q[2, 1] = q * d2 / 2.0
        Q[2, 2] = q * dt
        if self.n > 3:
            e = math.exp(-self.sigma * dt)
            qt = self.qt * (1.0 - e * e) / (2.0 * self.sigma)  # exact for the decaying phasor
            for i, w in ((3, self.omega[0]), (5, self.omega[1])):
                c, s = e * math.cos(w * dt), e * math.sin(w * dt)
                F[i, i], F[i, i + 1], F[i + 1, i], F[i + 1, i + 1] = c, -s, s, c
                Q[i, i] = Q[i + 1, i + 1] = qt

    def predicted(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, P) one step ahead (new arrays: the current ones stay intact)."""
        return kf_predict(self.X, self.P, self.F, self.Q)

    def innovation(self, X: np.ndarray, P: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, float]:
        """(z - H X, its variance H P H^T + R per axis) for the predicted state."""
        return z - self.H.dot(X)[0], float(self.H.dot(P).dot(self.H.T)[0, 0] + self.R[0, 0])

    def correct(self, X: np.ndarray, P: np.ndarray, y: np.ndarray) -> None:
        """The posterior from the predicted (X, P) and the innovation y (3,)."""
        # filterpy's update of a zero state with a unit measurement returns the gain as the state
        K, self.P = kf_update(self._k1, P, 1.0, self.R, self.H)
        self.X = X + K.dot(y[None, :])

    def smoother_gain(self, P_pred: np.ndarray) -> np.ndarray:
        """The Rauch-Tung-Striebel gain ``C = P F^T P_pred^-1`` from this step (its posterior P, and
        the F just set) to the next (whose predicted covariance is ``P_pred``): call before correcting."""
        return np.linalg.solve(P_pred, self.F.dot(self.P)).T

    def restart(self, x: np.ndarray, keep_velocity: bool) -> None:
        X = np.zeros((self.n, 3))
        X[0] = x
        if keep_velocity:
            X[1] = self.X[1]
        self.X = X
        self.P = self.P0.copy()


class _Step:
    """One accepted sample in the smoother's window: its time [s], the posterior states (position
    channel, orientation error channel with the angle folded into ``R``), and ``link`` to the next step
    (the smoother gains of both channels, the next step's predicted states and predicted rotation)."""

    __slots__ = ("t", "Xp", "Xr", "R", "link")

    def __init__(self, t: float, Xp: np.ndarray, Xr: np.ndarray, R: np.ndarray):
        self.t, self.Xp, self.Xr, self.R, self.link = t, Xp, Xr, R, None


def _clamp_norm(v: np.ndarray, limit: float) -> None:
    n = math.sqrt(float(v @ v))
    if n > limit:
        v *= limit / n


class PoseFilter:
    """Kalman smoothing, jump gating and dropout prediction of the phone pose.

    Not thread-safe: feed it from one thread (the pipeline's). See the module
    docstring for the model.

    Args:
        config: The tuning (default: ``FilterConfig()``, the ``default`` preset).
    """

    def __init__(self, config: FilterConfig | None = None):
        self.config = config or FilterConfig()
        c = self.config
        band = (c.tremor_low, c.tremor_high)
        self._cp = _Channel(c.position_measurement_noise, c.position_process_noise, c.position_tremor_noise,
                            band, 0.5 * c.prediction_max_velocity)
        self._cr = _Channel(c.orientation_measurement_noise, c.orientation_process_noise,
                            c.orientation_tremor_noise, band, 0.5 * c.prediction_max_angular_velocity)
        self._lag = c.smoothing_lag
        self._counts = {s: 0 for s in FilterStatus}
        self.reset()

    # ------------------------------------------------------------------ state

    @property
    def initialized(self) -> bool:
        """True once a sample has been accepted (an estimate exists)."""
        return self._t is not None

    @property
    def last_time(self) -> float | None:
        """Time [s] of the last accepted sample (None before the first)."""
        return self._t

    @property
    def counts(self) -> dict[FilterStatus, int]:
        """How many samples got each status since construction (a copy)."""
        return dict(self._counts)

    def reset(self) -> None:
        """Forget everything: the next sample initialises the filter (INIT)."""
        self._t: float | None = None
        self._R_hat = np.eye(3)
        self._cp.restart(np.zeros(3), keep_velocity=False)
        self._cr.restart(np.zeros(3), keep_velocity=False)
        self._cand: list[tuple[float, np.ndarray, np.ndarray]] = []  # gated samples of a candidate jump
        self._t_prev = -math.inf  # time of the previous valid sample (accepted or gated)
        self._hist: list[_Step] = []  # the accepted samples within the smoothing lag (oldest first)

    def reset_to(self, t: float, position: np.ndarray, rotation: np.ndarray) -> FilterUpdate:
        """Restart the filter at this pose, at rest, at time ``t`` [s] (e.g. on re-anchoring).

        Never raises: with a non-finite time or pose nothing changes and the result is
        GATED (reason INVALID or TIME); otherwise it is INIT.
        """
        t0 = time.perf_counter()
        p, R, t, gated = self._checked(t0, t, position, rotation, -math.inf)
        if gated is not None:
            return gated
        self.reset()
        self._restart(t, p, R, keep_velocity=False)
        return self._result(t0, FilterStatus.INIT, t)

    def _restart(self, t: float, p: np.ndarray, R: np.ndarray, keep_velocity: bool) -> None:
        self._cp.restart(p, keep_velocity)
        self._cr.restart(np.zeros(3), keep_velocity)
        self._R_hat = R.copy()
        self._t = t
        self._t_prev = t
        self._cand.clear()
        self._hist = [_Step(t, self._cp.X.copy(), self._cr.X.copy(), self._R_hat.copy())]

    def _checked(self, t0: float, t, position, rotation, t_after: float):
        """(p, R, t, None) for a valid sample later than ``t_after``, else (None, None, t, GATED result)."""
        p, R = self._valid(position, rotation)
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        if p is None:
            return None, None, t, self._gated(t0, t, GateReason.INVALID)
        if not math.isfinite(t) or t <= t_after:
            return None, None, t, self._gated(t0, t, GateReason.TIME)
        return p, R, t, None

    @staticmethod
    def _valid(position, rotation) -> tuple[np.ndarray | None, np.ndarray | None]:
        try:
            p = np.asarray(position, dtype=float)
            R = np.asarray(rotation, dtype=float)
        except (TypeError, ValueError):
            return None, None
        if p.shape != (3,) or R.shape != (3, 3) or not (np.isfinite(p).all() and np.isfinite(R).all()):
            return None, None
        if not np.abs(p).max() <= _MAX_COORD:  # keeps every innovation finite
            return None, None
        # a rotation (float32 rounding is fine): |R^T R - I| small and det > 0
        if not (np.abs(R.T @ R - _EYE3).max() <= _ORTHO_TOL and np.linalg.det(R) > 0.0):
            return None, None
        return p, R

    # ------------------------------------------------------------------ real-time path

    def update(self, t: float, position: np.ndarray, rotation: np.ndarray) -> FilterUpdate:
        """Filter one sample (time ``t`` [s], position [m] (3,), rotation matrix (3, 3)).

        Never raises, never returns NaN or infinity: non-finite or misshapen input, a
        position coordinate beyond 10 km, a ``rotation`` that is not a rotation matrix
        (largest entry of ``|R^T R - I|`` over 1e-3, or ``det R <= 0``), and a time not
        later than the previous sample's are GATED (reason INVALID or TIME) and leave
        the filter as it was.
        """
        t0 = time.perf_counter()
        p, R, t, gated = self._checked(t0, t, position, rotation, self._t_prev)
        if gated is not None:
            return gated
        c = self.config
        if self._t is None or t - self._t > c.prediction_restart_after:
            if self._t is not None:
                log.info("pose filter restarts after a %.3f s gap: re-anchor", t - self._t)
            self._restart(t, p, R, keep_velocity=False)
            return self._result(t0, FilterStatus.INIT, t)

        cp, cr = self._cp, self._cr
        dt = t - self._t
        dt_mean = min(dt, c.prediction_max_gap)

        # ---- predict both (new arrays: a gated sample leaves the posterior as it was)
        cp.set(dt_mean, dt)
        cr.set(dt_mean, dt)
        Xp, Pp = cp.predicted()
        Xr, Pr = cr.predicted()
        # orientation: fold the predicted voluntary angle into the reference (theta -> 0)
        R_pred = self._R_hat.dot(pin.exp3(Xr[0]))
        Xr[0] = 0.0

        # ---- innovations (the tremor estimate is part of the prediction) and gates
        y_p, s_p = cp.innovation(Xp, Pp, p)
        y_r, s_r = cr.innovation(Xr, Pr, pin.log3(R_pred.T.dot(R)))
        yy_p, yy_r = float(y_p.dot(y_p)), float(y_r.dot(y_r))
        e_p = math.sqrt(yy_p)
        e_r = math.sqrt(yy_r)
        d_p = yy_p / s_p  # y^T S^-1 y with S = s I (the axes share the covariance)
        d_r = yy_r / s_r
        d = max(d_p, d_r)
        reason = None
        if e_p > c.gate_position:
            reason = GateReason.POSITION
        elif e_r > c.gate_rotation:
            reason = GateReason.ROTATION
        elif d > c.gate_mahalanobis:
            reason = GateReason.MAHALANOBIS

        if reason is not None:
            self._t_prev = t
            return self._candidate(t0, t, p, R, (e_p, e_r, d_p, d_r), reason)

        # ---- accepted: update, fold, clamp
        self._cand.clear()
        if self._lag > 0.0:  # the smoother's link from the last step to this one (before P is replaced)
            last = self._hist[-1]
            last.link = (cp.smoother_gain(Pp), cr.smoother_gain(Pr), Xp, Xr, R_pred)
        cp.correct(Xp, Pp, y_p)
        cr.correct(Xr, Pr, y_r)
        self._R_hat = R_pred.dot(pin.exp3(cr.X[0]))
        cr.X[0] = 0.0
        _clamp_norm(cp.X[1], c.prediction_max_velocity)
        _clamp_norm(cr.X[1], c.prediction_max_angular_velocity)
        self._t = t
        self._t_prev = t
        if self._lag > 0.0:
            h = self._hist
            h.append(_Step(t, cp.X.copy(), cr.X.copy(), self._R_hat.copy()))
            while len(h) > 2 and h[1].t <= t - self._lag:  # keep one step at or before t - lag
                del h[0]
        return self._result(t0, FilterStatus.ACCEPTED, t, (e_p, e_r, d_p, d_r))

    def _candidate(self, t0, t, p, R, inn, reason) -> FilterUpdate:
        """A gated sample: extend (or start) the run of agreeing gated samples; JUMP when confirmed."""
        c = self.config
        cand = self._cand
        e_p, e_r, d_p, d_r = inn
        if cand:
            _, p_last, R_last = cand[-1]
            dp = p - p_last
            agree = math.sqrt(float(dp @ dp)) <= c.gate_position and _rotation_angle(R_last.T @ R) <= c.gate_rotation
            if not agree:
                cand.clear()
        cand.append((t, p.copy(), R.copy()))
        if len(cand) >= c.gate_confirm:
            log.warning(
                "pose jump confirmed after %d samples: %.3f m, %.3f rad (e.g. ARKit relocalisation); "
                "filter restarted at the new pose: re-anchor",
                len(cand),
                e_p,
                e_r,
            )
            self._restart(t, p, R, keep_velocity=True)
            return self._result(t0, FilterStatus.JUMP, t, inn)
        if log.isEnabledFor(logging.DEBUG):
            log.debug("gated (%s): %.4f m, %.4f rad, d2 %.1f / %.1f", reason.value, e_p, e_r, d_p, d_r)
        self._counts[FilterStatus.GATED] += 1
        est = self._estimate(t)
        return FilterUpdate(
            FilterStatus.GATED, t, est[0], est[1], est[2], est[3], e_p, e_r, max(d_p, d_r), d_p, d_r, reason,
            time.perf_counter() - t0, est[4], est[5],
        )  # fmt: skip

    def _gated(self, t0: float, t: float, reason: GateReason) -> FilterUpdate:
        """A sample rejected before any filtering (invalid values or time)."""
        self._counts[FilterStatus.GATED] += 1
        if log.isEnabledFor(logging.DEBUG):
            log.debug("gated (%s) at t=%r", reason.value, t)
        if self._t is None:
            pos, rot, v, w = np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3)
        else:
            pos, rot, v, w = self._extrapolate(t if math.isfinite(t) else self._t)
        return FilterUpdate(
            FilterStatus.GATED, t if math.isfinite(t) else 0.0, pos, rot, v, w, 0.0, 0.0, 0.0, 0.0, 0.0, reason,
            time.perf_counter() - t0,
        )  # fmt: skip

    def _result(self, t0: float, status: FilterStatus, t: float, inn=(0.0, 0.0, 0.0, 0.0)) -> FilterUpdate:
        self._counts[status] += 1
        e_p, e_r, d_p, d_r = inn
        pos, rot, v, w, a, al = self._estimate(t)
        return FilterUpdate(
            status, t, pos, rot, v, w, e_p, e_r, max(d_p, d_r), d_p, d_r, None, time.perf_counter() - t0, a, al,
        )  # fmt: skip

    def _smoothed(self, te: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(t_j, position state, orientation error state, R_hat) of the last accepted step at or before
        ``te`` [s], given every accepted sample since (Rauch-Tung-Striebel, means only; the newest step
        when ``te`` is after it, the oldest kept when before it)."""
        h = self._hist
        j = len(h) - 1
        st = h[j]
        Xp, Xr, R = st.Xp, st.Xr, st.R
        while j > 0 and h[j].t > te:
            j -= 1
            e = h[j]
            Cp, Cr, Xp_next, Xr_next, R_next = e.link
            Xr_rel = Xr.copy()
            Xr_rel[0] = pin.log3(R_next.T.dot(R))  # the later step's smoothed angle, about its prediction
            Xp = e.Xp + Cp.dot(Xp - Xp_next)
            Xr = e.Xr + Cr.dot(Xr_rel - Xr_next)
            R = e.R.dot(pin.exp3(Xr[0]))
            Xr[0] = 0.0  # a new array: the window's states stay as they are
        return h[j].t, Xp, Xr, R

    def _estimate(self, t: float):
        """Position, rotation, velocity, angular velocity, acceleration, angular acceleration of the
        output at ``t`` [s]: the smoothed estimate of the pose at ``t - smoothing.lag`` carried on to
        there with its rates, for at most ``prediction.max_gap`` past the last accepted sample."""
        assert self._t is not None
        c = self.config
        if self._lag > 0.0:
            tj, Xp, Xr, R = self._smoothed(t - self._lag)
            dt = min(max(t - self._lag - tj, 0.0), c.prediction_max_gap)
        else:
            Xp, Xr, R = self._cp.X, self._cr.X, self._R_hat
            dt = min(max(t - self._t, 0.0), c.prediction_max_gap)
            if dt == 0.0:  # the posterior itself (its rates are clamped already)
                return Xp[0].copy(), R.copy(), Xp[1].copy(), Xr[1].copy(), Xp[2].copy(), Xr[2].copy()
        pos = Xp[0] + Xp[1] * dt + (0.5 * dt * dt) * Xp[2]
        v, w = Xp[1] + Xp[2] * dt, Xr[1] + Xr[2] * dt
        rot = R.dot(pin.exp3(Xr[1] * dt + (0.5 * dt * dt) * Xr[2])) if dt > 0.0 else R.copy()
        _clamp_norm(v, c.prediction_max_velocity)
        _clamp_norm(w, c.prediction_max_angular_velocity)
        return pos, rot, v, w, Xp[2].copy(), Xr[2].copy()

    def _extrapolate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, rotation, velocity, angular velocity of the output at ``t`` (see :meth:`_estimate`)."""
        return self._estimate(t)[:4]

    def predict(self, t: float) -> FilterEstimate | None:
        """The pose predicted at time ``t`` [s] (>= the last update's time).

        Extrapolates from the last accepted sample with the (clamped) velocities for
        at most ``prediction.max_gap``, then holds there. A ``t`` before the last
        accepted sample gives the last estimate. Never raises, never NaN.

        Returns:
            The estimate, or None before the first sample.
        """
        if self._t is None:
            return None
        try:
            t = float(t)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t):
            pos, rot, _, _ = self._extrapolate(self._t + self._lag + self.config.prediction_max_gap)
            return FilterEstimate(t=0.0, position=pos, rotation=rot, velocity=np.zeros(3),
                                  angular_velocity=np.zeros(3), age=math.inf, predicted=True, held=True)  # fmt: skip
        age = t - self._t
        held = age - self._lag > self.config.prediction_max_gap
        pos, rot, v, w, a, al = self._estimate(t)
        if held:
            for x in (v, w, a, al):
                x[:] = 0.0
        return FilterEstimate(t, pos, rot, v, w, max(age, 0.0), age > 0.0, held, a, al)

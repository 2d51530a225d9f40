"""Feel: how the commanded robot path follows the operator's hand, measured against the phone.

Two numbers describe what an operator feels, both computed against the phone's own path (the user's
truth), never against a reference the pipeline planned itself:

- **added lag** [s]: the delay ``d`` that best fits the commanded EE path to the phone path. For each
  candidate ``d`` the phone path is read at ``t - d`` (linear interpolation of its samples), the best
  rigid transform (rotation + translation, Kabsch) onto the EE path is fitted and its RMS residual
  taken; ``d`` minimises it (1 ms grid, then a parabola through the three best). The rigid fit stands
  for the mapping (the phone's axes and anchor in the base frame), so no knowledge of the mapping is
  used. Orientation: the same on rotation vectors relative to the first pose (phone and EE each).
- **tremor cut** [1]: the power of the phone path in the tremor band (7-12 Hz) over that of the EE
  path in the same band, both read at the phone's sample times (Welch periodogram, 2 s Hann segments,
  linear detrend, summed over the three axes). 3 means the operator's tremor reaches the robot with a
  third of its power.

And for the end of a motion, **overshoot** [m]: how far the EE goes past the place where the hand
came to rest, along the direction of the last reach.

:func:`feel_stream` synthesises the phone stream these are measured on (seeded, deterministic): reaches
of human speed (0.2-1.5 Hz, several cm), band-limited physiological tremor (7-12 Hz), ARKit-like
tracking noise and arrival jitter, in position and orientation. numpy and scipy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

TREMOR_BAND = (7.0, 12.0)  #: [Hz] physiological hand tremor
VOLUNTARY_BAND = (0.0, 2.0)  #: [Hz] voluntary hand motion


# ----------------------------------------------------------------------------- the stream
@dataclass(frozen=True)
class FeelSpec:
    """What :func:`feel_stream` synthesises.

    Attributes:
        duration: Length [s].
        rate: Pose frame rate [Hz] (the app: about 60).
        seed: Random seed.
        reach: Peak excursion of the voluntary motion per axis [m] (a sum of sinusoids).
        reach_rotation: Peak excursion of the voluntary rotation per axis [rad].
        band: Frequencies of the voluntary motion [Hz].
        tremor: RMS of the position tremor per axis [m] (band-limited to :data:`TREMOR_BAND`).
        tremor_rotation: RMS of the orientation tremor per axis [rad].
        noise: Standard deviation of the white tracking noise per axis [m].
        noise_rotation: Standard deviation of the white orientation noise per axis [rad].
        jitter: Standard deviation of the arrival time around the nominal frame time [s].
        deadman_from: Time [s] the operator starts holding the button (motion starts then).
    """

    duration: float = 20.0
    rate: float = 60.0
    seed: int = 13
    reach: float = 0.07
    reach_rotation: float = 0.3
    band: tuple[float, float] = (0.2, 1.5)
    tremor: float = 0.0006
    tremor_rotation: float = 0.004
    noise: float = 0.0003
    noise_rotation: float = 0.001
    jitter: float = 0.001
    deadman_from: float = 0.5


def _band_noise(rng: np.random.Generator, n: int, rate: float, band: tuple[float, float], rms: float) -> np.ndarray:
    """(n, 3) Gaussian noise with a flat spectrum inside ``band`` [Hz] and nothing outside, ``rms`` per axis."""
    spec = np.fft.rfft(rng.normal(size=(n, 3)), axis=0)
    f = np.fft.rfftfreq(n, 1.0 / rate)
    spec[(f < band[0]) | (f > band[1])] = 0.0
    x = np.fft.irfft(spec, n=n, axis=0)
    return x * (rms / np.sqrt(np.mean(x**2, axis=0)))


def _sines(rng: np.random.Generator, t: np.ndarray, band: tuple[float, float], peak: float) -> np.ndarray:
    """(n, 3): per axis three sinusoids of random frequency in ``band``, zero at t=0, within +-``peak``."""
    out = np.zeros((len(t), 3))
    for axis in range(3):
        f = rng.uniform(*band, size=3)
        a = rng.uniform(0.5, 1.0, size=3)
        a *= 0.5 * peak / a.sum()  # sin(.) - sin(ph) spans up to 2 a
        ph = rng.uniform(0, 2 * np.pi, size=3)
        out[:, axis] = (a[None, :] * (np.sin(2 * np.pi * f[None, :] * t[:, None] + ph) - np.sin(ph))).sum(axis=1)
    return out


class FeelStream(NamedTuple):
    """A synthesised phone stream and its parts.

    Attributes:
        t: Arrival times [s], (n,).
        position: Phone position as sent [m], (n, 3). rotation: as sent, (n, 3, 3).
        voluntary: The voluntary part of the position [m], (n, 3) (what the operator means).
        voluntary_rotation: The voluntary rotation vector [rad], (n, 3).
        button: Deadman state per frame, (n,).
    """

    t: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    voluntary: np.ndarray
    voluntary_rotation: np.ndarray
    button: np.ndarray

    def frames(self) -> list[tuple[float, dict]]:
        """As (t, app frame) pairs, the input of :func:`teledex_rt.link.synth.write_trace`."""
        from .link.phone import app_frame

        return [(float(t), app_frame(np.round(R, 8), np.round(p, 7), button=bool(b)))
                for t, p, R, b in zip(self.t, self.position, self.rotation, self.button)]


def _exp3(v: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    return pin.exp3(np.asarray(v, dtype=float))


def feel_stream(spec: FeelSpec = FeelSpec()) -> FeelStream:
    """The deterministic phone stream of ``spec`` (the same arrays on every run and machine)."""
    rng = np.random.default_rng(spec.seed)
    n = int(round(spec.duration * spec.rate))
    t_nom = np.arange(n) / spec.rate
    move = np.clip(t_nom - spec.deadman_from, 0.0, None)
    vol = _sines(rng, move, spec.band, spec.reach)
    vol_r = _sines(rng, move, spec.band, spec.reach_rotation)
    pos = vol + _band_noise(rng, n, spec.rate, TREMOR_BAND, spec.tremor) + rng.normal(0, spec.noise, (n, 3))
    rv = vol_r + _band_noise(rng, n, spec.rate, TREMOR_BAND, spec.tremor_rotation) \
        + rng.normal(0, spec.noise_rotation, (n, 3))
    jit = np.clip(rng.normal(0, spec.jitter, n), -0.4 / spec.rate, 0.4 / spec.rate) if spec.jitter > 0 else 0.0
    t = t_nom + jit + 0.5 / spec.rate  # strictly increasing
    R = np.array([_exp3(r) for r in rv])
    return FeelStream(t, pos, R, vol, vol_r, t_nom >= spec.deadman_from)


def stop_stream(distance: float = 0.08, duration: float = 0.5, rate: float = 60.0, hold: float = 1.5,
                direction=(1.0, 0.0, 0.0), start: float = 0.5) -> FeelStream:
    """A fast reach that ends dead: ``distance`` [m] in ``duration`` [s] (minimum jerk, the profile of a
    human reach), then the hand held still for ``hold`` [s]. No tremor or noise (overshoot is geometry)."""
    n = int(round((start + duration + hold) * rate))
    t = np.arange(n) / rate + 0.5 / rate
    s = np.clip((t - start) / duration, 0.0, 1.0)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    prof = 10 * s**3 - 15 * s**4 + 6 * s**5
    pos = prof[:, None] * distance * d[None, :]
    R = np.repeat(np.eye(3)[None], n, axis=0)
    return FeelStream(t, pos, R, pos.copy(), np.zeros((n, 3)), t >= 0.2)


# ----------------------------------------------------------------------------- measures
def _kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, c minimising |R A_i + c - B_i| (rows are points)."""
    ma, mb = A.mean(axis=0), B.mean(axis=0)
    H = (A - ma).T @ (B - mb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, mb - R @ ma


def _interp(t_src: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, t_src, x[:, k]) for k in range(x.shape[1])])


class LagFit(NamedTuple):
    """Result of :func:`lag_fit`.

    Attributes:
        lag: Best-fit delay of the output path behind the input path [s].
        rms: RMS residual of the rigid fit at that delay [same unit as the paths].
        rotation, offset: The fitted rigid transform (input -> output).
    """

    lag: float
    rms: float
    rotation: np.ndarray
    offset: np.ndarray


def lag_fit(t_in: np.ndarray, x_in: np.ndarray, t_out: np.ndarray, x_out: np.ndarray,
            max_lag: float = 0.25, step: float = 0.001) -> LagFit:
    """The delay ``d`` in ``[-max_lag, max_lag]`` [s] for which ``x_out(t) ~ R x_in(t - d) + c`` best.

    ``x_out`` is used where ``t_out - d`` lies inside ``t_in`` for every candidate ``d`` (so each
    candidate is judged on the same samples). Returns the delay refined by a parabola through the
    best grid point and its neighbours.
    """
    t_in, x_in, t_out, x_out = (np.asarray(a, float) for a in (t_in, x_in, t_out, x_out))
    keep = (t_out - max_lag >= t_in[0]) & (t_out + max_lag <= t_in[-1])
    t_o, x_o = t_out[keep], x_out[keep]
    if len(t_o) < 10:
        raise ValueError(f"lag_fit: {len(t_o)} output samples overlap the input (need 10)")
    delays = np.arange(-max_lag, max_lag + step / 2, step)
    rms = np.empty(len(delays))
    for i, d in enumerate(delays):
        A = _interp(t_in, x_in, t_o - d)
        R, c = _kabsch(A, x_o)
        rms[i] = math.sqrt(np.mean(np.sum((A @ R.T + c - x_o) ** 2, axis=1)))
    k = int(np.argmin(rms))
    lag = delays[k]
    if 0 < k < len(delays) - 1:
        y0, y1, y2 = rms[k - 1], rms[k], rms[k + 1]
        den = y0 - 2 * y1 + y2
        if den > 0:
            lag += 0.5 * step * (y0 - y2) / den
    A = _interp(t_in, x_in, t_o - lag)
    R, c = _kabsch(A, x_o)
    return LagFit(float(lag), float(math.sqrt(np.mean(np.sum((A @ R.T + c - x_o) ** 2, axis=1)))), R, c)


def band_power(t: np.ndarray, x: np.ndarray, band: tuple[float, float] = TREMOR_BAND,
               segment: float = 2.0) -> float:
    """Power of ``x`` (n, k) in ``band`` [Hz], summed over the k axes [unit^2] (Welch, ``segment`` s Hann
    windows, linear detrend). ``t`` [s] is taken as uniform at its mean rate."""
    from scipy.signal import welch

    t = np.asarray(t, float)
    fs = (len(t) - 1) / (t[-1] - t[0])
    f, p = welch(np.asarray(x, float), fs=fs, nperseg=min(len(t), int(round(segment * fs))), detrend="linear",
                 axis=0)
    m = (f >= band[0]) & (f <= band[1])
    return float(np.trapezoid(p[m].sum(axis=1), f[m]))


def tremor_cut(t_in: np.ndarray, x_in: np.ndarray, t_out: np.ndarray, x_out: np.ndarray) -> float:
    """Tremor-band power of the input over that of the output, both read at the input's sample times
    inside the output's time span [1] (higher: less tremor reaches the robot)."""
    t_in, x_in = np.asarray(t_in, float), np.asarray(x_in, float)
    keep = (t_in >= t_out[0]) & (t_in <= t_out[-1])
    ti = t_in[keep]
    out = _interp(np.asarray(t_out, float), np.asarray(x_out, float), ti)
    p_out = band_power(ti, out)
    return band_power(ti, x_in[keep]) / p_out if p_out > 0 else math.inf


def rotvec_path(R: np.ndarray) -> np.ndarray:
    """(n, 3) rotation vectors of ``R[0]^T R[i]`` (body frame, relative to the first): an orientation path
    that :func:`lag_fit` and :func:`tremor_cut` can read like a position path (small rotations)."""
    import pinocchio as pin

    R0t = np.asarray(R[0]).T
    return np.array([pin.log3(R0t @ Ri) for Ri in R])


def overshoot(t: np.ndarray, x: np.ndarray, t_stop: float, final: np.ndarray, direction: np.ndarray) -> float:
    """Largest excursion of ``x`` past ``final`` along ``direction`` after ``t_stop`` [m] (0 if none)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    after = np.asarray(t) >= t_stop
    return float(max(0.0, ((np.asarray(x)[after] - final) @ d).max(initial=0.0)))

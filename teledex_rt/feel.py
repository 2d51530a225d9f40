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

Against the operator's **intent** (the voluntary motion, which the pipeline never sees): the stream
family of :func:`intent_family` (:class:`IntentSpec`: reaches as a comb of sinusoids at known frequencies
0.125-2 Hz starting from rest, discrete amplitude-modulated plus band-limited tremor, white tracking noise,
arrival jitter and dropped frames, position and orientation) knows its voluntary part, so
:func:`intent_error` gives the RMS distance of the EE path to it (best delay and rigid fit, as for the
lag) and :func:`frequency_response` the gain and phase lag at each voluntary frequency (a Bode plot): a
gain over 1 is a reach the arm exaggerates.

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
        frequencies, frequencies_rotation: Per axis, the frequencies [Hz] the voluntary motion is made of
            (streams of :func:`intent_stream`; empty otherwise).
    """

    t: np.ndarray
    position: np.ndarray
    rotation: np.ndarray
    voluntary: np.ndarray
    voluntary_rotation: np.ndarray
    button: np.ndarray
    frequencies: tuple = ()  #: the voluntary frequencies [Hz] of the position (IntentSpec streams), per axis
    frequencies_rotation: tuple = ()  #: the same for the rotation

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


# ----------------------------------------------------------------------------- the intent family
#: The voluntary frequencies [Hz]: multiples of 1/16 Hz (whole periods in a 16 s window), three per axis,
#: interleaved over the axes so that every frequency is in one axis only; the rotation has its own comb.
INTENT_FREQUENCIES = ((0.125, 0.5, 1.25), (0.25, 0.75, 1.5), (0.375, 1.0, 2.0))
INTENT_FREQUENCIES_ROTATION = ((0.1875, 0.625, 1.375), (0.3125, 0.875, 1.75), (0.4375, 1.125, 1.875))


@dataclass(frozen=True)
class IntentSpec:
    """One stream of the intent family (:func:`intent_stream`).

    The voluntary motion, per axis, is a sum of sinusoids at :data:`INTENT_FREQUENCIES` whose amplitudes
    fall as 1/f (a hand's reach: about the same speed at every frequency), scaled so that the axis spans
    at most ``reach``, each component's peak acceleration kept under ``max_acceleration`` (a reach the arm
    can follow: the trajectory limits are not what is measured), faded in over ``ramp`` from rest.

    Attributes:
        duration: Length [s] (the analysis uses the last whole 16 s window of the tracked part).
        rate: Pose frame rate [Hz].
        seed: Random seed (phases, tremor, noise, jitter, drops).
        reach: Peak-to-peak excursion of the voluntary motion per axis [m].
        reach_rotation: The same for the rotation [rad].
        max_acceleration: Peak acceleration of one voluntary component [m/s^2] (the rotation's:
            ``max_acceleration / reach * reach_rotation`` [rad/s^2]).
        tremor: RMS of the position tremor per axis [m]: half discrete (two components at random
            frequencies in 7.5-11.5 Hz, amplitude-modulated at 0.2-0.6 Hz, 60 % depth), half band-limited
            noise over 7-12 Hz (by power).
        tremor_rotation: The same for the orientation [rad].
        noise: Standard deviation of the white tracking noise per axis [m].
        noise_rotation: The same for the orientation [rad].
        jitter: Standard deviation of the arrival time around the nominal frame time [s].
        drop: Fraction of frames lost in transit (each independently) [1].
        deadman_from: Time [s] the operator presses the button (the motion fades in from there).
        ramp: Fade-in of the voluntary motion [s] (a hand starts at rest).
    """

    duration: float = 20.0
    rate: float = 60.0
    seed: int = 0
    reach: float = 0.06
    reach_rotation: float = 0.3
    max_acceleration: float = 1.5
    tremor: float = 0.0008
    tremor_rotation: float = 0.004
    noise: float = 0.0008
    noise_rotation: float = 0.002
    jitter: float = 0.002
    drop: float = 0.02
    deadman_from: float = 0.5
    ramp: float = 1.0


def _comb(rng: np.random.Generator, t: np.ndarray, freqs, reach: float, a_max: float) -> np.ndarray:
    """(n, 3): per axis the sum of sinusoids at ``freqs[axis]`` [Hz], amplitudes ~ 1/f, random phases,
    scaled to span at most ``reach`` per axis, each component's peak acceleration at most ``a_max``."""
    out = np.zeros((len(t), 3))
    for axis, fs in enumerate(freqs):
        fs = np.asarray(fs, float)
        a = 1.0 / fs
        a *= 0.5 * reach / a.sum()  # the sum spans at most 2 sum(a)
        a = np.minimum(a, a_max / (2 * np.pi * fs) ** 2)
        ph = rng.uniform(0, 2 * np.pi, size=len(fs))
        out[:, axis] = (a[None, :] * np.sin(2 * np.pi * fs[None, :] * t[:, None] + ph)).sum(axis=1)
    return out


def _tremor(rng: np.random.Generator, t: np.ndarray, rate: float, rms: float) -> np.ndarray:
    """(n, 3) tremor of ``rms`` per axis: two discrete amplitude-modulated components in 7.5-11.5 Hz and
    band-limited noise over :data:`TREMOR_BAND`, half the power each."""
    if rms <= 0:
        return np.zeros((len(t), 3))
    out = np.zeros((len(t), 3))
    for axis in range(3):
        x = np.zeros(len(t))
        for _ in range(2):
            f, fm = rng.uniform(7.5, 11.5), rng.uniform(0.2, 0.6)
            x += (1.0 + 0.6 * np.sin(2 * np.pi * fm * t + rng.uniform(0, 2 * np.pi))) * np.sin(
                2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
        out[:, axis] = x * (math.sqrt(0.5) * rms / np.sqrt(np.mean(x**2)))
    return out + _band_noise(rng, len(t), rate, TREMOR_BAND, math.sqrt(0.5) * rms)


def intent_stream(spec: IntentSpec = IntentSpec()) -> FeelStream:
    """The deterministic stream of ``spec``: voluntary comb + tremor + noise, jittered arrival, frames
    dropped (left out). Its ``voluntary`` (and ``frequencies``) is what the operator means."""
    rng = np.random.default_rng(spec.seed)
    n = int(round(spec.duration * spec.rate))
    t_nom = np.arange(n) / spec.rate
    move = np.clip(t_nom - spec.deadman_from, 0.0, None)
    s = np.clip(move / spec.ramp, 0.0, 1.0) if spec.ramp > 0 else np.ones(n)
    fade = (s * s * (3.0 - 2.0 * s))[:, None]
    # each component starts at its phase: subtract the value at the start so the hand starts where it is
    vol = _comb(rng, move, INTENT_FREQUENCIES, spec.reach, spec.max_acceleration)
    vol = fade * (vol - vol[0])
    a_rot = spec.max_acceleration / spec.reach * spec.reach_rotation if spec.reach > 0 else 0.0
    vol_r = _comb(rng, move, INTENT_FREQUENCIES_ROTATION, spec.reach_rotation, a_rot)
    vol_r = fade * (vol_r - vol_r[0])
    pos = vol + _tremor(rng, t_nom, spec.rate, spec.tremor) + rng.normal(0, spec.noise, (n, 3))
    rv = vol_r + _tremor(rng, t_nom, spec.rate, spec.tremor_rotation) + rng.normal(0, spec.noise_rotation, (n, 3))
    jit = np.clip(rng.normal(0, spec.jitter, n), -0.4 / spec.rate, 0.4 / spec.rate) if spec.jitter > 0 else 0.0
    t = t_nom + jit + 0.5 / spec.rate
    keep = rng.uniform(size=n) >= spec.drop
    keep[0] = True
    R = np.array([_exp3(r) for r in rv[keep]])
    return FeelStream(t[keep], pos[keep], R, vol[keep], vol_r[keep], (t_nom >= spec.deadman_from)[keep],
                      INTENT_FREQUENCIES, INTENT_FREQUENCIES_ROTATION)


#: The family every preset is judged on: tracking noise 0.3 / 0.8 / 1.5 mm x tremor 0.3 / 1.5 mm
#: (orientation: 1 / 2.5 / 5 mrad noise x 2 / 8 mrad tremor), reaches of 2 and 10 cm, each its own seed.
INTENT_NOISE = ((0.0003, 0.001), (0.0008, 0.0025), (0.0015, 0.005))
INTENT_TREMOR = ((0.0003, 0.002), (0.0015, 0.008))


def intent_family(duration: float = 20.0) -> list[tuple[str, IntentSpec]]:
    """(name, spec) of every stream of the family: each noise level with each tremor level (6 cm reach),
    and the 0.8 mm noise, 1.5 mm tremor stream with 2 cm and 10 cm reaches."""
    out = []
    seed = 100
    for noise, noise_r in INTENT_NOISE:
        for tremor, tremor_r in INTENT_TREMOR:
            seed += 1
            out.append((f"noise {1e3 * noise:g} mm, tremor {1e3 * tremor:g} mm",
                        IntentSpec(duration=duration, seed=seed, noise=noise, noise_rotation=noise_r,
                                   tremor=tremor, tremor_rotation=tremor_r)))
    for reach, reach_r in ((0.02, 0.1), (0.10, 0.5)):
        seed += 1
        out.append((f"reach {1e2 * reach:g} cm", IntentSpec(duration=duration, seed=seed, reach=reach,
                                                             reach_rotation=reach_r, tremor=0.0015,
                                                             tremor_rotation=0.008)))
    return out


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


class Response(NamedTuple):
    """The response at one voluntary frequency (:func:`frequency_response`).

    Attributes:
        frequency: [Hz]. gain: output over input amplitude [1] (1: the reach as meant; over 1: exaggerated).
        lag: Phase lag expressed as a delay [s] (negative: the output leads).
    """

    frequency: float
    gain: float
    lag: float


def _amplitudes(t: np.ndarray, x: np.ndarray, freqs: np.ndarray) -> np.ndarray:
    """(len(freqs), k) complex amplitudes of ``x`` (n, k) at ``freqs`` [Hz]: a least-squares fit of a
    sine and cosine at every frequency at once, plus a constant and a linear trend."""
    cols = [np.ones_like(t), t - t.mean()]
    for f in freqs:
        cols += [np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)]
    A = np.column_stack(cols)
    c, *_ = np.linalg.lstsq(A, x, rcond=None)
    return c[2::2] - 1j * c[3::2]  # x ~ Re(a e^{i w t})


def frequency_response(t_in: np.ndarray, x_in: np.ndarray, t_out: np.ndarray, x_out: np.ndarray,
                       freqs, rotation: np.ndarray | None = None, window: float = 16.0) -> list[Response]:
    """Gain and phase lag of ``x_out`` against ``x_in`` at each frequency of ``freqs`` (per axis lists
    [Hz], as :attr:`FeelStream.frequencies`), over the last ``window`` [s] of the output.

    ``rotation`` (e.g. :attr:`LagFit.rotation` of the same paths): the output is rotated back into the
    input's axes first (the mapping is not assumed). Both are read at the output's times inside the
    window (the input interpolated); the output's amplitude at a frequency is taken along every axis,
    the gain is its projection on the input's (so a component that turns into another axis counts as lost).
    """
    t_in, x_in, t_out, x_out = (np.asarray(a, float) for a in (t_in, x_in, t_out, x_out))
    R = np.eye(3) if rotation is None else np.asarray(rotation, float)
    m = (t_out >= max(t_out[-1] - window, t_in[0])) & (t_out <= t_in[-1])
    tt = t_out[m]
    if len(tt) < 10 or tt[-1] - tt[0] < 0.5 * window:
        raise ValueError(f"frequency_response: {tt[-1] - tt[0] if len(tt) else 0:.1f} s of overlap (need "
                         f"{0.5 * window:g} s)")
    back = x_out[m] @ R  # R^T x per row
    xi = _interp(t_in, x_in, tt)
    flat = np.array(sorted({float(f) for fs in freqs for f in fs}))
    a_in, a_out = _amplitudes(tt, xi, flat), _amplitudes(tt, back, flat)
    out = []
    for f, ai, ao in zip(flat, a_in, a_out):
        h = np.vdot(ai, ao) / np.vdot(ai, ai)
        out.append(Response(float(f), float(abs(h)), float(-np.angle(h) / (2 * np.pi * f))))
    return out


def intent_error(stream: FeelStream, t_out: np.ndarray, x_out: np.ndarray, rotation: bool = False,
                 max_lag: float = 0.25) -> LagFit:
    """How far an output path is from what the operator meant: :func:`lag_fit` of the stream's voluntary
    position (or, ``rotation=True``, rotation vector) to ``x_out`` [m or rad] read at ``t_out`` [s]:
    the best delay and rigid fit, its RMS residual."""
    vol = stream.voluntary_rotation if rotation else stream.voluntary
    return lag_fit(stream.t, vol, t_out, x_out, max_lag=max_lag)

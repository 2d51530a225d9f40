"""The pose filter's settings: :class:`FilterConfig`, one field per TOML key with its unit and range
(checked by :func:`teledex_rt.config.check_number`, the one number check of every config file), and
the presets in ``filters/``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from ..config import Table, check_integer, check_number, load_toml, number_text
from ..errors import ConfigError
from ..paths import resource_dir

#: Folder of the preset files: ``filters/`` next to the ``teledex_rt`` package folder.
FILTERS_DIR = resource_dir("filters")


def _f(toml: str, default: float, lo: float, hi: float, unit: str, lo_open: bool = False, integer: bool = False):
    return field(
        default=default,
        metadata={"toml": toml, "range": (lo, hi), "unit": unit, "lo_open": lo_open, "integer": integer},
    )


@dataclass(frozen=True)
class FilterConfig:
    """The pose filter's tuning. Load a preset with :meth:`load`.

    Every field is validated at construction (:class:`~teledex_rt.errors.ConfigError`
    naming the TOML field, e.g. ``"position.measurement_noise"``, and its range).
    The TOML file has the sections ``[position]``, ``[orientation]``, ``[tremor]``, ``[gate]``
    and ``[prediction]``; a key left out takes the default below (the ``default`` preset).

    Attributes:
        position_measurement_noise: ``position.measurement_noise`` [m], in [1e-6, 0.1]:
            standard deviation of the phone's position noise (tracking noise and tremor)
            per axis. Larger: smoother, more lag.
        position_process_noise: ``position.process_noise`` [m/s^3/sqrt(Hz)], in [1e-3, 1000]:
            density of the white jerk driving the constant-acceleration model (the
            acceleration's standard deviation grows by ``process_noise * sqrt(t)`` m/s^2
            over ``t`` s; a density, not a per-sample value, so irregular sample times are
            handled exactly). Larger: follows changes of the motion faster, smooths less.
        orientation_measurement_noise: ``orientation.measurement_noise`` [rad], in [1e-6, 0.5]:
            standard deviation of the phone's orientation noise per axis.
        orientation_process_noise: ``orientation.process_noise`` [rad/s^3/sqrt(Hz)], in
            [1e-3, 1000]: density of the white angular jerk.
        position_tremor_noise: ``position.tremor_noise`` [m/sqrt(s)], in [0, 10]: density of the
            white noise driving the position's tremor model, two damped oscillators that cover
            ``[tremor.low, tremor.high]`` (each at a quarter of the band from one end, with a
            half-power width of half the band). The tremor is estimated beside the voluntary
            motion and left out of the output, so it is removed without delaying the motion
            below the band. 0: no tremor model (constant velocity alone). Larger: more of what
            moves in the band is taken as tremor.
        orientation_tremor_noise: ``orientation.tremor_noise`` [rad/sqrt(s)], in [0, 100]: the
            same for the orientation.
        tremor_low, tremor_high: ``tremor.low``, ``tremor.high`` [Hz], in [1, 25], low < high:
            the tremor band (physiological hand tremor: 7-12 Hz).
        gate_position: ``gate.position`` [m], in [1e-3, 10]: largest position innovation
            (measurement minus prediction) accepted; larger is GATED.
        gate_rotation: ``gate.rotation`` [rad], in [1e-3, pi]: largest rotation innovation
            accepted; larger is GATED.
        gate_mahalanobis: ``gate.mahalanobis`` [1], in [1, 1e6]: chi-square threshold on the
            squared normalised innovation ``y^T S^-1 y`` (3 degrees of freedom), tested
            for position and for orientation; larger is GATED. Far above the textbook 16.3
            (p = 0.001): the process noise is a smoothing setting, not the true motion
            statistics, so fast real motion gives large values.
        gate_confirm: ``gate.confirm`` [samples], an integer in [1, 60]: that many
            consecutive gated samples that agree with each other (each within
            ``gate.position`` / ``gate.rotation`` of the previous one) confirm a real
            jump: JUMP, and the filter restarts at the new place.
        prediction_max_gap: ``prediction.max_gap`` [s], in [0, 1]: :meth:`PoseFilter.predict`
            extrapolates with the estimated velocities up to this long after the last
            accepted sample, then holds (zero velocity). The filter's own prediction
            across a gap obeys the same rule.
        prediction_restart_after: ``prediction.restart_after`` [s], in [0.01, 60] and at
            least ``max_gap``: after a gap (no accepted sample) longer than this, the next
            sample restarts the filter (status INIT: re-anchor).
        prediction_max_velocity: ``prediction.max_velocity`` [m/s], in (0, 20]: the
            estimated linear velocity is clamped to this norm.
        prediction_max_angular_velocity: ``prediction.max_angular_velocity`` [rad/s], in
            (0, 100]: the estimated angular velocity is clamped to this norm.
        prediction_feedforward: ``prediction.feedforward`` [1], in [0, 1]: the fraction of the
            estimate's velocities the arm's trajectory is given with each target. 1: the hand is
            followed as a moving target (no systematic lag); 0: each target is approached to a stop
            (more lag, and no overshoot when the hand stops dead).
        smoothing_lag: ``smoothing.lag`` [s], in [0, 0.1]: a fixed-lag smoother. The output at time t
            is the estimate of the pose at ``t - lag`` given every sample since (Rauch-Tung-Striebel
            over the samples of the last ``lag``, means only, position and orientation), carried on
            with its rates: a constant delay of ``lag`` instead of a filter's frequency-dependent one,
            and a flatter gain (the filter's own estimate leads and exaggerates quick reaches: the
            default's by over 5 % at 2 Hz, within 3 % with 16 ms: ``tests/test_filter.py``). 0: off (the
            presets today; ``teledex-rt bench --suite feel`` measures the default with 16 ms beside
            them, whole pipeline, against the operator's intent).
    """

    position_measurement_noise: float = _f("position.measurement_noise", 0.0003, 1e-6, 0.1, "m")
    position_process_noise: float = _f("position.process_noise", 5.0, 1e-3, 1000.0, "m/s^3/sqrt(Hz)")
    orientation_measurement_noise: float = _f("orientation.measurement_noise", 0.0009, 1e-6, 0.5, "rad")
    orientation_process_noise: float = _f("orientation.process_noise", 21.5, 1e-3, 1000.0, "rad/s^3/sqrt(Hz)")
    gate_position: float = _f("gate.position", 0.08, 1e-3, 10.0, "m")
    gate_rotation: float = _f("gate.rotation", 0.5, 1e-3, math.pi, "rad")
    gate_mahalanobis: float = _f("gate.mahalanobis", 500.0, 1.0, 1e6, "")
    gate_confirm: int = _f("gate.confirm", 3, 1, 60, "samples", integer=True)
    position_tremor_noise: float = _f("position.tremor_noise", 0.004, 0.0, 10.0, "m/sqrt(s)")
    orientation_tremor_noise: float = _f("orientation.tremor_noise", 0.028, 0.0, 100.0, "rad/sqrt(s)")
    tremor_low: float = _f("tremor.low", 7.0, 1.0, 25.0, "Hz")
    tremor_high: float = _f("tremor.high", 12.0, 1.0, 25.0, "Hz")
    prediction_max_gap: float = _f("prediction.max_gap", 0.1, 0.0, 1.0, "s")
    prediction_restart_after: float = _f("prediction.restart_after", 0.3, 0.01, 60.0, "s")
    prediction_max_velocity: float = _f("prediction.max_velocity", 3.0, 0.0, 20.0, "m/s", lo_open=True)
    prediction_max_angular_velocity: float = _f(
        "prediction.max_angular_velocity", 20.0, 0.0, 100.0, "rad/s", lo_open=True
    )
    prediction_feedforward: float = _f("prediction.feedforward", 0.8, 0.0, 1.0, "")
    smoothing_lag: float = _f("smoothing.lag", 0.0, 0.0, 0.1, "s")

    def __post_init__(self) -> None:
        for f in fields(self):
            md, value = f.metadata, getattr(self, f.name)
            if md["integer"]:
                check_integer(md["toml"], value, *md["range"], md["unit"])
            else:
                check_number(md["toml"], value, *md["range"], md["unit"], md["lo_open"])
        if self.tremor_high <= self.tremor_low:
            raise ConfigError("tremor.high", self.tremor_high,
                              f"a number in (tremor.low = {number_text(self.tremor_low)}, 25] Hz")
        if self.prediction_restart_after < self.prediction_max_gap:
            raise ConfigError(
                "prediction.restart_after",
                self.prediction_restart_after,
                f"a number in [prediction.max_gap = {self.prediction_max_gap}, 60] s",
            )

    # ------------------------------------------------------------------ loading

    @classmethod
    def toml_keys(cls) -> dict[str, str]:
        """Dotted TOML name -> field name, for every field."""
        return {f.metadata["toml"]: f.name for f in fields(cls)}

    @classmethod
    def presets(cls) -> list[str]:
        """Names of the preset files in ``filters/`` (sorted)."""
        return sorted(p.stem for p in FILTERS_DIR.glob("*.toml"))

    @classmethod
    def from_dict(cls, data: dict) -> FilterConfig:
        """A config from the parsed TOML tables (``{"position": {...}, ...}``), read through
        :class:`teledex_rt.config.Table` (the one reader of every config file), each key with its field's
        range and unit.

        Raises:
            ConfigError: an unknown section or key (named, with the known ones), a section that is not
                a table, or a value out of its range.
        """
        top = Table(data, "")
        sections: dict[str, list] = {}
        for f in fields(cls):
            sections.setdefault(f.metadata["toml"].split(".", 1)[0], []).append(f)
        kwargs: dict[str, object] = {}
        for sec, fs in sections.items():
            table = top.sub(sec)
            for f in fs:
                md, key = f.metadata, f.metadata["toml"].split(".", 1)[1]
                kwargs[f.name] = (table.integer(key, f.default, *md["range"], md["unit"]) if md["integer"] else
                                  table.number(key, f.default, *md["range"], md["unit"], md["lo_open"]))
            table.finish()
        top.finish()
        return cls(**kwargs)

    @classmethod
    def load(cls, name_or_path: str | Path = "default") -> FilterConfig:
        """Load a preset by name (``"default"`` -> ``filters/default.toml``) or a ``.toml`` path.

        Raises:
            ConfigError: the file does not exist (the message lists the presets), is not
                valid TOML, or has an unknown key or a value out of range.
        """
        data, _ = load_toml(name_or_path, FILTERS_DIR, "filter")
        return cls.from_dict(data)

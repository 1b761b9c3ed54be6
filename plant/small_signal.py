"""Small-signal stand experiments for control: the plant about one operating point.

Large steps and random binary signals cross the valve's dead zone, make the piston stick and
slip and open the valve wide; a linear model fitted to them averages those regimes and is not
the plant a position loop sees. Servo-hydraulics practice identifies about an operating point
instead (e.g. Jelali & Kroll, Hydraulic Servo-systems, 2003, ch. 6):

- **open loop about a constant speed** (:func:`sliding_experiment`): the valve is biased out of
  its dead zone in one direction, so the piston slides through the whole record in a known
  direction (Coulomb friction is then a constant force, not a stick-slip nonlinearity), and a
  periodic multisine, small against the bias's excess over the dead zone, rides on top. The
  valve never re-enters the dead zone, so the record's command-to-stroke gain is the valve's
  own slope: the model needs no dead-zone correction and the controllers' inverse dead zone
  compensates it exactly once.

The multisine's period sets the frequency resolution (lines at multiples of 1/period); the
record starts after one run-in period at the bias, so that the resonance's transient has
decayed and every recorded period is in periodic steady state (an FFT over whole periods then
sees no leakage once the drift ramp is removed). The record is centred on the operating stroke,
which the stroke hardly leaves: the resonance changes by about 1.5 % over +-0.15 m at
mid-stroke (:func:`tlw.plant.linearise.linearise`), so the record is one operating point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .errors import ParameterError
from .experiments import run_experiment
from .operating import steady_state
from .params import PlantParams
from .signals import multisine
from .standdata import StandData

__all__ = ["SlidingSettings", "sliding_experiment", "sliding_operating_point", "MIN_SPEED_FRACTION"]

MIN_SPEED_FRACTION = 0.25
"""Smallest stroke rate over the record, as a fraction of the bias's steady speed."""


@dataclass(frozen=True)
class SlidingSettings:
    """An open-loop experiment about a constant speed.

    Attributes
    ----------
    direction : +1 extends, -1 retracts
    bias_excess_V : how far the bias lies outside the dead zone [V]; the bias is
        direction * (dead zone + bias_excess_V)
    amplitude_V : peak of the multisine on top [V], below ``bias_excess_V`` so the valve never
        re-enters the dead zone
    f_min_Hz, f_max_Hz : band of the multisine [Hz]; lines at multiples of 1 / period_s
    period_s : multisine period [s] (frequency resolution 1 / period_s)
    periods : recorded periods (after one run-in period)
    stroke_m : the operating stroke the record is centred on [m]; default mid-stroke
    """

    direction: int = 1
    bias_excess_V: float = 0.1
    amplitude_V: float = 0.01
    f_min_Hz: float = 0.25
    f_max_Hz: float = 20.0
    period_s: float = 4.0
    periods: int = 3
    stroke_m: float | None = None

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ParameterError(f"direction: expected +1 (extend) or -1 (retract), got {self.direction}")
        for name in ("bias_excess_V", "amplitude_V", "f_min_Hz", "f_max_Hz", "period_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ParameterError(f"{name}: expected a positive number, got {value}")
        if self.amplitude_V >= self.bias_excess_V:
            raise ParameterError(
                f"amplitude_V: expected less than bias_excess_V ({self.bias_excess_V} V) so the "
                f"valve stays out of its dead zone, got {self.amplitude_V}")
        if int(self.periods) != self.periods or self.periods < 1:
            raise ParameterError(f"periods: expected an integer >= 1, got {self.periods}")


def sliding_operating_point(params: PlantParams, settings: SlidingSettings) -> dict:
    """The operating point of the plant ``params`` in a sliding experiment with ``settings``:
    bias [V], the steady speed there [m/s],
    the chamber pressures [Pa], the centre stroke [m] and the payload [kg]."""
    g = params.geometry
    stroke = g.mid_stroke_m if settings.stroke_m is None else settings.stroke_m
    bias = settings.direction * (params.valve.dead_zone_V + settings.bias_excess_V)
    if abs(bias) + settings.amplitude_V > params.valve.command_max_V:
        raise ParameterError(f"bias_excess_V: the bias {bias} V and the multisine exceed the "
                             f"command range +-{params.valve.command_max_V} V")
    op = steady_state(params, stroke, bias)
    return {"stroke_m": float(stroke), "command_bias_V": float(bias),
            "stroke_rate_m_per_s": float(op.stroke_rate_m_per_s),
            "pressure_1_Pa": float(op.pressure_1_Pa), "pressure_2_Pa": float(op.pressure_2_Pa),
            "payload_kg": float(params.load.payload_kg), "direction": int(settings.direction),
            "dead_zone_V": float(params.valve.dead_zone_V)}


def sliding_experiment(params: PlantParams, settings: SlidingSettings = SlidingSettings(), *,
                       seed: int = 0, noise: bool = True) -> StandData:
    """Simulate an open-loop experiment of the plant ``params`` about a constant speed set by
    ``settings`` (see the module docstring); ``seed`` seeds the multisine and the noise,
    ``noise=False`` records the noise-free channels.

    The stand record (time from 0 at the first recorded period) carries its operating point
    and the excitation in ``metadata["small_signal"]``. Raises :class:`ParameterError` if the
    stroke would leave its range during the run-in and the record.
    """
    op = sliding_operating_point(params, settings)
    rate = params.stand.sample_rate_Hz
    total_periods = int(settings.periods) + 1
    excitation = multisine(total_periods * settings.period_s, rate, settings.amplitude_V,
                           settings.f_min_Hz, settings.f_max_Hz, grid="linear",
                           period_s=settings.period_s, seed=seed, offset_V=op["command_bias_V"],
                           command_max_V=params.valve.command_max_V)
    speed = op["stroke_rate_m_per_s"]
    run_in_s = settings.period_s
    record_s = settings.periods * settings.period_s
    # Centre the recorded part on the operating stroke.
    start = op["stroke_m"] - speed * (run_in_s + 0.5 * record_s)
    end = start + speed * (run_in_s + record_s)
    g = params.geometry
    margin_m = 0.02
    lo, hi = min(start, end), max(start, end)
    if lo < g.stroke_min_m + margin_m or hi > g.stroke_max_m - margin_m:
        raise ParameterError(
            f"sliding experiment: at {speed * 1e3:.1f} mm/s the stroke would run over "
            f"{lo:.3f}..{hi:.3f} m, outside {g.stroke_min_m + margin_m:.3f}..{g.stroke_max_m - margin_m:.3f} m; "
            f"use fewer periods, a shorter period or a smaller bias_excess_V")
    data, truth = run_experiment(params, excitation, seed=seed, initial_stroke_m=start, noise=noise)
    n_run_in = int(round(run_in_s * rate))
    # The piston must keep sliding: a stroke rate near zero brings back stick-slip friction
    # (measured: 0.07 V on a 0.1 V excess reverses the rate at the resonance, and every linear
    # estimator then reports about 3x the damping).
    slowest = float(np.min(settings.direction * truth.states[n_run_in:, 1]))
    if slowest < MIN_SPEED_FRACTION * abs(speed):
        raise ParameterError(
            f"sliding experiment: the stroke rate falls to {slowest * 1e3:.2f} mm/s against "
            f"{abs(speed) * 1e3:.1f} mm/s at the bias (at least {MIN_SPEED_FRACTION:g} of it "
            f"keeps the piston sliding); use a smaller amplitude_V")
    frame = data.frame.iloc[n_run_in:].reset_index(drop=True)
    frame["time_s"] = np.arange(len(frame)) / rate
    meta = dict(data.metadata)
    meta["small_signal"] = {
        "kind": "sliding", "operating_point": op,
        "excitation": {"amplitude_V": settings.amplitude_V, "f_min_Hz": settings.f_min_Hz,
                       "f_max_Hz": settings.f_max_Hz, "period_s": settings.period_s,
                       "periods": int(settings.periods), "lines": int(excitation.frequencies_Hz.size),
                       "run_in_s": run_in_s},
    }
    return StandData.from_frame(pd.DataFrame(frame), meta)

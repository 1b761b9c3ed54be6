"""What a control engineer reads off an identified linear model, and whether the data support it.

:func:`model_summary` gives the poles (continuous equivalents s = ln(z) / T of a discrete
model), the dominant resonance (the least damped complex pair) with its frequency and damping,
the gain at a low frequency in the band (one tenth of the resonance: an integrating axis has no
finite DC gain, so the velocity gain omega |G(j omega)| there is given too), the delay and the
feedthrough.

:func:`data_warnings` says when records cannot support a model for position control: the valve
inside its dead zone for part of the record (the model then averages the dead zone's gain
loss), the stroke at an end stop, the stroke rate reversing in an open-loop record (stick-slip
friction, which linear estimators read as damping: about 3x the plant's on sliding records
whose multisine reverses the rate at the resonance), or no excitation near the model's
resonance.

:func:`remove_drift` removes the record's operating point: the mean of the inputs, and of the
outputs a polynomial in time (degree 0 is the mean). A sliding record (the valve biased out
of its dead zone, :mod:`tlw.plant.small_signal`) has its stroke ramping through the record and
slightly bent as the load's geometry changes with the stroke; a cubic takes it out (as the
FRF estimator's drift removal does) without touching the multisine's lowest line (3 or more
cycles per record).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import control
import numpy as np

from tlw.plant.key_names import UNIT_SUFFIX

from .experiment import Experiment

__all__ = ["model_summary", "data_warnings", "remove_drift", "is_sliding", "raw_inputs", "continuous_poles"]

SLIDING_DRIFT_DEGREE = 3


def is_sliding(exp: Experiment) -> bool:
    """True for ``exp``, a record about a constant speed (see :mod:`tlw.plant.small_signal`)."""
    return (exp.metadata.get("small_signal") or {}).get("kind") == "sliding"


def remove_drift(exp: Experiment, degree: int = SLIDING_DRIFT_DEGREE) -> Experiment:
    """The whole record ``exp`` about its operating point: the inputs' means and a polynomial
    of degree ``degree`` in time
    of the outputs removed, recorded in ``metadata["drift_removed"]`` (input means, output
    coefficients in powers of the time from the record's centre, highest first). Take it out
    of the whole record before splitting it: a polynomial fitted to a short part also takes the
    multisine's lowest lines out of the output."""
    t = np.arange(exp.n_samples) * exp.dt_s
    basis = np.vander(t - t.mean(), degree + 1)
    coef = np.linalg.lstsq(basis, exp.y, rcond=None)[0]
    u_mean = exp.u.mean(axis=0)
    meta = dict(exp.metadata)
    meta["drift_removed"] = {"degree": int(degree), "input_means": u_mean.tolist(),
                             "output_coefficients": coef.tolist()}
    return exp.replace(u=exp.u - u_mean, y=exp.y - basis @ coef, metadata=meta)


def raw_inputs(exp: Experiment) -> np.ndarray:
    """The inputs of ``exp`` in their own units (the removed means added back)."""
    removed = exp.metadata.get("drift_removed")
    return exp.u + np.asarray(removed["input_means"]) if removed else exp.u


def continuous_poles(sys) -> np.ndarray:
    """Poles of ``sys`` in s (a discrete system's as s = ln(z) / T) [rad/s]."""
    poles = np.asarray(control.poles(sys), dtype=complex)
    if sys.dt not in (None, 0):
        poles = np.log(poles + 0j) / sys.dt
    return poles


def model_summary(model) -> dict[str, Any]:
    """Poles, resonance, damping, low-frequency gain, delay and feedthrough of ``model``, a
    LinearModel."""
    sys = model.sys
    poles = continuous_poles(sys)
    # The dominant resonance: the least damped stable pair below the Nyquist frequency's half
    # (a pair at the Nyquist frequency is the decimation filter's edge, not the plant).
    nyquist = np.pi / model.dt_s
    pairs = [p for p in poles if p.imag > 1e-9 and p.real < 0 and abs(p) < 0.5 * nyquist]
    out: dict[str, Any] = {
        "poles_rad_per_s": [[float(p.real), float(p.imag)] for p in sorted(poles, key=abs)],
        "stable": bool(np.all(poles.real < 1e-9)) if sys.dt in (None, 0)
        else bool(np.all(np.abs(control.poles(sys)) < 1 + 1e-9)),
        "input_delay_s": float(model.settings.get("input_delay_s", 0.0) or 0.0),
    }
    if pairs:
        res = min(pairs, key=lambda p: -p.real / abs(p))
        out["resonance_rad_per_s"] = float(abs(res))
        out["damping"] = float(-res.real / abs(res))
        w_lf = 0.1 * abs(res)
    else:
        out["resonance_rad_per_s"] = None
        out["damping"] = None
        w_lf = 0.1 / model.dt_s / 100
    s = 1j * w_lf
    point = s if sys.dt in (None, 0) else np.exp(s * sys.dt)
    g = complex(np.squeeze(sys(point)))
    out["low_frequency_rad_per_s"] = float(w_lf)
    # Keyed with the units of the model's signals (command_V -> stroke_m: m/V and m/s per V).
    y_unit, u_unit = _unit(model.output_names[0]), _unit(model.input_names[0])
    out[f"low_frequency_gain_{y_unit}_per_{u_unit}"] = float(abs(g))
    out[f"low_frequency_velocity_gain_{y_unit}_per_s_per_{u_unit}"] = float(w_lf * abs(g))
    d = np.asarray(control.ss(sys).D)
    out["feedthrough"] = bool(np.any(np.abs(d) > 1e-12 * max(1.0, abs(g))))
    return out


def _unit(signal: str) -> str:
    """The unit suffix of a signal's name (``stroke_m`` -> ``m``), or ``unit`` without one."""
    match = UNIT_SUFFIX.search(signal)
    return match.group()[1:] if match else "unit"


def data_warnings(exps: Sequence[Experiment], *, dead_zone_V: float | None,
                  stroke_range_m: tuple[float, float] | None, summary: dict | None = None,
                  end_margin_m: float = 0.005) -> list[str]:
    """One-line warnings about records that cannot support a model for control (see the
    module docstring). ``exps`` are the raw records (command and stroke in their units);
    ``dead_zone_V`` [V] is the valve's dead zone and ``stroke_range_m`` [m] the cylinder's
    range, when known (None skips those checks); ``end_margin_m`` [m] is how near an end
    stop counts as reaching it; ``summary`` is the model's :func:`model_summary`, if any."""
    warnings: list[str] = []
    for e in exps:
        name = e.name or "record"
        u = raw_inputs(e)[:, e.input_names.index("command_V")] if "command_V" in e.input_names else None
        y = e.y[:, e.output_names.index("stroke_m")] if "stroke_m" in e.output_names else None
        if e.metadata.get("drift_removed"):
            y = None                     # about its drift: the stroke's own values are gone
        if u is not None and dead_zone_V:
            inside = float(np.mean(np.abs(u) <= dead_zone_V))
            if inside > 0.01:
                warnings.append(
                    f"{name}: the command is inside the valve's dead zone (+-{dead_zone_V:g} V) for "
                    f"{100 * inside:.0f} % of the record; the model averages the dead zone's gain loss "
                    f"and is a large-signal model, not the small-signal plant a position loop sees")
        if y is not None and stroke_range_m is not None:
            lo, hi = stroke_range_m
            if np.min(y) <= lo + end_margin_m or np.max(y) >= hi - end_margin_m:
                warnings.append(f"{name}: the stroke comes within {end_margin_m * 1e3:g} mm of an end "
                                f"stop ({np.min(y):.4f}..{np.max(y):.4f} m)")
        removed = e.metadata.get("drift_removed")
        if is_sliding(e) and removed and "stroke_m" in e.output_names:
            j = e.output_names.index("stroke_m")
            t = np.arange(e.n_samples) * e.dt_s
            coef = np.asarray(removed["output_coefficients"])[:, j]
            drift_rate = np.polyval(np.polyder(coef), t - t.mean())
            # The rate over 10 ms, so that the encoder's quantum does not read as reversals.
            k = max(1, int(round(0.01 / e.dt_s)))
            rate = drift_rate[k:] + (e.y[k:, j] - e.y[:-k, j]) / (k * e.dt_s)
            direction = np.sign(np.median(drift_rate)) or 1.0
            if np.min(direction * rate) <= 0:
                warnings.append(f"{name}: the stroke rate reverses in a sliding record: stick-slip "
                                f"friction enters the data (use a smaller excitation amplitude)")
    if summary and summary.get("resonance_rad_per_s"):
        w = summary["resonance_rad_per_s"]
        share = [_band_share(e, w) for e in exps if "command_V" in e.input_names]
        if share and max(share) < 0.02:
            warnings.append(f"the inputs carry {100 * max(share):.1f} % of their power within +-20 % of "
                            f"the model's resonance ({w:.3g} rad/s): the data cannot support it")
    return warnings


def _band_share(e: Experiment, w_rad_per_s: float) -> float:
    u = e.u[:, e.input_names.index("command_V")]
    u = u - u.mean()
    spec = np.abs(np.fft.rfft(u)) ** 2
    f = np.fft.rfftfreq(u.size, e.dt_s) * 2 * math.pi
    band = (f >= 0.8 * w_rad_per_s) & (f <= 1.2 * w_rad_per_s)
    total = spec[1:].sum()
    return float(spec[band].sum() / total) if total > 0 else 0.0

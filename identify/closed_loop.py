"""Identification from closed-loop records: the two-stage method, and the direct one to compare.

In a record made under feedback (:mod:`tlw.plant.held_experiment`: the stand's position loop
``v = Kp (r - y)`` with an external excitation ``x`` on the reference or the command) the
plant's input ``u`` is partly the excitation's response and partly the loop's response to
the noise and disturbances ``d`` on the output (``u = S x - Kp S d`` with ``S = 1 / (1 + Kp G)``).

**Why the direct method is biased.** Fitting ``u -> y`` as if open loop (prediction error;
Ljung, System Identification, 1999, ch. 13) treats ``d`` as independent of ``u``; under
feedback it is not: an output-error model (noise model fixed at 1) converges to ``G`` plus
``Phi_du / Phi_u = -Kp S Phi_d / Phi_u`` (the output disturbance's share of the input over
the input's spectrum; other structures weight it by the error of their noise model). It
tends to the inverse of the controller, ``-1 / Kp``, where the excitation is weak; it
vanishes for white ``d`` and a plant with a delay (the fed-back noise is then not in the past
inputs the model uses), and bites for slowly varying ``d``. The direct method is acceptable
when the noise model is right (then it is consistent under feedback) or when the
excitation dominates the input, ``Phi_u^x >> Phi_u^d``, in the band that matters. On the
paper's stand it does: the loop's gain is small (1.7 V/m, crossover 70x below the resonance)
and the encoder fine (0.2 um noise, 0.5 um quantum), so the noise reaches the valve some
75 dB below a 5 mV excitation (still 27 dB below with 50 um of encoder noise, where both
methods still agree), and the direct and two-stage models agree within 2.5 % (measured; the test module's synthetic loop with slowly
varying noise shows the bias: 75-81 % gain error directly, 5-17 % in two stages). What of the
input stage 1 does not explain (4.4 % of its variance) is the DAC's rounding, a deterministic
function of the excitation rather than fed-back noise.

**The two-stage method** (Van den Hof & Schrama, "An indirect method for transfer function
estimation from closed loop data", Automatica 29(6), 1993): stage 1 fits the map from the
external excitation ``x`` to the plant input ``u``, which is ``S`` (times ``Kp`` for a
reference excitation), by a high-order FIR model; its simulated output ``u_x = S x`` is the
part of ``u`` that the noise does not enter. Stage 2 fits the plant ``u_x -> y`` with any
open-loop structure (OE, ARX, tf, ss), for which ``y = G u_x + S d`` is an open-loop problem:
the input is uncorrelated with the noise, so an OE model is consistent, whatever the noise.

Stage 1's FIR spans one period of the excitation at the fitted rate: a periodic record in
steady state has the excitation's previous period as the history of its first samples, and
an FIR of one period is then exact for any linear map at the excited lines (the circular
convolution with the period-folded impulse response), so only the stage-1 noise limits it.

The plant's input is the command beyond the valve's dead zone, ``command_V - u_dead
sign(command_V)`` (zero inside it), computed from what the valve got: the servo amplifier's
inverse dead zone is then outside the model, whose gain is the valve's own slope
(``dead_zone: "outside"``: the controllers' inverse dead zone compensates it once). The model
keeps the input name ``command_V`` so that it designs like any other model file.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from tlw.plant.held_experiment import excitation_warning
from tlw.plant.standdata import StandData

from .experiment import Experiment, IdentificationError
from .preprocess import decimate as _decimate
from .summary import remove_drift
from .workflow import IdentificationReport, identify_experiments

__all__ = ["METHODS", "STRUCTURES", "is_held", "plant_input", "stage_one", "identify_closed_loop"]

#: The closed-loop methods: two-stage (the default), direct (biased under feedback, to compare).
METHODS = ("two-stage", "direct")
#: The open-loop structures of stage 2. The FRF is estimated over whole periods at the
#: excitation's lines (H1): stage 1's input is noise-free, so H1 is unbiased under feedback.
STRUCTURES = ("arx", "oe", "tf", "ss", "frf")
#: The largest stage-1 FIR (one period at the fitted rate): its least squares costs n taps^2.
MAX_FIR_TAPS = 1000
#: Polynomial drift removed from each record (the creeping set point's ramp), as for sliding.
DRIFT_DEGREE = 3


def is_held(data: StandData) -> bool:
    """True for a closed-loop record about a held set point (:mod:`tlw.plant.held_experiment`).

    Parameters
    ----------
    data : StandData
        A stand record; its metadata's ``small_signal.kind`` says what experiment it is.
    """
    return (data.metadata.get("small_signal") or {}).get("kind") == "held"


def _dead_zone_V(data: StandData) -> float:
    small = data.metadata.get("small_signal") or {}
    dz = (small.get("operating_point") or {}).get("dead_zone_V")
    if dz is None:
        dz = ((data.metadata.get("parameters") or {}).get("valve") or {}).get("dead_zone_V")
    if dz is None:
        raise IdentificationError(f"{data.source or 'record'}: expected the valve's dead zone in the "
                                  f"metadata (small_signal.operating_point.dead_zone_V)")
    return float(dz)


def plant_input(data: StandData) -> np.ndarray:
    """(n,) the command beyond the valve's dead zone [V] of the record ``data``: what the valve's
    opening is proportional to (see the module docstring)."""
    u = data.frame["command_V"].to_numpy()
    dz = _dead_zone_V(data)
    return np.where(np.abs(u) > dz, u - dz * np.sign(u), 0.0)


def _excitation_column(data: StandData) -> str:
    exc = (data.metadata.get("small_signal") or {}).get("excitation") or {}
    column = exc.get("column")
    if not is_held(data) or column is None:
        raise IdentificationError(f"{data.source or 'record'}: expected a closed-loop record (tlw "
                                  f"experiment --kind held) naming its excitation column in "
                                  f"metadata.small_signal.excitation")
    if column not in data.frame.columns:
        raise IdentificationError(f"{data.source or 'record'}: the excitation column {column!r} named "
                                  f"in the metadata is missing; has {list(data.frame.columns)}")
    return column


def _periodic_lags(x: np.ndarray, n_taps: int, period: int) -> np.ndarray:
    """(n, n_taps) columns x(t - k), k = 0..n_taps-1, with the history before t = 0 taken
    from the previous period (the record is in periodic steady state)."""
    n = x.size
    reps = int(np.ceil(n_taps / period)) + 1
    history = np.tile(x[:period], reps)[-(n_taps - 1):] if n_taps > 1 else x[:0]
    ext = np.concatenate([history, x])
    return np.lib.stride_tricks.sliding_window_view(ext, n_taps)[:, ::-1][:n]


def stage_one(excitation: np.ndarray, u: np.ndarray, period_samples: int,
              n_taps: int | None = None) -> tuple[np.ndarray, dict]:
    """Stage 1: the FIR least-squares fit of ``u`` (n,) on the excitation (n,) (both at one
    sample rate, deviations), ``n_taps`` coefficients (default one period,
    ``period_samples``). Returns the fitted (noise-free) input (n,) and figures: taps and
    the share of ``u``'s variance the excitation explains [%]."""
    x = np.asarray(excitation, float)
    u = np.asarray(u, float)
    taps = int(period_samples if n_taps is None else n_taps)
    if not 1 <= taps <= x.size // 2:
        raise IdentificationError(f"stage 1: expected 1..{x.size // 2} FIR taps, got {taps}")
    phi = _periodic_lags(x - x.mean(), taps, int(period_samples))
    coef = np.linalg.lstsq(phi, u - u.mean(), rcond=None)[0]
    fitted = phi @ coef + u.mean()
    resid = u - fitted
    explained = 100.0 * (1.0 - np.var(resid) / np.var(u)) if np.var(u) > 0 else 0.0
    return fitted, {"fir_taps": taps, "explained_input_variance_percent": float(explained)}


def _excited_lines_Hz(data: StandData) -> np.ndarray:
    """The multisine's lines [Hz]: every harmonic of 1 / period in its band (the held
    experiment's linear grid, :mod:`tlw.plant.held_experiment`)."""
    exc = data.metadata["small_signal"]["excitation"]
    period = float(exc["period_s"])
    k = np.arange(math.ceil(exc["f_min_Hz"] * period - 1e-9), math.floor(exc["f_max_Hz"] * period + 1e-9) + 1)
    return k[k >= 1] / period


def _experiment(data: StandData, u: np.ndarray, name: str) -> Experiment:
    """The record's plant-input -> stroke experiment, about its own drift. The metadata keeps
    the operating point and the excitation, not the plant's parameters (the dead-zone check
    would read the beyond-the-dead-zone command as inside it)."""
    meta = {k: v for k, v in data.metadata.items() if k not in ("parameters",)}
    return Experiment.from_arrays(u, data.frame["stroke_m"].to_numpy(), 1.0 / data.sample_rate_Hz,
                                  input_names=("command_V",), output_names=("stroke_m",),
                                  name=name, metadata=meta)


def _excitation_warnings(records: Sequence[StandData]) -> list[str]:
    """A record's multisine too small against the DAC's step (its rounding biases the gain)."""
    out = []
    for data in records:
        quantum = ((data.metadata.get("parameters") or {}).get("stand") or {}).get("command_quantum_V")
        if quantum:
            coarse = excitation_warning(data.metadata["small_signal"], float(quantum))
            if coarse:
                out.append(f"{data.source or 'record'}: {coarse}")
    return out


def identify_closed_loop(records: Sequence[StandData], *, structure: str,
                         order: tuple[int, ...] | None = None, method: str = "two-stage",
                         integrator: bool = False, decimate: int = 10, split: float = 0.7,
                         feedthrough: bool = True, n_taps: int | None = None) -> IdentificationReport:
    """The plant (command beyond the dead zone -> stroke) from closed-loop ``records`` by
    ``method`` ("two-stage" or "direct", see the module docstring), as an open-loop fit of
    ``structure`` (arx, oe, tf, ss) with ``order``, ``integrator`` and ``feedthrough`` as
    :func:`~tlw.identify.workflow.identify_experiments`; every record is low-passed and kept
    every ``decimate``-th sample first (stage 1 runs at that rate, ``n_taps`` FIR
    coefficients, default one period) and split at ``split`` into estimation and validation.

    The model's settings and the report's figures carry the method, stage 1's figures per
    record and ``dead_zone: "outside"``.
    """
    if method not in METHODS:
        raise IdentificationError(f"method: expected one of {list(METHODS)}, got {method!r}")
    if structure not in STRUCTURES:
        raise IdentificationError(f"--closed-loop: expected one of {list(STRUCTURES)}, got {structure!r}")
    if not records:
        raise IdentificationError("records: expected at least one closed-loop record")
    if int(decimate) != decimate or decimate < 1:
        raise IdentificationError(f"decimate: expected an integer >= 1, got {decimate}")
    q = int(decimate)
    estimation, validation, stages = [], [], []
    for data in records:
        column = _excitation_column(data)
        name = data.source or "record"
        u = plant_input(data)
        period = data.metadata["small_signal"]["excitation"]["period_s"] * data.sample_rate_Hz / q
        if round(period) > MAX_FIR_TAPS and n_taps is None:
            raise IdentificationError(f"{name}: one period of the excitation is {round(period)} samples "
                                      f"at the fitted rate, more FIR taps than {MAX_FIR_TAPS}; "
                                      f"decimate (--decimate {math.ceil(round(period) / 400)} or more)")
        if abs(period - round(period)) > 1e-6:
            raise IdentificationError(f"{name}: the excitation's period is not a whole number of samples "
                                      f"after decimating by {q}")
        pair = _decimate(Experiment.from_arrays(data.frame[column].to_numpy(), np.column_stack(
            [u, data.frame["stroke_m"].to_numpy()]), 1.0 / data.sample_rate_Hz,
            input_names=(column,), output_names=("plant_input_V", "stroke_m")), q)
        x_d, u_d, y_d = pair.u[:, 0], pair.y[:, 0], pair.y[:, 1]
        if method == "two-stage":
            u_fit, figures = stage_one(x_d, u_d, int(round(period)), n_taps)
        else:
            u_fit, figures = u_d, {}
        stages.append({"record": name, "excitation_column": column, **figures})
        exp = _experiment(data, u, name)
        exp = exp.replace(u=u_fit[:, None], y=y_d[:, None], dt_s=exp.dt_s * q,
                          metadata={**exp.metadata, "sample_rate_Hz": 1.0 / (exp.dt_s * q)})
        exp = remove_drift(exp, DRIFT_DEGREE)
        # An FRF needs whole periods: it is fitted and validated on the whole record.
        est, val = (exp, exp) if structure == "frf" else exp.split(split)
        estimation.append(est)
        validation.append(val)
    lines = _excited_lines_Hz(records[0]) if structure == "frf" else None
    if structure == "frf" and len(estimation) > 1:
        raise IdentificationError("--closed-loop --model frf: expected one record per fit "
                                  "(with --hold, one fit per record)")
    report = identify_experiments(estimation, validation, structure=structure, order=order,
                                  integrator=integrator, decimate=1, feedthrough=feedthrough,
                                  frf_lines_Hz=lines)
    dz = _dead_zone_V(records[0])
    settings = {**report.model.settings, "decimate": q, "dead_zone": "outside", "dead_zone_V": dz,
                "closed_loop": {"method": method, "stage_one": stages}}
    model = dataclasses.replace(report.model, settings=settings)
    figures = {**report.figures, "dead_zone": "outside",
               "closed_loop": {"method": method, "stage_one": stages},
               "warnings": [*report.figures["warnings"], *_excitation_warnings(records)]}
    return dataclasses.replace(report, model=model, figures=figures)

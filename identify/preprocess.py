"""Preparing experiments for identification: offsets, filtering, decimation, derivatives, delay.

Every function here is pure: it returns a new :class:`~tlw.identify.experiment.Experiment` and
leaves its argument alone. Each appends a plain-JSON record of what it did to
``metadata["preprocessing"]`` (a list of dicts, oldest first), so that a model file can say how
its data were prepared; :func:`detrend` also accumulates the removed offsets in
``metadata["offsets"]`` (signal name -> value) so that a model fitted on deviations can be used
on raw data (``raw = deviation + offset``).

Filter the inputs and the outputs alike (``signals="both"``, the default): one linear filter
applied to both sides keeps ``y = G u``; filtered outputs alone would put the filter in the
model.

>>> import numpy as np
>>> e = Experiment.from_arrays(u=np.ones(50), y=2.0 + 0.1 * np.arange(50), dt_s=0.01,
...                            input_names=("command_V",), output_names=("stroke_m",))
>>> d = detrend(e)
>>> d.metadata["offsets"]
{'command_V': 1.0, 'stroke_m': 4.45}
>>> [s["step"] for s in trim(d, 0.1).metadata["preprocessing"]]
['detrend', 'trim']
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import signal as _sig
from scipy.stats import norm

from tlw.identify.experiment import Experiment, IdentificationError

__all__ = ["detrend", "lowpass", "decimate", "trim", "derivative",
           "with_derivatives", "savgol_window", "savgol_noise_gain", "savgol_relative_bias",
           "DelayEstimate", "estimate_input_delay", "DEFAULT_WINDOW_S"]

DEFAULT_WINDOW_S = 0.05
"""Savitzky-Golay window [s] of :func:`derivative`: 51 samples at 1 kHz (see there)."""


# ---------------------------------------------------------------- helpers

def _recorded(exp: Experiment, step: dict[str, Any], **changes) -> Experiment:
    meta = dict(exp.metadata)
    meta["preprocessing"] = [*exp.metadata.get("preprocessing", ()), step]
    meta.update(changes.pop("metadata_updates", {}))
    return exp.replace(metadata=meta, **changes)


def _columns(exp: Experiment, signals, func: str) -> tuple[list[int], list[int]]:
    """Input and output column indices chosen by "both" / "inputs" / "outputs" / names."""
    if isinstance(signals, str):
        if signals not in ("both", "inputs", "outputs"):
            raise IdentificationError(
                f"{func}: signals: expected 'both', 'inputs', 'outputs' or a list of names, "
                f"got {signals!r}")
        iu = list(range(len(exp.input_names))) if signals in ("both", "inputs") else []
        iy = list(range(len(exp.output_names))) if signals in ("both", "outputs") else []
        return iu, iy
    names = list(signals)
    unknown = [n for n in names if n not in (*exp.input_names, *exp.output_names)]
    if unknown or not names:
        raise IdentificationError(f"{func}: signals: expected names among "
                                  f"{[*exp.input_names, *exp.output_names]}, got {names}")
    return ([i for i, n in enumerate(exp.input_names) if n in names],
            [i for i, n in enumerate(exp.output_names) if n in names])


def _names(exp: Experiment, iu, iy) -> list[str]:
    return [exp.input_names[i] for i in iu] + [exp.output_names[i] for i in iy]


def _positive(func: str, name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise IdentificationError(f"{func}: {name}: expected a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise IdentificationError(f"{func}: {name}: expected a positive number, got {value!r}")
    return v


def _integer(func: str, name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise IdentificationError(f"{func}: {name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _filtfilt(sos: np.ndarray, x: np.ndarray, func: str) -> np.ndarray:
    try:
        return _sig.sosfiltfilt(sos, x, axis=0)
    except ValueError as exc:   # too few samples for the edge padding
        raise IdentificationError(f"{func}: expected more samples than the filter's padding, "
                                  f"got {x.shape[0]} ({exc})") from None


# ---------------------------------------------------------------- offsets and filters

def detrend(exp: Experiment, kind: str = "constant", signals: Any = "both") -> Experiment:
    """Remove the mean (``kind="constant"``) or the least-squares line (``"linear"``) of chosen
    signals of ``exp``.

    ``signals`` is "both", "inputs", "outputs" or a list of names. Returns the deviations;
    ``metadata["offsets"][name]`` grows by the removed mean [signal unit] (for "linear" the
    line's value at the mean time; its slopes [unit/s] and ``t_ref_s`` go in the record).
    """
    if kind not in ("constant", "linear"):
        raise IdentificationError(f"detrend: kind: expected 'constant' or 'linear', got {kind!r}")
    iu, iy = _columns(exp, signals, "detrend")
    u, y = exp.u.copy(), exp.y.copy()
    t = exp.time_s - exp.time_s.mean()
    offsets = dict(exp.metadata.get("offsets", {}))
    removed, slopes = {}, {}
    for arr, cols, names in ((u, iu, exp.input_names), (y, iy, exp.output_names)):
        for i in cols:
            mean = float(arr[:, i].mean())
            slope = float(t @ (arr[:, i] - mean) / (t @ t)) if kind == "linear" else 0.0
            arr[:, i] -= mean + slope * t
            removed[names[i]] = mean
            offsets[names[i]] = offsets.get(names[i], 0.0) + mean
            if kind == "linear":
                slopes[names[i]] = slope
    step = {"step": "detrend", "kind": kind, "signals": _names(exp, iu, iy), "offsets": removed}
    if kind == "linear":
        step.update(slopes_per_s=slopes, t_ref_s=float(exp.time_s.mean()))
    return _recorded(exp, step, u=u, y=y, metadata_updates={"offsets": offsets})


def lowpass(exp: Experiment, cutoff_Hz: float, order: int = 4, signals: Any = "both") -> Experiment:
    """Zero-phase Butterworth low-pass (``scipy.signal.sosfiltfilt``) of chosen signals of ``exp``.

    The forward-backward cascade has magnitude ``|H|^2``: -6 dB at ``cutoff_Hz`` and roll-off
    of order ``2 * order``, no phase lag, so no delay is added to the data.

    ``cutoff_Hz`` [Hz] is the -3 dB point of one pass, in (0, Nyquist); ``order`` (>= 1) the
    Butterworth order of one pass; ``signals`` as in :func:`detrend`.
    """
    cutoff = _positive("lowpass", "cutoff_Hz", cutoff_Hz)
    order = _integer("lowpass", "order", order, 1)
    nyquist = 0.5 * exp.sample_rate_Hz
    if cutoff >= nyquist:
        raise IdentificationError(f"lowpass: cutoff_Hz: expected below the Nyquist frequency "
                                  f"{nyquist} Hz, got {cutoff_Hz} Hz")
    iu, iy = _columns(exp, signals, "lowpass")
    sos = _sig.butter(order, cutoff, fs=exp.sample_rate_Hz, output="sos")
    u, y = exp.u.copy(), exp.y.copy()
    if iu:
        u[:, iu] = _filtfilt(sos, exp.u[:, iu], "lowpass")
    if iy:
        y[:, iy] = _filtfilt(sos, exp.y[:, iy], "lowpass")
    step = {"step": "lowpass", "filter": "butterworth, sosfiltfilt (zero-phase)",
            "cutoff_Hz": cutoff, "order": order, "signals": _names(exp, iu, iy)}
    return _recorded(exp, step, u=u, y=y)


def decimate(exp: Experiment, factor: int, order: int = 8) -> Experiment:
    """Anti-alias filter every signal of ``exp``, then keep every ``factor``-th sample (from the
    first).

    The filter is a zero-phase Butterworth (``sosfiltfilt``) of ``order`` per pass with its
    -3 dB point at 0.8 of the new Nyquist frequency; DC gain is exactly 1 and the passband is
    flat (an even-order Chebyshev I, as in ``scipy.signal.decimate``, has DC gain
    ``10**(-rp/20)`` per pass: it would shrink a 2 m stroke by 11 mm). At ``order=8`` the
    content that folds onto the kept band (above 1.2 x the new Nyquist) is attenuated by more
    than 55 dB. ``dt_s`` is multiplied by ``factor``; ``t0_s`` is kept.
    """
    q = _integer("decimate", "factor", factor, 1)
    order = _integer("decimate", "order", order, 1)
    if exp.n_samples // q < 2:
        raise IdentificationError(f"decimate: factor: expected <= {exp.n_samples // 2} to keep "
                                  f"2 samples of {exp.n_samples}, got {factor}")
    cutoff = 0.8 * 0.5 * exp.sample_rate_Hz / q
    if q > 1:
        sos = _sig.butter(order, cutoff, fs=exp.sample_rate_Hz, output="sos")
        u = _filtfilt(sos, exp.u, "decimate")[::q]
        y = _filtfilt(sos, exp.y, "decimate")[::q]
    else:
        u, y = exp.u, exp.y
    dt = exp.dt_s * q
    step = {"step": "decimate", "factor": q, "filter": "butterworth, sosfiltfilt (zero-phase)",
            "order": order, "cutoff_Hz": cutoff, "dt_s_before": exp.dt_s, "dt_s": dt}
    updates = {"sample_rate_Hz": 1.0 / dt} if "sample_rate_Hz" in exp.metadata else {}
    return _recorded(exp, step, u=u, y=y, dt_s=dt, metadata_updates=updates)


def trim(exp: Experiment, start_s: float = 0.0, stop_s: float | None = None) -> Experiment:
    """Keep the samples of ``exp`` with ``start_s <= t - t0_s < stop_s`` (e.g. drop a start
    transient).

    Times are measured from the experiment's first sample [s]; ``stop_s=None`` keeps the end.
    """
    start = float(start_s)
    if not (math.isfinite(start) and start >= 0):
        raise IdentificationError(f"trim: start_s: expected a time >= 0 s, got {start_s!r}")
    if stop_s is not None and not (math.isfinite(float(stop_s)) and float(stop_s) > start):
        raise IdentificationError(f"trim: stop_s: expected None or a time after start_s = "
                                  f"{start} s, got {stop_s!r}")
    eps = 1e-9
    k0 = math.ceil(start / exp.dt_s - eps)
    k1 = exp.n_samples if stop_s is None else min(exp.n_samples,
                                                 math.ceil(float(stop_s) / exp.dt_s - eps))
    if k1 - k0 < 2:
        raise IdentificationError(f"trim: start_s/stop_s: expected a span of >= 2 samples of "
                                  f"{exp.n_samples}, got [{start_s}, {stop_s}) s")
    step = {"step": "trim", "start_s": start, "stop_s": None if stop_s is None else float(stop_s),
            "first_sample": k0, "stop_sample": k1}
    return _recorded(exp.window(k0, k1), step)


# ---------------------------------------------------------------- derivatives

def savgol_window(window_s: float, dt_s: float, polyorder: int = 3) -> int:
    """Odd window length ``2 m + 1`` [samples] with ``m = round(window_s / (2 dt_s))``, longer
    than ``polyorder``."""
    window_s = _positive("derivative", "window_s", window_s)
    m = int(round(window_s / (2.0 * dt_s)))
    if 2 * m + 1 <= polyorder:
        raise IdentificationError(f"derivative: window_s: expected a window of more than "
                                  f"polyorder={polyorder} samples at dt_s={dt_s} s, got "
                                  f"{window_s} s ({2 * m + 1} samples)")
    return 2 * m + 1


def savgol_noise_gain(window_s: float, dt_s: float, order: int = 1, polyorder: int = 3) -> float:
    """White-noise gain [1/s**order] of the Savitzky-Golay derivative at the window centre
    (window ``window_s`` [s], see :func:`savgol_window`).

    ``std(derivative noise) = gain * std(position noise)`` with
    ``gain = order! * sqrt([(V^T V)^-1]_{order,order}) / dt_s**order``, ``V[k, j] = k**j``
    for ``k = -m..m``, ``j = 0..polyorder`` (see :func:`derivative` for the closed forms).
    """
    _check_derivative_settings(order, polyorder)
    L = savgol_window(window_s, dt_s, polyorder)
    m = (L - 1) // 2
    k = np.arange(-m, m + 1, dtype=float) / m        # scaled for conditioning
    V = k[:, None] ** np.arange(polyorder + 1)
    var = np.linalg.inv(V.T @ V)[order, order]
    return math.factorial(order) * math.sqrt(var) / (m * dt_s) ** order


def savgol_relative_bias(frequency_Hz: float, window_s: float, dt_s: float, order: int = 1,
                         polyorder: int = 3) -> float:
    """``|H(f) / (j 2 pi f)**order - 1|``: relative error of the derivative of a sine at
    ``f = frequency_Hz`` [Hz], for the Savitzky-Golay window ``window_s`` [s] and degree
    ``polyorder`` at the sample time ``dt_s`` [s]."""
    _check_derivative_settings(order, polyorder)
    L = savgol_window(window_s, dt_s, polyorder)
    c = _sig.savgol_coeffs(L, polyorder, deriv=order, delta=dt_s, use="dot")
    w = 2 * np.pi * _positive("savgol_relative_bias", "frequency_Hz", frequency_Hz)
    k = np.arange(L) - (L - 1) // 2
    return float(abs(np.sum(c * np.exp(1j * w * k * dt_s)) / (1j * w) ** order - 1.0))


def _check_derivative_settings(order, polyorder) -> None:
    if order not in (1, 2) or isinstance(order, bool):
        raise IdentificationError(f"derivative: order: expected 1 or 2, got {order!r}")
    _integer("derivative", "polyorder", polyorder, order)


def derivative(x, dt_s: float | None = None, order: int = 1, window_s: float = DEFAULT_WINDOW_S,
               polyorder: int = 3) -> np.ndarray:
    """Velocity (``order=1``) or acceleration (``order=2``) by Savitzky-Golay differentiation.

    A least-squares polynomial of degree ``polyorder`` is fitted over a centred window of
    ``L = 2m + 1`` samples, ``m = round(window_s / (2 dt_s))``, and differentiated
    (``scipy.signal.savgol_filter(deriv=order, delta=dt_s, mode="interp")``: the end windows
    use the fit of the first/last full window). Polynomials of degree <= polyorder are
    differentiated exactly.

    Window choice: a wider window averages more samples (noise down) but bends a signal's
    curvature (bias up). With white position noise ``sigma`` (sensor noise plus the encoder's
    quantisation, ``q**2 / 12`` with q = 0.5 um) the derivative noise is ``gain * sigma``,
    exactly ``gain = order! sqrt([(V^T V)^-1]_{order,order}) / dt_s**order``
    (:func:`savgol_noise_gain`), in closed form for order 1, polyorder 1-2
    ``sqrt(3 / (m (m+1) (2m+1))) / dt_s``, and for large m

    - order 1, polyorder 1-2: ``sqrt(3/2) m**-1.5 / dt_s``; polyorder 3-4: ``sqrt(75/8) m**-1.5 / dt_s``
    - order 2, polyorder 2-3: ``sqrt(45/2) m**-2.5 / dt_s**2``

    against ``sqrt(1/2) / dt_s`` for the central difference of ``np.gradient``. The relative
    bias on a sine of angular frequency w, with ``T = m dt_s`` the half window
    (:func:`savgol_relative_bias`), is for large m

    - order 1: ``(w T)**2 / 10`` (polyorder 1-2), ``(w T)**4 / 504`` (polyorder 3-4)
    - order 2: ``(w T)**2 / 14`` (polyorder 2-3), ``(w T)**4 / 792`` (polyorder 4-5)

    The default (polyorder 3, 50 ms: m = 25 at 1 kHz) gives velocity noise 0.024 sigma / dt_s,
    30x below np.gradient's 0.71 sigma / dt_s, and velocity bias below 1.2 % up to 10 Hz, well
    above the stand's hydraulic modes (~4 Hz); its acceleration bias is 4.5 % at 5 Hz (use
    polyorder 5 or a shorter window if the acceleration matters at higher frequencies).

    Parameters
    ----------
    x : array_like (n,) or (n, k), or Experiment
        Positions [m] (time-first); an Experiment gives its outputs and its ``dt_s``.
    dt_s : float
        Sample time [s]; optional for an Experiment (must then agree).
    order : {1, 2}
    window_s : float
        Window span ``(L - 1) dt_s`` [s].
    polyorder : int
        Degree of the local polynomial, >= order.

    Returns
    -------
    ndarray, the shape of ``x`` (``(n, n_y)`` for an Experiment) [unit / s**order]
    """
    if isinstance(x, Experiment):
        if dt_s is not None and not math.isclose(float(dt_s), x.dt_s, rel_tol=1e-9):
            raise IdentificationError(f"derivative: dt_s: expected the experiment's {x.dt_s} s "
                                      f"or None, got {dt_s}")
        dt_s, arr = x.dt_s, np.array(x.y)
    else:
        if dt_s is None:
            raise IdentificationError("derivative: dt_s: expected a sample time [s] for an array, got None")
        arr = np.asarray(x, dtype=float)
    dt = _positive("derivative", "dt_s", dt_s)
    _check_derivative_settings(order, polyorder)
    if arr.ndim not in (1, 2) or not np.all(np.isfinite(arr)):
        raise IdentificationError(f"derivative: x: expected finite values of shape (n,) or (n, k), "
                                  f"got shape {arr.shape}")
    L = savgol_window(window_s, dt, polyorder)
    if L > arr.shape[0]:
        raise IdentificationError(f"derivative: window_s: expected at most {arr.shape[0]} samples "
                                  f"(the signal's length), got {window_s} s ({L} samples)")
    return _sig.savgol_filter(arr, L, polyorder, deriv=order, delta=dt, axis=0, mode="interp")


def _derived_names(output: str) -> tuple[str, str]:
    base, _, unit = output.rpartition("_")
    if not base:
        return f"{output}_rate_per_s", f"{output}_accel_per_s2"
    return f"{base}_rate_{unit}_per_s", f"{base}_accel_{unit}_per_s2"


def with_derivatives(exp: Experiment, output: str = "stroke_m", window_s: float = DEFAULT_WINDOW_S,
                     polyorder: int = 3, accel_window_s: float | None = None) -> Experiment:
    """Append the Savitzky-Golay rate and acceleration of one output of ``exp`` as two new
    outputs (local polynomials of degree ``polyorder``).

    ``stroke_m`` gives ``stroke_rate_m_per_s`` and ``stroke_accel_m_per_s2`` (``<base>_<unit>``
    gives ``<base>_rate_<unit>_per_s`` and ``<base>_accel_<unit>_per_s2``). See
    :func:`derivative`; ``accel_window_s`` defaults to ``window_s``.
    """
    if output not in exp.output_names:
        raise IdentificationError(f"with_derivatives: output: expected one of "
                                  f"{list(exp.output_names)}, got {output!r}")
    names = _derived_names(output)
    clash = [n for n in names if n in exp.output_names]
    if clash:
        raise IdentificationError(f"with_derivatives: output: expected no existing {clash}, got "
                                  f"outputs {list(exp.output_names)}")
    x = exp.y[:, exp.output_names.index(output)]
    accel_window_s = window_s if accel_window_s is None else accel_window_s
    v = derivative(x, exp.dt_s, 1, window_s, polyorder)
    a = derivative(x, exp.dt_s, 2, accel_window_s, polyorder)
    step = {"step": "with_derivatives", "output": output, "outputs_added": list(names),
            "method": "savitzky-golay", "polyorder": int(polyorder),
            "window_s": float(window_s), "accel_window_s": float(accel_window_s),
            "window_samples": [savgol_window(window_s, exp.dt_s, polyorder),
                               savgol_window(accel_window_s, exp.dt_s, polyorder)]}
    return _recorded(exp, step, y=np.column_stack([exp.y, v, a]),
                     output_names=(*exp.output_names, *names))


# ---------------------------------------------------------------- input delay

@dataclass(frozen=True, eq=False)
class DelayEstimate:
    """Input delay from the prewhitened cross-correlation (see :func:`estimate_input_delay`).

    Attributes
    ----------
    samples, seconds : the lag with the largest |correlation| [samples], [s]
    correlation : the normalised correlation at that lag (signed)
    z_score : ``|correlation| sqrt(n)``, N(0, 1) under "no relation"
    p_value : two-sided, Bonferroni-corrected over the lags searched
    confidence : ``1 - p_value``
    bound : |correlation| that is significant at level ``alpha`` (Bonferroni)
    first_significant_samples : smallest lag beyond ``bound`` (None if none): the dead time
        when the response peaks after its start
    lags, correlations : (n_lags,) the whole cross-correlation, read-only
    n : samples in the correlation
    """

    samples: int
    seconds: float
    correlation: float
    z_score: float
    p_value: float
    confidence: float
    bound: float
    first_significant_samples: int | None
    lags: np.ndarray
    correlations: np.ndarray
    n: int


def _ar_whitener(u: np.ndarray, p: int) -> np.ndarray:
    """Coefficients [1, -a1, ..., -ap] of the least-squares AR(p) fit of ``u`` (mean removed)."""
    if p == 0:
        return np.ones(1)
    X = np.column_stack([u[p - i - 1:len(u) - i - 1] for i in range(p)])
    a, *_ = np.linalg.lstsq(X, u[p:], rcond=None)
    return np.concatenate([[1.0], -a])


def estimate_input_delay(exp: Experiment, max_delay_s: float, *, input: str | None = None,
                         output: str | None = None, ar_order: int = 10, difference: bool = True,
                         alpha: float = 0.01) -> DelayEstimate:
    """Input delay of ``exp`` from the cross-correlation of the prewhitened input with the output.

    An AR(``ar_order``) model ``A(q) u = e`` is fitted to the input by least squares and both
    the input and the output (its increments ``y(t) - y(t-1)`` if ``difference``: the plant
    integrates, and differencing removes the integrator's drift) are filtered with ``A(q)``.
    The white ``e`` then correlates with the filtered output only through the impulse response,
    and with ``n`` samples each normalised correlation is N(0, 1/n) where there is none (the
    normal approximation behind ``p_value`` and ``bound``).

    Lags ``0..floor(max_delay_s / dt_s)`` are searched; ``input``/``output`` name the signals
    (default: the first of each); ``ar_order >= 0`` (0: no prewhitening); ``alpha`` in (0, 1)
    is the level of ``bound`` and ``first_significant_samples``.
    """
    K = int(math.floor(_positive("estimate_input_delay", "max_delay_s", max_delay_s) / exp.dt_s + 1e-9))
    p = _integer("estimate_input_delay", "ar_order", ar_order, 0)
    if not 0 < alpha < 1:
        raise IdentificationError(f"estimate_input_delay: alpha: expected in (0, 1), got {alpha!r}")
    for name, value, names in (("input", input, exp.input_names), ("output", output, exp.output_names)):
        if value is not None and value not in names:
            raise IdentificationError(f"estimate_input_delay: {name}: expected one of {list(names)}, "
                                      f"got {value!r}")
    u = exp.u[:, 0 if input is None else exp.input_names.index(input)]
    y = exp.y[:, 0 if output is None else exp.output_names.index(output)]
    if difference:
        u, y = u[1:], np.diff(y)
    u = u - u.mean()
    if not np.any(u):
        raise IdentificationError("estimate_input_delay: input: expected a varying input, got a constant")
    n_eff = len(u) - p
    if K < 1 or 2 * (K + 1) > n_eff:
        raise IdentificationError(f"estimate_input_delay: max_delay_s: expected between "
                                  f"{exp.dt_s} s and {(n_eff // 2 - 1) * exp.dt_s} s, got {max_delay_s}")
    a = _ar_whitener(u, p)
    e = _sig.lfilter(a, 1.0, u)[p:]
    w = _sig.lfilter(a, 1.0, y - y.mean())[p:]
    e, w = e - e.mean(), w - w.mean()
    scale = math.sqrt(float(e @ e) * float(w @ w))
    if scale == 0:
        raise IdentificationError("estimate_input_delay: output: expected a varying output, got a constant")
    lags = np.arange(K + 1)
    r = np.array([e[:n_eff - k] @ w[k:] for k in lags]) / scale
    k_max = int(np.argmax(np.abs(r)))
    z = abs(float(r[k_max])) * math.sqrt(n_eff)
    p_value = min(1.0, (K + 1) * 2.0 * float(norm.sf(z)))
    bound = float(norm.isf(alpha / (2 * (K + 1)))) / math.sqrt(n_eff)
    beyond = np.flatnonzero(np.abs(r) > bound)
    lags.flags.writeable = False
    r.flags.writeable = False
    return DelayEstimate(k_max, k_max * exp.dt_s, float(r[k_max]), z, p_value, 1.0 - p_value,
                         bound, int(beyond[0]) if beyond.size else None, lags, r, n_eff)

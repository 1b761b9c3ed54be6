"""Figures of merit of a closed loop: step-response metrics, loop margins, sensitivity tables.

:func:`step_metrics` follows MATLAB's ``stepinfo`` (rise time 10-90 %, settling time to a 2 %
band, overshoot and undershoot relative to the reference step, the target), with the crossings
interpolated linearly between samples, plus the offset, error integrals and control effort a
positioning loop is judged by. :func:`loop_margins` reports every crossing of an open loop
``L`` the way MATLAB's ``allmargin`` does, the most critical of each, the peak sensitivity and
the closed-loop bandwidth. :func:`sensitivity_table` tabulates metrics against a swept value.

>>> import numpy as np
>>> t = np.linspace(0.0, 20.0, 20001)
>>> m = step_metrics(t, 1.0 - np.exp(-t), np.ones_like(t))
>>> round(m.rise_time_s, 4), round(m.settling_time_s, 4)      # ln 9, ln 50
(2.1972, 3.912)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Iterable, Mapping

import control
import numpy as np
import pandas as pd
from scipy.optimize import brentq, minimize_scalar

from tlw.design.base import DesignError

__all__ = ["StepMetrics", "step_metrics", "Margins", "loop_margins", "sensitivity_table"]


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures of one stroke record; times from the step [s], y the stroke [m].

    (The figures hold for any output; their names carry the stroke's unit, metres, because
    that is the output every controller of the workbench positions.)

    Attributes
    ----------
    step_time_s : time of the step [s]; every window below runs from it to the record's end
    initial_value_m : y at the step, y0
    final_value_m : y_final, the value the percentages and times are measured against: the
        reference's last value r_final (MATLAB ``stepinfo(y, t, yfinal)`` with yfinal the
        target), or as given
    step_size_m : y_final - y0, the basis of the percentages
    reference_final_m : the reference's last value r_final
    offset_m, abs_offset_m : the error r_final - mean(y over the last 5 % of the record), and its
        magnitude: the end of THIS record, a steady-state offset only if the loop has settled
        (:func:`tlw.design.verdict.judge` reports the settled one)
    overshoot_percent : 100 max(0, max sign(step) (y - y_final)) / |step|
    undershoot_percent : 100 max(0, -min sign(step) (y - y0)) / |step| (the wrong-way excursion)
    rise_time_s : from the first crossing of y0 + 10 % step to the first of y0 + 90 % step
    settling_time_s : the last time |y - y_final| > threshold |step| (stepinfo's 2 %), from the
        step; 0 if never outside, NaN if still outside at the end
    peak_m : y at the largest excursion sign(step) (y - y0)
    peak_time_s : its time from the step [s]
    own_final_value_m : the mean of y over the last 5 % of the record
    overshoot_own_final_percent, rise_time_own_final_s, settling_time_own_final_s : the same
        figures against ``own_final_value_m`` (MATLAB ``stepinfo(y, t)`` without yfinal); they
        hide a steady-state error and call an unsettled record's last level "final"
    iae_m_s, itae_m_s2, ise_m2_s : int |e| dt, int (t - t_step) |e| dt, int e^2 dt with
        e = r - y (trapezoidal) [m s, m s^2, m^2 s]
    control_energy_V2_s, control_abs_V_s : int u^2 dt [V^2 s], int |u| dt [V s], u held over
        each sample interval (exact for a zero-order hold); NaN without u
    saturation_time_s : time with |u| at the command limit [s]; NaN without u or limit
    """

    step_time_s: float
    initial_value_m: float
    final_value_m: float
    step_size_m: float
    reference_final_m: float
    offset_m: float
    abs_offset_m: float
    overshoot_percent: float
    undershoot_percent: float
    rise_time_s: float
    settling_time_s: float
    peak_m: float
    peak_time_s: float
    iae_m_s: float
    itae_m_s2: float
    ise_m2_s: float
    control_energy_V2_s: float
    control_abs_V_s: float
    saturation_time_s: float
    own_final_value_m: float = math.nan
    overshoot_own_final_percent: float = math.nan
    rise_time_own_final_s: float = math.nan
    settling_time_own_final_s: float = math.nan

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def _vector(name: str, x, n: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 0 and n is not None:
        a = np.full(n, float(a))
    if a.ndim != 1 or (n is not None and a.size != n) or not np.all(np.isfinite(a)):
        want = "a finite 1-D array" + (f" of {n} samples" if n is not None else "")
        raise DesignError(f"{name}: expected {want}, got shape {a.shape}")
    return a


def _first_crossing(t: np.ndarray, z: np.ndarray, level: float) -> float:
    """First time z >= level, linearly interpolated; NaN if never."""
    idx = np.flatnonzero(z >= level)
    if idx.size == 0:
        return math.nan
    i = idx[0]
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - z[i - 1]) / (z[i] - z[i - 1]) * (t[i] - t[i - 1]))


def step_metrics(t, y, r, u=None, *, settling_threshold: float = 0.02,
                 rise: tuple[float, float] = (0.1, 0.9), step_time_s: float = 0.0,
                 command_limit_V: float | None = None, y_final: float | None = None,
                 y_initial: float | None = None) -> StepMetrics:
    """Step-response metrics of ``y`` (n,) against the reference ``r`` (n,) or scalar.

    Parameters
    ----------
    t : (n,) increasing times [s]
    y : (n,) response
    r : (n,) or scalar reference, same unit
    u : (n,) command [V] or None (no effort figures)
    settling_threshold : band half-width as a fraction of |step| (MATLAB's default 0.02)
    rise : the rise-time limits as fractions of the step (MATLAB's default 10-90 %)
    step_time_s : time of the step [s]; the windows start at the first sample at or after it
    command_limit_V : |u| at which the command counts as saturated [V]
    y_final : the final value the figures are measured against, default the reference's
        last value (the target); the ``*_own_final`` figures use the mean of y over the last
        5 % of the record
    y_initial : the value before the step, default y at the step (MATLAB's ``stepinfo`` of a
        system object takes 0, the rest state before a response with feedthrough jumps)

    Returns
    -------
    StepMetrics
        See :class:`StepMetrics` for the definitions. Raises :class:`DesignError` for bad input.
    """
    t = _vector("t", t)
    n = t.size
    y, r = _vector("y", y, n), _vector("r", r, n)
    if n < 3 or np.any(np.diff(t) <= 0):
        raise DesignError(f"t: expected >= 3 strictly increasing times, got {n} samples")
    if not 0.0 < settling_threshold < 1.0 or not 0.0 <= rise[0] < rise[1] <= 1.0:
        raise DesignError(f"settling_threshold, rise: expected 0 < threshold < 1 and "
                          f"0 <= low < high <= 1, got {settling_threshold}, {rise}")
    k0 = int(np.searchsorted(t, step_time_s - 1e-12 * max(1.0, abs(step_time_s))))
    if k0 >= n - 2:
        raise DesignError(f"step_time_s: expected a time before the last samples (t[-1] = "
                          f"{t[-1]} s), got {step_time_s}")
    ts, ys, es = t[k0:] - t[k0], y[k0:], r[k0:] - y[k0:]
    tail = y[int(math.floor(0.95 * n)):]
    y_mean = float(np.mean(tail))
    yf = float(r[-1]) if y_final is None else float(y_final)
    y0 = float(y[k0]) if y_initial is None else float(y_initial)
    main = _step_figures(ts, ys, y0, yf, settling_threshold, rise)
    own = _step_figures(ts, ys, y0, y_mean, settling_threshold, rise)
    over, under, rise_time, settling, peak, peak_time = main
    ae = np.abs(es)
    iae = float(np.trapezoid(ae, ts))
    itae = float(np.trapezoid(ts * ae, ts))
    ise = float(np.trapezoid(es * es, ts))
    energy = absu = sat = math.nan
    if u is not None:
        uu = _vector("u", u, n)[k0:-1]
        dts = np.diff(ts)
        energy, absu = float(np.sum(uu * uu * dts)), float(np.sum(np.abs(uu) * dts))
        if command_limit_V is not None:
            sat = float(np.sum(dts[np.abs(uu) >= command_limit_V * (1.0 - 1e-9)]))
    offset = float(r[-1]) - y_mean
    return StepMetrics(float(t[k0]), y0, yf, yf - y0, float(r[-1]), offset, abs(offset), over,
                       under, rise_time, settling, peak, peak_time, iae, itae, ise, energy, absu,
                       sat, y_mean, own[0], own[2], own[3])


def _step_figures(ts, ys, y0: float, yf: float, settling_threshold: float,
                  rise: tuple[float, float]) -> tuple[float, ...]:
    """(overshoot %, undershoot %, rise time, settling time, peak, peak time) of ys against
    the final value yf; NaN for a zero step."""
    step = yf - y0
    nan = math.nan
    if step == 0.0:
        return nan, nan, nan, nan, nan, nan
    sgn = math.copysign(1.0, step)
    z = sgn * (ys - y0) / abs(step)            # 0 at the start, 1 at the final value
    over = 100.0 * max(0.0, float(np.max(z)) - 1.0)
    under = 100.0 * max(0.0, -float(np.min(z)))
    rise_time = _first_crossing(ts, z, rise[1]) - _first_crossing(ts, z, rise[0])
    dev = np.abs(ys - yf) / abs(step)
    out = np.flatnonzero(dev > settling_threshold)
    if out.size == 0:
        settling = 0.0
    elif out[-1] == ts.size - 1:
        settling = nan
    else:
        i = out[-1]
        settling = float(ts[i] + (dev[i] - settling_threshold) / (dev[i] - dev[i + 1])
                         * (ts[i + 1] - ts[i]))
    ip = int(np.argmax(z))
    return over, under, rise_time, settling, float(ys[ip]), float(ts[ip])


@dataclass(frozen=True)
class Margins:
    """Stability margins of an open loop L (negative feedback), all crossings and the minima.

    Attributes
    ----------
    gain_margin, gain_margin_dB : the gain margin closest to 1 (smallest |dB|) and in dB
        (inf if the phase never crosses -180 deg)
    gain_margin_frequency_rad_per_s : its phase-crossover frequency [rad/s]
    phase_margin_deg, crossover_frequency_rad_per_s : the phase margin of smallest magnitude [deg]
        and its gain-crossover frequency (|L| = 1) [rad/s] (inf / NaN if |L| never crosses 1)
    delay_margin_s : the smallest delay margin [s], PM / w_c at each crossover (PM + 360 deg
        for a negative PM: the smallest positive delay that destabilises)
    delay_margin_samples : the same in samples of the sample time (None for continuous loops
        without ``dt``)
    peak_sensitivity, peak_sensitivity_frequency_rad_per_s : Ms = max |1 / (1 + L)| and where
    bandwidth_rad_per_s : the first frequency where |T| = |L / (1 + L)| falls 3 dB below |T(0)|
    closed_loop_stable : the poles of L / (1 + L) in the open left half-plane / unit disc
    gain_margins, gain_margin_frequencies_rad_per_s : every phase crossing, by increasing frequency
    phase_margins_deg, crossover_frequencies_rad_per_s : every gain crossing, by increasing frequency
    delay_margins_s, delay_margins_samples : every gain crossing, by increasing frequency
    sample_time_s : the loop's sample time [s] (None for continuous)
    """

    gain_margin: float
    gain_margin_dB: float
    gain_margin_frequency_rad_per_s: float
    phase_margin_deg: float
    crossover_frequency_rad_per_s: float
    delay_margin_s: float
    delay_margin_samples: float | None
    peak_sensitivity: float
    peak_sensitivity_frequency_rad_per_s: float
    bandwidth_rad_per_s: float
    closed_loop_stable: bool
    gain_margins: tuple[float, ...]
    gain_margin_frequencies_rad_per_s: tuple[float, ...]
    phase_margins_deg: tuple[float, ...]
    crossover_frequencies_rad_per_s: tuple[float, ...]
    delay_margins_s: tuple[float, ...]
    delay_margins_samples: tuple[float, ...] | None
    sample_time_s: float | None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in fields(self)}


def _grid(sys: control.LTI, ts: float | None) -> np.ndarray:
    """Log-spaced frequencies [rad/s] two decades around the poles and zeros, with extra points
    across each lightly damped mode; up to the Nyquist frequency for a discrete loop."""
    roots = np.r_[sys.poles(), sys.zeros()]
    if ts is not None:
        roots = roots[np.abs(roots) > 1e-300]
        roots = np.log(roots.astype(complex)) / ts
    wn = np.abs(roots)
    wn = wn[wn > 1e-12 * max(1.0, wn.max(initial=1.0))]
    lo = 10.0 ** (math.floor(math.log10(wn.min())) - 2) if wn.size else 1e-3
    hi = 10.0 ** (math.ceil(math.log10(wn.max())) + 2) if wn.size else 1e3
    if ts is not None:
        hi = math.pi / ts
        lo = min(lo, hi / 1e4)
    w = [np.logspace(math.log10(lo), math.log10(hi), int(300 * math.log10(hi / lo)) + 200)]
    for root, mag in zip(roots, np.abs(roots)):
        if mag > 0:
            zeta = max(-root.real / mag, 1e-4)
            if zeta < 0.5:
                w.append(mag * (1.0 + zeta * np.linspace(-8.0, 8.0, 161)))
    w = np.unique(np.concatenate(w))
    return w[(w >= lo) & (w <= hi)]


def _distinct(ws: list[float]) -> list[float]:
    """Sorted, without the repeats a crossing exactly on a grid point gives."""
    out: list[float] = []
    for w in sorted(ws):
        if not out or not math.isclose(w, out[-1], rel_tol=1e-9, abs_tol=1e-300):
            out.append(w)
    return out


def loop_margins(loop: control.LTI, *, dt: float | None = None) -> Margins:
    """Gain, phase and delay margins, peak sensitivity and bandwidth of the open loop ``loop``.

    Parameters
    ----------
    loop : control.TransferFunction or control.StateSpace, SISO
        L = C G, continuous or discrete (a discrete loop's response is L(exp(j w T))).
    dt : float or None
        Sample time [s] for a discrete loop with an unspecified ``dt`` (``dt=True``); for a
        continuous loop, the sample time in which the delay margin is also reported.

    Returns
    -------
    Margins
    """
    if not isinstance(loop, control.LTI) or not loop.issiso():
        raise DesignError(f"loop: expected a SISO python-control system, got {type(loop).__name__}")
    ts = None
    if loop.isdtime(strict=True):
        if loop.dt is True and dt is None:
            raise DesignError("dt: expected the sample time of a discrete loop with dt=True")
        ts = float(dt) if loop.dt is True else float(loop.dt)
        if dt is not None and not np.isclose(dt, ts, rtol=1e-9):
            raise DesignError(f"dt: expected the loop's sample time {ts} s, got {dt}")
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise DesignError(f"dt: expected a positive sample time, got {dt}")

    def resp(w):
        x = np.exp(1j * np.asarray(w) * ts) if ts is not None else 1j * np.asarray(w)
        return np.asarray(loop(x, warn_infinite=False), dtype=complex).reshape(np.shape(w))

    w = _grid(loop, ts)
    with np.errstate(all="ignore"):
        lw = resp(w)
        ok = np.isfinite(lw) & (lw != 0)
        w, lw = w[ok], lw[ok]
        sin_arg = lw.imag / np.abs(lw)        # sin of the phase; 0 at -180 deg with real < 0
        logmag = np.log(np.abs(lw))

    def refine(f, i):
        try:
            return brentq(f, w[i], w[i + 1], xtol=1e-14 * w[i], rtol=1e-14)
        except ValueError:
            return None

    # Phase crossovers (-180 deg): sin(arg L) changes sign where Re L < 0.
    w180 = []
    for i in np.flatnonzero(np.sign(sin_arg[:-1]) != np.sign(sin_arg[1:])):
        if lw[i].real < 0 or lw[i + 1].real < 0:
            wi = refine(lambda x: (lambda v: v.imag / abs(v))(resp(x)), i)
            if wi is not None and resp(wi).real < 0 and abs(resp(wi).imag) <= 1e-6 * abs(resp(wi)):
                w180.append(wi)
    # The ends of the axis, where L is real: w = 0 (finite L(0)) and, discrete, the Nyquist
    # frequency (z = -1).
    for w_end in (0.0,) + ((math.pi / ts,) if ts is not None else ()):
        with np.errstate(all="ignore"):
            v = resp(w_end)
        if np.isfinite(v) and v.real < 0 and abs(v.imag) <= 1e-9 * abs(v):
            w180.append(w_end)
    w180 = _distinct(w180)
    gms = [1.0 / abs(resp(x)) for x in w180]
    # Gain crossovers: |L| = 1.
    wc = _distinct([x for i in np.flatnonzero(np.sign(logmag[:-1]) != np.sign(logmag[1:]))
                    if (x := refine(lambda x: math.log(abs(resp(x))), i)) is not None])
    pms = [float(np.remainder(np.angle(resp(x), deg=True), 360.0) - 180.0) for x in wc]
    dms = [math.radians(pm if pm >= 0 else pm + 360.0) / x for pm, x in zip(pms, wc)]
    step = ts if ts is not None else dt
    dms_n = tuple(d / step for d in dms) if step is not None else None

    if gms:
        j = int(np.argmin(np.abs(np.log(gms))))
        gm, w_gm = gms[j], w180[j]
    else:
        gm, w_gm = math.inf, math.nan
    if pms:
        j = int(np.argmin(np.abs(pms)))
        pm, w_pm = pms[j], wc[j]
        dm = min(dms)
    else:
        pm, w_pm, dm = math.inf, math.nan, math.inf
    # Peak sensitivity, refined around the grid maximum.
    s_mag = np.abs(1.0 / (1.0 + lw))
    i = int(np.argmax(s_mag))
    lo_w, hi_w = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    ms, w_ms = float(s_mag[i]), float(w[i])
    if hi_w > lo_w:
        opt = minimize_scalar(lambda x: -abs(1.0 / (1.0 + resp(x))), bounds=(lo_w, hi_w),
                              method="bounded", options={"xatol": 1e-12 * hi_w})
        if -opt.fun > ms:
            ms, w_ms = float(-opt.fun), float(opt.x)
    # Bandwidth of T = L / (1 + L): first -3 dB point below the low-frequency gain.
    t_mag = np.abs(lw / (1.0 + lw))
    with np.errstate(all="ignore"):
        l0 = resp(0.0)
    t0 = abs(l0 / (1.0 + l0)) if np.isfinite(l0) and l0 != -1.0 else 1.0   # T(0) = 1 with an integrator
    level = t0 / math.sqrt(2.0)
    below = np.flatnonzero(t_mag < level)
    bw = math.nan
    if below.size and below[0] > 0:
        k = below[0] - 1
        bw = brentq(lambda x: abs((lambda v: v / (1.0 + v))(resp(x))) - level, w[k], w[k + 1],
                    xtol=1e-14 * w[k])
    cl_poles = control.feedback(loop, 1).poles()
    stable = bool(np.all(np.abs(cl_poles) < 1.0) if ts is not None else np.all(cl_poles.real < 0))
    return Margins(
        gain_margin=float(gm), gain_margin_dB=float(20.0 * math.log10(gm)) if gm > 0 else -math.inf,
        gain_margin_frequency_rad_per_s=float(w_gm), phase_margin_deg=float(pm),
        crossover_frequency_rad_per_s=float(w_pm), delay_margin_s=float(dm),
        delay_margin_samples=(float(dm / step) if step is not None else None),
        peak_sensitivity=ms, peak_sensitivity_frequency_rad_per_s=w_ms, bandwidth_rad_per_s=float(bw),
        closed_loop_stable=stable, gain_margins=tuple(map(float, gms)),
        gain_margin_frequencies_rad_per_s=tuple(map(float, w180)),
        phase_margins_deg=tuple(pms), crossover_frequencies_rad_per_s=tuple(map(float, wc)),
        delay_margins_s=tuple(dms), delay_margins_samples=dms_n, sample_time_s=ts)


def _as_metrics(item) -> dict[str, float]:
    if isinstance(item, StepMetrics):
        return item.to_dict()
    if hasattr(item, "step_metrics"):
        return item.step_metrics().to_dict()
    if isinstance(item, Mapping):
        return dict(item)
    raise DesignError(f"results_by_value: expected StepMetrics, a result with step_metrics() or "
                      f"a mapping of metrics, got {type(item).__name__}")


def sensitivity_table(results_by_value: Mapping[float, Any] | Iterable[tuple[float, Any]], *,
                      nominal: float | None = None, value_name: str = "value") -> pd.DataFrame:
    """Each metric against the swept value, and its change relative to the nominal.

    Parameters
    ----------
    results_by_value : mapping value -> item, or (value, item) pairs; an item is a
        :class:`StepMetrics`, an object with ``step_metrics()`` (a closed-loop result) or a
        mapping of metric name -> number
    nominal : the value of the nominal row (default: the first)
    value_name : the name of the index (for example ``"payload_kg"``)

    Returns
    -------
    pandas.DataFrame
        Indexed by the value, sorted; for each metric ``m`` the column ``m`` and
        ``m_change_percent`` = 100 (m - m_nominal) / |m_nominal| (NaN where m_nominal is 0 or NaN).
    """
    pairs = list(results_by_value.items() if isinstance(results_by_value, Mapping)
                 else results_by_value)
    if not pairs:
        raise DesignError("results_by_value: expected at least one (value, metrics) pair")
    rows = {float(v): _as_metrics(item) for v, item in pairs}
    frame = pd.DataFrame.from_dict(rows, orient="index").sort_index()
    frame = frame.drop(columns=[c for c in ("step_time_s",) if c in frame])
    frame.index.name = value_name
    nom = float(pairs[0][0]) if nominal is None else float(nominal)
    if nom not in frame.index:
        raise DesignError(f"nominal: expected one of the swept values {frame.index.tolist()}, "
                          f"got {nom}")
    ref = frame.loc[nom]
    out = {}
    for col in frame.columns:
        out[col] = frame[col]
        base = ref[col]
        ok = np.isfinite(base) and base != 0
        out[col + "_change_percent"] = (100.0 * (frame[col] - base) / abs(base) if ok
                                    else pd.Series(np.nan, index=frame.index))
    table = pd.DataFrame(out)
    table.attrs["nominal"] = nom
    return table

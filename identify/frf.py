"""Nonparametric frequency response (FRF) estimates and parametric transfer-function fits.

:func:`estimate_frf` averages spectra over *averages* and forms H1 (or H2) with its coherence
and variance (Pintelon & Schoukens, *System Identification: A Frequency Domain Approach*,
2nd ed., Wiley 2012, ch. 2):

- **periodic data** (a multisine or PRBS repeated over whole periods): the averages are the
  periods, the DFT of each is taken at the excited lines only, without a window (no leakage:
  each line is a DFT bin of the period);
- **other data**: Welch's averages over windowed, 50 %-overlapping segments (the spectra of
  ``scipy.signal.csd``/``welch``, which give the same H1 and coherence).

With ``U_m, Y_m`` the spectra of average m at one line (vectors over the inputs and outputs),
``S_uu = sum U U^H``, ``S_yu = sum Y U^H``, ``S_yy = sum |Y|^2``:
``H1 = S_yu S_uu^-1``, ``H2 = S_yy / conj(S_yu)`` (SISO), the (multiple) coherence
``gamma^2 = (H1 S_uy)_cc / S_yy,cc`` (SISO: ``|S_yu|^2 / (S_uu S_yy)``), and the variance of the
estimate from the residuals ``E_m = Y_m - H U_m`` of the least-squares fit over the averages:
``var H_ca = sum |E_c|^2 / (M - n_u) [S_uu^-1]_aa`` (times ``M / M_eff`` for overlapping Welch
segments, Welch 1967). For a periodic SISO input this is exactly the sample variance of the
per-period ratios ``Y_m / U_m`` divided by the number of periods M: the variance of the
averaged estimate, not of one period. With one average the coherence and variance are NaN.

:class:`~tlw.identify.frf_fit.FRFFit` fits a parametric transfer function to it and
:func:`~tlw.identify.frf_fit.plot_bode` draws both.

>>> import numpy as np, control
>>> from tlw.plant.signals import multisine
>>> exc = multisine(4.0, 100.0, 1.0, 0.5, 20.0, grid="linear", period_s=1.0)
>>> sys = control.c2d(control.tf([400.0], [1.0, 30.0, 400.0]), 0.01)
>>> y = control.forced_response(sys, U=exc.command_V).outputs
>>> frf = estimate_frf(Experiment.from_arrays(exc.command_V, y, 0.01), frequencies_Hz=exc)
>>> frf.n_averages, frf.frequencies_Hz[:3].tolist()
(3, [1.0, 2.0, 3.0])
>>> bool(np.allclose(frf.H, sys(np.exp(2j * np.pi * frf.frequencies_Hz * 0.01)), rtol=1e-6))
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import control
import numpy as np
import scipy.optimize
import scipy.signal

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.plant.signals import Excitation, make_excitation

__all__ = ["FrequencyResponse", "estimate_frf"]

_LINE_TOL = 1e-6       # a line must lie within this many bins of a DFT bin of the period


def _ro(a, dtype=float) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """An FRF estimate at ``frequencies_Hz`` (n_f,) [Hz], read-only arrays.

    Attributes
    ----------
    frequencies_Hz : (n_f,) frequencies of the estimate [Hz]
    H : complex, (n_f, n_y, n_u), or (n_f,) for one input and one output [output / input unit]
    coherence : (n_f, n_y) multiple coherence of each output, or (n_f,); NaN with one average
    variance : like ``H``, real: variance of the complex estimate, ``E|H^ - H|^2``
    n_averages : periods or Welch segments averaged
    dt_s : sample time of the data [s]
    input_names, output_names : names of the inputs and outputs
    method : "h1" or "h2"
    periodic : whether averaged over periods (else Welch)
    """

    frequencies_Hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    variance: np.ndarray
    n_averages: int
    dt_s: float
    input_names: tuple[str, ...] = ("u",)
    output_names: tuple[str, ...] = ("y",)
    method: str = "h1"
    periodic: bool = True

    def __post_init__(self) -> None:
        f = _ro(self.frequencies_Hz)
        h = _ro(self.H, complex)
        if f.ndim != 1 or h.shape[:1] != f.shape or h.ndim not in (1, 3):
            raise IdentificationError(f"H: expected shape (n_f,) or (n_f, n_y, n_u) with n_f = "
                                      f"{f.shape[0] if f.ndim else f.shape}, got {h.shape}")
        n_y, n_u = (1, 1) if h.ndim == 1 else h.shape[1:]
        coh, var = _ro(self.coherence), _ro(self.variance)
        want_coh = f.shape if h.ndim == 1 else (f.size, n_y)
        if coh.shape != want_coh or var.shape != h.shape:
            raise IdentificationError(f"coherence, variance: expected shapes {want_coh} and "
                                      f"{h.shape}, got {coh.shape} and {var.shape}")
        for name, value in (("frequencies_Hz", f), ("H", h), ("coherence", coh), ("variance", var)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "input_names", tuple(self.input_names))
        object.__setattr__(self, "output_names", tuple(self.output_names))
        if (len(self.input_names), len(self.output_names)) != (n_u, n_y):
            raise IdentificationError(f"names: expected {n_u} input and {n_y} output names, got "
                                      f"{self.input_names} and {self.output_names}")

    @property
    def omega_rad_per_s(self) -> np.ndarray:
        return 2 * np.pi * self.frequencies_Hz

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of the complex estimate (square root of ``variance``)."""
        return np.sqrt(self.variance)

    @property
    def is_siso(self) -> bool:
        return self.H.ndim == 1

    def channel(self, output: int = 0, input: int = 0) -> "FrequencyResponse":  # noqa: A002
        """The SISO FRF from one input to one output."""
        if self.is_siso:
            return self
        return FrequencyResponse(self.frequencies_Hz, self.H[:, output, input],
                                 self.coherence[:, output], self.variance[:, output, input],
                                 self.n_averages, self.dt_s, (self.input_names[input],),
                                 (self.output_names[output],), self.method, self.periodic)

    def to_frd(self) -> control.FrequencyResponseData:
        """python-control FRD (responses [output, input, frequency], omega in rad/s)."""
        resp = self.H if self.is_siso else np.moveaxis(self.H, 0, -1)
        return control.frd(resp, self.omega_rad_per_s, inputs=list(self.input_names),
                           outputs=list(self.output_names))


# ---------------------------------------------------------------------------- estimation
def _excitation_from_metadata(exp: Experiment) -> Excitation | None:
    kind = exp.metadata.get("signal")
    settings = exp.metadata.get("signal_settings")
    if kind in ("multisine", "prbs") and settings is not None:
        return make_excitation(kind, **dict(settings))
    return None


def _period_and_lines(exp, frequencies_Hz, n_periods) -> tuple[int, np.ndarray] | None:
    """Samples per period and excited line indices (of the period's DFT), or None (Welch)."""
    n, dt = exp.n_samples, exp.dt_s
    exc = frequencies_Hz if isinstance(frequencies_Hz, Excitation) else None
    if frequencies_Hz is None and n_periods is None:
        exc = _excitation_from_metadata(exp)
        if exc is None:
            return None
    if exc is not None and not np.isclose(exc.sample_rate_Hz * dt, 1.0, rtol=1e-9):
        raise IdentificationError(f"frequencies_Hz: expected an excitation at the data's "
                                  f"{1 / dt:g} Hz, got {exc.sample_rate_Hz:g} Hz")
    if n_periods is not None:
        if isinstance(n_periods, bool) or not isinstance(n_periods, (int, np.integer)) \
                or not 1 <= n_periods <= n // 2:
            raise IdentificationError(f"n_periods: expected an integer in 1..{n // 2}, got {n_periods!r}")
        period = n // int(n_periods)
    elif exc is not None and exc.period_samples is not None:
        period = int(exc.period_samples)
    else:
        period = None
    lines = None
    if exc is not None and exc.frequencies_Hz.size:
        lines = exc.frequencies_Hz
    elif exc is None and frequencies_Hz is not None:
        lines = np.atleast_1d(np.asarray(frequencies_Hz, dtype=float))
    if lines is not None:
        if period is None:                  # smallest period holding every line: n / gcd(k)
            k = lines * n * dt
            if np.any(np.abs(k - np.round(k)) > _LINE_TOL) or np.any(np.round(k) < 1):
                raise IdentificationError(
                    f"frequencies_Hz: expected multiples of 1 / record = {1 / (n * dt):.6g} Hz, "
                    f"got {lines[:5].tolist()}...")
            period = n // math.gcd(*np.round(k).astype(int).tolist())
        k = lines * period * dt
        if np.any(np.abs(k - np.round(k)) > _LINE_TOL) or np.any(np.round(k) < 1) \
                or np.any(np.round(k) >= period / 2):
            raise IdentificationError(
                f"frequencies_Hz: expected harmonics of 1 / period = {1 / (period * dt):.6g} Hz "
                f"below Nyquist, got {lines[:5].tolist()}...")
        return period, np.round(k).astype(int)
    if period is None:
        raise IdentificationError("periodic data: expected n_periods, frequencies_Hz or an "
                                  "excitation with a period")
    return period, None


def _periodic_spectra(exp, period, lines, skip, detrend):
    n_per = exp.n_samples // period
    if n_per < 1:
        raise IdentificationError(f"{exp.name or 'experiment'}: expected at least one period of "
                                  f"{period} samples, got {exp.n_samples}")
    skip = (1 if n_per >= 3 else 0) if skip is None else int(skip)
    if not 0 <= skip < n_per:
        raise IdentificationError(f"skip_periods: expected 0..{n_per - 1}, got {skip}")
    u = exp.u[exp.n_samples - (n_per - skip) * period:]
    y = exp.y[exp.n_samples - (n_per - skip) * period:].copy()
    degree = detrend or 0
    if degree and n_per - skip >= 2:
        # A drift p(t) (a DC input through an integrator: a ramp, bent as the operating point
        # moves) adds p(t + P) - p(t) to the period-to-period difference, which the periodic
        # part does not enter: fit that difference, subtract p.
        tau = np.arange(y.shape[0]) / y.shape[0]
        dp = period / y.shape[0]
        basis = np.column_stack([(tau[:-period] + dp) ** q - tau[:-period] ** q
                                 for q in range(1, degree + 1)])
        coef = np.linalg.lstsq(basis, y[period:] - y[:-period], rcond=None)[0]
        y -= np.column_stack([tau ** q for q in range(1, degree + 1)]) @ coef
    u = u.reshape(n_per - skip, period, -1)
    y = y.reshape(n_per - skip, period, -1)
    uf, yf = np.fft.rfft(u, axis=1), np.fft.rfft(y, axis=1)
    if lines is None:                      # every harmonic carrying input power
        power = np.sum(np.abs(uf[:, 1:(period + 1) // 2]) ** 2, axis=(0, 2))
        lines = 1 + np.flatnonzero(power >= 1e-4 * power.max())
    return uf[:, lines], yf[:, lines], lines / (period * exp.dt_s), float(uf.shape[0])


def _welch_spectra(exp, segment, window, detrend):
    n = exp.n_samples
    seg = max(16, n // 8) if segment is None else segment
    if isinstance(seg, bool) or not isinstance(seg, (int, np.integer)) or not 8 <= seg <= n:
        raise IdentificationError(f"segment: expected an integer in 8..{n} samples, got {segment!r}")
    step = seg // 2
    win = scipy.signal.get_window(window, seg)
    z = np.hstack([exp.u, exp.y])
    frames = np.lib.stride_tricks.sliding_window_view(z, seg, axis=0)[::step]  # (M, ch, seg)
    if detrend is not None:
        frames = scipy.signal.detrend(frames, axis=-1, type="constant" if detrend == 0 else "linear")
    spec = np.fft.rfft(frames * win, axis=-1)[:, :, 1:(seg + 1) // 2]         # no DC, no Nyquist
    spec = np.moveaxis(spec, 1, 2)                                             # (M, F, ch)
    m = exp.u.shape[1]
    n_avg = spec.shape[0]
    # Welch (1967): overlapping segments are correlated; effective number of averages.
    rho = np.sum(win[step:] * win[:seg - step]) / np.sum(win ** 2)
    n_eff = n_avg / (1 + 2 * (1 - 1 / n_avg) * rho ** 2) if n_avg > 1 else 1.0
    freqs = np.arange(1, (seg + 1) // 2) / (seg * exp.dt_s)
    return spec[:, :, :m], spec[:, :, m:], freqs, n_eff


def _estimate(uf, yf, method, n_eff):
    """H (F, l, m), coherence (F, l), variance (F, l, m) from spectra (M, F, m), (M, F, l)."""
    n_avg, _, m = uf.shape
    suu = np.einsum("kfa,kfb->fab", uf, uf.conj())
    syu = np.einsum("kfc,kfa->fca", yf, uf.conj())
    syy = np.einsum("kfc,kfc->fc", yf, yf.conj()).real
    cond = np.linalg.cond(suu)
    if np.any(~np.isfinite(cond)) or cond.max() > 1e12:
        raise IdentificationError(
            f"inputs: expected spectra of {m} independent input(s) at every line (for MIMO, "
            f"at least {m} averages with different input patterns), got condition "
            f"{np.nanmax(cond):.1e}")
    suu_inv = np.linalg.inv(suu)
    h = np.einsum("fca,fab->fcb", syu, suu_inv)
    if method == "h2":
        h = (syy / syu[:, :, 0].conj())[:, :, None]
    if n_avg > m:
        resid = yf - np.einsum("fca,kfa->kfc", h, uf)
        sigma2 = np.sum(np.abs(resid) ** 2, axis=0) / (n_avg - m)                 # (F, l)
        var = sigma2[:, :, None] * np.real(np.diagonal(suu_inv, axis1=1, axis2=2))[:, None, :]
        var = var * n_avg / n_eff
        coh = np.clip(np.einsum("fca,fca->fc", h, syu.conj()).real / syy, 0.0, 1.0)
        if method == "h2":
            coh = np.abs(syu[:, :, 0]) ** 2 / (suu[:, 0, 0][:, None] * syy)
    else:
        var = np.full(h.shape, np.nan)
        coh = np.full(syy.shape, np.nan)
    return h, coh, var


def estimate_frf(exp: Experiment | Sequence[Experiment], *, method: str = "h1",
                 n_periods: int | None = None, frequencies_Hz=None, window: str = "hann",
                 segment: int | None = None, skip_periods: int | None = None,
                 detrend: int | None = 3) -> FrequencyResponse:
    """FRF of an experiment (or of several, for MIMO with periodic inputs).

    Parameters
    ----------
    exp : Experiment or list of Experiment
        Several experiments (same signals, period and lines) pool their periods as averages:
        n_u experiments with different input patterns make a MIMO ``S_uu`` invertible.
    method : {"h1", "h2"}
        H1 (noise on the output) or H2 (noise on the input; SISO only).
    n_periods : int, optional
        Whole periods in the record (the period is ``n_samples // n_periods``).
    frequencies_Hz : array or Excitation, optional
        The excited lines [Hz] (an Excitation also gives the period). Default: from the
        record's metadata (``signal`` "multisine"/"prbs" and ``signal_settings``, as
        :func:`~tlw.plant.experiments.run_experiment` writes); with ``n_periods`` alone, every
        harmonic holding at least 1e-4 of the strongest line's input power.
        Neither these nor such metadata: Welch's method.
    window : str
        Welch window (``scipy.signal.get_window`` name); periodic data use none.
    segment : int, optional
        Welch segment length [samples], default ``n // 8``; giving it forces Welch.
    skip_periods : int, optional
        Leading periods dropped as transient; default 1 if there are at least 3, else 0.
    detrend : int or None
        Periodic data: degree of the polynomial drift removed (default 3). A DC input through
        an integrator adds a ramp, bent as the operating point moves; the drift is fitted to
        the period-to-period differences ``y(t + P) - y(t)``, which the periodic part does not
        enter, so no degree biases the lines (0 and None: nothing removed; a constant does
        not reach the lines). Welch: each segment's mean (0) or line (>= 1) is removed, as
        ``scipy.signal.detrend`` does; None: nothing.

    Returns
    -------
    FrequencyResponse
    """
    exps = [exp] if isinstance(exp, Experiment) else list(exp)
    if not exps or not all(isinstance(e, Experiment) for e in exps):
        raise IdentificationError(f"exp: expected an Experiment or a list of them, got {type(exp).__name__}")
    if method not in ("h1", "h2"):
        raise IdentificationError(f"method: expected 'h1' or 'h2', got {method!r}")
    if detrend is not None and (isinstance(detrend, bool) or not isinstance(detrend, (int, np.integer))
                                or not 0 <= detrend <= 6):
        raise IdentificationError(f"detrend: expected None or a polynomial degree 0..6, got {detrend!r}")
    e0 = exps[0]
    if method == "h2" and (e0.u.shape[1], e0.y.shape[1]) != (1, 1):
        raise IdentificationError(f"method 'h2': expected one input and one output, got "
                                  f"{e0.u.shape[1]} and {e0.y.shape[1]}")
    for e in exps[1:]:
        if (e.input_names, e.output_names, e.dt_s) != (e0.input_names, e0.output_names, e0.dt_s):
            raise IdentificationError(f"{e.name or 'experiment'}: expected the signals and sample "
                                      f"time of the first experiment")
    if segment is not None and (frequencies_Hz is not None or n_periods is not None):
        raise IdentificationError("segment: expected either Welch (segment) or periodic data "
                                  "(frequencies_Hz / n_periods), got both")
    spectra, periodic = [], []
    for e in exps:
        plan = None if segment is not None else _period_and_lines(e, frequencies_Hz, n_periods)
        periodic.append(plan is not None)
        spectra.append(_welch_spectra(e, segment, window, detrend) if plan is None
                       else _periodic_spectra(e, plan[0], plan[1], skip_periods, detrend))
    if len(set(periodic)) > 1:
        raise IdentificationError("experiments: expected all periodic or all not, got a mix")
    freqs = spectra[0][2]
    if any(s[2].shape != freqs.shape or not np.allclose(s[2], freqs) for s in spectra):
        raise IdentificationError("experiments: expected the same excited lines in each")
    uf = np.concatenate([s[0] for s in spectra])
    yf = np.concatenate([s[1] for s in spectra])
    h, coh, var = _estimate(uf, yf, method, sum(s[3] for s in spectra))
    if h.shape[1:] == (1, 1):
        h, coh, var = h[:, 0, 0], coh[:, 0], var[:, 0, 0]
    return FrequencyResponse(freqs, h, coh, var, int(uf.shape[0]), e0.dt_s, e0.input_names,
                             e0.output_names, method, periodic[0])

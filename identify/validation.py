"""Model validation: fit figures in a named prediction mode, residual tests, and their plots.

- :func:`fit_percent`: the normalised-RMSE fit of MATLAB's ``compare``,
  ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` per output: 100 for a perfect model, 0 for the
  constant mean, negative for worse.
- :func:`compare`: a model's free-run simulation or k-step prediction on an experiment, as a
  :class:`Comparison` whose ``mode`` ("simulation", "1-step prediction", "10-step prediction")
  goes with every figure it gives.
- :func:`residual_analysis`: whiteness of the one-step residuals and their independence from the
  inputs (Ljung 1999, sec. 16.6; MATLAB's ``resid``), as a :class:`ResidualTest`.
- :func:`plot_compare`, :func:`plot_residuals`: matplotlib figures (object-oriented, no pyplot).

>>> fit_percent([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]).tolist(), fit_percent([1.0, 2.0, 3.0], [2.0, 2.0, 2.0]).tolist()
([100.0], [0.0])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg
import scipy.stats
from matplotlib.figure import Figure

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.models import LinearModel
from tlw.plant.axis_labels import TIME_LABEL, axis_label, deviation_label, quantity

__all__ = ["Comparison", "ResidualTest", "fit_percent", "compare", "residual_analysis", "residual_test",
           "plot_compare", "plot_residuals"]


_EIG_TOL = 1e-8  # relative eigenvalue of the input's autocorrelation matrix treated as zero


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.flags.writeable = False
    return arr


def _2d(name: str, a) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise IdentificationError(f"{name}: expected shape (n,) or (n, k), got {arr.shape}")
    return arr


def fit_percent(y, yhat) -> np.ndarray:
    """NRMSE fit [%] per output: ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``.

    Parameters
    ----------
    y, yhat : array_like, shape (n,) or (n, n_y)
        Measured and model output (same units).

    Returns
    -------
    ndarray, shape (n_y,)
        Fit [%]: 100 perfect, 0 as good as the mean, negative worse (MATLAB ``compare``).
    """
    y, yhat = _2d("y", y), _2d("yhat", yhat)
    if y.shape != yhat.shape:
        raise IdentificationError(f"yhat: expected shape {y.shape} like y, got {yhat.shape}")
    spread = np.linalg.norm(y - y.mean(axis=0), axis=0)
    if np.any(spread == 0):
        raise IdentificationError(f"y: expected a varying output, got constant column(s) "
                                  f"{np.flatnonzero(spread == 0).tolist()}")
    return 100.0 * (1.0 - np.linalg.norm(y - yhat, axis=0) / spread)


# ---------------------------------------------------------------------------- compare
@dataclass(frozen=True, eq=False)
class Comparison:
    """A model's output on an experiment in one named mode.

    Attributes
    ----------
    yhat : ndarray, shape (n, n_y)
        Model output, in the units of the measured output.
    fit_percent : ndarray, shape (n_y,)
        NRMSE fit [%] (see :func:`fit_percent`).
    rmse : ndarray, shape (n_y,)
        Root-mean-square error, in output units.
    mode : str
        "simulation" or "<k>-step prediction".
    horizon : int or None
        Prediction horizon [samples]; None for simulation.
    label : str
        Name of the model in plots.
    output_names : tuple of str
        The outputs, with their units.
    """

    yhat: np.ndarray
    fit_percent: np.ndarray
    rmse: np.ndarray
    mode: str
    horizon: int | None
    label: str
    output_names: tuple[str, ...]

    def __post_init__(self) -> None:
        for name in ("yhat", "fit_percent", "rmse"):
            object.__setattr__(self, name, _ro(getattr(self, name)))

    def summary(self) -> str:
        """One line per output, e.g. ``stroke_m: fit 93.1 % (simulation)``."""
        return "\n".join(f"{n}: fit {f:.1f} % ({self.mode})" for n, f in zip(self.output_names, self.fit_percent))


def _label(model: LinearModel) -> str:
    s = model.settings
    if all(k in s for k in ("na", "nb", "nk")):
        nb, nk = s["nb"], s["nk"]
        nb = nb[0] if len(set(nb)) == 1 else list(nb)
        nk = nk[0] if len(set(nk)) == 1 else list(nk)
        return f"{model.kind.upper()}({s['na']},{nb},{nk})"
    return model.kind


def compare(model: LinearModel, exp: Experiment, mode: str = "simulation",
            horizon: int | None = None, *, label: str | None = None) -> Comparison:
    """Model output on ``exp`` in a named mode, with its fit (MATLAB ``compare``).

    Parameters
    ----------
    model : LinearModel
    exp : Experiment
        Validation data; the initial state is estimated from it by least squares.
    mode : {"simulation", "prediction"}
        Free run from the inputs, or ``horizon``-step-ahead prediction.
    horizon : int, optional
        Prediction horizon [samples] >= 1 (default 1); only with ``mode="prediction"``.
    label : str, optional
        Model name for plots (default: kind and orders, e.g. "ARX(4,4,1)").
    """
    if mode == "simulation":
        if horizon is not None:
            raise IdentificationError(f"horizon: expected None for mode='simulation', got {horizon!r}")
        yhat, name = model.simulate(exp), "simulation"
    elif mode == "prediction":
        horizon = 1 if horizon is None else horizon
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise IdentificationError(f"horizon: expected an integer >= 1, got {horizon!r}")
        horizon = int(horizon)
        yhat, name = model.predict(exp, horizon), f"{horizon}-step prediction"
    else:
        raise IdentificationError(f"mode: expected 'simulation' or 'prediction', got {mode!r}")
    rmse = np.sqrt(np.mean((exp.y - yhat) ** 2, axis=0))
    return Comparison(yhat, fit_percent(exp.y, yhat), rmse, name, horizon,
                      _label(model) if label is None else label, tuple(exp.output_names))


# ---------------------------------------------------------------------------- residuals
@dataclass(frozen=True, eq=False)
class ResidualTest:
    """Correlation tests of the one-step residuals e(t) = y(t) - yhat(t | t-1).

    Attributes
    ----------
    residuals : ndarray, shape (n,)
        One-step residuals, in output units.
    lags : ndarray, shape (2 M + 1,)
        Lags -M .. M [samples].
    autocorrelation : ndarray, shape (2 M + 1,)
        Normalised autocorrelation r_ee(tau) (1 at lag 0, symmetric).
    cross_correlation : ndarray, shape (2 M + 1, n_u)
        Normalised r_ue(tau) = corr(e(t), u(t - tau)); tau > 0: input leads the residual.
    band : float
        Half-width of the confidence band, ``z / sqrt(n)`` (normal approximation, as ``resid``).
    confidence : float
        Probability the band and the tests are set for, e.g. 0.99.
    ljung_box_statistic, ljung_box_p_value : float
        Ljung-Box Q over lags 1..M and its chi^2(M) p-value.
    cross_statistic, cross_p_value : ndarray, shape (n_u,)
        ``n r^T R_u^-1 r`` over lags -M..M per input (Ljung 1999, sec. 16.6) and its chi^2
        p-value (2M + 1 degrees of freedom, fewer if ``R_u`` is singular).
    white, independent : bool
        p-values of the two portmanteau tests at least ``1 - confidence``.
    autocorrelation_in_band, cross_correlation_in_band : bool
        Every |r_ee(tau)|, tau = 1..M (every |r_ue(tau)|) inside the band; stricter than the tests:
        a white sequence leaves a 99 % band at one of 25 lags 22 % of the time.
    input_names : tuple of str
    """

    residuals: np.ndarray
    lags: np.ndarray
    autocorrelation: np.ndarray
    cross_correlation: np.ndarray
    band: float
    confidence: float
    ljung_box_statistic: float
    ljung_box_p_value: float
    cross_statistic: np.ndarray
    cross_p_value: np.ndarray
    white: bool
    independent: bool
    autocorrelation_in_band: bool
    cross_correlation_in_band: bool
    input_names: tuple[str, ...]

    def __post_init__(self) -> None:
        for name in ("residuals", "lags", "autocorrelation", "cross_correlation",
                     "cross_statistic", "cross_p_value"):
            object.__setattr__(self, name, _ro(getattr(self, name)))

    @property
    def max_lag(self) -> int:
        return int(self.lags[-1])


def _xcorr(a: np.ndarray, b: np.ndarray, max_lag: int) -> np.ndarray:
    """sum_t a(t) b(t - tau) / n for tau = -max_lag .. max_lag (a, b mean-free, (n,))."""
    n = a.size
    full = np.correlate(a, b, mode="full") / n        # index n - 1 + tau
    return full[n - 1 - max_lag:n + max_lag]


def residual_analysis(model: LinearModel, exp: Experiment, max_lag: int = 25,
                      confidence: float = 0.99) -> ResidualTest:
    """Whiteness and input independence of the one-step residuals (MATLAB ``resid``).

    Parameters
    ----------
    model : LinearModel
        With one output.
    exp : Experiment
        Data to test on (validation data preferably).
    max_lag : int
        Largest lag M [samples], >= 1 and below n / 2.
    confidence : float
        In (0, 1); sets the band ``z / sqrt(n)`` with ``z`` the two-sided normal quantile, and
        the significance ``1 - confidence`` of the Ljung-Box and cross-correlation tests.

    Notes
    -----
    Means are removed before correlating. Ljung-Box (Ljung & Box 1978, Biometrika 65, 297):
    ``Q = n (n + 2) sum_k r_ee(k)^2 / (n - k)``, chi^2(M) under whiteness (no degrees of freedom
    are subtracted for the estimated parameters). The cross-correlation statistic weighs the
    lags by the inverse autocorrelation matrix of the input, which makes it chi^2(2M + 1) when
    e is white and independent of u even for a coloured input.
    """
    if exp.y.shape[1] != 1:
        raise IdentificationError(f"{exp.name or 'experiment'}: expected one output, got {exp.y.shape[1]}")
    n = exp.n_samples
    if isinstance(max_lag, bool) or not isinstance(max_lag, (int, np.integer)) or not 1 <= max_lag < n // 2:
        raise IdentificationError(f"max_lag: expected an integer in 1 .. {n // 2 - 1}, got {max_lag!r}")
    if not 0 < confidence < 1:
        raise IdentificationError(f"confidence: expected a probability in (0, 1), got {confidence!r}")
    return residual_test((exp.y - model.predict(exp, 1))[:, 0], exp, max_lag, confidence)


def residual_test(e, exp: Experiment, max_lag: int = 25, confidence: float = 0.99) -> ResidualTest:
    """The whiteness and input-independence tests of :func:`residual_analysis` on given
    residuals ``e`` (n,) of the output of ``exp`` (e.g. a grey-box model's simulation errors,
    which are coloured by construction: there the input independence is the test that counts).

    Parameters
    ----------
    e : array_like, shape (n,)
        Residuals, in the output's unit.
    exp : Experiment
        The data they belong to (its inputs are correlated with them).
    max_lag : int
        Largest lag M [samples], >= 1 and below n / 2.
    confidence : float
        In (0, 1), as in :func:`residual_analysis`.
    """
    n = exp.n_samples
    e = np.asarray(e, float).reshape(-1)
    if e.size != n:
        raise IdentificationError(f"e: expected {n} residuals, got {e.size}")
    if isinstance(max_lag, bool) or not isinstance(max_lag, (int, np.integer)) or not 1 <= max_lag < n // 2:
        raise IdentificationError(f"max_lag: expected an integer in 1 .. {n // 2 - 1}, got {max_lag!r}")
    if not 0 < confidence < 1:
        raise IdentificationError(f"confidence: expected a probability in (0, 1), got {confidence!r}")
    m = int(max_lag)
    ec = e - e.mean()
    r0 = float(ec @ ec) / n
    if r0 == 0:
        raise IdentificationError("residuals: expected non-zero one-step residuals, got all zero (a perfect model)")
    ree = _xcorr(ec, ec, m) / r0
    lags = np.arange(-m, m + 1)
    z = float(scipy.stats.norm.ppf(0.5 + confidence / 2))
    band = z / np.sqrt(n)
    k = np.arange(1, m + 1)
    q = float(n * (n + 2) * np.sum(ree[m + 1:] ** 2 / (n - k)))
    q_p = float(scipy.stats.chi2.sf(q, m))
    n_u = exp.u.shape[1]
    rue = np.empty((2 * m + 1, n_u))
    stat, p = np.empty(n_u), np.empty(n_u)
    for j in range(n_u):
        uc = exp.u[:, j] - exp.u[:, j].mean()
        ru0 = float(uc @ uc) / n
        if ru0 == 0:
            rue[:, j], stat[j], p[j] = 0.0, 0.0, 1.0   # a constant input cannot correlate
            continue
        rue[:, j] = _xcorr(ec, uc, m) / np.sqrt(r0 * ru0)
        ruu = _xcorr(uc, uc, 2 * m)[2 * m:] / ru0        # lags 0 .. 2M
        lam, vec = np.linalg.eigh(scipy.linalg.toeplitz(ruu))
        keep = lam > _EIG_TOL * lam[-1]                  # a periodic input has a singular R_u
        proj = vec[:, keep].T @ rue[:, j]
        stat[j] = n * float(np.sum(proj ** 2 / lam[keep]))
        p[j] = float(scipy.stats.chi2.sf(stat[j], int(keep.sum())))
    alpha = 1.0 - confidence
    return ResidualTest(e, lags, ree, rue, band, float(confidence), q, q_p, stat, p,
                        bool(q_p >= alpha), bool(np.all(p >= alpha)),
                        bool(np.all(np.abs(ree[m + 1:]) < band)), bool(np.all(np.abs(rue) < band)),
                        tuple(exp.input_names))


# ---------------------------------------------------------------------------- plots
def plot_compare(exp: Experiment, comparisons: Comparison | Sequence[Comparison], *,
                 figure: Figure | None = None) -> Figure:
    """Measured outputs of ``exp`` against the model outputs of ``comparisons``, one axes per
    output, drawn into ``figure`` (default a new one).

    The legend gives each model's fit [%] and the mode it was computed in. An output that
    was detrended (named in ``exp.metadata["offsets"]``) is labelled as a deviation from the
    operating point; each is drawn in the unit of :mod:`tlw.plant.axis_labels`.
    """
    comps = [comparisons] if isinstance(comparisons, Comparison) else list(comparisons)
    for c in comps:
        if c.yhat.shape != exp.y.shape:
            raise IdentificationError(f"comparisons: expected yhat of shape {exp.y.shape}, got {c.yhat.shape}")
    fig = Figure(figsize=(8, 2.6 * exp.y.shape[1] + 0.6), layout="constrained") if figure is None else figure
    axes = fig.subplots(exp.y.shape[1], 1, sharex=True, squeeze=False)[:, 0]
    t = exp.time_s
    detrended = exp.metadata.get("offsets", {})
    for i, ax in enumerate(axes):
        name = exp.output_names[i]
        q = quantity(name)
        ax.plot(t, q.drawn(exp.y[:, i]), color="black", lw=1.2, label="measured")
        for c in comps:
            ax.plot(t, q.drawn(c.yhat[:, i]), lw=1.0,
                    label=f"{c.label}: {c.fit_percent[i]:.1f} % ({c.mode})")
        ax.set_ylabel(deviation_label(name, width=32) if name in detrended
                      else axis_label(name, width=32))
        ax.legend(loc="upper right", fontsize="small")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(TIME_LABEL)
    modes = sorted({c.mode for c in comps})
    fig.suptitle(f"{exp.name or 'experiment'}: fit in {', '.join(modes) or 'no mode'}")
    return fig


def plot_residuals(test: ResidualTest, *, figure: Figure | None = None) -> Figure:
    """Residual autocorrelation and input-residual cross-correlations of ``test`` as bars with
    the band, drawn into ``figure`` (default a new one)."""
    n_u = test.cross_correlation.shape[1]
    fig = Figure(figsize=(8, 2.4 * (1 + n_u) + 0.6), layout="constrained") if figure is None else figure
    axes = fig.subplots(1 + n_u, 1, squeeze=False)[:, 0]
    m = test.max_lag
    panels = [(test.lags[m:], test.autocorrelation[m:], "autocorrelation r_ee [-]",
               f"autocorrelation of e; Ljung-Box p = {test.ljung_box_p_value:.3g}"
               f" ({'white' if test.white else 'not white'})")]
    for j in range(n_u):
        panels.append((test.lags, test.cross_correlation[:, j], "cross-correlation r_ue [-]",
                       f"cross-correlation {quantity(test.input_names[j]).name} -> e; p = {test.cross_p_value[j]:.3g}"
                       f" ({'independent' if test.cross_p_value[j] >= 1 - test.confidence else 'dependent'})"))
    for ax, (lag, r, ylabel, title) in zip(axes, panels):
        ax.bar(lag, r, width=0.6, color="tab:blue")
        ax.axhspan(-test.band, test.band, color="tab:orange", alpha=0.25,
                   label=f"{100 * test.confidence:g} % band")
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize="medium")
        ax.legend(loc="upper right", fontsize="small")
        ax.set_xlabel("lag [samples]")
    return fig

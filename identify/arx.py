"""ARX models by linear least squares, order selection and delay estimation.

The ARX model of one output ``y`` and ``n_u`` inputs ``u_j`` is (Ljung 1999, sec. 4.2)

    A(q) y(t) = B_1(q) u_1(t) + ... + B_nu(q) u_nu(t) + e(t)
    A(q)   = 1 + a_1 q^-1 + ... + a_na q^-na
    B_j(q) = b_j1 q^-nk_j + ... + b_j,nb_j q^-(nk_j + nb_j - 1)

(``nb`` counts coefficients and ``nk`` is the delay in samples, as in MATLAB's ``arx``). It is
linear in its parameters, ``y(t) = phi(t)^T theta + e(t)`` with
``phi(t) = [-y(t-1) .. -y(t-na), u_1(t-nk_1) .. , ...]`` and ``theta = [a_1 .. a_na, b ...]``,
and is estimated by least squares through a (blocked) QR factorisation of the column-scaled
regressor matrix. Several experiments are fitted together by stacking their regressor rows: no row
reaches across the boundary between two experiments.

The fitted :class:`~tlw.identify.models.LinearModel` holds the observer canonical form

    x(t+1) = A x(t) + B u(t) + K e(t),   y(t) = C x(t) + D u(t) + e(t)
    A = [[-a_1, 1, 0, ..], [-a_2, 0, 1, ..], .., [-a_n, 0, .., 0]],   C = [1, 0, .., 0],
    K = [-a_1, .., -a_n]^T

whose noise model is ``1 / A(q)``: ``A - K C`` is the shift matrix, so the one-step predictor of
the model is exactly the ARX predictor ``(1 - A(q)) y(t) + B(q) u(t)`` once ``n`` samples have
passed. Signals should be deviations from an operating point: the model has no constant term.

>>> import numpy as np
>>> from tlw.identify.experiment import Experiment
>>> u = np.random.default_rng(0).standard_normal(300)
>>> y = np.zeros(300)
>>> for t in range(2, 300):
...     y[t] = 1.5 * y[t - 1] - 0.7 * y[t - 2] + u[t - 1] + 0.5 * u[t - 2]
>>> est = ARX(2, 2, 1).fit(Experiment.from_arrays(u, y, 0.01))
>>> np.round(est.model_.parameters, 6).tolist()
[-1.5, 0.7, 1.0, 0.5]
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Sequence

import control
import numpy as np
import pandas as pd
import scipy.linalg

from tlw.identify.experiment import (Experiment, IdentificationError, check_same_signals,
                                     integer_setting)
from tlw.identify.models import LinearModel
from tlw.identify.threads import single_blas_thread
from tlw.identify.validation import compare

__all__ = ["ARX", "OrderSelection", "RankDeficientError", "arx_regressors", "select_arx_order"]

_RANK_TOL = 1e-10  # relative singular value below which the regressors count as rank deficient
_BLOCK_ROWS = 4096  # rows per block of the blocked QR (fits in cache; 10x faster than one QR)


class RankDeficientError(IdentificationError):
    """The regressor matrix has (numerically) dependent columns: orders too high for the data."""


# ---------------------------------------------------------------------------- helpers
def _as_experiments(experiments) -> list[Experiment]:
    exps = [experiments] if isinstance(experiments, Experiment) else list(experiments)
    if not exps or not all(isinstance(e, Experiment) for e in exps):
        raise IdentificationError(f"experiments: expected an Experiment or a non-empty list of them, "
                                  f"got {type(experiments).__name__}")
    first = exps[0]
    if first.y.shape[1] != 1:
        raise IdentificationError(f"{first.name or 'experiment'}: expected one output for ARX, "
                                  f"got {first.y.shape[1]} {list(first.output_names)}")
    check_same_signals(exps)
    return exps


_int = integer_setting


def _per_input(name: str, value, n_u: int, lo: int) -> tuple[int, ...]:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return (_int(name, value, lo),) * n_u
    values = tuple(value) if isinstance(value, (tuple, list)) else (value,)
    if len(values) != n_u:
        raise IdentificationError(f"{name}: expected an integer or {n_u} of them (one per input), got {value!r}")
    return tuple(_int(name, v, lo) for v in values)


def _orders(na, nb, nk, n_u: int) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
    na = _int("na", na, 0)
    nb = _per_input("nb", nb, n_u, 0)
    nk = _per_input("nk", nk, n_u, 0)
    if na + sum(nb) == 0:
        raise IdentificationError("na, nb: expected at least one parameter, got na = 0 and nb = 0")
    return na, nb, nk


def _max_lag(na: int, nb: Sequence[int], nk: Sequence[int]) -> int:
    return max([na] + [k + b - 1 for b, k in zip(nb, nk) if b > 0])


def arx_regressors(exp: Experiment, na: int, nb: Sequence[int], nk: Sequence[int], *,
                   start: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Regressor matrix and target of one experiment (no Python loop over samples).

    Parameters
    ----------
    exp : Experiment
        One output, ``n_u`` inputs.
    na : int
        Number of ``a`` coefficients.
    nb, nk : sequence of int
        Coefficients and delay [samples] of each input (``nb_j = 0`` drops input j).
    start : int, optional
        First target sample; default (and minimum) the largest lag.

    Returns
    -------
    phi : ndarray, shape (n - start, na + sum(nb))
        Rows ``[-y(t-1) .. -y(t-na), u_1(t-nk_1) .. u_1(t-nk_1-nb_1+1), ...]``, t = start .. n-1.
    target : ndarray, shape (n - start,)
        ``y(t)``.
    """
    lag = _max_lag(na, nb, nk)
    start = lag if start is None else int(start)
    if start < lag:
        raise IdentificationError(f"start: expected at least the largest lag {lag}, got {start}")
    if exp.n_samples <= start:
        raise IdentificationError(f"{exp.name or 'experiment'}: expected more than {start} samples for "
                                  f"lags up to {start}, got {exp.n_samples}")
    win = start + 1

    def lags(x: np.ndarray) -> np.ndarray:          # (n - start, start + 1): column i = x(t - i)
        return np.lib.stride_tricks.sliding_window_view(x, win)[:, ::-1]

    y_lags = lags(exp.y[:, 0])
    cols = [-y_lags[:, 1:na + 1]]
    for j, (b, k) in enumerate(zip(nb, nk)):
        if b:
            cols.append(lags(exp.u[:, j])[:, k:k + b])
    return np.hstack(cols), np.array(y_lags[:, 0])


def _r_factor(a: np.ndarray) -> np.ndarray:
    """R of a = QR without forming Q, by QR of row blocks then of their stacked R's (TSQR)."""
    rs = [np.linalg.qr(a[i:i + _BLOCK_ROWS], mode="r") for i in range(0, a.shape[0], _BLOCK_ROWS)]
    return rs[0] if len(rs) == 1 else np.linalg.qr(np.vstack(rs), mode="r")


def _solve(phi: np.ndarray, target: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """(theta, unscaled covariance factor M) with cov = sigma^2 M, by QR of scaled columns.

    The target is appended to the scaled regressors, so one R factor of ``[Phi S^-1, y]``
    gives both R and ``Q^T y``; the condition number is that of ``Phi S^-1``, not its square
    as with the normal equations.
    """
    n, d = phi.shape
    scale = np.linalg.norm(phi, axis=0)
    if np.any(scale == 0) and ridge == 0:
        raise IdentificationError(f"regressors: column(s) {np.flatnonzero(scale == 0).tolist()} are all "
                                  f"zero (a signal is not excited); expected non-zero data or ridge > 0")
    scale[scale == 0] = 1.0
    a = np.hstack([phi / scale, target[:, None]])
    if ridge > 0:                                   # penalty ridge * ||theta||^2 on unscaled theta
        a = np.vstack([a, np.hstack([np.diag(math.sqrt(ridge) / scale), np.zeros((d, 1))])])
    r_full = _r_factor(a)
    r, qty = r_full[:d, :d], r_full[:d, d]
    sv = np.linalg.svd(r, compute_uv=False)
    if sv[-1] <= _RANK_TOL * sv[0]:
        raise RankDeficientError(f"regressors: expected full column rank {d}, got condition number "
                                  f"{sv[0] / max(sv[-1], 1e-300):.3g} (input not persistently exciting "
                                  f"or orders too high); use ridge > 0 or lower orders")
    theta_s = scipy.linalg.solve_triangular(r, qty)
    r_inv = scipy.linalg.solve_triangular(r, np.eye(d)) / scale[:, None]   # S^-1 R^-1
    m_inv = r_inv @ r_inv.T                                                # (Phi'Phi + ridge I)^-1
    if ridge > 0:
        m_inv = m_inv @ (phi.T @ phi) @ m_inv                              # sandwich of ridge LS
    return theta_s / scale, m_inv


def _observer_form(a: np.ndarray, b: list[np.ndarray], nk: Sequence[int], n: int):
    """(A, B, C, D, K) of the observer canonical form with n states; b[j] coefficients of input j."""
    n_u = len(b)
    a_full = np.zeros(n)
    a_full[:len(a)] = a
    beta = np.zeros((n + 1, n_u))                   # beta[i, j]: coefficient of q^-i for input j
    for j, (bj, k) in enumerate(zip(b, nk)):
        beta[k:k + len(bj), j] = bj
    amat = np.zeros((n, n))
    amat[:, 0] = -a_full
    amat[np.arange(n - 1), np.arange(1, n)] = 1.0
    bmat = beta[1:] - a_full[:, None] * beta[0][None, :]
    cmat = np.zeros((1, n))
    if n:
        cmat[0, 0] = 1.0
    return amat, bmat, cmat, beta[:1], -a_full[:, None], beta


# ---------------------------------------------------------------------------- estimator
@single_blas_thread()     # small blocked QRs: threads only spin (identify/threads.py)
def _fit(exps: list[Experiment], na, nb, nk, ridge, start=None):
    rows = [arx_regressors(e, na, nb, nk, start=start) for e in exps]
    phi = np.vstack([r[0] for r in rows])
    target = np.concatenate([r[1] for r in rows])
    n, d = phi.shape
    if n <= d:
        raise IdentificationError(f"data: expected more regression rows than the {d} parameters, got {n}")
    theta, m_inv = _solve(phi, target, ridge)
    rss = float(np.sum((target - phi @ theta) ** 2))
    return theta, m_inv, rss, n, d


class ARX:
    """ARX estimator ``A(q) y = B(q) u + e`` (one output, one or more inputs).

    Parameters
    ----------
    na : int
        Number of ``a`` coefficients (poles), >= 0.
    nb : int or tuple of int
        Number of ``b`` coefficients, per input or one for all; 0 drops an input.
    nk : int or tuple of int
        Input delay [samples], per input or one for all; 0 gives direct feedthrough.
    ridge : float
        Tikhonov weight lambda >= 0 on ``||theta||^2`` (0: ordinary least squares).

    Attributes
    ----------
    model_ : LinearModel
        ``kind="arx"``; ``sys`` the discrete observer-form ``StateSpace`` of the module
        docstring (its ``K`` is only valid in these coordinates: ``control.ss`` of a transfer
        function picks other ones, and cannot realise a MISO one without slycot);
        ``K`` the innovations gain of the noise model ``1/A``;
        parameters ``[a_1 .. a_na, b ...]`` with covariance ``sigma^2 (Phi^T Phi)^-1``,
        ``sigma^2 = RSS / (N - d)``, which is also ``noise_variance``.
    tf_ : control.TransferFunction
        ``B(q) / A(q)`` from every input (1 x n_u), discrete with ``dt``: the same system as
        ``model_.sys`` written as polynomials in z.
    loss_ : float
        ``RSS / N``, the mean squared one-step residual over the N regression rows.
    aic_, bic_ : float
        ``N log(RSS/N) + 2 d`` and ``N log(RSS/N) + d log N`` (Ljung 1999, sec. 16.4; Akaike's
        and Rissanen's criteria up to terms that do not depend on the model), d parameters.
    n_rows_ : int
        N, the number of regression rows of all experiments together.
    """

    def __init__(self, na: int, nb: int | Sequence[int], nk: int | Sequence[int] = 1, *,
                 ridge: float = 0.0) -> None:
        self.na = na
        self.nb = nb
        self.nk = nk
        self.ridge = ridge

    def __repr__(self) -> str:
        return f"ARX(na={self.na!r}, nb={self.nb!r}, nk={self.nk!r}, ridge={self.ridge!r})"

    def fit(self, experiments: Experiment | Sequence[Experiment]) -> "ARX":
        """Estimate from ``experiments``, one experiment or several fitted together. Returns
        self."""
        return self._fit(experiments)

    def _fit(self, experiments, start: int | None = None) -> "ARX":
        exps = _as_experiments(experiments)
        first = exps[0]
        n_u = first.u.shape[1]
        na, nb, nk = _orders(self.na, self.nb, self.nk, n_u)
        ridge = float(self.ridge)
        if not (math.isfinite(ridge) and ridge >= 0):
            raise IdentificationError(f"ridge: expected a finite number >= 0, got {self.ridge!r}")
        theta, m_inv, rss, n, d = _fit(exps, na, nb, nk, ridge, start)
        sigma2 = rss / (n - d)
        a = theta[:na]
        b, pos = [], na
        for nbj in nb:
            b.append(theta[pos:pos + nbj])
            pos += nbj
        # at least one state: a static model gets a dummy one (A = 0, B = 0, K = 0)
        n_states = max(1, na, max((k + bj - 1 for bj, k in zip(nb, nk) if bj), default=0))
        amat, bmat, cmat, dmat, kgain, beta = _observer_form(a, b, nk, n_states)
        dt = first.dt_s
        den = np.concatenate([[1.0], np.zeros(n_states)])
        den[1:na + 1] = a
        tf = control.TransferFunction([[beta[:, j].tolist() for j in range(n_u)]],
                                      [[den.tolist()] * n_u], dt)
        sys = control.ss(amat, bmat, cmat, dmat, dt)
        names = [f"a{i}" for i in range(1, na + 1)]
        for j, nbj in enumerate(nb):
            tag = "" if n_u == 1 else f"({first.input_names[j]})"
            names += [f"b{i}{tag}" for i in range(1, nbj + 1)]
        self.model_ = LinearModel(
            kind="arx", sys=sys, dt_s=dt, input_names=first.input_names,
            output_names=first.output_names, K=kgain, parameters=theta,
            parameter_names=tuple(names), covariance=sigma2 * m_inv,
            noise_variance=np.array([sigma2]),
            settings={"na": na, "nb": nb, "nk": nk, "ridge": ridge, "n_rows": n,
                      "n_experiments": len(exps),
                      "experiments": tuple(e.name for e in exps)})
        self.tf_ = tf
        self.n_rows_ = n
        self.loss_ = rss / n
        self.aic_ = n * math.log(rss / n) + 2 * d if rss > 0 else -math.inf
        self.bic_ = n * math.log(rss / n) + d * math.log(n) if rss > 0 else -math.inf
        return self


# ---------------------------------------------------------------------------- structure selection
@dataclass(frozen=True, eq=False)
class OrderSelection:
    """Result of :func:`select_arx_order`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per candidate: na, nb, nk, n_parameters, loss, aic, bic (on the estimation data,
        all over the same regression rows), fit_percent (validation simulation fit [%], NaN
        without validation data).
    estimator : ARX
        The chosen candidate fitted on the estimation data.
    criterion : str
        "aic", "bic" or "fit".
    """

    table: pd.DataFrame
    estimator: ARX
    criterion: str

    @property
    def model(self) -> LinearModel:
        return self.estimator.model_

    @property
    def order(self) -> tuple[int, int, int]:
        return int(self.estimator.na), self.estimator.nb, self.estimator.nk


def _range(name: str, values) -> list[int]:
    vals = [values] if isinstance(values, (int, np.integer)) else list(values)
    if not vals:
        raise IdentificationError(f"{name}: expected at least one value, got {values!r}")
    return [_int(name, v, 0) for v in vals]


def select_arx_order(est, val: Experiment | None = None, *, na_range=range(1, 5),
                     nb_range=range(1, 5), nk_range=(1,), criterion: str = "aic",
                     ridge: float = 0.0) -> OrderSelection:
    """Fit every ARX(na, nb, nk) of a grid and pick one (MATLAB's ``arxstruc`` + ``selstruc``).

    Parameters
    ----------
    est : Experiment or list of Experiment
        Estimation data.
    val : Experiment, optional
        Validation data: each candidate's free-run simulation fit [%] on it (required for
        ``criterion="fit"``).
    na_range, nb_range, nk_range : iterable of int
        Candidate orders; each ``nb``/``nk`` applies to every input.
    criterion : {"aic", "bic", "fit"}
        Smallest AIC, smallest BIC (both on ``est``) or largest validation fit.
    ridge : float
        Passed to every :class:`ARX`.

    Returns
    -------
    OrderSelection
        Table of all candidates and the chosen fitted estimator.

    Notes
    -----
    The information criteria of all candidates are computed over the same regression rows
    (each experiment from the largest lag of the grid on), so that they compare one loss.
    A candidate whose regressors are rank deficient (say, too many poles for noise-free data)
    stays in the table with NaN figures and is never chosen.
    """
    if criterion not in ("aic", "bic", "fit"):
        raise IdentificationError(f"criterion: expected 'aic', 'bic' or 'fit', got {criterion!r}")
    if criterion == "fit" and val is None:
        raise IdentificationError("criterion: 'fit' needs validation data val, got val=None")
    exps = _as_experiments(est)
    grid = list(itertools.product(_range("na_range", na_range), _range("nb_range", nb_range),
                                  _range("nk_range", nk_range)))
    start = max(max(na, nk + nb - 1) for na, nb, nk in grid)
    records = []
    for na, nb, nk in grid:
        if na + nb == 0:
            continue
        row = dict(na=na, nb=nb, nk=nk, n_parameters=na + nb * len(exps[0].input_names),
                   loss=math.nan, aic=math.nan, bic=math.nan, fit_percent=math.nan)
        try:
            cand = ARX(na, nb, nk, ridge=ridge)._fit(exps, start=start)
        except RankDeficientError:      # e.g. too many poles for noise-free data: left as NaN
            records.append(row)
            continue
        row.update(loss=cand.loss_, aic=cand.aic_, bic=cand.bic_)
        if val is not None:
            row["fit_percent"] = float(compare(ARX(na, nb, nk, ridge=ridge).fit(exps).model_,
                                               val).fit_percent[0])
        records.append(row)
    if not records:
        raise IdentificationError("na_range, nb_range: expected a candidate with a parameter, got none")
    table = pd.DataFrame.from_records(records)
    if table["loss"].isna().all():
        raise RankDeficientError("candidates: expected one with full-rank regressors, got none")
    pick = table["fit_percent"].idxmax() if criterion == "fit" else table[criterion].idxmin()
    row = table.loc[pick]
    best = ARX(int(row.na), int(row.nb), int(row.nk), ridge=ridge).fit(exps)
    return OrderSelection(table, best, criterion)



"""Output-error models by simulation-error minimisation (what MATLAB's ``oe`` does).

The output-error model of one input and one output is (Ljung 1999, sec. 4.2)

    y(t) = B(q) / F(q) u(t) + e(t)
    B(q) = b_1 q^-nk + ... + b_nb q^-(nk + nb - 1)
    F(q) = 1 + f_1 q^-1 + ... + f_nf q^-nf

(``nb`` counts coefficients and ``nk`` is the delay in samples, as in MATLAB and in
:class:`~tlw.identify.arx.ARX`). Its one-step predictor is the free-run simulation
``yhat = B/F u``, so the prediction-error estimate minimises the simulation error
``sum (y - yhat)^2``. The problem is nonlinear in ``f``; it is solved by
``scipy.optimize.least_squares`` with the analytic Jacobian of filtered signals (Ljung 1999,
sec. 10.2)

    d yhat / d b_i = q^-(nk+i-1) u / F,     d yhat / d f_i = -q^-i yhat / F,

each column one ``scipy.signal.lfilter`` call. The search starts from least squares (ARX) and
from Steiglitz-McBride iterations (Steiglitz & McBride 1965: ARX on data prefiltered by the
last ``1/F``, consistent for white output noise), with unstable roots of ``F`` reflected into
the unit circle, and, as a guard against local minima, from the latter with its poles pulled
inwards; the best optimum wins. An optimum with poles outside the unit circle is reported
(``stable_`` False and an :class:`IdentificationWarning`).

With ``integrator=True`` one root of ``F`` is fixed at z = 1, ``F(q) = (1 - q^-1) F0(q)``
(a plant that integrates, as a cylinder's stroke does): ``nf`` still counts every pole, the
estimated ``f_i`` are the ``nf - 1`` coefficients of ``F0``, and since ``(1 - q^-1) / F =
1 / F0`` their Jacobian columns are ``-q^-i yhat / F0``. The starts come from the same
estimators applied to the differenced output ``(1 - q^-1) y``. A free ``F`` places the
integrating root where the record's drift puts it, often just outside the unit circle, and
trades it against the gain; fixed, the low-frequency gain is the velocity gain the data
support.

Initial conditions: ``initial="estimate"`` (default) adds, per experiment, the free response
``C(q) / F(q) delta(t)`` with ``deg C = max(nf, nk + nb - 1) - 1``, which spans every initial
state of the filter (it also absorbs a constant output offset when ``F`` has a root at 1);
``initial="zero"`` starts the filter at rest and drops the first ``discard`` samples from the
criterion. Signals should otherwise be deviations from an operating point.

>>> import numpy as np
>>> from scipy.signal import lfilter
>>> from tlw.identify.experiment import Experiment
>>> u = np.random.default_rng(0).standard_normal(400)
>>> y = lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u)
>>> est = OutputError(2, 2, 1).fit(Experiment.from_arrays(u, y, 0.01))
>>> np.round(est.model_.parameters, 6).tolist()
[1.0, 0.5, -1.5, 0.7]
"""

from __future__ import annotations

import math
import warnings
from typing import Sequence

import control
import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from tlw.identify.experiment import (Experiment, IdentificationError, check_same_signals,
                                     integer_setting)
from tlw.identify.models import LinearModel
from tlw.identify.threads import single_blas_thread

__all__ = ["OutputError", "IdentificationWarning", "steiglitz_mcbride", "stabilise"]

_INITIAL = ("estimate", "zero")
_METHODS = ("lm", "trf")
_BLOWUP = 1e8        # a simulated output this many times the data's scale counts as diverged
_SHRINK = (0.8, 0.5)  # pole-radius factors of the extra starts


class IdentificationWarning(UserWarning):
    """An estimate was found but is suspect (unstable optimum, no convergence)."""


# ---------------------------------------------------------------------------- helpers
def siso_experiments(experiments, who: str) -> list[Experiment]:
    if isinstance(experiments, Experiment):
        exps = [experiments]
    elif isinstance(experiments, (list, tuple)):
        exps = list(experiments)
    else:
        exps = None
    if not exps or not all(isinstance(e, Experiment) for e in exps):
        raise IdentificationError(f"experiments: expected an Experiment or a non-empty list of them, "
                                  f"got {type(experiments).__name__}")
    for e in exps:
        if e.u.shape[1] != 1 or e.y.shape[1] != 1:
            raise IdentificationError(f"{e.name or 'experiment'}: expected one input and one output for "
                                      f"{who}, got {e.u.shape[1]} and {e.y.shape[1]}")
    check_same_signals(exps)
    return exps


_int = integer_setting


def lagged_columns(x: np.ndarray, lags: Sequence[int]) -> np.ndarray:
    """(n, len(lags)) matrix whose column j is x delayed by lags[j] samples (zeros before)."""
    out = np.zeros((x.size, len(lags)))
    for j, k in enumerate(lags):
        out[k:, j] = x[:x.size - k] if k else x
    return out


def subspace_denominator(exps, n: int) -> np.ndarray | None:
    """F(q) = 1 + f_1 q^-1 + ... + f_n q^-n from the poles of an order-n N4SID fit (no
    bootstrap), stabilised; None if the fit fails."""
    from tlw.identify.subspace import Subspace
    if n < 1:
        return None
    try:
        model = Subspace(n, bootstrap=None).fit(list(exps)).model_
    except (IdentificationError, np.linalg.LinAlgError, ValueError):
        return None
    poles = np.linalg.eigvals(model.state_space()[0])
    f = np.real(np.poly(poles))[1:]
    return stabilise(f) if np.all(np.isfinite(f)) else None


def stabilise(f: np.ndarray) -> np.ndarray:
    """Coefficients ``f = [f_1 .. f_nf]`` of ``F(q)`` with roots outside the unit circle reflected
    to ``1 / conj(z)`` (same frequency-response magnitude shape, stable)."""
    f = np.asarray(f, float)
    if f.size == 0:
        return f
    z = np.roots(np.concatenate([[1.0], f]))
    out = np.abs(z) > 1.0
    if not out.any():
        return f
    z[out] = 1.0 / np.conj(z[out])
    return np.real(np.poly(z))[1:]


def thin_qr(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thin QR of a tall matrix by classical Gram-Schmidt applied twice ("twice is enough",
    Giraud et al. 2005), a loop over the few columns only. LAPACK's blocked, threaded QR and
    SVD are slower and erratic for these (n, <= 20) matrices on a loaded machine."""
    q = np.array(a, dtype=float, copy=True)
    k = q.shape[1]
    r = np.zeros((k, k))
    for j in range(k):
        v = q[:, j]
        for _ in range(2):
            if j:
                coef = v @ q[:, :j]
                v = v - q[:, :j] @ coef
                r[:j, j] += coef
        norm = float(np.linalg.norm(v))
        r[j, j] = norm
        q[:, j] = v / norm if norm > 0 else 0.0
    return q, r


def _ls(phi: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least squares through the QR of the column-scaled regressors (rank deficiency tolerated)."""
    scale = np.linalg.norm(phi, axis=0)
    scale[scale == 0] = 1.0
    q, r = thin_qr(phi / scale)
    return np.linalg.lstsq(r, q.T @ target, rcond=1e-13)[0] / scale


def _arx_step(pairs, nb: int, nf: int, nk: int) -> tuple[np.ndarray, np.ndarray]:
    """Least squares of F y = B u + const (one constant per experiment) on (u, y) pairs."""
    lag = max(nf, nk + nb - 1)
    rows, targets = [], []
    for j, (u, y) in enumerate(pairs):
        cols = [-lagged_columns(y, range(1, nf + 1)), lagged_columns(u, range(nk, nk + nb))]
        const = np.zeros((y.size, len(pairs)))
        const[:, j] = 1.0
        rows.append(np.hstack(cols + [const])[lag:])
        targets.append(y[lag:])
    theta = _ls(np.vstack(rows), np.concatenate(targets))
    return theta[nf:nf + nb], stabilise(theta[:nf])


def steiglitz_mcbride(experiments, nb: int, nf: int, nk: int = 1, *, n_iterations: int = 20,
                      tol: float = 1e-10) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """ARX and Steiglitz-McBride estimates ``((b, f)_arx, (b, f)_sm)`` of an OE model.

    Each iteration solves ARX least squares (with a constant per experiment) on ``u / F`` and
    ``y / F``, ``F`` from the previous iteration (the first is plain ARX); unstable roots of
    ``F`` are reflected into the unit circle. ``b`` has ``nb``, ``f`` ``nf`` coefficients;
    ``nk`` is the input delay [samples]. ``experiments`` are one or a list (one input, one
    output each); ``n_iterations`` at most, stopping when the coefficients change by less
    than ``tol``.
    """
    exps = siso_experiments(experiments, "Steiglitz-McBride")
    pairs = [(e.u[:, 0], e.y[:, 0]) for e in exps]
    arx = _arx_step(pairs, nb, nf, nk)
    b, f = arx
    for _ in range(n_iterations):
        den = np.concatenate([[1.0], f])
        b_new, f_new = _arx_step([(lfilter([1.0], den, u), lfilter([1.0], den, y)) for u, y in pairs],
                                 nb, nf, nk)
        if not (np.all(np.isfinite(b_new)) and np.all(np.isfinite(f_new))):
            break
        step = np.linalg.norm(np.concatenate([b_new - b, f_new - f]))
        b, f = b_new, f_new
        if step <= tol * (1.0 + np.linalg.norm(np.concatenate([b, f]))):
            break
    return arx, (b, f)


# ---------------------------------------------------------------------------- estimator
class OutputError:
    """Output-error model ``y = B(q)/F(q) u + e`` of one input and one output.

    Parameters
    ----------
    nb : int
        Number of ``b`` coefficients, >= 1.
    nf : int
        Number of ``f`` coefficients (poles), >= 0.
    nk : int
        Input delay [samples], >= 0.
    integrator : bool
        Fix one pole at z = 1 (``nf >= 1``; it counts in ``nf``).
    initial : "estimate" or "zero"
        Initial conditions: estimated per experiment, or zero with the first ``discard``
        samples left out of the criterion.
    discard : int, optional
        Samples dropped with ``initial="zero"``; default ``10 * max(nf, nk + nb - 1)``.
    method : "lm" or "trf"
        ``scipy.optimize.least_squares`` method.
    n_starts : int
        Starting points tried, 1..4: Steiglitz-McBride, ARX, then Steiglitz-McBride with its pole
        radii scaled by 0.8 and 0.5.
    max_iterations : int
        Largest number of residual evaluations per start.
    tolerance : float
        ``ftol = xtol = gtol`` of the optimiser.

    Attributes
    ----------
    model_ : LinearModel
        ``kind="oe"``, ``sys`` a discrete ``control.TransferFunction`` (dt = the data's), ``K``
        None, ``parameters [b_1 .. b_nb, f_1 .. f_nf]`` named ``b1 .. f1 ..`` (with the
        integrator the ``nf - 1`` coefficients of ``F0``), ``covariance``
        ``sigma^2 (J^T J)^-1`` at the optimum (the block of the model parameters, initial
        conditions marginalised), ``noise_variance`` ``sigma^2 = SSE / (N - d)``.
    loss_ : float
        Mean squared simulation error ``SSE / N`` over the N samples in the criterion [y^2].
    aic_, bic_ : float
        ``N ln(loss) + 2 d`` and ``N ln(loss) + d ln N``, d all estimated parameters (with the
        initial conditions).
    fit_percent_ : float
        ``100 (1 - |y - yhat| / |y - mean y|)`` on the estimation data, simulation mode.
    n_iterations_ : int
        Jacobian evaluations of the winning start.
    converged_ : bool
        The optimiser met a tolerance (not the evaluation limit).
    stable_ : bool
        All poles of the estimate inside the unit circle.
    initial_conditions_ : list of ndarray
        Coefficients of ``C(q)`` per experiment (empty with ``initial="zero"``).
    """

    def __init__(self, nb: int, nf: int, nk: int = 1, *, integrator: bool = False, initial: str = "estimate",
                 discard: int | None = None, method: str = "lm", n_starts: int = 3,
                 max_iterations: int = 400, tolerance: float = 1e-10):
        self.nb = nb
        self.nf = nf
        self.nk = nk
        self.integrator = integrator
        self.initial = initial
        self.discard = discard
        self.method = method
        self.n_starts = n_starts
        self.max_iterations = max_iterations
        self.tolerance = tolerance

    # ------------------------------------------------------------------ settings
    def _settings(self):
        nb, nf, nk = _int("nb", self.nb, 1), _int("nf", self.nf, 0), _int("nk", self.nk, 0)
        if not isinstance(self.integrator, (bool, np.bool_)):
            raise IdentificationError(f"integrator: expected True or False, got {self.integrator!r}")
        if self.integrator and nf < 1:
            raise IdentificationError("nf: expected >= 1 with the integrator (it is one of the nf poles), got 0")
        if self.initial not in _INITIAL:
            raise IdentificationError(f"initial: expected one of {list(_INITIAL)}, got {self.initial!r}")
        if self.method not in _METHODS:
            raise IdentificationError(f"method: expected one of {list(_METHODS)}, got {self.method!r}")
        n_starts = _int("n_starts", self.n_starts, 1)
        if n_starts > 2 + len(_SHRINK):
            raise IdentificationError(f"n_starts: expected at most {2 + len(_SHRINK)}, got {n_starts}")
        _int("max_iterations", self.max_iterations, 1)
        tol = float(self.tolerance)
        if not (math.isfinite(tol) and 0 < tol < 1):
            raise IdentificationError(f"tolerance: expected a number in (0, 1), got {self.tolerance!r}")
        lag = max(nf, nk + nb - 1)
        if self.initial == "zero":
            discard = 10 * lag if self.discard is None else _int("discard", self.discard, 0)
        else:
            discard = 0
        return nb, nf, nk, lag, discard, n_starts, tol

    # ------------------------------------------------------------------ model pieces
    def _denominator(self, f_free):
        """F(q) from its free coefficients: ``[1, f]``, times ``1 - q^-1`` with the integrator."""
        den = np.concatenate([[1.0], f_free])
        return np.convolve(den, [1.0, -1.0]) if self._fixed else den

    def _simulate(self, theta, u, c):
        nb, nf, nk = self._orders
        num = np.concatenate([np.zeros(nk), theta[:nb]])
        den = self._denominator(theta[nb:])
        y = lfilter(num, den, u)
        if c.size:
            impulse = np.zeros(u.size)
            impulse[:c.size] = c
            y = y + lfilter([1.0], den, impulse)
        return y, den

    def _unpack(self, x, n_exp):
        d = self._n_model
        cs = np.split(x[d:], n_exp) if self._n_ic else [np.zeros(0)] * n_exp
        return x[:d], cs

    def _residual(self, x):
        theta, cs = self._unpack(x, len(self._data))
        out = []
        for (u, y, scale), c in zip(self._data, cs):
            yhat, _ = self._simulate(theta, u, c)
            r = (y - yhat)[self._discard:]
            if not np.all(np.isfinite(r)) or np.max(np.abs(r)) > _BLOWUP * scale:
                r = np.full(r.size, _BLOWUP * scale)   # diverged: a large, finite, rejected step
            out.append(r)
        return np.concatenate(out)

    def _jacobian(self, x):
        nb, nf, nk = self._orders
        theta, cs = self._unpack(x, len(self._data))
        blocks = []
        n_exp = len(self._data)
        for j, ((u, y, _), c) in enumerate(zip(self._data, cs)):
            yhat, den = self._simulate(theta, u, c)
            free_den = np.concatenate([[1.0], theta[nb:]])          # F0 (F without the integrator)
            cols = [lagged_columns(lfilter([1.0], den, u), range(nk, nk + nb)),
                    -lagged_columns(lfilter([1.0], free_den, yhat), range(1, nf - self._fixed + 1))]
            ic = np.zeros((u.size, self._n_ic * n_exp))
            if self._n_ic:
                impulse = np.zeros(u.size)
                impulse[0] = 1.0
                ic[:, j * self._n_ic:(j + 1) * self._n_ic] = lagged_columns(lfilter([1.0], den, impulse),
                                                                      range(self._n_ic))
            blocks.append(-np.hstack(cols + [ic])[self._discard:])
        return np.vstack(blocks)

    def _initial_conditions(self, theta):
        """Least-squares C(q) of each experiment for the model theta."""
        if not self._n_ic:
            return np.zeros(0)
        cs = []
        for u, y, _ in self._data:
            yhat, den = self._simulate(theta, u, np.zeros(0))
            impulse = np.zeros(u.size)
            impulse[0] = 1.0
            basis = lagged_columns(lfilter([1.0], den, impulse), range(self._n_ic))
            cs.append(_ls(basis, y - yhat))
        return np.concatenate(cs)

    def _b_for(self, f):
        """Least-squares B(q) for the denominator of free coefficients ``f``."""
        nb, _, nk = self._orders
        den = self._denominator(f)
        phi = np.vstack([lagged_columns(lfilter([1.0], den, u), range(nk, nk + nb)) for u, _, _ in self._data])
        return _ls(phi, np.concatenate([y for _, y, _ in self._data]))

    def _starts(self, exps, n_starts):
        nb, nf, nk = self._orders
        n_free = nf - self._fixed
        if self._fixed:     # F0 y_diff = B u, y_diff = (1 - q^-1) y
            exps = [e.replace(y=np.diff(e.y, axis=0, prepend=e.y[:1])) for e in exps]
        arx, sm = steiglitz_mcbride(exps, nb, n_free, nk)
        starts = [sm, arx]
        for rho in _SHRINK:
            f = sm[1] * rho ** np.arange(1, n_free + 1)       # F(q / rho): radii times rho
            starts.append((self._b_for(f), f))
        starts = [np.concatenate(s) for s in starts[:n_starts]]
        # Always also the poles of a subspace fit of order nf (non-iterative, so free of the
        # local minima above): on lightly damped integrating axes the Steiglitz-McBride start
        # can land in a basin without the resonance (measured on sliding records at 300 kg).
        f = subspace_denominator(exps, n_free)
        if f is not None:
            starts.append(np.concatenate([self._b_for(f), f]))
        return starts

    # ------------------------------------------------------------------ fit
    @single_blas_thread()     # tall, thin solves: threads only spin (identify/threads.py)
    def fit(self, experiments) -> "OutputError":
        """Estimate from ``experiments``, one experiment or a list of them (one input, one
        output each)."""
        nb, nf, nk, lag, discard, n_starts, tol = self._settings()
        exps = siso_experiments(experiments, "OutputError")
        self._orders = (nb, nf, nk)
        self._fixed = int(bool(self.integrator))
        self._n_model = nb + nf - self._fixed
        self._n_ic = lag if self.initial == "estimate" else 0
        self._discard = discard
        self._data = [(e.u[:, 0], e.y[:, 0], float(np.max(np.abs(e.y)) + 1e-300)) for e in exps]
        n_used = sum(e.n_samples - discard for e in exps)
        d = self._n_model + self._n_ic * len(exps)
        if any(e.n_samples <= discard + lag for e in exps) or n_used <= d:
            raise IdentificationError(f"data: expected more than {d} samples in the criterion (and more "
                                      f"than {discard + lag} per experiment), got {n_used}")
        try:
            best = None
            for theta0 in self._starts(exps, n_starts):
                x0 = np.concatenate([theta0, self._initial_conditions(theta0)])
                res = least_squares(self._residual, x0, jac=self._jacobian, method=self.method,
                                    x_scale="jac", ftol=tol, xtol=tol, gtol=tol,
                                    max_nfev=int(self.max_iterations))
                if best is None or res.cost < best.cost:
                    best = res
            self._finish(exps, best, n_used, d)
        finally:
            for attr in ("_data", "_orders", "_fixed", "_n_model", "_n_ic", "_discard"):
                delattr(self, attr)
        return self

    def _finish(self, exps, res, n_used, d) -> None:
        nb, nf, nk = self._orders
        x = res.x
        r = self._residual(x)
        jac = self._jacobian(x)
        sse = float(r @ r)
        sigma2 = sse / (n_used - d)
        scale = np.linalg.norm(jac, axis=0)
        scale[scale == 0] = 1.0
        cov = sigma2 * np.linalg.pinv((jac / scale).T @ (jac / scale), rcond=1e-13) / np.outer(scale, scale)
        theta = x[:self._n_model]
        b, f_full = theta[:nb], self._denominator(theta[nb:])[1:]
        length = max(nk + nb, nf + 1)
        num = np.zeros(length)
        num[nk:nk + nb] = b
        den = np.zeros(length)
        den[0] = 1.0
        den[1:nf + 1] = f_full
        dt = exps[0].dt_s
        sys = control.tf(num, den, dt, inputs=list(exps[0].input_names), outputs=list(exps[0].output_names))
        # stable_: the estimated poles (the fixed integrator is not the optimiser's)
        poles = np.roots(np.concatenate([[1.0], theta[nb:]])) if nf > self._fixed else np.zeros(0)
        self.stable_ = bool(np.all(np.abs(poles) < 1.0))
        if not self.stable_:
            warnings.warn(f"OutputError: the optimum has poles outside the unit circle "
                          f"(max |z| = {np.max(np.abs(poles)):.6g}); expected a stable F", IdentificationWarning)
        self.converged_ = bool(res.status > 0)
        if not self.converged_:
            warnings.warn(f"OutputError: no convergence within {self.max_iterations} evaluations",
                          IdentificationWarning)
        self.n_iterations_ = int(res.njev if res.njev is not None else res.nfev)
        self.loss_ = sse / n_used
        self.aic_ = n_used * math.log(self.loss_) + 2 * d if self.loss_ > 0 else -math.inf
        self.bic_ = n_used * math.log(self.loss_) + d * math.log(n_used) if self.loss_ > 0 else -math.inf
        y_all = np.concatenate([y[self._discard:] for _, y, _ in self._data])
        spread = np.linalg.norm(y_all - y_all.mean())
        self.fit_percent_ = 100.0 * (1.0 - math.sqrt(sse) / spread) if spread > 0 else math.nan
        self.initial_conditions_ = list(self._unpack(x, len(exps))[1]) if self._n_ic else []
        names = tuple(f"b{i}" for i in range(1, nb + 1)) + tuple(f"f{i}" for i in range(1, nf - self._fixed + 1))
        m = self._n_model
        self.model_ = LinearModel(
            kind="oe", sys=sys, dt_s=dt, input_names=exps[0].input_names,
            output_names=exps[0].output_names, K=None, parameters=theta, parameter_names=names,
            covariance=cov[:m, :m], noise_variance=np.array([sigma2]),
            settings=dict(nb=nb, nf=nf, nk=nk, integrator=bool(self._fixed), initial=self.initial, discard=self._discard,
                          method=self.method, n_starts=self.n_starts, fit_mode="simulation"))

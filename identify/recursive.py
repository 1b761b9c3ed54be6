"""Recursive least squares with exponential forgetting, and a recursive ARX estimator on it.

The update is the standard one (Ljung, System Identification, 2nd ed., 1999, sec. 11.2,
eqs 11.41-11.44; Astrom & Wittenmark, Adaptive Control, 2nd ed., 1995, sec. 2.2, Thm 2.3)
for the linear regression ``y(t) = phi(t)' theta + e(t)`` with forgetting factor lambda::

    eps(t)   = y(t) - phi(t)' theta(t-1)                     a-priori prediction error
    K(t)     = P(t-1) phi(t) / (lambda + phi(t)' P(t-1) phi(t))
    theta(t) = theta(t-1) + K(t) eps(t)
    P(t)     = (P(t-1) - K(t) phi(t)' P(t-1)) / lambda

With lambda = 1 and ``P(0) = initial_covariance * I`` it is exactly the regularised batch
estimate ``(Phi' Phi + P(0)^-1)^-1 (Phi' Y + P(0)^-1 theta(0))``.

**Wind-up guard: bounded trace.** When the regressor carries no new information (a settled
closed loop: ``phi`` constant or zero) the update divides P by lambda < 1 every sample in the
unexcited directions, so P grows geometrically ("estimator wind-up", Astrom & Wittenmark
sec. 11.2) until the next disturbance makes the estimate jump or P overflows. Here P is
scaled back whenever its trace exceeds ``max_trace`` (default: the trace of P(0)), the
constant-/bounded-trace remedy of Astrom & Wittenmark sec. 11.2 (also Goodwin & Sin, Adaptive
Filtering, Prediction and Control, 1984, sec. 3.7). It was chosen over directional forgetting
because it costs one trace per sample, has one setting with a plain meaning (the largest
total parameter uncertainty the estimator may return to), and keeps P symmetric positive
definite; it does not prevent all loss of information in excited directions while it acts
(the whole of P is scaled), which directional forgetting would. ``max_trace=np.inf`` gives the
textbook update. P is symmetrised after every update (the update is symmetric in exact
arithmetic; round-off is not).

The per-sample work is one compiled (numba) kernel: about 1-3 us a step for na = nb = 2-4 on
a desktop core, so an adaptive controller can call :meth:`RecursiveARX.step` at every sample.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> u = rng.standard_normal(400)
>>> y = np.zeros(400)
>>> for t in range(2, 400):
...     y[t] = 1.5 * y[t - 1] - 0.7 * y[t - 2] + 0.5 * u[t - 1] + 0.25 * u[t - 2]
>>> est = RecursiveARX(2, 2, 1, forgetting=1.0)
>>> for ut, yt in zip(u, y):
...     theta = est.step(ut, yt)
>>> np.round(theta, 3).tolist()
[-1.5, 0.7, 0.5, 0.25]
"""

from __future__ import annotations

import math

import control
import numpy as np
from numba import njit

from tlw.identify.experiment import IdentificationError
from tlw.identify.models import LinearModel

__all__ = ["RecursiveLeastSquares", "RecursiveARX"]


@njit(cache=True)
def _rls_kernel(theta, P, phi, y, lam, max_trace, pphi):
    """One RLS update in place; returns the a-priori and a-posteriori errors (eps, y - phi' theta(t)).

    The a-posteriori error is eps lambda / (lambda + phi' P phi) (Ljung 1999 eq. 11.47)."""
    n = theta.shape[0]
    r = 0.0
    err = y
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += P[i, j] * phi[j]
        pphi[i] = s
        r += phi[i] * s
        err -= phi[i] * theta[i]
    denom = lam + r
    for i in range(n):
        theta[i] += pphi[i] * err / denom
    inv_lam = 1.0 / lam
    trace = 0.0
    for i in range(n):
        for j in range(i, n):
            v = 0.5 * (P[i, j] + P[j, i]) - pphi[i] * pphi[j] / denom
            v *= inv_lam
            P[i, j] = v
            P[j, i] = v
        trace += P[i, i]
    if trace > max_trace:
        scale = max_trace / trace
        for i in range(n):
            for j in range(n):
                P[i, j] *= scale
    return err, err * lam / denom


@njit(cache=True)
def _arx_kernel(theta, P, phi, pphi, y_hist, u_hist, u, y, push_u, nk, lam, max_trace):
    """Record u(t) (if push_u), build phi(t), update with y(t), record y(t).

    y_hist[0] = y(t-1); u_hist[0] = the latest input recorded. With push_u the latest is u(t),
    so u(t-nk-j) = u_hist[nk+j]; without it (input not yet recorded) the latest is u(t-1)."""
    na = y_hist.shape[0]
    nb = theta.shape[0] - na
    if push_u:
        for i in range(u_hist.shape[0] - 1, 0, -1):
            u_hist[i] = u_hist[i - 1]
        if u_hist.shape[0] > 0:
            u_hist[0] = u
        off = nk
    else:
        off = nk - 1
    for i in range(na):
        phi[i] = -y_hist[i]
    for j in range(nb):
        phi[na + j] = u_hist[off + j]
    errs = _rls_kernel(theta, P, phi, y, lam, max_trace, pphi)
    for i in range(na - 1, 0, -1):
        y_hist[i] = y_hist[i - 1]
    if na > 0:
        y_hist[0] = y
    return errs


def _positive_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise IdentificationError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


def _forgetting(value) -> float:
    lam = float(value)
    if not (0.0 < lam <= 1.0):
        raise IdentificationError(f"forgetting: expected a factor in (0, 1], got {value!r}")
    return lam


class RecursiveLeastSquares:
    """Recursive least squares with exponential forgetting and a bounded-trace guard.

    Parameters
    ----------
    n_params : int
        Number of parameters (length of theta and of the regressor).
    forgetting : float
        Forgetting factor lambda in (0, 1]; the data's memory is about 1/(1 - lambda) samples.
    initial_covariance : float or array_like
        P(0): a positive scalar (times the identity), a (n,) diagonal or a (n, n) symmetric
        positive-definite matrix [units of theta^2 per unit of y^2].
    theta0 : array_like, optional
        theta(0), shape (n,); default zeros.
    max_trace : float, optional
        Bound on trace(P) (see the module docstring); default trace(P(0)); ``np.inf`` turns
        the guard off.

    Raises
    ------
    IdentificationError
        A setting out of range. Unlike a batch estimator (validation in ``fit``), an online
        estimator validates here: it holds state from the first sample on.
    """

    def __init__(self, n_params: int, *, forgetting: float = 0.99,
                 initial_covariance: float | np.ndarray = 1e4, theta0=None,
                 max_trace: float | None = None) -> None:
        self.n_params = _positive_int("n_params", n_params, 1)
        self.forgetting = _forgetting(forgetting)
        self.initial_covariance = initial_covariance
        self.theta0 = theta0
        self.max_trace = max_trace
        n = self.n_params
        p0 = np.asarray(initial_covariance, dtype=float)
        if p0.ndim == 0:
            p0 = float(p0) * np.eye(n)
        elif p0.shape == (n,):
            p0 = np.diag(p0)
        if p0.shape != (n, n) or not np.all(np.isfinite(p0)):
            raise IdentificationError(
                f"initial_covariance: expected a scalar, ({n},) or ({n}, {n}) finite array, "
                f"got shape {np.shape(initial_covariance)}")
        if not np.allclose(p0, p0.T) or np.linalg.eigvalsh(0.5 * (p0 + p0.T)).min() <= 0:
            raise IdentificationError("initial_covariance: expected a symmetric positive-definite "
                                      "matrix, got one that is not")
        th = np.zeros(n) if theta0 is None else np.array(theta0, dtype=float).reshape(-1)
        if th.shape != (n,) or not np.all(np.isfinite(th)):
            raise IdentificationError(f"theta0: expected {n} finite values, got shape {np.shape(theta0)}")
        bound = float(np.trace(p0)) if max_trace is None else float(max_trace)
        if not bound > 0:
            raise IdentificationError(f"max_trace: expected a positive bound, got {max_trace!r}")
        self._p0 = 0.5 * (p0 + p0.T)
        self._theta_init = th
        self._bound = bound
        self._pphi = np.empty(n)
        self.reset()

    def reset(self) -> None:
        """Back to theta(0), P(0) (covariance resetting, e.g. after a known plant change)."""
        self._theta = self._theta_init.copy()
        self._P = self._p0.copy()
        self._n_updates = 0
        self._sse = 0.0       # exponentially weighted sum of squared a-posteriori errors
        self._weight = 0.0    # and of the weights

    def _record(self, errs: tuple[float, float]) -> None:
        lam = self.forgetting
        self._sse = lam * self._sse + errs[1] * errs[1]
        self._weight = lam * self._weight + 1.0
        self._n_updates += 1

    def update(self, phi, y: float) -> np.ndarray:
        """One update with regressor ``phi`` (n,) and observation ``y``; returns theta (copy)."""
        phi = np.asarray(phi, dtype=float)
        if phi.shape != (self.n_params,):
            raise IdentificationError(f"phi: expected shape ({self.n_params},), got {phi.shape}")
        y = float(y)
        if not (math.isfinite(y) and np.all(np.isfinite(phi))):
            raise IdentificationError("phi, y: expected finite values, got a NaN or infinity")
        errs = _rls_kernel(self._theta, self._P, phi, y, self.forgetting, self._bound, self._pphi)
        self._record(errs)
        return self._theta.copy()

    @property
    def theta(self) -> np.ndarray:
        """The current estimate theta(t), shape (n,) (a copy)."""
        return self._theta.copy()

    @property
    def covariance(self) -> np.ndarray:
        """The current P(t), shape (n, n) (a copy). The parameter covariance is
        ``noise_variance * P`` for white equation errors."""
        return self._P.copy()

    @property
    def noise_variance(self) -> float:
        """Exponentially weighted mean of the squared a-posteriori residuals
        ``y(t) - phi(t)' theta(t)`` (NaN before the first update). Unlike the a-priori errors
        they are not inflated by the start-up transient."""
        return self._sse / self._weight if self._weight > 0 else math.nan

    @property
    def n_updates(self) -> int:
        """Number of updates since the last reset."""
        return self._n_updates


class RecursiveARX:
    """Recursive ARX estimator ``A(q) y(t) = B(q) u(t - nk) + e(t)`` on :class:`RecursiveLeastSquares`.

    ``A(q) = 1 + a_1 q^-1 + ... + a_na q^-na``, ``B(q) = b_1 + b_2 q^-1 + ... + b_nb q^-(nb-1)``;
    theta = ``[a_1 .. a_na, b_1 .. b_nb]`` and the regressor is
    ``phi(t) = [-y(t-1) .. -y(t-na), u(t-nk) .. u(t-nk-nb+1)]`` (Ljung 1999 eq. 4.12). The
    regressor history starts at zero (the system at rest before the first sample).

    Parameters
    ----------
    na, nb, nk : int
        Orders of A (>= 0) and B (>= 1), input delay in samples (>= 0).
    forgetting, initial_covariance, theta0, max_trace
        As for :class:`RecursiveLeastSquares`.
    """

    def __init__(self, na: int, nb: int, nk: int = 1, *, forgetting: float = 0.99,
                 initial_covariance: float | np.ndarray = 1e4, theta0=None,
                 max_trace: float | None = None) -> None:
        self.na = _positive_int("na", na, 0)
        self.nb = _positive_int("nb", nb, 1)
        self.nk = _positive_int("nk", nk, 0)
        self.forgetting = _forgetting(forgetting)
        self.rls = RecursiveLeastSquares(self.na + self.nb, forgetting=self.forgetting,
                                         initial_covariance=initial_covariance, theta0=theta0,
                                         max_trace=max_trace)
        self._phi = np.empty(self.na + self.nb)
        self.reset()

    def reset(self) -> None:
        """Back to theta(0), P(0) and a zero history."""
        self.rls.reset()
        self._y_hist = np.zeros(self.na)
        self._u_hist = np.zeros(self.nk + self.nb)

    def _update(self, u: float, y: float, push_u: bool) -> np.ndarray:
        y = float(y)
        u = float(u)
        if not (math.isfinite(u) and math.isfinite(y)):
            raise IdentificationError(f"u, y: expected finite samples, got u={u!r}, y={y!r}")
        r = self.rls
        errs = _arx_kernel(r._theta, r._P, self._phi, r._pphi, self._y_hist, self._u_hist,
                          u, y, push_u, self.nk, r.forgetting, r._bound)
        r._record(errs)
        return r._theta.copy()

    def step(self, u: float, y: float) -> np.ndarray:
        """One sample: the input u(t) and output y(t) of the same instant (a row of an
        :class:`~tlw.identify.experiment.Experiment`). Returns theta(t) (a copy).

        For nk >= 1 theta(t) does not depend on u(t); a controller that must choose u(t) from
        theta(t) calls :meth:`observe` with y(t) and then :meth:`record_input` with u(t),
        which gives the same estimates.
        """
        return self._update(u, y, True)

    def observe(self, y: float) -> np.ndarray:
        """Update with y(t) before u(t) is known (needs nk >= 1); returns theta(t)."""
        if self.nk < 1:
            raise IdentificationError(f"observe: needs an input delay nk >= 1, got nk={self.nk}")
        return self._update(0.0, y, False)

    def record_input(self, u: float) -> None:
        """Record the input u(t) chosen after :meth:`observe` (y(t))."""
        u = float(u)
        if not math.isfinite(u):
            raise IdentificationError(f"u: expected a finite sample, got {u!r}")
        self._u_hist[1:] = self._u_hist[:-1]
        self._u_hist[0] = u

    @property
    def theta(self) -> np.ndarray:
        """``[a_1 .. a_na, b_1 .. b_nb]`` (a copy)."""
        return self.rls.theta

    @property
    def covariance(self) -> np.ndarray:
        """P(t) of the underlying RLS (a copy)."""
        return self.rls.covariance

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(f"a{i + 1}" for i in range(self.na)) + tuple(f"b{i + 1}" for i in range(self.nb))

    def model(self, dt_s: float, *, input_name: str = "command_V",
              output_name: str = "stroke_m") -> LinearModel:
        """The current estimate as a :class:`~tlw.identify.models.LinearModel` (kind "arx").

        ``sys`` is the observer-canonical discrete state space of ``B(q) q^-nk / A(q)`` at
        ``dt_s`` [s] of order ``n = max(1, na, nk + nb - 1)``, and ``K = -[a_1 .. a_n]'`` its
        innovations gain, so that the noise model is ``1/A(q)`` and ``predict(exp, 1)`` is the
        ARX predictor. ``covariance`` is ``noise_variance * P``. ``input_name`` and
        ``output_name`` name the model's signals.
        """
        dt_s = float(dt_s)
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise IdentificationError(f"dt_s: expected a positive sample time, got {dt_s!r}")
        theta = self.theta
        a = theta[:self.na]
        b = theta[self.na:]
        n = max(1, self.na, self.nk + self.nb - 1)   # a static model keeps one dummy state
        # z^n A(z^-1) and z^n B(z^-1) z^-nk as coefficient rows of length n + 1.
        den = np.zeros(n + 1)
        den[0] = 1.0
        den[1:self.na + 1] = a
        num = np.zeros(n + 1)
        num[self.nk:self.nk + self.nb] = b
        d = num[0]
        # Strictly proper part (num - d den) / den in observer canonical form.
        beta = num[1:] - d * den[1:]
        A = np.zeros((n, n))
        if n:
            A[:, 0] = -den[1:]
            A[:n - 1, 1:] = np.eye(n - 1)
        B = beta.reshape(n, 1)
        C = np.zeros((1, n))
        if n:
            C[0, 0] = 1.0
        K = -den[1:].reshape(n, 1)
        sys = control.ss(A, B, C, np.array([[d]]), dt_s)
        var = self.rls.noise_variance
        return LinearModel(
            kind="arx", sys=sys, dt_s=dt_s, input_names=(input_name,), output_names=(output_name,),
            K=K, parameters=theta, parameter_names=self.parameter_names,
            covariance=None if not math.isfinite(var) else var * self.covariance,
            noise_variance=None if not math.isfinite(var) else np.array([var]),
            settings={"na": self.na, "nb": self.nb, "nk": self.nk, "forgetting": self.forgetting,
                      "estimator": "recursive least squares", "n_updates": self.rls.n_updates,
                      "max_trace": self.rls._bound})

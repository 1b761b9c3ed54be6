"""Identified linear models, and their three prediction modes.

Every linear estimator (ARX, OE/transfer function, subspace, FRF fit) returns a
:class:`LinearModel`: the python-control system (``sys``: a ``TransferFunction`` or
``StateSpace``, discrete with ``dt`` or continuous), the estimated parameter vector with its
covariance, and the discrete innovations form

    x(t+1) = A x(t) + B u(t) + K e(t),   y(t) = C x(t) + D u(t) + e(t)

which gives all three prediction modes, named explicitly:

- ``simulate(exp)``: free run, from the inputs only (``K`` unused);
- ``predict(exp, 1)``: one step ahead (the Kalman predictor with gain ``K``);
- ``predict(exp, k)``: k steps ahead.

An output-error model has ``K = 0``, so its predictions equal its simulation. Continuous-time
models are used at the experiment's sample time through a zero-order hold. The initial state
is estimated by least squares from the data (as MATLAB's ``compare`` does by default) unless
``x0`` is given.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import control
import numpy as np

from tlw.plant.frozen_mapping import FrozenMapping
from tlw.plant.frozen_systems import read_only_system

from .experiment import Experiment, IdentificationError

__all__ = ["LinearModel", "innovations_from_ss", "zoh_with_delay", "inverse_zoh"]


def _ro(a) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.array(a, dtype=float)
    arr.flags.writeable = False
    return arr


def zoh_with_delay(sys: control.StateSpace, dt_s: float, delay_s: float) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of ``sys``, a continuous SISO system with the input delay ``delay_s`` [s],
    sampled at ``dt_s`` [s] through a ZOH:
    exact for any delay, fractional parts included (Astrom & Wittenmark, Computer-Controlled
    Systems, 3rd ed., 1997, sec. 2.3): with delay = (d + e) T, 0 <= e < 1,

        x(k+1) = Phi x(k) + Gamma_0 u(k-d) + Gamma_1 u(k-d-1),
        Gamma_0 = int_0^{(1-e)T} e^{As} ds B,  Gamma_1 = e^{A(1-e)T} int_0^{eT} e^{As} ds B,

    and the last d + 1 inputs become states (oldest last)."""
    from scipy.linalg import expm
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    n = a.shape[0]

    def gamma(t):
        big = np.zeros((n + 1, n + 1))
        big[:n, :n], big[:n, n:] = a * t, b * t
        e = expm(big)
        return e[:n, :n], e[:n, n:]

    ratio = delay_s / dt_s
    d_int = int(np.floor(ratio + 1e-9))
    eps = ratio - d_int
    phi, g = gamma(dt_s)
    if eps > 1e-9:
        phi_a, g0 = gamma((1.0 - eps) * dt_s)
        g1 = phi_a @ gamma(eps * dt_s)[1]
    else:
        g0, g1 = g, np.zeros_like(g)
    m = d_int + 1                                 # stored inputs u(k-1) .. u(k-d-1)
    A = np.zeros((n + m, n + m))
    B = np.zeros((n + m, 1))
    A[:n, :n] = phi
    # u(k-d) is the input itself when d = 0, else the stored u(k-d) (state n + d - 1).
    if d_int == 0:
        B[:n] = g0
    else:
        A[:n, n + d_int - 1:n + d_int] = g0
    A[:n, n + d_int:n + d_int + 1] = g1
    B[n, 0] = 1.0
    for i in range(1, m):
        A[n + i, n + i - 1] = 1.0
    C = np.hstack([c, np.zeros((c.shape[0], m))])
    # A feedthrough acts after the delay: only without one does it stay a feedthrough.
    D = d if ratio <= 1e-9 else np.zeros_like(d)
    return A, B, C, D


def inverse_zoh(a_d, b_d, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(A_c, B_c) whose ZOH sampling at ``ts`` [s] is (``a_d``, ``b_d``): logm of the augmented
    matrix [[A_d, B_d], [0, I]] is T [[A_c, B_c], [0, 0]] (no inversion of A_d - I, so an
    integrator near z = 1 is fine; a real eigenvalue <= 0 has no continuous equivalent)."""
    from scipy.linalg import logm
    ad, bd = np.asarray(a_d, float), np.asarray(b_d, float)
    n, m = bd.shape
    eig = np.linalg.eigvals(ad)
    if np.any((np.abs(eig.imag) < 1e-12) & (eig.real <= 0)):
        raise IdentificationError("model has a real eigenvalue <= 0 at its sample time: it has no "
                                  "continuous ZOH equivalent")
    big = np.block([[ad, bd], [np.zeros((m, n)), np.eye(m)]])
    log = np.real(logm(big)) / ts
    return log[:n, :n], log[:n, n:]


def innovations_from_ss(sys: control.StateSpace, dt_s: float, delay_s: float = 0.0) -> tuple[np.ndarray, ...]:
    """(A, B, C, D) of the system ``sys`` at the sample time ``dt_s`` (ZOH if it is continuous,
    with its input delay ``delay_s`` [s])."""
    if sys.dt is None or sys.dt == 0:
        if delay_s > 0:
            return zoh_with_delay(sys, dt_s, delay_s)
        sys = control.c2d(sys, dt_s, method="zoh")
    elif not np.isclose(sys.dt, dt_s, rtol=1e-9):
        raise IdentificationError(f"model sample time {sys.dt} s differs from the data's {dt_s} s")
    return np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D)


@dataclass(frozen=True, eq=False)
class LinearModel:
    """An identified linear model. See the module docstring for the prediction modes.

    Attributes
    ----------
    kind : "arx", "oe", "tf", "ss" or "frf" (the estimator that made it)
    sys : python-control ``TransferFunction`` or ``StateSpace`` from u to y
    dt_s : sample time the innovations form is built for [s]
    K : (n_x, n_y) innovations gain of the discrete form, or None for output error (K = 0)
    parameters, parameter_names, covariance : the estimate and its covariance (None if the
        estimator gives none)
    noise_variance : (n_y,) variance of the innovations e
    input_names, output_names : the signals, with units in their names
    settings : orders, delays and the estimator's options
    """

    kind: str
    sys: Any
    dt_s: float
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    K: np.ndarray | None = None
    parameters: np.ndarray | None = None
    parameter_names: tuple[str, ...] = ()
    covariance: np.ndarray | None = None
    noise_variance: np.ndarray | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("K", "parameters", "covariance", "noise_variance"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        object.__setattr__(self, "settings", FrozenMapping(dict(self.settings)))
        object.__setattr__(self, "sys", read_only_system(self.sys))
        object.__setattr__(self, "input_names", tuple(self.input_names))
        object.__setattr__(self, "output_names", tuple(self.output_names))

    # ------------------------------------------------------------------ forms
    @property
    def is_continuous(self) -> bool:
        return self.sys.dt is None or self.sys.dt == 0

    @property
    def input_delay_s(self) -> float:
        """The input delay of a continuous model [s] (``sys`` is the system without it; a
        discrete model's delay is in its polynomials, e.g. ARX's nk)."""
        return float(self.settings.get("input_delay_s", 0.0) or 0.0) if self.is_continuous else 0.0

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D, K) of the discrete innovations form at ``dt_s`` (a continuous model's
        input delay included as states, :func:`zoh_with_delay`)."""
        a, b, c, d = innovations_from_ss(control.ss(self.sys), self.dt_s, self.input_delay_s)
        if self.K is not None and np.asarray(self.K).shape[0] != a.shape[0]:
            raise IdentificationError("K: the innovations gain does not match the delayed model's states")
        k = np.zeros((a.shape[0], c.shape[0])) if self.K is None else np.asarray(self.K)
        return a, b, c, d, k

    @property
    def parameter_std(self) -> np.ndarray | None:
        """Standard errors of the parameters (square roots of the covariance's diagonal)."""
        return None if self.covariance is None else np.sqrt(np.clip(np.diag(self.covariance), 0, None))

    # ------------------------------------------------------------------ prediction modes
    def _check(self, exp: Experiment) -> None:
        if exp.u.shape[1] != len(self.input_names) or exp.y.shape[1] != len(self.output_names):
            raise IdentificationError(
                f"{exp.name or 'experiment'}: expected {len(self.input_names)} input(s) and "
                f"{len(self.output_names)} output(s), got {exp.u.shape[1]} and {exp.y.shape[1]}")
        if not np.isclose(exp.dt_s, self.dt_s, rtol=1e-9):
            raise IdentificationError(f"{exp.name or 'experiment'}: sample time {exp.dt_s} s, model's {self.dt_s} s")

    def _predictor_states(self, exp: Experiment, x0: np.ndarray, gain: np.ndarray) -> np.ndarray:
        a, b, c, d, _ = self.state_space()
        n = exp.n_samples
        xs = np.empty((n, a.shape[0]))
        x = np.array(x0, dtype=float)
        u, y = exp.u, exp.y
        for t in range(n):
            xs[t] = x
            e = y[t] - c @ x - d @ u[t]
            x = a @ x + b @ u[t] + gain @ e
        return xs

    def initial_state(self, exp: Experiment, horizon: int | None = None) -> np.ndarray:
        """Least-squares initial state of the free run (``horizon=None``) or of the predictor
        over the data of ``exp``."""
        a, b, c, d, k = self.state_space()
        nx = a.shape[0]
        if nx == 0:
            return np.zeros(0)
        gain = np.zeros_like(k) if horizon is None else k
        zero = self._predictor_states(exp, np.zeros(nx), gain)
        y0 = zero @ c.T + exp.u @ d.T
        # Response to a unit initial state, column by column.
        a_cl = a - gain @ c
        m = min(exp.n_samples, 2000)
        obs = np.empty((m * c.shape[0], nx))
        x = np.eye(nx)
        for t in range(m):
            obs[t * c.shape[0]:(t + 1) * c.shape[0]] = c @ x
            x = a_cl @ x
        resid = (exp.y[:m] - y0[:m]).reshape(-1)
        return np.linalg.lstsq(obs, resid, rcond=None)[0]

    def simulate(self, exp: Experiment, x0: np.ndarray | None = None) -> np.ndarray:
        """Free-run output (n, n_y) from the inputs of ``exp``, from the state ``x0`` (default:
        :meth:`initial_state`)."""
        self._check(exp)
        a, b, c, d, k = self.state_space()
        x0 = self.initial_state(exp) if x0 is None else np.asarray(x0, float)
        xs = self._predictor_states(exp, x0, np.zeros_like(k))
        return xs @ c.T + exp.u @ d.T

    def predict(self, exp: Experiment, horizon: int, x0: np.ndarray | None = None) -> np.ndarray:
        """``horizon``-step-ahead prediction (n, n_y): y(t) predicted from the data up to
        t - horizon, on the data of ``exp``, the predictor starting from ``x0`` (default:
        fitted). Samples before the horizon are filled by the predictor's own start."""
        self._check(exp)
        if int(horizon) != horizon or horizon < 1:
            raise IdentificationError(f"horizon: expected an integer >= 1, got {horizon}")
        horizon = int(horizon)
        a, b, c, d, k = self.state_space()
        x0 = self.initial_state(exp, horizon=1) if x0 is None else np.asarray(x0, float)
        xs = self._predictor_states(exp, x0, k)          # x(t | t-1)
        if horizon > 1:
            n = exp.n_samples
            x = xs.copy()                                 # x(t | t-1) -> x(t + m | t-1)
            start = np.arange(n)
            for m in range(horizon - 1):
                idx = np.minimum(start + m, n - 1)
                x = x @ a.T + exp.u[idx] @ b.T
            shifted = np.empty_like(xs)
            shifted[horizon - 1:] = x[:n - horizon + 1]   # x(t | t - horizon)
            shifted[:horizon - 1] = xs[:horizon - 1]
            xs = shifted
        return xs @ c.T + exp.u @ d.T

"""Continuous-time transfer functions from sampled data (what MATLAB's ``tfest`` does).

The model of one input and one output, its input held over each sample interval (ZOH), is

    G(s) = B(s) / (s^r A(s)) e^(-s tau)
    B(s) = b_0 s^m + b_1 s^(m-1) + ... + b_m,      A(s) = s^n + a_1 s^(n-1) + ... + a_n

with ``n = n_poles`` estimated poles, ``m = n_zeros``, ``tau = input_delay_s`` (fixed, not
estimated) and ``r = 1`` if ``integrator=True``, a pole fixed at s = 0 (the stroke of a
valve-controlled cylinder integrates the flow). The model must be strictly proper,
``m < n + r``.

Two stages:

1. SRIVC, simplified refined instrumental variables for continuous-time models (Young &
   Jakeman 1980; Garnier, Wang & Young, "Direct identification of continuous-time models
   from sampled data", in *Identification of Continuous-time Models from Sampled Data*,
   Springer 2008, sec. 4.3). With the last estimate ``A_k, B_k``, the equation
   ``A(s) s^r y = B(s) u`` is prefiltered by ``1 / (s^r A_k)`` -- the time derivatives
   ``s^i / A_k y`` of the sampled output through a first-order hold, those of the input
   exactly through its ZOH -- and solved by instrumental variables whose instruments are
   the same derivatives of the auxiliary model output ``B_k / (s^r A_k) u``. It starts from
   the poles of a discrete Steiglitz-McBride fit mapped by ``s = ln(z) / dt``.
2. Refinement (``refine=True``): the simulation error ``y - yhat`` is minimised by
   ``scipy.optimize.least_squares`` over ``(b, a)``; at each evaluation the model is
   discretised exactly for the ZOH input (matrix exponential, fractional delays included)
   and simulated with ``lfilter``. The initial conditions of each experiment are
   eliminated by linear least squares at each evaluation (variable projection, Golub &
   Pereyra 1973): the free responses ``q^-j delta / F(q)`` of the discrete model span every
   initial state, a constant offset included when r = 1.

The covariance is ``sigma^2 (J^T J)^-1`` with ``J`` the central-difference Jacobian of the
projected simulation error at the estimate.

``model_.sys`` carries no delay (python-control transfer functions have none): it is kept
in ``model_.settings["input_delay_s"]`` and :meth:`LinearModel.simulate` does not apply it.

>>> import control, numpy as np
>>> from tlw.identify.experiment import Experiment
>>> u = np.sign(np.sin(np.arange(3000) * 0.013))              # a square wave, 1 kHz
>>> g = control.c2d(control.tf([2.0 * 400], [1, 12, 400]), 1e-3, "zoh")
>>> y = control.forced_response(g, U=u).outputs
>>> est = TransferFunctionEstimator(2, 0).fit(Experiment.from_arrays(u, y, 1e-3))
>>> np.round(est.model_.parameters, 4).tolist()
[800.0, 12.0, 400.0]
"""

from __future__ import annotations

import math
import warnings

import control
import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter, tf2ss

from tlw.identify.experiment import IdentificationError, integer_setting
from tlw.identify.models import LinearModel
from tlw.identify.oe import (IdentificationWarning, lagged_columns, siso_experiments, steiglitz_mcbride,
                             subspace_denominator, thin_qr)

__all__ = ["TransferFunctionEstimator", "zoh_filter"]

_METHODS = ("lm", "trf")
_BLOWUP = 1e8          # a simulated output this many times the data's scale counts as diverged
_FD_STEP = 1e-6        # relative central-difference step of the Jacobian
_SRIVC_TOL = 1e-7      # SRIVC stops at this relative change (its iterates wander at ~1e-8)


# ---------------------------------------------------------------------------- discretisation
def _expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of an 18-term Taylor series (relative error
    ~1e-16 for the scaled norm <= 0.5; several times faster than scipy's Pade for the small
    matrices of one sample interval, which dominates the refinement's cost)."""
    norm = np.linalg.norm(m, 1)
    if not np.isfinite(norm):
        raise np.linalg.LinAlgError("matrix exponential of a non-finite matrix")
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = m / 2.0 ** squarings
    term = np.eye(m.shape[0])
    out = term.copy()
    for k in range(1, 19):
        term = term @ x / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def _gamma(a: np.ndarray, b: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """exp(A t) and int_0^t exp(A s) ds B, from one block matrix exponential."""
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * t
    m[:n, n] = b * t
    e = _expm(m)
    return e[:n, :n], e[:n, n]


def zoh_filter(num, den, dt_s: float, delay_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``lfilter`` coefficients (in powers of q^-1) of ``num(s)/den(s) e^(-s delay)`` for an
    input held over each sample (exact for ZOH inputs, fractional delays included).

    Parameters
    ----------
    num, den : array_like
        Polynomials in s, highest power first; strictly proper.
    dt_s : float
        Sample time [s].
    delay_s : float
        Input delay [s], >= 0.

    Returns
    -------
    b, a : ndarray
        ``y = lfilter(b, a, u)`` for the samples ``y(k dt)``.
    """
    num = np.trim_zeros(np.atleast_1d(np.asarray(num, float)), "f")
    den = np.atleast_1d(np.asarray(den, float))
    n = den.size - 1
    if num.size == 0:
        return np.zeros(1), np.ones(1)
    if num.size > n:
        raise IdentificationError(f"zoh_filter: expected a strictly proper system, got numerator "
                                  f"degree {num.size - 1} and denominator degree {n}")
    a, b, c, _ = tf2ss(num, den)
    b, c = b[:, 0], c[0]
    ratio = delay_s / dt_s
    d_int = int(math.floor(ratio + 1e-9))
    eps = ratio - d_int
    phi, g = _gamma(a, b, dt_s)
    if eps > 1e-9:
        phi_a, g0 = _gamma(a, b, (1.0 - eps) * dt_s)
        g1 = phi_a @ _gamma(a, b, eps * dt_s)[1]
    else:
        g0, g1 = g, np.zeros(n)
    n0 = _markov_numerator(phi, g0, c, 0.0)
    n1 = _markov_numerator(phi, g1, c, 0.0)
    bq = np.zeros(d_int + n + 2)
    bq[d_int:d_int + n + 1] += n0
    bq[d_int + 1:d_int + n + 2] += n1
    return bq, np.real(np.poly(np.linalg.eigvals(phi)))


def _markov_numerator(phi, g, c, d) -> np.ndarray:
    """Numerator (in q^-1) over det(I - Phi q^-1) of C (zI - Phi)^-1 g + d, from the Markov
    parameters h_0 = d, h_k = C Phi^(k-1) g: num = (den * h) truncated to n + 1 terms."""
    n = phi.shape[0]
    aq = np.real(np.poly(np.linalg.eigvals(phi)))
    h = np.zeros(n + 1)
    h[0] = d
    x = np.array(g, float)
    for k in range(1, n + 1):
        h[k] = c @ x
        x = phi @ x
    return np.convolve(aq, h)[:n + 1]


def _foh_filter(num, den, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``lfilter`` coefficients of num/den (proper) through a first-order hold, for sampled
    outputs, which are not held (Franklin, Powell & Workman, *Digital Control of Dynamic
    Systems*, 3rd ed., sec. 6.3.2; the formulas of ``scipy.signal.cont2discrete``)."""
    a, b, c, d = tf2ss(np.asarray(num, float), np.asarray(den, float))
    n = a.shape[0]
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = a * dt_s
    m[:n, n] = b[:, 0] * dt_s
    m[n, n + 1] = 1.0
    e = _expm(m)
    phi, g1, g2 = e[:n, :n], e[:n, n], e[:n, n + 1]
    bd = g1 - g2 + phi @ g2
    dd = float(d[0, 0] + c[0] @ g2)
    return _markov_numerator(phi, bd, c[0], dd), np.real(np.poly(np.linalg.eigvals(phi)))


def _power(i: int) -> np.ndarray:
    """The polynomial s^i."""
    p = np.zeros(i + 1)
    p[0] = 1.0
    return p


def _stable_continuous(a: np.ndarray, floor: float) -> np.ndarray:
    """Coefficients [a_1 .. a_n] with roots in the right half-plane mirrored to the left (real
    parts at most -floor)."""
    if a.size == 0:
        return a
    s = np.roots(np.concatenate([[1.0], a]))
    bad = s.real > -floor
    if not bad.any():
        return a
    s[bad] = -np.maximum(np.abs(s[bad].real), floor) + 1j * s[bad].imag
    return np.real(np.poly(s))[1:]


# ---------------------------------------------------------------------------- SRIVC
def _srivc(pairs, dt, n, m, r, delay, a0, max_iterations, tol):
    """SRIVC estimate (b [m+1], a [n], iterations) from (u, y - y[0]) pairs."""
    a = a0.copy()
    b = None
    s_r = _power(r)
    theta = None
    floor = 1e-6 / dt
    for it in range(1, max_iterations + 1):
        big_a = np.concatenate([[1.0], a])
        den_u = np.polymul(s_r, big_a)
        yfilt = [_foh_filter(_power(i), big_a, dt) for i in range(n)]
        ufilt = [zoh_filter(_power(j), den_u, dt, delay) for j in range(m + 1)]
        xfilt = None if b is None else \
            [zoh_filter(np.polymul(_power(i), b), np.polymul(den_u, big_a), dt, delay) for i in range(n)]
        p = n + m + 1
        zphi, zy, norms_phi, norms_z = np.zeros((p, p)), np.zeros(p), np.zeros(p), np.zeros(p)
        for u, y in pairs:
            yf = [lfilter(fb, fa, y) for fb, fa in yfilt]                 # s^i / A y, i < n
            target = y - sum(a[j - 1] * yf[n - j] for j in range(1, n + 1))   # s^n / A y
            uf = [lfilter(fb, fa, u) for fb, fa in ufilt]
            phi = np.column_stack([-yf[n - j] for j in range(1, n + 1)] + [uf[m - j] for j in range(m + 1)])
            if xfilt is None:
                zeta = phi
            else:
                xf = [lfilter(fb, fa, u) for fb, fa in xfilt]
                zeta = np.column_stack([-xf[n - j] for j in range(1, n + 1)] + [uf[m - j] for j in range(m + 1)])
            zphi += zeta.T @ phi
            zy += zeta.T @ target
            norms_phi += np.sum(phi ** 2, axis=0)
            norms_z += np.sum(zeta ** 2, axis=0)
        sp = np.sqrt(norms_phi)
        sz = np.sqrt(norms_z)
        sp[sp == 0] = 1.0
        sz[sz == 0] = 1.0
        scaled = np.linalg.lstsq(zphi / np.outer(sz, sp), zy / sz, rcond=None)[0] / sp
        a_new = _stable_continuous(scaled[:n], floor)
        new = np.concatenate([a_new, scaled[n:]])
        if not np.all(np.isfinite(new)):
            break
        step = math.inf if theta is None else np.linalg.norm(new - theta) / (np.linalg.norm(new) + 1e-300)
        theta = new
        a, b = theta[:n], theta[n:]
        if n == 0 or step < tol:
            break
    return b, a, it


def _continuous_start(exps, n, m, r, delay, dt, source="steiglitz-mcbride"):
    """A(s) from the poles of a discrete fit, s = ln(z) / dt (the pole nearest z = 1 dropped
    when the integrator is fixed): a Steiglitz-McBride fit, or (``source="subspace"``) an
    N4SID fit, whose start is free of the former's local minima. None if the source fails."""
    n_total = n + r
    t_total = max(e.n_samples for e in exps) * dt
    floor = 0.1 / t_total
    fallback = np.real(np.poly(np.full(n, -0.05 / dt)))[1:]
    if n == 0:
        return np.zeros(0)
    nk = 1 + int(math.floor(delay / dt + 1e-9))
    if source == "subspace":
        f = subspace_denominator(exps, n_total)
        if f is None:
            return None
    else:
        try:
            _, (_, f) = steiglitz_mcbride(exps, n_total + 1, n_total, nk)
        except (np.linalg.LinAlgError, ValueError):
            return fallback
    z = np.roots(np.concatenate([[1.0], f]))
    if r:
        real = np.flatnonzero(np.abs(z.imag) < 1e-9)
        if real.size == 0:
            return fallback
        z = np.delete(z, real[np.argmin(np.abs(z[real] - 1.0))])
    s = np.where((np.abs(z.imag) < 1e-12) & (z.real < 0), np.log(np.abs(z) + 1e-300) + 0j, np.log(z + 0j)) / dt
    s = -np.maximum(np.abs(s.real), floor) + 1j * s.imag
    a0 = np.real(np.poly(s))[1:]
    return a0 if np.all(np.isfinite(a0)) else fallback


# ---------------------------------------------------------------------------- estimator
class TransferFunctionEstimator:
    """Continuous-time transfer function ``B(s) / (s^r A(s)) e^(-s tau)`` from sampled data.

    Parameters
    ----------
    n_poles : int
        Estimated poles n (the degree of A), >= 0; the fixed integrator comes on top.
    n_zeros : int
        Zeros m (the degree of B), 0 <= m < n + r.
    input_delay_s : float
        Known input delay tau [s], >= 0 (any value, not only whole samples).
    integrator : bool
        Fix a pole at s = 0 (r = 1).
    refine : bool
        Refine the SRIVC estimate by simulation-error least squares.
    method : "trf" or "lm"
        ``scipy.optimize.least_squares`` method of the refinement.
    max_iterations : int
        Largest number of SRIVC iterations, and of refinement Jacobian evaluations.
    tolerance : float
        ``ftol = xtol = gtol`` of the refinement; SRIVC stops at a relative change below
        ``max(tolerance, 1e-7)``.

    Attributes
    ----------
    model_ : LinearModel
        ``kind="tf"``, ``sys`` a continuous ``control.TransferFunction``, ``dt_s`` the data's,
        ``K`` None, ``parameters [b_0 .. b_m, a_1 .. a_n]`` named ``b0 .. a1 ..``,
        ``covariance``, ``noise_variance`` ``SSE / (N - d)`` (d with the initial conditions).
    fit_percent_ : float
        ``100 (1 - |y - yhat| / |y - mean y|)`` on the estimation data, simulation mode
        (initial conditions estimated).
    loss_ : float
        Mean squared simulation error [y^2].
    srivc_parameters_ : ndarray
        The SRIVC estimate, same layout as ``model_.parameters``.
    srivc_iterations_, n_iterations_ : int
        SRIVC iterations; Jacobian evaluations of the refinement (0 without).
    converged_ : bool
        The refinement met a tolerance (True without refinement).
    stable_ : bool
        All roots of A in the open left half-plane.
    """

    def __init__(self, n_poles: int, n_zeros: int, *, input_delay_s: float = 0.0,
                 integrator: bool = False, refine: bool = True, method: str = "trf",
                 max_iterations: int = 100, tolerance: float = 1e-10):
        self.n_poles = n_poles
        self.n_zeros = n_zeros
        self.input_delay_s = input_delay_s
        self.integrator = integrator
        self.refine = refine
        self.method = method
        self.max_iterations = max_iterations
        self.tolerance = tolerance

    def _settings(self):
        n, m = integer_setting("n_poles", self.n_poles, 0), integer_setting("n_zeros", self.n_zeros, 0)
        if not isinstance(self.integrator, (bool, np.bool_)):
            raise IdentificationError(f"integrator: expected True or False, got {self.integrator!r}")
        r = int(bool(self.integrator))
        if n + r == 0 or m >= n + r:
            raise IdentificationError(f"n_zeros: expected 0 <= n_zeros < n_poles + integrator = {n + r} "
                                      f"(strictly proper, at least one pole), got {m}")
        delay = float(self.input_delay_s)
        if not (math.isfinite(delay) and delay >= 0):
            raise IdentificationError(f"input_delay_s: expected a delay >= 0 s, got {self.input_delay_s!r}")
        if self.method not in _METHODS:
            raise IdentificationError(f"method: expected one of {list(_METHODS)}, got {self.method!r}")
        iters = integer_setting("max_iterations", self.max_iterations, 1)
        tol = float(self.tolerance)
        if not (math.isfinite(tol) and 0 < tol < 1):
            raise IdentificationError(f"tolerance: expected a number in (0, 1), got {self.tolerance!r}")
        return n, m, r, delay, iters, tol

    # ------------------------------------------------------------------ simulation error
    def _residual(self, z):
        theta = z * self._scale
        n, m, r = self._orders
        den = np.polymul(_power(r), np.concatenate([[1.0], theta[m + 1:]]))
        try:
            bq, aq = zoh_filter(theta[:m + 1], den, self._dt, self._delay)
        except (np.linalg.LinAlgError, ValueError):
            return np.concatenate([np.full(y.size, _BLOWUP * s) for _, y, s in self._data])
        n_ic = max(bq.size, aq.size) - 1
        impulse = np.zeros(self._n_max)
        impulse[0] = 1.0
        h = lfilter([1.0], aq, impulse)
        out = []
        for u, y, scale in self._data:
            e = y - lfilter(bq, aq, u)
            basis = lagged_columns(h[:y.size], range(n_ic))
            if np.all(np.isfinite(e)) and np.all(np.isfinite(basis)):
                q, rr = thin_qr(basis)
                q = q[:, np.abs(np.diag(rr)) > 1e-12 * np.abs(np.diag(rr)).max()]
                e = e - q @ (q.T @ e)
            if not np.all(np.isfinite(e)) or np.max(np.abs(e)) > _BLOWUP * scale:
                e = np.full(y.size, _BLOWUP * scale)
            out.append(e)
        return np.concatenate(out)

    def _jacobian(self, z):
        cols = []
        for i in range(z.size):
            step = _FD_STEP * max(1.0, abs(z[i]))
            zp, zm = z.copy(), z.copy()
            zp[i] += step
            zm[i] -= step
            cols.append((self._residual(zp) - self._residual(zm)) / (2 * step))
        return np.column_stack(cols)

    # ------------------------------------------------------------------ fit
    def fit(self, experiments) -> "TransferFunctionEstimator":
        """Estimate from ``experiments``, one experiment or a list of them (one input, one
        output each)."""
        n, m, r, delay, iters, tol = self._settings()
        exps = siso_experiments(experiments, "TransferFunctionEstimator")
        dt = exps[0].dt_s
        n_total_samples = sum(e.n_samples for e in exps)
        p = n + m + 1
        n_ic = int(math.floor(delay / dt + 1e-9)) + n + r + 1
        d = p + n_ic * len(exps)
        if n_total_samples <= d + 1:
            raise IdentificationError(f"data: expected more than {d + 1} samples for {p} parameters and "
                                      f"the initial conditions, got {n_total_samples}")
        pairs = [(e.u[:, 0], e.y[:, 0] - e.y[0, 0]) for e in exps]
        self._orders, self._dt, self._delay = (n, m, r), dt, delay
        self._data = [(e.u[:, 0], e.y[:, 0], float(np.max(np.abs(e.y)) + 1e-300)) for e in exps]
        self._n_max = max(e.n_samples for e in exps)
        # Two starts (Steiglitz-McBride poles, subspace poles), each refined; the lower
        # simulation error wins.
        best = None
        for source in ("steiglitz-mcbride", "subspace"):
            a0 = _continuous_start(exps, n, m, r, delay, dt, source)
            if a0 is None:
                continue
            b, a, srivc_iterations = _srivc(pairs, dt, n, m, r, delay, a0, iters, max(tol, _SRIVC_TOL))
            theta0 = np.concatenate([b, a])
            if not np.all(np.isfinite(theta0)):
                continue
            self._scale = np.where(np.abs(theta0) > 0, np.abs(theta0), 1.0)
            z = theta0 / self._scale
            n_iterations, converged = 0, True
            if self.refine:
                res = least_squares(self._residual, z, jac=self._jacobian, method=self.method,
                                    x_scale="jac", ftol=tol, xtol=tol, gtol=tol, max_nfev=20 * iters)
                if res.cost <= 0.5 * float(self._residual(z) @ self._residual(z)):
                    z = res.x
                n_iterations = int(res.njev if res.njev is not None else res.nfev)
                converged = bool(res.status > 0)
            e = self._residual(z)
            cost = float(e @ e)
            if best is None or cost < best[0]:
                best = (cost, z * self._scale, theta0, srivc_iterations, n_iterations, converged)
        if best is None:
            raise IdentificationError("TransferFunctionEstimator: no start gave a finite estimate")
        _, theta, theta0, self.srivc_iterations_, self.n_iterations_, self.converged_ = best
        self.srivc_parameters_ = theta0.copy()
        self._scale = np.where(np.abs(theta) > 0, np.abs(theta), 1.0)
        z = theta / self._scale
        if not self.converged_:
            warnings.warn(f"TransferFunctionEstimator: no convergence within {20 * iters} evaluations",
                          IdentificationWarning)
        try:
            self._finish(exps, z, d)
        finally:
            for attr in ("_orders", "_dt", "_delay", "_data", "_n_max", "_scale"):
                delattr(self, attr)
        return self

    def _finish(self, exps, z, d) -> None:
        n, m, r = self._orders
        e = self._residual(z)
        jac = self._jacobian(z) / self._scale                     # d e / d theta
        n_used = e.size
        sse = float(e @ e)
        sigma2 = sse / (n_used - d)
        colscale = np.linalg.norm(jac, axis=0)
        colscale[colscale == 0] = 1.0
        js = jac / colscale
        cov = sigma2 * np.linalg.pinv(js.T @ js, rcond=1e-13) / np.outer(colscale, colscale)
        theta = z * self._scale
        b, a = theta[:m + 1], theta[m + 1:]
        den = np.polymul(_power(r), np.concatenate([[1.0], a]))
        first = exps[0]
        sys = control.tf(b, den, inputs=list(first.input_names), outputs=list(first.output_names))
        roots = np.roots(np.concatenate([[1.0], a])) if n else np.zeros(0)
        self.stable_ = bool(np.all(roots.real < 0))
        if not self.stable_:
            warnings.warn(f"TransferFunctionEstimator: A(s) has roots with real part >= 0 (max "
                          f"{np.max(roots.real):.6g} rad/s); expected a stable model", IdentificationWarning)
        self.loss_ = sse / n_used
        y_all = np.concatenate([y for _, y, _ in self._data])
        spread = np.linalg.norm(y_all - y_all.mean())
        self.fit_percent_ = 100.0 * (1.0 - math.sqrt(sse) / spread) if spread > 0 else math.nan
        names = tuple(f"b{i}" for i in range(m + 1)) + tuple(f"a{i}" for i in range(1, n + 1))
        self.model_ = LinearModel(
            kind="tf", sys=sys, dt_s=first.dt_s, input_names=first.input_names,
            output_names=first.output_names, K=None, parameters=theta, parameter_names=names,
            covariance=cov, noise_variance=np.array([sigma2]),
            settings=dict(n_poles=n, n_zeros=m, integrator=bool(r), input_delay_s=self._delay,
                          refine=bool(self.refine), method=self.method, fit_mode="simulation",
                          hold="zoh"))

"""Parametric transfer functions fitted to a frequency response, and Bode plots of both.

:class:`FRFFit` fits ``B(s) / A(s)`` (or ``B(z^-1) / A(z^-1)``) to an FRF from
:func:`tlw.identify.frf.estimate_frf`: Levy's linear least squares, Sanathanan-Koerner
iterations, then nonlinear least squares on the complex error weighted by ``1 / std(H)``, a
frequency-domain maximum-likelihood-like estimator (Pintelon & Schoukens, System
Identification: A Frequency Domain Approach, 2nd ed., 2012, ch. 9), with standard errors
that hold over noise realisations (the FRF's variance pooled over neighbouring lines when it
comes from few averages), a check of the residuals against the FRF's noise, and a Welch
FRF's leakage predicted or compensated through the window's kernel. :func:`plot_bode` draws
FRFs and models.
"""

from __future__ import annotations

import math
import textwrap
import warnings
from typing import Any, Sequence

import control
import numpy as np
import scipy.optimize
import scipy.signal
from matplotlib.figure import Figure

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.frf import FrequencyResponse, estimate_frf
from tlw.identify.models import LinearModel
from tlw.plant.axis_labels import quantity

__all__ = ["FRFFit", "plot_bode"]


# ---------------------------------------------------------------------------- parametric fit
_TARGET_DOF = 16     # pooled complex degrees of freedom of the weights (see FRFFit, pool_lines)
_LEAK_HALF_BINS = 4  # Welch kernel kept to +-4 bins: Hann's |W|^2 there is < 1e-4 of its peak
_LEAK_STEPS = 8      # sub-steps per bin of the kernel's quadrature (midpoints, never at DC)


class FRFFit:
    """Parametric transfer function fitted to a SISO FRF.

    Model: continuous ``H(s) = B(s) / (s^q A'(s))`` with ``B`` of degree ``n_zeros``, ``A'``
    monic of degree ``n_poles - q``, ``q = 1`` with ``integrator`` (a pole fixed at s = 0;
    it counts in ``n_poles``) else 0; discrete (``continuous=False``)
    ``H = B(z^-1) / ((1 - z^-1)^q A'(z^-1))`` with ``A'(0) = 1``, at the data's sample time.

    Estimation (Pintelon & Schoukens 2012, ch. 9): Levy's linear least squares on the
    equation error ``B - H A``, Sanathanan-Koerner iterations (equation error divided by the
    previous ``|A|``) until the parameters settle, then ``scipy.optimize.least_squares``
    (Levenberg-Marquardt) on the complex output error ``(H - B / A) / std(H)``, real and
    imaginary parts stacked. Continuous fits run in ``s / omega_max`` for conditioning.
    With ``intersample="zoh"`` (continuous fits, default) the data are first divided by the
    zero-order hold's ``exp(-j w T/2) sin(w T/2) / (w T/2)``, the part of a sampled ZOH
    plant's response that the continuous system lacks (aliasing neglected: fit below about
    a tenth of the sample rate).

    Uncertainty. With ``std(H)`` from the FRF's noise ("variance", "coherence") the weighted
    residuals are, for the right model, complex with unit variance up to the noise in the
    variance estimate itself: an estimate from M averages has only ``nu = M - 1`` complex
    degrees of freedom, and weights that noisy, each line's own, make the fit's spread
    exceed ``(J^T J)^-1`` (without bound for M <= 3: Pintelon & Schoukens 2012, sec. 10.3 on
    the sample maximum likelihood estimator; measured 2.2x at M = 2). The variance is
    therefore first averaged over ``pool_lines`` neighbouring lines (a smooth nonparametric
    noise model: for an output disturbance the noise spectrum over the input power varies
    slowly across lines, exactly not at all for a flat multisine and white noise), which
    raises the weights' degrees of freedom to ``nu_w = pool_lines nu``; an error common to
    neighbouring weights scales residuals and Jacobian alike and cancels. The covariance is
    ``s^2 (J^T J)^-1`` with J the Jacobian of the ``2 n_lines`` stacked real residuals and
    ``s^2 = cost / (2 n_lines - n_par)`` (each real part carries half a complex residual's
    variance). ``misfit_`` compares ``s^2`` with its expectation ``nu_w / (2 (nu_w - 1))``
    for the right model: well above 1, the residuals hold more than noise (an order too low,
    a delay, the plant's nonlinearity, leakage, a transient not yet decayed in the periods
    averaged), the estimates are biased by more than their standard errors say, and the fit
    warns.

    Leakage. A Welch FRF (``frf.periodic`` False) is the true response smoothed by the
    window's spectral kernel ``|W(f)|^2`` (for a locally flat input spectrum, Bendat &
    Piersol 2010, sec. 11.5); a resonance narrower than a few bins is flattened and its
    damping overestimated. With ``leakage="compensate"`` the model is smoothed by the same
    kernel before it is compared with the FRF (unbiased to first order); with "warn"
    (default) the fit is line by line and the parameter bias the kernel causes is predicted
    from the fitted model (``leakage_bias_``) with a warning above half a standard error.
    A periodic excitation over whole periods has no leakage (Pintelon & Schoukens 2012,
    ch. 2) and is the recommended way to an unbiased FRF.

    Parameters
    ----------
    n_poles, n_zeros : int
        Degrees of the denominator (with the integrator) and numerator, ``n_zeros <= n_poles``;
        discrete: in ``z^-1``, so a model with a one-sample delay (``b0 = 0``, the usual
        sampled plant) needs ``n_zeros = n_poles``.
    continuous, integrator : bool
    weighting : {"coherence", "variance", "relative", None}
        ``std(H)`` used: "variance": the FRF's own (needs >= 2 averages); "coherence":
        ``|H| sqrt((1 - gamma^2) / (gamma^2 n_averages))`` (Bendat & Piersol, *Random Data*,
        2010, eq. 9.90 for the complex error), ``1 - gamma^2`` floored at 1e-6 so a noise-free
        FRF is fitted in relative error; "relative": ``|H|``; None: 1 (absolute error).
        "relative" and None are no noise model: the covariance is then ``s^2 (J^T J)^-1``.
    intersample : {"zoh", None}
    max_iterations : int
        Sanathanan-Koerner iterations at most.
    pool_lines : int, optional
        Lines (odd) over which the variance ("variance", "coherence") is averaged, centred on
        each line. Default: 1 if ``n_averages - 1 >= 8``, else the smallest odd number giving
        16 pooled degrees of freedom (at most a third of the lines). 1 keeps each line's own.
    leakage : {"warn", "compensate", "ignore"}
        Treatment of a Welch FRF's leakage (see above); periodic FRFs have none.
    window : str
        The Welch window the FRF was estimated with (``scipy.signal.get_window`` name, as
        given to :func:`~tlw.identify.frf.estimate_frf`, whose default is "hann").

    Attributes
    ----------
    model_ : LinearModel
        kind "frf": ``control.TransferFunction`` (continuous, or discrete with dt), ``dt_s``
        the data's, ``K = None``; ``parameters`` ``b0..b_nz`` (coefficient of s^i or z^-i in
        B) then ``a0..`` (of A': s^0..s^(n-q-1) continuous, z^-1.. discrete), their
        covariance as above.
    cost_ : float
        Sum of squared weighted residuals.
    misfit_ : float
        ``s^2`` over its expectation for the right model with the weights' noise (about 1,
        spread about ``sqrt(2 / (2 n_lines - n_par) + 1 / (n_lines (M - 1)))``); NaN without
        a noise model or with fewer than 3 degrees of freedom in the weights.
    leakage_bias_ : ndarray or None
        Predicted bias of the parameters from a Welch FRF's leakage (``leakage="warn"``);
        None for periodic FRFs and the other modes.
    pool_lines_ : int
    sk_iterations_ : int
    """

    def __init__(self, n_poles: int, n_zeros: int, *, continuous: bool = True,
                 integrator: bool = False, weighting: str | None = "coherence",
                 intersample: str | None = "zoh", max_iterations: int = 30,
                 pool_lines: int | None = None, leakage: str = "warn",
                 window: str = "hann") -> None:
        self.n_poles = n_poles
        self.n_zeros = n_zeros
        self.continuous = continuous
        self.integrator = integrator
        self.weighting = weighting
        self.intersample = intersample
        self.max_iterations = max_iterations
        self.pool_lines = pool_lines
        self.leakage = leakage
        self.window = window

    def _check(self, frf: FrequencyResponse) -> None:
        for name, lo in (("n_poles", 1), ("n_zeros", 0), ("max_iterations", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise IdentificationError(f"{name}: expected an integer >= {lo}, got {v!r}")
        if self.n_zeros > self.n_poles:
            raise IdentificationError(f"n_zeros: expected at most n_poles = {self.n_poles} "
                                      f"(a proper model), got {self.n_zeros}")
        if self.weighting not in ("coherence", "variance", "relative", None):
            raise IdentificationError(f"weighting: expected 'coherence', 'variance', 'relative' "
                                      f"or None, got {self.weighting!r}")
        if self.intersample not in ("zoh", None):
            raise IdentificationError(f"intersample: expected 'zoh' or None, got {self.intersample!r}")
        v = self.pool_lines
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer))
                              or v < 1 or v % 2 == 0):
            raise IdentificationError(f"pool_lines: expected None or an odd integer >= 1, "
                                      f"got {v!r}")
        if self.leakage not in ("warn", "compensate", "ignore"):
            raise IdentificationError(f"leakage: expected 'warn', 'compensate' or 'ignore', "
                                      f"got {self.leakage!r}")
        if not frf.is_siso:
            raise IdentificationError(f"frf: expected one input and one output (use "
                                      f".channel(output, input)), got H of shape {frf.H.shape}")
        n_par = self.n_zeros + 1 + self.n_poles - int(bool(self.integrator))
        if 2 * frf.frequencies_Hz.size <= n_par:
            raise IdentificationError(f"frf: expected more than {n_par / 2:g} lines for "
                                      f"{n_par} parameters, got {frf.frequencies_Hz.size}")

    def _variance(self, frf: FrequencyResponse) -> tuple[np.ndarray, int, float, float]:
        """The weights' var(H) [(output unit / input unit)^2] after pooling, the number of
        lines pooled, the weights' complex degrees of freedom (inf: no noise estimate) and
        the factor from the weights' scale to the FRF's own variance."""
        mag2 = np.abs(frf.H) ** 2
        if self.weighting is None:
            return np.ones_like(mag2), 1, math.inf, math.nan
        if self.weighting == "relative":
            return mag2, 1, math.inf, math.nan
        to_variance = 1.0
        if self.weighting == "variance":
            var = np.asarray(frf.variance, float)
        else:
            g2 = np.asarray(frf.coherence, float)
            var = mag2 * np.clip(1 - g2, 0.0, None) / np.maximum(g2, 1e-12) / frf.n_averages
            # The same noise over the input power as the FRF's variance, but divided by M
            # instead of M - 1 (and not corrected for Welch's overlap).
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.asarray(frf.variance, float) / var
            ok = np.isfinite(ratio) & (var > 0)
            to_variance = float(np.median(ratio[ok])) if np.any(ok) else math.nan
        if not np.all(np.isfinite(var)):
            raise IdentificationError(f"weighting {self.weighting!r}: expected a positive finite "
                                      f"std at every line (>= 2 averages), got NaN or 0")
        nu = max(frf.n_averages - 1, 1)
        n_f = var.size
        pool = self.pool_lines
        if pool is None:
            pool = 1 if nu >= _TARGET_DOF / 2 else 2 * math.ceil((_TARGET_DOF / nu - 1) / 2) + 1
            pool = max(1, min(pool, 2 * ((n_f // 3) // 2) + 1))
        pool = min(pool, 2 * ((n_f - 1) // 2) + 1)
        if pool > 1:
            box = np.ones(pool)
            var = np.convolve(var, box, "same") / np.convolve(np.ones(n_f), box, "same")
        if self.weighting == "coherence":         # a noise-free FRF: relative error
            var = np.maximum(var, 1e-6 * mag2 / frf.n_averages)
        if not np.all(var > 0):
            raise IdentificationError(f"weighting {self.weighting!r}: expected a positive finite "
                                      f"std at every line (>= 2 averages), got NaN or 0")
        return var, pool, float(pool * nu), to_variance

    def _kernel(self, frf: FrequencyResponse) -> tuple[np.ndarray, np.ndarray] | None:
        """Offsets [Hz] and weights (sum 1) of the Welch window's |W|^2 kernel, or None."""
        if frf.periodic or self.leakage == "ignore":
            return None
        f = frf.frequencies_Hz
        df = float(np.min(np.diff(f)))
        k = f / df
        n_seg = int(round(1.0 / (df * frf.dt_s)))
        if np.any(np.abs(k - np.round(k)) > 1e-6) or n_seg < 8:
            if self.leakage == "warn":      # not from estimate_frf's Welch: nothing to predict
                return None
            raise IdentificationError(f"leakage {self.leakage!r}: expected Welch lines on a grid "
                                      f"of 1 / segment, got {f[:4].tolist()}... Hz")
        try:
            win = scipy.signal.get_window(self.window, n_seg)
        except (ValueError, TypeError) as err:
            raise IdentificationError(f"window: expected a scipy.signal.get_window name, got "
                                      f"{self.window!r} ({err})") from None
        # W(d) = sum w[n] exp(-2 pi j d n / N) at d = (m + 1/2) / S: one FFT of length S N of
        # the window shifted by half a sub-step.
        m = np.arange(-_LEAK_HALF_BINS * _LEAK_STEPS, _LEAK_HALF_BINS * _LEAK_STEPS)
        shifted = win * np.exp(-1j * np.pi * np.arange(n_seg) / (_LEAK_STEPS * n_seg))
        w = np.abs(np.fft.fft(shifted, _LEAK_STEPS * n_seg)[m]) ** 2
        d = (m + 0.5) / _LEAK_STEPS
        return d * df, w / w.sum()

    def fit(self, data: FrequencyResponse | Experiment) -> "FRFFit":
        """Fit to ``data``, an FRF (an Experiment is first passed through :func:`estimate_frf`)."""
        frf = data if isinstance(data, FrequencyResponse) else estimate_frf(data)
        self._check(frf)
        var, pool, nu_w, to_variance = self._variance(frf)
        h, sigma = frf.H.astype(complex), np.sqrt(var)
        w = frf.omega_rad_per_s
        q = int(bool(self.integrator))
        na, nb = self.n_poles - q, self.n_zeros
        if self.continuous and self.intersample == "zoh":
            zoh = np.exp(-0.5j * w * frf.dt_s) * np.sinc(w * frf.dt_s / (2 * np.pi))
            h, sigma = h / zoh, sigma / np.abs(zoh)
        w0 = float(w.max()) if self.continuous else 1.0
        powers = np.arange(na) if self.continuous else np.arange(1, na + 1)

        def basis(om):
            if self.continuous:
                x = 1j * om / w0
                return x[..., None] ** np.arange(nb + 1), x[..., None] ** powers, x ** na, x ** q
            x = np.exp(-1j * om * frf.dt_s)
            return (x[..., None] ** np.arange(nb + 1), x[..., None] ** powers, np.ones_like(x),
                    (1 - x) ** q)

        def parts(th, bs):
            xb, xa, lead, integ = bs
            return xb @ th[:nb + 1], integ * (lead + xa @ th[nb + 1:])

        def response(th, bs):             # G and dG/dtheta at the frequencies of bs
            xb, xa, _, integ = bs
            b, a = parts(th, bs)
            d = np.concatenate([xb / a[..., None], -(b * integ / a ** 2)[..., None] * xa], axis=-1)
            return b / a, d

        lines = basis(w)
        xb, xa, lead, integ = lines
        # Levy, then Sanathanan-Koerner: min sum |B - h I A'|^2 / (sigma |A_prev|)^2.
        theta = np.zeros(nb + 1 + na)
        scale = 1.0 / sigma
        it = 0
        for it in range(self.max_iterations + 1):
            reg = np.hstack([xb, -(h * integ)[:, None] * xa]) * scale[:, None]
            rhs = h * integ * lead * scale
            new = np.linalg.lstsq(np.vstack([reg.real, reg.imag]), np.r_[rhs.real, rhs.imag],
                                  rcond=None)[0]
            done = it > 0 and np.max(np.abs(new - theta)) <= 1e-10 * max(1.0, np.max(np.abs(new)))
            theta = new
            if done:
                break
            scale = 1.0 / (sigma * np.abs(parts(theta, lines)[1]))

        kernel = self._kernel(frf)
        fine = None
        if kernel is not None:
            fine = basis(2 * np.pi * (frf.frequencies_Hz[:, None] + kernel[0][None, :]))
        compensate = kernel is not None and self.leakage == "compensate"

        def model(th, smoothed):
            if not smoothed:
                return response(th, lines)
            g, d = response(th, fine)
            return g @ kernel[1], np.einsum("fpk,p->fk", d, kernel[1])

        def stack(z):
            return np.concatenate([z.real, z.imag])

        def resid(th):
            return stack((h - model(th, compensate)[0]) / sigma)

        def jac(th):
            return -stack(model(th, compensate)[1] / sigma[:, None])

        sol = scipy.optimize.least_squares(resid, theta, jac=jac, method="lm", xtol=1e-14,
                                           ftol=1e-14, gtol=1e-14, max_nfev=2000)
        theta, r, j = sol.x, sol.fun, sol.jac
        dof = max(r.size - theta.size, 1)
        s2 = float(r @ r) / dof
        jtj_inv = np.linalg.pinv(j.T @ j)
        if math.isinf(nu_w):
            cov, misfit = s2 * jtj_inv, math.nan
        else:
            if nu_w < 3:
                warnings.warn(f"FRFFit: weights from {frf.n_averages} averages over {pool} "
                              f"line(s) have {nu_w:g} degrees of freedom: the spread of the "
                              f"estimates exceeds their standard errors (pool more lines)",
                              stacklevel=2)
            cov = s2 * jtj_inv
            # s^2 on the scale of the FRF's own variance, over its expectation.
            # (The expectation is infinite for nu_w <= 1 and the spread for nu_w <= 2.)
            misfit = s2 / to_variance / (nu_w / (2 * (nu_w - 1))) if nu_w >= 3 else math.nan
            # Its spread: the residuals' chi-square and the weights' own noise (n_f nu
            # degrees of freedom in all, inverse-gamma tails for nu_w near 2).
            spread = math.sqrt(2 / dof + nu_w / (nu_w - 2) / (var.size * nu_w / pool)) \
                if nu_w > 2 else math.inf
            if misfit > 1 + 5 * spread:
                warnings.warn(f"FRFFit: the residuals are {math.sqrt(misfit):.2g} times the FRF's "
                              f"noise: the model misses structure (order, delay, nonlinearity, "
                              f"leakage), so its estimates are biased beyond their standard "
                              f"errors", stacklevel=2)
        leak = None
        if fine is not None and self.leakage == "warn":
            # The kernel's effect on the data, mapped through the fit's linearisation.
            err = (model(theta, True)[0] - model(theta, False)[0]) / sigma
            leak = -jtj_inv @ (j.T @ stack(err))
        # Back to s (or z^-1): multiply B and A by w0^(na + q).
        tf = np.r_[w0 ** (na + q - np.arange(nb + 1)), w0 ** (na - powers)] if self.continuous \
            else np.ones(theta.size)
        params, cov = theta * tf, cov * np.outer(tf, tf)
        leak_se = math.nan
        if leak is not None:
            leak = leak * tf
            leak_se = float(np.max(np.abs(leak) / np.sqrt(np.diag(cov))))
            if leak_se > 0.5:
                warnings.warn(f"FRFFit: the Welch FRF's leakage ({self.window} window, "
                              f"{1 / (frf.frequencies_Hz[1] - frf.frequencies_Hz[0]):.3g} s "
                              f"segments) biases the estimates by up to {leak_se:.2g} standard "
                              f"errors: fit with leakage='compensate', or use longer segments "
                              f"or a periodic excitation", stacklevel=2)
        b, a_free = params[:nb + 1], params[nb + 1:]
        if self.continuous:
            num = b[::-1]
            den = np.polymul(np.r_[1.0, a_free[::-1]], np.r_[1.0, np.zeros(q)])
            sys = control.tf(num, den, inputs=list(frf.input_names), outputs=list(frf.output_names))
        else:
            den = np.polymul(np.r_[1.0, a_free], np.r_[1.0, -1.0] if q else [1.0])
            size = max(den.size, b.size)
            with warnings.catch_warnings():      # b0 ~ 0 (a delay) is expected, not "bad"
                warnings.simplefilter("ignore", scipy.signal.BadCoefficients)
                sys = control.tf(np.r_[b, np.zeros(size - b.size)],
                                 np.r_[den, np.zeros(size - den.size)], frf.dt_s,
                                 inputs=list(frf.input_names), outputs=list(frf.output_names))
        names = tuple(f"b{i}" for i in range(nb + 1)) + tuple(f"a{i}" for i in powers)
        self.cost_ = float(r @ r)
        self.misfit_ = misfit
        self.leakage_bias_ = leak
        self.pool_lines_ = pool
        self.sk_iterations_ = it
        self.model_ = LinearModel(
            kind="frf", sys=sys, dt_s=frf.dt_s, input_names=frf.input_names,
            output_names=frf.output_names, K=None, parameters=params, parameter_names=names,
            covariance=cov, noise_variance=None,
            settings=dict(estimator="frf_fit", n_poles=self.n_poles, n_zeros=self.n_zeros,
                          continuous=self.continuous, integrator=bool(self.integrator),
                          weighting=self.weighting, intersample=self.intersample,
                          pool_lines=pool, leakage=self.leakage if not frf.periodic else "none",
                          window=self.window if not frf.periodic else None,
                          misfit=None if math.isnan(misfit) else misfit,   # JSON: no NaN
                          leakage_bias_se=None if math.isnan(leak_se) else leak_se,
                          cost=self.cost_, sk_iterations=it, nfev=int(sol.nfev),
                          f_min_Hz=float(frf.frequencies_Hz.min()),
                          f_max_Hz=float(frf.frequencies_Hz.max())))
        return self


# ---------------------------------------------------------------------------- plot
def _response(model: Any, f_Hz: np.ndarray, dt_s: float) -> np.ndarray:
    sys = model.sys if isinstance(model, LinearModel) else model
    w = 2 * np.pi * f_Hz
    if sys.dt is None or sys.dt == 0:
        return np.asarray(sys(1j * w)).reshape(-1) if sys.issiso() else np.asarray(sys(1j * w))
    z = np.exp(1j * w * sys.dt)
    return np.asarray(sys(z)).reshape(-1) if sys.issiso() else np.asarray(sys(z))


def plot_bode(frf: FrequencyResponse, models: Sequence[Any] = (), *, output: int = 0,
              input: int = 0, labels: Sequence[str] | None = None) -> Figure:  # noqa: A002
    """Bode plot of an FRF (one channel) with its +-2 std band, its coherence, and the
    frequency responses of ``models`` (LinearModel or python-control systems).

    Returns a ``matplotlib.figure.Figure`` (no pyplot state): magnitude [dB], phase [deg]
    and coherence [-] against frequency [Hz]. ``output`` and ``input`` index the channel of
    ``frf``; ``labels`` name the models in the legend.
    """
    ch = frf.channel(output, input)
    f, h, std = ch.frequencies_Hz, ch.H, ch.std
    fig = Figure(figsize=(7.0, 7.5), layout="constrained")
    ax_m, ax_p, ax_c = fig.subplots(3, 1, sharex=True, height_ratios=[3, 3, 1.5])
    mag = np.abs(h)
    phase = np.unwrap(np.angle(h))
    ax_m.semilogx(f, 20 * np.log10(mag), "o", ms=3, color="k", label="FRF estimate")
    ax_p.semilogx(f, np.degrees(phase), "o", ms=3, color="k", label="FRF estimate")
    if np.all(np.isfinite(std)):
        lo = np.maximum(mag - 2 * std, mag * 1e-3)
        ax_m.fill_between(f, 20 * np.log10(lo), 20 * np.log10(mag + 2 * std), color="0.8",
                          label="+-2 std")
        dph = np.degrees(np.arcsin(np.clip(2 * std / np.maximum(mag, 1e-300), 0, 1)))
        ax_p.fill_between(f, np.degrees(phase) - dph, np.degrees(phase) + dph, color="0.8")
    fd = np.geomspace(f.min(), f.max(), 400)
    labels = list(labels) if labels is not None else []
    for i, model in enumerate(models):
        g = _response(model, fd, frf.dt_s)
        if g.ndim > 1:
            g = g[output, input]
        ph = np.unwrap(np.angle(g))
        ph += 2 * np.pi * np.round((np.interp(f[0], fd, ph) - phase[0]) / (2 * np.pi)) * -1
        name = labels[i] if i < len(labels) else (
            f"{model.kind} model" if isinstance(model, LinearModel) else f"model {i + 1}")
        ax_m.semilogx(fd, 20 * np.log10(np.abs(g)), label=name)
        ax_p.semilogx(fd, np.degrees(ph), label=name)
    ax_c.semilogx(f, ch.coherence, "o", ms=3, color="k")
    ratio = f"{quantity(ch.output_names[0]).name} / {quantity(ch.input_names[0]).name}"
    ax_m.set_ylabel(textwrap.fill(f"magnitude of {ratio} [dB]", 32))
    ax_p.set_ylabel("phase [deg]")
    ax_c.set_ylabel("coherence [-]")
    ax_c.set_ylim(0, 1.05)
    ax_c.set_xlabel("frequency f [Hz]")
    ax_m.legend(loc="lower left", fontsize="small")
    if len(ax_p.get_lines()) > 1:
        ax_p.legend(loc="lower left", fontsize="small")
    for ax in (ax_m, ax_p, ax_c):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.set_title(f"FRF ({ch.method.upper()}, {'periodic' if ch.periodic else 'Welch'}, "
                   f"{ch.n_averages} averages)")
    return fig

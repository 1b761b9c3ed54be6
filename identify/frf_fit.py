"""Parametric transfer functions fitted to a frequency response, and Bode plots of both.

:class:`FRFFit` fits ``B(s) / A(s)`` (or ``B(z^-1) / A(z^-1)``) to an FRF from
:func:`tlw.identify.frf.estimate_frf`: Levy's linear least squares, Sanathanan-Koerner
iterations, then nonlinear least squares on the complex error weighted by ``1 / std(H)``, a
frequency-domain maximum-likelihood-like estimator (Pintelon & Schoukens, System
Identification: A Frequency Domain Approach, 2nd ed., 2012, ch. 9). :func:`plot_bode` draws
FRFs and models.
"""

from __future__ import annotations

import warnings
from typing import Any, Sequence

import control
import numpy as np
import scipy.optimize
from matplotlib.figure import Figure

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.frf import FrequencyResponse, estimate_frf
from tlw.identify.models import LinearModel

__all__ = ["FRFFit", "plot_bode"]


# ---------------------------------------------------------------------------- parametric fit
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
    intersample : {"zoh", None}
    max_iterations : int
        Sanathanan-Koerner iterations at most.

    Attributes
    ----------
    model_ : LinearModel
        kind "frf": ``control.TransferFunction`` (continuous, or discrete with dt), ``dt_s``
        the data's, ``K = None``; ``parameters`` ``b0..b_nz`` (coefficient of s^i or z^-i in
        B) then ``a0..`` (of A': s^0..s^(n-q-1) continuous, z^-1.. discrete), their
        covariance ``s^2 (J^T J)^-1`` from the Jacobian J at the optimum with ``s^2`` the
        residual variance per real residual.
    cost_ : float
        Sum of squared weighted residuals.
    sk_iterations_ : int
    """

    def __init__(self, n_poles: int, n_zeros: int, *, continuous: bool = True,
                 integrator: bool = False, weighting: str | None = "coherence",
                 intersample: str | None = "zoh", max_iterations: int = 30) -> None:
        self.n_poles = n_poles
        self.n_zeros = n_zeros
        self.continuous = continuous
        self.integrator = integrator
        self.weighting = weighting
        self.intersample = intersample
        self.max_iterations = max_iterations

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
        if not frf.is_siso:
            raise IdentificationError(f"frf: expected one input and one output (use "
                                      f".channel(output, input)), got H of shape {frf.H.shape}")
        n_par = self.n_zeros + 1 + self.n_poles - int(bool(self.integrator))
        if 2 * frf.frequencies_Hz.size <= n_par:
            raise IdentificationError(f"frf: expected more than {n_par / 2:g} lines for "
                                      f"{n_par} parameters, got {frf.frequencies_Hz.size}")

    def _sigma(self, frf: FrequencyResponse) -> np.ndarray:
        mag = np.abs(frf.H)
        if self.weighting is None:
            return np.ones_like(mag)
        if self.weighting == "relative":
            sigma = mag
        elif self.weighting == "variance":
            sigma = frf.std
        else:
            g2 = np.asarray(frf.coherence)
            sigma = mag * np.sqrt(np.clip(1 - g2, 1e-6, None) / np.maximum(g2, 1e-12)
                                  / frf.n_averages)
        if not np.all(np.isfinite(sigma) & (sigma > 0)):
            raise IdentificationError(f"weighting {self.weighting!r}: expected a positive finite "
                                      f"std at every line (>= 2 averages), got NaN or 0")
        return sigma

    def fit(self, data: FrequencyResponse | Experiment) -> "FRFFit":
        """Fit to an FRF (an Experiment is first passed through :func:`estimate_frf`)."""
        frf = data if isinstance(data, FrequencyResponse) else estimate_frf(data)
        self._check(frf)
        h, sigma = frf.H.astype(complex), self._sigma(frf)
        w = frf.omega_rad_per_s
        q = int(bool(self.integrator))
        na, nb = self.n_poles - q, self.n_zeros
        if self.continuous:
            if self.intersample == "zoh":
                zoh = np.exp(-0.5j * w * frf.dt_s) * np.sinc(w * frf.dt_s / (2 * np.pi))
                h, sigma = h / zoh, sigma / np.abs(zoh)
            w0 = float(w.max())
            x = 1j * w / w0
            lead, powers, integ = x ** na, np.arange(na), x ** q
        else:
            w0 = 1.0
            x = np.exp(-1j * w * frf.dt_s)
            lead, powers, integ = np.ones_like(x), np.arange(1, na + 1), (1 - x) ** q
        xb = x[:, None] ** np.arange(nb + 1)
        xa = x[:, None] ** powers

        def parts(theta):
            den = integ * (lead + xa @ theta[nb + 1:])
            return xb @ theta[:nb + 1], den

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
            scale = 1.0 / (sigma * np.abs(parts(theta)[1]))

        def resid(th):
            b, a = parts(th)
            e = (h - b / a) / sigma
            return np.r_[e.real, e.imag]

        def jac(th):
            b, a = parts(th)
            d = np.hstack([xb / a[:, None], -(b * integ / a ** 2)[:, None] * xa]) / sigma[:, None]
            return -np.vstack([d.real, d.imag])

        sol = scipy.optimize.least_squares(resid, theta, jac=jac, method="lm", xtol=1e-14,
                                           ftol=1e-14, gtol=1e-14, max_nfev=2000)
        theta, r, j = sol.x, sol.fun, sol.jac
        dof = max(r.size - theta.size, 1)
        cov = float(r @ r) / dof * np.linalg.pinv(j.T @ j)
        # Back to s (or z^-1): multiply B and A by w0^(na + q).
        tf = np.r_[w0 ** (na + q - np.arange(nb + 1)), w0 ** (na - powers)] if self.continuous \
            else np.ones(theta.size)
        params, cov = theta * tf, cov * np.outer(tf, tf)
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
        self.sk_iterations_ = it
        self.model_ = LinearModel(
            kind="frf", sys=sys, dt_s=frf.dt_s, input_names=frf.input_names,
            output_names=frf.output_names, K=None, parameters=params, parameter_names=names,
            covariance=cov, noise_variance=None,
            settings=dict(estimator="frf_fit", n_poles=self.n_poles, n_zeros=self.n_zeros,
                          continuous=self.continuous, integrator=bool(self.integrator),
                          weighting=self.weighting, intersample=self.intersample,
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
    and coherence [-] against frequency [Hz].
    """
    ch = frf.channel(output, input)
    f, h, std = ch.frequencies_Hz, ch.H, ch.std
    fig = Figure(figsize=(7.0, 7.5), layout="constrained")
    ax_m, ax_p, ax_c = fig.subplots(3, 1, sharex=True, height_ratios=[3, 3, 1.5])
    mag = np.abs(h)
    phase = np.unwrap(np.angle(h))
    ax_m.semilogx(f, 20 * np.log10(mag), "o", ms=3, color="k", label="FRF estimate")
    ax_p.semilogx(f, np.degrees(phase), "o", ms=3, color="k")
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
        ax_p.semilogx(fd, np.degrees(ph))
    ax_c.semilogx(f, ch.coherence, "o", ms=3, color="k")
    ax_m.set_ylabel(f"|{ch.output_names[0]} / {ch.input_names[0]}| [dB]")
    ax_p.set_ylabel("phase [deg]")
    ax_c.set_ylabel("coherence [-]")
    ax_c.set_ylim(0, 1.05)
    ax_c.set_xlabel("frequency [Hz]")
    ax_m.legend(loc="best", fontsize="small")
    for ax in (ax_m, ax_p, ax_c):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.set_title(f"FRF ({ch.method.upper()}, {'periodic' if ch.periodic else 'Welch'}, "
                   f"{ch.n_averages} averages)")
    return fig

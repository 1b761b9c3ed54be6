"""Draws of an identified linear model from its parameter covariance: what a design must
survive when the data could only pin the model down to its standard errors.

``system_from_parameters(model, theta)`` rebuilds the model's system from a parameter vector in
the estimator's own parametrisation (ARX and OE polynomials, the continuous transfer
function's coefficients, the state-space matrices), checked on construction against the
model's own system; ``parameter_draws`` samples N(theta_hat, covariance) with the covariance as
the estimator reported it (its own scale: sigma^2 times the inverse information), projected
onto the positive semi-definite cone where rounding left it slightly indefinite.
"""

from __future__ import annotations

import control
import numpy as np

from .experiment import IdentificationError
from .models import LinearModel

__all__ = ["DRAWABLE_KINDS", "system_from_parameters", "parameter_draws"]

#: The model kinds whose system can be rebuilt from their parameter vector.
DRAWABLE_KINDS = ("arx", "oe", "tf", "ss")


def _polynomial_system(model: LinearModel, theta: np.ndarray, n_den: int, n_num: int, nk: int,
                       num_first: bool) -> control.TransferFunction:
    """B(q) / A(q) with B = q^-nk (b1 + b2 q^-1 + ...), A = 1 + a1 q^-1 + ..., as a tf in z."""
    if num_first:
        b, a = theta[:n_num], theta[n_num:n_num + n_den]
    else:
        a, b = theta[:n_den], theta[n_den:n_den + n_num]
    length = max(nk + n_num, n_den + 1)
    num = np.zeros(length)
    num[nk:nk + n_num] = b
    den = np.zeros(length)
    den[0] = 1.0
    den[1:n_den + 1] = a
    return control.tf(num, den, model.sys.dt)


def system_from_parameters(model: LinearModel, theta) -> control.LTI:
    """The system of ``model`` with its parameters replaced by ``theta``.

    Parameters
    ----------
    model : LinearModel
        A SISO model of a kind in :data:`DRAWABLE_KINDS`.
    theta : array_like
        Parameters in the order of ``model.parameter_names``.
    """
    theta = np.asarray(theta, float)
    if model.parameters is None or theta.shape != model.parameters.shape:
        raise IdentificationError(f"theta: expected {len(model.parameter_names)} parameters of the "
                                  f"{model.kind} model, got shape {theta.shape}")
    s = model.settings
    if model.kind == "arx":
        nb, nk = s["nb"], s["nk"]
        if len(nb) != 1:
            raise IdentificationError("draws: expected a single-input ARX model")
        return _polynomial_system(model, theta, int(s["na"]), int(nb[0]), int(nk[0]), False)
    if model.kind == "oe":
        nb, nf = int(s["nb"]), int(s["nf"])
        if s.get("integrator"):         # theta carries F0 = F / (1 - q^-1)
            f = np.convolve(np.concatenate([[1.0], theta[nb:]]), [1.0, -1.0])[1:]
            theta = np.concatenate([theta[:nb], f])
        return _polynomial_system(model, theta, nf, nb, int(s["nk"]), True)
    if model.kind == "tf":
        m = int(s["n_zeros"])
        den = np.concatenate([[1.0], theta[m + 1:]])
        if s.get("integrator"):
            den = np.polymul(den, [1.0, 0.0])
        return control.tf(theta[:m + 1], den)
    if model.kind == "ss":
        sys = control.ss(model.sys)
        n, m, l = sys.nstates, sys.ninputs, sys.noutputs
        sizes = np.cumsum([n * n, n * m, l * n])
        a, b, c, d = np.split(theta, sizes)
        return control.ss(a.reshape(n, n), b.reshape(n, m), c.reshape(l, n), d.reshape(l, m), sys.dt)
    raise IdentificationError(f"draws: a {model.kind} model's system cannot be rebuilt from its "
                              f"parameters; expected one of {list(DRAWABLE_KINDS)}")


def _check_rebuilds(model: LinearModel) -> None:
    """The rebuilt nominal system must be the model's own (frequency response to 1e-8)."""
    rebuilt = system_from_parameters(model, model.parameters)
    sys = model.sys
    if sys.isdtime(strict=True):
        w = np.pi / sys.dt * np.logspace(-4, -0.05, 25)
        z = np.exp(1j * w * sys.dt)
    else:
        poles = np.abs(control.ss(sys).poles())
        top = max(float(poles.max()) if poles.size else 1.0, 1e-3)
        z = 1j * top * np.logspace(-4, 1, 25)
    h0 = np.asarray(sys(z, warn_infinite=False)).reshape(-1)
    h1 = np.asarray(rebuilt(z, warn_infinite=False)).reshape(-1)
    err = np.max(np.abs(h1 - h0) / np.maximum(np.abs(h0), 1e-300))
    if not err < 1e-8:
        raise IdentificationError(f"draws: the {model.kind} model's system is not rebuilt from its "
                                  f"parameters (relative error {err:.2g})")


def parameter_draws(model: LinearModel, n_draws: int, seed: int = 0) -> np.ndarray:
    """``(n_draws, n_parameters)`` draws of N(parameters, covariance), seeded.

    Parameters
    ----------
    model : LinearModel
        With parameters and a covariance, of a kind in :data:`DRAWABLE_KINDS`.
    n_draws : int
        Number of draws, >= 1.
    seed : int
        Seed of the generator (numpy's default, PCG64).
    """
    if model.covariance is None or model.parameters is None:
        raise IdentificationError(f"draws: the {model.kind} model has no parameter covariance")
    if isinstance(n_draws, bool) or not isinstance(n_draws, (int, np.integer)) or n_draws < 1:
        raise IdentificationError(f"n_draws: expected an integer >= 1, got {n_draws!r}")
    if not np.all(np.isfinite(model.covariance)):
        raise IdentificationError(f"draws: the {model.kind} model's covariance is not finite")
    _check_rebuilds(model)
    cov = 0.5 * (model.covariance + model.covariance.T)
    lam, vec = np.linalg.eigh(cov)
    root = vec * np.sqrt(np.clip(lam, 0.0, None))
    z = np.random.default_rng(seed).standard_normal((int(n_draws), lam.size))
    return model.parameters + z @ root.T

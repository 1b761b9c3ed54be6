"""Uncertainty and identifiability of a simulation-error fit at its optimum.

The fit works in theta = log(v / v0); the residuals r (N,) are the weighted simulation errors,
J = dr/dtheta (N, p) their Jacobian at the optimum. With the residual variance
s^2 = |r|^2 / (N - p) (about 1 when the weights are 1/sigma of each channel and the model
fits), the covariance of theta is s^2 (J^T J)^-1, and by the chain rule dv = v dtheta the
covariance of the physical parameters is diag(v) s^2 (J^T J)^-1 diag(v). It is computed from
the SVD J = U S V^T, so that a rank-deficient J is seen as such rather than inverted.

Warnings name the parameters concerned:

- a relative std error above :data:`MAX_RELATIVE_STD` (the value is poorly determined);
- a principal axis of the covariance of theta (log-parameters) whose std error, a relative
  one, is above the same limit, with the parameters that dominate it (components >= 0.3);
- J numerically rank-deficient (S_j < N eps S_max): those directions get an infinite std error;
- a correlation |rho| above :data:`MAX_CORRELATION` (the data determine a combination).

>>> import numpy as np
>>> J = np.array([[1.0, 1.0], [1.0, 1.0 + 1e-9], [2.0, 2.0]])
>>> u = uncertainty(J, np.ones(3) * 0.1, np.array([1.0, 2.0]), ("a", "b"))
>>> any("'a'" in w and "'b'" in w for w in u.warnings)
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

__all__ = ["MAX_RELATIVE_STD", "MAX_CORRELATION", "Uncertainty", "uncertainty"]

#: Relative std error [-] above which a parameter is reported as poorly identifiable.
MAX_RELATIVE_STD = 0.5
#: |correlation| above which a pair of parameters is reported as not separable.
MAX_CORRELATION = 0.99
_DOMINANT = 0.3


@dataclass(frozen=True)
class Uncertainty:
    """Std errors (p,) [SI], correlation (p, p), 95 % intervals (p, 2) [SI], warnings.

    Attributes
    ----------
    std_errors : (p,) standard errors of the values [SI]
    correlation : (p, p) correlation of the estimates [-]
    intervals : (p, 2) confidence intervals [SI]
    covariance : (p, p) covariance of the values [SI^2]
    residual_variance : s^2 of the weighted residuals [-]
    singular_values : singular values of the Jacobian of the weighted residuals by the
        unknowns, largest first
    warnings : identifiability warnings naming the parameters
    """

    std_errors: np.ndarray
    correlation: np.ndarray
    intervals: np.ndarray
    covariance: np.ndarray
    residual_variance: float
    singular_values: np.ndarray
    warnings: tuple[str, ...]


def uncertainty(jac_theta: np.ndarray, residuals: np.ndarray, values: np.ndarray,
                names: tuple[str, ...], *, dv_dtheta: np.ndarray | None = None,
                n_nuisance: int = 0, level: float = 0.95) -> Uncertainty:
    """Covariance, std errors, correlation and confidence intervals of the values ``v``.

    Parameters
    ----------
    jac_theta : (N, q) Jacobian of the weighted residuals with respect to the unknowns
    residuals : (N,) weighted residuals at the optimum [-]
    values : (q,) values at the optimum [SI]
    names : the q names, used in the warnings
    dv_dtheta : (q,) derivative of each value by its unknown; default ``values`` (unknown
        theta = log(v / v0)); a linearly scaled unknown v = v_ref + c theta has c here
    n_nuisance : the last ``n_nuisance`` unknowns are nuisance parameters (initial states):
        they widen the others' errors but get no warnings of their own
    level : confidence level of the intervals (Student t with N - q degrees of freedom)

    Returns
    -------
    Uncertainty, over all q unknowns.
    """
    J = np.asarray(jac_theta, dtype=float)
    r = np.asarray(residuals, dtype=float)
    v = np.asarray(values, dtype=float)
    dv = v if dv_dtheta is None else np.asarray(dv_dtheta, dtype=float)
    n, q = J.shape
    p = q - n_nuisance
    dof = max(n - q, 1)
    s2 = float(r @ r) / dof
    _, sv, vt = np.linalg.svd(J, full_matrices=False)
    tiny = sv <= max(n, q) * np.finfo(float).eps * (sv[0] if sv.size else 0.0)
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, sv) ** 2)
    cov_theta = (vt.T * inv) @ vt * s2
    var_theta = np.diag(cov_theta).copy()
    for j in np.flatnonzero(tiny):          # directions J cannot see: infinite variance
        var_theta[np.abs(vt[j]) > 1e-8] = np.inf
    cov = cov_theta * np.outer(dv, dv)
    std = np.sqrt(var_theta) * np.abs(dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(var_theta)
        corr = cov_theta / np.outer(d, d)
    corr[~np.isfinite(corr)] = np.nan
    np.fill_diagonal(corr, 1.0)
    t = stats.t.ppf(0.5 + level / 2.0, dof)
    intervals = np.column_stack([v - t * std, v + t * std])

    warnings: list[str] = []
    own = names[:p]
    for j in np.flatnonzero(tiny):
        if np.any(np.abs(vt[j, :p]) >= _DOMINANT):
            warnings.append(f"the data do not determine the combination of "
                            f"{_dominant(vt[j, :p], own)}: the Jacobian is rank-deficient "
                            f"(singular value {sv[j]:.3g} of {sv[0]:.3g})")
    if not tiny.any() and p:
        # Principal axes of the marginal covariance of the log-parameters: the std error along
        # each is relative, like the parameters' own relative std errors.
        lam, axes = np.linalg.eigh(cov_theta[:p, :p])
        for j in np.flatnonzero(np.sqrt(np.maximum(lam, 0.0)) > MAX_RELATIVE_STD):
            warnings.append(f"a direction dominated by {_dominant(axes[:, j], own)} is poorly "
                            f"identifiable: relative std error {100 * np.sqrt(lam[j]):.3g} % along it")
    for i, name in enumerate(own):
        rel = std[i] / abs(v[i])
        if not rel <= MAX_RELATIVE_STD:
            warnings.append(f"parameter {name!r} is poorly identifiable from these data: relative "
                            f"std error {100 * rel:.3g} % (limit {100 * MAX_RELATIVE_STD:.0f} %)")
    for i in range(p):
        for k in range(i + 1, p):
            if abs(corr[i, k]) > MAX_CORRELATION:
                warnings.append(f"parameters {names[i]!r} and {names[k]!r} are correlated "
                                f"(rho = {corr[i, k]:.4f}): the data determine mainly a combination")
    return Uncertainty(std, corr, intervals, cov, s2, sv, tuple(warnings))


def _dominant(direction: np.ndarray, names: tuple[str, ...]) -> str:
    """The names whose components of a direction are >= 0.3 of its length, largest first."""
    u = direction / np.linalg.norm(direction)
    order = np.argsort(-np.abs(u))
    picked = [names[i] for i in order if abs(u[i]) >= _DOMINANT] or [names[order[0]]]
    return ", ".join(repr(n) for n in picked)

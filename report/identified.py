"""Drawing the identified parameters of a grey-box model file from their estimated distribution.

The grey-box fit (:mod:`tlw.identify.greybox`) varies every free parameter as
theta = log(v / v0) and estimates the covariance of theta; the model file stores the estimates
``v``, the standard errors in SI units, ``|v| * sd(theta)``, and the correlation of theta (the
same as that of ``v`` to first order). The distribution is therefore drawn where it was
estimated, in log space::

    z ~ N(0, R),    v_i = est_i * exp(s_i * z_i),    s_i = std_i / |est_i|

with ``R`` the correlation and ``s`` the relative standard errors, never in absolute units: a
capacity of 2.9e-12 m^3/Pa (std 1.6e-18) next to a resistance of 1e12 Pa s^2/m^6 puts some
60 orders of magnitude into one covariance matrix, and an eigen-decomposition of that matrix
draws capacities that are nonsense. ``z`` comes from the Cholesky factor of ``R`` (an ``R``
that is not numerically positive definite is factored by its eigen-decomposition with the
negative eigenvalues, rounding errors of at most :data:`NEGATIVE_EIGENVALUE_TOLERANCE`, set
to zero). A draw keeps the sign of each estimate, so it stays positive where the estimate is;
the median of each parameter is its estimate. A model file whose ``settings`` say
``parameter_scale = "linear"`` (a fit in absolute units) is drawn as ``est + std * z``.

A draw is valid when every value is finite, has its estimate's sign and the plant parameter
set accepts it (:meth:`tlw.plant.params.PlantParams.replace` validates every section); an
invalid draw is rejected and drawn again from the same stream, at most
:data:`MAX_ATTEMPTS` times per scenario, then :class:`StudyError` says so. The number of
rejected draws is reported (:meth:`IdentifiedDistribution.describe`), since rejection
truncates the distribution.

>>> import numpy as np
>>> d = IdentifiedDistribution(("capacity", "extend"), [2.9e-12, 7.27e11], [1.6e-18, 2e9],
...                            [[1.0, 0.3], [0.3, 1.0]])
>>> x, n_rejected = d.draw(np.random.default_rng(0))
>>> abs(x["capacity"] / 2.9e-12 - 1) < 1e-5, n_rejected
(True, 0)
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from tlw.identify.greybox_params import FREE_PARAMETERS, apply_to_params, resolve_free
from tlw.identify.modelfile import GreyBoxModel, load_model
from tlw.plant.params import PlantParams

from .errors import StudyError

__all__ = ["MAX_ATTEMPTS", "NEGATIVE_EIGENVALUE_TOLERANCE", "SCALES", "IdentifiedDistribution"]

#: Most draws tried for one scenario before the study gives up (rejection is bounded).
MAX_ATTEMPTS = 100
#: Most negative eigenvalue of the correlation accepted as rounding error (clipped to 0).
NEGATIVE_EIGENVALUE_TOLERANCE = 1e-8
#: The scales a covariance may be estimated in: log(v / v0) (the grey-box fit) or v itself.
SCALES = ("log", "linear")


def _factor(corr: np.ndarray) -> np.ndarray:
    """L with L L^T = corr: Cholesky, or the eigen-decomposition with rounding clipped."""
    try:
        return np.linalg.cholesky(corr)
    except np.linalg.LinAlgError:
        pass
    lam, vec = np.linalg.eigh(corr)
    if lam.min() < -NEGATIVE_EIGENVALUE_TOLERANCE:
        raise StudyError(f"model_file: expected a positive semi-definite correlation matrix, got "
                         f"an eigenvalue {lam.min():.3g} (tolerance "
                         f"{-NEGATIVE_EIGENVALUE_TOLERANCE:g})")
    return vec * np.sqrt(np.clip(lam, 0.0, None))


class IdentifiedDistribution:
    """The estimated distribution of a grey-box model's parameters (see the module docstring).

    Parameters
    ----------
    names : sequence of str
        Short names of :data:`tlw.identify.greybox_params.FREE_PARAMETERS`.
    estimates, std_errors : sequence of float
        Estimates and standard errors [SI units of each parameter]; estimates non-zero.
    correlation : (p, p) array_like
        Correlation of the estimates, symmetric with a unit diagonal.
    scale : {"log", "linear"}
        Where the covariance was estimated (the grey-box fit: ``"log"``).
    params : PlantParams or None
        The parameter set a draw must be valid in (default: none checked but sign and finiteness).
    """

    def __init__(self, names: Sequence[str], estimates, std_errors, correlation, *,
                 scale: str = "log", params: PlantParams | None = None) -> None:
        self.names = tuple(str(n) for n in names)
        p = len(self.names)
        unknown = [n for n in self.names if n not in FREE_PARAMETERS]
        if unknown:
            raise StudyError(f"model_file: unknown grey-box parameter {unknown[0]!r}; expected "
                             f"some of {sorted(FREE_PARAMETERS)}")
        self.estimates = np.array(estimates, dtype=float).reshape(-1)
        self.std_errors = np.array(std_errors, dtype=float).reshape(-1)
        self.correlation = np.array(correlation, dtype=float)
        if self.estimates.size != p or self.std_errors.size != p or self.correlation.shape != (p, p):
            raise StudyError(f"model_file: expected {p} estimates, {p} standard errors and a "
                             f"{p}x{p} correlation, got {self.estimates.size}, "
                             f"{self.std_errors.size} and shape {self.correlation.shape}")
        if not (np.all(np.isfinite(self.estimates)) and np.all(self.estimates != 0.0)):
            raise StudyError(f"model_file: expected finite non-zero estimates, got "
                             f"{self.estimates.tolist()}")
        if not (np.all(np.isfinite(self.std_errors)) and np.all(self.std_errors >= 0.0)):
            raise StudyError(f"model_file: expected finite non-negative standard errors, got "
                             f"{self.std_errors.tolist()} (an infinite one: the parameter is "
                             f"not identifiable; fix it or fit it again)")
        c = self.correlation
        if not (np.all(np.isfinite(c)) and np.allclose(c, c.T, rtol=0.0, atol=1e-9)
                and np.allclose(np.diag(c), 1.0, rtol=0.0, atol=1e-9)
                and np.all(np.abs(c) <= 1.0 + 1e-9)):
            raise StudyError("model_file: expected a finite symmetric correlation matrix with a "
                             "unit diagonal and entries in [-1, 1]")
        if scale not in SCALES:
            raise StudyError(f"model_file: settings.parameter_scale: expected one of "
                             f"{list(SCALES)}, got {scale!r}")
        self.scale = scale
        self.params = params
        self._free = resolve_free(self.names, params) if params is not None else None
        self._factor = _factor(0.5 * (c + c.T))
        self.n_draws = 0
        self.n_rejected = 0

    @classmethod
    def from_file(cls, path: str) -> "IdentifiedDistribution":
        """The distribution of the grey-box model file ``path`` (StudyError for any other file)."""
        model = load_model(path)
        if not isinstance(model, GreyBoxModel):
            raise StudyError(f"model_file: expected a grey-box model file (with a covariance of "
                             f"the physical parameters), got {type(model).__name__} from {path}")
        if (model.settings or {}).get("converged") is False:
            raise StudyError(f"model_file: {path} is marked unconverged: its covariance describes no "
                             f"optimum, so draws from it would mean nothing (refit with more "
                             f"--max-evaluations or --starts)")
        names = tuple(model.estimates)
        missing = [n for n in names if n not in model.std_errors]
        if missing:
            raise StudyError(f"model_file: no standard error for {missing[0]!r} in {path}")
        scale = (model.settings or {}).get("parameter_scale", "log")
        return cls(names, [model.estimates[n] for n in names],
                   [model.std_errors[n] for n in names], model.correlation,
                   scale=scale, params=model.params)

    @property
    def relative_std(self) -> np.ndarray:
        """Standard errors relative to the estimates [-] (the std of log v on the log scale)."""
        return self.std_errors / np.abs(self.estimates)

    def transform(self, z: np.ndarray) -> np.ndarray:
        """Values [SI] of standard-normal deviates ``z`` (..., p) with correlation ``R``."""
        z = np.asarray(z, dtype=float)
        if self.scale == "log":
            return self.estimates * np.exp(self.relative_std * z)
        return self.estimates + self.std_errors * z

    def _valid(self, x: np.ndarray) -> bool:
        if not (np.all(np.isfinite(x)) and np.all(np.sign(x) == np.sign(self.estimates))):
            return False
        if self.params is None:
            return True
        try:
            apply_to_params(self.params, self._free, x)
        except ValueError:          # ParameterError: the plant refuses the value
            return False
        return True

    def draw(self, rng: np.random.Generator) -> tuple[dict[str, float], int]:
        """One valid draw from ``rng`` and the number of invalid draws rejected before it."""
        for attempt in range(MAX_ATTEMPTS):
            x = self.transform(self._factor @ rng.standard_normal(len(self.names)))
            if self._valid(x):
                self.n_draws += 1
                self.n_rejected += attempt
                return {n: float(v) for n, v in zip(self.names, x)}, attempt
        raise StudyError(f"model_file: {MAX_ATTEMPTS} draws of {list(self.names)} in a row were "
                         f"not valid plant parameters (non-positive or refused by the parameter "
                         f"set); the relative standard errors {self.relative_std.tolist()} are "
                         f"too wide for a Monte-Carlo study")

    def describe(self) -> dict[str, Any]:
        """The distribution and the draws so far (JSON types)."""
        return {"names": list(self.names), "scale": self.scale,
                "estimates": self.estimates.tolist(), "std_errors": self.std_errors.tolist(),
                "relative_std": self.relative_std.tolist(),
                "correlation": self.correlation.tolist(), "max_attempts": MAX_ATTEMPTS,
                "n_draws": self.n_draws, "n_rejected": self.n_rejected}

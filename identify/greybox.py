"""Grey-box estimation of the plant's physical parameters by simulation-error minimisation.

:class:`GreyBoxFit` frees some parameters of a :class:`~tlw.plant.params.PlantParams` (short
names in :data:`~tlw.identify.greybox_params.FREE_PARAMETERS`) and fits them to stand records
by minimising the weighted free-run simulation errors of the chosen outputs of all records,
simulated with the compiled plant model.

- **Parameters** are varied as theta = log(v / v0): they keep their sign and are all scaled
  alike. Bounds default to [v0 / 10, 10 v0].
- **Residuals**: (y_sim - y_measured) * w for every output of every record, w = 1/sigma of
  the channel with sigma = sqrt(noise^2 + quantum^2 / 12) from the stand parameters of
  ``params0`` (sensor noise plus the uniform rounding error of the encoder or ADC).
- **Initial state** of each record: by default (``initial="steady"``) the holding steady
  state of the parameters being tried at the record's initial stroke (a record that starts
  at rest). The initial stroke starts at the first recorded sample and, when a position is
  fitted, is estimated with the parameters (a nuisance unknown per record, within +-1 mm): a
  start fixed at one noisy sample would offset the whole stroke trace by up to a noise
  sigma, and a Savitzky-Golay estimate at the first sample is biased by micrometres when
  the record starts moving. ``initial="record"`` (records that start moving) estimates the
  initial stroke, rate and pressures, starting from the record; see
  :mod:`tlw.identify.greybox_engine`.
- **Optimiser**: :func:`scipy.optimize.least_squares` (trust-region reflective, bounds) over
  growing horizons (the first :data:`HORIZON_S` seconds of every record, then
  :data:`HORIZON_GROWTH` times longer, up to the whole records). The Jacobian is by forward
  differences in theta, step sqrt(rtol); all its variants (every free parameter over all
  records, every initial-state unknown over its own record) are simulated in one parallel
  batch call (:func:`tlw.plant.integrate.integrate_batch`); the unperturbed variant is reused from the residual evaluation at the same point.
  With ``n_starts > 1`` further starts are drawn log-uniformly within +-30 % of ``params0``
  (seeded by ``random_state``) and the lowest cost is kept.
- **Uncertainty** at the optimum, in the physical parameters (chain rule from theta), and
  identifiability warnings that name the parameters: see :mod:`tlw.identify.greybox_stats`.

Which mass: the plant has one mechanical degree of freedom with the mass
M(S) = I_s + I_0 k3(S)^2 on the stroke. I_0 k3^2 is 82-87 % of it, and k3^2 changes by 56 %
over the whole stroke but by only about 2 % over the 0.1 m that typical records travel about
mid-stroke, so such records determine I_s and I_0 as a pair with |rho| > 0.998 (warned).
Free ``"link_inertia"`` with ``"piston_mass"`` fixed (the default choice of the tests and the
benchmark), or ``"equivalent_mass"``, M at mid-stroke with the ratio I_0 / I_s kept.

>>> fit = GreyBoxFit(("extend", "capacity"))
>>> fit.free, fit.n_starts
(('extend', 'capacity'), 1)
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from tlw.identify.experiment import IdentificationError
from tlw.identify.greybox_engine import FAILED, OUTPUTS, Records, ResidualEngine
from tlw.identify.greybox_params import FREE_PARAMETERS, apply_to_params, resolve_free
from tlw.identify.greybox_stats import uncertainty
from tlw.identify.threads import single_blas_thread
from tlw.plant.params import PlantParams

__all__ = ["GreyBoxFit", "OUTPUTS", "FREE_PARAMETERS"]

#: Relative cost reduction at which the fit stops: with weights 1/sigma the cost is about N/2,
#: so this is a change of the chi-square far below 1 (the estimates move << 1 std error).
FTOL = 1e-8
#: First fitting horizon [s] and its growth factor per stage (see ``GreyBoxFit._one_start``).
HORIZON_S = 5.0
HORIZON_GROWTH = 4
#: Residual variance (weights 1/sigma) above which the fit is reported as a misfit.
MAX_RESIDUAL_VARIANCE = 4.0
_START_SPREAD = math.log(1.3)


class GreyBoxFit:
    """Fit physical parameters of the nonlinear plant to stand records (simulation error).

    Parameters
    ----------
    free : tuple of str
        Names of the free parameters (see :data:`FREE_PARAMETERS`), e.g.
        ``("open_resistance_1", "capacity_1", "viscous_friction")``.
    outputs : tuple of str
        Channels fitted: ``"stroke_m"`` (or ``"piston_position_m"``), ``"pressure_1_Pa"``,
        ``"pressure_2_Pa"``.
    weights : mapping or sequence of float, optional
        Weight of each output [1/unit]; default 1/sigma from the stand parameters of
        ``params0`` (noise and quantisation).
    bounds : mapping of name to (low, high) [SI], optional
        Bounds of some free parameters (same sign as the initial value); default
        [v0 / 10, 10 v0].
    n_starts : int
        Number of starts (the first at ``params0``, the others seeded perturbations).
    rtol : float
        Relative tolerance of the simulator.
    initial : {"steady", "record"}
        How each record's initial state is formed (see the module docstring).
    random_state : int
        Seed of the perturbed starts.
    max_nfev : int
        Residual evaluations per start and horizon stage.

    Attributes (after fit)
    ----------------------
    params_ : PlantParams with the estimates
    estimates_ : dict name -> value [SI]
    std_errors_ : dict name -> std error [SI]
    correlation_ : (p, p) ndarray, in the order of ``free``
    confidence_intervals_ : dict name -> (low, high), 95 % [SI]
    covariance_ : (p, p) ndarray [SI^2]
    warnings_ : list of str (identifiability, bounds, convergence)
    cost_ : float, 1/2 sum of squared weighted residuals at the optimum
    n_evaluations_ : int, record simulations run (one record under one parameter variant)
    converged_ : bool
    initial_values_ : dict name -> initial value [SI]
    initial_states_ : (n_records, 4) ndarray, stroke [m], rate [m/s], p1, p2 [Pa] at the start
    start_states_ : tuple of (N_STATES,) ndarray, the whole initial state of each record (what
        a simulation of the fitted plant starts from)
    residual_variance_ : float, s^2 of the weighted residuals (about 1 for a model that fits)
    """

    def __init__(self, free=("open_resistance_1",), *, outputs=("stroke_m", "pressure_1_Pa", "pressure_2_Pa"),
                 weights=None, bounds=None, n_starts=1, rtol=1e-7, initial="steady",
                 random_state=0, max_nfev=60):
        self.free = free
        self.outputs = outputs
        self.weights = weights
        self.bounds = bounds
        self.n_starts = n_starts
        self.rtol = rtol
        self.initial = initial
        self.random_state = random_state
        self.max_nfev = max_nfev

    # ------------------------------------------------------------------ settings
    def _check_settings(self, params0):
        if not isinstance(params0, PlantParams):
            raise IdentificationError(f"params0: expected PlantParams, got {type(params0).__name__}")
        outputs = tuple(self.outputs) if not isinstance(self.outputs, str) else (self.outputs,)
        bad = [o for o in outputs if o not in OUTPUTS]
        if not outputs or bad or len(set(outputs)) != len(outputs) or \
                {"stroke_m", "piston_position_m"} <= set(outputs):
            raise IdentificationError(f"outputs: expected distinct names from {list(OUTPUTS)} "
                                      f"(one position channel), got {list(outputs)}")
        if not (isinstance(self.n_starts, int) and self.n_starts >= 1):
            raise IdentificationError(f"n_starts: expected an integer >= 1, got {self.n_starts!r}")
        if not (isinstance(self.rtol, float) and 1e-13 <= self.rtol <= 1e-2):
            raise IdentificationError(f"rtol: expected a float in [1e-13, 1e-2], got {self.rtol!r}")
        if self.initial not in ("steady", "record"):
            raise IdentificationError(f"initial: expected 'steady' or 'record', got {self.initial!r}")
        if not (isinstance(self.max_nfev, int) and self.max_nfev >= 1):
            raise IdentificationError(f"max_nfev: expected an integer >= 1, got {self.max_nfev!r}")
        return outputs

    def _weights(self, outputs, stand) -> np.ndarray:
        if self.weights is None:
            pos = math.hypot(stand.position_noise_m, stand.position_quantum_m / math.sqrt(12.0))
            prs = math.hypot(stand.pressure_noise_Pa, stand.pressure_quantum_Pa / math.sqrt(12.0))
            return np.array([1.0 / (pos if OUTPUTS[o] == 0 else prs) for o in outputs])
        w = self.weights
        if hasattr(w, "keys"):
            missing = [o for o in outputs if o not in w]
            if missing or set(w) - set(outputs):
                raise IdentificationError(f"weights: expected one per output {list(outputs)}, got {list(w)}")
            w = [w[o] for o in outputs]
        w = np.asarray(w, dtype=float)
        if w.shape != (len(outputs),) or not np.all(np.isfinite(w) & (w > 0)):
            raise IdentificationError(f"weights: expected {len(outputs)} positive numbers, "
                                      f"got {self.weights!r}")
        return w

    def _theta_bounds(self, free) -> tuple[np.ndarray, np.ndarray]:
        lo = np.full(len(free), -math.log(10.0))
        hi = -lo
        given = {} if self.bounds is None else dict(self.bounds)
        unknown = set(given) - {f.name for f in free}
        if unknown:
            raise IdentificationError(f"bounds: {sorted(unknown)} are not free parameters")
        for i, f in enumerate(free):
            if f.name not in given:
                continue
            b = tuple(float(x) for x in given[f.name])
            ratios = [x / f.initial for x in b]
            if len(b) != 2 or not (min(ratios) > 0 and min(ratios) < 1 < max(ratios)):
                raise IdentificationError(f"bounds[{f.name!r}]: expected (low, high) around the "
                                          f"initial value {f.initial:.6g}, same sign, got {b}")
            lo[i], hi[i] = math.log(min(ratios)), math.log(max(ratios))
        return lo, hi

    # ------------------------------------------------------------------ fit
    @single_blas_thread()     # BLAS threads would spin against the parallel simulations
    def fit(self, stand_records, params0: PlantParams) -> "GreyBoxFit":
        """Estimate the free parameters from ``stand_records`` (list of StandData or
        Experiment, each with ``command_V`` and the outputs), starting from ``params0``.

        Returns ``self``. Raises :class:`IdentificationError` for bad settings or data.
        """
        outputs = self._check_settings(params0)
        free = resolve_free(self.free if isinstance(self.free, str) else tuple(self.free), params0)
        data = Records(stand_records, outputs, params0)
        idx = np.array([OUTPUTS[o] for o in outputs])
        engine = ResidualEngine(data, free, params0, self._weights(outputs, params0.stand), idx,
                                self.rtol, self.initial,
                                fd_step=min(max(math.sqrt(self.rtol), 1e-6), 1e-3))
        lo, hi = self._theta_bounds(free)
        n_x = len(free) + engine.n_nuisance
        half = np.array([n[4] for n in engine.nuisance])
        lo, hi = np.r_[lo, -half], np.r_[hi, half]
        rng = np.random.default_rng(self.random_state)
        best, runs = None, []
        for k in range(self.n_starts):
            x0 = np.zeros(n_x)
            if k:
                x0[:len(free)] = rng.uniform(-_START_SPREAD, _START_SPREAD, len(free))
            res = self._one_start(engine, np.clip(x0, lo + 1e-9, hi - 1e-9), lo, hi,
                                  max(int(round(HORIZON_S / data.dt)), 2), max(data.n))
            runs.append(res)
            if res is not None and (best is None or res.cost < best.cost):
                best = res
        if best is None:
            raise IdentificationError("fit: no start could be simulated; check params0 and the records")
        # least_squares returns the residuals and the Jacobian at its solution.
        return self._finish(free, engine, best, runs, best.jac, best.fun, lo, hi, params0)

    def _one_start(self, engine, x0, lo, hi, n_first, n_full):
        """least_squares over growing horizons: the first n_first samples (HORIZON_S seconds)
        of every record, then HORIZON_GROWTH times longer, up to the whole records (n_full).
        The short horizons are cheap and less nonlinear (a wrong parameter has had less time
        to drift the stroke); the last one starts close to its optimum and needs only a few
        iterations. Returns the last stage's result, or None if x0 cannot be simulated."""
        n = n_first
        horizons = []
        while n < n_full:
            horizons.append(n)
            n *= HORIZON_GROWTH
        horizons.append(n_full)
        res = None
        for n in horizons:
            engine.set_horizon(n)
            if np.all(engine.fun(x0) == FAILED):
                return None
            res = least_squares(engine.fun, x0, jac=engine.jac, bounds=(lo, hi), method="trf",
                                x_scale=1.0, ftol=FTOL, xtol=1e-10, gtol=1e-10,
                                max_nfev=self.max_nfev)
            x0 = res.x
        return res

    def _finish(self, free, engine, best, runs, jac, r, lo, hi, params0):
        p, q = len(free), engine.n_nuisance
        names = tuple(f.name for f in free) + engine.nuisance_names()
        starts = engine.starts(best.x)
        values = np.r_[engine.values(best.x), [starts[k, i] for k, i, *_ in engine.nuisance]]
        unc = uncertainty(jac, r, values, names, n_nuisance=q,
                          dv_dtheta=np.r_[values[:p], [n[2] for n in engine.nuisance]])
        warnings = list(unc.warnings)
        at_bound = (best.x <= lo + 1e-6) | (best.x >= hi - 1e-6)
        for i in np.flatnonzero(at_bound):
            if i < p:
                warnings.append(f"parameter {names[i]!r} ended at its bound ({values[i]:.6g}); "
                                f"the estimate and its std error are not reliable")
            else:
                warnings.append(f"the {names[i]} ended at the bound of its search range "
                                f"({values[i]:.6g}): the model does not fit the start of the record")
        if self.weights is None and unc.residual_variance > MAX_RESIDUAL_VARIANCE:
            warnings.append(f"residual variance {unc.residual_variance:.3g} (about 1 expected with "
                            f"weights 1/sigma): the model misfit exceeds the noise, and the std "
                            f"errors, scaled by it, describe a misfit rather than noise")
        if best.status <= 0:
            warnings.append(f"least_squares did not converge: {best.message}")
        names, values = names[:p], values[:p]
        self.free_ = free
        self.params_ = apply_to_params(params0, free, values)
        self.estimates_ = dict(zip(names, values.tolist()))
        self.initial_values_ = {f.name: f.initial for f in free}
        self.std_errors_ = dict(zip(names, unc.std_errors[:p].tolist()))
        self.correlation_ = unc.correlation[:p, :p]
        self.covariance_ = unc.covariance[:p, :p]
        self.confidence_intervals_ = {n: (float(a), float(b)) for n, (a, b) in zip(names, unc.intervals)}
        starts = [engine.initial_state(best.x, k) for k in range(len(engine.sizes))]
        self.initial_states_ = np.array([y[:4] for y in starts])
        self.start_states_ = tuple(np.array(y, float) for y in starts)
        self.residual_variance_ = unc.residual_variance
        self.warnings_ = warnings
        self.cost_ = float(0.5 * r @ r)
        self.n_evaluations_ = int(engine.n_variants)
        self.n_batch_calls_ = int(engine.n_calls)
        self.n_residuals_ = int(r.size)
        self.converged_ = bool(best.status > 0)
        self.start_costs_ = [None if s is None else float(s.cost) for s in runs]
        return self

    def summary(self) -> pd.DataFrame:
        """One row per free parameter: parameter, unit, initial, estimate, std error,
        relative std error % (all SI)."""
        if not hasattr(self, "estimates_"):
            raise IdentificationError("summary: call fit first")
        rows = []
        for f in self.free_:
            est, se = self.estimates_[f.name], self.std_errors_[f.name]
            rows.append({"parameter": f.name, "unit": f.unit, "initial": f.initial, "estimate": est,
                         "std error": se, "relative std error %": 100.0 * se / abs(est)})
        return pd.DataFrame(rows)

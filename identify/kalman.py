"""State and joint state-parameter estimation on the nonlinear plant (EKF and UKF, filterpy).

The filter's state is the plant's ``[stroke_m, stroke_rate_m_per_s, pressure_1_Pa,
pressure_2_Pa]`` (plus the spool states when the valve has spool dynamics), augmented by any
parameters to ``estimate`` as random-walk states (e.g. the payload at D, ``payload_kg``, in
slot ``P_M_PAYLOAD`` of the parameter vector). The transition is one sample of the compiled
plant with the command held (zero-order hold): :func:`tlw.plant.integrate.integrate` over a
two-sample command, with the parameter vector of :func:`tlw.plant.layout.pack` and the
augmented values written into their slots. The measurement is the chosen channels with the
stand's noise: variance ``noise^2 + quantum^2 / 12`` (Gaussian noise plus uniform rounding;
Widrow & Kollar, Quantization Noise, 2008, ch. 4).

- ``method="ukf"``: :class:`filterpy.kalman.UnscentedKalmanFilter` with
  :class:`~filterpy.kalman.MerweScaledSigmaPoints` (Wan & van der Merwe 2000), default
  alpha = 1, beta = 2, kappa = 0: all covariance weights positive, so the predicted
  covariance stays positive semidefinite.
- ``method="ekf"``: :class:`filterpy.kalman.ExtendedKalmanFilter` with the transition's
  Jacobian by central differences (2 n extra plant steps a sample); the measurement is linear.

Internally the filters run on states divided by fixed scales (1 mm, 10 mm/s, 1 MPa, ...): the
covariance of raw SI states spans 1e-14 (m^2) to 1e12 (Pa^2), beyond what a Cholesky
factorisation resolves in double precision. Pressures are kept physical: never below absolute
zero (gauge -p_atm) nor above three times the supply (the intensification bound of a
differential cylinder with an overrunning load), and estimated parameters stay in their range.

One verb is shared with the controllers: at sample k call ``step(u_prev_V, z_k)`` with the
command held since the previous sample, then choose the next command from the returned state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import pandas as pd
import scipy.linalg
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.plant.integrate import METHODS, STATUS_OK, integrate
from tlw.plant.layout import (N_STATES, P_F_COULOMB, P_F_EXT, P_M_PAYLOAD, P_R_S, P_SE_G,
                              STATE_NAMES, pack)
from tlw.plant.operating import steady_state
from tlw.plant.params import PlantParams
from tlw.plant.standdata import StandData
from tlw.plant.frozen_mapping import FrozenMapping

__all__ = ["PlantStateEstimator", "EstimationResult", "EstimationError", "ESTIMABLE",
           "MEASURABLE", "DEFAULT_PROCESS_NOISE", "DEFAULT_INITIAL_STD"]


class EstimationError(IdentificationError):
    """The filter cannot go on (integration failure, a covariance that is not finite)."""


#: Parameters that can be estimated: name -> (slot, scale, lower bound).
ESTIMABLE: Mapping[str, tuple[int, float, float]] = FrozenMapping({
    "payload_kg": (P_M_PAYLOAD, 100.0, 0.0),
    "coulomb_friction_N": (P_F_COULOMB, 100.0, 0.0),
    "viscous_friction_N_s_per_m": (P_R_S, 1000.0, 0.0),
    "external_force_N": (P_F_EXT, 1000.0, -math.inf),
    "gravity_moment_N_m": (P_SE_G, 1000.0, -math.inf),
})
#: Measurable channels: stand column -> index in the plant state.
MEASURABLE: Mapping[str, int] = FrozenMapping({"stroke_m": 0, "pressure_1_Pa": 2, "pressure_2_Pa": 3})
_SCALE = dict(zip(STATE_NAMES, (1e-3, 1e-2, 1e6, 1e6, 0.1, 10.0)))
#: Process noise, standard deviation per sample of each state's random increment. Chosen for
#: a model that is right to a few per cent: 1e-4 m/s a sample is 0.1 m/s^2 of unexplained
#: acceleration (about 50 N on the ~500 kg reduced mass), 2 kPa a sample is a flow error of
#: 6e-6 m^3/s (0.35 l/min) on C = 2.9e-12 m^3/Pa.
DEFAULT_PROCESS_NOISE: Mapping[str, float] = FrozenMapping({
    "stroke_m": 1e-8, "stroke_rate_m_per_s": 1e-4, "pressure_1_Pa": 2e3, "pressure_2_Pa": 2e3,
    "spool_opening": 1e-3, "spool_rate_per_s": 1.0, "payload_kg": 0.5,
    "coulomb_friction_N": 2.0, "viscous_friction_N_s_per_m": 5.0, "external_force_N": 5.0,
    "gravity_moment_N_m": 5.0})
#: Default initial standard deviations (diagonal of P0) [units of each state].
DEFAULT_INITIAL_STD: Mapping[str, float] = FrozenMapping({
    "stroke_m": 1e-5, "stroke_rate_m_per_s": 1e-2, "pressure_1_Pa": 1e6, "pressure_2_Pa": 1e6,
    "spool_opening": 0.05, "spool_rate_per_s": 5.0, "payload_kg": 200.0,
    "coulomb_friction_N": 300.0, "viscous_friction_N_s_per_m": 1000.0,
    "external_force_N": 1000.0, "gravity_moment_N_m": 1000.0})
_N_PLANT = {"none": 4, "first": 5, "second": 6}


def _robust_sqrt(P: np.ndarray) -> np.ndarray:
    """Upper factor U with U'U = P (filterpy's convention); eigen-decomposition if Cholesky
    fails on a covariance that round-off left slightly indefinite."""
    try:
        return scipy.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(0.5 * (P + P.T))
        return np.sqrt(np.clip(w, 0.0, None))[:, None] * v.T


class _EKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear state prediction (its hook ``predict_x``)."""

    def predict_x(self, u=0):
        self.x = self._x_pred


@dataclass(frozen=True, eq=False)
class EstimationResult:
    """A filtered run, time-first [SI units]. Arrays are read-only.

    Attributes
    ----------
    time_s : (n,) sample instants [s]
    command_V : (n,) command held from each instant on [V]
    state_names : names of the filter's states (plant states, then estimated parameters)
    states : (n, n_x) filtered estimates x(k|k)
    std : (n, n_x) their standard deviations, sqrt(diag P(k|k))
    measured : names of the measured channels
    measurements : (n, n_z) the measurements
    innovations : (n, n_z) z(k) - h(x(k|k-1))
    innovation_std : (n, n_z) sqrt(diag S(k)), the innovations' predicted standard deviation
    settings : the estimator's settings and the mean time per step
    """

    time_s: np.ndarray
    command_V: np.ndarray
    state_names: tuple[str, ...]
    states: np.ndarray
    std: np.ndarray
    measured: tuple[str, ...]
    measurements: np.ndarray
    innovations: np.ndarray
    innovation_std: np.ndarray
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("time_s", "command_V", "states", "std", "measurements", "innovations",
                     "innovation_std"):
            a = np.array(getattr(self, name), dtype=float)
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        object.__setattr__(self, "settings", FrozenMapping(dict(self.settings)))
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "measured", tuple(self.measured))

    def state(self, name: str) -> np.ndarray:
        """One estimated state by name, shape (n,)."""
        try:
            return self.states[:, self.state_names.index(name)]
        except ValueError:
            raise KeyError(f"unknown state {name!r}; expected one of {list(self.state_names)}") from None

    def to_pandas(self) -> pd.DataFrame:
        """Time, command, estimates (``<name>``), their std (``<name>_std``) and innovations."""
        cols = {"time_s": self.time_s, "command_V": self.command_V}
        for i, name in enumerate(self.state_names):
            cols[name] = self.states[:, i]
            cols[name + "_std"] = self.std[:, i]
        for i, name in enumerate(self.measured):
            cols[name + "_innovation"] = self.innovations[:, i]
        return pd.DataFrame(cols)


class PlantStateEstimator:
    """Kalman filter (UKF or EKF) of the nonlinear plant's states and chosen parameters.

    Parameters
    ----------
    params : PlantParams
        The filter's model (nominal values of the estimated parameters).
    method : {"ukf", "ekf"}
    measured : tuple of str
        Measured channels, some of ``MEASURABLE``: ``("stroke_m",)`` or
        ``("stroke_m", "pressure_1_Pa", "pressure_2_Pa")``.
    sample_time_s : float, optional
        Sample interval [s]; default the stand's ``1 / sample_rate_Hz``.
    process_noise : mapping or array, optional
        Per-sample standard deviations by state name overriding ``DEFAULT_PROCESS_NOISE``, or
        the full (n_x, n_x) covariance Q in SI units.
    measurement_noise : mapping, optional
        Standard deviations by channel [m, Pa] overriding the stand's.
    estimate : tuple of str
        Parameters to estimate, some of ``ESTIMABLE``, e.g. ``("payload_kg",)``.
    rtol : float
        Relative tolerance of the integrator for one transition.
    integrator : {"bs23", "dp45"}
    alpha, beta, kappa : float
        Sigma-point spread of the UKF (Merwe scaled points).

    Notes
    -----
    ``__init__`` only stores the settings; :meth:`initialise` validates them and builds the
    filter. Attributes set there end in ``_``: ``state_names_``, ``filter_``, and the current
    estimate ``x_`` (n_x,), ``P_`` (n_x, n_x) in SI units.
    """

    def __init__(self, params: PlantParams, *, method: str = "ukf",
                 measured: tuple[str, ...] = ("stroke_m",), sample_time_s: float | None = None,
                 process_noise: Mapping[str, float] | np.ndarray | None = None,
                 measurement_noise: Mapping[str, float] | None = None,
                 estimate: tuple[str, ...] = (), rtol: float = 1e-6, integrator: str = "bs23",
                 alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0) -> None:
        self.params = params
        self.method = method
        self.measured = measured
        self.sample_time_s = sample_time_s
        self.process_noise = process_noise
        self.measurement_noise = measurement_noise
        self.estimate = estimate
        self.rtol = rtol
        self.integrator = integrator
        self.alpha = alpha
        self.beta = beta
        self.kappa = kappa

    # ------------------------------------------------------------------ set-up
    def _validate(self) -> None:
        if not isinstance(self.params, PlantParams):
            raise IdentificationError(f"params: expected PlantParams, got {type(self.params).__name__}")
        if self.method not in ("ukf", "ekf"):
            raise IdentificationError(f"method: expected 'ukf' or 'ekf', got {self.method!r}")
        measured = tuple(self.measured)
        bad = [m for m in measured if m not in MEASURABLE]
        if not measured or bad or len(set(measured)) != len(measured):
            raise IdentificationError(f"measured: expected distinct channels among "
                                      f"{list(MEASURABLE)}, got {list(measured)}")
        estimate = tuple(self.estimate)
        bad = [e for e in estimate if e not in ESTIMABLE]
        if bad or len(set(estimate)) != len(estimate):
            raise IdentificationError(f"estimate: expected distinct names among {list(ESTIMABLE)}, "
                                      f"got {list(estimate)}")
        if self.integrator not in METHODS:
            raise IdentificationError(f"integrator: expected one of {list(METHODS)}, got {self.integrator!r}")
        if not (float(self.alpha) > 0 and float(self.beta) >= 0):
            raise IdentificationError(f"alpha, beta: expected alpha > 0 and beta >= 0, got "
                                      f"{self.alpha!r}, {self.beta!r}")
        if not (1e-12 <= float(self.rtol) <= 1e-3):
            raise IdentificationError(f"rtol: expected a value in [1e-12, 1e-3], got {self.rtol!r}")
        dt = 1.0 / self.params.stand.sample_rate_Hz if self.sample_time_s is None else float(self.sample_time_s)
        if not (math.isfinite(dt) and dt > 0):
            raise IdentificationError(f"sample_time_s: expected a positive interval, got {self.sample_time_s!r}")
        self._dt = dt
        self._measured = measured
        self._estimate = estimate
        n_plant = _N_PLANT[self.params.valve.spool_model]
        self._n_plant = n_plant
        self.state_names_ = STATE_NAMES[:n_plant] + estimate
        self._scale = np.array([_SCALE[s] for s in STATE_NAMES[:n_plant]]
                               + [ESTIMABLE[e][1] for e in estimate])
        self._slots = [ESTIMABLE[e][0] for e in estimate]
        self._lower = [ESTIMABLE[e][2] for e in estimate]
        self._h_index = np.array([MEASURABLE[m] for m in measured])
        self._p = pack(self.params)
        sup = self.params.supply
        self._p_bounds = (-sup.atmospheric_pressure_Pa, 3.0 * sup.supply_pressure_Pa)
        self._Q = self._process_covariance()
        self._R = self._measurement_covariance()

    def _process_covariance(self) -> np.ndarray:
        n = len(self.state_names_)
        q = self.process_noise
        if q is not None and not isinstance(q, Mapping):
            Q = np.array(q, dtype=float)
            if Q.shape != (n, n) or not np.all(np.isfinite(Q)) or not np.allclose(Q, Q.T):
                raise IdentificationError(f"process_noise: expected a symmetric ({n}, {n}) covariance "
                                          f"for states {list(self.state_names_)}, got shape {Q.shape}")
            return Q
        std = dict(DEFAULT_PROCESS_NOISE)
        if q is not None:
            unknown = sorted(set(q) - set(self.state_names_))
            if unknown:
                raise IdentificationError(f"process_noise: unknown state(s) {unknown}; expected some "
                                          f"of {list(self.state_names_)}")
            std.update({k: float(v) for k, v in q.items()})
        values = np.array([std[s] for s in self.state_names_])
        if not np.all(np.isfinite(values) & (values >= 0)):
            raise IdentificationError(f"process_noise: expected non-negative standard deviations, got {values}")
        return np.diag(values ** 2)

    def _measurement_covariance(self) -> np.ndarray:
        st = self.params.stand
        std = {"stroke_m": math.hypot(st.position_noise_m, st.position_quantum_m / math.sqrt(12.0))}
        p = math.hypot(st.pressure_noise_Pa, st.pressure_quantum_Pa / math.sqrt(12.0))
        std.update(pressure_1_Pa=p, pressure_2_Pa=p)
        if self.measurement_noise is not None:
            unknown = sorted(set(self.measurement_noise) - set(self._measured))
            if unknown:
                raise IdentificationError(f"measurement_noise: unknown channel(s) {unknown}; "
                                          f"expected some of {list(self._measured)}")
            std.update({k: float(v) for k, v in self.measurement_noise.items()})
        values = np.array([std[m] for m in self._measured])
        if not np.all(np.isfinite(values) & (values > 0)):
            raise IdentificationError(f"measurement_noise: expected positive standard deviations, got {values}")
        return np.diag(values ** 2)

    def initial_state(self, stroke_m: float) -> np.ndarray:
        """The holding steady state (valve centred) of the nominal model at ``stroke_m`` [m],
        with the nominal values of the estimated parameters: a default ``x0``."""
        self._validate()
        op = steady_state(self.params, float(stroke_m), 0.0).state()
        return np.r_[op[:self._n_plant], [self._p[s] for s in self._slots]]

    def initialise(self, x0, P0=None) -> "PlantStateEstimator":
        """Validate the settings and start the filter at the prior ``x0`` (n_x,) [SI] with
        covariance ``P0`` ((n_x, n_x), or (n_x,) variances; default ``DEFAULT_INITIAL_STD``^2)
        at the instant of the first measurement. Returns self."""
        self._validate()
        n = len(self.state_names_)
        x0 = np.array(x0, dtype=float).reshape(-1)
        if x0.shape != (n,) or not np.all(np.isfinite(x0)):
            raise IdentificationError(f"x0: expected {n} finite values for {list(self.state_names_)}, "
                                      f"got shape {x0.shape}")
        if P0 is None:
            P0 = np.diag([DEFAULT_INITIAL_STD[s] ** 2 for s in self.state_names_])
        P0 = np.array(P0, dtype=float)
        if P0.shape == (n,):
            P0 = np.diag(P0)
        if P0.shape != (n, n) or not np.all(np.isfinite(P0)) or not np.allclose(P0, P0.T):
            raise IdentificationError(f"P0: expected a symmetric ({n}, {n}) covariance or ({n},) "
                                      f"variances, got shape {P0.shape}")
        s = self._scale
        nz = len(self._measured)
        if self.method == "ukf":
            points = MerweScaledSigmaPoints(n, alpha=float(self.alpha), beta=float(self.beta),
                                            kappa=float(self.kappa), sqrt_method=_robust_sqrt)
            f = UnscentedKalmanFilter(n, nz, self._dt, hx=self._hx, fx=self._fx, points=points)
        else:
            f = _EKF(n, nz)
        f.x = self._physical_limits(x0.copy()) / s
        f.P = P0 / np.outer(s, s)
        f.Q = self._Q / np.outer(s, s)
        zs = s[self._h_index]
        f.R = self._R / np.outer(zs, zs)
        self._zscale = zs
        self._H = np.zeros((nz, n))
        self._H[np.arange(nz), self._h_index] = 1.0
        self._u2 = np.zeros(2)
        self._y6 = np.zeros(N_STATES)
        self.filter_ = f
        return self

    # ------------------------------------------------------------------ models (normalised)
    def _physical_limits(self, x: np.ndarray) -> np.ndarray:
        """Pressures into [-p_atm, 3 p_supply], parameters above their bounds (in place)."""
        lo, hi = self._p_bounds
        for i in (2, 3):
            if x[i] < lo:
                x[i] = lo
            elif x[i] > hi:
                x[i] = hi
        for j, bound in enumerate(self._lower, start=self._n_plant):
            if x[j] < bound:
                x[j] = bound
        return x

    def _fx(self, xn: np.ndarray, dt: float, u: float = 0.0) -> np.ndarray:
        """One sample of the plant from the normalised state ``xn`` with command ``u`` [V]."""
        x = self._physical_limits(xn * self._scale)
        np_ = self._n_plant
        y6 = self._y6
        y6[:] = 0.0
        y6[:np_] = x[:np_]
        p = self._p
        if self._slots:
            p = p.copy()
            p[self._slots] = x[np_:]
        self._u2[:] = u
        out, status, _, _ = integrate(y6, self._u2, dt, p, float(self.rtol), self.integrator)
        if status != STATUS_OK:
            raise EstimationError(f"transition: integration failed from state {x.tolist()} at "
                                  f"command {u} V (step size underflow)")
        x[:np_] = out[1, :np_]
        return x / self._scale

    def _hx(self, xn: np.ndarray) -> np.ndarray:
        return xn[self._h_index]

    def _jacobian(self, xn: np.ndarray, u: float) -> np.ndarray:
        n = xn.size
        J = np.empty((n, n))
        h = 1e-3                   # in normalised units: 1 um, 10 um/s, 1 kPa, 0.1 kg, ...
        for j in range(n):
            d = np.zeros(n)
            d[j] = h
            J[:, j] = (self._fx(xn + d, self._dt, u) - self._fx(xn - d, self._dt, u)) / (2 * h)
        return J

    # ------------------------------------------------------------------ the shared verbs
    def _check_ready(self) -> None:
        if not hasattr(self, "filter_"):
            raise IdentificationError("estimator: call initialise(x0, P0) before predict/update/step")

    def predict(self, u_V: float) -> np.ndarray:
        """Propagate over one sample with the command ``u_V`` [V] held; returns x(k+1|k)."""
        self._check_ready()
        u = float(u_V)
        if not math.isfinite(u):
            raise IdentificationError(f"u_V: expected a finite command, got {u_V!r}")
        f = self.filter_
        if self.method == "ukf":
            f.predict(u=u)
        else:
            f._x_pred = self._fx(f.x, self._dt, u)
            f.F = self._jacobian(f.x, u)
            f.predict()
        return self.x_

    def update(self, measurement) -> np.ndarray:
        """Correct with ``measurement``, the measured channels (n_z,) [m, Pa]; returns x(k|k)."""
        self._check_ready()
        z = np.array(measurement, dtype=float).reshape(-1)
        if z.shape != (len(self._measured),) or not np.all(np.isfinite(z)):
            raise IdentificationError(f"measurement: expected {len(self._measured)} finite values for "
                                      f"{list(self._measured)}, got {np.asarray(measurement).tolist()}")
        f = self.filter_
        zn = z / self._zscale
        if self.method == "ukf":
            f.update(zn)
        else:
            f.update(zn, lambda x: self._H, self._hx)
        f.x = self._physical_limits(f.x * self._scale) / self._scale
        f.P = 0.5 * (f.P + f.P.T)
        if not np.all(np.isfinite(f.P)):
            raise EstimationError("update: the covariance is no longer finite")
        return self.x_

    def step(self, u_V: float, measurement) -> np.ndarray:
        """Predict with the command ``u_V`` [V] held since the previous sample, then correct with
        this sample's ``measurement``. Returns the state estimate x(k|k) (n_x,) [SI]."""
        self.predict(u_V)
        return self.update(measurement)

    @property
    def x_(self) -> np.ndarray:
        """Current estimate (n_x,) in SI units (a copy)."""
        return self.filter_.x * self._scale

    @property
    def P_(self) -> np.ndarray:
        """Current covariance (n_x, n_x) in SI units (a copy)."""
        return self.filter_.P * np.outer(self._scale, self._scale)

    # ------------------------------------------------------------------ whole records
    def _arrays(self, data, measurements):
        if isinstance(data, StandData):
            missing = [c for c in ("command_V",) + self._measured if c not in data.columns]
            if missing:
                raise IdentificationError(f"stand record: expected columns {missing}, got {list(data.columns)}")
            if not np.isclose(1.0 / data.sample_rate_Hz, self._dt, rtol=1e-9):
                raise IdentificationError(f"stand record: sample time {1.0 / data.sample_rate_Hz} s, "
                                          f"the filter's {self._dt} s")
            return (data.time_s, data["command_V"], np.column_stack([data[c] for c in self._measured]))
        if isinstance(data, Experiment):
            missing = [c for c in self._measured if c not in data.output_names]
            if data.input_names[:1] != ("command_V",) or missing:
                raise IdentificationError(f"experiment: expected input command_V and outputs "
                                          f"{list(self._measured)}, got {data.input_names} and {data.output_names}")
            idx = [data.output_names.index(c) for c in self._measured]
            return data.time_s, data.u[:, 0], data.y[:, idx]
        u = np.array(data, dtype=float).reshape(-1)
        z = np.array(measurements, dtype=float)
        if z.ndim == 1:
            z = z[:, None]
        if z.shape != (u.size, len(self._measured)):
            raise IdentificationError(f"measurements: expected shape ({u.size}, {len(self._measured)}) "
                                      f"for {list(self._measured)}, got {z.shape}")
        return np.arange(u.size) * self._dt, u, z

    def run(self, data, measurements=None, *, x0=None, P0=None) -> EstimationResult:
        """Filter a whole record ``data``: a :class:`~tlw.plant.standdata.StandData`, an
        :class:`~tlw.identify.experiment.Experiment` (input ``command_V``), or a command
        array (n,) [V] with ``measurements`` (n, n_z). ``x0`` defaults to
        :meth:`initial_state` at the first measured stroke (or the nominal mid-stroke); ``x0``
        and the initial covariance ``P0`` go to :meth:`initialise`."""
        self._validate()
        t, u, z = self._arrays(data, measurements)
        if x0 is None:
            if "stroke_m" in self._measured:
                s0 = z[0, self._measured.index("stroke_m")]
            else:
                g = self.params.geometry
                s0 = g.mid_stroke_m
            x0 = self.initial_state(s0)
        self.initialise(x0, P0)
        n, nx, nz = u.size, len(self.state_names_), len(self._measured)
        xs, sd = np.empty((n, nx)), np.empty((n, nx))
        inn, inn_sd = np.empty((n, nz)), np.empty((n, nz))
        f = self.filter_
        start = time.perf_counter()
        for k in range(n):
            if k:
                self.predict(u[k - 1])
            xs[k] = self.update(z[k])
            sd[k] = np.sqrt(np.clip(np.diag(f.P), 0.0, None)) * self._scale
            inn[k] = np.asarray(f.y).reshape(-1) * self._zscale
            inn_sd[k] = np.sqrt(np.diag(f.S)) * self._zscale
        per_step = (time.perf_counter() - start) / n
        settings = {"method": self.method, "measured": self._measured, "estimate": self._estimate,
                    "sample_time_s": self._dt, "rtol": float(self.rtol), "integrator": self.integrator,
                    "time_per_step_s": per_step}
        return EstimationResult(t, u, self.state_names_, xs, sd, self._measured, z, inn, inn_sd,
                                settings)

"""Inverse-dynamics identification of a translating axis: mass, viscous and Coulomb friction.

The model of a drive pushing a load (the hydraulic piston, or the EMPS ball-screw axis):

    F(t) = M a(t) + F_v v(t) + F_c sign(v(t)) + F_0

is linear in (M, F_v, F_c, F_0): one least-squares problem (the IDIM-LS method of Gautier,
the reference model of Janot, Gautier & Brunot, "Data Set and Reference Models of EMPS", 2019).
The derivatives follow that reference's recipe (its ``Script_IDIM_LS.m``):

1. the position is low-passed by a zero-phase Butterworth filter (order 4, 100 Hz at 1 kHz:
   five times the 20 Hz position-loop bandwidth), so the filter has no lag and a flat band
   over the motion's spectrum;
2. velocity and acceleration are central differences of the filtered position (applied
   twice), which add no bias on the bang-bang acceleration: a Savitzky-Golay fit over a
   20 ms / 40 ms window flattens its steps and overstates the EMPS mass by 4.8 %
   (99.6 kg against the reference's 95.1 kg);
3. every column of the regression and the force are decimated alike (zero-phase Chebyshev I
   anti-alias filter, as MATLAB's ``decimate``): the force's noise above the kept band is
   removed and the samples left are less correlated. The filter's passband gain (0.05 dB
   ripple) scales both sides of the regression alike, so it does not bias the estimates.

No samples are dropped near v = 0: the filtered sign(v) column is kept whole, as the
reference does, because decimation needs the regression as a contiguous record.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal as _sig

from .experiment import IdentificationError

__all__ = ["AxisDynamics", "IdimSettings", "fit_axis_dynamics", "filtered_derivatives"]

NAMES = ("mass_kg", "viscous_friction_N_s_per_m", "coulomb_friction_N", "force_offset_N")

# MATLAB's decimate: Chebyshev I, order 8, 0.05 dB ripple, cut-off at 0.8 of the new Nyquist.
_DECIMATION_ORDER = 8
_DECIMATION_RIPPLE_DB = 0.05


@dataclass(frozen=True)
class IdimSettings:
    """How velocity and acceleration are derived and the regression is decimated.

    The defaults are the EMPS reference's (``Script_IDIM_LS.m`` of Janot et al. 2019, at 1 kHz).

    Parameters
    ----------
    cutoff_Hz : float
        -3 dB point of one pass of the Butterworth position filter [Hz], below Nyquist.
    filter_order : int
        Butterworth order of one pass (>= 1).
    decimation : int
        Keep every ``decimation``-th sample of the anti-alias-filtered regression (>= 1).
    trim_start_samples, trim_end_samples : int
        Samples dropped at each end before decimation, where the filter's and the central
        differences' edge effects sit. The reference drops the first 49 (``n_border = 50``
        in MATLAB's 1-based indexing) and keeps the end.
    """

    cutoff_Hz: float = 100.0
    filter_order: int = 4
    decimation: int = 10
    trim_start_samples: int = 49
    trim_end_samples: int = 0

    def __post_init__(self):
        if not (np.isfinite(self.cutoff_Hz) and self.cutoff_Hz > 0):
            raise IdentificationError(f"IdimSettings: cutoff_Hz: expected a positive number of Hz, "
                                      f"got {self.cutoff_Hz!r}")
        for name, minimum in (("filter_order", 1), ("decimation", 1),
                              ("trim_start_samples", 0), ("trim_end_samples", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
                raise IdentificationError(f"IdimSettings: {name}: expected an integer >= {minimum}, "
                                          f"got {value!r}")


@dataclass(frozen=True)
class AxisDynamics:
    """IDIM-LS estimates [SI units], their standard errors and the fit's residual.

    ``residual_rms_N`` and ``relative_error_percent`` (``100 ||F - F_model|| / ||F||``, the
    reference's figure of merit) are on the decimated regression of ``n_samples`` rows.

    Attributes
    ----------
    mass_kg : float
        Moving mass M [kg].
    viscous_friction_N_s_per_m : float
        Viscous friction F_v [N s/m].
    coulomb_friction_N, force_offset_N : float
        Coulomb friction F_c and force offset F_0 [N].
    std_errors : dict
        Standard error of each estimate by field name [SI].
    residual_rms_N, relative_error_percent, n_samples
        RMS residual [N], relative error [%] and rows of the regression.
    settings : IdimSettings
        The settings of the fit (filter and decimation).
    """

    mass_kg: float
    viscous_friction_N_s_per_m: float
    coulomb_friction_N: float
    force_offset_N: float
    std_errors: dict
    residual_rms_N: float
    relative_error_percent: float
    n_samples: int
    settings: IdimSettings = field(default_factory=IdimSettings)

    @property
    def parameters(self) -> np.ndarray:
        """(M [kg], F_v [N s/m], F_c [N], F_0 [N])."""
        return np.array([getattr(self, n) for n in NAMES])

    def force(self, velocity, acceleration) -> np.ndarray:
        """The model's force [N] for given velocity [m/s] and acceleration [m/s^2]."""
        return (self.mass_kg * np.asarray(acceleration) + self.viscous_friction_N_s_per_m * np.asarray(velocity)
                + self.coulomb_friction_N * np.sign(velocity) + self.force_offset_N)

    def force_relative_error_percent(self, position_m, force_N, dt_s: float) -> float:
        """``100 ||F - F_model|| / ||F||`` [%] on another record (the reference's cross-test).

        The record goes through the same derivatives and decimation as the fit's
        (``self.settings``); ``position_m`` [m] and ``force_N`` [N] are (n,) arrays sampled
        every ``dt_s`` [s].
        """
        x, y = _regression(position_m, force_N, dt_s, self.settings)
        return float(100 * np.linalg.norm(y - x @ self.parameters) / np.linalg.norm(y))


def filtered_derivatives(position_m, dt_s: float, cutoff_Hz: float = 100.0,
                         filter_order: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position [m], velocity [m/s], acceleration [m/s^2]), each (n,), of ``position_m`` (n,) [m]
    sampled every ``dt_s`` [s], low-passed at ``cutoff_Hz`` [Hz].

    Zero-phase Butterworth low-pass (``filtfilt`` with odd padding of ``3 * filter_order``
    samples, MATLAB's default) then central differences, one-sided at the two ends (the
    reference's ``diffcent.m``).
    """
    q = np.asarray(position_m, dtype=float).reshape(-1)
    dt = float(dt_s)
    if not (np.isfinite(dt) and dt > 0):
        raise IdentificationError(f"filtered_derivatives: dt_s: expected a positive sample time [s], got {dt_s!r}")
    nyquist_Hz = 0.5 / dt
    if not 0 < cutoff_Hz < nyquist_Hz:
        raise IdentificationError(f"filtered_derivatives: cutoff_Hz: expected in (0, {nyquist_Hz}) Hz, "
                                  f"got {cutoff_Hz}")
    pad = 3 * filter_order
    if q.size <= pad or not np.all(np.isfinite(q)):
        raise IdentificationError(f"filtered_derivatives: position_m: expected more than {pad} finite "
                                  f"samples, got {q.size}")
    b, a = _sig.butter(filter_order, cutoff_Hz / nyquist_Hz)
    q_f = _sig.filtfilt(b, a, q, padtype="odd", padlen=pad)
    v = _central_difference(q_f, dt)
    return q_f, v, _central_difference(v, dt)


def fit_axis_dynamics(position_m, force_N, dt_s: float, settings: IdimSettings | None = None) -> AxisDynamics:
    """IDIM-LS estimate from a measured position (n,) [m] and drive force (n,) [N].

    Parameters
    ----------
    position_m, force_N : array_like (n,)
        Measured position [m] and the force the drive applied [N], sampled every ``dt_s``.
    dt_s : float
        Sample time [s].
    settings : IdimSettings, optional
        Filter, trimming and decimation; the EMPS reference's by default.

    Returns
    -------
    AxisDynamics
    """
    settings = IdimSettings() if settings is None else settings
    if not isinstance(settings, IdimSettings):
        raise IdentificationError(f"fit_axis_dynamics: settings: expected IdimSettings, "
                                  f"got {type(settings).__name__}")
    x, y = _regression(position_m, force_N, dt_s, settings)
    theta, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = y - x @ theta
    s2 = float(resid @ resid) / (y.size - theta.size)
    std = np.sqrt(np.diag(s2 * np.linalg.inv(x.T @ x)))
    return AxisDynamics(*map(float, theta), dict(zip(NAMES, map(float, std))),
                        residual_rms_N=float(np.sqrt(np.mean(resid ** 2))),
                        relative_error_percent=float(100 * np.linalg.norm(resid) / np.linalg.norm(y)),
                        n_samples=int(y.size), settings=settings)


def _central_difference(y: np.ndarray, dt_s: float) -> np.ndarray:
    return np.r_[y[1] - y[0], 0.5 * (y[2:] - y[:-2]), y[-1] - y[-2]] / dt_s


def _decimate(x: np.ndarray, factor: int) -> np.ndarray:
    """Anti-alias filter the columns of x (n, k) and keep every factor-th row, the last kept
    (MATLAB's ``decimate`` alignment, so that the reference's figures are reproduced)."""
    if factor == 1:
        return x
    b, a = _sig.cheby1(_DECIMATION_ORDER, _DECIMATION_RIPPLE_DB, 0.8 / factor)
    y = _sig.filtfilt(b, a, x, axis=0, padtype="odd", padlen=3 * _DECIMATION_ORDER)
    first = (x.shape[0] - 1) % factor
    return y[first::factor]


def _regression(position_m, force_N, dt_s, settings: IdimSettings) -> tuple[np.ndarray, np.ndarray]:
    """Decimated observation matrix [a, v, sign v, 1] (m, 4) and force (m,) [N]."""
    q = np.asarray(position_m, dtype=float).reshape(-1)
    f = np.asarray(force_N, dtype=float).reshape(-1)
    s = settings
    n_min = s.trim_start_samples + s.trim_end_samples + max(10 * s.decimation, 3 * _DECIMATION_ORDER + 1)
    if q.shape != f.shape or q.size < n_min:
        raise IdentificationError(f"position and force: expected equal lengths >= {n_min}, "
                                  f"got {q.size} and {f.size}")
    if not np.all(np.isfinite(f)):
        raise IdentificationError("force_N: expected finite values, got NaN or inf")
    _, v, a = filtered_derivatives(q, dt_s, s.cutoff_Hz, s.filter_order)
    keep = slice(s.trim_start_samples, q.size - s.trim_end_samples)
    x = np.c_[a, v, np.sign(v), np.ones_like(v)][keep]
    return _decimate(x, s.decimation), _decimate(f[keep, None], s.decimation)[:, 0]

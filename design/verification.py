"""A controller's linear law verified on the PLANT's own linearisations, not only on its model.

A design is tuned on one linear model (:func:`tlw.design.plant_model.design_model_from_plant`:
the holding point at mid-stroke). Its margins there say nothing about the strokes, loads and
valve directions the axis also runs at. :func:`verify_on_plant` closes the controller's
:meth:`~tlw.design.base.Controller.measurement_law` around the nonlinear plant's linearisation
at several operating points (:func:`default_operating_points`: three strokes, the 0.5x and 2x
load masses of :func:`tlw.design.sweeps.load_mass_variants`, and the valve extending and
retracting at constant speed), each discretised with a zero-order hold at the law's sample
time, and reports per point:

- closed-loop stability: the poles of the whole interconnection (plant and controller states,
  ``control.feedback``), not only of a minimal loop transfer; the feedback loop's own poles
  (the law reduced to the states its measurements reach) are told apart from modes of a
  reference model or filter inside the law;
- gain, phase and delay margins of the loop broken at the plant input, L = -K_y G
  (:func:`tlw.design.metrics.loop_margins`; every crossing, the most critical reported);
- the balanced disk margin (:func:`disk_margin`);
- the peaks of |S| and |T| at the plant input and their frequencies.

The verdict: every plant point stable and meeting :class:`MarginTargets`. The design-model
point is reported beside them, not judged.

What the linear verdict does not see: at the holding points the piston is at rest, where the
real Coulomb friction sticks and damps far more than the viscous terms left in the model, so
a loop that the holding linearisation calls weakly unstable can still settle on the nonlinear
plant; and the dead-zone inverse's ramp near zero command is a sharp nonlinearity of its own.

Linearisation choices, consistent with the design model:

- Dead zone ``"compensated"``: the linear controllers add the inverse of the amplifier's dead
  zone themselves, so the law's output sees the slope 1 / (u_max - u_dead) of the valve
  outside its dead zone; at the moving points (command outside the zone) the physical slope is
  the same, so the setting matters only at the holding points. A controller WITHOUT dead-zone
  compensation must be verified with ``dead_zone="physical"`` (no gain at holding: such a
  loop is open there, which is what the plant does).
- Coulomb friction: removed at the holding points (as in ``design_model_from_plant``: its
  regularised slope at the leakage creep speed is a viscous damping of ~5e5 N s/m that the real
  stick-slip friction does not give), kept at the moving points, where the piston slides at
  ~0.04-0.09 m/s, far beyond the regularisation speed, so that the friction is a constant force
  (slope ~0) that moves the operating pressures as on the real axis.

The moving points use a plant command of +-(dead zone + ``moving_command_V``): the law's own
output there is +-``moving_command_V`` and the plant moves at the constant speed of that
opening (:func:`tlw.plant.operating.steady_state` at a frozen stroke).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, fields
from typing import Any, Sequence

import control
import numpy as np
import scipy.linalg

from tlw.design.base import Controller, DesignError
from tlw.design.metrics import loop_margins
from tlw.design.plant_model import DesignModel
from tlw.design.sweeps import load_mass_variants
from tlw.plant.linearise import linearise
from tlw.plant.params import PlantParams

__all__ = ["MarginTargets", "OperatingPointSpec", "DiskMargin", "PointVerification",
           "PlantVerification", "default_operating_points", "disk_margin", "frequency_grid",
           "loop_response", "verify_on_plant"]

_OUTPUTS = ("stroke_m", "pressure_1_Pa", "pressure_2_Pa")


@dataclass(frozen=True)
class MarginTargets:
    """What each plant point must meet.

    Attributes
    ----------
    gain_margin_dB : smallest |gain margin| over every phase crossover [dB]; 6 dB is the
        classical minimum (a factor 2 of loop gain: the valve's flow gain alone varies by
        ~sqrt(2) between holding and moving against the supply).
    phase_margin_deg : smallest |phase margin| over every gain crossover [deg]; 30 deg.
    disk_margin : balanced disk margin alpha; 0.4 guarantees simultaneous gain changes in
        [0.67, 1.5] (+-3.5 dB) and phase changes of +-22.6 deg (Seiler, Packard & Gahinet,
        "An introduction to disk margins", IEEE Control Systems Magazine 40(5), 2020).
    """

    gain_margin_dB: float = 6.0
    phase_margin_deg: float = 30.0
    disk_margin: float = 0.4

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise DesignError(f"{f.name}: expected a finite target >= 0, got {v!r}")

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class OperatingPointSpec:
    """One plant linearisation, named ``label``: ``stroke_m`` [m], plant command ``command_V``
    [V] (0: holding), load-mass factor ``mass_factor``
    (:func:`tlw.design.sweeps.load_mass_variants`; 1: the parameters as given)."""

    label: str
    stroke_m: float
    command_V: float = 0.0
    mass_factor: float = 1.0

    def __post_init__(self) -> None:
        for name in ("stroke_m", "command_V", "mass_factor"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise DesignError(f"{name}: expected a finite number, got {v!r}")
        if self.mass_factor <= 0:
            raise DesignError(f"mass_factor: expected a positive factor, got {self.mass_factor}")


def default_operating_points(params: PlantParams, *, strokes_m: Sequence[float] = (1.5, 2.0, 2.5),
                             mass_factors: Sequence[float] = (0.5, 2.0),
                             moving_command_V: float = 0.2) -> tuple[OperatingPointSpec, ...]:
    """Holding at each of ``strokes_m`` [m]; holding at mid-stroke with each load-mass factor;
    extending and retracting at mid-stroke with the plant command +-(dead zone +
    ``moving_command_V``) [V]: the points of the plant ``params``, with the load-mass
    factors ``mass_factors``."""
    if not (math.isfinite(moving_command_V) and moving_command_V > 0):
        raise DesignError(f"moving_command_V: expected a positive command, got {moving_command_V}")
    g = params.geometry
    mid = g.mid_stroke_m
    for s in strokes_m:
        if not g.stroke_min_m < s < g.stroke_max_m:
            raise DesignError(f"strokes_m: expected strokes inside ({g.stroke_min_m}, "
                              f"{g.stroke_max_m}) m, got {s}")
    bias = params.valve.dead_zone_V + moving_command_V
    if bias >= params.valve.command_max_V:
        raise DesignError(f"moving_command_V: expected dead zone + command below the limit "
                          f"{params.valve.command_max_V} V, got {bias} V")
    pts = [OperatingPointSpec(f"hold {s:g} m", float(s)) for s in strokes_m]
    pts += [OperatingPointSpec(f"hold {mid:g} m, mass x{f:g}", mid, 0.0, float(f))
            for f in mass_factors]
    pts += [OperatingPointSpec(f"extend {mid:g} m", mid, bias),
            OperatingPointSpec(f"retract {mid:g} m", mid, -bias)]
    return tuple(pts)


@dataclass(frozen=True)
class DiskMargin:
    """Balanced (skew 0) disk margin of a SISO loop L.

    alpha = 1 / max_w |S(jw) - 1/2| = 2 / max_w |S - T| (S = 1/(1+L), T = L/(1+L)): the loop
    stays stable for every simultaneous gain and phase change f in the disk with diameter
    [(1 - alpha/2) / (1 + alpha/2), (1 + alpha/2) / (1 - alpha/2)] on the real axis (Seiler,
    Packard & Gahinet 2020, sec. "Disk margins"). Valid only for a stable closed loop.

    Attributes
    ----------
    alpha : the disk margin (inf for L = 0, >= 2: any gain increase)
    gain_range : (low, high) gain factors of the disk's real-axis intercepts
    gain_margin_dB : the disk-based gain margin, min(-20 log10 low, 20 log10 high) [dB]
    phase_margin_deg : the disk-based phase margin, 2 atan(alpha / 2) [deg]
    frequency_rad_per_s : where |S - 1/2| peaks [rad/s]
    """

    alpha: float
    gain_range: tuple[float, float]
    gain_margin_dB: float
    phase_margin_deg: float
    frequency_rad_per_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "gain_range": list(self.gain_range),
                "gain_margin_dB": self.gain_margin_dB, "phase_margin_deg": self.phase_margin_deg,
                "frequency_rad_per_s": self.frequency_rad_per_s}


class _BatchedStateSpace(control.StateSpace):
    """A StateSpace whose frequency response on many points is ONE batched LAPACK call.

    python-control without slycot evaluates ``C (x I - A)^-1 B + D`` with one
    ``numpy.linalg.solve`` per point in a Python loop (~0.1 ms each on a loaded machine, and
    thousands per loop); here the stack of ``x I - A`` goes to ``numpy.linalg.solve`` at once.
    numpy runs the same LAPACK gesv on each matrix of a stack as on a single one, so the
    response is the same number for number (points on a pole included: those fall back to
    python-control's own loop). A Schur or eigenvector form would be cheaper per point but
    is not: the plant's unbalanced SI states (1e-3 m to 1e7 Pa) and the integrators' poles at
    z = 1 make its response differ from the dense solve by up to 1e-3 at the ends of the
    grid, enough to move root brackets. Everything else (poles, zeros, arithmetic, which
    return plain StateSpace objects) is python-control's.
    """

    def horner(self, x, warn_infinite=True):
        x_arr = np.atleast_1d(x).astype(complex, copy=False)
        n = self.nstates
        if n <= 1 or x_arr.ndim != 1:
            return super().horner(x, warn_infinite=warn_infinite)
        # x I - A, built as -A with x added on the diagonal: the same values as
        # python-control's x * eye(n) - A, in one copy instead of two array products.
        m = np.empty((x_arr.size, n, n), dtype=complex)
        m[:] = -np.asarray(self.A, float)
        m.reshape(x_arr.size, n * n)[:, ::n + 1] += x_arr[:, None]
        try:
            xr = np.linalg.solve(m, self.B)
        except np.linalg.LinAlgError:
            # A point on a pole: python-control's own loop decides inf or nan per point.
            return super().horner(x, warn_infinite=warn_infinite)
        return (self.C @ xr + self.D).transpose(1, 2, 0)


def batched_system(sys: control.LTI) -> _BatchedStateSpace:
    """``sys`` as a :class:`_BatchedStateSpace` (the same matrices and sample time), whose
    frequency response is one batched solve: for loops evaluated thousands of times.

    Parameters
    ----------
    sys : control.LTI
        A state-space or transfer-function system.
    """
    return sys if isinstance(sys, _BatchedStateSpace) else _BatchedStateSpace(control.ss(sys))


def frequency_grid(sys: control.LTI, n_per_decade: int = 150) -> np.ndarray:
    """Log-spaced frequencies [rad/s] from two decades below the slowest to two above the
    fastest non-zero pole or zero (the equivalent s-plane roots of a discrete system), at most
    six decades below the top, denser across lightly damped modes; a discrete system's grid
    ends at its Nyquist frequency pi/T; for the system ``sys``, ``n_per_decade`` points per
    decade."""
    ts = float(sys.dt) if sys.isdtime(strict=True) and sys.dt is not True else None
    roots = np.r_[sys.poles(), sys.zeros()].astype(complex)
    if ts is not None:
        roots = roots[np.abs(roots) > 1e-300]
        roots = np.log(roots) / ts
    wn = np.abs(roots)
    wn = wn[(wn > 1e-9) & np.isfinite(wn)]
    lo = 10.0 ** (math.floor(math.log10(wn.min())) - 2) if wn.size else 1e-3
    hi = 10.0 ** (math.ceil(math.log10(wn.max())) + 2) if wn.size else 1e3
    if ts is not None:
        hi = math.pi / ts
    lo = min(max(lo, hi * 1e-6), hi * 1e-2)
    n = max(int(n_per_decade * math.log10(hi / lo)), 50)
    w = [np.logspace(math.log10(lo), math.log10(hi), n)]
    # 81 more points across each lightly damped mode (+-8 half-power widths): the hydraulic
    # resonance (damping ~0.03) is narrower than the log grid's spacing resolves well.
    for root, mag in zip(roots, np.abs(roots)):
        if mag > 0 and np.isfinite(mag):
            zeta = max(-root.real / mag, 1e-4)
            if zeta < 0.3:
                w.append(mag * (1.0 + zeta * np.linspace(-8.0, 8.0, 81)))
    w = np.unique(np.concatenate(w))
    return w[(w >= lo) & (w <= hi)]


def _refine(fun, w: np.ndarray, i: int, n: int = 41) -> tuple[float, float]:
    """Maximise ``fun`` (vectorised over frequencies) between the neighbours of grid point i:
    two passes of ``n`` points, the second across the best interval of the first."""
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    best_w, best = float(w[i]), float(fun(w[i:i + 1])[0])
    for _ in range(2):
        fine = np.linspace(lo, hi, n)
        vals = fun(fine)
        j = int(np.argmax(vals))
        if vals[j] > best:
            best_w, best = float(fine[j]), float(vals[j])
        step = (hi - lo) / (n - 1)
        lo, hi = max(fine[j] - step, w[0]), min(fine[j] + step, w[-1])
    return best_w, best


def disk_margin(loop: control.LTI, omega: np.ndarray | None = None) -> DiskMargin:
    """The balanced disk margin of the SISO loop ``loop`` (see :class:`DiskMargin`), from
    ``control.disk_margins`` (skew 0) on ``omega`` [rad/s] (default :func:`frequency_grid`),
    the worst frequency refined between its grid neighbours.

    >>> import control
    >>> dm = disk_margin(control.tf([1.0], [1.0, 1.0, 0.0]))    # k/(s(s+1)), k = 1
    >>> round(dm.alpha, 6), round(dm.frequency_rad_per_s, 4)       # 2/sqrt(1 + 4k) at sqrt(k)
    (0.894427, 1.0)
    """
    if not isinstance(loop, control.LTI) or not loop.issiso():
        raise DesignError(f"loop: expected a SISO python-control system, got {type(loop).__name__}")
    w = frequency_grid(loop) if omega is None else np.asarray(omega, float).reshape(-1)
    if w.size < 3 or np.any(w < 0) or np.any(np.diff(w) <= 0):
        raise DesignError("omega: expected >= 3 increasing non-negative frequencies [rad/s]")
    # control.disk_margins(loop, w, skew=0) for a SISO loop without slycot is 1 / |S - 1/2|
    # from the response of the realisation S - 1/2 = I.feedback(L) - I/2 built here the same
    # way; it evaluates the response one dense solve per frequency, this one batched.
    eye = control.ss([], [], [], np.eye(1))
    balanced = batched_system(eye.feedback(control.ss(loop)) + 0.5 * (0.0 - 1) * eye)

    def inv_alpha(ws):
        mag = np.abs(_response(balanced, ws))
        return 1.0 / (1.0 / mag)     # alpha = 1 / |S - 1/2| and back, as disk_margins rounds

    vals = inv_alpha(w)
    i = int(np.argmax(vals))
    w_pk, peak = _refine(inv_alpha, w, i)
    alpha = 1.0 / peak if peak > 0 else math.inf
    half = alpha / 2.0
    low = (1.0 - half) / (1.0 + half) if half < 1.0 else 0.0
    high = (1.0 + half) / (1.0 - half) if half < 1.0 else math.inf
    gm = min(-20.0 * math.log10(low) if low > 0 else math.inf,
             20.0 * math.log10(high) if math.isfinite(high) else math.inf)
    pm = math.degrees(2.0 * math.atan(half)) if half < 1.0 else 90.0
    return DiskMargin(float(alpha), (float(low), float(high)), float(gm), float(pm), float(w_pk))


@dataclass(frozen=True, eq=False)
class PointVerification:
    """The loop at one linear model (the design model, or a plant linearisation).

    Attributes
    ----------
    label, kind : the point's name; "design_model" or "plant"
    stroke_m, command_V, mass_factor : the operating point (plant command [V]; NaN where
        unknown, e.g. an identified design model)
    stroke_rate_m_per_s : the operating point's constant piston speed [m/s]
    closed_loop_stable, spectral_radius : all poles of the whole interconnection (plant and
        every state of the law) inside the unit circle; the largest pole magnitude
    feedback_spectral_radius : the largest pole magnitude of the feedback loop alone: the law
        reduced to the states its measurement inputs reach (a reference model or filter that
        only the reference drives is left out); below ``spectral_radius`` when the law's
        reference path has slower (or unstable) modes of its own
    gain_margin_dB, gain_margin_frequency_rad_per_s : of L = -K_y G broken at the plant input, the
        most critical phase crossing (:class:`tlw.design.metrics.Margins`)
    phase_margin_deg, crossover_frequency_rad_per_s : the same, the most critical gain crossing
    delay_margin_s, delay_margin_samples : the same, the smallest delay margin
    disk : the balanced disk margin (:class:`DiskMargin`)
    peak_sensitivity, peak_sensitivity_frequency_rad_per_s : max |S| and where [rad/s]
    peak_complementary, peak_complementary_frequency_rad_per_s : max |T| and where [rad/s]
    passed, failures : the targets met; one line per target missed
    loop : L (discrete StateSpace at the law's sample time, with K_y's part the measurements
        reach, :func:`_open_loop`; its response batched, :class:`_BatchedStateSpace`), for
        the plots; not in to_dict
    """

    label: str
    kind: str
    stroke_m: float
    command_V: float
    mass_factor: float
    stroke_rate_m_per_s: float
    closed_loop_stable: bool
    spectral_radius: float
    feedback_spectral_radius: float
    gain_margin_dB: float
    gain_margin_frequency_rad_per_s: float
    phase_margin_deg: float
    crossover_frequency_rad_per_s: float
    delay_margin_s: float
    delay_margin_samples: float
    disk: DiskMargin
    peak_sensitivity: float
    peak_sensitivity_frequency_rad_per_s: float
    peak_complementary: float
    peak_complementary_frequency_rad_per_s: float
    passed: bool
    failures: tuple[str, ...]
    loop: control.StateSpace = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("loop", "disk")}
        out["failures"] = list(self.failures)
        out["disk_margin"] = self.disk.alpha
        out["disk"] = self.disk.to_dict()
        return out


@dataclass(frozen=True, eq=False)
class PlantVerification:
    """A controller's law on its design model (if known) and on every plant point.

    Attributes
    ----------
    controller : the controller's name
    sample_time_s : the law's sample time [s] (the plant is discretised with ZOH at it)
    targets : the :class:`MarginTargets` judged
    dead_zone : the linearisation's dead-zone setting
    points : the design-model point first (if any), then the plant points
    passed : every PLANT point passed (the design-model point is reported, not judged)
    failures : "label: reason" for each plant point's missed target
    notes : what was not checked, and why
    """

    controller: str
    sample_time_s: float
    targets: MarginTargets
    dead_zone: str
    points: tuple[PointVerification, ...]
    passed: bool
    failures: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def plant_points(self) -> tuple[PointVerification, ...]:
        return tuple(p for p in self.points if p.kind == "plant")

    @property
    def design_point(self) -> PointVerification | None:
        return next((p for p in self.points if p.kind == "design_model"), None)

    def worst(self) -> dict[str, float]:
        """The smallest margins and largest peaks over the plant points."""
        pts = self.plant_points
        return {"gain_margin_dB": min(abs(p.gain_margin_dB) for p in pts),
                "phase_margin_deg": min(abs(p.phase_margin_deg) for p in pts),
                "delay_margin_s": min(p.delay_margin_s for p in pts),
                "disk_margin": min(p.disk.alpha for p in pts),
                "peak_sensitivity": max(p.peak_sensitivity for p in pts),
                "peak_complementary": max(p.peak_complementary for p in pts),
                "spectral_radius": max(p.spectral_radius for p in pts),
                "feedback_spectral_radius": max(p.feedback_spectral_radius for p in pts)}

    def to_dict(self) -> dict[str, Any]:
        return {"controller": self.controller, "sample_time_s": self.sample_time_s,
                "targets": self.targets.to_dict(), "dead_zone": self.dead_zone,
                "passed": self.passed, "failures": list(self.failures), "notes": list(self.notes),
                "worst": self.worst(),
                "points": [p.to_dict() for p in self.points]}


def _law(controller: Controller) -> control.StateSpace:
    law = controller.measurement_law() if isinstance(controller, Controller) else None
    if law is None:
        raise DesignError(f"controller {getattr(controller, 'name', controller)!r}: expected one "
                          f"with a linear measurement_law(), got none (verify it on the "
                          f"nonlinear plant only)")
    if not (isinstance(law, control.StateSpace) and law.isdtime(strict=True)
            and law.dt is not True and law.ninputs == 4 and law.noutputs == 1):
        raise DesignError("measurement_law: expected a discrete StateSpace with 4 inputs "
                          "(reference, stroke, p1, p2), 1 output and a numeric dt")
    return law


def _response(sys: control.LTI, w) -> np.ndarray:
    """The complex frequency response of a SISO system at the increasing frequencies ``w``
    [rad/s], shape (len(w),): ``control.frequency_response`` (exp(j w T) for a discrete
    system), with the batched evaluation of :class:`_BatchedStateSpace`."""
    sys = batched_system(sys)
    w = np.asarray(w, float).reshape(-1)
    x = np.exp(1j * w * sys.dt) if sys.isdtime(strict=True) else 1j * w
    return np.asarray(sys(x, squeeze=False)).reshape(-1)


def loop_response(loop: control.LTI, w) -> np.ndarray:
    """The complex response of the SISO loop ``loop`` at the increasing frequencies ``w``
    [rad/s] (L(exp(j w T)) for a discrete loop), shape (len(w),); the same numbers as
    ``control.frequency_response(loop, w).complex``, from one batched solve."""
    if not isinstance(loop, control.LTI) or not loop.issiso():
        raise DesignError(f"loop: expected a SISO python-control system, got {type(loop).__name__}")
    w = np.asarray(w, float).reshape(-1)
    if np.any(np.diff(w) < 0):
        raise DesignError("w: expected increasing frequencies [rad/s]")
    return _response(loop, w)


def _peaks(loop: control.LTI, w: np.ndarray) -> tuple[float, float, float, float]:
    """max |S|, its frequency, max |T|, its frequency, with S = 1/(1+L), T = L/(1+L) from
    L's response on ``w`` [rad/s], each peak refined between its grid neighbours."""
    loop = batched_system(loop)
    lw = _response(loop, w)
    out = []
    for part in (lambda l: 1.0 / (1.0 + l), lambda l: l / (1.0 + l)):
        mag = np.abs(part(lw))
        w_pk, pk = _refine(lambda ws: np.abs(part(_response(loop, ws))), w, int(np.argmax(mag)))
        out += [pk, w_pk]
    return tuple(out)


#: Slack of the comparisons with the targets: two realisations of one loop (a transfer
#: function times the model, the state-space interconnection) give margins that differ by
#: ~3e-5 dB, so a design tuned exactly to a target must not fail on rounding.
_SLACK = {"gain_margin_dB": 1e-3, "phase_margin_deg": 1e-3, "disk_margin": 1e-5}


def _judge(label: str, radius: float, feedback_radius: float, gm_dB: float, pm: float,
           alpha: float, targets: MarginTargets) -> tuple[str, ...]:
    if feedback_radius >= 1.0:
        return (f"{label}: closed loop unstable (pole at |z| = {feedback_radius:.8g})",)
    if radius >= 1.0:
        return (f"{label}: reference path unstable (pole at |z| = {radius:.8g} in states of the "
                f"law that the measurements do not reach; the feedback loop is stable)",)
    out = []
    if abs(gm_dB) < targets.gain_margin_dB - _SLACK["gain_margin_dB"]:
        out.append(f"{label}: gain margin {gm_dB:.2f} dB, expected |GM| >= {targets.gain_margin_dB:g} dB")
    if abs(pm) < targets.phase_margin_deg - _SLACK["phase_margin_deg"]:
        out.append(f"{label}: phase margin {pm:.1f} deg, expected >= {targets.phase_margin_deg:g} deg")
    if alpha < targets.disk_margin - _SLACK["disk_margin"]:
        out.append(f"{label}: disk margin {alpha:.3f}, expected >= {targets.disk_margin:g}")
    return tuple(out)


def _krylov_basis(a: np.ndarray, b: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis of the reachable subspace of (a, b): block Krylov with twice-repeated
    Gram-Schmidt and an SVD rank decision at each step (the orthogonal staircase)."""
    n = a.shape[0]
    v = np.zeros((n, 0))
    z = b
    scale = max(1.0, np.linalg.norm(a, 2), np.linalg.norm(b, 2))
    while v.shape[1] < n:
        for _ in range(2):
            z = z - v @ (v.T @ z)
        u, sv, _ = np.linalg.svd(z, full_matrices=False)
        r = int(np.sum(sv > tol * scale))
        if r == 0:
            break
        v = np.hstack([v, u[:, :r]])
        z = a @ u[:, :r]
    return v


def _balanced(sys: control.StateSpace):
    """A, B, C, D after the diagonal similarity that balances [[A, B], [C, 0]] (LAPACK gebal,
    powers of 2: exact): the plant's SI states span 1e-3 m to 1e7 Pa."""
    a, b, c, d = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    n, nu, ny = a.shape[0], b.shape[1], c.shape[0]
    big = np.zeros((n + max(nu, ny), n + max(nu, ny)))
    big[:n, :n], big[:n, n:n + nu], big[n:n + ny, :n] = a, b, c
    _, (sc, _) = scipy.linalg.matrix_balance(big, permute=False, separate=True)
    t = sc[:n] / sc[n]
    return a * t / t[:, None], b / t[:, None], c * t, d


def _reachable(sys: control.StateSpace) -> control.StateSpace:
    """The part of ``sys`` its inputs reach (same transfer function, exact up to rounding)."""
    if sys.nstates == 0:
        return sys
    a, b, c, d = _balanced(sys)
    v = _krylov_basis(a, b, 1e-10)
    if v.shape[1] == a.shape[0]:
        return sys
    return control.ss(v.T @ a @ v, v.T @ b, c @ v, d, sys.dt)


#: Loops with more states are analysed in a reduced realisation (see :func:`_analysis_loop`).
_REDUCE_ABOVE_STATES = 20


def _analysis_loop(loop: control.StateSpace) -> control.StateSpace:
    """The loop for the frequency analysis: itself, or for more than
    :data:`_REDUCE_ABOVE_STATES` states (a dead-beat law has ~100) its reachable and
    observable part, after a diagonal balancing (exact); python-control's ``minreal`` needs
    slycot, and its frequency response costs one dense solve per frequency, O(n^3). The
    reduced loop is kept only if its response matches the full one to 1e-6 at 12 frequencies
    where |L| > 1e-3; otherwise the full loop is analysed."""
    if loop.nstates <= _REDUCE_ABOVE_STATES:
        return loop
    a, b, c, d = _balanced(loop)
    v = _krylov_basis(a, b, 1e-10)
    a, b, c = v.T @ a @ v, v.T @ b, c @ v
    w = _krylov_basis(a.T, c.T, 1e-10)
    reduced = control.ss(w.T @ a @ w, w.T @ b, c @ w, d, loop.dt)
    ts = float(loop.dt)
    z = np.exp(1j * np.logspace(-2.0, math.log10(0.999 * math.pi / ts), 12) * ts)
    full = np.asarray(batched_system(loop)(z)).reshape(-1)
    red = np.asarray(batched_system(reduced)(z)).reshape(-1)
    big_l = np.abs(full) > 1e-3
    if np.all(np.abs(red - full)[big_l] <= 1e-6 * np.abs(full)[big_l]):
        return reduced
    return loop


def _open_loop(plant_d: control.StateSpace, k_y: control.StateSpace,
               k_y_reachable: control.StateSpace) -> control.StateSpace:
    """L = -K_y G for the analysis (:func:`_analysis_loop`), with K_y's part its measurement
    inputs reach (computed once per law): the same transfer function without the states
    of a reference model or filter that only the reference drives, which every frequency
    response would otherwise carry (a dense solve of their order at each of ~6000
    frequencies per point; a dead-beat's reference staircase has ~140 states, which
    :func:`_analysis_loop` removed again at every point with two Krylov bases)."""
    return _analysis_loop(-control.series(plant_d, k_y_reachable))


def reachable_feedback(law: control.StateSpace, n_outputs: int = 1) -> control.StateSpace:
    """The measurement part K_y of a law (inputs: reference, then the first ``n_outputs`` of
    stroke, p1, p2) without the states only the reference drives: the feedback the loop sees.

    Parameters
    ----------
    law : control.StateSpace
        A controller's ``measurement_law()``.
    n_outputs : int
        Measured channels the plant provides.
    """
    return _reachable(law[:, 1:1 + n_outputs])


def analysis_open_loop(plant_d: control.StateSpace, k_y: control.StateSpace) -> control.StateSpace:
    """L = -K_y G broken at the plant input, reduced for analysis and batched (as every plant
    point of :func:`verify_on_plant` is analysed).

    Parameters
    ----------
    plant_d : control.StateSpace
        The discrete plant.
    k_y : control.StateSpace
        The feedback, e.g. :func:`reachable_feedback` of the law.
    """
    return batched_system(_analysis_loop(-control.series(plant_d, k_y)))


class _Feedback:
    """The law's measurement part K_y for the first n outputs of _OUTPUTS and its reachable
    part, each computed once per law (they do not depend on the operating point)."""

    def __init__(self, law: control.StateSpace):
        self.law = law
        self._parts: dict[int, tuple[control.StateSpace, control.StateSpace]] = {}

    def parts(self, n_outputs: int) -> tuple[control.StateSpace, control.StateSpace]:
        if n_outputs not in self._parts:
            k_y = self.law[:, 1:1 + n_outputs]
            self._parts[n_outputs] = k_y, _reachable(k_y)
        return self._parts[n_outputs]


def _verify_point(law, plant_d: control.StateSpace, label: str, kind: str, stroke: float,
                  command: float, factor: float, rate: float,
                  targets: MarginTargets) -> PointVerification:
    """Close u = K_y y (+ K_r r) around the discrete plant G (outputs a prefix of _OUTPUTS);
    ``law`` the law's StateSpace or its :class:`_Feedback`."""
    feedback = law if isinstance(law, _Feedback) else _Feedback(law)
    k_y, k_y_reachable = feedback.parts(plant_d.noutputs)
    cl = control.feedback(plant_d, k_y, sign=1)           # all plant and controller states
    radius = float(np.max(np.abs(cl.poles()))) if cl.nstates else 0.0
    cl_fb = control.feedback(plant_d, k_y_reachable, sign=1)
    fb_radius = float(np.max(np.abs(cl_fb.poles()))) if cl_fb.nstates else 0.0
    stable = radius < 1.0
    # Negative-feedback convention: the loop broken at the plant input is L = -K_y G.
    # Batched response (one LAPACK call per frequency grid): loop_margins, the disk margin
    # and the peaks evaluate this loop some 10^4 times per point.
    loop = batched_system(_open_loop(plant_d, k_y, k_y_reachable))
    m = loop_margins(loop)
    w = frequency_grid(loop)
    disk = disk_margin(loop, w)
    ms, w_ms, mt, w_mt = _peaks(loop, w)
    failures = _judge(label, radius, fb_radius, m.gain_margin_dB, m.phase_margin_deg, disk.alpha,
                      targets)
    return PointVerification(
        label, kind, float(stroke), float(command), float(factor), float(rate), stable, radius,
        fb_radius,
        m.gain_margin_dB, m.gain_margin_frequency_rad_per_s, m.phase_margin_deg,
        m.crossover_frequency_rad_per_s, m.delay_margin_s,
        m.delay_margin_samples if m.delay_margin_samples is not None else math.nan, disk,
        ms, w_ms, mt, w_mt, not failures, failures, loop)


#: The plant's linearisations do not depend on the controller: the last few are kept, keyed
#: by the parameter set's values (PlantParams is a frozen dataclass: equal values, equal key),
#: the operating point, the dead-zone slope and (discretised) the sample time, so that
#: verifying several controllers in one process linearises each point once. Bounded, least
#: recently used out: the default points of four parameter sets (16 entries each).
_LINEAR_CACHE: OrderedDict = OrderedDict()
_LINEAR_CACHE_SIZE = 64


def _frozen(sys: control.StateSpace) -> tuple[np.ndarray, ...]:
    """Read-only copies of A, B, C, D."""
    mats = tuple(np.array(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    for m in mats:
        m.flags.writeable = False
    return mats


def _cached(key, make):
    """The cache's entry for ``key`` (``make()`` if absent), now the most recently used."""
    hit = _LINEAR_CACHE.pop(key, None)
    if hit is None:
        hit = make()
    _LINEAR_CACHE[key] = hit
    while len(_LINEAR_CACHE) > _LINEAR_CACHE_SIZE:
        _LINEAR_CACHE.popitem(last=False)
    return hit


def _linearised(p: PlantParams, stroke_m: float, command_V: float, dead_zone: str,
                sample_time_s: float | None = None):
    """(plant StateSpace with outputs :data:`_OUTPUTS`, stroke rate [m/s]) of
    :func:`tlw.plant.linearise.linearise`, continuous, or discretised with a zero-order hold
    at ``sample_time_s`` [s], from the bounded cache; a new StateSpace on every call
    (python-control's matrices are writable) from read-only cached matrices."""
    key = (p, float(stroke_m), float(command_V), dead_zone)

    def make():
        lin = linearise(p, stroke_m, command_V, outputs=_OUTPUTS, dead_zone=dead_zone)
        return _frozen(lin.ss), float(lin.operating_point.stroke_rate_m_per_s)

    if sample_time_s is None:
        (a, b, c, d), rate = _cached(key, make)
        return control.ss(a.copy(), b.copy(), c.copy(), d.copy()), rate

    def make_d():
        g_c, rate = _linearised(p, stroke_m, command_V, dead_zone)
        return _frozen(control.c2d(g_c, sample_time_s, "zoh")), rate

    (a, b, c, d), rate = _cached(key + (float(sample_time_s),), make_d)
    return control.ss(a.copy(), b.copy(), c.copy(), d.copy(), sample_time_s), rate


def _plant_model(params: PlantParams, spec: OperatingPointSpec, dead_zone: str,
                 variants: dict[float, PlantParams], sample_time_s: float | None = None):
    p = variants[spec.mass_factor] if spec.mass_factor != 1.0 else params
    if abs(spec.command_V) <= params.valve.dead_zone_V:
        # Holding: without the Coulomb friction, as the design model (module docstring).
        p = p.replace("cylinder", coulomb_friction_N=0.0)
    return _linearised(p, spec.stroke_m, spec.command_V, dead_zone, sample_time_s)


def verify_on_plant(controller: Controller, params: PlantParams, *,
                    operating_points: Sequence[OperatingPointSpec] | None = None,
                    design_model: DesignModel | None = None,
                    targets: MarginTargets | None = None, dead_zone: str = "compensated",
                    name: str | None = None) -> PlantVerification:
    """Verify the controller's linear law on the plant's own linearisations (module docstring).

    Parameters
    ----------
    controller : Controller
        One with a :meth:`~tlw.design.base.Controller.measurement_law`; DesignError otherwise.
    params : PlantParams
        The plant the design runs on (the nominal one).
    operating_points : sequence of OperatingPointSpec, optional
        Default :func:`default_operating_points` (``params``).
    design_model : DesignModel, optional
        The model the design came from, reported first (not judged); default the
        controller's ``design_model`` attribute if it has one.
    targets : MarginTargets, optional
        Default ``MarginTargets()`` (6 dB, 30 deg, alpha 0.4).
    dead_zone : {"compensated", "physical"}
        The linearisation's dead-zone slope (module docstring).
    name : str, optional
        The controller's name in the result; default its ``describe()["controller"]``.

    Returns
    -------
    PlantVerification
    """
    law = _law(controller)
    ts = float(law.dt)
    targets = MarginTargets() if targets is None else targets
    if not isinstance(targets, MarginTargets):
        raise DesignError(f"targets: expected MarginTargets, got {type(targets).__name__}")
    if dead_zone not in ("compensated", "physical"):
        raise DesignError(f"dead_zone: expected 'compensated' or 'physical', got {dead_zone!r}")
    specs = tuple(default_operating_points(params) if operating_points is None else operating_points)
    if not specs or not all(isinstance(s, OperatingPointSpec) for s in specs):
        raise DesignError("operating_points: expected a non-empty sequence of OperatingPointSpec")
    dm = getattr(controller, "design_model", None) if design_model is None else design_model
    if dm is not None and not isinstance(dm, DesignModel):
        raise DesignError(f"design_model: expected a DesignModel, got {type(dm).__name__}")
    points, notes = [], []
    law_parts = _Feedback(law)
    if dm is not None:
        if dm.sys_d.noutputs != 1:
            raise DesignError(f"design_model: expected one output (stroke), got {dm.sys_d.noutputs}")
        point = _design_point(law_parts, dm, ts, targets)
        if point is None:
            notes.append("design model not checked: the law feeds back the pressures, which the "
                         "design model (not the plant's linearisation) does not output")
        else:
            points.append(point)
    factors = sorted({s.mass_factor for s in specs if s.mass_factor != 1.0})
    variants = dict(load_mass_variants(params, factors)) if factors else {}
    for spec in specs:
        g_d, rate = _plant_model(params, spec, dead_zone, variants, ts)
        points.append(_verify_point(law_parts, g_d, spec.label, "plant", spec.stroke_m, spec.command_V,
                                    spec.mass_factor, rate, targets))
    failures = tuple(f for p in points if p.kind == "plant" for f in p.failures)
    if name is None:
        name = str(controller.describe().get("controller", controller.name))
    return PlantVerification(name, ts, targets, dead_zone, tuple(points), not failures, failures,
                             tuple(notes))


def _design_point(law, dm: DesignModel, ts: float,
                  targets: MarginTargets) -> PointVerification | None:
    """The design model at the law's sample time: its stroke output; for a law that feeds back
    the pressures, the plant's own linearisation that ``design_model_from_plant`` builds the
    model from (checked to have the model's dynamics), with the pressures; None if the model
    is not that linearisation (an identified model has no pressures)."""
    label = f"design model ({dm.source})"
    parts = law if isinstance(law, _Feedback) else _Feedback(law)
    uses_pressures = bool(np.any(np.asarray(parts.law.D)[0, 2:] != 0)
                          or np.any(np.asarray(parts.law.B)[:, 2:] != 0))
    if not uses_pressures:
        same_ts = math.isclose(dm.sample_time_s, ts, rel_tol=1e-9)
        sys_d = dm.sys_d if same_ts else dm.with_sample_time(ts).sys_d
        return _verify_point(parts, sys_d, label, "design_model", dm.operating_stroke_m, math.nan,
                             math.nan, math.nan, targets)
    if dm.sys_c is None:
        return None
    g_c, rate = _linearised(dm.params.replace("cylinder", coulomb_friction_N=0.0),
                            dm.operating_stroke_m, 0.0, "compensated")
    same = np.asarray(g_c.A).shape == np.asarray(dm.sys_c.A).shape and np.allclose(
        g_c.A, dm.sys_c.A, rtol=1e-9, atol=0) and np.allclose(g_c.B, dm.sys_c.B, rtol=1e-9, atol=0)
    if not same:
        return None
    g_d, _ = _linearised(dm.params.replace("cylinder", coulomb_friction_N=0.0),
                         dm.operating_stroke_m, 0.0, "compensated", ts)
    return _verify_point(parts, g_d, label, "design_model", dm.operating_stroke_m, 0.0, 1.0,
                         rate, targets)

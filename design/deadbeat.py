"""Dead-beat (finite-settling) control of the discrete design model.

All designs work on the pulse transfer function B(z)/A(z) (command [V] -> stroke [m]) at the
dead-beat sample time, after removing each pole that a zero nearly cancels
(:func:`tlw.design.statefb.near_cancelled`; the cylinder's slow pressure-sum mode): a
finite-settling design on the full model would have to move that pole onto z = 0, for which
the commands reach 1e6 V even at 20 ms. The removed mode stays in the plant, so the settling
on the full model is exact up to its tiny residue (0.1 % of a step, decaying at 0.35 rad/s).

- ``variant="state"``: all poles at z = 0 (Ackermann's formula, which handles the n-fold
  pole a generic placement routine refuses). Two degrees of freedom: a dead-beat reference
  model x_m (u_m = -K_0 (x_m - N_x r) + N_u r, (A - B K_0)^n = 0) gives the trajectory, and
  the augmented dead-beat loop u = u_m - K (x_hat - x_m) - k_i x_i, x_i the integral of
  y_m - y, removes deviations from it in n + 1 samples; the observer (from the stroke) is
  dead-beat too ((I - M C) A nilpotent) or the steady-state Kalman filter. The nominal step
  response equals the ripple-free one: y/r = B(z) / (B(1) z^n).
- ``variant="ripple_free"``: polynomial design R u = T r - S y with A R + B S = z^(2n) (and the
  integrator (z - 1) in R), T = z^n / B(1): y/r = B(z) / (B(1) z^n) and u/r = A(z) / (B(1) z^n)
  are both finite: command and output are constant after n samples, no inter-sample ripple.
- ``variant="minimal"``: the minimal-prototype design cancels the plant zeros inside the unit
  circle (B = B+ B-, R = B+ R'): the output reaches the step in n - deg B+ samples, but the
  command keeps the cancelled zeros as poles and rings between the samples, badly for the zero
  near -1 that ZOH sampling gives a plant of relative degree 2 (Astrom & Wittenmark,
  Computer-Controlled Systems, 3rd ed. 1997, sec. 2.6 sampling zeros and ch. 5 dead-beat
  design; Kuo, Digital Control Systems, 2nd ed. 1992, ripple-free dead-beat).

Robustness is the price of finite settling: at the command-limited 23 ms the ripple-free loop
(with integrator) stays stable only for a plant gain within 0.92 ... 1.08 of the model's
(0.80 ... 1.21 at 50 ms, up to 1.46 at 80 ms). The nonlinear plant's flow gain differs by
direction about the null (+25 % extending, half or less retracting) and its Coulomb friction
is not in the model, so on the nonlinear plant the dead-beat loops do not settle; on the
linear model they do, exactly. The dead-zone compensation multiplies commands below its
10 mV threshold by 31: use ``dead_zone=False`` on a plant without a dead zone.

Finite settling around a damped loop (:class:`DampedDeadBeat`, the default of
``tlw design --controller deadbeat``). Damping the plant first and closing an all-poles-at-zero
loop around it does not cure the fragility: with static load-pressure feedback (p1 A1 - p2 A2)
at the dead-beat period (a grid of gains 0 ... 4e-3 V/N and periods 15 ... 50 ms) no
combination kept the ripple-free loop stable for both a halved and a +25 % flow gain at the
masses 0.5x, 1x and 2x (the worst case of each has a spectral radius of 1.38 or more): a
dead-beat loop's return difference 1 + L = z^N / (A R) is small wherever |A R| is large, and
near z = -1 the plant's and the controller's integrators alone contribute a factor 4 to it,
whatever the damping. What a servo-hydraulics engineer ships instead keeps finite
settling where it is robust, in the reference path, and gives the feedback to a damping loop
(the two degrees of freedom of the polynomial design, Astrom & Wittenmark, ch. 5: the response
to the reference and the response to disturbances are designed separately):

- the reference filter: the ripple-free dead-beat command of the dead-beat period T,
  u_m/r = A(z) / (B(1) z^n) on that period (a staircase of n + 1 levels), realised at the
  stand's rate as taps every T / 1 ms samples, times (z - p) / (z - q) at 1 ms for each slow
  pressure-sum pair p, q (without it the model's stroke creeps by 0.1 % of the step, 9 um in
  4 s, and the loop follows it); x_m, y_m the design model's response to u_m;
- the damping loop at the stand's 1 ms, u = u_m - K (x_hat - x_m) - k_i x_i, x_i+ = x_i +
  dt (y_m - y): the discrete LQR of the model with the error integral and the steady-state
  Kalman filter from the stroke and both chamber pressures (the load force p1 A1 - p2 A2 is the
  acceleration: the measured pressures move the 26 rad/s, zeta 0.03 resonance to poles at
  -86 +- 86j rad/s, zeta 0.71; a damping loop of this kind at the dead-beat period, omega T ~
  1.1, left errors of a millimetre creeping for seconds on the nonlinear plant at 25 ... 60 ms).
  The weights are Bryson's except the stroke's, 0.5 mm instead of 1 mm: with 1 mm the piston's
  friction leaves a slowly decaying ringing after the move (108, 16 and 3 um peak-to-peak in
  the 1 s windows from 0.3, 1.3 and 2.3 s after the step), with 0.5 mm 71, 7 and 0.6 um; 0.3 mm
  rings less still but leaves a phase margin of 25 deg at the 0.5x load, 0.5 mm 31 deg. The
  Kalman filter's process noise on the command is 0.3 V (the flow gain's directional error on
  the move's ~1 V), which gains 4 deg of phase margin over 0.1 V there. On the linear model
  x = x_m: the loop does nothing and the stroke reaches the reference after n periods exactly
  (up to 1e-5 of the step) without ripple. The reference path r -> (u_m, x_m) is realised
  without the model's integrator pole (1 + 4e-8 at 1 ms, gravity's negative stiffness), which
  the staircase's zeros cancel (:meth:`DampedDeadBeat._reference_model`), so that the law is
  stable from every input;
- the period T: the voltage limit alone allows 25 ms, but that move (4.5, -7.0, 4.3 V) swings
  the model's chamber pressures by up to 8 MPa about their 3.6 and 5.7 MPa holding values, beyond
  supply and tank: the valve's flow collapses and the nonlinear plant overshoots 24 %. T is the
  shortest period whose move keeps the command within the limit and the chamber pressures
  within 2/3 of their room to supply and tank (:func:`choose_settling_period`; 2/3 after
  Merritt, Hydraulic Control Systems, 1967, the load pressure of a valve-controlled drive at
  most 2/3 of supply): 44 ms for 10 mm, n = 3, 132 ms to the reference. A model without
  pressures gives no such bound; for it T is the shortest period whose staircase does not
  reverse (61 ms);
- the dead-zone compensation once, at the output; :meth:`DampedDeadBeat.measurement_law` is
  the linear law before it. An identified command -> stroke model (no pressures) gets the same
  structure with the Kalman filter from the stroke alone (observer-based damping; an LQG loop
  with less margin: gain 0.40 ... 2.2, phase 27 deg, against 0.19 ... 6.8 and 57 deg).

Measured on the nominal nonlinear plant (10 mm from mid-stroke, the stand's noise and
quantisation, seed 0, 4 s): overshoot of the reference 0.6 %, settled to 2 % in 0.11 s, tail
0.6 um peak-to-peak, never at the command limit; over the load masses 0.5x ... 2x at most 12 %
(2x). Loop at the plant input: gain margins 0.19 and 6.8 (the flow gain may fall to a fifth
or grow sixfold), phase margin 57 deg; :func:`tlw.design.verification.verify_on_plant` passes at all
its points (worst: phase margin 31 deg at the 0.5x load).

The Diophantine equation is solved through its Sylvester matrix (:func:`solve_diophantine`).
Anti-windup: the past commands in the difference equation (and the observer's input) are the
saturated ones, the Astrom-Wittenmark anti-windup form with the dead-beat observer polynomial.

Sample rates: the settling time is n samples, so at the stand's 1 ms the command for a 10 mm
step is 1e5 V; :func:`choose_sample_time` picks the shortest multiple of 1 ms that fits the
command limit. The controller is called every *base* sample (``base_sample_time_s``, the
runner's, default the stand's 1 ms; this is its ``sample_time_s`` as a
:class:`~tlw.design.base.Controller`) and computes a new command only every
``hold_samples = control_sample_time_s / base_sample_time_s`` calls, holding it in between.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Sequence

import control
import numpy as np
import scipy.signal

from tlw.design.base import MEASURED, Controller, DeadZoneCompensation, DesignError, saturate
from tlw.design.plant_model import DesignModel
from tlw.design.statefb import (BRYSON, KalmanObserver, LinearObserver, system_arrays, is_physical_model,
                                transmission_zeros, ackermann_gain, augment, balance_system, bryson_weights,
                                kalman_gain, lqr_gains, near_cancelled, tracking_gains)
from tlw.plant.linearise import linearise
from tlw.plant.operating import steady_state

__all__ = ["VARIANTS", "PlantPolynomials", "plant_polynomials", "solve_diophantine", "RSTDesign",
           "polynomial_design", "StateDeadBeatDesign", "state_design", "check_command",
           "choose_sample_time", "DeadBeat", "pressure_usage", "choose_settling_period",
           "DampedDeadBeat", "default_deadbeat"]

VARIANTS = ("state", "minimal", "ripple_free")


def _ro(a) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PlantPolynomials:
    """G(z) = b(z) / a(z), coefficients in descending powers of z (``a`` monic, degree n), at
    ``sample_time_s`` [s]; ``removed_poles`` are the poles of the nearly cancelled pole-zero
    pairs left out of ``a``."""

    a: np.ndarray
    b: np.ndarray
    sample_time_s: float
    removed_poles: np.ndarray

    def __post_init__(self) -> None:
        for name in ("a", "b", "removed_poles"):
            object.__setattr__(self, name, _ro(getattr(self, name)))

    @property
    def order(self) -> int:
        return self.a.size - 1

    @property
    def zeros(self) -> np.ndarray:
        return np.roots(self.b)


def _model_at(design_model: DesignModel, sample_time_s: float | None) -> DesignModel:
    if sample_time_s is None or math.isclose(sample_time_s, design_model.sample_time_s, rel_tol=1e-9):
        return design_model
    if not (math.isfinite(sample_time_s) and sample_time_s > 0):
        raise DesignError(f"sample_time_s: expected a positive sample time, got {sample_time_s}")
    return design_model.with_sample_time(sample_time_s)


def plant_polynomials(design_model: DesignModel, *, cancel_tol: float = 1e-2) -> PlantPolynomials:
    """b(z)/a(z) of ``design_model.sys_d``, without the nearly cancelled pole-zero pairs (a zero
    within ``cancel_tol`` of the pole, :func:`~tlw.design.statefb.near_cancelled`).

    The numerator comes from the Markov parameters h_k = C A^(k-1) B of the balanced system,
    b = a * h (convolution): accurate where the roots of a badly scaled pencil are not.
    """
    A, B, C = system_arrays(design_model.sys_d)
    D = float(np.asarray(design_model.sys_d.D).reshape(-1)[0])
    t = balance_system(A, B, C)
    a_s, b_s, c_s = A * t / t[:, None], B[:, 0] / t, C[0] * t
    n = A.shape[0]
    h, x = [D], b_s
    for _ in range(n):
        h.append(float(c_s @ x))
        x = a_s @ x
    a = np.real(np.poly(np.linalg.eigvals(a_s)))
    b = np.convolve(a, h)[:n + 1]
    big = np.abs(b).max()
    if big == 0:
        raise DesignError(f"{design_model.source}: the model has no gain from the command to the stroke")
    if abs(b[0]) > 1e-10 * big:
        raise DesignError(f"{design_model.source}: expected a strictly proper model (a sampled "
                          f"plant), got D = {D}")
    first = int(np.argmax(np.abs(b) > 1e-10 * big))
    b = b[first:]
    poles, zeros = np.roots(a), np.roots(b) if b.size > 1 else np.array([])
    removed = near_cancelled(poles, zeros, cancel_tol)
    keep_z = list(zeros)
    for p in poles[removed]:
        keep_z.pop(int(np.argmin([abs(p - z) for z in keep_z])))
    a_r = np.real(np.poly(poles[~removed]))
    b_r = b[0] * np.real(np.poly(np.array(keep_z, complex))) if keep_z else b[:1].copy()
    return PlantPolynomials(a_r, b_r, design_model.sample_time_s, poles[removed])


def solve_diophantine(a, b, c) -> tuple[np.ndarray, np.ndarray]:
    """r, s with a r + b s = c (descending coefficients), deg s = deg a - 1 and deg r =
    deg c - deg a: the minimum-degree solution from the Sylvester matrix. DesignError when a
    and b (nearly) share a factor or deg c is too low."""
    a, b, c = (np.trim_zeros(np.asarray(p, float), "f") for p in (a, b, c))
    na, nb, nc = a.size - 1, b.size - 1, c.size - 1
    nr, ns = nc - na, na - 1
    if nb >= na or nc < na + nb - 1 or nr < 0:
        raise DesignError(f"Diophantine equation: expected deg b < deg a <= deg c and deg c >= "
                          f"deg a + deg b - 1, got degrees {na}, {nb}, {nc}")
    scale = np.abs(b).max()
    m = np.zeros((nc + 1, nc + 1))
    for j in range(nr + 1):
        m[j:j + na + 1, j] = a
    for j in range(ns + 1):
        lead = nc - (ns - j + nb)
        m[lead:lead + nb + 1, nr + 1 + j] = b / scale
    if np.linalg.cond(m) > 1e12:
        raise DesignError("Diophantine equation: A(z) and B(z) (nearly) share a factor; the plant "
                          "is not controllable from the command")
    x = np.linalg.solve(m, c)
    return x[:nr + 1], x[nr + 1:] / scale


@dataclass(frozen=True, eq=False)
class RSTDesign:
    """R(z) u = t0 z^deg R r - S(z) y (coefficients ``r``, ``s`` descending, R monic);
    ``b_plus`` the cancelled (monic) zero factor; the output reaches the step after
    ``settling_samples``."""

    r: np.ndarray
    s: np.ndarray
    t0: float
    b_plus: np.ndarray
    settling_samples: int

    def __post_init__(self) -> None:
        for name in ("r", "s", "b_plus"):
            object.__setattr__(self, name, _ro(getattr(self, name)))


def _split(poly: PlantPolynomials, variant: str) -> tuple[np.ndarray, np.ndarray]:
    zeros = poly.zeros
    inside = np.abs(zeros) < 1.0 if variant == "minimal" else np.zeros(zeros.size, bool)
    b_plus = np.real(np.poly(zeros[inside])) if inside.any() else np.ones(1)
    rest = zeros[~inside]
    b_minus = poly.b[0] * (np.real(np.poly(rest)) if rest.size else np.ones(1))
    return b_plus, b_minus


def polynomial_design(poly: PlantPolynomials, variant: str = "ripple_free", *,
                      integral: bool = True) -> RSTDesign:
    """The ripple-free or minimal-prototype (``variant``) dead-beat controller of the plant
    polynomials ``poly``, with ``integral`` action (see the module docstring)."""
    if variant not in ("minimal", "ripple_free"):
        raise DesignError(f"variant: expected 'minimal' or 'ripple_free', got {variant!r}")
    n = poly.order
    b_plus, b_minus = _split(poly, variant)
    a1 = np.convolve(poly.a, [1.0, -1.0]) if integral else poly.a
    n_plus = b_plus.size - 1
    deg_cl = a1.size - 1 + n - 1 - n_plus
    r_bar, s = solve_diophantine(a1, b_minus, np.r_[1.0, np.zeros(deg_cl)])
    r = np.convolve(b_plus, np.convolve([1.0, -1.0] if integral else [1.0], r_bar))
    s = np.r_[np.zeros(r.size - s.size), s]
    return RSTDesign(r, s, 1.0 / float(np.polyval(b_minus, 1.0)), b_plus, n - n_plus)


@dataclass(frozen=True, eq=False)
class StateDeadBeatDesign:
    """The state variant on a balanced realisation (A, B, C) of b/a: reference-model gain
    ``K0`` (n,), augmented gain ``K`` (n,) and ``k_i``, tracking ``N_x``, ``N_u``, observer
    gain ``M`` (n,) of the current-form observer (``observer``: "deadbeat" or "kalman"), at
    ``sample_time_s`` [s]."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    K0: np.ndarray
    K: np.ndarray
    k_i: float
    N_x: np.ndarray
    N_u: float
    M: np.ndarray
    observer: str
    sample_time_s: float

    def __post_init__(self) -> None:
        for name in ("A", "B", "C", "K0", "K", "N_x", "M"):
            object.__setattr__(self, name, _ro(getattr(self, name)))

    def closed_loop_matrix(self) -> np.ndarray:
        """[[A, 0], [-Ts C, 1]] - [B; 0] [K, k_i]: nilpotent, all its eigenvalues at 0."""
        aa, ba = augment(self.A, self.B, self.C, self.sample_time_s)
        return aa - np.outer(ba[:, 0], np.r_[self.K, self.k_i])


def state_design(poly: PlantPolynomials, *, observer: str = "deadbeat", input_noise_V: float = 0.1,
                 stroke_sigma_m: float = 3e-7) -> StateDeadBeatDesign:
    """Dead-beat gains and observer for the state variant of the plant polynomials ``poly``
    (see the module docstring). The Kalman ``observer`` assumes ``input_noise_V`` [V] of
    input noise and ``stroke_sigma_m`` [m] of stroke noise."""
    if observer not in ("deadbeat", "kalman"):
        raise DesignError(f"observer: expected 'deadbeat' or 'kalman', got {observer!r}")
    n = poly.order
    b = np.r_[np.zeros(n + 1 - poly.b.size), poly.b]
    A = np.eye(n, k=1)                       # observable canonical form of b/a
    A[:, 0] = -poly.a[1:]
    B, C = b[1:, None].copy(), np.eye(1, n)
    t = balance_system(A, B, C)
    A, B, C = A * t / t[:, None], B / t[:, None], C * t
    k0 = ackermann_gain(A, B, np.zeros(n))
    aa, ba = augment(A, B, C, poly.sample_time_s)
    ka = ackermann_gain(aa, ba, np.zeros(n + 1))
    n_x, n_u = tracking_gains(A, B, C)
    if observer == "deadbeat":
        m = np.linalg.solve(A, ackermann_gain(A.T, C.T, np.zeros(n)))
    else:
        qw = input_noise_V ** 2 * B @ B.T + 1e-9 * input_noise_V ** 2 * np.abs(B @ B.T).max() * np.eye(n)
        m = kalman_gain(A, C, qw, np.array([[stroke_sigma_m ** 2]]))[0][:, 0]
    return StateDeadBeatDesign(A, B, C, k0, ka[:n], float(ka[n]), n_x, n_u, m, observer, poly.sample_time_s)


def _command_response(poly: PlantPolynomials, variant: str, step_m: float) -> np.ndarray:
    """u(k) [V] for a reference step on the linear model: u/r = A(z) / (B+(z) B-(1) z^(n - deg B+))
    (the state variant's reference model gives the ripple-free trajectory)."""
    b_plus, b_minus = _split(poly, "minimal" if variant == "minimal" else "ripple_free")
    n = poly.order
    den = np.r_[b_plus, np.zeros(n - b_plus.size + 1)]
    rho = np.abs(np.roots(b_plus)).max() if b_plus.size > 1 else 0.0
    extra = 0 if rho < 1e-12 else min(int(math.ceil(math.log(1e-9) / math.log(rho))), 100000)
    num = poly.a / float(np.polyval(b_minus, 1.0))
    return scipy.signal.lfilter(num, den, np.full(n + 2 + extra, float(step_m)))


def check_command(design_model: DesignModel, variant: str, step_m: float, sample_time_s: float | None = None,
                  *, cancel_tol: float = 1e-2) -> float:
    """Peak |command| [V] of the dead-beat design at ``sample_time_s`` [s] (default the model's)
    for a reference step of ``step_m`` [m] on the linear model ``design_model``, before the
    dead-zone compensation; ``variant`` and ``cancel_tol`` as for :class:`DeadBeat`."""
    if variant not in VARIANTS:
        raise DesignError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
    poly = plant_polynomials(_model_at(design_model, sample_time_s), cancel_tol=cancel_tol)
    return float(np.abs(_command_response(poly, variant, step_m)).max())


def choose_sample_time(design_model: DesignModel, step_m: float, variant: str = "ripple_free", *,
                       command_limit_V: float = 10.0, candidates: Sequence[float] | None = None,
                       cancel_tol: float = 1e-2) -> float:
    """The smallest of ``candidates`` [s] (default 1 ms ... 250 ms in steps of the stand's sample
    time) whose dead-beat command for a step of ``step_m`` stays within ``command_limit_V``,
    on ``design_model``; ``variant`` and ``cancel_tol`` as for :class:`DeadBeat`."""
    base = 1.0 / design_model.params.stand.sample_rate_Hz
    cands = sorted(float(c) for c in (candidates if candidates is not None else base * np.arange(1, 251)))
    if not cands or not all(math.isfinite(c) and c > 0 for c in cands):
        raise DesignError(f"candidates: expected positive sample times, got {list(cands)[:5]}")
    best = math.inf
    for ts in cands:
        peak = check_command(design_model, variant, step_m, ts, cancel_tol=cancel_tol)
        if peak <= command_limit_V:
            return float(round(ts, 12))
        best = min(best, peak)
    raise DesignError(f"dead-beat ({variant}) command {best:.4g} V beyond the {command_limit_V:g} V limit "
                      f"at every sample time up to {cands[-1]:g} s (step {step_m:g} m)")


class DeadBeat(Controller):
    """Dead-beat controller (see the module docstring).

    Parameters
    ----------
    design_model : DesignModel
        Resampled to the dead-beat sample time (needs its continuous model unless the times agree).
    variant : {"state", "minimal", "ripple_free"}
    sample_time_s : float, optional
        Dead-beat sample time [s], a multiple of ``base_sample_time_s``; default
        :func:`choose_sample_time` for a step of ``design_step_m`` within the command limit
        less the dead-zone compensation. Kept as ``control_sample_time_s``; the Controller's
        ``sample_time_s`` is the base sample time, the interval at which ``step`` is called.
    command_limit_V : float
    dead_zone : bool
        Add the inverse of the amplifier's dead zone (``design_model.dead_zone_V``).
    observer : {"deadbeat", "kalman"}
        Observer of the state variant (from the stroke).
    integral : bool
        Integral action ((z - 1) in R; the error integral in the state variant).
    design_step_m : float
        Reference step [m] the default sample time is sized for.
    base_sample_time_s : float, optional
        Interval between calls of ``step`` [s] (the runner's); default the stand's 1 / sample rate.
    operating_point : float, optional
        Stroke [m] of the linearisation; default the first measured stroke.
    cancel_tol : float
        Pole-zero pairs closer than this (relative, :func:`~tlw.design.statefb.near_cancelled`)
        are left out of the design polynomials.
    """

    name = "deadbeat"

    def __init__(self, design_model: DesignModel, *, variant: str = "state", sample_time_s: float | None = None,
                 command_limit_V: float = 10.0, dead_zone: bool = True, observer: str = "deadbeat",
                 integral: bool = True, design_step_m: float = 0.01, base_sample_time_s: float | None = None,
                 operating_point: float | None = None, cancel_tol: float = 1e-2) -> None:
        base = (1.0 / design_model.params.stand.sample_rate_Hz if base_sample_time_s is None
                else float(base_sample_time_s))
        super().__init__(base, command_limit_V)
        if variant not in VARIANTS:
            raise DesignError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
        self.dead_zone = DeadZoneCompensation(design_model.dead_zone_V if dead_zone else 0.0)
        self._v_max = self.command_limit_V - self.dead_zone.width_V
        if self._v_max <= 0:
            raise DesignError(f"command_limit_V: expected above the dead zone {self.dead_zone.width_V} V, "
                              f"got {command_limit_V} V")
        if sample_time_s is None:
            cands = base * np.arange(1, 251)
            sample_time_s = choose_sample_time(design_model, design_step_m, variant,
                                               command_limit_V=self._v_max,
                                               candidates=cands, cancel_tol=cancel_tol)
        hold = int(round(sample_time_s / base))
        if hold < 1 or not math.isclose(hold * base, sample_time_s, rel_tol=1e-9):
            raise DesignError(f"sample_time_s: expected a multiple of the base sample time {base:g} s, "
                              f"got {sample_time_s:g} s")
        self.variant, self.integral, self.observer = variant, bool(integral), observer
        self.base_sample_time_s, self.hold_samples = base, hold
        self.control_sample_time_s = hold * base
        self.design_model = _model_at(design_model, self.control_sample_time_s)
        self.polynomials = plant_polynomials(self.design_model, cancel_tol=cancel_tol)
        self.design_step_m = float(design_step_m)
        if variant == "state":
            st = design_model.params.stand
            sigma = math.hypot(st.position_noise_m, st.position_quantum_m / math.sqrt(12.0))
            self.design = state_design(self.polynomials, observer=observer, stroke_sigma_m=sigma)
            d = self.design
            self._observer = LinearObserver(d.A, d.B, d.C, d.M[:, None])
        else:
            self.design = polynomial_design(self.polynomials, variant, integral=self.integral)
        self._op_given = operating_point
        self._reset()

    def loop_transfer(self, design_model: DesignModel | None = None) -> control.TransferFunction:
        """The loop broken at the plant input, L(z) = b s / (a r) at the dead-beat's sample time,
        on the design polynomials (the cancelled slow pole-zero pair left out); ``design_model``
        is not used (the law's own model is)."""
        if self.variant == "state":
            raise DesignError("loop_transfer: only for the polynomial (minimal, ripple_free) variants")
        num = np.polymul(self.polynomials.b, self.design.s)
        den = np.polymul(self.polynomials.a, self.design.r)
        return control.tf(num, den, self.control_sample_time_s)

    def _reset(self) -> None:
        self._op = self._op_given
        self._calls = 0
        self._held = 0.0
        if self.variant == "state":
            self._observer.reset()
            self._xm = np.zeros(self.design.A.shape[0])
            self._xi = 0.0
        else:
            n = self.design.r.size
            self._y = deque([0.0] * n, maxlen=n)
            self._u = deque([0.0] * (n - 1), maxlen=max(n - 1, 1))

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        if self._calls % self.hold_samples == 0:
            if self._op is None:
                self._op = float(measurement[0])
            self._held = self._update(reference_m - self._op, float(measurement[0]) - self._op)
        self._calls += 1
        return self._held

    def _update(self, r: float, y: float) -> float:
        if self.variant == "state":
            d, xm = self.design, self._xm
            x = self._observer.update([y])
            um = saturate(float(-d.K0 @ (xm - d.N_x * r) + d.N_u * r), self._v_max)
            v = um - float(d.K @ (x - xm)) - (d.k_i * self._xi if self.integral else 0.0)
            if self.integral and abs(v) <= self._v_max:
                self._xi += self.control_sample_time_s * (float(d.C[0] @ xm) - y)
            self._xm = d.A @ xm + d.B[:, 0] * um
            v_eff = saturate(v, self._v_max)
            self._observer.predict(v_eff)
        else:
            d = self.design
            self._y.appendleft(y)
            v = d.t0 * r - float(np.dot(d.s, self._y)) - float(np.dot(d.r[1:], list(self._u)[:d.r.size - 1]))
            v_eff = saturate(v, self._v_max)
            if d.r.size > 1:
                self._u.appendleft(v_eff)
        return saturate(self.dead_zone(v_eff), self.command_limit_V)

    def describe(self) -> dict[str, Any]:
        out = {**super().describe(), "variant": self.variant,
               "control_sample_time_s": self.control_sample_time_s,
               "base_sample_time_s": self.base_sample_time_s, "hold_samples": self.hold_samples,
               "integral": self.integral, "dead_zone_V": self.dead_zone.width_V,
               "plant_a": self.polynomials.a.tolist(), "plant_b": self.polynomials.b.tolist(),
               "removed_poles": [[float(p.real), float(p.imag)] for p in self.polynomials.removed_poles],
               "design_step_m": self.design_step_m,
               "peak_command_V": check_command(self.design_model, self.variant, self.design_step_m),
               "operating_point_m": self._op}
        d = self.design
        if self.variant == "state":
            out.update(observer=self.observer, K0=d.K0.tolist(), K=d.K.tolist(), k_i_V_per_m_s=d.k_i,
                       N_x=d.N_x.tolist(),
                       N_u_V_per_m=d.N_u, observer_gain=d.M.tolist(), settling_samples=self.polynomials.order)
        else:
            out.update(R=d.r.tolist(), S=d.s.tolist(), t0_V_per_m=d.t0, B_plus=d.b_plus.tolist(),
                       settling_samples=d.settling_samples)
        return out


def pressure_usage(design_model: DesignModel, step_m: float, sample_time_s: float, *,
                   cancel_tol: float = 1e-2) -> float | None:
    """How far the ripple-free dead-beat move of ``step_m`` [m] at the period ``sample_time_s``
    [s] drives the chamber pressures of the linear model towards supply or tank: the largest
    excursion as a share of the room at the holding point (1: a chamber reaches supply or tank
    pressure), the model simulated at its own sample time with the staircase held. None for a
    model without the plant's states (an identified command -> stroke model). ``design_model``
    is the linear model, ``cancel_tol`` as for :class:`DeadBeat`."""
    if not is_physical_model(design_model):
        return None
    base = design_model.sample_time_s
    hold = int(round(sample_time_s / base))
    if hold < 1 or not math.isclose(hold * base, sample_time_s, rel_tol=1e-9):
        raise DesignError(f"sample_time_s: expected a multiple of the model's sample time {base:g} s, "
                          f"got {sample_time_s:g} s")
    poly = plant_polynomials(_model_at(design_model, sample_time_s), cancel_tol=cancel_tol)
    levels = _command_response(poly, "ripple_free", step_m)[:poly.order + 1]
    A, B, _ = system_arrays(design_model.sys_d)
    x, lo, hi = np.zeros(A.shape[0]), np.zeros(2), np.zeros(2)
    for u in np.repeat(np.r_[levels, levels[-1]], hold):
        x = A @ x + B[:, 0] * u
        lo, hi = np.minimum(lo, x[2:4]), np.maximum(hi, x[2:4])
    params = design_model.params
    op = steady_state(params, design_model.operating_stroke_m, 0.0)
    p0 = np.array([op.pressure_1_Pa, op.pressure_2_Pa])
    p_s, p_t = params.supply.supply_pressure_Pa, params.supply.tank_pressure_Pa
    return float(max(np.max(hi / (p_s - p0)), np.max(-lo / (p0 - p_t))))


def choose_settling_period(design_model: DesignModel, step_m: float, *, command_limit_V: float,
                           pressure_fraction: float = 2.0 / 3.0, max_hold: int = 250,
                           cancel_tol: float = 1e-2) -> float:
    """The shortest dead-beat period [s], a multiple of the model's sample time (up to
    ``max_hold`` of it), whose ripple-free move of ``step_m`` [m] keeps the command within
    ``command_limit_V`` [V] (:func:`check_command`) and, for a model with the plant's states,
    the chamber pressures within ``pressure_fraction`` of their room to supply and tank
    (:func:`pressure_usage`): the move the valve and the cylinder can really make. A model
    without pressures (an identified command -> stroke model) cannot tell how hard the move
    brakes; for it the period is the shortest whose command staircase does not reverse (the
    resonance itself, not a braking pulse of the valve, stops the load). ``design_model`` is
    the linear model, ``cancel_tol`` as for :class:`DeadBeat`."""
    if not (0.0 < pressure_fraction <= 1.0):
        raise DesignError(f"pressure_fraction: expected a share in (0, 1], got {pressure_fraction}")
    base = design_model.sample_time_s
    first = choose_sample_time(design_model, step_m, "ripple_free", command_limit_V=command_limit_V,
                               candidates=base * np.arange(1, max_hold + 1), cancel_tol=cancel_tol)
    for hold in range(int(round(first / base)), max_hold + 1):
        ts = float(round(hold * base, 12))
        use = pressure_usage(design_model, step_m, ts, cancel_tol=cancel_tol)
        if use is None:
            poly = plant_polynomials(_model_at(design_model, ts), cancel_tol=cancel_tol)
            levels = _command_response(poly, "ripple_free", math.copysign(1.0, step_m))[:poly.order]
            if np.all(levels >= 0.0):
                return ts
        elif use <= pressure_fraction:
            return ts
    why = (f"chamber pressures beyond {pressure_fraction:g} of their range" if is_physical_model(design_model)
           else "the command staircase reverses")
    raise DesignError(f"dead-beat move of {step_m:g} m: {why} at every period up to {max_hold * base:g} s")


class DampedDeadBeat(Controller):
    """Finite settling of the reference step around a damped loop (see the module docstring).

    Called every ``sample_time_s`` (the design model's, the stand's 1 ms), where the damping
    loop runs:

        u = u_m - K (x_hat - x_m) - k_i x_i,    x_i+ = x_i + dt (y_m - y),

    [K, k_i] the discrete LQR of the model augmented with the error integral (Bryson's weights,
    the stroke's at ``stroke_error_m``, :func:`tlw.design.statefb.lqr_gains`) and x_hat the
    steady-state Kalman filter from the stroke and, for a model with the plant's states, both
    chamber pressures (the load force p1 A1 - p2 A2 is the acceleration the resonance needs for
    its damping). The reference enters
    through the ripple-free dead-beat command of the period ``control_sample_time_s`` (a
    staircase of ``settling_samples`` + 1 levels, u_m/r = A(z) / (B(1) z^n) on that period,
    :func:`polynomial_design`), as a filter of the reference with taps every ``hold_samples``
    calls, and x_m, y_m = C x_m the model's response to it: on the linear model x = x_m, the
    damping loop does nothing and the stroke reaches the reference after ``settling_samples``
    periods and stays.

    Parameters
    ----------
    design_model : DesignModel
        At the rate of the damping loop.
    sample_time_s : float, optional
        Dead-beat period [s], a multiple of the design model's sample time; default
        :func:`choose_settling_period` for ``design_step_m``: within ``command_fraction`` of
        the command limit less the dead zone and ``pressure_fraction`` of the chambers' room.
    measured : tuple of str, optional
        ``MEASURED`` (stroke and pressures, the default for a model with the plant's states)
        or ``("stroke_m",)`` (the default otherwise, e.g. an identified command -> stroke model:
        the Kalman filter's velocity estimate then carries the damping).
    command_fraction : float
        Share of the command range the reference staircase may use; the rest is the loop's.
    pressure_fraction : float
        Share of the chambers' room to supply and tank the move may use on the linear model
        (:func:`choose_settling_period`); 2/3 after Merritt's rule for valve-controlled drives.
    dead_zone : bool
        Add the inverse of the amplifier's dead zone (``design_model.dead_zone_V``), once, at
        the output (:class:`~tlw.design.base.DeadZoneCompensation`).
    operating_point : sequence of 3 float, optional
        Stroke [m] and pressures [Pa] of the linearisation; default the first measurement.
    stroke_error_m : float
        Bryson's largest acceptable stroke error [m] in the LQR weights (default 0.5 mm instead
        of :data:`tlw.design.statefb.BRYSON`'s 1 mm: a stiffer position loop against the
        friction, see the module docstring); the other weights are Bryson's.
    Q, R : optional
        LQR weights of the augmented model, replacing the default ones.
    input_noise_V : float
        Kalman process noise on the command [V], 1 sigma per sample.
    command_limit_V : float, optional
        Command limit [V]; default the design model's.
    design_step_m : float
        Reference step [m] the default period is sized for.
    cancel_tol : float
        Pole-zero pairs closer than this (relative, :func:`~tlw.design.statefb.near_cancelled`)
        are left out of the design polynomials; the reference filter cancels them exactly.
    """

    name = "deadbeat"

    def __init__(self, design_model: DesignModel, *, sample_time_s: float | None = None,
                 measured: tuple[str, ...] | None = None, command_limit_V: float | None = None,
                 dead_zone: bool = True, design_step_m: float = 0.01, command_fraction: float = 0.8,
                 pressure_fraction: float = 2.0 / 3.0, stroke_error_m: float = 5e-4,
                 operating_point: Sequence[float] | None = None, Q=None, R=None,
                 input_noise_V: float = 0.3, cancel_tol: float = 1e-2) -> None:
        limit = design_model.command_limit_V if command_limit_V is None else command_limit_V
        super().__init__(design_model.sample_time_s, limit)
        self.dead_zone = DeadZoneCompensation(design_model.dead_zone_V if dead_zone else 0.0)
        self._v_max = self.command_limit_V - self.dead_zone.width_V
        if self._v_max <= 0:
            raise DesignError(f"command_limit_V: expected above the dead zone {self.dead_zone.width_V} V, "
                              f"got {limit} V")
        if not (0.0 < command_fraction <= 1.0):
            raise DesignError(f"command_fraction: expected a share in (0, 1], got {command_fraction}")
        if not (math.isfinite(design_step_m) and design_step_m != 0.0):
            raise DesignError(f"design_step_m: expected a non-zero step, got {design_step_m}")
        physical = is_physical_model(design_model)
        measured = (MEASURED if physical else MEASURED[:1]) if measured is None else tuple(measured)
        if measured not in (MEASURED[:1], MEASURED):
            raise DesignError(f"measured: expected {MEASURED[:1]} or {MEASURED}, got {measured}")
        if measured == MEASURED and not physical:
            raise DesignError(f"measured pressures need a model with the plant's states; "
                              f"{design_model.source} has others")
        base = self.sample_time_s
        if sample_time_s is None:
            sample_time_s = choose_settling_period(design_model, design_step_m,
                                                   command_limit_V=command_fraction * self._v_max,
                                                   pressure_fraction=pressure_fraction,
                                                   cancel_tol=cancel_tol)
        hold = int(round(sample_time_s / base))
        if hold < 1 or not math.isclose(hold * base, sample_time_s, rel_tol=1e-9):
            raise DesignError(f"sample_time_s: expected a multiple of the base sample time {base:g} s, "
                              f"got {sample_time_s:g} s")
        self.design_model, self.measured = design_model, measured
        self.hold_samples, self.control_sample_time_s = hold, hold * base
        self.design_step_m, self.command_fraction = float(design_step_m), float(command_fraction)
        self.pressure_fraction = float(pressure_fraction)
        self.polynomials = plant_polynomials(_model_at(design_model, self.control_sample_time_s),
                                             cancel_tol=cancel_tol)
        n = self.settling_samples = self.polynomials.order
        levels = _command_response(self.polynomials, "ripple_free", 1.0)[:n + 1]
        #: Taps of the reference filter u_m(k) = sum_i taps[i] r(k - i hold_samples) [V/m].
        self.taps = _ro(np.diff(np.r_[0.0, levels]))
        self.A, self.B, self.C = system_arrays(design_model.sys_d)
        poles, zeros = np.linalg.eigvals(self.A), transmission_zeros(self.A, self.B, self.C)
        pairs = []
        for p in poles[near_cancelled(poles, zeros, cancel_tol)]:
            q = zeros[np.argmin(np.abs(zeros - p))]
            if abs(p.imag) < 1e-12 and abs(q.imag) < 1e-12 and abs(q) < 1.0:
                pairs.append((float(p.real), float(q.real)))
        #: (pole, zero) of each nearly cancelled pair the reference filter cancels exactly.
        self.slow_pairs = tuple(pairs)
        if Q is None:
            if not (math.isfinite(stroke_error_m) and stroke_error_m > 0):
                raise DesignError(f"stroke_error_m: expected a positive stroke error, got {stroke_error_m}")
            Q = bryson_weights(design_model)[0]
            n = self.A.shape[0]
            Q[:n, :n] += self.C.T @ self.C * (stroke_error_m ** -2 - BRYSON["stroke_m"] ** -2)
        self.stroke_error_m = float(stroke_error_m)
        self.gains = lqr_gains(design_model, Q, R)
        self.kalman = KalmanObserver(design_model, measured=measured, input_noise_V=input_noise_V)
        self._reference = self._reference_model()
        self._op_given = None if operating_point is None else np.asarray(operating_point, float).reshape(3)
        self._reset()

    def _reset(self) -> None:
        self.kalman.reset()
        self._op = self._op_given
        self._g = np.zeros(self._reference["A_g"].shape[0])
        self._xs = np.zeros(self.A.shape[0])
        self._xi = 0.0

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        if self._op is None:
            self._op = measurement.copy()
        z = measurement - self._op
        r = reference_m - self._op[0]
        ref, g = self._reference, self.gains
        um = float(ref["C_um"] @ self._g) + ref["D_um"] * r
        xm = self._xs + ref["X_g"] @ self._g
        x = self.kalman.update(z[self.kalman.channels])
        v = float(um - g.state_gain @ (x - xm) - g.integral_gain * self._xi)
        v_eff = saturate(v, self._v_max)
        if abs(v) <= self._v_max:                        # anti-windup: hold the integral
            self._xi += self.sample_time_s * (float(self.C[0] @ xm) - float(z[0]))
        self._g = ref["A_g"] @ self._g + ref["B_g"] * r
        self._xs = ref["A_s"] @ self._xs + ref["B_s"] * um
        self.kalman.predict(v_eff)
        return saturate(self.dead_zone(v_eff), self.command_limit_V)

    def _reference_model(self) -> dict[str, Any]:
        """The reference path r -> (u_m, x_m) at ``sample_time_s``, realised without the design
        model's unstable poles (module docstring).

        Filter state g = (s, h): s the slow pairs' (z - p) / (z - q) applied to r (output rho),
        h = (rho(k-1), ..., rho(k - n hold)); u_m = C_um g + D_um r, the staircase taps every
        ``hold_samples``. x_m = x_s + X_g g: x_s+ = A_s x_s + B_s u_m is the model without its
        poles on or outside the unit circle (there A_s has 0), and each such mode lambda (the
        integrator; gravity's negative stiffness makes it 1 + 4e-8 at 1 ms) is the FIR
        Q(z) / z^(n hold) of h, Q the quotient of the staircase polynomial by (z - lambda): the
        staircase has that zero (its taps are the coefficients of A(z) / B(1) on the period), so
        the mode's pole cancels and the reference path is stable."""
        A, B = self.A, self.B[:, 0]
        h, nh = self.hold_samples, self.settling_samples * self.hold_samples
        pairs = self.slow_pairs
        m = len(pairs)
        a_sp = np.zeros((m, m))
        c_sp = np.array([q - p for p, q in pairs]).reshape(1, m)
        for i, (p, q) in enumerate(pairs):            # stage i: s+ = q s + in, out = in + (q - p) s
            a_sp[i, :i] = c_sp[0, :i]
            a_sp[i, i] = q
        a_g = np.zeros((m + nh, m + nh))
        b_g = np.zeros(m + nh)
        a_g[:m, :m], b_g[:m] = a_sp, 1.0
        a_g[m, :m], b_g[m] = c_sp[0], 1.0                # h_1+ = rho
        a_g[m + 1:, m:m + nh - 1] = np.eye(nh - 1)
        t0 = float(self.taps[0])
        c_um = np.zeros(m + nh)
        c_um[:m] = t0 * c_sp[0]
        dense = np.zeros(nh + 1)                          # staircase polynomial, descending powers
        for i, t in enumerate(self.taps):
            dense[i * h] = t
            if i:
                c_um[m + i * h - 1] = t
        # modes of A on or outside the unit circle, in balanced coordinates
        t = balance_system(A, B[:, None], self.C)
        lam, v_s = np.linalg.eig(A * t / t[:, None])
        w_s = np.linalg.inv(v_s)
        p_u, x_g = np.zeros_like(A), np.zeros((A.shape[0], m + nh))
        a_s = A.copy()
        for k in np.flatnonzero(np.abs(lam) >= 1.0 - 1e-9):
            if abs(lam[k].imag) > 1e-12:
                continue
            quotient, rem = np.polydiv(dense, [1.0, -lam[k].real])
            if abs(rem[-1]) > 1e-8 * np.abs(dense).sum():
                continue                                   # no cancelling zero: keep the mode
            v, w = np.real(v_s[:, k]) * t, np.real(w_s[k]) / t
            p_u += np.outer(v, w)
            a_s -= lam[k].real * np.outer(v, w)
            x_g[:, m:] += np.outer(v, (w @ B) * quotient)
        b_s = B - p_u @ B
        return {"A_g": a_g, "B_g": b_g, "C_um": c_um, "D_um": t0, "X_g": x_g, "A_s": a_s, "B_s": b_s}

    def _regulator(self):
        """(A, B, C, D) of the damping loop alone, measured channels (stroke, p1, p2) -> command,
        states (x(k|k-1), x_i); and the pieces the full law adds."""
        A, B = self.A, self.B
        n = A.shape[0]
        cm, m = self.kalman.C, self.kalman.M
        k, ki = self.gains.state_gain.reshape(1, n), float(self.gains.integral_gain)
        sel = np.zeros((cm.shape[0], 3))
        for i, ch in enumerate(self.kalman.channels):
            sel[i, ch] = 1.0
        i_mc = np.eye(n) - m @ cm
        c_r = np.hstack([-k @ i_mc, [[-ki]]])
        d_r = -k @ m @ sel
        a_r = np.block([[A @ i_mc, np.zeros((n, 1))], [np.zeros((1, n)), np.ones((1, 1))]])
        b_r = np.vstack([A @ m @ sel, np.zeros((1, 3))])
        b_r[n, 0] = -self.sample_time_s
        a_r[:n] += B @ c_r
        b_r[:n] += B @ d_r
        return a_r, b_r, c_r, d_r

    def measurement_law(self) -> control.StateSpace:
        """The law without saturation, at ``sample_time_s``: inputs (reference_m, stroke_m,
        pressure_1_Pa, pressure_2_Pa) as deviations from the operating point (the first
        measurement), output the command [V] before the dead-zone compensation. States: the
        reference filter's g, x_s (:meth:`_reference_model`), x(k|k-1), x_i, all zero at the
        start. The pressures have zero gain when only the stroke is measured."""
        A, B, C = self.A, self.B, self.C
        n, ts = A.shape[0], self.sample_time_s
        ref = self._reference
        a_r, b_r, c_r, d_r = self._regulator()
        k = self.gains.state_gain.reshape(1, n)
        ng, nr = ref["A_g"].shape[0], a_r.shape[0]
        c_um, x_g = ref["C_um"].reshape(1, ng), ref["X_g"]
        gs, xs, xp, xi = slice(0, ng), slice(ng, ng + n), slice(ng + n, ng + 2 * n), ng + 2 * n
        big_a = np.zeros((ng + n + nr, ng + n + nr))
        big_b = np.zeros((ng + n + nr, 4))
        big_a[gs, gs], big_b[gs, 0] = ref["A_g"], ref["B_g"]
        b_s = ref["B_s"].reshape(n, 1)
        big_a[xs, gs], big_a[xs, xs], big_b[xs, 0] = b_s @ c_um, ref["A_s"], ref["B_s"] * ref["D_um"]
        big_a[ng + n:, ng + n:], big_b[ng + n:, 1:] = a_r, b_r
        # v = u_m + K x_m + (the damping loop's part); the observer is driven by the whole v
        c_ff = np.hstack([c_um + k @ x_g, k])             # u_m + K x_m on (g, x_s)
        big_a[xp, :ng + n] += B @ c_ff
        big_b[xp, 0] += B[:, 0] * ref["D_um"]
        big_a[xi, gs] = ts * (C[0] @ x_g)                 # x_i+ = x_i + dt (C x_m - y)
        big_a[xi, xs] = ts * C[0]
        c_v = np.hstack([c_ff, c_r])
        d_v = np.hstack([[[ref["D_um"]]], d_r])
        return control.ss(big_a, big_b, c_v, d_v, ts, inputs=["reference_m", *MEASURED],
                          outputs=["command_V"])

    def plant_with_pressures(self, design_model: DesignModel | None = None) -> control.StateSpace:
        """The plant from the command [V] to (stroke [m], p1 [Pa], p2 [Pa]) at ``sample_time_s``:
        the linearisation of ``design_model.params`` at its operating stroke without the Coulomb
        friction (as :func:`~tlw.design.plant_model.design_model_from_plant`), dead zone
        compensated; for a model without the plant's states, its stroke and zero pressures."""
        dm = self.design_model if design_model is None else design_model
        ts = self.sample_time_s
        if is_physical_model(dm):
            params = dm.params.replace("cylinder", coulomb_friction_N=0.0)
            lin = linearise(params, dm.operating_stroke_m, 0.0, outputs=MEASURED,
                            dead_zone="compensated")
            return control.c2d(control.ss(lin.ss.A, lin.ss.B, lin.ss.C, lin.ss.D), ts, "zoh")
        A, B, C = system_arrays(_model_at(dm, ts).sys_d)
        return control.ss(A, B, np.vstack([C[:1], np.zeros((2, A.shape[0]))]), np.zeros((3, 1)), ts)

    def loop_transfer(self, design_model: DesignModel | None = None) -> control.StateSpace:
        """The loop broken at the plant input (r = 0), L(z) = -K(z) P(z): P the plant to the
        measured channels (:meth:`plant_with_pressures`), K the damping loop of the law (the
        reference filter and model are not excited at r = 0); 1 + L has the closed loop's poles.
        ``design_model`` gives the plant (default the design's own)."""
        a_r, b_r, c_r, d_r = self._regulator()
        ctrl = control.ss(a_r, b_r, -c_r, -d_r, self.sample_time_s)
        return control.series(self.plant_with_pressures(design_model), ctrl)

    def describe(self) -> dict[str, Any]:
        how = ("stroke and chamber pressures" if self.measured == MEASURED
               else "the stroke only (observer-based damping)")
        return {**super().describe(),
                "structure": f"ripple-free dead-beat reference around an LQR damping loop from {how}",
                "control_sample_time_s": self.control_sample_time_s, "hold_samples": self.hold_samples,
                "settling_samples": self.settling_samples,
                "settling_time_s": self.settling_samples * self.control_sample_time_s,
                "measured": list(self.measured), "design_step_m": self.design_step_m,
                "command_fraction": self.command_fraction, "reference_taps": self.taps.tolist(),
                "peak_reference_command_V": float(np.abs(np.cumsum(self.taps)).max()
                                                  * abs(self.design_step_m)),
                "plant_a": self.polynomials.a.tolist(), "plant_b": self.polynomials.b.tolist(),
                "state_gain": self.gains.state_gain.tolist(), "integral_gain_V_per_m_s": self.gains.integral_gain,
                "observer_gain": self.kalman.M.tolist(), "dead_zone_V": self.dead_zone.width_V,
                "pressure_fraction": self.pressure_fraction, "stroke_error_m": self.stroke_error_m,
                "operating_point": None if self._op is None else self._op.tolist()}


def default_deadbeat(design_model: DesignModel, step_m: float) -> DampedDeadBeat:
    """The dead-beat design ``tlw design --controller deadbeat`` runs, sized for ``step_m`` [m]:
    :class:`DampedDeadBeat` (see the module docstring for why not the ripple-free loop). From
    an identified model (stroke alone observed) the observer assumes 1 V of input noise
    instead of 0.3 V (it trusts the model less and the encoder more): its phase margin on the
    plant's centred valve is then 33.5 deg instead of 27 deg (measured with the models of
    ``tlw identify --hold``; weighing the stroke error less gives the margin too, but lets
    the resonance ring at 4 Hz by 0.1 mm on the nonlinear plant). ``design_model`` is the
    model designed from."""
    if getattr(design_model, "kind", "plant") == "identified":
        return DampedDeadBeat(design_model, design_step_m=step_m, input_noise_V=1.0)
    return DampedDeadBeat(design_model, design_step_m=step_m)



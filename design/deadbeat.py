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

from tlw.design.base import Controller, DeadZoneCompensation, DesignError, saturate
from tlw.design.plant_model import DesignModel
from tlw.design.statefb import (LinearObserver, _arrays, ackermann_gain, augment,
                                balance_system, kalman_gain, near_cancelled, tracking_gains)

__all__ = ["VARIANTS", "PlantPolynomials", "plant_polynomials", "solve_diophantine", "RSTDesign",
           "polynomial_design", "StateDeadBeatDesign", "state_design", "check_command",
           "choose_sample_time", "DeadBeat"]

VARIANTS = ("state", "minimal", "ripple_free")


def _ro(a) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PlantPolynomials:
    """G(z) = b(z) / a(z), coefficients in descending powers of z (``a`` monic, degree n)."""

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
    """b(z)/a(z) of ``design_model.sys_d``, without the nearly cancelled pole-zero pairs.

    The numerator comes from the Markov parameters h_k = C A^(k-1) B of the balanced system,
    b = a * h (convolution): accurate where the roots of a badly scaled pencil are not.
    """
    A, B, C = _arrays(design_model.sys_d)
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
    """R(z) u = t0 z^deg R r - S(z) y (descending coefficients, R monic); ``b_plus`` the
    cancelled (monic) zero factor; the output reaches the step after ``settling_samples``."""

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
    """The ripple-free or minimal-prototype dead-beat controller (see the module docstring)."""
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
    gain ``M`` (n,) of the current-form observer."""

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
    """Dead-beat gains and observer for the state variant (see the module docstring)."""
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
    for a reference step of ``step_m`` [m] on the linear model, before the dead-zone compensation."""
    if variant not in VARIANTS:
        raise DesignError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
    poly = plant_polynomials(_model_at(design_model, sample_time_s), cancel_tol=cancel_tol)
    return float(np.abs(_command_response(poly, variant, step_m)).max())


def choose_sample_time(design_model: DesignModel, step_m: float, variant: str = "ripple_free", *,
                       command_limit_V: float = 10.0, candidates: Sequence[float] | None = None,
                       cancel_tol: float = 1e-2) -> float:
    """The smallest of ``candidates`` [s] (default 1 ms ... 250 ms in steps of the stand's sample
    time) whose dead-beat command for a step of ``step_m`` stays within ``command_limit_V``."""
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
        on the design polynomials (the cancelled slow pole-zero pair left out)."""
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
            out.update(observer=self.observer, K0=d.K0.tolist(), K=d.K.tolist(), k_i=d.k_i,
                       N_x=d.N_x.tolist(),
                       N_u=d.N_u, observer_gain=d.M.tolist(), settling_samples=self.polynomials.order)
        else:
            out.update(R=d.r.tolist(), S=d.s.tolist(), t0=d.t0, B_plus=d.b_plus.tolist(),
                       settling_samples=d.settling_samples)
        return out

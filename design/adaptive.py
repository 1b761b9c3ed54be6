"""Adaptive positioning controllers: an indirect self-tuning RST regulator and a gain schedule.

**Self-tuner** (:class:`SelfTuningController`): the indirect pole-placement self-tuner with
integral action of Astrom & Wittenmark, *Adaptive Control*, 2nd ed., 1995, ch. 3 (the RST
pole-placement design and its self-tuning version). At every control instant it

1. updates the ARX estimate ``A(q^-1) dy(t) = q^-nk B(q^-1) du(t)`` (``d = 1 - q^-1``: the
   increments remove the unknown offsets, the stroke and the command that holds the piston
   against the valve's leakage creep, and a constant Coulomb force while sliding one way);
2. solves ``A R + q^-nk B S = A_m A_o`` with ``R = (1 - q^-1) R'`` (:func:`solve_rst`);
3. applies ``R u = T r - S y``, ``T = t0 A_o``, ``t0 = A_m(1)/B(1)``, in the anti-windup form
   ``A_o v = T r - S y + (A_o - R) u``, ``u = sat(v)`` (Astrom & Wittenmark, *Computer-Controlled
   Systems*, 3rd ed., 1997, sec. 9.4).

``A_m``: a double pole at ``-bandwidth_rad_per_s``. ``A_o``: each lightly damped pole pair of
the current estimate, damping raised to ``resonance_damping`` at its own natural frequency
(moving a resonance far costs gain and robustness), the rest at
``-observer_rad_per_s``. Orders na = nb = 3 by default (not 2): the integrator and the
resonance pair; an ARX(2, 2) fit of the plant loses the integrator.

**Decimation.** Estimation and law run every ``decimation`` stand samples (default 20: 20 ms),
the command is held in between. At 1 ms the integrator and the 4 Hz resonance put all ARX poles
within 0.03 of z = 1, the regression is badly conditioned and the 0.5 um quantisation is
comparable with the increments; at 20 ms the resonance is 0.5 rad a sample.

**Safeguards.** (i) the estimate starts at the design model discretised at the control rate and
fitted as ARX (:func:`arx_from_model`); (ii) updates only while the piston slides one way faster
than ``motion_threshold_m_per_s`` (default 5 x the friction's regularisation speed) over the
regression window: at rest and at reversals the Coulomb friction and the soft oil column
(stick-slip) are not the linear model, and their data biased the estimate (B fell fivefold in
trials without this); (iii) a dead zone: no update while the a-priori error is below
``update_dead_zone_m`` (default 3 sigma of quantum and noise through ``(1 - q^-1) A``; the dead
zone of robust adaptive control, A&W 1995 ch. 6), which also stops forgetting, so wind-up; (iv)
bounded trace (``max_trace`` of :class:`~tlw.identify.recursive.RecursiveLeastSquares`, A&W 1995
sec. 11.2); (v) a fallback: the RST of the initial model is used until ``min_updates`` updates, and
an estimate with ``B(1) <= 0``, a pole outside ``|z| <= 1.05`` or an ill-conditioned Diophantine
equation is not used. The RLS is :class:`~tlw.identify.recursive.RecursiveLeastSquares`, the engine
of ``RecursiveARX``, because (ii)-(iii) need the regressor to shift without an update.

**Gain schedule** (:class:`GainScheduledController`): a PI tuned by one rule (:func:`tune_pi`, the
targets of the workbench's ``tune_pid``: phase margin 60 deg and gain margin >= 6 dB at the
largest integral gain, which on this plant is the highest crossover the gain margin allows; the
two agree within 3 %) at each payload of a grid, gains interpolated linearly in
the payload. It is scheduled on the known payload (``set_payload``, or a callable returning it each
sample); fed by an estimator (a callable around ``tlw.identify.kalman.PlantStateEstimator(params,
estimate=("payload_kg",))``) it becomes an adaptive controller with that estimator's lag and bias.
A one-point grid is a fixed PI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import control
import numpy as np

from tlw.design.base import Controller, DeadZoneCompensation, DesignError, saturate
from tlw.design.plant_model import DesignModel, design_model_from_plant
from tlw.identify.recursive import RecursiveLeastSquares
from tlw.plant.params import PlantParams

__all__ = ["solve_rst", "arx_from_model", "SelfTuningController", "PIGains", "tune_pi",
           "GainScheduledController"]

_Y_SCALE_M = 1e-3   # the estimator works in mm: a and b (mm/V) are then both of order 0.1-3


def _poly_from_roots(roots) -> np.ndarray:
    """Monic polynomial in q^-1 (ascending powers) with the given z-roots, real coefficients."""
    return np.real(np.poly(np.asarray(roots, complex))) if len(roots) else np.ones(1)


def solve_rst(A, B, Ac, *, nk: int = 1, integral: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-degree solution (R, S) of ``A R + q^-nk B S = Ac`` (polynomials in q^-1).

    Parameters
    ----------
    A : array_like
        ``[1, a_1, .., a_na]``, monic.
    B : array_like
        ``[b_1, .., b_nb]`` (the coefficient of ``u(t - nk)`` first).
    Ac : array_like
        Monic, degree ``<= na + nb + nk - 2 + integral`` (the closed loop's order).
    nk : int
        Input delay in samples, >= 1.
    integral : bool
        Constrain ``R = (1 - q^-1) R'``.

    Returns
    -------
    R, S : ndarray
        Monic R (degree ``nb + nk - 1``) and S (degree ``na - 1 + integral``), ascending powers.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    Ac = np.asarray(Ac, float)
    if nk < 1:
        raise DesignError(f"nk: expected an input delay >= 1 sample, got {nk}")
    if A.ndim != 1 or A.size < 1 or A[0] != 1.0 or Ac.ndim != 1 or Ac[0] != 1.0:
        raise DesignError("A, Ac: expected monic coefficient rows [1, ...]")
    A1 = np.convolve(A, [1.0, -1.0]) if integral else A
    Bq = np.r_[np.zeros(nk), B]
    nr = Bq.size - 2                       # degree of R'
    ns = A1.size - 2                       # degree of S
    n_eq = A1.size - 1 + nr
    if Ac.size - 1 > n_eq:
        raise DesignError(f"Ac: expected degree <= {n_eq}, got {Ac.size - 1}")
    M = np.zeros((n_eq, nr + ns + 1))
    for k in range(1, n_eq + 1):           # the coefficient of q^-k
        for j in range(1, nr + 1):         # r'_j A1_(k-j)
            if 0 <= k - j < A1.size:
                M[k - 1, j - 1] = A1[k - j]
        for j in range(ns + 1):            # s_j (q^-nk B)_(k-j)
            if 0 <= k - j < Bq.size:
                M[k - 1, nr + j] = Bq[k - j]
    rhs = np.zeros(n_eq)
    rhs[:Ac.size - 1] = Ac[1:]
    rhs[:A1.size - 1] -= A1[1:]
    cond = np.linalg.cond(M)
    if not np.isfinite(cond) or cond > 1e12:
        raise DesignError(f"A and B: expected coprime polynomials, got a Sylvester matrix of "
                          f"condition {cond:.3g}")
    x = np.linalg.solve(M, rhs)
    Rp = np.r_[1.0, x[:nr]]
    R = np.convolve(Rp, [1.0, -1.0]) if integral else Rp
    return R, x[nr:]


def arx_from_model(sys_d: control.StateSpace, na: int, nb: int, nk: int) -> np.ndarray:
    """``theta = [a_1..a_na, b_1..b_nb]`` of the ARX model of orders ``na``, ``nb`` and delay
    ``nk`` [samples] nearest to ``sys_d``, a discrete SISO system.

    Equation-error fit on its frequency response (Levy's method): ``A(z) G(z) - z^-nk B(z)``
    minimised over 400 log-spaced frequencies up to Nyquist, each row relative to ``|G|``.
    Exact when the orders suffice; a reduced model otherwise. Units of B: the system's.
    """
    ts = float(sys_d.dt)
    A, Bm, C, D = (np.asarray(m, float) for m in (sys_d.A, sys_d.B, sys_d.C, sys_d.D))
    w = np.logspace(math.log10(1e-3 * math.pi / ts), math.log10(0.95 * math.pi / ts), 400)
    z = np.exp(1j * w * ts)
    eye = np.eye(A.shape[0])
    g = np.array([(C @ np.linalg.solve(zi * eye - A, Bm) + D)[0, 0] for zi in z])
    wt = 1.0 / np.maximum(np.abs(g), 1e-300)
    cols = [g * z ** -(i + 1) * wt for i in range(na)] + [-z ** -(nk + j) * wt for j in range(nb)]
    M = np.array(cols).T
    rhs = -g * wt
    theta, *_ = np.linalg.lstsq(np.vstack([M.real, M.imag]), np.r_[rhs.real, rhs.imag], rcond=None)
    return theta


def _target(theta_a: np.ndarray, ts: float, n: int, wm: float, wo: float, zr: float):
    """(A_m, A_o) of the pole rule in the module docstring for a closed loop of degree n."""
    am = _poly_from_roots([math.exp(-wm * ts)] * 2)
    poles = []
    for p in np.roots(np.r_[1.0, theta_a]) if theta_a.size else []:
        if p.imag > 1e-9 and abs(p) > 1e-9:
            s = np.log(p) / ts
            wn = abs(s)
            if -s.real / wn < zr and len(poles) + 4 <= n:
                sd = wn * complex(-zr, math.sqrt(1.0 - zr * zr))
                poles += [np.exp(sd * ts), np.exp(np.conj(sd) * ts)]
    poles += [math.exp(-wo * ts)] * (n - 2 - len(poles))
    return am, _poly_from_roots(poles)


class SelfTuningController(Controller):
    """Indirect self-tuning RST pole placement with integral action (see the module docstring).

    Parameters
    ----------
    design_model : DesignModel
        Needs the continuous model (it is discretised at the control rate). The controller is
        called at ``design_model.sample_time_s`` [s] (the stand's 1 ms).
    na, nb, nk : int
        ARX orders; default 3, 3, 1: an integrator and the resonance pair (the plant's fourth
        pole is cancelled by a zero), ZOH delay of one sample.
    forgetting : float
        RLS forgetting factor at the control rate (0.995: a memory of 200 control samples, 4 s).
    design : str
        ``"pole-placement"`` (the only one).
    bandwidth_rad_per_s : float
        Double closed-loop pole of ``A_m`` [rad/s]. Default 8: modulus margin Ms = 1.95 on the
        nominal linear plant; the same fixed RST is unstable on the linear plant of twice the
        inflated mass, where the self-tuner keeps the loop stable (tests).
    observer_rad_per_s : float, optional
        Real poles of ``A_o`` [rad/s]; default 3 x bandwidth.
    resonance_damping : float
        Damping ratio given to the estimate's lightly damped poles (0.15: more raises the
        controller's gain at the resonance, Ms 2.3 at 0.3, 2.7 at 0.5).
    closed_loop_poles : sequence of complex, optional
        Explicit continuous poles [rad/s] of ``A_c``: the first two form ``A_m``, the rest
        ``A_o``; their number must be ``na + nb + nk - 1``.
    decimation : int
        Stand samples per control sample (see the module docstring).
    initial_covariance, max_trace : float, optional
        P(0) in (mm, V) units and its trace bound (default trace(P(0))).
    update_dead_zone_m : float, optional
        Prediction-error dead zone [m]; default from the stand's quantum and noise.
    min_updates : int
        Updates before the adapted controller replaces the fallback.
    motion_threshold_m_per_s : float, optional
        Updates need every stroke increment of the window beyond this speed [m/s], one sign.
    adapt : bool
        False freezes the estimate: the fixed RST of the design model.
    dead_zone : bool
        Add the inverse of the amplifier's dead zone to the command.
    """

    name = "self-tuning RST"

    def __init__(self, design_model: DesignModel, *, na: int = 3, nb: int = 3, nk: int = 1,
                 forgetting: float = 0.995, design: str = "pole-placement",
                 bandwidth_rad_per_s: float = 8.0, observer_rad_per_s: float | None = None,
                 resonance_damping: float = 0.15, closed_loop_poles: Sequence[complex] | None = None,
                 decimation: int = 20, initial_covariance: float = 100.0,
                 max_trace: float | None = None, update_dead_zone_m: float | None = None,
                 min_updates: int = 10, motion_threshold_m_per_s: float | None = None,
                 adapt: bool = True, dead_zone: bool = True) -> None:
        super().__init__(design_model.sample_time_s, design_model.command_limit_V)
        if design != "pole-placement":
            raise DesignError(f"design: expected 'pole-placement', got {design!r}")
        if isinstance(decimation, bool) or not isinstance(decimation, (int, np.integer)) or decimation < 1:
            raise DesignError(f"decimation: expected an integer >= 1, got {decimation!r}")
        for key, val in (("na", na), ("nb", nb), ("nk", nk)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise DesignError(f"{key}: expected an integer >= 1, got {val!r}")
        if not (bandwidth_rad_per_s > 0 and 0 < resonance_damping < 1):
            raise DesignError(f"bandwidth_rad_per_s, resonance_damping: expected > 0 and in (0, 1), "
                              f"got {bandwidth_rad_per_s}, {resonance_damping}")
        self.na, self.nb, self.nk = int(na), int(nb), int(nk)
        self.decimation = int(decimation)
        self.control_period_s = self.decimation * design_model.sample_time_s
        self.bandwidth_rad_per_s = float(bandwidth_rad_per_s)
        self.observer_rad_per_s = 3.0 * self.bandwidth_rad_per_s if observer_rad_per_s is None \
            else float(observer_rad_per_s)
        self.resonance_damping = float(resonance_damping)
        self.n_closed_loop = self.na + self.nb + self.nk - 1
        self.closed_loop_poles = None if closed_loop_poles is None else tuple(closed_loop_poles)
        if self.closed_loop_poles is not None and len(self.closed_loop_poles) != self.n_closed_loop:
            raise DesignError(f"closed_loop_poles: expected {self.n_closed_loop} poles "
                              f"(na + nb + nk - 1), got {len(self.closed_loop_poles)}")
        self.adapt = bool(adapt)
        self.min_updates = int(min_updates)
        dm = design_model.with_sample_time(self.control_period_s)
        self.theta_initial = arx_from_model(dm.sys_d, self.na, self.nb, self.nk) \
            / np.r_[np.ones(self.na), np.full(self.nb, _Y_SCALE_M)]
        if np.sum(self.theta_initial[self.na:]) <= 0:
            raise DesignError("design_model: expected a positive static gain B(1) from command "
                              "to stroke increments")
        stand = design_model.params.stand
        if update_dead_zone_m is None:
            sigma = math.sqrt(stand.position_quantum_m ** 2 / 12 + stand.position_noise_m ** 2)
            da = np.convolve(np.r_[1.0, self.theta_initial[:self.na]], [1.0, -1.0])
            update_dead_zone_m = 3.0 * sigma * float(np.linalg.norm(da))
        self.update_dead_zone_m = float(update_dead_zone_m)
        if motion_threshold_m_per_s is None:
            motion_threshold_m_per_s = 5.0 * design_model.params.cylinder.coulomb_velocity_m_per_s
        self.motion_threshold_m_per_s = float(motion_threshold_m_per_s)
        self._dy_min = self.motion_threshold_m_per_s * self.control_period_s / _Y_SCALE_M
        self.rls = RecursiveLeastSquares(self.na + self.nb, forgetting=forgetting,
                                         initial_covariance=initial_covariance,
                                         theta0=self.theta_initial, max_trace=max_trace)
        self._dzc = DeadZoneCompensation(design_model.dead_zone_V if dead_zone else 0.0)
        self._u_limit = self.command_limit_V - self._dzc.width_V
        self.fallback_rst = self._design(self.theta_initial)
        self._reset()

    # -- design ----------------------------------------------------------------------------
    def _design(self, theta: np.ndarray):
        """(R, S, T, A_o) for the estimate theta (raises DesignError if unusable)."""
        a, b = theta[:self.na], theta[self.na:] * _Y_SCALE_M
        if self.closed_loop_poles is not None:
            z = np.exp(np.asarray(self.closed_loop_poles, complex) * self.control_period_s)
            am, ao = _poly_from_roots(z[:2]), _poly_from_roots(z[2:])
        else:
            am, ao = _target(a, self.control_period_s, self.n_closed_loop,
                             self.bandwidth_rad_per_s, self.observer_rad_per_s, self.resonance_damping)
        R, S = solve_rst(np.r_[1.0, a], b, np.convolve(am, ao), nk=self.nk, integral=True)
        T = np.sum(am) / np.sum(b) * ao
        return R, S, T, ao

    def _usable(self, theta: np.ndarray) -> bool:
        if np.sum(theta[self.na:]) <= 0:
            return False
        return bool(np.all(np.abs(np.roots(np.r_[1.0, theta[:self.na]])) <= 1.05))

    # -- run -------------------------------------------------------------------------------
    def _reset(self) -> None:
        self.rls.reset()
        self.rst = self.fallback_rst
        self.using_fallback = True
        self.n_rejected = 0
        self.restart()

    def restart(self) -> None:
        """A new run from rest that keeps what was learned: clears the signal histories and
        the held command, not the estimate or the controller (``reset`` clears both)."""
        self._k = 0
        self._held = 0.0
        h = max(self.n_closed_loop, self.na + self.nb + self.nk) + 2
        self._y = np.full(h, np.nan)    # y(t), y(t-1), ... [m] (NaN until the first sample)
        self._r = np.full(h, np.nan)
        self._u = np.zeros(h)           # applied u (model domain, before dead-zone compensation)
        self._v = np.zeros(h)           # unsaturated law output

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        k = self._k
        self._k += 1
        if k % self.decimation:
            return self._held
        y = float(measurement[0])
        if k == 0:
            self._y[:] = y
            self._r[:] = reference_m
        self._y = np.roll(self._y, 1)
        self._r = np.roll(self._r, 1)
        self._y[0], self._r[0] = y, reference_m
        if self.adapt:
            self._estimate()
        R, S, T, ao = self.rst
        u_past, v_past = self._u[:-1], self._v[:-1]     # u(t-1), u(t-2), ...
        v = (T @ self._r[:T.size] - S @ self._y[:S.size]
             + (_pad(ao, R.size)[1:] - _pad(R, ao.size)[1:]) @ u_past[:max(R.size, ao.size) - 1]
             - ao[1:] @ v_past[:ao.size - 1])
        u = saturate(v, self._u_limit)
        self._u = np.roll(self._u, 1)
        self._v = np.roll(self._v, 1)
        self._u[0], self._v[0] = u, v
        self._held = self._dzc(u)
        return self._held

    def _estimate(self) -> None:
        """One RLS update on the increments (after the dead-zone test), then the redesign."""
        dy = (self._y[:-1] - self._y[1:]) / _Y_SCALE_M      # dy(t), dy(t-1), ...
        du = self._u[:-1] - self._u[1:]                      # du(t-1) is du[0]
        phi = np.r_[-dy[1:self.na + 1], du[self.nk - 1:self.nk - 1 + self.nb]]
        window = dy[:self.na + 1]
        if not (np.all(window > self._dy_min) or np.all(window < -self._dy_min)):
            return                                           # not sliding in one direction
        eps = dy[0] - phi @ self.rls.theta
        if abs(eps) * _Y_SCALE_M <= self.update_dead_zone_m:
            return
        theta = self.rls.update(phi, dy[0])
        if self.rls.n_updates < self.min_updates:
            return
        if not self._usable(theta):
            self.n_rejected += 1
            return
        try:
            self.rst = self._design(theta)
            self.using_fallback = False
        except DesignError:
            self.n_rejected += 1

    @property
    def theta(self) -> np.ndarray:
        """The current estimate ``[a_1..a_na, b_1..b_nb]`` with B in m/V (a copy)."""
        th = self.rls.theta
        th[self.na:] *= _Y_SCALE_M
        return th

    def describe(self) -> dict[str, Any]:
        R, S, T, _ = self.rst
        return {**super().describe(), "na": self.na, "nb": self.nb, "nk": self.nk,
                "control_period_s": self.control_period_s, "forgetting": self.rls.forgetting,
                "bandwidth_rad_per_s": self.bandwidth_rad_per_s,
                "observer_rad_per_s": self.observer_rad_per_s,
                "resonance_damping": self.resonance_damping, "adapt": self.adapt,
                "update_dead_zone_m": self.update_dead_zone_m, "theta": self.theta.tolist(),
                "R": R.tolist(), "S": S.tolist(), "T": T.tolist(),
                "using_fallback": self.using_fallback, "dead_zone_V": self._dzc.width_V}


def _pad(p: np.ndarray, n: int) -> np.ndarray:
    return np.r_[p, np.zeros(max(0, n - p.size))]


# -- gain schedule ---------------------------------------------------------------------------
@dataclass(frozen=True)
class PIGains:
    """A PI design: ``u = kp e + ki integral(e)``, and the margins it was tuned to.

    Attributes
    ----------
    kp_V_per_m : float
        Proportional gain kp [V/m].
    ki_V_per_m_s : float
        Integral gain ki [V/(m s)].
    crossover_rad_per_s : float
        Gain-crossover frequency of the design [rad/s].
    phase_margin_deg, gain_margin_dB : float
        Phase margin [deg] and gain margin [dB] of the design.
    """

    kp_V_per_m: float
    ki_V_per_m_s: float
    crossover_rad_per_s: float
    phase_margin_deg: float
    gain_margin_dB: float


def _loop_margins(L: np.ndarray, w: np.ndarray, wc: float) -> float:
    """Smallest gain margin [dB] at the -180 deg crossings of L above wc (inf if none)."""
    ph = np.unwrap(np.angle(L))
    branch = np.floor((ph + math.pi) / (2 * math.pi))
    idx = np.nonzero((np.diff(branch) != 0) & (w[1:] > wc))[0]
    if idx.size == 0:
        return math.inf
    return float(np.min(-20 * np.log10(np.abs(L[idx + 1]))))


def tune_pi(design_model: DesignModel, *, phase_margin_deg: float = 60.0,
            gain_margin_dB: float = 6.0) -> PIGains:
    """The PI of the highest crossover [rad/s] with the given phase margin and a gain margin of
    at least ``gain_margin_dB`` (and a stable discrete loop), on the ZOH frequency response
    of ``design_model`` at its sample time; ``phase_margin_deg`` [deg] is the phase margin.

    At a candidate crossover wc the integral time is set by the phase the PI may take,
    ``arg C = -180 + PM - arg G(wc)`` (which must lie in (-90, 0) deg), and kp by ``|C G| = 1``.
    For the paper's plant the gain margin at the resonance (damping ~0.03) is what binds.
    """
    sys = design_model.sys_d
    ts = design_model.sample_time_s
    w = np.logspace(-2, math.log10(0.9 * math.pi / ts), 4000)
    g = np.asarray(sys.frequency_response(w).complex).reshape(-1)
    ph_g = np.unwrap(np.angle(g))
    best = None
    for i in range(0, w.size, 4):
        wc = w[i]
        phi_c = -math.pi + math.radians(phase_margin_deg) - ph_g[i]
        if not (-0.5 * math.pi < phi_c < 0.0):
            if best is not None:
                break
            continue
        ti = 1.0 / (wc * math.tan(-phi_c))
        kp = 1.0 / (abs(g[i]) * math.hypot(1.0, 1.0 / (wc * ti)))
        L = kp * (1.0 + 1.0 / (1j * w * ti)) * g
        gm = _loop_margins(L, w, wc)
        if gm < gain_margin_dB or not _stable_pi(sys, kp, kp / ti, ts):
            if best is not None:
                break
            continue
        best = PIGains(float(kp), float(kp / ti), float(wc), float(phase_margin_deg), float(gm))
    if best is None:
        raise DesignError(f"no PI meets phase margin {phase_margin_deg} deg and gain margin "
                          f"{gain_margin_dB} dB on {design_model.source}")
    return best


def _stable_pi(sys: control.StateSpace, kp: float, ki: float, ts: float) -> bool:
    """Closed loop of the PI ``u(k) = kp e(k) + ki ts sum_{j<k} e(j)`` (that of
    :class:`GainScheduledController`) around sys: all eigenvalues in |z| < 1."""
    A, B, C = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C))
    n = A.shape[0]
    acl = np.zeros((n + 1, n + 1))
    acl[:n, :n] = A - kp * B @ C
    acl[:n, n:] = ki * B
    acl[n:, :n] = -ts * C
    acl[n, n] = 1.0
    return bool(np.max(np.abs(np.linalg.eigvals(acl))) < 1.0)


class GainScheduledController(Controller):
    """PI gains tuned at each load mass of a grid and interpolated in the payload.

    Parameters
    ----------
    params_nominal : PlantParams
        The plant; each grid point is ``params_nominal.with_load(payload_kg=m)`` linearised by
        :func:`~tlw.design.plant_model.design_model_from_plant`.
    masses_kg : sequence of float
        Payload grid [kg], increasing; one point gives a fixed PI.
    base : str
        ``"pi"`` (:func:`tune_pi`).
    phase_margin_deg, gain_margin_dB : float
        The tuning rule's targets.
    scheduling_variable : str
        ``"payload_kg"`` (the only one).
    payload_kg : float, optional
        The initial known payload [kg]; default the nominal parameters'.
    schedule : callable, optional
        ``schedule(measurement, last_command_V) -> payload_kg`` called every sample (an
        estimator); without it the payload is what :meth:`set_payload` last gave.
    sample_time_s, stroke_m : float, optional
        Controller sample time [s] (default the stand's) and linearisation stroke [m].
    dead_zone : bool
        Add the inverse of the amplifier's dead zone to the command.
    """

    name = "gain-scheduled PI"

    def __init__(self, params_nominal: PlantParams, *,
                 masses_kg: Sequence[float] = (0.0, 100.0, 200.0, 300.0, 400.0), base: str = "pi",
                 phase_margin_deg: float = 60.0, gain_margin_dB: float = 6.0,
                 scheduling_variable: str = "payload_kg", payload_kg: float | None = None,
                 schedule: Callable[[np.ndarray, float], float] | None = None,
                 sample_time_s: float | None = None, stroke_m: float | None = None,
                 dead_zone: bool = True) -> None:
        ts = 1.0 / params_nominal.stand.sample_rate_Hz if sample_time_s is None else sample_time_s
        super().__init__(ts, params_nominal.valve.command_max_V)
        if base != "pi":
            raise DesignError(f"base: expected 'pi', got {base!r}")
        if scheduling_variable != "payload_kg":
            raise DesignError(f"scheduling_variable: expected 'payload_kg', got {scheduling_variable!r}")
        m = np.asarray(masses_kg, float).reshape(-1)
        if m.size < 1 or not np.all(np.isfinite(m)) or np.any(m < 0) or np.any(np.diff(m) <= 0):
            raise DesignError(f"masses_kg: expected increasing payloads >= 0 kg, got {list(masses_kg)}")
        self.masses_kg = m
        self.gains = tuple(tune_pi(design_model_from_plant(params_nominal.with_load(payload_kg=float(mi)),
                                                           sample_time_s=ts, stroke_m=stroke_m),
                                   phase_margin_deg=phase_margin_deg, gain_margin_dB=gain_margin_dB)
                           for mi in m)
        self._kp = np.array([g.kp_V_per_m for g in self.gains])
        self._ki = np.array([g.ki_V_per_m_s for g in self.gains])
        self.schedule = schedule
        self._payload0 = params_nominal.load.payload_kg if payload_kg is None else float(payload_kg)
        self._dzc = DeadZoneCompensation(params_nominal.valve.dead_zone_V if dead_zone else 0.0)
        self._u_limit = self.command_limit_V - self._dzc.width_V
        self._reset()

    def gains_at(self, payload_kg: float) -> tuple[float, float]:
        """(kp [V/m], ki [V/(m s)]) at the payload ``payload_kg`` [kg], linear between grid
        points, held beyond."""
        return (float(np.interp(payload_kg, self.masses_kg, self._kp)),
                float(np.interp(payload_kg, self.masses_kg, self._ki)))

    def set_payload(self, payload_kg: float) -> None:
        """The known payload ``payload_kg`` [kg] from now on (the scenario's scheduling input)."""
        if not (math.isfinite(payload_kg) and payload_kg >= 0):
            raise DesignError(f"payload_kg: expected a payload >= 0 kg, got {payload_kg}")
        self.payload_kg = float(payload_kg)

    def _reset(self) -> None:
        self.payload_kg = self._payload0
        self._integral_V = 0.0
        self._last = 0.0

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        if self.schedule is not None:
            self.set_payload(float(self.schedule(measurement, self._last)))
        kp, ki = self.gains_at(self.payload_kg)
        e = reference_m - float(measurement[0])
        u = kp * e + self._integral_V
        # Conditional integration: the integral (stored in volts, so that it does not jump when
        # ki changes) stops while the command is saturated in the error's direction.
        if abs(u) < self._u_limit or u * e < 0:
            self._integral_V += ki * self.sample_time_s * e
        self._last = self._dzc(saturate(u, self._u_limit))
        return self._last

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "masses_kg": self.masses_kg.tolist(),
                "kp_V_per_m": self._kp.tolist(), "ki_V_per_m_s": self._ki.tolist(),
                "crossover_rad_per_s": [g.crossover_rad_per_s for g in self.gains],
                "gain_margin_dB": [g.gain_margin_dB for g in self.gains],
                "scheduling_variable": "payload_kg", "payload_kg": self.payload_kg,
                "dead_zone_V": self._dzc.width_V}

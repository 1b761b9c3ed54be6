"""State feedback with integral action and an observer, on the discrete design model.

The design model ``sys_d`` (x+ = A x + B u, y = C x; for a plant linearisation the states are
the deviations of stroke [m], rate [m/s], p1 and p2 [Pa] from the operating point) is augmented
with the integral of the tracking error, x_i+ = x_i + Ts e. The gains [K, k_i] of
u = -K x - k_i x_i come from pole placement (:func:`place_gains`) or the discrete LQR
(:func:`lqr_gains`, Bryson's weights by default). The reference enters with two degrees of
freedom (``reference="model"``, default): a reference model, the plant under a Bessel state
feedback K_0 with its command clipped to the limit, gives x_m and u_m, and

    u = u_m - K (x_hat - x_m) - k_i x_i,    e = y_m - y,

so that the nominal step response is the model's (no overshoot from the integrator, no windup
at large steps) and the integrator only removes what the model does not know (valve offset,
load force, leakage). ``reference="direct"`` is the textbook u = -K (x_hat - N_x r) + N_u r -
k_i x_i with e = r - y, [A - I, B; C, 0] [N_x; N_u] = [0; 1] (Franklin, Powell & Workman,
Digital Control of Dynamic Systems, 3rd ed. 1998, ch. 8). Both track a step without offset.

The observer runs on measurement deviations from the operating point: the measurement at the
first step (stroke, and pressures when measured; otherwise the holding pressures of the
nonlinear model there) is the operating point unless ``operating_point`` is given, and the
plant is taken to be at rest there. ``observer="kalman"``: the steady-state Kalman filter in
current form (x(k|k) uses the measurement at k); ``"ukf"``:
:class:`tlw.identify.kalman.PlantStateEstimator` on the nonlinear plant. Anti-windup: the
integrator stops while the command is saturated, and the observer gets the command the
linear model really receives (saturated, without the dead-zone compensation).

The catalogue's designs (:func:`tlw.design.margin_tuning.margin_tuned`) observe the chamber
pressures too where the model has the plant's states (:func:`default_measured`: with the stroke
alone, friction holding the piston makes the loop hunt), and take the fastest member of a
one-scalar family (Bessel bandwidth, or the LQR's command weight) whose own loop, the Kalman
filter in it, keeps the plant verification's margins with a reserve at the design point and
with the load mass halved and doubled.

All numerics run on a diagonally balanced copy of the system (:func:`balance_system`): the raw
SI states span 1e-3 m to 1e7 Pa, and unbalanced pole placement or zeros lose 6 digits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Sequence

import control
import numpy as np
import scipy.linalg
import scipy.signal

from tlw.design.base import MEASURED, Controller, DeadZoneCompensation, DesignError, saturate
from tlw.design.plant_model import DesignModel
from tlw.identify.kalman import DEFAULT_PROCESS_NOISE, PlantStateEstimator

__all__ = ["BRYSON", "FeedbackGains", "balance_system", "ackermann_gain", "near_cancelled",
           "default_poles", "place_gains", "bryson_weights", "output_rate_weight", "lqr_gains", "augment", "tracking_gains",
           "LinearObserver", "kalman_gain", "KalmanObserver", "StateFeedback", "default_measured",
           "is_physical_model", "DEAD_ZONE_RAMP_V"]

_N_PHYSICAL = {"none": 4, "first": 5, "second": 6}
#: Bryson's rule (Bryson & Ho, Applied Optimal Control, 1975, sec. 5.4): the largest acceptable
#: The integral gain of a design from an identified model (which observes the stroke alone),
#: as a fraction of the designed one. A piston held by the Coulomb friction closes three integrators (the chamber pressures
#: integrating the valve's flow, the axis's own, the controller's); observed through the stroke
#: alone the loop then limit-cycles: 0.65-0.79 mm at 1.6-2.4 Hz, LQR and placement designed
#: from models identified at the centred valve, on the nonlinear plant. With a tenth of the
#: integral gain the large cycle is gone but 10-13 um at about 1 Hz remain in 1-2 of 16 runs
#: of four of the five identified models (placement); with 0.03, in one run of one model (OE),
#: the offsets staying below 10 um (``python -m tlw.identified_designs``). Observing the
#: pressures, the loop stays stable for any friction and keeps the whole gain.
STROKE_ONLY_INTEGRAL_SCALE = 0.03
#: Bryson's largest stroke rate [m/s] for a model whose states are not the plant's, in the
#: margin-tuned LQR (:func:`output_rate_weight`): without the pressures, which damp the plant's
#: LQR, the rate weight is what damps the loop. (The dead-beat's state feedback keeps the
#: stroke-only weights: with this rate weight it chatters on the identified models.) Measured
#: on the models identified at the centred valve (``python -m tlw.identified_designs``, LQR
#: from the ARX model): 0.1 m/s (the plant's rate weight) ends in a 12 um limit cycle under
#: a 2 kN force; 0.03 m/s settles at 1.75x the plant LQR's worst IAE, 0.01 m/s at 1.23x (1.19x
#: through the 1 mV inverse dead-zone ramp, DEAD_ZONE_RAMP_V);
#: 0.003 m/s misses the margin reserve.
STROKE_ONLY_RATE_M_PER_S = 0.01

#: The inverse dead zone's ramp [V]. A ramp of threshold t before the valve's dead zone w
#: passes nothing below t w / (t + w) and has a slope of 1 + w / t from there to t, where the
#: holding opening lies (a few mV); the default 10 mV is a 9.7 mV dead band at the hold, and
#: the stroke-only LQRs hunted through it: 23 um peak-to-peak at 0.9 Hz with the stand's noise
#: off, 0.5x-1.4x the mass, ARX, OE and ss alike; with 1 mV (under the DAC's 4.9 mV step)
#: they settle within 4.3 um (``benchmarks/hold_wander.py``). The PI's 10 uV ramp (catalogue) would give the law's output a slope
#: of 3e4 there, which turns the observers' 1e-13 V rounding (numpy against the compiled
#: kernels) into 3e-9 V.
DEAD_ZONE_RAMP_V = 1e-3
#: stroke error [m], rate [m/s], pressure deviation [Pa], error integral [m s] and command [V].
BRYSON = {"stroke_m": 1e-3, "rate_m_per_s": 0.1, "pressure_Pa": 5e6, "integral_m_s": 1e-4,
          "command_V": 10.0}


@dataclass(frozen=True, eq=False)
class FeedbackGains:
    """u = -state_gain x - integral_gain x_i; ``poles`` of the augmented loop (z-plane);
    ``method`` "lqr" or "place", how the gains were found."""

    state_gain: np.ndarray
    integral_gain: float
    poles: np.ndarray
    method: str

    def __post_init__(self) -> None:
        for name in ("state_gain", "poles"):
            a = np.array(getattr(self, name))
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def augmented(self) -> np.ndarray:
        """[K, k_i], shape (n + 1,)."""
        return np.r_[self.state_gain, self.integral_gain]


def system_arrays(sys) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (np.asarray(sys.A, float), np.asarray(sys.B, float), np.asarray(sys.C, float))


def balance_system(A, B, C) -> np.ndarray:
    """Diagonal state scaling t (n,) with x = diag(t) x_s, from balancing [[A, B], [C, 0]]
    (LAPACK gebal, powers of 2, no rounding error): A_s = A t / t, B_s = B / t, C_s = C t."""
    A, B, C = np.atleast_2d(A), np.atleast_2d(B), np.atleast_2d(C)
    n, k = A.shape[0], max(B.shape[1], C.shape[0])
    m = np.zeros((n + k, n + k))
    m[:n, :n], m[:n, n:n + B.shape[1]], m[n:n + C.shape[0], :n] = A, B, C
    _, (s, _) = scipy.linalg.matrix_balance(m, permute=False, separate=True)
    return s[:n] / s[n]


def ackermann_gain(A, B, poles) -> np.ndarray:
    """Single-input K (n,) with eig(A - B K) = poles (any multiplicity, e.g. all at 0).

    Ackermann's formula K = e_n' W_c^-1 p(A), evaluated in the orthogonal controller-Hessenberg
    form (Q' b = beta e_1, Q' A Q = H upper Hessenberg) where W_c is triangular: K = e_n' p(H) Q'
    / (beta prod h_{i+1,i}) (Datta, Numerical Methods for Linear Control Systems, 2004, ch. 11),
    without forming the ill-conditioned controllability matrix.
    """
    A = np.asarray(A, float)
    b = np.asarray(B, float).reshape(-1)
    n = A.shape[0]
    if b.size != n:
        raise DesignError(f"ackermann_gain: expected a single input (B of shape ({n}, 1)), got {np.shape(B)}")
    beta = np.linalg.norm(b)
    v = b.copy()
    v[0] += math.copysign(beta, b[0]) if beta else 0.0
    house = np.eye(n) - 2.0 * np.outer(v, v) / max(v @ v, 1e-300)
    h, q1 = scipy.linalg.hessenberg(house @ A @ house, calc_q=True)
    q = house @ q1
    lead = (q.T @ b)[0] * np.prod(np.diag(h, -1))
    scale = np.linalg.norm(A, 1) + 1.0
    if abs(lead) <= 1e-13 * beta * scale ** (n - 1):
        raise DesignError("pole placement: the pair (A, B) is not controllable")
    c = np.real(np.poly(np.asarray(poles, complex)))
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    row = c[0] * e_n
    for ci in c[1:]:
        row = row @ h + ci * e_n
    return (row / lead) @ q.T


def _check_poles(poles, n: int) -> np.ndarray:
    p = np.asarray(poles, complex).reshape(-1)
    if p.size != n or not np.all(np.isfinite(p)):
        raise DesignError(f"poles: expected {n} finite z-plane poles (states and integrator), got {p.size}")
    if np.any(np.abs(p) >= 1.0):
        raise DesignError(f"poles: expected all inside the unit circle, got |z| up to {np.abs(p).max():.6g}")
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj()), rtol=0, atol=1e-12):
        raise DesignError("poles: expected complex poles in conjugate pairs")
    return p


def _place(A, B, poles) -> np.ndarray:
    """K (n,) in the balanced coordinates: scipy's robust placement (Kautz, Nichols & Van Dooren
    1985) for distinct poles, Ackermann in Hessenberg form for repeated ones."""
    p = np.asarray(poles, complex)
    repeated = any(np.sum(np.abs(p - pi) < 1e-9) > 1 for pi in p)
    if not repeated:
        try:
            return scipy.signal.place_poles(A, B, p).gain_matrix.reshape(-1)
        except (ValueError, np.linalg.LinAlgError):
            pass
    return ackermann_gain(A, B, p)


def augment(A, B, C, sample_time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """[[A, 0], [-Ts C, 1]] and [B; 0]: the plant with x_i+ = x_i + Ts (r - y), Ts =
    ``sample_time_s`` [s]."""
    n = A.shape[0]
    aa = np.block([[A, np.zeros((n, 1))], [-sample_time_s * C[:1], np.ones((1, 1))]])
    return aa, np.vstack([B, np.zeros((1, B.shape[1]))])


def tracking_gains(A, B, C) -> tuple[np.ndarray, float]:
    """N_x (n,), N_u: the rest state and input with output 1, [A - I, B; C, 0] [N_x; N_u] = [0; 1]."""
    n = A.shape[0]
    t = balance_system(A, B, C)
    m = np.block([[A * t / t[:, None] - np.eye(n), B / t[:, None]], [C[:1] * t, np.zeros((1, 1))]])
    try:
        sol = np.linalg.solve(m, np.r_[np.zeros(n), 1.0])
    except np.linalg.LinAlgError:
        raise DesignError("the model has a zero at z = 1: no input holds a constant output") from None
    return sol[:n] * t, float(sol[n])


def _design_arrays(design_model: DesignModel):
    A, B, C = system_arrays(design_model.sys_d)
    if B.shape[1] != 1 or C.shape[0] != 1:
        raise DesignError(f"design model: expected one input and one output, got {B.shape[1]} "
                          f"and {C.shape[0]}")
    aa, ba = augment(A, B, C, design_model.sample_time_s)
    return A, B, C, aa, ba, balance_system(aa, ba, np.hstack([C, [[0.0]]]))


def transmission_zeros(A, B, C) -> np.ndarray:
    """Finite transmission zeros: generalised eigenvalues of the balanced Rosenbrock pencil."""
    t = balance_system(A, B, C)
    n = A.shape[0]
    m = np.block([[A * t / t[:, None], B / t[:, None]], [C[:1] * t, np.zeros((1, 1))]])
    e = np.zeros_like(m)
    e[:n, :n] = np.eye(n)
    w = scipy.linalg.eigvals(m, e)
    return w[np.isfinite(w) & (np.abs(w) < 1e8)]


def near_cancelled(poles, zeros, tol: float = 1e-2) -> np.ndarray:
    """Mask of the ``poles`` with one of the ``zeros`` within ``tol`` |1 - p| (nearly
    uncontrollable or unobservable from the stroke: a pole-zero pair of the continuous model
    closer than ``tol`` of the pole's magnitude, e.g. the cylinder's slow pressure-sum mode)."""
    poles, zeros = np.asarray(poles, complex), list(np.asarray(zeros, complex))
    mask = np.zeros(poles.size, bool)
    for i, p in enumerate(poles):
        if zeros:
            j = int(np.argmin([abs(p - z) for z in zeros]))
            if abs(p - zeros[j]) <= tol * max(abs(1.0 - p), 1e-12):
                mask[i] = True
                zeros.pop(j)
    return mask


def default_poles(design_model: DesignModel, bandwidth_rad_per_s: float = 30.0, *,
                  integrator: bool = True) -> np.ndarray:
    """Default poles (z-plane) of the augmented loop (``integrator``) or of the plant alone: a
    Bessel pattern (scipy.signal.bessel, -3 dB at ``bandwidth_rad_per_s``) mapped by z = exp(s Ts),
    except that each open-loop pole a zero nearly cancels (:func:`near_cancelled`; the
    cylinder's slow pressure-sum mode) goes onto that zero: a small move that makes the
    cancellation exact, so that the stroke response has no slow creep, where moving it
    anywhere else would cost huge pressure gains. ``design_model`` gives the plant and the
    sample time Ts."""
    if not (math.isfinite(bandwidth_rad_per_s) and bandwidth_rad_per_s > 0):
        raise DesignError(f"bandwidth_rad_per_s: expected a positive bandwidth, got {bandwidth_rad_per_s}")
    A, B, C = system_arrays(design_model.sys_d)
    ol, zs = np.linalg.eigvals(A), transmission_zeros(A, B, C)
    near = near_cancelled(ol, zs)
    keep = np.array([zs[np.argmin(np.abs(zs - p))] for p in ol[near]], complex)
    keep = keep[np.abs(keep) < 1.0]
    _, s, _ = scipy.signal.bessel(A.shape[0] + int(integrator) - keep.size, bandwidth_rad_per_s,
                                  analog=True, output="zpk", norm="mag")
    return np.r_[np.exp(s * design_model.sample_time_s), keep]


def place_gains(design_model: DesignModel, poles: Sequence[complex]) -> FeedbackGains:
    """Gains placing the poles of the augmented loop (n states + integrator) of ``design_model``
    at ``poles`` (z-plane, inside the unit circle, conjugate pairs)."""
    A, B, C, aa, ba, t = _design_arrays(design_model)
    p = _check_poles(poles, aa.shape[0])
    ks = _place(aa * t / t[:, None], ba / t[:, None], p)
    k = ks / t
    return FeedbackGains(k[:-1], float(k[-1]), p, "place")


def is_physical_model(design_model: DesignModel) -> bool:
    """Whether ``design_model``'s states are the plant's own (stroke, rate, p1, p2 and the
    spool's), i.e. a plant linearisation and not an identified model file."""
    n = np.asarray(design_model.sys_d.A).shape[0]
    return (n == _N_PHYSICAL[design_model.params.valve.spool_model]
            and not design_model.source.startswith("model file"))


def default_measured(design_model: DesignModel) -> tuple[str, ...]:
    """The channels a design observes by default: the stroke and both chamber pressures
    (:data:`~tlw.design.base.MEASURED`) when ``design_model`` has the plant's states, else the
    stroke.

    Why the pressures: when Coulomb friction holds the piston, the valve's flow only
    compresses the oil, so the chamber pressures integrate the command and the stroke barely
    moves. An observer on the stroke alone then predicts a motion that does not come; with the
    controller's integrator the loop around the held piston has three integrators, and it is
    unstable for any rate damping above a finite one (Routh on c s^3 + k k_d s^2 + k k_p s +
    k k_i, c the damping): the stick-slip hunt of a valve-controlled axis. Observed pressures
    close the pressure integrator through the pressure gains, and the loop stays stable for
    any damping (checked by :func:`tlw.design.margin_tuning.held_piston_radius`).
    """
    return MEASURED if is_physical_model(design_model) else MEASURED[:1]


def bryson_weights(design_model: DesignModel) -> tuple[np.ndarray, float]:
    """Q (n+1, n+1) and R from :data:`BRYSON`: 1 / max^2 on the diagonal. A model whose states
    are not the plant's gets the stroke weight on its output, C' C / max^2. For the augmented
    ``design_model``."""
    A, B, C, aa, _, _ = _design_arrays(design_model)
    n = A.shape[0]
    q = np.zeros((n + 1, n + 1))
    if is_physical_model(design_model):
        q[:4, :4] = np.diag([1 / BRYSON["stroke_m"] ** 2, 1 / BRYSON["rate_m_per_s"] ** 2,
                             1 / BRYSON["pressure_Pa"] ** 2, 1 / BRYSON["pressure_Pa"] ** 2])
    else:
        q[:n, :n] = C.T @ C / BRYSON["stroke_m"] ** 2
    q[n, n] = 1 / BRYSON["integral_m_s"] ** 2
    return q, 1 / BRYSON["command_V"] ** 2


def output_rate_weight(design_model: DesignModel) -> np.ndarray:
    """The LQR's weight (n+1, n+1) on the stroke's rate for a model whose states are not the
    plant's: Cv' Cv / :data:`STROKE_ONLY_RATE_M_PER_S` ^2 with Cv = C (A - I) / Ts, the model's
    one-sample stroke increment per second; zeros for a model with the plant's states (whose
    Bryson weights hold the rate itself).

    Parameters
    ----------
    design_model : DesignModel
        The model the LQR is designed from (augmented with the error integral).
    """
    A, B, C, aa, _, _ = _design_arrays(design_model)
    n = A.shape[0]
    w = np.zeros((n + 1, n + 1))
    if not is_physical_model(design_model):
        cv = C @ (A - np.eye(n)) / design_model.sample_time_s
        w[:n, :n] = cv.T @ cv / STROKE_ONLY_RATE_M_PER_S ** 2
    return w


def lqr_gains(design_model: DesignModel, Q=None, R=None) -> FeedbackGains:
    """Discrete LQR of the augmented loop: minimises sum x_a' Q x_a + R u^2 (per sample) via
    scipy.linalg.solve_discrete_are; Q (n+1, n+1) and R default to :func:`bryson_weights`.
    For the augmented ``design_model``."""
    A, B, C, aa, ba, t = _design_arrays(design_model)
    q0, r0 = bryson_weights(design_model)
    q = q0 if Q is None else np.array(Q, float)
    r = np.atleast_2d(r0 if R is None else np.array(R, float))
    n1 = aa.shape[0]
    if q.shape != (n1, n1) or not np.allclose(q, q.T) or np.linalg.eigvalsh(q).min() < -1e-12 * abs(q).max():
        raise DesignError(f"Q: expected a symmetric positive semidefinite ({n1}, {n1}) matrix, "
                          f"got shape {q.shape}")
    if r.shape != (1, 1) or not r[0, 0] > 0:
        raise DesignError(f"R: expected a positive weight on the command, got {r.tolist()}")
    a_s, b_s, q_s = aa * t / t[:, None], ba / t[:, None], q * np.outer(t, t)
    try:
        p = scipy.linalg.solve_discrete_are(a_s, b_s, q_s, r)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"LQR: the Riccati equation has no stabilising solution ({exc})") from None
    ks = np.linalg.solve(r + b_s.T @ p @ b_s, b_s.T @ p @ a_s).reshape(-1)
    k = ks / t
    poles = np.linalg.eigvals(a_s - np.outer(b_s, ks))
    return FeedbackGains(k[:-1], float(k[-1]), poles, "lqr")


class LinearObserver:
    """Current-form observer on deviations: x(k|k) = x(k|k-1) + M (y_k - C x(k|k-1)),
    x(k+1|k) = A x(k|k) + B u_k. Start: zero deviation."""

    def __init__(self, A, B, C, M) -> None:
        self.A, self.B, self.C = (np.asarray(m, float) for m in (A, B, C))
        self.M = np.asarray(M, float).reshape(self.A.shape[0], self.C.shape[0])
        self.reset()

    def reset(self) -> None:
        self._prior = np.zeros(self.A.shape[0])
        self.x_ = self._prior.copy()

    def update(self, y) -> np.ndarray:
        """Correct with ``y``, this sample's measured deviations (n_y,); returns x(k|k)."""
        self.x_ = self._prior + self.M @ (np.asarray(y, float) - self.C @ self._prior)
        return self.x_

    def predict(self, u: float) -> np.ndarray:
        """Propagate with the command u applied from this sample on; returns x(k+1|k)."""
        self._prior = self.A @ self.x_ + self.B[:, 0] * u
        return self._prior

    def error_matrix(self) -> np.ndarray:
        """(I - M C) A: the estimation error's transition, e(k+1|k+1) = (I - M C) A e(k|k)."""
        return (np.eye(self.A.shape[0]) - self.M @ self.C) @ self.A


def kalman_gain(A, C, Qw, Rv) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state M = P C' (C P C' + R)^-1 and the prior covariance P (DARE, balanced) of the
    system ``A``, ``C`` with process noise covariance ``Qw`` and measurement noise covariance
    ``Rv`` (R)."""
    A, C = np.asarray(A, float), np.atleast_2d(C)
    t = balance_system(A, np.sqrt(np.abs(np.diag(Qw)))[:, None], C)
    a_s, c_s, q_s = A * t / t[:, None], C * t, np.asarray(Qw) / np.outer(t, t)
    try:
        p_s = scipy.linalg.solve_discrete_are(a_s.T, c_s.T, q_s, np.atleast_2d(Rv))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"Kalman filter: the Riccati equation has no stabilising solution "
                          f"({exc})") from None
    m_s = p_s @ c_s.T @ np.linalg.inv(c_s @ p_s @ c_s.T + np.atleast_2d(Rv))
    return m_s * t[:, None], p_s * np.outer(t, t)


def _measurement_rows(design_model: DesignModel, measured: tuple[str, ...]) -> tuple[np.ndarray, list[int]]:
    if measured not in (MEASURED[:1], MEASURED):
        raise DesignError(f"measured: expected {MEASURED[:1]} or {MEASURED}, got {measured}")
    A, _, C = system_arrays(design_model.sys_d)
    if measured == MEASURED[:1]:
        return C, [0]
    if not is_physical_model(design_model):
        raise DesignError(f"measured pressures need a model with the plant's states; "
                          f"{design_model.source} has {A.shape[0]} states of unknown meaning")
    rows = np.zeros((3, A.shape[0]))
    rows[0], rows[1, 2], rows[2, 3] = C[0], 1.0, 1.0
    return rows, [0, 1, 2]


class KalmanObserver(LinearObserver):
    """Steady-state Kalman filter on the design model (a :class:`LinearObserver`).

    Process noise: the command, ``input_noise_V`` [V] 1 sigma per sample through B (valve
    offset, flow-gain error), and for the plant's states the per-sample random increments of
    :data:`tlw.identify.kalman.DEFAULT_PROCESS_NOISE` (rate, pressures; given for 1 ms, scaled
    by Ts / 1 ms). Measurement noise: the stand's, sigma^2 + quantum^2 / 12 per channel
    (Widrow & Kollar, Quantization Noise, 2008, ch. 4). ``design_model`` gives the model and
    the stand; ``measured`` are the observed channels.
    """

    def __init__(self, design_model: DesignModel, *, measured=("stroke_m",),
                 input_noise_V: float = 0.1) -> None:
        self.measured = tuple(measured)
        A, B, _ = system_arrays(design_model.sys_d)
        C, self.channels = _measurement_rows(design_model, self.measured)
        ts = design_model.sample_time_s
        qw = input_noise_V ** 2 * B @ B.T
        if is_physical_model(design_model):
            sd = [0.0, DEFAULT_PROCESS_NOISE["stroke_rate_m_per_s"], DEFAULT_PROCESS_NOISE["pressure_1_Pa"],
                  DEFAULT_PROCESS_NOISE["pressure_2_Pa"]]
            qw[:4, :4] += np.diag(np.square(sd)) * ts / 1e-3
        qw = qw + 1e-12 * np.diag(np.diag(qw)) + 1e-30 * np.eye(A.shape[0])
        st = design_model.params.stand
        p_sigma = math.hypot(st.pressure_noise_Pa, (st.pressure_quantum_Pa or 0.0) / math.sqrt(12))
        sig = {"stroke_m": math.hypot(st.position_noise_m, st.position_quantum_m / math.sqrt(12)),
               "pressure_1_Pa": p_sigma, "pressure_2_Pa": p_sigma}
        rv = np.diag([sig[m] ** 2 for m in self.measured])
        M, self.P = kalman_gain(A, C, qw, rv)
        self.Qw, self.Rv = qw, rv
        super().__init__(A, B, C, M)


class StateFeedback(Controller):
    """State feedback with integral action and an observer (see the module docstring).

    Parameters
    ----------
    design_model : DesignModel
        Designed at ``design_model.sample_time_s`` [s], the controller's sample time.
    method : {"lqr", "place"}
        Gains of the augmented feedback: :func:`lqr_gains` or :func:`place_gains`.
    poles : sequence of complex, optional
        With ``method="place"``: n + 1 poles in the z-plane; default :func:`default_poles`.
    Q, R : optional
        With ``method="lqr"``: weights Q (n+1, n+1) and R; default :func:`bryson_weights`.
    reference_bandwidth_rad_per_s : float
        Bandwidth of the reference model's Bessel poles [rad/s] (``reference="model"``).
    reference : {"model", "direct"}
        ``"model"``: two degrees of freedom; a reference model (the plant under a Bessel state
        feedback at ``reference_bandwidth_rad_per_s``, its command clipped to the limit) gives the
        trajectory x_m, u_m; the law is u = u_m - K (x_hat - x_m) - k_i x_i with x_i the
        integral of y_m - y: the nominal step response is the model's (no integrator
        overshoot, no windup at large steps). ``"direct"``: u = -K (x_hat - N_x r) + N_u r -
        k_i x_i with x_i the integral of r - y.
    observer : {"kalman", "ukf"}
    measured : ("stroke_m",) or MEASURED
    dead_zone : bool
        Add the inverse of the amplifier's dead zone (``design_model.dead_zone_V``).
    anti_windup : bool
        Freeze the integrator while the command is saturated.
    operating_point : sequence of 3 float, optional
        Stroke [m] and pressures [Pa] of the linearisation point; default the first measurement.
    input_noise_V : float
        Kalman process noise on the command [V], 1 sigma per sample.
    command_limit_V : float, optional
        Saturation of the command [V]; default the valve's ``command_max_V``.
    integral_gain_scale : float, optional
        Factor in [0, 1] on the designed integral gain; default
        :data:`STROKE_ONLY_INTEGRAL_SCALE` for an identified model observed from the stroke
        alone, else 1.
    """

    name = "statefb"

    def __init__(self, design_model: DesignModel, *, method: str = "lqr", poles=None, Q=None, R=None,
                 reference: str = "model", reference_bandwidth_rad_per_s: float = 30.0,
                 observer: str = "kalman", measured: tuple[str, ...] = ("stroke_m",), dead_zone: bool = True,
                 anti_windup: bool = True, operating_point: Sequence[float] | None = None,
                 input_noise_V: float = 0.1, command_limit_V: float | None = None,
                 integral_gain_scale: float | None = None) -> None:
        limit = design_model.command_limit_V if command_limit_V is None else command_limit_V
        super().__init__(design_model.sample_time_s, limit)
        for key, value, allowed in (("method", method, ("lqr", "place")),
                                    ("reference", reference, ("model", "direct")),
                                    ("observer", observer, ("kalman", "ukf"))):
            if value not in allowed:
                raise DesignError(f"{key}: expected one of {list(allowed)}, got {value!r}")
        if method == "lqr" and poles is not None:
            raise DesignError("poles: given with method='lqr'; expected method='place'")
        if observer == "ukf" and not is_physical_model(design_model):
            raise DesignError(f"observer='ukf': needs a model with the plant's states; "
                              f"{design_model.source} has others")
        self.design_model, self.method, self.reference = design_model, method, reference
        self.observer, self.measured = observer, tuple(measured)
        if method == "place":
            self.gains = place_gains(design_model, default_poles(design_model) if poles is None else poles)
        else:
            self.gains = lqr_gains(design_model, Q, R)
        if integral_gain_scale is None:
            stroke_only = set(self.measured) == {"stroke_m"}
            identified = getattr(design_model, "kind", "plant") == "identified"
            integral_gain_scale = STROKE_ONLY_INTEGRAL_SCALE if stroke_only and identified else 1.0
        if not (np.isfinite(integral_gain_scale) and 0 <= integral_gain_scale <= 1):
            raise DesignError(f"integral_gain_scale: expected a value in [0, 1], got {integral_gain_scale}")
        self.integral_gain_scale = float(integral_gain_scale)
        if self.integral_gain_scale != 1.0:
            self.gains = replace(self.gains, integral_gain=self.integral_gain_scale
                                             * self.gains.integral_gain)
        self.A, self.B, self.C = system_arrays(design_model.sys_d)
        self.N_x, self.N_u = tracking_gains(self.A, self.B, self.C)
        t = balance_system(self.A, self.B, self.C)
        p0 = default_poles(design_model, reference_bandwidth_rad_per_s, integrator=False)
        self.reference_gain = _place(self.A * t / t[:, None], self.B / t[:, None], p0) / t
        self.reference_poles = p0
        self.kalman = KalmanObserver(design_model, measured=self.measured, input_noise_V=input_noise_V)
        self.dead_zone = DeadZoneCompensation(design_model.dead_zone_V if dead_zone else 0.0,
                                              threshold_V=DEAD_ZONE_RAMP_V)
        self.anti_windup = bool(anti_windup)
        self._v_max = self.command_limit_V - self.dead_zone.width_V
        if self._v_max <= 0:
            raise DesignError(f"command_limit_V: expected above the dead zone "
                              f"{self.dead_zone.width_V} V, got {limit} V")
        self._op_given = None if operating_point is None else np.asarray(operating_point, float).reshape(3)
        self._reset()

    def _reset(self) -> None:
        self.kalman.reset()
        self._ukf = None
        self._op = self._op_given
        self._xi = 0.0
        self._xm = np.zeros(self.A.shape[0])
        self._u_applied = 0.0
        self.x_hat_ = np.zeros(self.A.shape[0])

    def _estimate(self, z: np.ndarray) -> np.ndarray:
        if self.observer == "kalman":
            return self.kalman.update((z - self._op)[self.kalman.channels])
        n = self.A.shape[0]
        if self._ukf is None:
            self._ukf = PlantStateEstimator(self.design_model.params, method="ukf", measured=self.measured,
                                            sample_time_s=self.sample_time_s)
            x0 = self._ukf.initial_state(z[0])
            x0[2:4] = self._op[1:3]
            self._ukf.initialise(x0)
            self._ukf_op = np.r_[self._op[0], 0.0, self._op[1:], np.zeros(n - 4)]
        else:
            self._ukf.predict(self._u_applied)
        return self._ukf.update(z[:len(self.measured)])[:n] - self._ukf_op

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        z = measurement
        if self._op is None:
            self._op = z.copy()
            if self.measured != MEASURED:     # unmeasured pressures: the holding steady state's
                self._op[1:] = PlantStateEstimator(self.design_model.params).initial_state(z[0])[2:4]
        x = self.x_hat_ = self._estimate(z)
        r, y = reference_m - self._op[0], z[0] - self._op[0]
        g = self.gains
        if self.reference == "model":
            xm = self._xm
            um = saturate(float(-self.reference_gain @ (xm - self.N_x * r) + self.N_u * r), self._v_max)
            v = float(um - g.state_gain @ (x - xm) - g.integral_gain * self._xi)
            error = float(self.C[0] @ xm) - y
            self._xm = self.A @ xm + self.B[:, 0] * um
        else:
            v = float(-g.state_gain @ (x - self.N_x * r) + self.N_u * r - g.integral_gain * self._xi)
            error = r - y
        v_eff = saturate(v, self._v_max)
        if not (self.anti_windup and abs(v) > self._v_max):
            self._xi += self.sample_time_s * error
        self.kalman.predict(v_eff)
        self._u_applied = saturate(self.dead_zone(v_eff), self.command_limit_V)
        return self._u_applied

    def loop_transfer(self, design_model: DesignModel | None = None) -> control.StateSpace:
        """The loop broken at the plant input (r = 0): L(z) = -C(z) G(z), with C the whole
        controller from the measurement to the command (its Kalman filter, in filter form,
        driven by its own command, and the integrator). This is the LQG loop, whose margins can
        be far smaller than the state-feedback (LQ) loop's (Doyle 1978); 1 + L has the closed
        loop's poles. ``design_model`` is not used (the law's own model is)."""
        if self.observer != "kalman":
            raise DesignError("loop_transfer: only for the linear Kalman observer")
        a, b, c = self.A, self.B, self.C
        cm, m = self.kalman.C, self.kalman.M
        n = a.shape[0]
        ts = self.sample_time_s
        k, ki = np.asarray(self.gains.state_gain, float).reshape(1, n), float(self.gains.integral_gain)
        i_mc = np.eye(n) - m @ cm
        a_bk = a - b @ k
        a_l = np.block([[a, np.zeros((n, n)), np.zeros((n, 1))],
                        [a_bk @ m @ cm, a_bk @ i_mc, -b * ki],
                        [-ts * c, np.zeros((1, n)), np.ones((1, 1))]])
        b_l = np.vstack([b, np.zeros((n, 1)), np.zeros((1, 1))])
        c_l = np.hstack([k @ m @ cm, k @ i_mc, [[ki]]])
        return control.ss(a_l, b_l, c_l, np.zeros((1, 1)), ts)

    def measurement_law(self) -> control.StateSpace | None:
        """The linear law at ``sample_time_s`` (no limit active): inputs ``(reference_m,
        stroke_m, pressure_1_Pa, pressure_2_Pa)`` as deviations from the operating point
        (unmeasured channels unused), output the command [V] before the dead-zone inverse.
        None with the (nonlinear) unscented observer.

        States: the observer's prior x(k|k-1) (n), the error integral x_i, and with
        ``reference="model"`` the reference model's state x_m (n); the zero state is the
        controller's reset. With x = (I - M C_y) x(k|k-1) + M y_dev the corrected estimate:

            model:  u_m = -K_0 (x_m - N_x r) + N_u r,  u = u_m - K (x - x_m) - k_i x_i,
                    x_m+ = A x_m + B u_m,  x_i+ = x_i + Ts (C x_m - y)
            direct: u = -K (x - N_x r) + N_u r - k_i x_i,  x_i+ = x_i + Ts (r - y)
            both:   x(k+1|k) = A x + B u
        """
        if self.observer != "kalman":
            return None
        a, b, c = self.A, self.B, self.C
        n, ts = a.shape[0], self.sample_time_s
        m, cy = self.kalman.M, self.kalman.C
        sel = np.zeros((cy.shape[0], 4))                 # the measured deviations from the inputs
        for row, ch in enumerate(self.kalman.channels):
            sel[row, 1 + ch] = 1.0
        e_r, e_y = np.eye(4)[:1], np.eye(4)[1:2]
        k = np.asarray(self.gains.state_gain, float).reshape(1, n)
        ki = float(self.gains.integral_gain)
        i_mc, msel = np.eye(n) - m @ cy, m @ sel         # x = i_mc x_prior + msel w
        if self.reference == "model":
            k0 = np.asarray(self.reference_gain, float).reshape(1, n)
            g0 = float((k0 @ self.N_x)[0]) + self.N_u     # u_m = -K_0 x_m + g0 r
            # u = c_u [x_prior; x_i; x_m] + d_u w
            c_u = np.hstack([-k @ i_mc, [[-ki]], k - k0])
            d_u = g0 * e_r - k @ msel
            a_l = np.block([[a @ i_mc, np.zeros((n, 1)), np.zeros((n, n))],
                            [np.zeros((1, n)), np.ones((1, 1)), ts * c[:1]],
                            [np.zeros((n, n)), np.zeros((n, 1)), a - b @ k0]])
            b_l = np.vstack([a @ msel, -ts * e_y, b * g0 @ e_r])
        else:
            c_u = np.hstack([-k @ i_mc, [[-ki]]])
            d_u = (float((k @ self.N_x)[0]) + self.N_u) * e_r - k @ msel
            a_l = np.block([[a @ i_mc, np.zeros((n, 1))], [np.zeros((1, n)), np.ones((1, 1))]])
            b_l = np.vstack([a @ msel, ts * (e_r - e_y)])
        # x(k+1|k) = A x + B u: add B c_u, B d_u to the prior's rows.
        a_l[:n] += b @ c_u
        b_l[:n] += b @ d_u
        return control.ss(a_l, b_l, c_u, d_u, ts, name=f"{self.method}_law",
                          inputs=["reference_m", *MEASURED], outputs=["command_V"])

    def closed_loop_poles(self, observer: bool = True) -> np.ndarray:
        """Poles of the linear loop (z-plane): the augmented regulator's, then with ``observer``
        the Kalman filter's error poles (separation principle)."""
        aa, ba = augment(self.A, self.B, self.C, self.sample_time_s)
        t = balance_system(aa, ba, np.hstack([self.C, [[0.0]]]))
        reg = np.linalg.eigvals(aa * t / t[:, None] - np.outer(ba[:, 0] / t, self.gains.augmented * t))
        if not observer:
            return reg
        t = balance_system(self.A, self.B, self.kalman.C)
        err = self.kalman.error_matrix()
        return np.r_[reg, np.linalg.eigvals(err * t / t[:, None])]

    def describe(self) -> dict[str, Any]:
        def cplx(p):
            return [[float(np.real(z)), float(np.imag(z))] for z in p]
        return {**super().describe(), "method": self.method, "reference": self.reference,
                "observer": self.observer, "measured": list(self.measured),
                "state_gain": self.gains.state_gain.tolist(), "integral_gain_V_per_m_s": self.gains.integral_gain,
                "integral_gain_scale": self.integral_gain_scale,
                "poles": cplx(self.gains.poles), "reference_gain": self.reference_gain.tolist(),
                "reference_poles": cplx(self.reference_poles), "N_x": self.N_x.tolist(), "N_u_V_per_m": self.N_u,
                "observer_gain": self.kalman.M.tolist(),
                "observer_poles": cplx(self.closed_loop_poles()[self.A.shape[0] + 1:]),
                "dead_zone_V": self.dead_zone.width_V, "anti_windup": self.anti_windup,
                "operating_point": None if self._op is None else self._op.tolist(),
                **({"tuning": self.tuning_} if getattr(self, "tuning_", None) else {})}

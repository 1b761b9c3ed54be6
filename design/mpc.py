"""Linear model-predictive position control (MPC) of the valve-controlled cylinder.

Each sample the controller

1. corrects its steady-state Kalman filter with the measured stroke (a deviation from the
   operating point: ``operating_stroke_m``, or the first measurement when not given); the
   filter runs on the design model augmented with a constant disturbance ``d`` -- at the
   plant input [V] (default) or at its output [m] (Pannocchia & Rawlings, AIChE J. 49(2),
   2003; Maeder, Borrelli & Morari, Automatica 45(10), 2009);
2. computes the target ``(x_s, u_s)`` of the reference -- clipped to the stroke limits, then
   moved towards along a profile of limited speed and acceleration (``move_limits``, see
   :class:`MPC`) -- from the steady-state equations with the estimated ``d`` (the
   offset-free target, Muske & Badgwell, J. Process Control 12, 2002); or, with
   ``offset_free="integral"``, augments the prediction with the integral of the tracking
   error instead (no disturbance state);
3. solves the QP over ``horizon`` samples for the input sequence and applies its first
   element: cost ``Q_output (y - r)^2 + Q_velocity (dy/dt)^2 + R_rate (du)^2 + R_input
   (u - u_s)^2`` with a terminal cost (the Riccati cost-to-go by default, so that without
   active constraints the MPC is the LQ regulator); a hard input limit and, where the valve
   needs one, a hard input-rate limit (``rate_limit_V_per_sample``, see :class:`MPC`); soft
   stroke limits (one slack [m] over the horizon, penalised ``slack_weights = (L1, L2)``:
   the L1 weight makes the penalty exact, Kerrigan & Maciejowski, CDC 2000), checked over
   the horizon and a 200-sample look-ahead on the LQ law's prediction -- 20 samples at
   1 kHz are shorter than the axis needs to brake from full speed;
4. adds the inverse of the amplifier's dead zone to the command (``dead_zone=True``); the
   QP's input limit is then ``command_limit_V - dead_zone_V``, so that the compensated
   command stays within the limit.

Three solver paths give the same inputs (tested to 1e-5 V). The condensed QP (``horizon``
inputs and one slack; ``horizon`` input rows, ``horizon`` rate rows, ``2 horizon`` stroke rows
and the slack's sign: 21 variables and 81 rows at horizon 20) is built once
(:mod:`tlw.design.mpc_qp`); each sample only its linear term and bounds change. On the two
direct paths the unconstrained minimiser ``U~ = -H^-1 F z~0`` (a precomputed gain) is
checked against every row first: when it meets them with zero slack it *is* the QP's
solution (the QP is strictly convex), and no solver is called (status ``"unconstrained"``).

- ``"active-set"`` (default, the online path): Goldfarb & Idnani's dual active-set method
  (Math. Programming 27, 1983), compiled with numba, on the dense QP with its inverse
  Hessian and constraint Gram matrix precomputed: exact (to rounding, no tolerances), a few
  microseconds per change of the active set. Each solve starts from the last sample's
  working set as it is: at the voltage limit 7.9 iterations a solve on average (median 4;
  cold 16.4, median 21), on the stroke limit 2.65 (cold 2.8); the set shifted by one sample
  along the horizon takes 8.0-8.1 and 2.7 (the look-ahead's rows do not shift; a saturated
  input's rows are the last sample's). The observer, the QP's data and the solver run as
  compiled calls. Chosen because OSQP needs hundreds to
  thousands of ADMM iterations when the input and rate limits are active together
  (0.1-2 ms a solve here), far over the 0.2 ms median / 1 ms p99 budget at 1 kHz.
- ``"osqp-direct"``: the same QP handed to OSQP once (Stellato et al., Math. Prog. Comp. 12,
  2020; ``setup`` with the sparse ``P, A``), then ``update(q, l, u)`` and ``solve`` each
  sample, warm-started, with tolerances 1e-7 and solution polishing.
- ``"cvxpy"``: the sparse formulation (states as variables) built once with cvxpy Parameters
  (estimate, disturbance, reference, previous input, integral, stroke bounds) and re-solved
  each sample (DPP: canonicalised once; warm start): an independent statement of the same
  problem, and the reference the condensed paths are tested against.

A failed solve (an exception, infeasibility, the iteration limit) applies the next input of
the last good plan, or -- once that plan is used up -- the unconstrained LQ input clipped to
the limits; it is counted in ``fallbacks_`` and every sample's status is in ``status_log_``.

The catalogue's MPC is :func:`margin_tuned`: a faster observer and the smallest input weight
whose unconstrained loop (observer included) keeps 7 dB, 33 deg and a disk margin of 0.58 on
the design model; the default weights leave 3.9 dB and 20 deg there.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any

import control
import numpy as np
import osqp
import scipy.sparse as sp
from numba import njit

from tlw.design.base import Controller, DeadZoneCompensation, DesignError
from tlw.design.mpc_limits import MoveLimits, plant_move_limits, valve_rate_limit_V_per_sample
from tlw.design.mpc_qp import (STROKE_UNIT_M, active_set_workspace, balance, condense,
                               constraint_matrix, cvxpy_problem, dense_qp, kalman_gain,
                               prediction_model, qp_data, solve_dual_active_set, target_map)
from tlw.design.plant_model import DesignModel
from tlw.plant.validate import positive
from tlw.plant.frozen_mapping import FrozenMapping

__all__ = ["MPC", "KalmanSettings", "MoveLimits", "plant_move_limits",
           "valve_rate_limit_V_per_sample", "OwnMargins", "own_margins", "margin_tuned",
           "MARGIN_RESERVE", "R_INPUT_STEPS", "TUNED_OBSERVER", "SOLVERS",
           "ACTIVE_SET_SETTINGS", "OSQP_SETTINGS", "CVXPY_SETTINGS"]

SOLVERS = ("active-set", "osqp-direct", "cvxpy")
#: Settings of the direct OSQP path (any can be overridden with ``solver_settings``).
# Read-only: they are the defaults of every MPC built later (a solver's options pass through to
# it by name, so a mapping, not a dataclass).
OSQP_SETTINGS = FrozenMapping({"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 10000,
                                  "polishing": True, "polish_refine_iter": 5, "verbose": False,
                                  "check_termination": 5})
#: Settings of the cvxpy path: solver and its options.
CVXPY_SETTINGS = FrozenMapping({"solver": "CLARABEL", "tol_gap_abs": 1e-10,
                                   "tol_gap_rel": 1e-10, "tol_feas": 1e-10})
#: Settings of the dense dual active-set path.
ACTIVE_SET_SETTINGS = FrozenMapping({"max_iter": 200})
#: The units of the cost weights (the cost is dimensionless: Q_output (y - r)^2 with y in m).
WEIGHT_UNITS = FrozenMapping({"Q_output": "per_m2", "Q_velocity": "s2_per_m2", "R_rate": "per_V2",
                              "R_input": "per_V2", "Q_integral": "per_m2_s2"})
_LOOKAHEAD_STRIDE = 5    # stroke rows of the look-ahead: every 5th sample
_OSQP_STATUS = {1: "solved", 2: "solved_inaccurate"}
_ACTIVE_SET_STATUS = {0: "solved", 1: "primal infeasible", 2: "maximum iterations reached"}
_CVXPY_STATUS = {"optimal": "solved", "optimal_inaccurate": "solved_inaccurate"}


def _cvxpy_solver_error() -> type[Exception]:
    import cvxpy        # imported only on the solver="cvxpy" path, which has built a problem
    return cvxpy.error.SolverError


@dataclass(frozen=True)
class KalmanSettings:
    """The observer: steady-state Kalman filter on the disturbance-augmented model.

    Parameters
    ----------
    disturbance : {"input", "output"}
        Where the constant disturbance enters: the plant input [V] or the stroke [m]. An output
        disturbance is not observable on a plant with an integrator (the default model).
    input_noise_V : float
        Std of the process noise at the plant input [V].
    disturbance_noise : float
        Std of the disturbance's random walk per sample [V, or m for an output disturbance].
    measurement_noise_m : float or None
        Std of the stroke measurement [m]; None: the stand's noise and encoder quantum.
    """

    disturbance: str = "input"
    input_noise_V: float = 0.05
    disturbance_noise: float = 0.01
    measurement_noise_m: float | None = None

    def describe(self) -> dict[str, Any]:
        """The settings keyed with their units (the disturbance's noise in V or m)."""
        unit = "V" if self.disturbance == "input" else "m"
        return {"disturbance": self.disturbance, "input_noise_V": self.input_noise_V,
                f"disturbance_noise_{unit}": self.disturbance_noise,
                "measurement_noise_m": self.measurement_noise_m}

    def __post_init__(self) -> None:
        if self.disturbance not in ("input", "output"):
            raise DesignError(f"disturbance: expected 'input' or 'output', got {self.disturbance!r}")
        for name in ("input_noise_V", "disturbance_noise", "measurement_noise_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise DesignError(f"{name}: expected a positive number, got {v}")


@njit(cache=True)
def _observe_and_prepare(sc, x, obs, s, z0, shortcut, limits, first_stroke_row, phi_y_t, kfull_t,
                         a_u_t, f2, lower, upper, q, du, ax, free):
    """The active-set path's sample up to the solver, as the compiled closed loop computes it
    (the same loops in the same order): the observer correction of ``x`` (in place) and of
    the disturbance ``sc[4]``, the target ``s = [x_s; u_s]``, ``z~0`` and then
    :func:`tlw.design.mpc_qp.qp_data` (its return value: the unconstrained minimiser ``du``
    meets every row). ``sc = (ydev, r, lo, hi, d, xi, u_prev)``; ``obs`` rows ``C``, the
    Kalman gain, ``m_r``, ``m_d``; ``limits[3:6]`` = cd, the disturbance state (1/0), the
    integral (1/0)."""
    n = x.shape[0]
    ydev, r, lo, hi, d, xi, u_prev = sc[0], sc[1], sc[2], sc[3], sc[4], sc[5], sc[6]
    acc = 0.0
    for i in range(n):
        acc += obs[0, i] * x[i]
    innov = ydev - (acc + limits[3] * d)
    for i in range(n):
        x[i] = x[i] + obs[1, i] * innov
    if limits[4] != 0.0:
        d += obs[1, n] * innov
    for i in range(n + 1):
        s[i] = obs[2, i] * r + obs[3, i] * d
    us = s[n]
    for i in range(n):
        z0[i] = x[i] - s[i]
    z0[n] = u_prev - us
    if limits[5] != 0.0:
        z0[n + 1] = xi
    sc[4] = d
    return qp_data(z0, us, r, lo, hi, u_prev, shortcut, limits, first_stroke_row, phi_y_t,
                   kfull_t, a_u_t, f2, lower, upper, q, du, ax, free)


@njit(cache=True)
def _predict(x, a, b, bd, u, d, xn):
    """The observer's prediction ``x = A x + b u + bd d`` in place (``xn`` scratch), in the
    compiled closed loop's order."""
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += a[i, j] * x[j]
        xn[i] = acc + b[i] * u + bd[i] * d
    for i in range(n):
        x[i] = xn[i]


def _positive(name: str, value: float, *, zero_ok: bool = True) -> float:
    return positive(name, value, error=DesignError, zero_ok=zero_ok)


class MPC(Controller):
    """Linear MPC of the stroke [m] from the valve command [V] (see the module docstring).

    Parameters
    ----------
    design_model : DesignModel
        The linear model (its ``sys_d`` at the controller's sample time) and the plant's
        parameters (stroke range, command limit, dead zone).
    horizon : int
        Prediction and control horizon [samples].
    Q_output : float
        Weight of the stroke error [1/m^2].
    Q_velocity : float
        Weight of the stroke rate [s^2/m^2] (damps the approach; 0 for none; see Notes).
    R_rate, R_input : float
        Weights of the input's change per sample and of its distance to the target [1/V^2].
    command_limit_V : float or None
        Command limit [V]; None: the valve's (10 V).
    rate_limit_V_per_sample : "valve", float or None
        Hard limit of the input's change per sample [V]; None: none; ``"valve"``: what the
        valve needs (:func:`valve_rate_limit_V_per_sample`, see Notes).
    stroke_limits_m : (float, float) or None
        Soft limits of the stroke [m]; None: the plant's stroke range; an infinite bound drops
        its rows, ``(-inf, inf)`` all of them.
    slack_weights : (float, float)
        L1 [1/m] and quadratic [1/m^2] penalty of the stroke slack.
    stroke_lookahead_samples : int
        The soft stroke limits are also checked every 5th sample up to this many samples after
        the horizon, on the LQ law's prediction (dual mode; 0: within the horizon only).
    terminal_cost : {"dare", "output"}
        Riccati cost-to-go, or the stage weight at ``k = N``.
    offset_free : {"disturbance", "integral"}
        Disturbance model and target, or an integral of the tracking error with a plain
        Kalman filter.
    Q_integral : float
        Weight of the error integral with ``offset_free="integral"`` [1/(m s)^2].
    observer : KalmanSettings or None
        The observer's noise model; None: the defaults.
    dead_zone : bool
        Add the inverse of the amplifier's dead zone to the command.
    solver : {"active-set", "osqp-direct", "cvxpy"}
        See the module docstring.
    warm_start : bool
        Warm-start OSQP (direct, or under cvxpy) from the previous sample.
    operating_stroke_m : float or None
        The stroke of the linearisation [m]; None: the first measurement.
    solver_settings : dict or None
        Overrides of :data:`ACTIVE_SET_SETTINGS`, :data:`OSQP_SETTINGS` or
        :data:`CVXPY_SETTINGS` (a cvxpy ``"solver"`` other than Clarabel starts from none).
    unconstrained_shortcut : bool
        On the condensed paths, skip the solver when the unconstrained minimiser is feasible.
    move_limits : "plant", MoveLimits or None
        Speed and acceleration of the profile along which the target moves to the (clipped)
        reference; ``"plant"``: :func:`plant_move_limits` of the design model's parameters;
        None: the target jumps to the reference (see Notes).

    Attributes
    ----------
    fallbacks_ : int
        Samples whose QP failed (see the module docstring).
    status_log_ : list of str
        Each sample's status: ``"unconstrained"``, ``"solved"``, ``"solved_inaccurate"``, or
        ``"fallback (<solver status>): shifted plan | clipped LQ"``.
    estimate_ : dict
        The last sample's QP input [V] (before the dead-zone compensation), state estimate
        and target (the design model's coordinates), disturbance, the profile's stroke [m]
        and speed [m/s] (``reference_m``, ``reference_m_per_s``), the clipped reference
        (``goal_m``) [m].
    model_, qp_ : the prediction model and the condensed QP (:mod:`tlw.design.mpc_qp`).

    Notes
    -----
    **Large moves.** The model is the plant linearised at the centred valve at mid-stroke: it
    knows neither the square-root flow law (eq 23), nor the bounds of the chamber pressures
    (cavitation, about the supply pressure), nor the change of the stroke-equivalent mass
    along the stroke (eq 14). Handed a 0.3 m step as a step, the QP opens the valve fully
    (1.8 m/s after 0.2 s) and plans to brake with pressures the chambers cannot reach; the
    input-disturbance estimate winds up to 15 V while the axis fails to follow, the stroke
    overshoots by 64 mm (21 %), and a 0.55 m step or a move to 20 mm from an end hits the
    end stop (2.601 m). Tighter or harder stroke limits cannot help: the rows are predicted by
    a model that brakes too well, and the 200-sample look-ahead is the unconstrained LQ
    law's. So the target moves to the reference along a profile the plant can follow at every
    stroke: at most half the full-opening speed of the slower direction and half the least
    acceleration the supply pressure gives against the static load anywhere on the stroke
    (:func:`plant_move_limits`; 0.60 m/s and 2.5 m/s^2 for the paper's plant), so that the
    valve keeps half its opening for corrections, the pressures keep off their bounds and
    the linear model stays valid along the move. The stroke rows stay in the QP (the goal is
    clipped to them) as a safety net. ``Q_velocity = 150`` damps the approach; it also ends
    the friction limit cycle (0.18 mm peak-to-peak at about 4 Hz, the hydraulic resonance,
    at rest against the Coulomb friction) that ``Q_velocity = 10`` left, at the price of a
    slower 10 mm step (settled within 2 % in 0.55 s). Measured on the nonlinear plant
    (:mod:`tlw.design.large_moves`): steps of 0.3 and 0.55 m and moves to 20 mm from either
    end reach the target within 0.1 mm in 1.4-1.9 s, overshoot under 0.01 mm, no end-stop
    contact, and settle. The profile is a nonlinear prefilter of the reference (it starts
    at rest at the first measured stroke); :meth:`controller_ss` is the law from the measured
    stroke, and ``move_limits=None`` hands the reference to the target unshaped.

    **Rate limit.** A hard limit on the command's change per sample is needed only where the
    valve cannot follow the command and the model does not know it. The paper's valve
    (``spool_model = "none"``) follows at once. A spool with dynamics -- 5 ms first order
    (32 Hz) or 250 rad/s second order (40 Hz) in ``[valve]`` -- moves its opening by at most
    3.6 or 2.3 V-equivalent per 1 ms sample even after a full-range command step, and the
    plant's linearisation carries its states, so the MPC predicts that lag itself. With the
    move profile the largest command change is about 0.7 V per sample (1.4 V with the
    second-order spool), mostly the dead-zone inverse crossing zero. The 12-bit DAC's step
    (20 V / 4096 = 4.9 mV) is far below any useful rate limit, so it neither needs nor
    constrains one (runs with the DAC's rounding give the same figures). The default
    ``"valve"`` is therefore None for the paper's valve and for a model that carries the
    spool, and the spool's full-scale slew per sample for a model that lacks a spool the
    valve has (an identified command-to-stroke model, say), which must not command changes
    the valve does not follow. ``R_rate`` penalises smaller changes in every case.
    """

    name = "mpc"

    def __init__(self, design_model: DesignModel, *, horizon: int = 20, Q_output: float = 1e4,
                 Q_velocity: float = 150.0, R_rate: float = 1e-2, R_input: float = 1e-2,
                 command_limit_V: float | None = None,
                 rate_limit_V_per_sample: float | str | None = "valve",
                 stroke_limits_m: tuple[float, float] | None = None,
                 slack_weights: tuple[float, float] = (1e6, 1e9),
                 stroke_lookahead_samples: int = 200, terminal_cost: str = "dare",
                 offset_free: str = "disturbance", Q_integral: float = 1e5,
                 observer: KalmanSettings | None = None, dead_zone: bool = True,
                 solver: str = "active-set", warm_start: bool = True,
                 operating_stroke_m: float | None = None, solver_settings: dict | None = None,
                 unconstrained_shortcut: bool = True,
                 move_limits: MoveLimits | str | None = "plant") -> None:
        if not isinstance(design_model, DesignModel):
            raise DesignError(f"design_model: expected a DesignModel, got {type(design_model).__name__}")
        limit = design_model.command_limit_V if command_limit_V is None else command_limit_V
        super().__init__(design_model.sample_time_s, limit)
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise DesignError(f"horizon: expected a positive integer, got {horizon!r}")
        if solver not in SOLVERS:
            raise DesignError(f"solver: expected one of {SOLVERS}, got {solver!r}")
        if terminal_cost not in ("dare", "output"):
            raise DesignError(f"terminal_cost: expected 'dare' or 'output', got {terminal_cost!r}")
        if offset_free not in ("disturbance", "integral"):
            raise DesignError(f"offset_free: expected 'disturbance' or 'integral', got {offset_free!r}")
        self.horizon = int(horizon)
        self.weights = {"Q_output": _positive("Q_output", Q_output, zero_ok=False),
                        "Q_velocity": _positive("Q_velocity", Q_velocity),
                        "R_rate": _positive("R_rate", R_rate), "R_input": _positive("R_input", R_input)}
        if offset_free == "integral":
            self.weights["Q_integral"] = _positive("Q_integral", Q_integral, zero_ok=False)
        if self.weights["R_rate"] + self.weights["R_input"] <= 0:
            raise DesignError("R_rate, R_input: expected at least one positive input weight, got 0, 0")
        if isinstance(rate_limit_V_per_sample, str):
            if rate_limit_V_per_sample != "valve":
                raise DesignError(f"rate_limit_V_per_sample: expected 'valve', a number or None, "
                                  f"got {rate_limit_V_per_sample!r}")
            rate_limit_V_per_sample = valve_rate_limit_V_per_sample(design_model)
        self.rate_limit_V = (None if rate_limit_V_per_sample is None else _positive(
            "rate_limit_V_per_sample", rate_limit_V_per_sample, zero_ok=False))
        g = design_model.params.geometry
        lo, hi = (g.stroke_min_m, g.stroke_max_m) if stroke_limits_m is None else stroke_limits_m
        if not (float(lo) < float(hi)):
            raise DesignError(f"stroke_limits_m: expected (low, high) with low < high, "
                              f"got {stroke_limits_m}")
        self.stroke_limits_m = (float(lo), float(hi))
        if isinstance(stroke_lookahead_samples, bool) or not isinstance(
                stroke_lookahead_samples, (int, np.integer)) or stroke_lookahead_samples < 0:
            raise DesignError(f"stroke_lookahead_samples: expected a non-negative integer, got "
                              f"{stroke_lookahead_samples!r}")
        self.stroke_lookahead_samples = int(stroke_lookahead_samples)
        if len(slack_weights) != 2:
            raise DesignError(f"slack_weights: expected (L1, L2), got {slack_weights!r}")
        self.slack_weights = (_positive("slack L1 weight", slack_weights[0]),
                              _positive("slack L2 weight", slack_weights[1], zero_ok=False))
        self.terminal_cost, self.offset_free, self.solver = terminal_cost, offset_free, solver
        self.observer = KalmanSettings() if observer is None else observer
        if not isinstance(self.observer, KalmanSettings):
            raise DesignError(f"observer: expected KalmanSettings, got {type(self.observer).__name__}")
        self.dead_zone_V = design_model.dead_zone_V if dead_zone else 0.0
        self._dzc = DeadZoneCompensation(self.dead_zone_V)
        self.input_limit_V = self.command_limit_V - self.dead_zone_V
        if self.input_limit_V <= 0:
            raise DesignError(f"command_limit_V: expected more than the dead zone {self.dead_zone_V} V, "
                              f"got {self.command_limit_V}")
        self.warm_start, self.unconstrained_shortcut = bool(warm_start), bool(unconstrained_shortcut)
        self.operating_stroke_m = operating_stroke_m
        if isinstance(move_limits, str) and move_limits == "plant":
            move_limits = plant_move_limits(design_model.params)
        if move_limits is not None and not isinstance(move_limits, MoveLimits):
            raise DesignError(f"move_limits: expected 'plant', a MoveLimits or None, got "
                              f"{move_limits!r}")
        self.move_limits = move_limits
        base = {"active-set": ACTIVE_SET_SETTINGS, "osqp-direct": OSQP_SETTINGS,
                "cvxpy": CVXPY_SETTINGS}[solver]
        given = dict(solver_settings or {})
        if solver == "cvxpy" and given.get("solver", "CLARABEL") != "CLARABEL":
            base = {}                      # another cvxpy solver: only the options given
        self.solver_settings = FrozenMapping({**base, **given})
        self.design_source = design_model.source
        self.design_model = design_model
        self._build(design_model)
        self._reset()

    # ----------------------------------------------------------------------------------- build
    def _build(self, dm: DesignModel) -> None:
        a, b, c, self._t = balance(np.asarray(dm.sys_d.A, float), np.asarray(dm.sys_d.B, float),
                             np.asarray(dm.sys_d.C, float))
        if b.shape[1] != 1 or c.shape[0] != 1:
            raise DesignError(f"design_model: expected one input and one output, got "
                              f"{b.shape[1]} and {c.shape[0]}")
        integral = self.offset_free == "integral"
        disturbance = self.observer.disturbance
        try:
            self.model_ = prediction_model(
                a, b, c, q_output=self.weights["Q_output"], q_velocity=self.weights["Q_velocity"],
                r_rate=self.weights["R_rate"], r_input=self.weights["R_input"],
                disturbance=disturbance, sample_time_s=self.sample_time_s, terminal=self.terminal_cost,
                integral_weight=self.weights.get("Q_integral") if integral else None)
            self._m_r, self._m_d = target_map(self.model_)
            meas = self.observer.measurement_noise_m
            if meas is None:
                st = dm.params.stand
                meas = math.hypot(st.position_noise_m, st.position_quantum_m / math.sqrt(12.0))
            self._gain = kalman_gain(self.model_.a, self.model_.b, self.model_.c, self.model_.bd,
                                     self.model_.cd, input_noise=self.observer.input_noise_V,
                                     disturbance_noise=self.observer.disturbance_noise,
                                     measurement_noise=meas, with_disturbance=not integral)
            lo, hi = self.stroke_limits_m
            self._stroke = bool(np.isfinite(lo) or np.isfinite(hi))
            self.qp_ = condense(self.model_, self.horizon, stride=_LOOKAHEAD_STRIDE,
                                tail=self.stroke_lookahead_samples if self._stroke else 0)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise DesignError(f"MPC design from {dm.source}: {exc}") from None
        self._rate = self.rate_limit_V is not None
        self._a_qp = constraint_matrix(self.qp_, rate=self._rate, stroke=self._stroke)
        n_h = self.horizon
        self._a_u = np.ascontiguousarray(self._a_qp[:, :n_h])     # rows on U~ (slack 0)
        self._f2 = 2.0 * self.qp_.f
        self._kfull = self.qp_.kfull
        self._n_out0 = n_h * (2 if self._rate else 1)             # first stroke row
        nv = n_h + int(self._stroke)
        p = np.zeros((nv, nv))
        p[:n_h, :n_h] = 2.0 * self.qp_.h
        if self._stroke:
            p[n_h, n_h] = 2.0 * self.slack_weights[1] * STROKE_UNIT_M ** 2
        self._p_qp = sp.csc_matrix(np.triu(p))
        self._q_qp = np.zeros(nv)
        if self._stroke:
            self._q_qp[n_h] = self.slack_weights[0] * STROKE_UNIT_M
        m = self._a_qp.shape[0]
        self._l = np.full(m, -np.inf)
        self._u = np.full(m, np.inf)
        self._l[:n_h] = -self.input_limit_V
        self._u[:n_h] = self.input_limit_V
        if self._rate:
            self._l[n_h:2 * n_h] = -self.rate_limit_V
            self._u[n_h:2 * n_h] = self.rate_limit_V
        if self._stroke:
            self._l[-1], self._u[-1] = 0.0, np.inf
        self._dense = dense_qp(p, self._a_qp) if self.solver == "active-set" else None
        # the dual active set's workspace and working set: each solve starts from the last
        # one's working set (a warm start; empty after a reset, the shortcut or a failure)
        self._qp_work, self._qp_state = (active_set_workspace(self._dense)
                                         if self._dense is not None else (None, None))
        # qp_data's constant arguments and scratch (the online path: one compiled call for
        # the bounds, the unconstrained check and the linear cost; limits: the input limit,
        # the rate limit or 0, the stroke rows 1/0, then the observer's flags)
        c2 = np.ascontiguousarray
        self._qp_maps = (c2(self.qp_.phi_y.T), c2(self._kfull.T), c2(self._a_u.T), c2(self._f2))
        self._du, self._ax = np.empty(n_h), np.empty(m)
        self._free = np.empty(self.qp_.phi_y.shape[0])
        n = self.model_.a.shape[0]
        self._c0, self._gain_x = self.model_.c[0], self._gain[:n]
        self._gain_d = self._gain[n] if self.offset_free == "disturbance" else 0.0
        self._max_iter = int(self.solver_settings.get("max_iter", 0))
        # the compiled observer's constants (rows: C, the Kalman gain, m_r, m_d) and flags
        # (cd, disturbance state, integral), its per-sample scalars (ydev, r, lo, hi, d, xi,
        # u_prev) and outputs (s = [x_s; u_s], z~0, the predicted x)
        self._obs = np.zeros((4, n + 1))
        self._obs[0, :n], self._obs[1, :self._gain.size] = self.model_.c[0], self._gain
        self._obs[2], self._obs[3] = self._m_r, self._m_d
        self._qp_limits = np.array([self.input_limit_V, self.rate_limit_V if self._rate else 0.0,
                                    float(self._stroke), float(self.model_.cd),
                                    float(self.offset_free == "disturbance"),
                                    float(self.model_.integral)])
        self._sc = np.zeros(7)
        self._s, self._xn = np.zeros(n + 1), np.zeros(n)
        self._z0 = np.zeros(self.model_.az.shape[0])
        self._x_out = np.empty(nv)
        self._cvx = None
        if self.solver == "cvxpy":
            self._cvx = cvxpy_problem(self.model_, n_h, self._m_r, self._m_d,
                                      input_limit_V=self.input_limit_V, rate_limit_V=self.rate_limit_V,
                                      stroke=self._stroke, slack_l1=self.slack_weights[0],
                                      slack_l2=self.slack_weights[1], tail_map=self.qp_.tail_map)
            if not self._cvx[0].is_dpp():
                raise DesignError("cvxpy problem: expected a DPP problem (canonicalised once)")

    def _setup_osqp(self) -> None:
        self._osqp = osqp.OSQP()
        settings = {k: v for k, v in self.solver_settings.items()}
        settings["warm_starting"] = self.warm_start
        self._osqp.setup(self._p_qp, self._q_qp.copy(), sp.csc_matrix(self._a_qp),
                         np.maximum(self._l, -1e30), np.minimum(self._u, 1e30), **settings)

    def loop_transfer(self, design_model: DesignModel | None = None) -> control.StateSpace:
        """The loop broken at the plant input, L(z) = -C(z) G(z), with C the unconstrained law
        of :meth:`controller_ss` and G the ``sys_d`` of ``design_model`` (default the design's)."""
        plant = (design_model or self.design_model).sys_d
        return -control.series(plant, self.controller_ss())

    def controller_ss(self) -> control.StateSpace:
        """The UNCONSTRAINED law (no limit active; r = 0) as a discrete system from the measured
        stroke deviation [m] to the command [V] (before the dead-zone inverse): the observer,
        the target map and the first row of the unconstrained gain, driven by its own command.
        Built column by column from the (linear) one-sample update."""
        mdl, n = self.model_, self.model_.a.shape[0]
        c, g = mdl.c[0], self._gain
        integral = bool(mdl.integral)
        nk = n + 2 + int(integral)

        def update(xi: np.ndarray, y: float):
            x, d, u_prev = xi[:n], xi[n], xi[n + 1]
            innov = y - (c @ x + mdl.cd * d)
            x_c = x + g[:n] * innov
            d_c = d + (g[n] * innov if self.offset_free == "disturbance" else 0.0)
            s = self._m_d * d_c
            z0 = np.empty(mdl.az.shape[0])
            z0[:n] = x_c - s[:n]
            z0[n] = u_prev - s[n]
            if integral:
                z0[n + 1] = xi[n + 2]
            u = float(self._kfull[0] @ z0 + s[n])
            nxt = np.empty(nk)
            nxt[:n] = mdl.a @ x_c + mdl.b * u + mdl.bd * d_c
            nxt[n], nxt[n + 1] = d_c, u
            if integral:
                nxt[n + 2] = xi[n + 2] - self.sample_time_s * y
            return nxt, u

        a_k = np.empty((nk, nk))
        c_k = np.empty((1, nk))
        for j in range(nk):
            e = np.zeros(nk)
            e[j] = 1.0
            a_k[:, j], c_k[0, j] = update(e, 0.0)
        b_k, d_k = update(np.zeros(nk), 1.0)
        return control.ss(a_k, b_k.reshape(nk, 1), c_k, [[d_k]], self.sample_time_s)

    # ----------------------------------------------------------------------------------- run
    def _reset(self) -> None:
        n = self.model_.a.shape[0]
        self._x = np.zeros(n)               # x^_k|k-1 (balanced coordinates, deviations)
        self._d = 0.0
        self._xi = 0.0
        self._u_prev = 0.0
        self._y_op = self.operating_stroke_m
        self._profile_m: float | None = None     # the reference profile [m] and its speed [m/s]
        self._profile_m_per_s = 0.0
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self.fallbacks_ = 0
        self.status_log_: list[str] = []
        self.estimate_: dict[str, Any] = {}
        if self.solver == "osqp-direct":
            self._setup_osqp()
        if self._qp_state is not None:
            self._qp_state[0] = 0

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        y = float(measurement[0])
        if not (math.isfinite(y) and math.isfinite(reference_m)):
            raise DesignError(f"step: expected a finite stroke and reference, got {y} and {reference_m}")
        if self._y_op is None:
            self._y_op = y
        ydev = y - self._y_op
        # 2. target: the reference clipped to the stroke limits, through the move profile
        # (before the observer correction of 1., which it does not depend on)
        lo = self.stroke_limits_m[0] - self._y_op
        hi = self.stroke_limits_m[1] - self._y_op
        goal = min(max(reference_m - self._y_op, lo), hi)
        r, v = (goal, 0.0) if self.move_limits is None else self._advance_profile(goal, ydev)
        if self.solver == "active-set":
            # 1. and 3. compiled: observer correction, target, the QP's data, then the solver
            status, plan = self._solve_dense(ydev, r, lo, hi)
            s, us, z0 = self._s, float(self._s[-1]), self._z0
        else:
            s, us, z0 = self._observe(ydev, r)
            # 3. QP
            if self.solver == "osqp-direct":
                status, plan = self._solve_direct(z0, us, r, lo, hi)
            else:
                status, plan = self._solve_cvxpy(r, lo, hi)
        if plan is None:
            u = self._fallback(z0, us, status)
        else:
            self._plan, self._plan_age = plan, 0
            u = float(plan[0])
            self.status_log_.append(status)
        # 4. observer prediction, integral
        mdl, n = self.model_, self._gain_x.shape[0]
        state_now = self._t * self._x
        if self.solver == "active-set":
            _predict(self._x, mdl.a, mdl.b, mdl.bd, u, self._d, self._xn)   # in place
        else:
            self._x = mdl.a @ self._x + mdl.b * u + mdl.bd * self._d
        if mdl.integral and abs(u) < self.input_limit_V * (1.0 - 1e-6):
            self._xi -= self.sample_time_s * (ydev - r)         # conditional integration
        self._u_prev = u
        self.estimate_ = {"input_V": u, "state": state_now, "disturbance": self._d,
                          "target_state": self._t * s[:n], "target_input_V": us,
                          "reference_m": r + self._y_op, "reference_m_per_s": v,
                          "goal_m": goal + self._y_op, "integral_m_s": self._xi}
        return self._dzc(u)

    def _observe(self, ydev: float, r: float):
        """1. The observer correction, then the target and the QP's initial state ``z~0``:
        ``(s = [x_s; u_s], u_s, z0)``."""
        mdl, n = self.model_, self._gain_x.shape[0]
        innov = ydev - (self._c0 @ self._x + mdl.cd * self._d)
        self._x = self._x + self._gain_x * innov
        if self.offset_free == "disturbance":
            self._d += self._gain_d * innov
        s = self._m_r * r + self._m_d * self._d
        us = s[n]
        z0 = np.empty(mdl.az.shape[0])
        z0[:n] = self._x - s[:n]
        z0[n] = self._u_prev - us
        if mdl.integral:
            z0[n + 1] = self._xi
        return s, us, z0

    def _advance_profile(self, goal: float, ydev: float) -> tuple[float, float]:
        """One sample of the reference profile towards ``goal`` (deviations [m]): the speed
        from which braking at the acceleration limit ends at the goal, capped by the speed
        limit, reached at most at the acceleration limit; snapped onto the goal when within
        one sample's braking (that sample's change of speed is at most twice the limit's).
        Starts at rest at the first measured stroke."""
        if self._profile_m is None:
            self._profile_m, self._profile_m_per_s = ydev, 0.0
        ts, acc = self.sample_time_s, self.move_limits.acceleration_m_per_s2
        pos, vel = self._profile_m, self._profile_m_per_s
        e = goal - pos
        dv = acc * ts
        # v (v + dv) / (2 acc) is the distance covered braking from v in steps of dv
        v_stop = 0.5 * (math.sqrt(dv * dv + 8.0 * acc * abs(e)) - dv)
        v_want = math.copysign(min(self.move_limits.velocity_m_per_s, v_stop), e)
        vel += min(max(v_want - vel, -dv), dv)
        pos += vel * ts
        if abs(vel) <= dv and ((goal - pos) * e <= 0.0 or abs(goal - pos) <= dv * ts):
            pos, vel = goal, 0.0
        self._profile_m, self._profile_m_per_s = pos, vel
        return pos, vel

    def _bounds(self, z0: np.ndarray, us: float, r: float, lo: float, hi: float):
        l, u, n_h = self._l, self._u, self.horizon
        l[:n_h] = -self.input_limit_V - us
        u[:n_h] = self.input_limit_V - us
        if self._rate:
            up = self._u_prev - us
            l[n_h] = up - self.rate_limit_V
            u[n_h] = up + self.rate_limit_V
        if self._stroke:
            free = (r + self.qp_.phi_y @ z0) / STROKE_UNIT_M
            k, n_y = self._n_out0, len(free)
            l[k:k + n_y] = lo / STROKE_UNIT_M - free
            u[k + n_y:k + 2 * n_y] = hi / STROKE_UNIT_M - free
        return l, u

    def _shortcut(self, z0, l, u):
        """The unconstrained minimiser, if it meets every constraint with zero slack."""
        if not self.unconstrained_shortcut:
            return None
        du = self._kfull @ z0
        ax = self._a_u @ du
        return du if np.all(ax >= l) and np.all(ax <= u) else None

    def _prepare(self, z0, us, r, lo, hi):
        """Bounds and linear cost of this step's QP, or the exact unconstrained plan."""
        l, u = self._bounds(z0, us, r, lo, hi)
        du = self._shortcut(z0, l, u)
        if du is not None:
            return l, u, du + us
        self._q_qp[:self.horizon] = self._f2 @ z0
        return l, u, None

    def _solve_dense(self, ydev, r, lo, hi):
        """The active-set path's observer correction, target and QP (its status and plan):
        :func:`_observe_and_prepare` and the warm-started dual active set, both compiled."""
        l, u, q, state, sc = self._l, self._u, self._q_qp, self._qp_state, self._sc
        sc[0], sc[1], sc[2], sc[3] = ydev, r, lo, hi
        sc[4], sc[5], sc[6] = self._d, self._xi, self._u_prev
        free = _observe_and_prepare(sc, self._x, self._obs, self._s, self._z0,
                                    self.unconstrained_shortcut, self._qp_limits, self._n_out0,
                                    *self._qp_maps, l, u, q, self._du, self._ax, self._free)
        self._d = float(sc[4])
        us = float(self._s[-1])
        if free:
            state[0] = 0                 # the unconstrained minimiser: no active row
            return "unconstrained", self._du + us
        d = self._dense
        # The compiled active set reports its own failures by code; an exception is a bug.
        code = solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, l, u,
                                     self._max_iter, self._x_out, self._qp_work, state)
        if code != 0:
            state[0] = 0                 # the next solve starts cold
            return _ACTIVE_SET_STATUS[code], None
        return "solved", self._x_out[:self.horizon] + us

    def _solve_direct(self, z0, us, r, lo, hi):
        l, u, plan = self._prepare(z0, us, r, lo, hi)
        if plan is not None:
            return "unconstrained", plan
        q = self._q_qp
        try:
            self._osqp.update(q=q, l=np.maximum(l, -1e30), u=np.minimum(u, 1e30))
            res = self._osqp.solve(raise_error=False)
        except (osqp.OSQPException, ValueError) as exc:   # the solver's own errors fall back, logged
            return f"error: {type(exc).__name__}: {exc}", None
        status = _OSQP_STATUS.get(res.info.status_val, str(res.info.status))
        if status not in ("solved", "solved_inaccurate") or not np.all(np.isfinite(res.x)):
            return status, None
        return status, res.x[:self.horizon] + us

    def _solve_cvxpy(self, r, lo, hi):
        prob, par, uvar = self._cvx
        par["x_hat"].value = self._x
        par["d"].value = self._d
        par["r"].value = r
        par["u_prev"].value = self._u_prev
        par["xi"].value = self._xi
        par["lo"].value = lo if np.isfinite(lo) else -1e6
        par["hi"].value = hi if np.isfinite(hi) else 1e6
        opts = dict(self.solver_settings)
        solver = opts.pop("solver")
        try:
            prob.solve(solver=solver, warm_start=self.warm_start, **opts)
        except _cvxpy_solver_error() as exc:    # the solver's own errors fall back, logged
            return f"error: {type(exc).__name__}: {exc}", None
        status = _CVXPY_STATUS.get(prob.status, str(prob.status))
        if status not in ("solved", "solved_inaccurate") or uvar.value is None:
            return status, None
        return status, np.array(uvar.value, float)

    def _fallback(self, z0: np.ndarray, us: float, status: str) -> float:
        self.fallbacks_ += 1
        if self._plan is not None and self._plan_age + 1 < len(self._plan):
            self._plan_age += 1
            self.status_log_.append(f"fallback ({status}): shifted plan")
            return float(self._plan[self._plan_age])
        u = us + float(self.qp_.k_lq @ z0)
        if self._rate:
            u = min(max(u, self._u_prev - self.rate_limit_V), self._u_prev + self.rate_limit_V)
        self.status_log_.append(f"fallback ({status}): clipped LQ")
        return min(max(u, -self.input_limit_V), self.input_limit_V)

    @property
    def active_set_(self) -> tuple[int, ...] | None:
        """The last sample's active constraints in the dense solver's numbering (``j < m``: row
        ``j`` of the QP at its lower bound, ``j >= m``: row ``j - m`` at its upper one, ``m``
        rows): the rows of the solution within 1e-9 (relative, in the solver's scaled units)
        of a bound -- the solver's own working set rests on them to about 1e-14, every other
        row is 1e-7 or more away. ``()`` after the unconstrained shortcut; None before the
        first sample, after a fallback and on the other solvers."""
        if self.solver != "active-set" or not self.status_log_ or self.status_log_[-1] not in (
                "unconstrained", "solved"):
            return None
        if self.status_log_[-1] == "unconstrained":
            return ()
        d = self._dense
        bound = np.concatenate([self._l, -self._u]) * d.scale
        finite = np.isfinite(bound)
        gap = np.abs(d.normals[finite] @ self._x_out - bound[finite]) / (1.0 + np.abs(bound[finite]))
        return tuple(int(j) for j in np.flatnonzero(finite)[gap <= 1e-9])

    # ----------------------------------------------------------------------------------- report
    def describe(self) -> dict[str, Any]:
        """Horizon, weights, constraint set, solver and the fallback count, JSON-able."""
        lo, hi = self.stroke_limits_m
        out = super().describe()
        out.update({
            "design_model": self.design_source, "horizon": self.horizon,
            "weights": {f"{k}_{WEIGHT_UNITS[k]}": v for k, v in self.weights.items()},
            "terminal_cost": self.terminal_cost, "offset_free": self.offset_free,
            "observer": self.observer.describe(),
            "constraints": {
                "input_V": [-self.input_limit_V, self.input_limit_V],
                "rate_V_per_sample": self.rate_limit_V,
                "stroke_m_soft": [lo if math.isfinite(lo) else None, hi if math.isfinite(hi) else None],
                "stroke_lookahead_samples": self.stroke_lookahead_samples if self._stroke else 0,
                "slack_weights_L1_L2": list(self.slack_weights)},
            "move_limits": None if self.move_limits is None else asdict(self.move_limits),
            "dead_zone_V": self.dead_zone_V,
            "solver": self.solver, "solver_settings": dict(self.solver_settings),
            "warm_start": self.warm_start, "unconstrained_shortcut": self.unconstrained_shortcut,
            "qp_size": {"variables": int(self._a_qp.shape[1]), "constraints": int(self._a_qp.shape[0])},
            "operating_stroke_m": self._y_op, "steps": len(self.status_log_),
            "fallbacks": self.fallbacks_, "status_counts": dict(Counter(self.status_log_))})
        if getattr(self, "tuning_", None):
            out["tuning"] = self.tuning_
        return out

    def measurement_law(self) -> control.StateSpace:
        """The UNCONSTRAINED law (no limit active, reference inside the stroke limits) at
        ``sample_time_s``: inputs ``(reference_m, stroke_m, pressure_1_Pa, pressure_2_Pa)`` as
        deviations from the operating stroke (the pressures unused), output the QP's first
        input [V] before the dead-zone inverse. ``reference_m`` is the target after the move
        profile (with ``move_limits``, a nonlinear reference generator outside the law; the
        feedback path, and so the loop at the plant input, does not depend on it). States as
        :meth:`controller_ss` (estimate, disturbance, previous input, integral), built column
        by column from the one-sample update of :meth:`_step`; the zero state is the
        controller's reset."""
        mdl, n = self.model_, self.model_.a.shape[0]
        c, g = mdl.c[0], self._gain
        integral = bool(mdl.integral)
        nk = n + 2 + int(integral)

        def update(xi: np.ndarray, r: float, y: float):
            x, d, u_prev = xi[:n], xi[n], xi[n + 1]
            innov = y - (c @ x + mdl.cd * d)
            x_c = x + g[:n] * innov
            d_c = d + (g[n] * innov if self.offset_free == "disturbance" else 0.0)
            s = self._m_r * r + self._m_d * d_c
            z0 = np.empty(mdl.az.shape[0])
            z0[:n] = x_c - s[:n]
            z0[n] = u_prev - s[n]
            if integral:
                z0[n + 1] = xi[n + 2]
            u = float(self._kfull[0] @ z0 + s[n])
            nxt = np.empty(nk)
            nxt[:n] = mdl.a @ x_c + mdl.b * u + mdl.bd * d_c
            nxt[n], nxt[n + 1] = d_c, u
            if integral:
                nxt[n + 2] = xi[n + 2] - self.sample_time_s * (y - r)
            return nxt, u

        a_k, b_k = np.empty((nk, nk)), np.zeros((nk, 4))
        c_k, d_k = np.empty((1, nk)), np.zeros((1, 4))
        for j in range(nk):
            a_k[:, j], c_k[0, j] = update(np.eye(nk)[j], 0.0, 0.0)
        for j, (r, y) in enumerate(((1.0, 0.0), (0.0, 1.0))):
            b_k[:, j], d_k[0, j] = update(np.zeros(nk), r, y)
        return control.ss(a_k, b_k, c_k, d_k, self.sample_time_s, name="mpc_law",
                          inputs=["reference_m", "stroke_m", "pressure_1_Pa", "pressure_2_Pa"],
                          outputs=["command_V"])


# --------------------------------------------------------------------------------- margin tuning
#: What :func:`margin_tuned` asks of the MPC's own loop on its design model (the observer in
#: the loop): the plant verification's targets (6 dB, 30 deg, 0.4) with reserve for what the
#: design model does not see (an identified model's error: designed from the hold model the
#: stand's records give, the loop on the plant's own holding linearisation has 0.6 dB less).
MARGIN_RESERVE = FrozenMapping({"gain_margin_dB": 7.0, "phase_margin_deg": 33.0,
                                   "disk_margin": 0.58})
#: The input weights R_input [1/V^2] :func:`margin_tuned` tries, fastest first: from the MPC's
#: default up two decades, ten steps a decade.
R_INPUT_STEPS = tuple(float(v) for v in np.geomspace(1e-2, 1.0, 21))
#: The observer of :func:`margin_tuned` (see there): 12 times the default's process noise at
#: the plant input, the disturbance's random walk ten times.
TUNED_OBSERVER = KalmanSettings(input_noise_V=0.6, disturbance_noise=0.1)


@dataclass(frozen=True)
class OwnMargins:
    """Margins of the MPC's unconstrained law (observer included) around its design model,
    the loop broken at the plant input: the smallest |gain margin| over every phase crossover
    [dB], the smallest |phase margin| over every gain crossover [deg], the balanced disk
    margin, and whether the closed loop's poles are inside the unit circle: ``gain_margin_dB``,
    ``phase_margin_deg``, ``disk_margin`` and ``stable``."""

    gain_margin_dB: float
    phase_margin_deg: float
    disk_margin: float
    stable: bool

    def shortfall(self, targets: dict[str, float]) -> float:
        """The worst margin as a fraction of its target in ``targets`` (keys gain_margin_dB,
        phase_margin_deg, disk_margin; >= 1: all met; -inf if unstable)."""
        if not self.stable:
            return -math.inf
        ratios = (abs(self.gain_margin_dB) / targets["gain_margin_dB"],
                  abs(self.phase_margin_deg) / targets["phase_margin_deg"],
                  self.disk_margin / targets["disk_margin"])
        return min(0.0 if math.isnan(r) else r for r in ratios)

    def to_dict(self) -> dict[str, Any]:
        return {"gain_margin_dB": float(self.gain_margin_dB),
                "phase_margin_deg": float(self.phase_margin_deg),
                "disk_margin": float(self.disk_margin), "stable": bool(self.stable)}


def own_margins(controller: MPC, design_model: DesignModel | None = None) -> OwnMargins:
    """:class:`OwnMargins` of the controller's :meth:`MPC.measurement_law` (its stroke input)
    around ``design_model`` (default the controller's own): the loop the plant verification
    checks at the design model, L = -K_y G, from its response on a dense grid
    (:func:`_loop_margins`)."""
    dm = controller.design_model if design_model is None else design_model
    k_y = controller.measurement_law()[:, 1]
    closed = control.feedback(dm.sys_d, k_y, sign=1)
    stable = bool(np.max(np.abs(closed.poles())) < 1.0)
    gm, pm, alpha = _loop_margins(-control.series(dm.sys_d, k_y))
    return OwnMargins(gm, pm, alpha, stable)


def _loop_margins(loop: control.StateSpace, n_points: int = 4000) -> tuple[float, float, float]:
    """(smallest |gain margin| [dB], smallest |phase margin| [deg], balanced disk margin) of a
    discrete SISO loop L (negative feedback). The response on a log grid from 1e-2 rad/s to
    Nyquist, with 81 more points across each lightly damped pole (the resonance is narrower
    than the grid's spacing); each crossing refined by bisection, the peak of |S - 1/2| between
    its grid neighbours. The disk margin is alpha = 1 / max |S - 1/2|, S = 1 / (1 + L)
    (Seiler, Packard & Gahinet, IEEE Control Systems Magazine 40(5), 2020). The figures of
    :func:`tlw.design.metrics.loop_margins` and of the plant verification's disk margin (tested
    to agree), at a fraction of their cost, for a search that evaluates several loops. The
    verification module is not imported here: it imports this one (through the runner)."""
    a, b, c, d = (np.asarray(x, float) for x in (loop.A, loop.B, loop.C, loop.D))
    ts = float(loop.dt)
    w_top = math.pi / ts
    grid = [np.logspace(-2.0, math.log10(w_top), n_points)]
    for z in np.linalg.eigvals(a):
        if abs(z) > 1e-12:
            s_pole = np.log(complex(z)) / ts
            mag = abs(s_pole)
            if 0 < mag < w_top and -s_pole.real / mag < 0.3:
                grid.append(mag * (1.0 + max(-s_pole.real / mag, 1e-4) * np.linspace(-8, 8, 81)))
    w = np.unique(np.concatenate(grid))
    w = w[(w >= 1e-2) & (w <= w_top)]

    def resp(ws):
        zs = np.exp(1j * np.atleast_1d(ws) * ts)
        m = zs[:, None, None] * np.eye(a.shape[0]) - a
        x = np.linalg.solve(m, np.broadcast_to(b.astype(complex), (zs.size, *b.shape)))
        return (c @ x)[:, 0, 0] + d[0, 0]

    def bisect(fun, lo, hi):
        f_lo = fun(lo)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            f_mid = fun(mid)
            if (f_mid > 0) == (f_lo > 0):
                lo, f_lo = mid, f_mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    lw = resp(w)
    gms, pms = [], []
    mag = np.abs(lw) - 1.0
    for k in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
        wc = bisect(lambda x: abs(resp(x)[0]) - 1.0, w[k], w[k + 1])
        pms.append(math.degrees(np.angle(-resp(wc)[0])))
    im = lw.imag
    for k in np.nonzero((np.sign(im[:-1]) * np.sign(im[1:]) < 0) & (lw.real[:-1] + lw.real[1:] < 0))[0]:
        wp = bisect(lambda x: resp(x)[0].imag, w[k], w[k + 1])
        gms.append(-20.0 * math.log10(abs(resp(wp)[0])))
    if lw[-1].real < 0 and abs(lw[-1].imag) <= 1e-9 * abs(lw[-1]):    # L real at Nyquist
        gms.append(-20.0 * math.log10(abs(lw[-1])))
    dist = np.abs(1.0 / (1.0 + lw) - 0.5)
    i = int(np.argmax(dist))
    fine = np.linspace(w[max(i - 1, 0)], w[min(i + 1, w.size - 1)], 81)
    peak = max(float(dist[i]), float(np.abs(1.0 / (1.0 + resp(fine)) - 0.5).max()))
    gm = min(gms, key=abs) if gms else math.inf
    pm = min(pms, key=abs) if pms else math.inf
    return float(gm), float(pm), (1.0 / peak if peak > 0 else math.inf)


def margin_tuned(design_model: DesignModel, *, reserve: dict[str, float] | None = None,
                 observer: KalmanSettings | None = None, **settings) -> MPC:
    """The fastest MPC of a one-scalar family whose own loop keeps the margins with reserve.

    Why: with the default weights and observer the unconstrained law crosses over at about
    180 rad/s, seven times the lightly damped resonance (26 rad/s, damping 0.03), and its slow
    Kalman filter (0.05 V process noise) gives away the regulator's margin at the plant input
    (Doyle, IEEE TAC 23(4), 1978): 3.9 dB, 20 deg and a disk margin of 0.35 at the holding
    point, and a loop unstable with half the load mass. More process noise at the plant input
    recovers the regulator's loop there (loop-transfer recovery, Doyle & Stein, IEEE TAC
    24(4), 1979) at the price of the encoder's noise in the command; a larger input weight
    lowers the crossover at the price of stiffness. Stiffness is what the nonlinear plant asks
    for at rest, where the Coulomb friction holds the piston: the input weight alone (default
    observer) reaches 7 dB only at R_input = 1 1/V^2, where the axis hunts by 0.2 mm.

    So the observer is fixed at :data:`TUNED_OBSERVER` and the input weight ``R_input`` (of
    ``(u - u_s)^2``) is the scalar: the members of :data:`R_INPUT_STEPS` are built in turn,
    smallest (fastest) first, and the first whose :func:`own_margins` on the design model meet
    ``reserve`` is returned; if none does, the one nearest to them (largest
    :meth:`OwnMargins.shortfall`). Only the design model is used, so an identified model is
    tuned the same way. For the paper's plant and for the hold model identified from the
    stand's sliding records it picks R_input = 0.0158 1/V^2 (7.4 dB, 33.2 deg, disk 0.60);
    on the plant's own holding linearisation the hold model's design keeps 6.8 dB, 33.3 deg,
    0.59, and every verification point is stable (half the load mass is the thinnest: 0.7 dB).

    Measured on the nonlinear plant with the stand's noise and encoder quantum (the 10 mm
    step of the evaluation, the 0.5-2x mass sweep, +-2000 N static and +-1000 N step loads,
    noise seeds 0-5: 90 runs per design model): the step settles in 0.56 s as with the
    default weights; 1 of the 180 runs (hold model, -2000 N, seed 1) ends in an 11 um friction
    limit cycle at rest, just over the verdict's 10 um. The observer's disturbance noise
    speeds the disturbance estimate: with the default 0.01, 10-20 times the process noise
    leaves such limit cycles in a fifth to a half of the runs; a larger reserve (input weights
    from about 0.04 1/V^2) and more process noise (1 V) start them too. A stroke-rate weight of 300 removes the
    last one (0 of 180) but holds the stroke back from the move profile in large moves: 0.4 s
    longer to position, not yet settled at the end of :mod:`tlw.design.large_moves`' 3 s runs;
    so the default 150 is kept.

    Parameters
    ----------
    design_model : DesignModel
    reserve : dict, optional
        Margins as :data:`MARGIN_RESERVE`: ``gain_margin_dB`` [dB], ``phase_margin_deg``
        [deg], ``disk_margin``.
    observer : KalmanSettings, optional
        Default :data:`TUNED_OBSERVER`.
    **settings
        Other :class:`MPC` settings (not ``R_input``).

    Returns
    -------
    MPC
        With ``tuning_`` (also in :meth:`MPC.describe`): the scalar's name and value, the
        margins on the design model, the reserve and whether it was met.
    """
    reserve = dict(MARGIN_RESERVE if reserve is None else reserve)
    if set(reserve) != set(MARGIN_RESERVE) or not all(
            isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in reserve.values()):
        raise DesignError(f"reserve: expected positive finite values for {sorted(MARGIN_RESERVE)}, "
                          f"got {reserve}")
    if "R_input" in settings:
        raise DesignError("R_input: set by margin_tuned's search; expected it not given")
    observer = TUNED_OBSERVER if observer is None else observer
    best = None
    for value in R_INPUT_STEPS:
        ctrl = MPC(design_model, R_input=value, observer=observer, **settings)
        margins = own_margins(ctrl)
        score = margins.shortfall(reserve)
        if best is None or score > best[2]:
            best = (ctrl, value, score, margins)
        if score >= 1.0:
            break
    ctrl, value, score, margins = best
    ctrl.tuning_ = {"scalar": "R_input", "value": float(value), "met": bool(score >= 1.0),
                    "reserve": reserve, "margins": margins.to_dict()}
    return ctrl

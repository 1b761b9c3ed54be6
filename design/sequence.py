"""A phase-sequenced positioning controller: rapid traverse, timed braking, fine positioning.

**The paper and this reading.** "Position modelling of planar two-link manipulator with
electrohydraulic control system" (Sec. 4, Fig. 10: "Position y(t) and control error Delta u(t)
transient with the use of sequence controller") shows the transient of a sequence controller
and cites its source; the law, its phases, switching rules and settings are not in the text.
What is the paper's: that a sequence controller positions point B and that its figure shows
y(t) and the control error. What is this workbench's: everything below, the reading that
positioning practice gives the term for valve-controlled axes (a coarse-fine sequence: travel
at a large opening, brake on a deceleration profile, finish with a closed position loop).

**Phases and switching rules** (``e = r - y`` the error [m], ``d = |e|``, ``sigma = sign(e)``,
``v`` the estimated stroke rate [m/s], ``v_p(d)`` the braking profile below):

=========  ================================================  ====================================
phase      command                                           leaves for
=========  ================================================  ====================================
traverse   ``sigma * traverse_command_V`` (a large opening   ``brake`` when ``sigma v >= v_p(d)``
           toward the target)                                (the stopping distance meets the
                                                             remaining distance), when the error
                                                             changes sign, or ``d <= fine_entry_m``
brake      speed servo on the profile: ``dz(sigma v_p(d) /   ``fine`` when ``d <= fine_entry_m``
           K_v + k_v (sigma v_p(d) - v) - k_F F_hp)``,       or the error changes sign; back to
           ``K_v`` the speed gain of the direction,          ``traverse`` when the reference moves
           ``F_hp`` the high-passed cylinder force           by more than ``traverse_entry_m``
                                                             and ``d > traverse_entry_m``
fine       the fine controller (default: the workbench's     ``traverse`` when
           LQR state feedback with integral action, a        ``d > traverse_entry_m``
           Kalman observer of stroke and pressures and the
           dead-zone inverse, :class:`~tlw.design.statefb.
           StateFeedback`), reset at each entry
=========  ================================================  ====================================

The hysteresis between ``fine_entry_m`` and ``traverse_entry_m`` (default 10 mm and 30 mm) keeps
the switching from chattering: noise of a few encoder counts cannot move the loop out of the
fine phase, and only a new target or a large disturbance restarts the sequence. After a reset
the first sample chooses ``traverse`` if ``d > traverse_entry_m``, else ``fine``.

**Braking.** The profile is the speed whose stopping distance at the deceleration ``a``, plus
the distance covered during the look-ahead time ``t_la`` (speed filter, valve and pressure
build-up), equals the remaining distance: ``v^2 / (2 a) + v t_la = d``, i.e.
``v_p(d) = a (sqrt(t_la^2 + 2 d / a) - t_la)``. Braking starts when the measured speed meets
the profile, so the speed is continuous at the switch. The default deceleration is a fraction
(``brake_fraction``, 0.5) of what the supply pressure can do on the smaller piston area against
the largest inflated mass over the stroke range: ``a = f min(A_1, A_2) p_s / max_S M(S)``,
``M(S) = I_s + (I_0 + m_D l_CD^2) k_3(S)^2`` (eq 14; 5.3 m/s^2 at f = 1 for the paper's
parameters). The speed gains ``K_v`` [m/s per V beyond the dead zone] are the plant's steady
speeds at +-``traverse_command_V`` (:func:`tlw.plant.operating.steady_state`) per volt of opening.
At small openings the valve-controlled axis has a hydraulic resonance near 26 rad/s with a
damping ratio of 0.03, which a speed servo excites: the brake law feeds back the measured
cylinder force ``F = A_1 p_1 - A_2 p_2`` through a second-order high-pass (dynamic pressure
feedback; zero for a constant or ramping force, so neither the load nor the friction's force
swing is fed back), with the gain ``k_F`` [V/N] that gives the linearised axis a resonance of
``damping_ratio`` (0.2) (:func:`pressure_feedback_gain`). The dead-zone inverse
(:class:`~tlw.design.base.DeadZoneCompensation`, the amplifier's 0.3 V) is applied to the
brake command.

**Fine positioning.** Near the target the Coulomb friction (920 N) dominates: below ~1 mm/s
the regularised friction acts as a damper of ~1e6 N s/m, so the flow goes into compressing the
oil and the stroke follows the command through a lag (the linearisation with the friction's
slope has a pole at -1.55 rad/s, 0.65 s). A PI on the stroke alone hunts there: in the design
trials of this module a PI tuned with :func:`tlw.design.pid_tuning.tune_pid` on the
pressure-damped axis (integral time lengthened to 4 s) oscillated by +-0.3 mm with a period of
about 6 s. The state feedback, which acts on the estimated pressures, positions within 0.1 mm
in 0.40 s from 10 mm and holds there to a few um. So the
fine phase is a :class:`~tlw.design.base.Controller` of its own, by default the catalogue's
"lqr". It is reset at each entry: its reference model starts at the hand-over stroke and moves
to the target, and its integrator starts at zero, so the hand-over is bumpless in the
reference; the command changes from the brake law's to the fine controller's in one sample.

**Measured** (``python benchmarks/long_strokes.py``: nominal nonlinear plant, stand noise and
0.5 um encoder, seed 0, 8 s runs): time from the step until the stroke stays within 0.1 mm of
the target, 0.71 s / 0.79 s for +0.3 m / -0.3 m from 2.0 m and 1.18 s / 1.58 s for +1.0 m from
1.5 m / -1.0 m from 2.5 m, overshoot 0.08 mm, 1 um peak to peak over the last second; the
catalogue's "mpc" took 1.44-1.45 s and 2.61 s, its "pi" never came within 1 mm. A 10 mm step
stays in the fine phase: 0.40 s. Every one of these runs is "settled" by
:func:`tlw.design.verdict.judge`.

**Speed estimate.** ``v`` is the backward difference of the measured stroke through a
first-order low-pass of ``speed_filter_time_s`` (default 5 ms): one 0.5 um encoder count in
1 ms is a 0.5 mm/s step of the raw difference.

The controller is nonlinear (``measurement_law()`` is None); it is deterministic and
``reset()`` restores its initial state (the fine controller's too). ``phase_`` is the current
phase, ``phase_log_`` the transitions since the last reset as ``(sample index, phase)``.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import control
import numpy as np
from matplotlib.figure import Figure

from tlw.design.base import MEASURED, Controller, DeadZoneCompensation, DesignError, saturate
from tlw.design.plant_model import DesignModel
from tlw.design.statefb import StateFeedback
from tlw.plant.axis_labels import TIME_LABEL, axis_label
from tlw.plant.layout import pack
from tlw.plant.linearise import linearise
from tlw.plant.mechanics import stroke_geometry
from tlw.plant.operating import steady_state
from tlw.plant.validate import positive

__all__ = ["PHASES", "SequenceController", "default_sequence", "braking_deceleration",
           "pressure_feedback_gain", "plot_sequence_transient"]

#: The phases, in the order a positioning stroke passes through them.
PHASES = ("traverse", "brake", "fine")
_TRAVERSE, _BRAKE, _FINE = PHASES


def _positive(name: str, value) -> float:
    return positive(name, value, error=DesignError)


def _non_negative(name: str, value) -> float:
    return positive(name, value, error=DesignError, zero_ok=True)


class SequenceController(Controller):
    """Traverse, brake and fine phases (see the module docstring for the rules).

    Parameters
    ----------
    fine : Controller
        The fine-phase controller, at the same sample time; reset at each entry to ``fine``.
    sample_time_s : float
        Sample time [s].
    traverse_command_V : float
        Magnitude of the traverse command [V], at most ``command_limit_V``.
    deceleration_m_per_s2 : float
        Deceleration of the braking profile [m/s^2].
    speed_gain_extend_m_per_s_V, speed_gain_retract_m_per_s_V : float
        Steady speed per volt of opening beyond the dead zone [m/s/V], extending / retracting.
    brake_speed_gain_V_s_per_m : float
        Feedback gain of the speed error while braking [V s/m] (0: feedforward only).
    pressure_gain_V_per_N : float
        Dynamic feedback of the cylinder force ``A_1 p_1 - A_2 p_2`` while braking [V/N].
    pressure_filter_time_s : float
        Time constant of each of the two high-pass stages on the force [s].
    area_1_m2, area_2_m2 : float
        Piston areas for the force [m^2].
    look_ahead_s : float
        Dead time allowed for in the braking profile [s].
    speed_filter_time_s : float
        Time constant of the speed estimate's low-pass [s] (0: the raw difference).
    fine_entry_m, traverse_entry_m : float
        Error below which braking hands over to the fine phase, and above which the sequence
        restarts [m]; ``fine_entry_m < traverse_entry_m`` (the hysteresis).
    dead_zone : DeadZoneCompensation or None
        Inverse of the amplifier's dead zone, applied to the brake command.
    command_limit_V : float
        Saturation of the command [V].
    """

    name = "sequence"

    def __init__(self, fine: Controller, *, sample_time_s: float, traverse_command_V: float,
                 deceleration_m_per_s2: float, speed_gain_extend_m_per_s_V: float,
                 speed_gain_retract_m_per_s_V: float, brake_speed_gain_V_s_per_m: float = 0.0,
                 pressure_gain_V_per_N: float = 0.0, pressure_filter_time_s: float = 0.2,
                 area_1_m2: float = 1.0, area_2_m2: float = 1.0, look_ahead_s: float = 0.02,
                 speed_filter_time_s: float = 0.005, fine_entry_m: float = 10e-3,
                 traverse_entry_m: float = 30e-3, dead_zone: DeadZoneCompensation | None = None,
                 command_limit_V: float = 10.0) -> None:
        super().__init__(sample_time_s, command_limit_V)
        if not isinstance(fine, Controller):
            raise DesignError(f"fine: expected a tlw.design.base.Controller, got {type(fine).__name__}")
        if not math.isclose(fine.sample_time_s, self.sample_time_s, rel_tol=1e-9):
            raise DesignError(f"fine: expected the sample time {self.sample_time_s} s, got "
                              f"{fine.sample_time_s} s")
        self.fine = fine
        self.traverse_command_V = _positive("traverse_command_V", traverse_command_V)
        if self.traverse_command_V > self.command_limit_V:
            raise DesignError(f"traverse_command_V: expected at most the command limit "
                              f"{self.command_limit_V} V, got {traverse_command_V}")
        self.deceleration_m_per_s2 = _positive("deceleration_m_per_s2", deceleration_m_per_s2)
        self.speed_gain_extend_m_per_s_V = _positive("speed_gain_extend_m_per_s_V",
                                                     speed_gain_extend_m_per_s_V)
        self.speed_gain_retract_m_per_s_V = _positive("speed_gain_retract_m_per_s_V",
                                                      speed_gain_retract_m_per_s_V)
        self.brake_speed_gain_V_s_per_m = _non_negative("brake_speed_gain_V_s_per_m",
                                                        brake_speed_gain_V_s_per_m)
        self.pressure_gain_V_per_N = _non_negative("pressure_gain_V_per_N", pressure_gain_V_per_N)
        self.pressure_filter_time_s = _positive("pressure_filter_time_s", pressure_filter_time_s)
        self.area_1_m2 = _positive("area_1_m2", area_1_m2)
        self.area_2_m2 = _positive("area_2_m2", area_2_m2)
        self.look_ahead_s = _non_negative("look_ahead_s", look_ahead_s)
        self.speed_filter_time_s = _non_negative("speed_filter_time_s", speed_filter_time_s)
        self.fine_entry_m = _positive("fine_entry_m", fine_entry_m)
        self.traverse_entry_m = _positive("traverse_entry_m", traverse_entry_m)
        if not self.fine_entry_m < self.traverse_entry_m:
            raise DesignError(f"fine_entry_m: expected less than traverse_entry_m = "
                              f"{self.traverse_entry_m} m (the switching hysteresis), got {fine_entry_m}")
        if dead_zone is not None and not isinstance(dead_zone, DeadZoneCompensation):
            raise DesignError(f"dead_zone: expected a DeadZoneCompensation or None, got "
                              f"{type(dead_zone).__name__}")
        self.dead_zone = dead_zone
        h = self.sample_time_s
        self._alpha = h / (self.speed_filter_time_s + h)
        self._beta = h / (self.pressure_filter_time_s + h)
        self._reset()

    def braking_profile(self, distance_m: float) -> float:
        """Speed [m/s] whose stopping distance plus look-ahead travel is ``distance_m`` [m]."""
        a, t = self.deceleration_m_per_s2, self.look_ahead_s
        d = max(float(distance_m), 0.0)
        return a * (math.sqrt(t * t + 2.0 * d / a) - t)

    @property
    def speed_m_per_s(self) -> float:
        """The current speed estimate [m/s]."""
        return self._v

    # ----------------------------------------------------------------- the law
    def _reset(self) -> None:
        self.fine.reset()
        self.phase_: str | None = None
        self.phase_log_: list[tuple[int, str]] = []
        self._k = 0
        self._y_old: float | None = None
        self._v = 0.0
        self._f1 = self._f2 = self._force_hp = 0.0
        self._direction = 0.0
        self._r_seq = 0.0

    def _enter(self, phase: str, e: float, reference_m: float) -> None:
        if phase == _TRAVERSE:
            self._direction = math.copysign(1.0, e)
            self._r_seq = reference_m
        elif phase == _FINE:
            self.fine.reset()
        self.phase_ = phase
        self.phase_log_.append((self._k, phase))

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        m = measurement.reshape(-1)
        y = float(m[0])
        h = self.sample_time_s
        force = self.area_1_m2 * float(m[1]) - self.area_2_m2 * float(m[2]) if m.size >= 3 else 0.0
        if self._y_old is None:
            self._y_old, self._f1 = y, force
        self._v += self._alpha * ((y - self._y_old) / h - self._v)
        self._y_old = y
        # Second-order high-pass of the force: two first-order stages, backward Euler.
        self._f1 += self._beta * (force - self._f1)
        self._f2 += self._beta * (force - self._f1 - self._f2)
        self._force_hp = force - self._f1 - self._f2
        e = reference_m - y
        d = abs(e)
        sigma = math.copysign(1.0, e)

        # Switching: at most one transition per sample.
        phase = self.phase_
        if phase is None:
            self._enter(_TRAVERSE if d > self.traverse_entry_m else _FINE, e, reference_m)
        elif phase == _TRAVERSE:
            if (sigma != self._direction or d <= self.fine_entry_m
                    or sigma * self._v >= self.braking_profile(d)):
                self._enter(_BRAKE, e, reference_m)
        elif phase == _BRAKE:
            if d <= self.fine_entry_m or sigma != self._direction:
                self._enter(_FINE, e, reference_m)
            elif d > self.traverse_entry_m and abs(reference_m - self._r_seq) > self.traverse_entry_m:
                self._enter(_TRAVERSE, e, reference_m)
        elif d > self.traverse_entry_m:
            self._enter(_TRAVERSE, e, reference_m)

        self._k += 1
        if self.phase_ == _TRAVERSE:
            return self._direction * self.traverse_command_V
        if self.phase_ == _BRAKE:
            kv = self.speed_gain_extend_m_per_s_V if self._direction > 0 else self.speed_gain_retract_m_per_s_V
            v_ref = self._direction * self.braking_profile(d)
            w = (v_ref / kv + self.brake_speed_gain_V_s_per_m * (v_ref - self._v)
                 - self.pressure_gain_V_per_N * self._force_hp)
            w = w if self.dead_zone is None else float(self.dead_zone(w))
            return saturate(w, self.command_limit_V)
        return self.fine.step(reference_m, measurement)

    # ----------------------------------------------------------- description
    def phases(self, n_samples: int) -> np.ndarray:
        """The phase of each of the first ``n_samples`` samples since the reset, as indices
        into :data:`PHASES` (-1 before the first step)."""
        return _phase_array(self.phase_log_, n_samples)

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        fine = self.fine.describe()
        d.update(traverse_command_V=self.traverse_command_V,
                 deceleration_m_per_s2=self.deceleration_m_per_s2,
                 speed_gain_extend_m_per_s_V=self.speed_gain_extend_m_per_s_V,
                 speed_gain_retract_m_per_s_V=self.speed_gain_retract_m_per_s_V,
                 brake_speed_gain_V_s_per_m=self.brake_speed_gain_V_s_per_m,
                 pressure_gain_V_per_N=self.pressure_gain_V_per_N,
                 pressure_filter_time_s=self.pressure_filter_time_s,
                 area_1_m2=self.area_1_m2, area_2_m2=self.area_2_m2,
                 look_ahead_s=self.look_ahead_s, speed_filter_time_s=self.speed_filter_time_s,
                 fine_entry_m=self.fine_entry_m, traverse_entry_m=self.traverse_entry_m,
                 dead_zone_V=None if self.dead_zone is None else self.dead_zone.width_V,
                 fine={k: v for k, v in fine.items() if k not in ("phase_transitions",)},
                 # The run since the last reset: [time [s], phase] at each transition.
                 phase_transitions=[[k * self.sample_time_s, p] for k, p in self.phase_log_])
        return d


def _phase_array(log, n_samples: int) -> np.ndarray:
    out = np.full(int(n_samples), -1, dtype=int)
    for k, phase in log:
        if k < out.size:
            out[k:] = PHASES.index(phase)
    return out


# ------------------------------------------------------------------ design
def braking_deceleration(params, brake_fraction: float = 0.5) -> float:
    """Deceleration [m/s^2] of the braking profile: ``brake_fraction`` of
    ``min(A_1, A_2) p_s / max_S M(S)`` (the module docstring), M over the stroke range of the
    plant ``params``."""
    f = _positive("brake_fraction", brake_fraction)
    if f > 1.0:
        raise DesignError(f"brake_fraction: expected a fraction in (0, 1], got {brake_fraction}")
    pv = pack(params)
    g, c = params.geometry, params.cylinder
    inertia = params.link.inertia_kg_m2 + params.load.payload_kg * g.l_cd_m ** 2
    strokes = np.linspace(g.stroke_min_m, g.stroke_max_m, 25)
    mass = max(c.piston_mass_kg + inertia * stroke_geometry(float(s), pv)[1] ** 2 for s in strokes)
    return f * min(c.area_1_m2, c.area_2_m2) * params.supply.supply_pressure_Pa / mass


def _inner_loop(a: np.ndarray, b: np.ndarray, row: np.ndarray, gain: float, filter_time_s: float) -> np.ndarray:
    """States [x; f1; f2]: u = w - k_F (F - f1 - f2), df1/dt = (F - f1) / T,
    df2/dt = (F - f1 - f2) / T, F = row x (the controller's second-order high-pass)."""
    n = a.shape[0]
    out = np.zeros((n + 2, n + 2))
    out[:n, :n] = a - gain * b @ row[None, :]
    out[:n, n] = out[:n, n + 1] = gain * b[:, 0]
    out[n, :n] = out[n + 1, :n] = row / filter_time_s
    out[n, n] = out[n + 1, n] = out[n + 1, n + 1] = -1.0 / filter_time_s
    return out


def _resonance_damping(a: np.ndarray) -> float:
    ev = np.linalg.eigvals(a)
    osc = ev[np.abs(ev.imag) > 1e-6 * np.abs(ev).max()]
    return 1.0 if osc.size == 0 else float(np.min(-osc.real / np.abs(osc)))


def pressure_feedback_gain(params, stroke_m: float, damping_ratio: float = 0.5,
                           filter_time_s: float = 0.2) -> tuple[float, control.StateSpace]:
    """The dynamic force-feedback gain k_F [V/N] that gives the linearised axis of ``params``
    (at the holding point at ``stroke_m`` [m], dead zone compensated, without Coulomb friction, as :mod:`tlw.design.plant_model`) a
    resonance of ``damping_ratio``, and the continuous inner loop command [V] -> stroke [m]
    (states: the linearisation's, then the two stages of the force's high-pass, each of time
    constant ``filter_time_s`` [s])."""
    z = _positive("damping_ratio", damping_ratio)
    if z >= 1.0:
        raise DesignError(f"damping_ratio: expected a value in (0, 1), got {damping_ratio}")
    tf = _positive("pressure_filter_time_s", filter_time_s)
    lin = linearise(params.replace("cylinder", coulomb_friction_N=0.0), stroke_m, 0.0,
                    dead_zone="compensated")
    a, b = np.asarray(lin.ss.A, float), np.asarray(lin.ss.B, float)
    names = lin.state_names
    row = np.zeros(a.shape[0])
    row[names.index("pressure_1_Pa")] = params.cylinder.area_1_m2
    row[names.index("pressure_2_Pa")] = -params.cylinder.area_2_m2
    b_aug = np.vstack([b, [[0.0], [0.0]]])
    c = np.zeros((1, a.shape[0] + 2))
    c[0, names.index("stroke_m")] = 1.0

    def damping(k):
        return _resonance_damping(_inner_loop(a, b, row, k, tf))

    if damping(0.0) >= z:
        return 0.0, control.ss(_inner_loop(a, b, row, 0.0, tf), b_aug, c, 0.0)
    lo, hi = 0.0, 1e-6
    while damping(hi) < z:
        lo, hi = hi, 2.0 * hi
        if hi > 1.0:
            raise DesignError(f"damping_ratio: {damping_ratio} not reached by force feedback up to 1 V/N")
    for _ in range(60):  # bisection: the damping grows with k_F up to the critical gain
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if damping(mid) < z else (lo, mid)
    return hi, control.ss(_inner_loop(a, b, row, hi, tf), b_aug, c, 0.0)


def default_sequence(dm: DesignModel, *, fine: Controller | None = None, traverse_fraction: float = 0.9,
                     brake_fraction: float = 0.5, damping_ratio: float = 0.2,
                     **settings: Any) -> SequenceController:
    """The sequence controller designed from the model's parameters (module docstring).

    Parameters
    ----------
    dm : DesignModel
        Sample time, command limit, dead zone, operating stroke and plant parameters.
    fine : Controller, optional
        The fine-phase controller; default ``StateFeedback(dm, method="lqr",
        measured=MEASURED)`` (the catalogue's "lqr", observing the pressures too).
    traverse_fraction : float
        Traverse command as a fraction of the command limit, in (0, 1].
    brake_fraction : float
        See :func:`braking_deceleration`.
    damping_ratio : float
        Damping of the resonance under the brake law's pressure feedback
        (:func:`pressure_feedback_gain`).
    **settings
        Any :class:`SequenceController` keyword, overriding the derived value.
    """
    if not isinstance(dm, DesignModel):
        raise DesignError(f"dm: expected a DesignModel, got {type(dm).__name__}")
    allowed = set(inspect.signature(SequenceController).parameters) - {"fine"}
    unknown = set(settings) - allowed
    if unknown:
        raise TypeError(f"default_sequence: unrecognized keyword(s): {', '.join(sorted(unknown))}")
    f = _positive("traverse_fraction", traverse_fraction)
    if f > 1.0:
        raise DesignError(f"traverse_fraction: expected a fraction in (0, 1], got {traverse_fraction}")
    params, limit, dz = dm.params, dm.command_limit_V, dm.dead_zone_V
    stroke = dm.operating_stroke_m
    u_trav = f * limit
    if not u_trav > dz:
        raise DesignError(f"traverse_fraction: the traverse command {u_trav} V must exceed the "
                          f"dead zone {dz} V")
    gains = {}
    for key, sign in (("speed_gain_extend_m_per_s_V", 1.0), ("speed_gain_retract_m_per_s_V", -1.0)):
        speed = steady_state(params, stroke, sign * u_trav).stroke_rate_m_per_s
        gains[key] = sign * speed / (u_trav - dz)
    filter_time_s = settings.get("pressure_filter_time_s", 0.2)
    k_f, _ = pressure_feedback_gain(params, stroke, damping_ratio, filter_time_s)
    c = params.cylinder
    kwargs: dict[str, Any] = dict(
        sample_time_s=dm.sample_time_s, traverse_command_V=u_trav,
        deceleration_m_per_s2=braking_deceleration(params, brake_fraction),
        brake_speed_gain_V_s_per_m=2.0, pressure_gain_V_per_N=k_f,
        area_1_m2=c.area_1_m2, area_2_m2=c.area_2_m2,
        # A 1 mV ramp: the 10 mV default would leave a dead band of 0.3 V (about 50 mm/s).
        dead_zone=DeadZoneCompensation(dz, threshold_V=1e-3), command_limit_V=limit, **gains)
    kwargs.update(settings)
    if fine is None:
        # The stroke and both pressures: with the stroke alone the Kalman estimate leaves a
        # 3 Hz tail of 30-50 um peak to peak; with the pressures 4-12 um.
        fine = StateFeedback(dm, method="lqr", measured=MEASURED)
    return SequenceController(fine, **kwargs)


# ------------------------------------------------------------------ figure
def plot_sequence_transient(result) -> Figure:
    """Position y(t) against the reference and the control error e(t) = r - y, as the paper's
    Fig. 10, with the phases shaded (from the controller's ``phase_transitions`` in
    ``result.settings["controller"]``, when present). Object-oriented matplotlib."""
    t = np.asarray(result.time_s)
    y, r = np.asarray(result.stroke_m), np.asarray(result.reference_m)
    fig = Figure(figsize=(8.0, 6.0), layout="constrained")
    ax_y, ax_e = fig.subplots(2, 1, sharex=True)
    ax_y.plot(t, y, lw=1.0, label="stroke y(t)")
    ax_y.plot(t, r, lw=0.8, ls="--", color="k", label="reference r(t)")
    ax_e.plot(t, (r - y) * 1e3, lw=1.0, color="C3", label="e(t) = r - y")
    ax_e.axhline(0.0, color="k", lw=0.5)
    ctrl = dict(result.settings).get("controller", {}) or {}
    transitions = ctrl.get("phase_transitions") or []
    colours = {_TRAVERSE: "C1", _BRAKE: "C2", _FINE: "C0"}
    seen = set()
    for i, (t0, phase) in enumerate(transitions):
        t1 = transitions[i + 1][0] if i + 1 < len(transitions) else t[-1]
        for ax in (ax_y, ax_e):
            ax.axvspan(t0, t1, color=colours.get(phase, "0.8"), alpha=0.12, lw=0,
                       label=(phase if ax is ax_y and phase not in seen else None))
        seen.add(phase)
    ax_y.set_ylabel(axis_label("stroke_m"))
    ax_e.set_ylabel("control error [mm]")
    ax_e.set_xlabel(TIME_LABEL)
    for ax in (ax_y, ax_e):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    return fig

"""Closed-loop small-signal stand experiments: the stand's own position loop holds the piston.

The second experiment of servo-hydraulics practice (the first, open loop about a constant
speed, is :mod:`tlw.plant.small_signal`): the stand's servo amplifier closes a proportional
position loop ``v = Kp (r - y)`` [V per m] about an operating stroke, adds the valve's dead
zone to the command's magnitude (an ideal inverse dead zone, ``u = v + u_dead sign(v)``, as a
servo amplifier's dead-band compensation does) and sends ``u`` through the 12-bit DAC; a
periodic multisine is added either to the reference [m] or to the command ``v`` [V]. The
record is then identified by a closed-loop method (:mod:`tlw.identify.closed_loop`).

**Gain.** ``Kp`` follows the valve-controlled axis' rule (e.g. Merritt, Hydraulic Control
Systems, 1967; Jelali & Kroll 2003): on the linearisation at the centred valve, ``Kv wn^2 / (s (s^2 + 2 zeta wn s +
wn^2))``, the loop ``Kp G`` crosses over at ``Kp Kv`` and has the gain margin ``2 zeta wn /
(Kp Kv)``; ``Kp = 2 zeta wn / (GM Kv)`` with ``GM = 4`` (12 dB) puts the crossover at 0.38 rad/s
on the paper's plant, 70x below the 26 rad/s resonance: a real closed-loop pole there, and the
resonance stays put (its damping in the loop 0.022 against the plant's 0.0295).

**Why the set point creeps.** Measured on the paper's plant with the loop holding mid-stroke
(``creep_rate_m_per_s=0``), the 920 N Coulomb friction sticks: the piston stands still
(|rate| < 1 mm/s) for 98 % of a record with 10 mm reference excitation, 77 % with 0.1 V on
the command and still 13 % with 0.5 V (when the stroke wanders 0.1 m); the direct OE model's
damping is 0.31-0.93 against the friction-free linearisation's 0.0295 at the centred valve. A
friction relay's describing function explains it: an equivalent viscous coefficient
``4 F_c / (pi V)`` for a velocity amplitude V, i.e. a damping ratio ``0.026 / V[m/s]`` added
to 0.0295, so 30 % would need velocity swings of about 3 m/s, ten times the axis' speed. No
excitation the stroke can take makes a held piston small-signal. The remedy is the
reference creeping at a constant rate (default 12 mm/s, extending): the loop then holds a
set point that moves, the valve stays 0.04 V beyond its dead zone (nearly centred: damping
0.036 against 0.0295), the command never crosses zero (the inverse dead zone is a constant
offset) and the friction is a constant force as long as the stroke rate stays above about
6 mm/s (the regularised friction's slope ``F_c / v_c sech^2(v / v_c)`` is then below 3 % of
the viscous 1000 N s/m; the default record dips below it for 3 % of its samples, to 4.8 mm/s).
The recorded periods must keep the rate above ``MIN_SPEED_FRACTION`` of the creep. Creeping
records fit the plant at the creep's own operating point (one side of the valve: the extending
slope is 1.5x the centred valve's two-sided mean); two creep rates per direction give the
centred valve by the extrapolation of :mod:`tlw.identify.hold` (``tlw identify --closed-loop
--hold``), as the sliding records do.

**Where the excitation enters.** Both identify alike on the default record (measured, two-stage
OE 3,4,1 with its integrator at the record's operating point: resonance -0.3 % / -0.3 %,
damping +2.6 % / +2.2 %, gain +0.6 % / +0.9 % with 5 mV on the command / 3 mm on the reference). The command is the default:
its amplitude is set directly against the DAC's 4.9 mV step and the creep's speed margin,
whatever the gain, whereas a reference excitation reaches the valve scaled by ``Kp``.

The record starts in the loop's steady state at the creep (the plant at the steady state of
the command that gives the creep rate, the reference ahead by the loop's tracking error) and
after one run-in period of the multisine; the recorded periods are centred on the operating
stroke. The stand's noise and quantisation are those of
:class:`~tlw.plant.measurement.MeasurementChain` with the same noise streams, so the loop fed
back exactly the stroke the record holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
import pandas as pd
from scipy.optimize import brentq

from .errors import ParameterError
from .experiments import stand_data_from_result
from .integrate import STATUS_OK, make_stepper
from .layout import pack
from .linearise import linearise
from .measurement import ENCODER_STREAM, noise_stream
from .operating import steady_state
from .params import PlantParams
from .signals import multisine
from .simulate import DEFAULT_RTOL, SimulationResult
from .standdata import StandData

__all__ = ["HeldSettings", "held_experiment", "loop_gain", "excitation_warning", "EXCITATION_POINTS",
           "MIN_SPEED_FRACTION", "MIN_DAC_STEPS", "SERVO_COMMAND", "REFERENCE"]

#: Where the multisine enters: added to the reference [m] or to the servo command [V].
EXCITATION_POINTS = ("reference", "command")
#: Smallest stroke rate over the record of a creeping experiment, as a fraction of the creep.
MIN_SPEED_FRACTION = 0.25
#: Recorded extra columns: the loop's command before the inverse dead zone and the DAC, and
#: the reference.
#: Smallest multisine peak at the valve, in steps of the command's DAC: at one step the DAC's
#: rounding is of the excitation's own size (measured on a 300 kg retracting record, two-stage
#: tf: the gain 17 % low at 5 mV, +2.9 % at 10 mV, -1.9 % at 20 mV; at 0 kg 5 mV is within 1 %).
MIN_DAC_STEPS = 2.0
SERVO_COMMAND = "servo_command_V"
REFERENCE = "reference_m"
_EXCITATION_COLUMN = {"reference": "excitation_m", "command": "excitation_V"}
_GAIN_MARGIN = 4.0


@dataclass(frozen=True)
class HeldSettings:
    """A closed-loop experiment about a held (or creeping) set point.

    Attributes
    ----------
    excitation_at : "command" (default) or "reference", where the multisine is added
    command_amplitude_V : multisine peak on the command [V] (``excitation_at="command"``)
    reference_amplitude_m : multisine peak on the reference [m] (``excitation_at="reference"``)
    f_min_Hz, f_max_Hz : band of the multisine [Hz], lines at multiples of 1 / period_s; the
        default 0.25-10 Hz covers the hydraulic resonance (4.1-4.8 Hz, 26-30 rad/s, at 0 kg)
    period_s : multisine period [s] (frequency resolution 1 / period_s)
    periods : recorded periods (after one run-in period)
    stroke_m : the operating stroke the record is centred on [m]; default mid-stroke
    kp_V_per_m : the loop's proportional gain [V/m]; default :func:`loop_gain`'s
    creep_rate_m_per_s : rate of the creeping set point [m/s] (sign: direction); 0 holds
        the set point still (stick-slip: see the module docstring)
    """

    excitation_at: str = "command"
    command_amplitude_V: float = 0.005
    reference_amplitude_m: float = 0.003
    f_min_Hz: float = 0.25
    f_max_Hz: float = 10.0
    period_s: float = 4.0
    periods: int = 3
    stroke_m: float | None = None
    kp_V_per_m: float | None = None
    creep_rate_m_per_s: float = 0.012

    def __post_init__(self) -> None:
        if self.excitation_at not in EXCITATION_POINTS:
            raise ParameterError(f"excitation_at: expected one of {list(EXCITATION_POINTS)}, "
                                 f"got {self.excitation_at!r}")
        for name in ("command_amplitude_V", "reference_amplitude_m", "f_min_Hz", "f_max_Hz",
                     "period_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ParameterError(f"{name}: expected a positive number, got {value}")
        if self.f_min_Hz >= self.f_max_Hz:
            raise ParameterError(f"f_min_Hz: expected below f_max_Hz ({self.f_max_Hz}), got {self.f_min_Hz}")
        if int(self.periods) != self.periods or self.periods < 1:
            raise ParameterError(f"periods: expected an integer >= 1, got {self.periods}")
        if self.kp_V_per_m is not None and not (np.isfinite(self.kp_V_per_m) and self.kp_V_per_m > 0):
            raise ParameterError(f"kp_V_per_m: expected a positive gain, got {self.kp_V_per_m}")
        if not np.isfinite(self.creep_rate_m_per_s) or abs(self.creep_rate_m_per_s) > 0.1:
            raise ParameterError(f"creep_rate_m_per_s: expected a rate within +-0.1 m/s, got "
                                 f"{self.creep_rate_m_per_s}")

    @property
    def amplitude(self) -> float:
        """The multisine's peak in the unit of where it enters ([V] or [m])."""
        return self.command_amplitude_V if self.excitation_at == "command" else self.reference_amplitude_m


def _centred_servo(params: PlantParams, stroke_m: float) -> tuple[float, float, float]:
    """(wn [rad/s], zeta, Kv [m/s per V]) of the friction-free linearisation at the centred
    valve, dead zone compensated (what the loop's gain is designed on)."""
    lin = linearise(params.replace("cylinder", coulomb_friction_N=0.0), stroke_m, 0.0,
                    dead_zone="compensated")
    sys = control.ss(lin.ss.A, lin.ss.B, lin.ss.C[:1], lin.ss.D[:1])
    pair = [p for p in sys.poles() if p.imag > 1e-9][0]
    wn, zeta = abs(pair), -pair.real / abs(pair)
    w = 0.1 * wn
    r = 0.1
    kv = w * abs(complex(np.squeeze(sys(1j * w)))) * abs(complex(1 - r * r, 2 * zeta * r))
    return float(wn), float(zeta), float(kv)


def loop_gain(params: PlantParams, stroke_m: float | None = None) -> dict:
    """The loop's gain by the module docstring's rule (gain margin 4 on the linearisation at
    the centred valve at ``stroke_m`` [m], default mid-stroke), with the figures behind it:
    ``kp_V_per_m``, ``crossover_rad_per_s``, ``gain_margin``, the plant's ``resonance_rad_per_s``,
    ``damping``, ``velocity_gain_m_per_s_per_V`` and the loop's closed-loop poles [rad/s].

    Parameters
    ----------
    params : PlantParams
        The plant whose centred-valve linearisation sets the gain.
    stroke_m : float or None, optional
        The operating stroke [m]; default mid-stroke.
    """
    g = params.geometry
    stroke = g.mid_stroke_m if stroke_m is None else float(stroke_m)
    wn, zeta, kv = _centred_servo(params, stroke)
    kp = 2 * zeta * wn / (_GAIN_MARGIN * kv)
    return _loop_figures(params, stroke, kp) | {"rule": "Kp = 2 zeta wn / (4 Kv): gain margin 4 (12 dB)"}


def _loop_figures(params: PlantParams, stroke: float, kp: float) -> dict:
    wn, zeta, kv = _centred_servo(params, stroke)
    lin = linearise(params.replace("cylinder", coulomb_friction_N=0.0), stroke, 0.0,
                    dead_zone="compensated")
    g = control.ss(lin.ss.A, lin.ss.B, lin.ss.C[:1], lin.ss.D[:1])
    poles = control.poles(control.feedback(kp * g, 1))
    return {"kp_V_per_m": float(kp), "crossover_rad_per_s": float(kp * kv),
            "gain_margin": float(2 * zeta * wn / (kp * kv)), "resonance_rad_per_s": wn,
            "damping": zeta, "velocity_gain_m_per_s_per_V": kv,
            "closed_loop_poles_rad_per_s": [[float(p.real), float(p.imag)] for p in
                                            sorted(poles, key=abs) if p.imag >= 0],
            "stable_on_linearisation": bool(np.all(poles.real < 0))}


def _decimals(quantum: float) -> int:
    """The decimals the measurement chain rounds a multiple of ``quantum`` to (its short
    decimal form; 15 if it has none)."""
    for d in range(16):
        scaled = quantum * 10.0 ** d
        if abs(scaled - round(scaled)) <= 1e-9 * scaled:
            return d
    return 15


def _creep_command(params: PlantParams, stroke: float, rate: float) -> float:
    """The valve command [V] whose steady stroke rate at ``stroke`` is ``rate`` [m/s]."""
    dz = params.valve.dead_zone_V
    if rate == 0.0:
        return 0.0
    sign = np.sign(rate)

    def excess(u):
        return steady_state(params, stroke, u).stroke_rate_m_per_s - rate
    hi = sign * (dz + 1.0)
    if np.sign(excess(hi)) != sign:
        raise ParameterError(f"creep_rate_m_per_s: {rate} m/s needs more than 1 V beyond the dead zone")
    return float(brentq(excess, sign * (dz + 1e-6), hi, xtol=1e-9))


def excitation_warning(small_signal, command_quantum_V: float) -> str | None:
    """A one-line warning when a held record's multisine reaches the valve with a peak under
    :data:`MIN_DAC_STEPS` steps of the DAC (``small_signal``: the record's
    ``metadata["small_signal"]``; ``command_quantum_V``: the DAC's step [V]); else None."""
    exc, loop = small_signal["excitation"], small_signal["loop"]
    peak_V = exc["amplitude_V"] if exc["at"] == "command" else loop["kp_V_per_m"] * exc["amplitude_m"]
    steps = peak_V / command_quantum_V
    if steps >= MIN_DAC_STEPS:
        return None
    return (f"the multisine reaches the valve with a {peak_V * 1e3:.3g} mV peak, {steps:.1f} steps of the "
            f"{command_quantum_V * 1e3:.3g} mV DAC: its rounding is of the excitation's size and can bias "
            f"the gain; confirm the gain on a record at {MIN_DAC_STEPS:g} steps or more (a faster creep "
            f"leaves room for a larger multisine)")


def held_experiment(params: PlantParams, settings: HeldSettings = HeldSettings(), *,
                    seed: int = 0, noise: bool = True) -> StandData:
    """Simulate the closed-loop experiment of ``settings`` on the nonlinear plant ``params``
    (see the module docstring); ``seed`` seeds the multisine and the noise, ``noise=False``
    records (and feeds back) the noise-free, unquantised stroke.

    The stand record (time from 0 at the first recorded period) has the standard channels
    (``command_V`` is what the valve got, after the inverse dead zone and the DAC), the
    servo command before them (``servo_command_V``), the reference (``reference_m``) and the
    multisine (``excitation_m`` or ``excitation_V``); ``metadata["small_signal"]`` states
    the kind ("held"), the loop, the operating point and the excitation. Raises
    :class:`ParameterError` if the stroke would leave its range or, creeping, the stroke
    rate falls below ``MIN_SPEED_FRACTION`` of the creep.
    """
    g, valve, stand = params.geometry, params.valve, params.stand
    stroke = g.mid_stroke_m if settings.stroke_m is None else float(settings.stroke_m)
    loop = (loop_gain(params, stroke) if settings.kp_V_per_m is None
            else _loop_figures(params, stroke, settings.kp_V_per_m) | {"rule": "given"})
    kp = loop["kp_V_per_m"]
    rate_hz = stand.sample_rate_Hz
    dt = 1.0 / rate_hz
    total_s = (int(settings.periods) + 1) * settings.period_s
    creep = float(settings.creep_rate_m_per_s)
    start = stroke - creep * (settings.period_s + 0.5 * settings.periods * settings.period_s)
    margin_m = 0.02
    lo, hi = sorted((start, start + creep * total_s))
    if lo < g.stroke_min_m + margin_m or hi > g.stroke_max_m - margin_m:
        raise ParameterError(
            f"held experiment: creeping at {creep * 1e3:.1f} mm/s the set point would run over "
            f"{lo:.3f}..{hi:.3f} m, outside {g.stroke_min_m + margin_m:.3f}..{g.stroke_max_m - margin_m:.3f} m; "
            f"use fewer periods, a shorter period or a slower creep")
    exc = multisine(total_s, rate_hz, settings.amplitude, settings.f_min_Hz, settings.f_max_Hz,
                    grid="linear", period_s=settings.period_s, seed=seed)
    n = exc.command_V.size
    dz, u_max, q_dac = valve.dead_zone_V, valve.command_max_V, stand.command_quantum_V
    u_bias = _creep_command(params, start, creep)
    v_bias = u_bias - np.sign(u_bias) * dz if creep else 0.0
    op0 = steady_state(params, start, u_bias)
    lead_m = v_bias / kp                 # the P loop's tracking error at the creep
    at_command = settings.excitation_at == "command"
    ref = start + lead_m + creep * dt * np.arange(n) + (0.0 if at_command else exc.command_V)
    excitation_v = exc.command_V if at_command else np.zeros(n)
    # The loop measures what the stand records: the encoder's noise stream and quantum.
    enc = noise_stream(seed, ENCODER_STREAM, n, stand.position_noise_m if noise else 0.0)
    q_pos = stand.position_quantum_m
    # The chain's and the DAC's rounding per sample (quantise, quantise_command on arrays are
    # 10x slower than the plant's step); the test checks the record against the loop's law.
    pos_decimals, dac_decimals = _decimals(q_pos), _decimals(q_dac)
    k_dac = float(np.floor(u_max / q_dac * (1 + 1e-12)))
    step = make_stepper()
    pv = pack(params)
    y = op0.state()
    states = np.empty((n, y.size))
    servo = np.empty(n)
    command = np.empty(n)
    for k in range(n):
        states[k] = y
        measured = y[0] + enc[k]
        if noise:
            measured = np.round(q_pos * np.rint(measured / q_pos), pos_decimals)
        v = kp * (ref[k] - measured) + excitation_v[k]
        servo[k] = v
        u = v + dz * np.sign(v)
        command[k] = np.round(q_dac * min(max(np.rint(u / q_dac), -k_dac), k_dac), dac_decimals)
        y, status = step(y, command[k], dt, pv, DEFAULT_RTOL)
        if status != STATUS_OK or not np.all(np.isfinite(y)):
            raise ParameterError(f"held experiment: the plant's integration failed at sample {k}")
    result = SimulationResult(np.arange(n) * dt, command, states, params,
                              {"sample_rate_Hz": rate_hz, "rtol": DEFAULT_RTOL, "method": "bs23"})
    data = stand_data_from_result(result, seed=seed, noise=noise)
    n_run_in = int(round(settings.period_s * rate_hz))
    rates = states[n_run_in:, 1]
    stuck = float(np.mean(np.abs(rates) < 1e-3))
    if creep:
        slowest = float(np.min(np.sign(creep) * rates))
        if slowest < MIN_SPEED_FRACTION * abs(creep):
            raise ParameterError(
                f"held experiment: the stroke rate falls to {slowest * 1e3:.2f} mm/s against the "
                f"creep's {abs(creep) * 1e3:.1f} mm/s (at least {MIN_SPEED_FRACTION:g} of it keeps "
                f"the friction a constant force); use a smaller amplitude or a faster creep")
    stroke_rec = states[n_run_in:, 0]
    if stroke_rec.min() < g.stroke_min_m + 0.005 or stroke_rec.max() > g.stroke_max_m - 0.005:
        raise ParameterError(f"held experiment: the stroke reaches {stroke_rec.min():.4f}..{stroke_rec.max():.4f} m, "
                             f"within 5 mm of an end stop; use a smaller amplitude")
    frame = data.frame.iloc[n_run_in:].reset_index(drop=True).copy()
    frame["time_s"] = np.arange(len(frame)) / rate_hz
    frame[SERVO_COMMAND] = servo[n_run_in:]
    frame[REFERENCE] = ref[n_run_in:]
    column = _EXCITATION_COLUMN[settings.excitation_at]
    frame[column] = exc.command_V[n_run_in:]
    op_mid = steady_state(params, stroke, u_bias)
    meta = dict(data.metadata)
    meta["signal"] = "multisine"             # the excitation (the loop is in small_signal)
    meta["signal_settings"] = exc.settings
    meta["small_signal"] = {
        "kind": "held",
        "operating_point": {"stroke_m": stroke, "command_bias_V": float(u_bias),
                            "stroke_rate_m_per_s": float(op_mid.stroke_rate_m_per_s),
                            "pressure_1_Pa": float(op_mid.pressure_1_Pa),
                            "pressure_2_Pa": float(op_mid.pressure_2_Pa),
                            "payload_kg": float(params.load.payload_kg),
                            "direction": int(np.sign(creep)), "dead_zone_V": float(dz)},
        "loop": {**loop, "law": "v = Kp (r - y) [+ excitation_V]; u = v + dead_zone_V sign(v), "
                                "then the DAC", "servo_command_column": SERVO_COMMAND,
                 "reference_column": REFERENCE, "creep_rate_m_per_s": creep,
                 "tracking_lead_m": float(lead_m)},
        "excitation": {"at": settings.excitation_at, "column": column,
                       f"amplitude_{'V' if at_command else 'm'}": float(settings.amplitude),
                       "unit": "V" if at_command else "m", "f_min_Hz": settings.f_min_Hz,
                       "f_max_Hz": settings.f_max_Hz, "period_s": settings.period_s,
                       "periods": int(settings.periods), "lines": int(exc.frequencies_Hz.size),
                       "run_in_s": settings.period_s},
        "stuck_fraction": stuck,
    }
    return StandData.from_frame(pd.DataFrame(frame), meta)

"""What a closed-loop run is: the scenario it runs, the result it returns, and the rule that
ends a run once the stroke has come to rest. The runners (:mod:`tlw.design.runner`, Python,
and :mod:`tlw.design.fastloop`, compiled) share them, so both paths record the same run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from tlw.design.base import MEASURED, DesignError
from tlw.design.metrics import StepMetrics, step_metrics
from tlw.design.stepplots import plot_closed_loop
from tlw.plant.layout import STATE_NAMES
from tlw.plant.frozen_mapping import FrozenMapping
from tlw.plant.measurement import ENCODER_STREAM, noise_stream
from tlw.plant.operating import steady_state
from tlw.plant.params import PlantParams
from tlw.plant.standdata import StandData

__all__ = ["Scenario", "ClosedLoopResult", "SettleRule", "SETTLE_RULE", "stop_reason",
           "sustained_oscillation", "RunSetup", "run_setup",
           "first_index", "readonly"]

def readonly(a) -> np.ndarray:
    """A read-only copy of ``a`` as an array."""
    a = np.array(a)
    a.setflags(write=False)
    return a


def first_index(t_s: float, dt: float) -> int:
    """Index of the first sample at or after ``t_s`` [s] on a grid of sample time ``dt`` [s]."""
    return max(int(math.ceil(t_s / dt - 1e-9)), 0)


@dataclass(frozen=True, eq=False)
class Scenario:
    """What one closed-loop run does. SI units; all fields are validated on construction.

    Attributes
    ----------
    duration_s : float
        Length of the run [s]; ``round(duration_s / dt)`` samples.
    step_m : float
        Reference step from the initial stroke [m].
    step_time_s : float
        Time of the reference step [s].
    reference_m : ndarray (n,) or None
        An explicit reference [m] (absolute stroke) instead of the step; its length must be
        the number of samples.
    initial_stroke_m : float or None
        Starting stroke [m]; None: the parameters' mid-stroke.
    force_step_N, force_step_time_s : float
        External rod force step [N] (added to ``load.external_force_N``) and its time [s].
    noise : bool
        Measurement noise on/off (the stand's sigmas).
    seed : int
        Seed (>= 0) of the measurement noise.
    quantise : bool
        Round the measured channels to the encoder's and ADC's resolution.
    command_dac : bool
        Round the applied command to the DAC's step (``stand.command_quantum_V``).
    until_settled : bool
        Run on past ``duration_s`` until the stroke has come to rest at the reference (the
        runner's stopping rule, :data:`SETTLE_RULE`), at most ``max_duration_s``; the run also
        stops early at an end stop or once the error exceeds three steps (the verdict is then
        certain). A step reference only.
    max_duration_s : float or None
        The longest run with ``until_settled`` [s] (default 40 s).
    """

    duration_s: float = 5.0
    step_m: float = 0.1
    step_time_s: float = 0.1
    reference_m: np.ndarray | None = None
    initial_stroke_m: float | None = None
    force_step_N: float = 0.0
    force_step_time_s: float = 0.0
    noise: bool = True
    seed: int = 0
    quantise: bool = True
    command_dac: bool = False
    until_settled: bool = False
    max_duration_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("duration_s", "step_m", "step_time_s", "force_step_N", "force_step_time_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not np.isfinite(v):
                raise DesignError(f"Scenario.{name}: expected a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not self.duration_s > 0:
            raise DesignError(f"Scenario.duration_s: expected a positive duration, got {self.duration_s}")
        for name in ("step_time_s", "force_step_time_s"):
            if not 0.0 <= getattr(self, name) <= self.duration_s:
                raise DesignError(f"Scenario.{name}: expected a time in [0, {self.duration_s}] s, "
                                  f"got {getattr(self, name)}")
        if self.initial_stroke_m is not None:
            if not np.isfinite(self.initial_stroke_m):
                raise DesignError(f"Scenario.initial_stroke_m: expected a finite stroke, got "
                                  f"{self.initial_stroke_m!r}")
            object.__setattr__(self, "initial_stroke_m", float(self.initial_stroke_m))
        if self.reference_m is not None:
            r = np.asarray(self.reference_m, dtype=float)
            if r.ndim != 1 or r.size < 2 or not np.all(np.isfinite(r)):
                raise DesignError(f"Scenario.reference_m: expected a finite 1-D array of >= 2 "
                                  f"samples, got shape {r.shape}")
            object.__setattr__(self, "reference_m", readonly(r))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise DesignError(f"Scenario.seed: expected a non-negative integer, got {self.seed!r}")
        if self.max_duration_s is not None:
            v = self.max_duration_s
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not np.isfinite(v) \
                    or v < self.duration_s:
                raise DesignError(f"Scenario.max_duration_s: expected a time >= duration_s "
                                  f"({self.duration_s} s), got {v!r}")
            object.__setattr__(self, "max_duration_s", float(v))
        if self.until_settled is True and self.reference_m is not None:
            raise DesignError("Scenario.until_settled: expected a step reference, got an explicit "
                              "reference_m")
        for name in ("noise", "quantise", "command_dac", "until_settled"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise DesignError(f"Scenario.{name}: expected True or False, got {getattr(self, name)!r}")

    @property
    def longest_s(self) -> float:
        """The longest the run can last [s]."""
        if not self.until_settled:
            return self.duration_s
        return self.max_duration_s if self.max_duration_s is not None else max(40.0, self.duration_s)

    def n_samples(self, sample_time_s: float) -> int:
        """Number of samples of the longest run at ``sample_time_s`` [s]."""
        if self.reference_m is not None:
            return int(self.reference_m.size)
        return max(int(round(self.longest_s / sample_time_s)), 2)

    def reference(self, sample_time_s: float, initial_stroke_m: float) -> np.ndarray:
        """The reference [m], shape (n,), on the sample grid (``sample_time_s`` [s]) of the
        longest run, the step taken from ``initial_stroke_m`` [m]."""
        if self.reference_m is not None:
            want = int(round(self.duration_s / sample_time_s))
            if abs(self.reference_m.size - want) > 1:
                raise DesignError(f"Scenario.reference_m: expected {want} samples "
                                  f"(duration_s / dt), got {self.reference_m.size}")
            return np.array(self.reference_m)
        n = self.n_samples(sample_time_s)
        r = np.full(n, float(initial_stroke_m))
        r[first_index(self.step_time_s, sample_time_s):] += self.step_m
        return r

    def settings(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "reference_m"}
        out["reference"] = "array" if self.reference_m is not None else "step"
        return out


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """One closed-loop run, time-first, SI units; arrays are read-only.

    Attributes
    ----------
    time_s : (n,) sample instants [s]
    reference_m : (n,) reference [m]
    stroke_m : (n,) true stroke [m]
    measured : (n, 3) what the controller received, in the order of ``MEASURED``
        (stroke [m], pressure_1 [Pa], pressure_2 [Pa])
    command_V : (n,) applied command [V], held from each instant to the next
    states : (n, 6) nonlinear plant states (see :mod:`tlw.plant.layout`); for the linear plant
        (n, nx), the linear model's state deviations; for an FMU (n, 4), its stroke, stroke
        rate and pressures
    saturated : (n,) bool, the command at the limit
    settings : read-only mapping: plant, sample time, scenario, controller's ``describe()``,
        run time ``elapsed_s`` and ``controller_s`` (time spent in ``controller.step``) [s]
    """

    time_s: np.ndarray
    reference_m: np.ndarray
    stroke_m: np.ndarray
    measured: np.ndarray
    command_V: np.ndarray
    states: np.ndarray
    saturated: np.ndarray
    settings: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != "settings":
                object.__setattr__(self, f.name, readonly(getattr(self, f.name)))
        object.__setattr__(self, "settings", FrozenMapping(dict(self.settings)))

    def __reduce__(self):          # mappingproxy does not pickle; rebuild from plain values
        return (ClosedLoopResult, (self.time_s, self.reference_m, self.stroke_m, self.measured,
                                   self.command_V, self.states, self.saturated,
                                   dict(self.settings)))

    @property
    def pressures_Pa(self) -> np.ndarray:
        """(n, 2) chamber pressures [Pa]: true for the nonlinear plant and an FMU's outputs
        (the holding pressures for an FMU without them), measured for the linear."""
        if self.settings.get("plant") in ("nonlinear", "fmu"):
            return self.states[:, 2:4]
        return self.measured[:, 1:3]

    def step_metrics(self, **kwargs) -> StepMetrics:
        """:func:`tlw.design.metrics.step_metrics` of the true stroke against the reference."""
        kwargs.setdefault("step_time_s", self.settings.get("step_time_s", 0.0))
        kwargs.setdefault("command_limit_V", self.settings.get("command_limit_V"))
        return step_metrics(self.time_s, self.stroke_m, self.reference_m, self.command_V, **kwargs)

    def to_pandas(self) -> pd.DataFrame:
        """One row per sample: time, reference, true stroke, measured channels, command,
        saturation flag and (nonlinear plant) the states."""
        cols = {"time_s": self.time_s, "reference_m": self.reference_m, "stroke_m": self.stroke_m}
        for i, name in enumerate(MEASURED):
            cols["measured_" + name] = self.measured[:, i]
        cols["command_V"] = self.command_V
        cols["saturated"] = self.saturated
        if self.settings.get("plant") == "fmu":
            names = STATE_NAMES[:4]           # the FMU's outputs: stroke, rate, pressures
        elif self.states.shape[1] == len(STATE_NAMES) and self.settings.get("plant") == "nonlinear":
            names = STATE_NAMES
        else:
            names = tuple(f"x{i}" for i in range(self.states.shape[1]))
        for i, name in enumerate(names):
            cols["state_" + name] = self.states[:, i]
        frame = pd.DataFrame(cols)
        frame.attrs.update({k: v for k, v in self.settings.items() if not isinstance(v, dict)})
        return frame

    def to_stand_data(self) -> StandData:
        """The run as a stand-data record (data/README.md): what the stand would have
        recorded (``command_V``, measured ``stroke_m``, ``pressure_1_Pa``, ``pressure_2_Pa``)
        plus ``reference_m`` and the simulation's ``true_stroke_m``, so that every figure of
        the run can be recomputed from the file."""
        frame = pd.DataFrame({"time_s": self.time_s, "command_V": self.command_V,
                              "pressure_1_Pa": self.measured[:, 1],
                              "pressure_2_Pa": self.measured[:, 2],
                              "stroke_m": self.measured[:, 0], "reference_m": self.reference_m,
                              "true_stroke_m": self.stroke_m})
        st = self.settings
        meta = {"created_by": "tlw closed-loop runner", "plant": st.get("plant"),
                "controller": st.get("controller", {}).get("controller"),
                "step_time_s": st.get("step_time_s"), "seed": st.get("seed"),
                "noise": st.get("noise"), "command_limit_V": st.get("command_limit_V"),
                "stroke_range_m": list(st["stroke_range_m"]) if st.get("stroke_range_m") else None,
                "stopped": st.get("stopped")}
        return StandData.from_frame(frame, {k: v for k, v in meta.items() if v is not None})

    def plot(self, label: str | None = None) -> Figure:
        """Position against reference, command and pressures (see :func:`plot_closed_loop`), the
        run named ``label`` in the legend."""
        return plot_closed_loop([self], [label] if label is not None else None)


@dataclass(frozen=True)
class SettleRule:
    """When a run with ``Scenario.until_settled`` stops: every ``check_every_s`` the last
    ``hold_s`` of the true stroke is examined; the run is at rest when the stroke stays within
    the band (``settling_band`` = 2 % of the step, at least ``band_floor_m``) about the
    reference, its peak-to-peak there is at most ``limit_cycle_pp_m`` and the means of the two
    halves of the window differ by at most ``drift_m`` (a slow integral transient is still
    drifting; at 0.05 um per half second an exponential tail is within about one encoder count
    of its end for time constants up to 5 s). It also stops once the outcome is certain: an end
    stop, an error beyond ``diverged_factor`` steps, a sustained oscillation
    (``cycle_windows_holds``, ``sustained_ratio``) or a stroke stuck outside the band
    (``stuck_holds``)."""

    check_every_s: float = 0.25
    hold_s: float = 1.0
    settling_band: float = 0.02
    band_floor_m: float = 1e-6
    limit_cycle_pp_m: float = 10e-6
    drift_m: float = 0.05e-6
    diverged_factor: float = 3.0
    #: Windows, in holds, over which a limit cycle is certain: at least 8 crossings of the
    #: window's mean (4 periods), both halves swinging above ``limit_cycle_pp_m`` and the
    #: second half's swing at least ``sustained_ratio`` of the first's (a decaying ringing
    #: goes on to rest; a limit cycle does not decay).
    cycle_windows_holds: tuple[int, ...] = (8, 16)
    sustained_ratio: float = 0.9
    #: Holds at rest (peak-to-peak at most 2 band floors) outside the band after which the
    #: stroke is stuck (friction holds it; nothing in the loop moves it).
    stuck_holds: int = 5


#: The stopping rule of runs that last until settled.
SETTLE_RULE = SettleRule()


def stop_reason(stroke: np.ndarray, k: int, target: float, step: float, rule: SettleRule,
                 s_range: tuple[float, float], n_hold: int) -> str | None:
    """Why a run that lasts until settled can stop at sample k, or None.

    ``stroke`` is the true stroke so far [m], ``target`` the reference [m], ``step`` the
    reference step [m], ``rule`` the :class:`SettleRule`, ``s_range`` the stroke range [m] and
    ``n_hold`` the samples of one hold window."""
    y = stroke[k]
    if not math.isfinite(y):
        return "diverged"
    if y <= s_range[0] or y >= s_range[1]:
        return "end stop"
    if abs(target - y) > rule.diverged_factor * max(abs(step), 1e-3):
        return "diverged"
    if k + 1 < n_hold:
        return None
    band = max(rule.settling_band * abs(step), rule.band_floor_m)
    n_stuck = rule.stuck_holds * n_hold
    if k + 1 >= n_stuck:
        w = stroke[k + 1 - n_stuck:k + 1]
        if np.ptp(w) <= 2.0 * rule.band_floor_m and np.min(np.abs(w - target)) > band:
            return "stuck"
    for holds in rule.cycle_windows_holds:
        n_w = holds * n_hold
        if k + 1 >= n_w and sustained_oscillation(stroke[k + 1 - n_w:k + 1],
                                                  rule.limit_cycle_pp_m, rule.sustained_ratio):
            return "limit cycle"
    w = stroke[k + 1 - n_hold:k + 1]
    if np.max(np.abs(w - target)) > band or np.max(w) - np.min(w) > rule.limit_cycle_pp_m:
        return None
    half = n_hold // 2
    if abs(float(np.mean(w[half:]) - np.mean(w[:half]))) > rule.drift_m:
        return None
    return "settled"


def sustained_oscillation(y: np.ndarray, pp_m: float, ratio: float, crossings: int = 8) -> bool:
    """y swings about its mean at least ``crossings`` times, both halves by more than
    ``pp_m`` peak-to-peak, the second at least ``ratio`` of the first (not decaying)."""
    d = y - np.mean(y)
    sgn = np.sign(d)
    sgn = sgn[sgn != 0]
    if np.count_nonzero(sgn[1:] != sgn[:-1]) < crossings:
        return False
    half = y.size // 2
    first, second = float(np.ptp(y[:half])), float(np.ptp(y[half:]))
    return first > pp_m and second > pp_m and second >= ratio * first


@dataclass(frozen=True, eq=False)
class RunSetup:
    """What both runners derive from a scenario before the first sample: the sample time
    ``dt`` [s], starting stroke ``s0`` [m], reference ``r`` (n,) [m], the holding steady state
    ``op``, the measurement chain's noise streams (n,) and quanta, and the command's limit,
    saturation level and DAC step (0: off) with its largest count.

    Attributes
    ----------
    dt, s0, r, op
        Sample time [s], starting stroke [m], reference (n,) [m], holding steady state.
    noise_position_m, noise_pressure_1_Pa, noise_pressure_2_Pa : ndarray
        The noise streams (n,) of the encoder [m] and the two pressure channels [Pa].
    position_quantum_m, pressure_quantum_Pa : float
        Resolution of the measured stroke [m] and pressures [Pa] (0: not quantised).
    command_max_V, saturation_level_V : float
        The valve's command limit and the level at which the command counts as saturated [V].
    dac_quantum_V : float
        DAC step of the applied command [V] (0: off).
    dac_counts : int
        The largest DAC count within the command limit.
    """

    dt: float
    s0: float
    r: np.ndarray
    op: Any
    noise_position_m: np.ndarray
    noise_pressure_1_Pa: np.ndarray
    noise_pressure_2_Pa: np.ndarray
    position_quantum_m: float
    pressure_quantum_Pa: float
    command_max_V: float
    saturation_level_V: float
    dac_quantum_V: float
    dac_counts: int

    @property
    def n(self) -> int:
        return int(self.r.size)


def run_setup(controller, params: PlantParams, scenario: Scenario) -> RunSetup:
    """The :class:`RunSetup` of a run of ``controller`` on the plant ``params`` through
    ``scenario``: the one place the runners' inputs are derived."""
    dt = controller.sample_time_s
    s0 = params.geometry.mid_stroke_m if scenario.initial_stroke_m is None else scenario.initial_stroke_m
    r = np.ascontiguousarray(scenario.reference(dt, s0), dtype=float)
    n = r.size
    st = params.stand
    seed, on = int(scenario.seed), bool(scenario.noise)
    u_max = float(params.valve.command_max_V)
    q_dac = st.command_quantum_V if scenario.command_dac else 0.0
    return RunSetup(
        dt, s0, r, steady_state(params, s0, 0.0),
        noise_stream(seed, ENCODER_STREAM, n, st.position_noise_m if on else 0.0),
        noise_stream(seed, "pressure_1_Pa", n, st.pressure_noise_Pa if on else 0.0),
        noise_stream(seed, "pressure_2_Pa", n, st.pressure_noise_Pa if on else 0.0),
        st.position_quantum_m if scenario.quantise else 0.0,
        st.pressure_quantum_Pa if scenario.quantise else 0.0,
        u_max, min(u_max, controller.command_limit_V) * (1.0 - 1e-9), q_dac,
        math.floor(u_max / q_dac * (1 + 1e-12)) if q_dac else 0)

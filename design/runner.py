"""The closed-loop runner: a controller, the stand's measurement chain and the plant, per sample.

At each sample ``k`` (``t_k = k dt``, ``dt`` the controller's sample time) the runner

1. measures: stroke and chamber pressures of the true state through the stand's chain
   (Gaussian noise of :class:`~tlw.plant.params.Stand`, then the encoder's 0.5 um quantum and
   the pressure ADC's resolution), one sample at a time;
2. asks the controller: ``u_k = controller.step(r_k, measurement)``, clipped to
   +-``valve.command_max_V`` (and, with ``Scenario.command_dac``, rounded to the DAC step);
3. advances the plant one sample with ``u_k`` held: the nonlinear plant through
   :func:`tlw.plant.integrate.make_stepper`, or the linear design model
   ``x+ = A x + B u`` (output plus the operating-point stroke).

The noise streams are those of :class:`~tlw.plant.measurement.MeasurementChain` (children of
``np.random.SeedSequence(seed)`` keyed by the channel name), so a noise-on run records exactly
what ``chain.measure`` makes of its true trajectory with the same seed, and a run is
reproducible from its seed. The run starts from the plant's holding steady state at the
initial stroke (valve centred, :func:`tlw.plant.operating.steady_state`).

A disturbance is a step of the external rod force [N] (positive against extension): from the
sample at ``force_step_time_s`` on, the slot ``P_F_EXT`` of the packed parameter vector holds
``load.external_force_N + force_step_N``.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from tlw.design.base import MEASURED, Controller, DesignError
from tlw.design.metrics import StepMetrics, step_metrics
from tlw.design.plant_model import DesignModel
from tlw.design.stepplots import plot_closed_loop
from tlw.plant.integrate import STATUS_OK, make_stepper
from tlw.plant.layout import P_F_EXT, STATE_NAMES, pack
from tlw.plant.operating import steady_state
from tlw.plant.params import PlantParams
from tlw.plant.standdata import StandData

__all__ = ["Scenario", "SettleRule", "SETTLE_RULE", "ClosedLoopResult", "run_closed_loop",
           "plot_closed_loop"]

_PLANTS = ("nonlinear", "linear")


def _readonly(a) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def _mid_stroke(params: PlantParams) -> float:
    return 0.5 * (params.geometry.stroke_min_m + params.geometry.stroke_max_m)


def _first_index(t_s: float, dt: float) -> int:
    """Index of the first sample at or after ``t_s``."""
    return max(int(math.ceil(t_s / dt - 1e-9)), 0)


@dataclass(frozen=True, eq=False)
class Scenario:
    """What one closed-loop run does. SI units; all fields are validated on construction.

    Attributes
    ----------
    duration_s : float
        Length of the run [s]; ``round(duration_s / dt)`` samples.
    step_m : float
        Reference step from the initial stroke [m], at ``step_time_s`` [s].
    reference_m : ndarray (n,) or None
        An explicit reference [m] (absolute stroke) instead of the step; its length must be
        the number of samples.
    initial_stroke_m : float or None
        Starting stroke [m]; None: the parameters' mid-stroke.
    force_step_N, force_step_time_s : float
        External rod force step [N] (added to ``load.external_force_N``) and its time [s].
    noise : bool
        Measurement noise on/off (the stand's sigmas); ``seed`` (>= 0) seeds it.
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
            object.__setattr__(self, "reference_m", _readonly(r))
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
        """The reference [m], shape (n,), on the sample grid of the longest run."""
        if self.reference_m is not None:
            want = int(round(self.duration_s / sample_time_s))
            if abs(self.reference_m.size - want) > 1:
                raise DesignError(f"Scenario.reference_m: expected {want} samples "
                                  f"(duration_s / dt), got {self.reference_m.size}")
            return np.array(self.reference_m)
        n = self.n_samples(sample_time_s)
        r = np.full(n, float(initial_stroke_m))
        r[_first_index(self.step_time_s, sample_time_s):] += self.step_m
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
        (n, nx), the linear model's state deviations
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
                object.__setattr__(self, f.name, _readonly(getattr(self, f.name)))
        object.__setattr__(self, "settings", MappingProxyType(dict(self.settings)))

    @property
    def pressures_Pa(self) -> np.ndarray:
        """(n, 2) chamber pressures [Pa]: true for the nonlinear plant, measured for the linear."""
        if self.settings.get("plant") == "nonlinear":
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
        names = (STATE_NAMES if self.states.shape[1] == len(STATE_NAMES)
                 and self.settings.get("plant") == "nonlinear"
                 else tuple(f"x{i}" for i in range(self.states.shape[1])))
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
        """Position against reference, command and pressures (see :func:`plot_closed_loop`)."""
        return plot_closed_loop([self], [label] if label is not None else None)


def _noise_stream(seed: int, name: str, n: int, sigma: float) -> np.ndarray:
    """sigma * the noise of one channel, drawn as MeasurementChain does (a child of
    SeedSequence(seed) keyed by the CRC-32 of the stream name)."""
    if sigma == 0.0:
        return np.zeros(n)
    key = zlib.crc32(name.encode("utf-8"))
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(key,)))
    return sigma * rng.standard_normal(n)


def _linear_setup(design_model: DesignModel | None, dt: float, s0: float):
    if not isinstance(design_model, DesignModel):
        raise DesignError(f"design_model: expected a DesignModel for plant='linear', got "
                          f"{type(design_model).__name__}")
    if not np.isclose(design_model.sample_time_s, dt, rtol=1e-9):
        raise DesignError(f"design_model: expected the controller's sample time {dt} s, got "
                          f"{design_model.sample_time_s} s (use with_sample_time)")
    sys = design_model.sys_d
    a, b, c, d = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    if b.shape[1] != 1 or c.shape[0] != 1:
        raise DesignError(f"design_model: expected a single-input single-output model, got "
                          f"{b.shape[1]} inputs, {c.shape[0]} outputs")
    if np.any(d != 0.0):
        raise DesignError(f"design_model: expected D = 0 (no direct feedthrough, no algebraic "
                          f"loop), got D = {d.ravel().tolist()}")
    # The initial state: C x0 = s0 - operating stroke, nearest to rest (min |A x0 - x0|; at
    # rest exactly for a model with a pure integrator, s0 on the operating point gives x0 = 0).
    delta = s0 - design_model.operating_stroke_m
    cpinv = np.linalg.pinv(c)
    x0 = (cpinv * delta)[:, 0]
    if delta != 0.0:
        null = np.linalg.svd(c)[2][1:].T                 # basis of {x : C x = 0}
        if null.size:
            z = np.linalg.lstsq((a - np.eye(a.shape[0])) @ null, -(a - np.eye(a.shape[0])) @ x0,
                                rcond=None)[0]
            x0 = x0 + null @ z
    return a, b[:, 0], c[0], x0, design_model.operating_stroke_m


@dataclass(frozen=True)
class SettleRule:
    """When a run with ``Scenario.until_settled`` stops: every ``check_every_s`` the last
    ``hold_s`` of the true stroke is examined; the run is at rest when the stroke stays within
    the band (2 % of the step, at least ``band_floor_m``) about the reference, its
    peak-to-peak there is at most ``limit_cycle_pp_m`` and the means of the two halves of the
    window differ by at most ``drift_m`` (a slow integral transient is still drifting; at
    0.05 um per half second an exponential tail is within about one encoder count of its end
    for time constants up to 5 s)."""

    check_every_s: float = 0.25
    hold_s: float = 1.0
    settling_band: float = 0.02
    band_floor_m: float = 1e-6
    limit_cycle_pp_m: float = 10e-6
    drift_m: float = 0.05e-6
    diverged_factor: float = 3.0


#: The stopping rule of runs that last until settled.
SETTLE_RULE = SettleRule()


def _stop_reason(stroke: np.ndarray, k: int, target: float, step: float, rule: SettleRule,
                 s_range: tuple[float, float], n_hold: int) -> str | None:
    """Why a run that lasts until settled can stop at sample k, or None."""
    y = stroke[k]
    if not math.isfinite(y):
        return "diverged"
    if y <= s_range[0] or y >= s_range[1]:
        return "end stop"
    if abs(target - y) > rule.diverged_factor * max(abs(step), 1e-3):
        return "diverged"
    if k + 1 < n_hold:
        return None
    w = stroke[k + 1 - n_hold:k + 1]
    band = max(rule.settling_band * abs(step), rule.band_floor_m)
    if np.max(np.abs(w - target)) > band or np.max(w) - np.min(w) > rule.limit_cycle_pp_m:
        return None
    half = n_hold // 2
    if abs(float(np.mean(w[half:]) - np.mean(w[:half]))) > rule.drift_m:
        return None
    return "settled"


def run_closed_loop(controller: Controller, params: PlantParams, scenario: Scenario, *,
                    plant: str = "nonlinear", design_model: DesignModel | None = None,
                    rtol: float = 1e-7, reset: bool = True) -> ClosedLoopResult:
    """Run ``controller`` in closed loop on the plant (see the module docstring).

    Parameters
    ----------
    controller : Controller
        Runs at its ``sample_time_s`` [s]; reset first unless ``reset=False``.
    params : PlantParams
        The plant (nonlinear) and the measurement chain, command limit and holding pressures
        (both plants).
    scenario : Scenario
    plant : "nonlinear" or "linear"
        The nonlinear plant, or the design model's ``sys_d`` (needs ``design_model`` at the
        controller's sample time; the measured pressures are then the holding steady state's,
        plus noise; no force disturbance).
    rtol : float
        Relative tolerance of the plant integrator.

    Returns
    -------
    ClosedLoopResult
    """
    if not isinstance(controller, Controller):
        raise DesignError(f"controller: expected a tlw.design.base.Controller, got "
                          f"{type(controller).__name__}")
    if plant not in _PLANTS:
        raise DesignError(f"plant: expected one of {list(_PLANTS)}, got {plant!r}")
    if not (1e-13 <= rtol <= 1e-2):
        raise DesignError(f"rtol: expected a value in [1e-13, 1e-2], got {rtol}")
    dt = controller.sample_time_s
    s0 = _mid_stroke(params) if scenario.initial_stroke_m is None else scenario.initial_stroke_m
    r = scenario.reference(dt, s0)
    n = r.size
    op = steady_state(params, s0, 0.0)
    st = params.stand
    seed, on = int(scenario.seed), bool(scenario.noise)
    n_pos = _noise_stream(seed, "position encoder", n, st.position_noise_m if on else 0.0)
    n_p1 = _noise_stream(seed, "pressure_1_Pa", n, st.pressure_noise_Pa if on else 0.0)
    n_p2 = _noise_stream(seed, "pressure_2_Pa", n, st.pressure_noise_Pa if on else 0.0)
    q_pos = st.position_quantum_m if scenario.quantise else 0.0
    q_p = st.pressure_quantum_Pa if scenario.quantise else 0.0
    u_max = float(params.valve.command_max_V)
    sat_level = min(u_max, controller.command_limit_V) * (1.0 - 1e-9)
    q_dac = st.command_quantum_V if scenario.command_dac else 0.0
    k_dac = math.floor(u_max / q_dac * (1 + 1e-12)) if q_dac else 0

    if plant == "nonlinear":
        stepper = make_stepper()
        pv = pack(params)
        pv_after = pv.copy()
        pv_after[P_F_EXT] += scenario.force_step_N
        k_force = _first_index(scenario.force_step_time_s, dt) if scenario.force_step_N else n
        y = op.state()
        states = np.empty((n, y.size))
    else:
        if scenario.force_step_N != 0.0:
            raise DesignError(f"force_step_N: the linear model has no force input; expected 0 "
                              f"for plant='linear', got {scenario.force_step_N} N")
        a, b, c, x, s_op = _linear_setup(design_model, dt, s0)
        states = np.empty((n, x.size))
        p1_op, p2_op = op.pressure_1_Pa, op.pressure_2_Pa

    measured = np.empty((n, 3))
    stroke = np.empty(n)
    command = np.empty(n)
    saturated = np.zeros(n, dtype=bool)
    if reset:
        controller.reset()
    watch = bool(scenario.until_settled)
    k_step = _first_index(scenario.step_time_s, dt)
    step = float(r[-1] - r[max(k_step - 1, 0)])
    rule = SETTLE_RULE
    k_min = max(_first_index(scenario.duration_s, dt), k_step + 1)
    check_every = max(int(round(rule.check_every_s / dt)), 1)
    n_hold = max(int(round(rule.hold_s / dt)), 4)
    s_range = (params.geometry.stroke_min_m, params.geometry.stroke_max_m)
    stop_reason = failure = None
    k = 0
    clock = time.perf_counter
    t_ctl = 0.0
    t_start = clock()
    for k in range(n):
        if plant == "nonlinear":
            states[k] = y
            s, p1, p2 = y[0], y[2], y[3]
        else:
            states[k] = x
            s, p1, p2 = float(c @ x) + s_op, p1_op, p2_op
        stroke[k] = s
        m0, m1, m2 = s + n_pos[k], p1 + n_p1[k], p2 + n_p2[k]
        if q_pos:
            m0 = q_pos * round(m0 / q_pos)
        if q_p:
            m1, m2 = q_p * round(m1 / q_p), q_p * round(m2 / q_p)
        meas = np.array((m0, m1, m2))
        measured[k] = meas
        t0 = clock()
        u = controller.step(r[k], meas)
        t_ctl += clock() - t0
        u = min(max(u, -u_max), u_max)
        if q_dac:
            u = q_dac * min(max(round(u / q_dac), -k_dac), k_dac)
        command[k] = u
        saturated[k] = abs(u) >= sat_level
        if k == n - 1:
            break
        if watch and k >= k_min and (k - k_step) % check_every == 0:
            stop_reason = _stop_reason(stroke, k, r[-1], step, rule, s_range, n_hold)
            if stop_reason:
                break
        if plant == "nonlinear":
            if k == k_force:
                pv = pv_after
            y, status = stepper(y, u, dt, pv, rtol)
            if status != STATUS_OK or not np.all(np.isfinite(y)):
                failure = (f"plant integration failed at sample {k} (t = {k * dt:.6g} s): "
                           f"step size underflow at rtol {rtol}")
                break
        else:
            x = a @ x + b * u
    elapsed = clock() - t_start
    settings = {**scenario.settings(), "initial_stroke_m": s0, "plant": plant,
                "sample_time_s": dt, "rtol": rtol,
                "command_limit_V": min(u_max, controller.command_limit_V),
                "controller": controller.describe(), "elapsed_s": elapsed, "controller_s": t_ctl,
                "stroke_range_m": s_range, "stopped": stop_reason, "plant_failure": failure}
    if k + 1 < n:                      # stopped early: keep what was run
        keep = k + 1
        r, stroke, measured, command = r[:keep], stroke[:keep], measured[:keep], command[:keep]
        states, saturated = states[:keep], saturated[:keep]
        n = keep
    return ClosedLoopResult(np.arange(n) * dt, r, stroke, measured, command, states, saturated,
                            settings)

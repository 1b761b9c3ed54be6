"""Simulation of the nonlinear plant: one run, or a batch of parameter variants in parallel.

What comes out is a :class:`SimulationResult`: time-first arrays of the states, the valve's
flows and the kinematics of the end point D, on the sample grid of the command. It turns into
a stand-data record (:meth:`SimulationResult.to_stand_data`) through the stand's measurement
chain, which is what the identification layer reads.

>>> from tlw.plant import load_params
>>> import numpy as np
>>> p = load_params()
>>> u = np.r_[np.zeros(100), np.full(400, 3.0)]          # a 3 V step after 0.1 s
>>> r = simulate(p, u, initial_stroke_m=1.6)
>>> bool(r.stroke_m[-1] > 1.6), r.stroke_m.shape
(True, (500,))
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pandas as pd

from .errors import ParameterError
from .integrate import METHODS, STATUS_OK, integrate, integrate_batch, kernel_array
from .kinematics import KinematicState, solve_kinematics
from .layout import N_STATES, pack
from .model import OUTPUT_NAMES, along_trajectory
from .operating import OperatingPoint, steady_state
from .params import PlantParams

__all__ = ["SimulationResult", "simulate", "simulate_batch", "DEFAULT_RTOL"]

DEFAULT_RTOL = 1e-7


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class SimulationResult:
    """One simulated run, time-first, SI units. Arrays are read-only.

    Attributes
    ----------
    time_s : (n,) sample instants [s]
    command_V : (n,) valve command held from each instant on [V]
    states : (n, 6) stroke [m], stroke rate [m/s], p1, p2 [Pa gauge], spool opening, its rate
    params, settings : the parameter set and the integrator's settings and statistics

    The derived signals (flows, acceleration, rod force, kinematics of D) are computed on
    first access, so a run costs only its integration unless they are asked for.
    """

    time_s: np.ndarray
    command_V: np.ndarray
    states: np.ndarray
    params: PlantParams
    settings: dict = field(default_factory=dict)

    @cached_property
    def _along(self) -> tuple[np.ndarray, np.ndarray]:
        dys, outs = along_trajectory(kernel_array(self.states), kernel_array(self.command_V),
                                     pack(self.params))
        return _readonly(dys), _readonly(outs)

    @property
    def outputs(self) -> np.ndarray:
        """(n, 7) the algebraic outputs named by ``OUTPUT_NAMES`` of :mod:`tlw.plant.model`."""
        return self._along[1]

    @property
    def stroke_accel_m_per_s2(self) -> np.ndarray:
        """(n,) stroke acceleration [m/s^2]."""
        return self._along[0][:, 1]

    @cached_property
    def rod_force_N(self) -> np.ndarray:
        """(n,) force the rod passes to the link at B: the hydraulic force less the piston's
        friction and inertia [N]."""
        c = self.params.cylinder
        rate = self.states[:, 1]
        hydraulic = c.area_1_m2 * self.states[:, 2] - c.area_2_m2 * self.states[:, 3]
        friction = (c.viscous_friction_N_s_per_m * rate
                    + c.coulomb_friction_N * np.tanh(rate / c.coulomb_velocity_m_per_s))
        return _readonly(hydraulic - friction - c.piston_mass_kg * self.stroke_accel_m_per_s2)

    @cached_property
    def kinematics(self) -> KinematicState:
        """The end point and link angles along the run (eqs 6-22)."""
        g = self.params.geometry
        margin = 0.01 * g.delta_stroke_m   # the end-stop penetration stays far inside this
        stroke = np.clip(self.states[:, 0], g.stroke_min_m - margin, g.stroke_max_m + margin)
        return solve_kinematics(g, stroke, self.states[:, 1], self.stroke_accel_m_per_s2)

    @property
    def stroke_m(self) -> np.ndarray:
        return self.states[:, 0]

    @property
    def stroke_rate_m_per_s(self) -> np.ndarray:
        return self.states[:, 1]

    @property
    def pressure_1_Pa(self) -> np.ndarray:
        return self.states[:, 2]

    @property
    def pressure_2_Pa(self) -> np.ndarray:
        return self.states[:, 3]

    @property
    def supply_pressure_Pa(self) -> np.ndarray:
        return np.full_like(self.time_s, self.params.supply.supply_pressure_Pa)

    def output(self, name: str) -> np.ndarray:
        """One algebraic output by name (see ``OUTPUT_NAMES``)."""
        try:
            return self.outputs[:, OUTPUT_NAMES.index(name)]
        except ValueError:
            raise KeyError(f"unknown output {name!r}; expected one of {list(OUTPUT_NAMES)}") from None

    def truth_channels(self) -> dict[str, np.ndarray]:
        """The stand's channels, noise-free, under their stand-data column names."""
        return {
            "time_s": self.time_s,
            "command_V": self.command_V,
            "supply_pressure_Pa": self.supply_pressure_Pa,
            "pressure_1_Pa": self.pressure_1_Pa,
            "pressure_2_Pa": self.pressure_2_Pa,
            "stroke_m": self.stroke_m,
            "piston_position_m": self.stroke_m - self.params.geometry.stroke_min_m,
            "force_N": self.rod_force_N,
        }

    def to_pandas(self) -> pd.DataFrame:
        """Every signal of the run as columns named with their units."""
        k = self.kinematics
        cols = dict(self.truth_channels())
        cols["stroke_rate_m_per_s"] = self.stroke_rate_m_per_s
        cols["stroke_accel_m_per_s2"] = self.stroke_accel_m_per_s2
        for i, name in enumerate(OUTPUT_NAMES):
            cols[name] = self.outputs[:, i]
        cols.update(x_D_m=k.x_D, y_D_m=k.y_D, r_D_m=k.r_D, v_D_m_per_s=k.v_D,
                    alpha1_rad=k.alpha1, alpha3_rad=k.alpha3, omega3_rad_per_s=k.omega3)
        return pd.DataFrame(cols)


def _command_array(command_V) -> np.ndarray:
    u = np.asarray(getattr(command_V, "command_V", command_V), dtype=float)
    if u.ndim != 1 or u.size < 2:
        raise ParameterError(f"command_V: expected a 1-D array of at least 2 samples, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ParameterError(f"command_V: sample {int(np.argmax(~np.isfinite(u)))} is not finite")
    return u


def _sample_rate(params: PlantParams, command_V, sample_rate_Hz) -> float:
    rate = sample_rate_Hz
    if rate is None:
        settings = getattr(command_V, "settings", None)
        rate = settings.get("sample_rate_Hz") if isinstance(settings, dict) else None
    rate = params.stand.sample_rate_Hz if rate is None else float(rate)
    if not (np.isfinite(rate) and rate > 0):
        raise ParameterError(f"sample_rate_Hz: must be positive, got {rate}")
    return rate


def _initial(params: PlantParams, initial, initial_stroke_m) -> np.ndarray:
    if initial is not None:
        if isinstance(initial, OperatingPoint):
            return initial.state()
        y0 = np.asarray(initial, dtype=float)
        if y0.shape != (N_STATES,):
            raise ParameterError(f"initial: expected {N_STATES} states, got shape {y0.shape}")
        return y0
    g = params.geometry
    s0 = g.mid_stroke_m if initial_stroke_m is None else initial_stroke_m
    return steady_state(params, float(s0), 0.0).state()


def _check_method(method: str, rtol: float) -> None:
    if method not in METHODS:
        raise ParameterError(f"method: expected one of {list(METHODS)}, got {method!r}")
    if not (1e-13 <= rtol <= 1e-2):
        raise ParameterError(f"rtol: expected a value in [1e-13, 1e-2], got {rtol}")


def simulate(params: PlantParams, command_V, *, sample_rate_Hz: float | None = None,
             initial=None, initial_stroke_m: float | None = None, rtol: float = DEFAULT_RTOL,
             method: str = "bs23") -> SimulationResult:
    """Simulate the plant for a sampled valve command held over each sample interval.

    Parameters
    ----------
    params : the parameter set
    command_V : (n,) array [V], or an excitation with ``command_V`` and ``settings``
    sample_rate_Hz : sample rate of the command [Hz]; default the excitation's, else the stand's
    initial : an :class:`OperatingPoint` or a state vector (N_STATES,); default: the holding
        steady state (valve centred) at ``initial_stroke_m``
    initial_stroke_m : stroke of the default initial state [m]; default mid-stroke
    rtol : relative tolerance of the integrator (absolute: rtol times each state's scale)
    method : "bs23" (default) or "dp45"
    """
    u = _command_array(command_V)
    rate = _sample_rate(params, command_V, sample_rate_Hz)
    _check_method(method, rtol)
    y0 = _initial(params, initial, initial_stroke_m)
    states, status, accepted, rejected = integrate(y0, u, 1.0 / rate, pack(params), rtol, method)
    if status != STATUS_OK:
        raise ParameterError(f"integration failed: step size underflow (rtol {rtol}, method {method})")
    settings = {"sample_rate_Hz": rate, "rtol": rtol, "method": method, "steps": int(accepted),
                "rejected_steps": int(rejected)}
    return SimulationResult(_readonly(np.arange(u.size) / rate), _readonly(u), _readonly(states),
                            params, settings)


def simulate_batch(variants: list[PlantParams], command_V, *, sample_rate_Hz: float | None = None,
                   initial_stroke_m: float | None = None, rtol: float = DEFAULT_RTOL,
                   method: str = "bs23") -> np.ndarray:
    """Simulate many parameter variants in parallel threads (numba ``prange``).

    ``command_V`` is one command (n,) for all or one per variant (v, n). Each variant starts
    from its own holding steady state at ``initial_stroke_m``. Returns the states, shape
    (v, n, N_STATES); use :func:`simulate` on one variant for the derived signals.
    ``sample_rate_Hz``, ``rtol`` and ``method`` are as for :func:`simulate`.
    """
    if not variants:
        raise ParameterError("variants: expected at least one parameter set")
    u = np.asarray(getattr(command_V, "command_V", command_V), dtype=float)
    us = np.broadcast_to(u, (len(variants), u.shape[-1])) if u.ndim == 1 else u
    if us.shape[0] != len(variants):
        raise ParameterError(f"command_V: expected {len(variants)} rows, got {us.shape[0]}")
    rate = _sample_rate(variants[0], command_V, sample_rate_Hz)
    _check_method(method, rtol)
    ps = np.stack([pack(v) for v in variants])
    y0s = np.stack([_initial(v, None, initial_stroke_m) for v in variants])
    states, status = integrate_batch(y0s, us, 1.0 / rate, ps, rtol, method)
    bad = np.flatnonzero(status != STATUS_OK)
    if bad.size:
        raise ParameterError(f"integration failed for variant(s) {bad.tolist()[:10]}")
    return states

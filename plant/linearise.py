"""Linearisation of the nonlinear plant about an operating point, as python-control objects.

The operating point is a steady state at a frozen stroke (:func:`~tlw.plant.operating.steady_state`)
for a given parameter set (load mass, external load and supply pressure are parameters) and
valve command. The Jacobians of the compiled right-hand side are taken by central differences
with steps scaled to each state, then returned as ``control.StateSpace`` (states named) and the
transfer function from the valve command [V] to the stroke [m].

The valve's dead zone has no slope inside it, so a plant linearised at a centred valve has no
input gain. ``dead_zone="compensated"`` (default) gives the slope seen through an ideal inverse
dead zone, 1 / (u_max - u_dead) per volt, which is what a controller with dead-zone
compensation acts on; ``dead_zone="physical"`` gives the true slope (zero inside the zone).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from .errors import ParameterError
from .frozen_systems import read_only_system
from .layout import N_STATES, STATE_NAMES, pack
from .model import rhs_opening
from .operating import OperatingPoint, steady_state
from .params import PlantParams

__all__ = ["LinearModel", "linearise"]

# Finite-difference steps per state: small against each state's range, large against the
# integrator-level noise of the right-hand side (the port-pressure iteration converges to
# ~1e-3 Pa).
_STEP = np.array([1e-6, 1e-6, 1e2, 1e2, 1e-6, 1e-4])
_OUTPUTS = {"stroke_m": 0, "stroke_rate_m_per_s": 1, "pressure_1_Pa": 2, "pressure_2_Pa": 3}


@dataclass(frozen=True)
class LinearModel:
    """A linearised plant: ``ss`` (all outputs requested), ``tf`` (command -> stroke) and the
    operating point. Inputs are deviations of the command [V], states and outputs deviations
    from the operating point in SI units."""

    ss: control.StateSpace
    tf: control.TransferFunction
    operating_point: OperatingPoint
    state_names: tuple[str, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "ss", read_only_system(self.ss))
        object.__setattr__(self, "tf", read_only_system(self.tf))
        object.__setattr__(self, "state_names", tuple(self.state_names))


def _jacobian(y0, target, pv, n):
    a = np.empty((n, n))
    b = np.empty(n)
    dyp = np.empty(N_STATES)
    dym = np.empty(N_STATES)
    for j in range(n):
        h = _STEP[j]
        yp = y0.copy()
        ym = y0.copy()
        yp[j] += h
        ym[j] -= h
        rhs_opening(yp, target, pv, dyp)
        rhs_opening(ym, target, pv, dym)
        a[:, j] = (dyp[:n] - dym[:n]) / (2 * h)
    h = 1e-6
    rhs_opening(y0, target + h, pv, dyp)
    rhs_opening(y0, target - h, pv, dym)
    b[:] = (dyp[:n] - dym[:n]) / (2 * h)
    return a, b


def linearise(params: PlantParams, stroke_m: float, command_V: float = 0.0, *,
              outputs: tuple[str, ...] = ("stroke_m",), dead_zone: str = "compensated") -> LinearModel:
    """Linearise about the steady state at ``stroke_m`` [m] and ``command_V`` [V].

    Parameters
    ----------
    outputs : names among stroke_m, stroke_rate_m_per_s, pressure_1_Pa, pressure_2_Pa
    dead_zone : "compensated" or "physical" (see the module docstring)
    """
    unknown = [o for o in outputs if o not in _OUTPUTS]
    if unknown or not outputs:
        raise ParameterError(f"outputs: unknown {unknown}; expected some of {list(_OUTPUTS)}")
    if dead_zone not in ("compensated", "physical"):
        raise ParameterError(f"dead_zone: expected 'compensated' or 'physical', got {dead_zone!r}")
    op = steady_state(params, stroke_m, command_V)
    pv = pack(params)
    spool = params.valve.spool_model
    # The spool is a state only with spool dynamics; its rate only with second order.
    n = {"none": 4, "first": 5, "second": 6}[spool]
    y0 = op.state()
    target = op.spool_opening
    a, b_opening = _jacobian(y0, target, pv, n)
    u_max, u_dead = params.valve.command_max_V, params.valve.dead_zone_V
    if dead_zone == "compensated" or abs(command_V) > u_dead:
        gain = 1.0 / (u_max - u_dead) if abs(command_V) < u_max else 0.0
    else:
        gain = 0.0
    if dead_zone == "physical" and abs(command_V) == u_dead:
        gain = 0.5 / (u_max - u_dead)   # one-sided slopes 0 and 1/(u_max - u_dead): the mean
    b = (b_opening * gain).reshape(n, 1)
    c = np.zeros((len(outputs), n))
    for i, name in enumerate(outputs):
        c[i, _OUTPUTS[name]] = 1.0
    d = np.zeros((len(outputs), 1))
    names = STATE_NAMES[:n]
    ss = control.ss(a, b, c, d, states=list(names), inputs=["command_V"], outputs=list(outputs),
                    name="plant_linearised")
    stroke_row = np.zeros((1, n))
    stroke_row[0, 0] = 1.0
    tf = control.ss2tf(control.ss(a, b, stroke_row, 0.0))
    return LinearModel(ss=ss, tf=tf, operating_point=op, state_names=names)

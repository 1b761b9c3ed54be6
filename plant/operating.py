"""Operating points of the plant: the steady state at a held stroke and valve command.

With the stroke S frozen, the remaining states (stroke rate, chamber pressures) settle where
the valve's flows match the piston's displacement and the forces balance (eqs 23-29 with
d/dt = 0). At a centred valve that is the holding state (only the leakage creep is left); at a
held opening it is the steady piston speed of the flow balance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import root

from .errors import ParameterError
from .hydraulics import spool_target, valve_flows
from .layout import N_STATES, pack
from .mechanics import generalised_forces
from .params import PlantParams

__all__ = ["OperatingPoint", "steady_state"]


@dataclass(frozen=True)
class OperatingPoint:
    """A steady state of the plant at a frozen stroke [SI units].

    Attributes
    ----------
    stroke_m : float
        Stroke S_AB [m].
    command_V : float
        Valve command [V].
    spool_opening : float
        Relative spool opening (the spool state of :mod:`tlw.plant.layout`).
    stroke_rate_m_per_s : float
        Stroke rate [m/s] (zero at a holding point).
    pressure_1_Pa, pressure_2_Pa : float
        Chamber pressures, piston and rod side [Pa].
    """

    stroke_m: float
    command_V: float
    spool_opening: float
    stroke_rate_m_per_s: float
    pressure_1_Pa: float
    pressure_2_Pa: float

    def state(self) -> np.ndarray:
        """The full state vector (see :mod:`tlw.plant.layout`)."""
        y = np.zeros(N_STATES)
        y[:6] = (self.stroke_m, self.stroke_rate_m_per_s, self.pressure_1_Pa, self.pressure_2_Pa,
                 self.spool_opening, 0.0)
        return y


_V_SCALE = 0.1       # m/s
_P_SCALE = 1.0e6     # Pa
_Q_SCALE = 1.0e-4    # m^3/s
_F_SCALE = 1.0e3     # N


def _residuals(z, stroke, xs, pv, a1, a2, r_l):
    rate = z[0] * _V_SCALE
    p1 = z[1] * _P_SCALE
    p2 = z[2] * _P_SCALE
    q1, q2, _, _, _, _ = valve_flows(xs, p1, p2, pv)
    q_leak = (p1 - p2) / r_l
    mass, centripetal, f_cyl, f_fric, f_load, f_stop = generalised_forces(stroke, rate, p1, p2, pv)
    return [(q1 - q_leak - a1 * rate) / _Q_SCALE,
            (q2 + q_leak + a2 * rate) / _Q_SCALE,
            (f_cyl - f_fric + f_load + f_stop - centripetal) / _F_SCALE]


def _guess(params: PlantParams, stroke: float, xs: float, pv: np.ndarray) -> list[float]:
    """Meter-in/meter-out flow balance with pure square-root edges (eq 23), ignoring friction."""
    a1, a2 = params.cylinder.area_1_m2, params.cylinder.area_2_m2
    ps = params.supply.supply_pressure_Pa
    _, _, _, _, f_load, _ = generalised_forces(stroke, 0.0, 0.0, 0.0, pv)
    r1, r2, r3, r4 = params.valve.open_resistances
    if xs > 1e-6:
        k = (r1 * a1 ** 3 + r4 * a2 ** 3) / xs ** 2
        v = np.sqrt(max(a1 * ps + f_load, 0.0) / k)
        p1, p2 = ps - r1 / xs ** 2 * (a1 * v) ** 2, r4 / xs ** 2 * (a2 * v) ** 2
    elif xs < -1e-6:
        k = (r2 * a1 ** 3 + r3 * a2 ** 3) / xs ** 2
        v = -np.sqrt(max(a2 * ps - f_load, 0.0) / k)
        p1, p2 = r2 / xs ** 2 * (a1 * v) ** 2, ps - r3 / xs ** 2 * (a2 * v) ** 2
    else:
        v = 0.0
        p2 = 0.5 * ps
        p1 = (a2 * p2 - f_load) / a1
    return [v / _V_SCALE, p1 / _P_SCALE, p2 / _P_SCALE]


def steady_state(params: PlantParams, stroke_m: float, command_V: float = 0.0) -> OperatingPoint:
    """The steady state of the plant ``params`` at stroke ``stroke_m`` [m] and valve command
    ``command_V`` [V].

    Raises :class:`ParameterError` if the stroke is outside the cylinder's range or the
    balance has no solution (for example a load the supply pressure cannot hold).
    """
    g = params.geometry
    if not g.stroke_min_m <= stroke_m <= g.stroke_max_m:
        raise ParameterError(
            f"stroke_m: expected a value in [{g.stroke_min_m}, {g.stroke_max_m}] m, got {stroke_m}")
    pv = pack(params)
    xs = spool_target(float(command_V), pv)
    args = (float(stroke_m), xs, pv, params.cylinder.area_1_m2, params.cylinder.area_2_m2,
            params.cylinder.leakage_resistance_Pa_s_per_m3)
    sol = root(_residuals, _guess(params, stroke_m, xs, pv), args=args, method="hybr",
               options={"xtol": 1e-13})
    res = np.max(np.abs(_residuals(sol.x, *args)))
    if not sol.success and res > 1e-9:
        raise ParameterError(
            f"no steady state at stroke {stroke_m} m and command {command_V} V: {sol.message}")
    rate, p1, p2 = sol.x[0] * _V_SCALE, sol.x[1] * _P_SCALE, sol.x[2] * _P_SCALE
    p_abs_min = min(p1, p2) + params.supply.atmospheric_pressure_Pa
    if p_abs_min < 0:
        raise ParameterError(
            f"no physical steady state at stroke {stroke_m} m and command {command_V} V: the load "
            f"needs a chamber below zero absolute pressure ({p_abs_min:.3g} Pa)")
    return OperatingPoint(float(stroke_m), float(command_V), float(xs), float(rate), float(p1),
                          float(p2))

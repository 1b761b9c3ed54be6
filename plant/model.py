"""The compiled right-hand side of the whole plant, and its algebraic outputs.

State (see :mod:`tlw.plant.layout`): stroke S [m], stroke rate [m/s], chamber pressures
p1, p2 (gauge) [Pa], spool opening xs (-1..1) and its rate [1/s]. Input: valve command u [V],
held constant by the integrator over each sample interval (zero-order hold).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .hydraulics import chamber_rates, spool_target, valve_flows
from .layout import P_SPOOL_MODEL, P_T_SPOOL, P_W_SPOOL, P_Z_SPOOL
from .mechanics import stroke_acceleration

__all__ = ["rhs", "rhs_opening", "OUTPUT_NAMES", "N_OUTPUTS", "algebraic_outputs", "along_trajectory"]


@njit(cache=True)
def rhs_opening(y, target, p, dy):
    """dy/dt into ``dy`` for a commanded spool opening ``target`` (after the amplifier)."""
    stroke = y[0]
    rate = y[1]
    p1 = y[2]
    p2 = y[3]
    model = p[P_SPOOL_MODEL]
    if model == 0.0:
        xs = target
        dy[4] = 0.0
        dy[5] = 0.0
    elif model == 1.0:
        xs = y[4]
        dy[4] = (target - xs) / p[P_T_SPOOL]
        dy[5] = 0.0
    else:
        xs = y[4]
        w = p[P_W_SPOOL]
        dy[4] = y[5]
        dy[5] = w * w * (target - xs) - 2.0 * p[P_Z_SPOOL] * w * y[5]
    q1, q2, _, _, _, _ = valve_flows(xs, p1, p2, p)
    dp1, dp2 = chamber_rates(stroke, rate, p1, p2, q1, q2, p)
    dy[0] = rate
    dy[1] = stroke_acceleration(stroke, rate, p1, p2, p)
    dy[2] = dp1
    dy[3] = dp2


@njit(cache=True)
def rhs(y, u, p, dy):
    """dy/dt into ``dy`` for the valve command u [V]."""
    rhs_opening(y, spool_target(u, p), p, dy)


OUTPUT_NAMES = ("spool_opening", "flow_1_m3_per_s", "flow_2_m3_per_s", "port_pressure_A_Pa",
                "port_pressure_B_Pa", "supply_flow_m3_per_s", "tank_flow_m3_per_s")
N_OUTPUTS = len(OUTPUT_NAMES)


@njit(cache=True)
def algebraic_outputs(y, u, p, out):
    """Valve opening, flows into chambers 1 and 2, port pressures, supply and tank flows."""
    if p[P_SPOOL_MODEL] == 0.0:
        xs = spool_target(u, p)
    else:
        xs = y[4]
    q1, q2, pa, pb, qs, qt = valve_flows(xs, y[2], y[3], p)
    out[0] = xs
    out[1] = q1
    out[2] = q2
    out[3] = pa
    out[4] = pb
    out[5] = qs
    out[6] = qt


@njit(cache=True)
def along_trajectory(states, u, p):
    """Derivatives (n, N_STATES) and algebraic outputs (n, N_OUTPUTS) at every sample, with
    the command u[k] that acts from sample k on."""
    n = states.shape[0]
    dys = np.empty((n, states.shape[1]))
    outs = np.empty((n, N_OUTPUTS))
    for k in range(n):
        rhs(states[k], u[k], p, dys[k])
        algebraic_outputs(states[k], u[k], p, outs[k])
    return dys, outs

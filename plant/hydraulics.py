"""Valve, pipes and chambers (eqs 23-28) as compiled scalar functions.

Conventions: pressures are gauge [Pa]; flows [m^3/s]; the spool opening ``xs`` is the fraction
of full travel (-1..1). Edges of the bridge (eq 23): 1 P->A, 2 A->T, 3 P->B, 4 B->T. A positive
opening opens 1 and 4 (extension); a negative one opens 2 and 3. The valve is zero-lapped: the
closed pair passes only the laminar leakage of its edges.

Deviations from the paper, and why:

- Eq 23's square root has an infinite slope at zero pressure drop, which makes the model stiff
  and non-Lipschitz. It is regularised as Q = G dp / (dp^2 + dp_t^2)^(1/4)
  (Modelica.Fluid.Utilities.regRoot): laminar (linear) for |dp| << dp_t, exactly eq 23 for
  |dp| >> dp_t.
- Eq 24 gives R_i = rho / (2 (mu f(x))^2); with the passage area f proportional to the opening,
  R_i(x) = R_i,open / x^2, i.e. the conductance G_i = 1/sqrt(R_i) is proportional to the opening.
- Eqs 25-26 put the line resistance between valve port and chamber. The port pressure is then
  an algebraic node (valve flow in = pipe flow out), solved by a safeguarded Newton iteration.
- Cavitation (the paper is silent): below the gas-release pressure the effective bulk modulus
  of the chamber falls as free gas appears (an isothermal gas has beta = p), so a chamber being
  emptied approaches zero absolute pressure asymptotically and never goes below it. Refilling
  runs at the liquid's capacity (the gas cavity collapses). Above the gas-release pressure the
  chamber is exactly eqs 27-28.
"""

from __future__ import annotations

import math

from numba import njit

from .layout import (P_A1, P_A2, P_BETA, P_C1, P_C2, P_CAP_MODEL, P_DP_TRANSITION, P_P_ATM,
                     P_P_GAS, P_P_SUPPLY, P_P_TANK, P_R_L, P_R_LEAK_VALVE, P_R_OPEN1, P_R_OPEN2,
                     P_R_OPEN3, P_R_OPEN4, P_R_P1, P_R_P2, P_S_MAX, P_S_MIN, P_U_DEAD, P_U_MAX,
                     P_V_DEAD1, P_V_DEAD2)

__all__ = ["reg_root", "spool_target", "edge_flow", "port_pressure",
           "valve_flows", "chamber_capacities", "cavitation_factor"]

_NEWTON_ITERATIONS = 60


@njit(cache=True)
def reg_root(dp, dp_t):
    """Regularised signed square root dp / (dp^2 + dp_t^2)^(1/4) [Pa^(1/2)]."""
    return dp / math.sqrt(math.sqrt(dp * dp + dp_t * dp_t))


@njit(cache=True)
def _root_and_slope(dp, dp_t):
    """reg_root and its slope with one pair of square roots."""
    s = dp * dp + dp_t * dp_t
    r4 = math.sqrt(math.sqrt(s))
    return dp / r4, (0.5 * dp * dp + dp_t * dp_t) / (s * r4)


@njit(cache=True)
def spool_target(u, p):
    """Spool opening commanded by the voltage u [V]: saturation at +-u_max, then the
    amplifier's dead zone of half-width u_dead, rescaled so that u_max opens fully."""
    u_max = p[P_U_MAX]
    u_dead = p[P_U_DEAD]
    us = min(max(u, -u_max), u_max)
    excess = abs(us) - u_dead
    if excess <= 0.0:
        return 0.0
    return math.copysign(excess / (u_max - u_dead), us)


@njit(cache=True)
def edge_flow(g, dp, dp_t, g_leak):
    """Flow through one edge: orifice (eq 23, regularised) plus the laminar leakage."""
    if g == 0.0:            # a closed edge: leakage only (and no roots to take)
        return g_leak * dp
    return g * reg_root(dp, dp_t) + g_leak * dp


@njit(cache=True)
def _port_guess(g_in, g_out, g_pipe, p_ch, p_s, p_t, g_leak):
    """Closed-form port pressure with the dominant edge as a pure square-root orifice
    (g w = g_pipe (D - w^2), w = sqrt of the edge's drop): the Newton start."""
    if g_in > g_out:
        d = p_s - p_ch
        if d > 0.0:
            w = 2.0 * g_pipe * d / (g_in + math.sqrt(g_in * g_in + 4.0 * g_pipe * g_pipe * d))
            return p_s - w * w
    elif g_out > g_in:
        d = p_ch - p_t
        if d > 0.0:
            w = 2.0 * g_pipe * d / (g_out + math.sqrt(g_out * g_out + 4.0 * g_pipe * g_pipe * d))
            return p_t + w * w
    return (g_leak * (p_s + p_t) + g_pipe * p_ch) / (2.0 * g_leak + g_pipe)


@njit(cache=True)
def port_pressure(g_in, g_out, g_pipe, p_chamber, p_s, p_t, dp_t, g_leak):
    """Pressure at a valve port fed from supply through an edge of conductance g_in, drained to
    tank through g_out, and joined to the chamber through a line of conductance g_pipe:
    the root of  Q_in(p_s - x) - Q_out(x - p_t) - g_pipe (x - p_chamber) = 0.

    The residual falls strictly with x and changes sign on [min(p_t, p_ch), max(p_s, p_ch)],
    so a Newton iteration kept inside that bracket by bisection always converges.
    """
    lo = min(p_t, p_chamber)
    hi = max(p_s, p_chamber)
    x = _port_guess(g_in, g_out, g_pipe, p_chamber, p_s, p_t, g_leak)
    tol = 1e-10 * (hi - lo) + 1e-9
    g_fixed = 2.0 * g_leak + g_pipe
    for _ in range(_NEWTON_ITERATIONS):
        r = g_leak * (p_s + p_t) + g_pipe * p_chamber - g_fixed * x
        slope = g_fixed
        if g_in > 0.0:
            q, dq = _root_and_slope(p_s - x, dp_t)
            r += g_in * q
            slope += g_in * dq
        if g_out > 0.0:
            q, dq = _root_and_slope(x - p_t, dp_t)
            r -= g_out * q
            slope += g_out * dq
        if r > 0.0:
            lo = x
        else:
            hi = x
        step = r / slope
        if abs(step) <= tol:
            return x + step
        x_new = x + step
        if not (lo < x_new < hi):
            x_new = 0.5 * (lo + hi)
        x = x_new
    return x


@njit(cache=True)
def valve_flows(xs, p1, p2, p):
    """Flows into chamber 1 and into chamber 2 [m^3/s], the port pressures [Pa], and the flows
    drawn from supply and returned to tank [m^3/s], for opening xs and chamber pressures.

    Returns (q1_in, q2_in, p_a, p_b, q_supply, q_tank).
    """
    x = min(max(xs, -1.0), 1.0)
    open_ext = max(x, 0.0)
    open_ret = max(-x, 0.0)
    # At most one pair of edges is open: the other pair's roots are not taken.
    g1 = g4 = g2 = g3 = 0.0
    if open_ext > 0.0:
        g1 = open_ext / math.sqrt(p[P_R_OPEN1])   # P->A
        g4 = open_ext / math.sqrt(p[P_R_OPEN4])   # B->T
    if open_ret > 0.0:
        g2 = open_ret / math.sqrt(p[P_R_OPEN2])   # A->T
        g3 = open_ret / math.sqrt(p[P_R_OPEN3])   # P->B
    g_leak = 1.0 / p[P_R_LEAK_VALVE]
    dp_t = p[P_DP_TRANSITION]
    p_s = p[P_P_SUPPLY]
    p_t = p[P_P_TANK]
    if p[P_R_P1] > 0.0:
        p_a = port_pressure(g1, g2, 1.0 / p[P_R_P1], p1, p_s, p_t, dp_t, g_leak)
    else:
        p_a = p1
    if p[P_R_P2] > 0.0:
        p_b = port_pressure(g3, g4, 1.0 / p[P_R_P2], p2, p_s, p_t, dp_t, g_leak)
    else:
        p_b = p2
    q_pa = edge_flow(g1, p_s - p_a, dp_t, g_leak)
    q_at = edge_flow(g2, p_a - p_t, dp_t, g_leak)
    q_pb = edge_flow(g3, p_s - p_b, dp_t, g_leak)
    q_bt = edge_flow(g4, p_b - p_t, dp_t, g_leak)
    return q_pa - q_at, q_pb - q_bt, p_a, p_b, q_pa + q_pb, q_at + q_bt


@njit(cache=True)
def chamber_capacities(stroke, p):
    """Hydraulic capacities C_1, C_2 [m^3/Pa]: the paper's constants (eqs 27-28), or
    (V_dead,i + A_i x_i) / beta with x_i the length of chamber i."""
    if p[P_CAP_MODEL] == 0.0:
        return p[P_C1], p[P_C2]
    beta = p[P_BETA]
    len1 = min(max(stroke - p[P_S_MIN], 0.0), p[P_S_MAX] - p[P_S_MIN])
    len2 = (p[P_S_MAX] - p[P_S_MIN]) - len1
    return (p[P_V_DEAD1] + p[P_A1] * len1) / beta, (p[P_V_DEAD2] + p[P_A2] * len2) / beta


@njit(cache=True)
def cavitation_factor(p_gauge, net_inflow, p):
    """Factor on dp/dt, beta_eff / beta: 1 above the gas-release pressure p_gas (absolute) and
    while the chamber fills; below p_gas, while it empties, the smoothstep x^2 (3 - 2 x) of
    x = p_abs / p_gas, which falls to 0 as p_abs -> 0 like an isothermal gas (beta ~ p)."""
    if net_inflow >= 0.0:
        return 1.0
    x = (p_gauge + p[P_P_ATM]) / p[P_P_GAS]
    if x >= 1.0:
        return 1.0
    if x <= 0.0:
        return 0.0
    return x * x * (3.0 - 2.0 * x)


@njit(cache=True)
def chamber_rates(stroke, rate, p1, p2, q1_in, q2_in, p):
    """dp_1/dt and dp_2/dt [Pa/s] (eqs 27-28), with internal leakage R_l across the piston."""
    c1, c2 = chamber_capacities(stroke, p)
    q_leak = (p1 - p2) / p[P_R_L]
    net1 = q1_in - q_leak - p[P_A1] * rate
    net2 = q2_in + q_leak + p[P_A2] * rate
    return (cavitation_factor(p1, net1, p) * net1 / c1,
            cavitation_factor(p2, net2, p) * net2 / c2)

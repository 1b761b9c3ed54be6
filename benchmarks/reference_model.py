"""An independent, plain-Python reference of the plant for cross-checks and benchmarks.

This is a second implementation of the plant's right-hand side (valve bridge, pipes,
chambers, cylinder and link), written from the model's written specification only, without
reading the compiled model (``tlw.plant.hydraulics``, ``mechanics``, ``model``,
``integrate``). The two implementations are compared in ``tests/test_reference_model.py``;
a bug in either shows up as a mismatch. It is also the "straightforward ``solve_ivp``
(LSODA, Python right-hand side)" peer the benchmark times the compiled simulator against, so
it is deliberately plain: scalar ``math`` in the right-hand side, one ``brentq`` per valve
port, no numba and no vectorisation.

State vector (4,): stroke S [m], stroke rate S' [m/s], chamber pressures p1, p2 [Pa, gauge].
Only the valve's spool model ``"none"`` (opening proportional to the command) is covered.

>>> import numpy as np
>>> from tlw.plant.params import load_params
>>> p = load_params()
>>> y0 = np.array([1.8, 0.0, 2.0e6, 2.0e6])
>>> dy = reference_rhs(0.0, y0, 0.0, p)
>>> len(dy)
4
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

__all__ = ["ReferenceConstants", "reference_constants", "reference_rhs", "simulate_reference",
           "geometry_terms", "N_REFERENCE_STATES", "G0_M_PER_S2"]

N_REFERENCE_STATES = 4
G0_M_PER_S2 = 9.80665          # standard gravity [m/s^2]
_ROOT_XTOL_PA = 1e-6           # absolute tolerance of the port-pressure root [Pa]


@dataclass(frozen=True)
class ReferenceConstants:
    """The parameters the reference right-hand side reads, as plain floats [SI units]."""

    l_ac: float
    l_bc: float
    l_cd: float
    tau: float
    s_min: float
    s_max: float
    a1: float
    a2: float
    m_p: float
    r_s: float
    f_c: float
    v_c: float
    r_l: float
    k_stop: float
    c_stop: float
    capacity_model: str
    c1: float
    c2: float
    bulk: float
    v_dead1: float
    v_dead2: float
    p_gas: float
    i0: float
    r_b: float
    se_g: float
    m_d: float
    f_ext: float
    u_max: float
    u_dead: float
    r_open1: float
    r_open2: float
    r_open3: float
    r_open4: float
    r_leak: float
    dp_t: float
    spool_model: str
    r_p1: float
    r_p2: float
    p_s: float
    p_t: float
    p_atm: float


def reference_constants(params) -> ReferenceConstants:
    """Read a :class:`tlw.plant.params.PlantParams` into :class:`ReferenceConstants`."""
    g, c, ch = params.geometry, params.cylinder, params.chambers
    lk, ld, v, pp, sp = params.link, params.load, params.valve, params.pipes, params.supply
    return ReferenceConstants(
        l_ac=g.l_ac_m, l_bc=g.l_bc_m, l_cd=g.l_cd_m, tau=g.tau_rad,
        s_min=g.stroke_min_m, s_max=g.stroke_max_m,
        a1=c.area_1_m2, a2=c.area_2_m2, m_p=c.piston_mass_kg,
        r_s=c.viscous_friction_N_s_per_m, f_c=c.coulomb_friction_N,
        v_c=c.coulomb_velocity_m_per_s, r_l=c.leakage_resistance_Pa_s_per_m3,
        k_stop=c.stop_stiffness_N_per_m, c_stop=c.stop_damping_N_s_per_m,
        capacity_model=ch.capacity_model, c1=ch.capacity_1_m3_per_Pa,
        c2=ch.capacity_2_m3_per_Pa, bulk=ch.bulk_modulus_Pa, v_dead1=ch.dead_volume_1_m3,
        v_dead2=ch.dead_volume_2_m3, p_gas=ch.gas_release_pressure_Pa,
        i0=lk.inertia_kg_m2, r_b=lk.joint_friction_N_m_s, se_g=lk.gravity_moment_N_m,
        m_d=ld.payload_kg, f_ext=ld.external_force_N,
        u_max=v.command_max_V, u_dead=v.dead_zone_V,
        r_open1=v.open_resistance_1_Pa_s2_per_m6, r_open2=v.open_resistance_2_Pa_s2_per_m6,
        r_open3=v.open_resistance_3_Pa_s2_per_m6, r_open4=v.open_resistance_4_Pa_s2_per_m6,
        r_leak=v.leakage_resistance_Pa_s_per_m3, dp_t=v.transition_pressure_Pa,
        spool_model=v.spool_model,
        r_p1=pp.resistance_1_Pa_s_per_m3, r_p2=pp.resistance_2_Pa_s_per_m3,
        p_s=sp.supply_pressure_Pa, p_t=sp.tank_pressure_Pa, p_atm=sp.atmospheric_pressure_Pa,
    )


def _constants(params) -> ReferenceConstants:
    # Duck-typed (see tlw.plant.kinematics.stroke_limits for why no isinstance on PlantParams).
    return params if isinstance(params, ReferenceConstants) else reference_constants(params)


# --- valve, pipes, chambers -------------------------------------------------------------

def _spool_opening(u: float, k: ReferenceConstants) -> float:
    """Spool opening (-1..1) of a command ``u`` [V] with dead zone and saturation."""
    us = min(max(u, -k.u_max), k.u_max)
    if abs(us) <= k.u_dead:
        return 0.0
    return math.copysign((abs(us) - k.u_dead) / (k.u_max - k.u_dead), us)


def _edge_flow(g: float, d: float, k: ReferenceConstants) -> float:
    """Flow [m^3/s] through one edge of conductance g for a pressure drop d [Pa]."""
    return g * d / (d * d + k.dp_t * k.dp_t) ** 0.25 + d / k.r_leak


def _port(g_in: float, g_out: float, p_chamber: float, r_pipe: float,
          k: ReferenceConstants) -> float:
    """Flow into a chamber [m^3/s] from its port (supply edge g_in, tank edge g_out)."""
    def valve_flow(p_port: float) -> float:
        return _edge_flow(g_in, k.p_s - p_port, k) - _edge_flow(g_out, p_port - k.p_t, k)

    if r_pipe == 0.0:
        return valve_flow(p_chamber)

    def balance(p_port: float) -> float:
        return valve_flow(p_port) - (p_port - p_chamber) / r_pipe

    lo, hi = min(k.p_t, p_chamber), max(k.p_s, p_chamber)
    f_lo, f_hi = balance(lo), balance(hi)
    if f_lo == 0.0:
        p_port = lo
    elif f_hi == 0.0:
        p_port = hi
    else:
        p_port = brentq(balance, lo, hi, xtol=_ROOT_XTOL_PA, rtol=4.0 * np.finfo(float).eps)
    return valve_flow(p_port)


def _cavitation(p: float, net: float, k: ReferenceConstants) -> float:
    """Factor (0..1) on the pressure rate of a chamber losing volume near gas release."""
    if net >= 0.0:
        return 1.0
    x = (p + k.p_atm) / k.p_gas
    if x >= 1.0:
        return 1.0
    if x <= 0.0:
        return 0.0
    return x * x * (3.0 - 2.0 * x)


def _capacities(s: float, k: ReferenceConstants) -> tuple[float, float]:
    """Hydraulic capacities C1, C2 [m^3/Pa] of the chambers at stroke s [m]."""
    if k.capacity_model == "constant":
        return k.c1, k.c2
    span = k.s_max - k.s_min
    len1 = min(max(s - k.s_min, 0.0), span)
    len2 = span - len1
    return (k.v_dead1 + k.a1 * len1) / k.bulk, (k.v_dead2 + k.a2 * len2) / k.bulk


# --- geometry and mechanics -------------------------------------------------------------

def geometry_terms(s: float, k) -> tuple[float, float, float, float]:
    """``(k1, k3, dk3_dS, alpha3)`` at stroke s [m]: rad/m, rad/m, rad/m^2, rad.

    Triangle ABC with AC = l_ac, BC = l_bc, AB = s; ``phi`` is its angle at B and
    ``beta_A`` its angle at A (law of cosines); ``alpha1 = tau - beta_A`` is the direction
    of A->B and ``alpha3 = pi - phi + alpha1`` that of B->C. ``k1 = d alpha1/dS``,
    ``k3 = d alpha3/dS``.
    """
    k = _constants(k)
    cos_phi = (s * s + k.l_bc * k.l_bc - k.l_ac * k.l_ac) / (2.0 * s * k.l_bc)
    cos_beta = (s * s + k.l_ac * k.l_ac - k.l_bc * k.l_bc) / (2.0 * s * k.l_ac)
    phi = math.acos(min(max(cos_phi, -1.0), 1.0))
    beta_a = math.acos(min(max(cos_beta, -1.0), 1.0))
    sin_phi = math.sin(phi)
    k3 = 1.0 / (k.l_bc * sin_phi)
    k1 = math.cos(phi) / (s * sin_phi)
    dk3 = math.cos(phi) * (k3 - k1) / (k.l_bc * sin_phi * sin_phi)
    alpha1 = k.tau - beta_a
    alpha3 = math.pi - phi + alpha1
    return k1, k3, dk3, alpha3


def _stroke_accel(s: float, sd: float, p1: float, p2: float, k: ReferenceConstants) -> float:
    """Stroke acceleration S'' [m/s^2] (Lagrange's equation with S as coordinate)."""
    k1, k3, dk3, alpha3 = geometry_terms(s, k)
    inertia = k.i0 + k.m_d * k.l_cd * k.l_cd
    mass = k.m_p + inertia * k3 * k3
    centripetal = inertia * k3 * dk3 * sd * sd
    f_cyl = k.a1 * p1 - k.a2 * p2
    f_fric = k.r_s * sd + k.f_c * math.tanh(sd / k.v_c) + k.r_b * (k3 - k1) ** 2 * sd
    torque = -k.se_g + k.m_d * G0_M_PER_S2 * k.l_cd * math.cos(alpha3)
    f_load = k3 * torque - k.f_ext
    if s < k.s_min:
        f_stop = max(k.k_stop * (k.s_min - s) - k.c_stop * sd, 0.0)
    elif s > k.s_max:
        f_stop = -max(k.k_stop * (s - k.s_max) + k.c_stop * sd, 0.0)
    else:
        f_stop = 0.0
    return (f_cyl - f_fric + f_load + f_stop - centripetal) / mass


def reference_rhs(t: float, y, u: float, params) -> list[float]:
    """Time derivative of the state ``y = [S, S', p1, p2]`` for a held command ``u`` [V].

    Parameters
    ----------
    t : time [s] (unused: the plant is time-invariant; kept for ``solve_ivp``)
    y : (4,) stroke [m], stroke rate [m/s], chamber pressures p1, p2 [Pa, gauge]
    u : valve command [V]
    params : a :class:`tlw.plant.params.PlantParams` or :class:`ReferenceConstants`

    Returns
    -------
    list of 4 floats: [S' [m/s], S'' [m/s^2], p1' [Pa/s], p2' [Pa/s]]

    Raises
    ------
    NotImplementedError
        For a spool model other than ``"none"``.
    """
    k = _constants(params)
    if k.spool_model != "none":
        raise NotImplementedError(
            f"reference_rhs: only the spool model 'none' is implemented, got {k.spool_model!r}")
    s, sd, p1, p2 = float(y[0]), float(y[1]), float(y[2]), float(y[3])
    xs = _spool_opening(float(u), k)
    g1 = max(xs, 0.0) / math.sqrt(k.r_open1)
    g4 = max(xs, 0.0) / math.sqrt(k.r_open4)
    g2 = max(-xs, 0.0) / math.sqrt(k.r_open2)
    g3 = max(-xs, 0.0) / math.sqrt(k.r_open3)
    q1 = _port(g1, g2, p1, k.r_p1, k)
    q2 = _port(g3, g4, p2, k.r_p2, k)
    c1, c2 = _capacities(s, k)
    q_leak = (p1 - p2) / k.r_l
    net1 = q1 - q_leak - k.a1 * sd
    net2 = q2 + q_leak + k.a2 * sd
    dp1 = _cavitation(p1, net1, k) * net1 / c1
    dp2 = _cavitation(p2, net2, k) * net2 / c2
    return [sd, _stroke_accel(s, sd, p1, p2, k), dp1, dp2]


def simulate_reference(params, command_V, sample_rate_Hz: float, y0, rtol: float = 1e-9,
                       atol=None, merge_runs: bool = True) -> np.ndarray:
    """Integrate the reference model with ``solve_ivp(method="LSODA")``.

    The command is held over each sample interval ``[k dt, (k+1) dt)``. With ``merge_runs``
    each run of equal command samples is one ``solve_ivp`` call, evaluated at its sample
    instants (LSODA's dense output); without it every interval is its own call (the
    integrator restarts at every sample, as a naive loop would).

    Parameters
    ----------
    params : a :class:`tlw.plant.params.PlantParams` (spool model "none")
    command_V : (n,) valve command [V], sample k held from ``k / sample_rate_Hz`` on
    sample_rate_Hz : command sample rate [Hz]
    y0 : (4,) initial state [m, m/s, Pa, Pa] at t = 0 (a 6-state vector is cut to 4)
    rtol : relative tolerance of LSODA
    atol : absolute tolerance, scalar or (4,); default ``rtol`` times the state scales
        (usable stroke [m], 1 m/s, supply pressure [Pa] twice)
    merge_runs : integrate runs of equal command in one call (default) or every sample
        interval separately

    Returns
    -------
    (n, 4) states at the sample instants ``k / sample_rate_Hz``, k = 0..n-1

    Raises
    ------
    ValueError
        For a command that is not 1-D, a non-positive sample rate or an integration failure.
    NotImplementedError
        For a spool model other than ``"none"``.
    """
    k = reference_constants(params)
    if k.spool_model != "none":
        raise NotImplementedError(
            f"simulate_reference: only the spool model 'none' is implemented, got "
            f"{k.spool_model!r}")
    u = np.asarray(command_V, dtype=float)
    if u.ndim != 1 or u.size < 1:
        raise ValueError(f"command_V: expected a 1-D array of samples, got shape {u.shape}")
    if not sample_rate_Hz > 0:
        raise ValueError(f"sample_rate_Hz: must be positive, got {sample_rate_Hz}")
    dt = 1.0 / float(sample_rate_Hz)
    y = np.asarray(y0, dtype=float)[:N_REFERENCE_STATES].copy()
    if y.shape != (N_REFERENCE_STATES,):
        raise ValueError(f"y0: expected at least {N_REFERENCE_STATES} states, got shape "
                         f"{np.shape(y0)}")
    if atol is None:
        atol = rtol * np.array([k.s_max - k.s_min, 1.0, k.p_s, k.p_s])
    n = u.size
    out = np.empty((n, N_REFERENCE_STATES))
    out[0] = y
    start = 0
    while start < n - 1:
        stop = start + 1          # the run holds u[start] on [start dt, stop dt)
        while merge_runs and stop < n - 1 and u[stop] == u[start]:
            stop += 1
        t_eval = np.arange(start + 1, stop + 1) * dt
        sol = solve_ivp(reference_rhs, (start * dt, stop * dt), y, method="LSODA",
                        t_eval=t_eval, args=(float(u[start]), k), rtol=rtol, atol=atol)
        if sol.status != 0:
            raise ValueError(f"simulate_reference: LSODA failed on [{start * dt}, {stop * dt}] s: "
                             f"{sol.message}")
        out[start + 1:stop + 1] = sol.y.T
        y = sol.y[:, -1].copy()
        start = stop
    return out

"""Piston and link CD as one mechanical degree of freedom (eqs 14, 29-30), compiled.

The paper integrates the piston (eq 29, mass I_s) and the link (eq 30, inertia I_0) separately
and couples them through a constant lever l_BC. They are one rigid mechanism: the stroke S_AB
fixes the link angle alpha3 (eqs 6-9), and omega3 = k3(S) dS/dt with k3 = 1/(l_BC sin phi)
(eq 14, since alpha3 - alpha1 = pi - phi). Here the stroke is the generalised coordinate:

    kinetic energy   T = 1/2 M(S) Sdot^2,   M(S) = I_s + (I_0 + m_D l_CD^2) k3(S)^2
    Lagrange         M Sddot + 1/2 M'(S) Sdot^2 = Q

with the generalised force Q = A1 p1 - A2 p2 (cylinder) - R_s Sdot - SE_q tanh(Sdot/v_c)
(eq 29, Coulomb regularised) - R_b (k3 - k1)^2 Sdot (eq 30's joint friction R_b on the relative
angular velocity omega3 - omega1 at B) + k3 T_g (link torques map to the stroke by the same
ratio k3 = omega3/Sdot: power consistent) - F_ext + end-stop forces.

T_g is the moment about C in the +alpha3 sense: -SE_g (the paper's gravity and external
moment, which resists lifting; lifting = extension = increasing alpha3) plus the weight of a
payload m_D at D, m_D g l_CD cos(alpha3) (D = C - l_CD (cos alpha3, sin alpha3), eq 17, y up).
Where the paper's eq 30 uses the constant lever l_BC, the torque on the link here is the
cylinder force times 1/k3 = l_BC sin phi, the actual lever arm about C.
"""

from __future__ import annotations

import math

from numba import njit

from .layout import (P_A1, P_A2, P_C_STOP, P_F_COULOMB, P_F_EXT, P_I_LINK, P_K_STOP, P_L_AC,
                     P_L_BC, P_L_CD, P_M_PAYLOAD, P_M_PISTON, P_R_B, P_R_S, P_S_MAX, P_S_MIN,
                     P_SE_G, P_TAU, P_V_COULOMB)

__all__ = ["GRAVITY_M_PER_S2", "stroke_geometry", "generalised_forces", "stroke_acceleration"]

GRAVITY_M_PER_S2 = 9.80665  # standard gravity (CGPM 1901)


@njit(cache=True)
def stroke_geometry(stroke, p):
    """Kinematic ratios at stroke S: (k1, k3, dk3/dS, cos alpha3).

    k1 = d alpha1/dS = cos phi / (S sin phi) (eq 13), k3 = d alpha3/dS = 1/(l_BC sin phi)
    (eq 14), dk3/dS = cos phi (k3 - k1) / (l_BC sin^2 phi) (d phi/dS = k1 - k3 from eq 7).
    The stroke is clipped into the triangle's closing range so the end-stop penalty can act.
    """
    l_ac = p[P_L_AC]
    l_bc = p[P_L_BC]
    s = min(max(stroke, abs(l_ac - l_bc) * (1.0 + 1e-9)), (l_ac + l_bc) * (1.0 - 1e-9))
    cos_phi = (s * s + l_bc * l_bc - l_ac * l_ac) / (2.0 * l_bc * s)    # eq 9
    cos_beta = (s * s + l_ac * l_ac - l_bc * l_bc) / (2.0 * l_ac * s)   # eq 8
    sin_phi = math.sqrt(max(1.0 - cos_phi * cos_phi, 1e-300))
    k3 = 1.0 / (l_bc * sin_phi)
    k1 = cos_phi / (s * sin_phi)
    dk3 = cos_phi * (k3 - k1) / (l_bc * sin_phi * sin_phi)
    # cos alpha3 = cos(pi - phi + tau - beta) = -cos(tau - (beta + phi))   (eqs 6-7)
    sin_beta = math.sqrt(max(1.0 - cos_beta * cos_beta, 0.0))
    cos_bp = cos_beta * cos_phi - sin_beta * sin_phi
    sin_bp = sin_beta * cos_phi + cos_beta * sin_phi
    cos_a3 = -(math.cos(p[P_TAU]) * cos_bp + math.sin(p[P_TAU]) * sin_bp)
    return k1, k3, dk3, cos_a3


@njit(cache=True)
def end_stop_force(stroke, rate, p):
    """Penalty contact at the stroke ends [N]: spring-damper that only pushes."""
    k = p[P_K_STOP]
    c = p[P_C_STOP]
    if stroke < p[P_S_MIN]:
        return max(k * (p[P_S_MIN] - stroke) - c * rate, 0.0)
    if stroke > p[P_S_MAX]:
        return -max(k * (stroke - p[P_S_MAX]) + c * rate, 0.0)
    return 0.0


@njit(cache=True)
def generalised_forces(stroke, rate, p1, p2, p):
    """(M, 1/2 M' Sdot^2, cylinder force, friction force, load force, stop force), all on the
    stroke coordinate [kg, N]. Friction is positive along Sdot; load is the force from
    gravity, payload and external force (negative resists extension)."""
    k1, k3, dk3, cos_a3 = stroke_geometry(stroke, p)
    inertia = p[P_I_LINK] + p[P_M_PAYLOAD] * p[P_L_CD] * p[P_L_CD]
    mass = p[P_M_PISTON] + inertia * k3 * k3
    centripetal = inertia * k3 * dk3 * rate * rate           # 1/2 M'(S) Sdot^2
    f_cyl = p[P_A1] * p1 - p[P_A2] * p2
    rel = k3 - k1
    f_fric = (p[P_R_S] * rate + p[P_F_COULOMB] * math.tanh(rate / p[P_V_COULOMB])
              + p[P_R_B] * rel * rel * rate)
    torque = -p[P_SE_G] + p[P_M_PAYLOAD] * GRAVITY_M_PER_S2 * p[P_L_CD] * cos_a3
    f_load = k3 * torque - p[P_F_EXT]
    return mass, centripetal, f_cyl, f_fric, f_load, end_stop_force(stroke, rate, p)


@njit(cache=True)
def stroke_acceleration(stroke, rate, p1, p2, p):
    """d^2 S / dt^2 [m/s^2] from the Lagrange equation above."""
    mass, centripetal, f_cyl, f_fric, f_load, f_stop = generalised_forces(stroke, rate, p1, p2, p)
    return (f_cyl - f_fric + f_load + f_stop - centripetal) / mass

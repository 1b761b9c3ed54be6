"""The limits an MPC design takes from the plant: the speed and acceleration of the move
profile the controller tracks (:class:`MoveLimits`, :func:`plant_move_limits`) and the
command-rate limit a valve with spool dynamics needs (:func:`valve_rate_limit_V_per_sample`).
Why the MPC needs them is in :class:`tlw.design.mpc.MPC`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from tlw.design.base import DesignError
from tlw.design.plant_model import DesignModel
from tlw.plant.layout import pack
from tlw.plant.mechanics import GRAVITY_M_PER_S2, stroke_geometry
from tlw.plant.params import PlantParams

__all__ = ["MoveLimits", "plant_move_limits", "valve_rate_limit_V_per_sample"]


@dataclass(frozen=True)
class MoveLimits:
    """Speed and acceleration of the reference profile the MPC tracks (see :class:`MPC`).

    Parameters
    ----------
    velocity_m_per_s : float
        Largest speed of the profile [m/s].
    acceleration_m_per_s2 : float
        Largest acceleration and deceleration of the profile [m/s^2].
    """

    velocity_m_per_s: float
    acceleration_m_per_s2: float

    def __post_init__(self) -> None:
        for name in ("velocity_m_per_s", "acceleration_m_per_s2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not (
                    math.isfinite(v) and v > 0):
                raise DesignError(f"MoveLimits.{name}: expected a positive number, got {v!r}")
            object.__setattr__(self, name, float(v))


def plant_move_limits(params: PlantParams, fraction: float = 0.5) -> MoveLimits:
    """``fraction`` of what the valve and cylinder can do at full opening, anywhere on the stroke.

    Speed: the no-load steady speed at full opening of the slower direction, from the
    square-root law of the paper's eq 23 through the two metering edges: extending
    ``v^2 = p A1 / (R1 A1^3 + R4 A2^3)``, retracting ``v^2 = p A2 / (R3 A2^3 + R2 A1^3)``
    (3.0 and 1.2 m/s for the paper's valve). Acceleration: at each stroke, the smaller of the
    forces the supply pressure gives each way -- ``p A1 - L`` (accelerating an extension,
    braking a retraction) and ``p A2 + L`` (the reverse) -- less the Coulomb friction, over
    the stroke-equivalent mass ``I_s + (I_0 + m_D l_CD^2) k3^2``, with ``L`` the static load
    against extension (the gravity moment and the payload's weight through
    ``k3 = 1/(l_BC sin phi)``, eq 14, and the external force); the least over the stroke
    (5.0 m/s^2 for the paper's plant, at the shortest stroke).

    Parameters
    ----------
    params : PlantParams
    fraction : float
        In (0, 1].

    Returns
    -------
    MoveLimits
    """
    f = float(fraction)
    if not (0.0 < f <= 1.0):
        raise DesignError(f"fraction: expected a number in (0, 1], got {fraction}")
    cyl, valve, g = params.cylinder, params.valve, params.geometry
    a1, a2, p_s = cyl.area_1_m2, cyl.area_2_m2, params.supply.supply_pressure_Pa
    v_ext = math.sqrt(p_s * a1 / (valve.open_resistance_1_Pa_s2_per_m6 * a1 ** 3
                                  + valve.open_resistance_4_Pa_s2_per_m6 * a2 ** 3))
    v_ret = math.sqrt(p_s * a2 / (valve.open_resistance_3_Pa_s2_per_m6 * a2 ** 3
                                  + valve.open_resistance_2_Pa_s2_per_m6 * a1 ** 3))
    pv = pack(params)
    strokes = np.linspace(g.stroke_min_m, g.stroke_max_m, 49)
    geo = np.array([stroke_geometry(s, pv) for s in strokes])       # (k1, k3, dk3, cos a3)
    k3, cos_a3 = geo[:, 1], geo[:, 3]
    m_d = params.load.payload_kg
    load = (k3 * (params.link.gravity_moment_N_m - m_d * GRAVITY_M_PER_S2 * g.l_cd_m * cos_a3)
            + params.load.external_force_N)
    force = np.minimum(p_s * a1 - load, p_s * a2 + load) - cyl.coulomb_friction_N
    if np.min(force) <= 0:
        raise DesignError(f"params: expected the supply pressure to move the load along the "
                          f"stroke, got {np.min(force):.4g} N to spare")
    mass = cyl.piston_mass_kg + (params.link.inertia_kg_m2 + m_d * g.l_cd_m ** 2) * k3 ** 2
    return MoveLimits(f * min(v_ext, v_ret), f * float(np.min(force / mass)))


_PLANT_ORDER = {"none": 4, "first": 5, "second": 6}   # states of the plant's linearisation


def valve_rate_limit_V_per_sample(design_model: DesignModel) -> float | None:
    """The command-rate limit the valve needs [V per sample] with ``design_model``, or None (see
    :class:`MPC`).

    None when the valve follows the command at once (``spool_model = "none"``, the paper's
    valve) or when the design model carries the spool's states (it has as many states as the
    plant's linearisation with that spool model), so that the MPC predicts the spool's lag
    itself. Otherwise the spool's own full-scale slew: the largest change of its opening in
    one sample after a full-range command step (``2 command_max_V``), from its first- or
    second-order model -- 3.6 V per 1 ms sample for the 5 ms first-order spool, 2.3 V for the
    250 rad/s, 0.7 damping second-order one. A command changing faster is not followed by the
    valve, and the MPC's model, which lacks the spool, would mispredict it.
    """
    valve = design_model.params.valve
    spool = valve.spool_model
    if spool == "none" or design_model.sys_d.nstates >= _PLANT_ORDER[spool]:
        return None
    if spool == "first":
        lag = control.tf([1.0], [valve.spool_time_constant_s, 1.0])
    else:
        w, z = valve.spool_natural_frequency_rad_per_s, valve.spool_damping_ratio
        lag = control.tf([w * w], [1.0, 2.0 * z * w, w * w])
    step = control.step_response(control.c2d(control.ss(lag), design_model.sample_time_s, "zoh"),
                                 T=np.arange(4000) * design_model.sample_time_s).outputs.reshape(-1)
    return float(2.0 * valve.command_max_V * np.max(np.diff(np.r_[0.0, step])))

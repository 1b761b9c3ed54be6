"""Flat layouts shared by the compiled model: the parameter vector and the state vector.

The compiled right-hand side takes the parameters as one float64 vector so that a batch of
variants is a 2-D array (one row a variant). :func:`pack` builds the vector from a validated
:class:`~tlw.plant.params.PlantParams`; the ``P_*`` constants name its slots.
"""

from __future__ import annotations

import numpy as np

from .params import PlantParams

__all__ = ["pack", "N_PARAMS", "STATE_NAMES", "N_STATES", "SPOOL_MODELS", "CAPACITY_MODELS"]

# State vector: stroke S_AB [m], stroke rate [m/s], chamber pressures (gauge) [Pa], spool
# opening (fraction of full travel, -1..1) and its rate [1/s].
STATE_NAMES = ("stroke_m", "stroke_rate_m_per_s", "pressure_1_Pa", "pressure_2_Pa",
               "spool_opening", "spool_rate_per_s")
N_STATES = len(STATE_NAMES)
S, V, P1, P2, XS, XSD = range(N_STATES)

SPOOL_MODELS = {"none": 0.0, "first": 1.0, "second": 2.0}
CAPACITY_MODELS = {"constant": 0.0, "stroke": 1.0}

PARAMETER_FIELDS = (
    # geometry
    ("L_AC", "geometry", "l_ac_m"), ("L_BC", "geometry", "l_bc_m"), ("L_CD", "geometry", "l_cd_m"),
    ("TAU", "geometry", "tau_rad"), ("S_MIN", "geometry", "stroke_min_m"),
    ("S_MAX", "geometry", "stroke_max_m"),
    # cylinder
    ("A1", "cylinder", "area_1_m2"), ("A2", "cylinder", "area_2_m2"),
    ("M_PISTON", "cylinder", "piston_mass_kg"), ("R_S", "cylinder", "viscous_friction_N_s_per_m"),
    ("F_COULOMB", "cylinder", "coulomb_friction_N"), ("V_COULOMB", "cylinder", "coulomb_velocity_m_per_s"),
    ("R_L", "cylinder", "leakage_resistance_Pa_s_per_m3"), ("K_STOP", "cylinder", "stop_stiffness_N_per_m"),
    ("C_STOP", "cylinder", "stop_damping_N_s_per_m"),
    # chambers
    ("CAP_MODEL", "chambers", "capacity_model"), ("C1", "chambers", "capacity_1_m3_per_Pa"),
    ("C2", "chambers", "capacity_2_m3_per_Pa"), ("BETA", "chambers", "bulk_modulus_Pa"),
    ("V_DEAD1", "chambers", "dead_volume_1_m3"), ("V_DEAD2", "chambers", "dead_volume_2_m3"),
    ("P_GAS", "chambers", "gas_release_pressure_Pa"),
    # link and load
    ("I_LINK", "link", "inertia_kg_m2"), ("R_B", "link", "joint_friction_N_m_s"),
    ("SE_G", "link", "gravity_moment_N_m"), ("M_PAYLOAD", "load", "payload_kg"),
    ("F_EXT", "load", "external_force_N"),
    # valve
    ("U_MAX", "valve", "command_max_V"), ("U_DEAD", "valve", "dead_zone_V"),
    ("R_OPEN1", "valve", "open_resistance_1_Pa_s2_per_m6"),
    ("R_OPEN2", "valve", "open_resistance_2_Pa_s2_per_m6"),
    ("R_OPEN3", "valve", "open_resistance_3_Pa_s2_per_m6"),
    ("R_OPEN4", "valve", "open_resistance_4_Pa_s2_per_m6"),
    ("R_LEAK_VALVE", "valve", "leakage_resistance_Pa_s_per_m3"),
    ("DP_TRANSITION", "valve", "transition_pressure_Pa"),
    ("SPOOL_MODEL", "valve", "spool_model"), ("T_SPOOL", "valve", "spool_time_constant_s"),
    ("W_SPOOL", "valve", "spool_natural_frequency_rad_per_s"), ("Z_SPOOL", "valve", "spool_damping_ratio"),
    # pipes and supply
    ("R_P1", "pipes", "resistance_1_Pa_s_per_m3"), ("R_P2", "pipes", "resistance_2_Pa_s_per_m3"),
    ("P_SUPPLY", "supply", "supply_pressure_Pa"), ("P_TANK", "supply", "tank_pressure_Pa"),
    ("P_ATM", "supply", "atmospheric_pressure_Pa"),
)
N_PARAMS = len(PARAMETER_FIELDS)
for _i, (_name, _, _) in enumerate(PARAMETER_FIELDS):
    globals()["P_" + _name] = _i
__all__ += ["P_" + name for name, _, _ in PARAMETER_FIELDS]

PARAMETER_ENCODINGS = {"capacity_model": CAPACITY_MODELS, "spool_model": SPOOL_MODELS}


def pack(params: PlantParams) -> np.ndarray:
    """The parameter vector of one variant ``params``, shape (N_PARAMS,), in SI units."""
    out = np.empty(N_PARAMS)
    for i, (_, section, key) in enumerate(PARAMETER_FIELDS):
        value = getattr(getattr(params, section), key)
        out[i] = PARAMETER_ENCODINGS[key][value] if key in PARAMETER_ENCODINGS else value
    return out

"""The physical parameters a grey-box fit may free: short names, units, and where they live.

Each short name maps to one or more fields of :class:`~tlw.plant.params.PlantParams` and to
their slots in the compiled parameter vector (:mod:`tlw.plant.layout`). A free parameter has
one value ``v`` [SI]; every field it drives is set to ``coef * v``:

- a plain parameter drives one field with ``coef = 1``;
- a tied pair (``"extend"`` = R_1 with R_4, ``"retract"`` = R_2 with R_3, ``"capacity"`` =
  C_1 with C_2) reports the first field and keeps the ratio the pair has in the initial set,
  so a pair that is equal there (the paper's R_1 = R_4, R_2 = R_3, C_1 = C_2) stays equal;
- ``"equivalent_mass"`` is the inflated mass on the stroke at mid-stroke,
  M = I_s + I_0 k3(S_mid)^2 [kg] (see :mod:`tlw.plant.mechanics`), and scales I_s and I_0
  together, keeping their ratio.

>>> from tlw.plant import load_params
>>> [f.name for f in resolve_free(("extend", "viscous_friction"), load_params())]
['extend', 'viscous_friction']
>>> round(resolve_free(("equivalent_mass",), load_params())[0].initial, 1)
861.1
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tlw.identify.experiment import IdentificationError
from tlw.plant import layout as L
from tlw.plant.kinematics import stroke_ratios
from tlw.plant.params import PlantParams
from tlw.plant.frozen_mapping import FrozenMapping
from tlw.plant.key_names import has_unit

__all__ = ["FREE_PARAMETERS", "FreeParameter", "resolve_free", "apply_to_params", "unit_key",
           "unit_keyed", "name_from_unit_key",
           "apply_to_vector"]

_R = "Pa s^2/m^6"
_OPEN = {i: ("valve", f"open_resistance_{i}_Pa_s2_per_m6", getattr(L, f"P_R_OPEN{i}"))
         for i in range(1, 5)}
_C1 = ("chambers", "capacity_1_m3_per_Pa", L.P_C1)
_C2 = ("chambers", "capacity_2_m3_per_Pa", L.P_C2)
_MASS = ("cylinder", "piston_mass_kg", L.P_M_PISTON)
_INERTIA = ("link", "inertia_kg_m2", L.P_I_LINK)

#: short name -> (unit, the (section, key, slot) fields it drives, description)
FREE_PARAMETERS = FrozenMapping({
    **{f"open_resistance_{i}": (_R, (_OPEN[i],), f"full-opening resistance R_{i} of valve edge {i}")
       for i in range(1, 5)},
    "extend": (_R, (_OPEN[1], _OPEN[4]), "R_1 with R_4 tied (P->A, B->T: extension)"),
    "retract": (_R, (_OPEN[2], _OPEN[3]), "R_2 with R_3 tied (A->T, P->B: retraction)"),
    "dead_zone_V": ("V", (("valve", "dead_zone_V", L.P_U_DEAD),), "half-width of the dead zone"),
    "valve_leakage": ("Pa s/m^3", (("valve", "leakage_resistance_Pa_s_per_m3", L.P_R_LEAK_VALVE),),
                      "laminar leakage resistance of a closed valve edge"),
    "capacity_1": ("m^3/Pa", (_C1,), "capacity C_1 (constant-capacity model)"),
    "capacity_2": ("m^3/Pa", (_C2,), "capacity C_2 (constant-capacity model)"),
    "capacity": ("m^3/Pa", (_C1, _C2), "C_1 with C_2 tied (constant-capacity model)"),
    "bulk_modulus": ("Pa", (("chambers", "bulk_modulus_Pa", L.P_BETA),),
                     "effective bulk modulus (stroke capacity model)"),
    "leakage_resistance": ("Pa s/m^3", (("cylinder", "leakage_resistance_Pa_s_per_m3", L.P_R_L),),
                           "internal leakage resistance R_l across the piston"),
    "viscous_friction": ("N s/m", (("cylinder", "viscous_friction_N_s_per_m", L.P_R_S),),
                         "viscous friction R_s of the piston"),
    "coulomb_friction": ("N", (("cylinder", "coulomb_friction_N", L.P_F_COULOMB),),
                         "Coulomb friction SE_q of the piston"),
    "piston_mass": ("kg", (_MASS,), "inflated piston mass I_s"),
    "link_inertia": ("kg m^2", (_INERTIA,), "inflated inertia I_0 of link CD about C"),
    "equivalent_mass": ("kg", (_MASS, _INERTIA), "I_s + I_0 k3^2 at mid-stroke, ratio kept"),
    "gravity_moment": ("N m", (("link", "gravity_moment_N_m", L.P_SE_G),),
                       "gravity and external moment SE_g about C"),
})

def _suffix(unit: str) -> str:
    """A unit written for people as a key suffix: ``Pa s^2/m^6`` -> ``Pa_s2_per_m6``."""
    parts = [" ".join(p.split()).replace("^", "").replace(" ", "_") for p in unit.split("/")]
    return "_per_".join(parts)


def unit_key(name: str) -> str:
    """The key of free parameter ``name`` in files: its name with its unit, as the naming rule
    of :mod:`tlw.plant.key_names` wants (``extend`` -> ``extend_Pa_s2_per_m6``).

    >>> unit_key("extend"), unit_key("coulomb_friction"), unit_key("dead_zone_V")
    ('extend_Pa_s2_per_m6', 'coulomb_friction_N', 'dead_zone_V')
    """
    if has_unit(name):
        return name
    if name not in FREE_PARAMETERS:
        raise IdentificationError(f"free parameter: expected one of {sorted(FREE_PARAMETERS)} "
                                  f"or a name with its unit, got {name!r}")
    return f"{name}_{_suffix(FREE_PARAMETERS[name][0])}"


def unit_keyed(table) -> dict:
    """``table`` (free parameter name -> value) keyed with :func:`unit_key`."""
    return {unit_key(name): value for name, value in table.items()}


def name_from_unit_key(key: str) -> str:
    """The free parameter a file's key names: ``extend_Pa_s2_per_m6`` (or plain ``extend``)
    -> ``extend``; :class:`IdentificationError` for a key that names none."""
    if key in FREE_PARAMETERS:
        return key
    for name in FREE_PARAMETERS:
        if unit_key(name) == key:
            return name
    if has_unit(key):
        return key               # an estimate named with its unit already
    raise IdentificationError(f"{key!r}: not a free parameter (expected one of "
                              f"{sorted(unit_key(n) for n in FREE_PARAMETERS)})")


_CONSTANT_ONLY = {"capacity_1", "capacity_2", "capacity"}
_STROKE_ONLY = {"bulk_modulus"}


@dataclass(frozen=True)
class FreeParameter:
    """One free parameter: its value v [SI] sets field j of the plant to ``coefs[j] * v``.

    Attributes
    ----------
    name, unit : str
        Short name (a key of :data:`FREE_PARAMETERS`) and SI unit of v.
    fields : tuple of (section, key, slot)
        The plant fields v drives, with their slots in the packed parameter vector.
    coefs : tuple of float
        Field j is ``coefs[j] * v``.
    initial : float
        Initial value v0 [SI], from the initial parameter set.
    """

    name: str
    unit: str
    fields: tuple[tuple[str, str, int], ...]
    coefs: tuple[float, ...]
    initial: float


def resolve_free(names, params0: PlantParams) -> tuple[FreeParameter, ...]:
    """The free parameters named in ``names`` with their initial values from ``params0``.

    Raises :class:`IdentificationError` for an unknown or repeated name, two names that drive
    the same field, a capacity name that does not fit the capacity model of ``params0``, or an
    initial value of zero (the fit works on log(v / v0)).
    """
    if isinstance(names, str) or not names:
        raise IdentificationError(f"free: expected a non-empty tuple of parameter names, got {names!r}")
    out, taken = [], {}
    for name in names:
        if name not in FREE_PARAMETERS:
            raise IdentificationError(f"free: unknown parameter {name!r}; expected some of "
                                      f"{sorted(FREE_PARAMETERS)}")
        model = params0.chambers.capacity_model
        if (name in _CONSTANT_ONLY and model != "constant") or (name in _STROKE_ONLY and model != "stroke"):
            raise IdentificationError(f"free: {name!r} does not apply to capacity_model {model!r} "
                                      f"of the initial parameters")
        unit, fields, _ = FREE_PARAMETERS[name]
        for f in fields:
            if f[2] in taken:
                raise IdentificationError(f"free: {name!r} and {taken[f[2]]!r} both set [{f[0]}] {f[1]}")
            taken[f[2]] = name
        values = [float(getattr(getattr(params0, sec), key)) for sec, key, _ in fields]
        if name == "equivalent_mass":
            g = params0.geometry
            k3 = float(stroke_ratios(g, g.mid_stroke_m).k3)
            initial = values[0] + values[1] * k3 * k3
        else:
            initial = values[0]
        if initial == 0.0 or any(v == 0.0 for v in values):
            raise IdentificationError(f"free: {name!r} is 0 in the initial parameters; the fit "
                                      f"varies log(v / v0) and needs a non-zero start")
        out.append(FreeParameter(name, unit, fields, tuple(v / initial for v in values), initial))
    return tuple(out)


def apply_to_vector(base: np.ndarray, free: tuple[FreeParameter, ...], values) -> np.ndarray:
    """A copy of the packed parameter vector ``base`` (N_PARAMS,) with the free values set."""
    p = np.array(base, dtype=float)
    for fp, v in zip(free, values):
        for (_, _, slot), c in zip(fp.fields, fp.coefs):
            p[slot] = c * float(v)
    return p


def apply_to_params(params0: PlantParams, free: tuple[FreeParameter, ...], values) -> PlantParams:
    """``params0`` with the free values set (validated again by :meth:`PlantParams.replace`)."""
    sections: dict[str, dict[str, float]] = {}
    for fp, v in zip(free, values):
        for (sec, key, _), c in zip(fp.fields, fp.coefs):
            sections.setdefault(sec, {})[key] = c * float(v)
    params = params0
    for sec, vals in sections.items():
        params = params.replace(sec, **vals)
    return params

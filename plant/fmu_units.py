"""The units an FMU declares for the variables mapped onto the workbench's SI quantities.

Each workbench quantity has an SI unit: the inputs and outputs theirs (``command_V``: V,
``stroke_m``: m, ...), a parameter the one its key ends in (``load.payload_kg``: kg,
``cylinder.viscous_friction_N_s_per_m``: N.s/m; a few keys are dimensionless). An FMU variable
declares its unit in its ``unit`` attribute or in that of its ``declaredType``.
:func:`resolve_unit` gives the factor from the FMU's unit to the SI one: 1 for the SI unit or
no declared unit (taken as SI), the exact factor of :data:`CONVERTIBLE` for a known unit
(mm, bar, kN, g, ...), and an error for any other.

>>> resolve_unit("mm", "m")
0.001
>>> resolve_unit("bar", "Pa")
100000.0
"""

from __future__ import annotations

import math

__all__ = ["SIGNAL_UNITS", "CONVERTIBLE", "UnitMismatch", "si_unit_of_key", "declared_unit",
           "normalise", "resolve_unit"]

#: The SI unit of each workbench input and output.
SIGNAL_UNITS = {"command_V": "V", "external_force_N": "N", "stroke_m": "m",
                "stroke_rate_m_per_s": "m/s", "pressure_1_Pa": "Pa", "pressure_2_Pa": "Pa"}

# SI unit (FMI spelling, as the workbench's own FMU declares it) of each key suffix, longest
# suffix first so that "_N_s_per_m" wins over "_m".
_SUFFIX_UNITS = (
    ("_Pa_s2_per_m6", "Pa.s2/m6"), ("_Pa_s_per_m3", "Pa.s/m3"), ("_rad_per_s", "rad/s"),
    ("_m3_per_Pa", "m3/Pa"), ("_N_s_per_m", "N.s/m"), ("_m_per_s", "m/s"), ("_N_per_m", "N/m"),
    ("_N_m_s", "N.m.s"), ("_kg_m2", "kg.m2"), ("_N_m", "N.m"), ("_rad", "rad"), ("_m2", "m2"),
    ("_m3", "m3"), ("_Pa", "Pa"), ("_kg", "kg"), ("_V", "V"), ("_N", "N"), ("_s", "s"),
    ("_m", "m"),
)
#: Keys without a unit (a ratio, and the encoded model choices).
_DIMENSIONLESS = ("spool_damping_ratio", "capacity_model", "spool_model")
#: Spellings of "no unit" an FMU may declare for a dimensionless quantity.
_NO_UNIT = ("", "1", "-")

#: SI unit -> {FMU unit: exact factor to SI}. Small on purpose: anything else needs an
#: explicit scale in the map.
CONVERTIBLE: dict[str, dict[str, float]] = {
    "m": {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "um": 1e-6, "km": 1e3},
    "m/s": {"mm/s": 1e-3, "cm/s": 1e-2},
    "N": {"mN": 1e-3, "daN": 1e1, "kN": 1e3, "MN": 1e6},
    "Pa": {"hPa": 1e2, "mbar": 1e2, "kPa": 1e3, "bar": 1e5, "MPa": 1e6, "GPa": 1e9,
           "N/m2": 1.0, "N/mm2": 1e6},
    "V": {"mV": 1e-3, "kV": 1e3},
    "kg": {"g": 1e-3, "t": 1e3},
    "s": {"ms": 1e-3},
    "rad": {"deg": math.pi / 180},
    "rad/s": {"deg/s": math.pi / 180},
    "m2": {"mm2": 1e-6, "cm2": 1e-4},
    "m3": {"mm3": 1e-9, "cm3": 1e-6, "l": 1e-3, "L": 1e-3, "dm3": 1e-3},
    "N/m": {"N/mm": 1e3, "kN/m": 1e3, "kN/mm": 1e6},
    "N.s/m": {"N.s/mm": 1e3, "kN.s/m": 1e3},
    "N.m": {"kN.m": 1e3, "Nm": 1.0},
    "m3/Pa": {"m3/bar": 1e-5},
}


class UnitMismatch(ValueError):
    """An FMU unit that is neither the SI unit nor convertible to it."""


def si_unit_of_key(key: str) -> str | None:
    """The SI unit of the parameter ``key`` (``section.key`` or ``key``); None: dimensionless.

    >>> si_unit_of_key("load.payload_kg"), si_unit_of_key("valve.spool_damping_ratio")
    ('kg', None)
    """
    name = key.rsplit(".", 1)[-1]
    if name in _DIMENSIONLESS:
        return None
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    raise UnitMismatch(f"parameter {key!r}: no SI unit for its suffix")


def declared_unit(variable) -> str | None:
    """The unit the fmpy ``ScalarVariable`` ``variable`` declares: its own, else its declared
    type's; None when neither declares one."""
    unit = getattr(variable, "unit", None)
    if not unit and getattr(variable, "declaredType", None) is not None:
        unit = getattr(variable.declaredType, "unit", None)
    return unit or None


def normalise(unit: str) -> str:
    """``unit`` with its product signs written as FMI's "." and exponents without "^"
    ("N*m" -> "N.m", "m^3" -> "m3")."""
    return unit.strip().replace("*", ".").replace("\u00b7", ".").replace("^", "").replace(" ", "")


def resolve_unit(fmu_unit: str | None, si_unit: str | None) -> float:
    """Factor from ``fmu_unit`` to ``si_unit`` (SI value = factor * FMU value).

    ``fmu_unit`` None (not declared) is taken as SI; ``si_unit`` None means dimensionless.
    Raises :class:`UnitMismatch` for a unit neither SI nor in :data:`CONVERTIBLE`.
    """
    if fmu_unit is None:
        return 1.0
    unit = normalise(fmu_unit)
    if si_unit is None:
        if unit in _NO_UNIT:
            return 1.0
        raise UnitMismatch(f"declared in {fmu_unit!r}; expected no unit (dimensionless)")
    if unit == si_unit:
        return 1.0
    table = CONVERTIBLE.get(si_unit, {})
    if unit in table:
        return table[unit]
    known = f" or one of {', '.join(table)}" if table else ""
    raise UnitMismatch(f"declared in {fmu_unit!r}; expected {si_unit}{known}")

"""Axis labels of the workbench's figures: the quantity in words and its unit, written once.

Every figure names its axes from :data:`QUANTITIES` (column name -> :class:`Quantity`: what it
is, the unit it is drawn in, the factor from the column's SI unit to that unit), never with the
raw column name. A column the table does not know is named from its unit suffix
(``"rod_velocity_m_per_s"`` -> ``"rod velocity [m/s]"``); a name without one gets
``[a.u.]`` (arbitrary units), so that no axis is left without a unit.

>>> axis_label("stroke_m"), axis_label("pressure_1_Pa"), axis_label("y_m")
('stroke S_AB [m]', 'chamber pressure p1 [MPa]', 'y [m]')
>>> deviation_label("stroke_m", "mm")
'stroke deviation from the operating point [mm]'
>>> quantity("pressure_1_Pa").scale
1e-06
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .errors import StandDataError
from .units import UNIT_SUFFIXES, column_unit
from .frozen_mapping import FrozenMapping

__all__ = ["Quantity", "QUANTITIES", "TIME_LABEL", "quantity", "axis_label", "deviation_label"]


@dataclass(frozen=True)
class Quantity:
    """A drawn quantity: its name in words (with its symbol), unit and scale.

    Attributes
    ----------
    name : str
        What it is, in words, with its symbol: ``"stroke S_AB"``.
    unit : str
        The unit it is drawn in: ``"MPa"``.
    scale : float
        Drawn value = ``scale`` * value in the column's SI unit (1e-6 for Pa -> MPa).
    deviation_name : str
        The words before "deviation from the operating point"; default ``name``.
    """

    name: str
    unit: str
    scale: float = 1.0
    deviation_name: str = ""

    @property
    def label(self) -> str:
        """``"name [unit]"``."""
        return f"{self.name} [{self.unit}]"

    def drawn(self, values) -> np.ndarray:
        """``values`` (SI unit of the column) in the drawn unit."""
        return self.scale * np.asarray(values, dtype=float)


def _q(name: str, unit: str, scale: float = 1.0, deviation_name: str = "") -> Quantity:
    return Quantity(name, unit, scale, deviation_name or name)


#: The workbench's columns and how their axes are named (see the module docstring).
QUANTITIES: Mapping[str, Quantity] = FrozenMapping({
    "time_s": _q("time t", "s", deviation_name="time"),
    "command_V": _q("valve command u", "V", deviation_name="valve command"),
    "stroke_m": _q("stroke S_AB", "m", deviation_name="stroke"),
    "piston_position_m": _q("piston position from the retracted end", "m",
                            deviation_name="piston position"),
    "supply_pressure_Pa": _q("supply pressure p_s", "MPa", 1e-6),
    "pressure_1_Pa": _q("chamber pressure p1", "MPa", 1e-6),
    "pressure_2_Pa": _q("chamber pressure p2", "MPa", 1e-6),
    "force_N": _q("rod force F", "kN", 1e-3, deviation_name="rod force"),
    "piston_velocity_m_per_s": _q("piston velocity v_s", "m/s", deviation_name="piston velocity"),
    "stroke_rate_m_per_s": _q("piston velocity v_s", "m/s", deviation_name="piston velocity"),
    "v_D_m_per_s": _q("end-point velocity v_D", "m/s", deviation_name="end-point velocity"),
    "x_D_m": _q("end-point placement x_D", "m", deviation_name="end-point placement"),
    "placement_D_m": _q("end-point placement x_D", "m", deviation_name="end-point placement"),
    "alpha1_deg": _q("cylinder angle alpha1", "deg", deviation_name="cylinder angle"),
})

#: The time axis of every time plot.
TIME_LABEL = QUANTITIES["time_s"].label

_SUFFIXES_LONGEST_FIRST = sorted(UNIT_SUFFIXES, key=len, reverse=True)


def quantity(column: str) -> Quantity:
    """The :class:`Quantity` of a column: from :data:`QUANTITIES`, else from its unit suffix.

    >>> quantity("rod_velocity_m_per_s").label, quantity("u").label
    ('rod velocity [m/s]', 'u [a.u.]')
    """
    known = QUANTITIES.get(column)
    if known is not None:
        return known
    try:
        unit = column_unit(column)
    except StandDataError:
        words = str(column).replace("_", " ").strip() or "signal"
        return _q(words, "a.u.")
    suffix = next(s for s in _SUFFIXES_LONGEST_FIRST if column.endswith("_" + s))
    return _q(column[:-len(suffix) - 1].replace("_", " "), unit)


def _wrapped(text: str, width: int | None) -> str:
    return text if width is None else textwrap.fill(text, width)


def axis_label(column: str, *, width: int | None = None) -> str:
    """``"quantity [unit]"`` of a column, wrapped to ``width`` characters if given."""
    return _wrapped(quantity(column).label, width)


def deviation_label(column: str, unit: str | None = None, *, width: int | None = None) -> str:
    """The label of a column drawn as its deviation from the operating point.

    ``unit`` is the drawn unit (default the quantity's); the caller scales the values to it.
    ``width`` wraps the label at that many characters (default: no wrapping).
    """
    q = quantity(column)
    return _wrapped(f"{q.deviation_name} deviation from the operating point [{unit or q.unit}]",
                    width)

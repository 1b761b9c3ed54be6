"""Units of stand data: the column-name suffixes, the unit table and foreign-CSV mappings.

Every column of a tlw stand-data record ends in its SI unit (:data:`UNIT_SUFFIXES`,
:func:`column_unit`). A CSV written by another stand is read through a :class:`ColumnMapping`
that names its columns, their units (converted to SI with :data:`UNITS`) and its CSV dialect;
:func:`~tlw.plant.standdata.read_stand_csv` does the reading. All four names are also
importable from :mod:`tlw.plant.standdata`.

>>> UNITS["bar"], column_unit("force_N")
(('Pa', 100000.0), 'N')
"""

from __future__ import annotations

import codecs
import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import StandDataError
from .frozen_mapping import FrozenMapping

__all__ = ["UNIT_SUFFIXES", "UNITS", "ColumnMapping", "column_unit"]

#: Column-name suffixes and the SI unit each stands for; every column name ends in one.
UNIT_SUFFIXES: Mapping[str, str] = FrozenMapping({
    "s": "s", "Hz": "Hz", "V": "V", "A": "A", "Pa": "Pa", "Pa_per_s": "Pa/s",
    "m": "m", "m_per_s": "m/s", "m_per_s2": "m/s^2", "m2": "m^2", "m3": "m^3",
    "m3_per_s": "m^3/s", "rad": "rad", "rad_per_s": "rad/s", "rad_per_s2": "rad/s^2",
    "N": "N", "N_m": "N m", "kg": "kg", "W": "W", "J": "J", "K": "K",
    "au": "au",   # arbitrary units: a measured data set that states none (scaled signals)
})

_LBF_N = 0.45359237 * 9.80665          # pound-force, exact by definition [N]

#: Units a foreign CSV may use: unit -> (SI unit, factor to SI).
UNITS: Mapping[str, tuple[str, float]] = FrozenMapping({
    "s": ("s", 1.0), "ms": ("s", 1e-3), "us": ("s", 1e-6), "\u00b5s": ("s", 1e-6),
    "\u03bcs": ("s", 1e-6), "min": ("s", 60.0), "h": ("s", 3600.0),
    "Pa": ("Pa", 1.0), "hPa": ("Pa", 1e2), "kPa": ("Pa", 1e3), "MPa": ("Pa", 1e6),
    "bar": ("Pa", 1e5), "mbar": ("Pa", 1e2), "psi": ("Pa", _LBF_N / 0.0254 ** 2),
    "m": ("m", 1.0), "cm": ("m", 1e-2), "mm": ("m", 1e-3), "um": ("m", 1e-6),
    "\u00b5m": ("m", 1e-6), "\u03bcm": ("m", 1e-6), "in": ("m", 0.0254),
    "N": ("N", 1.0), "kN": ("N", 1e3), "lbf": ("N", _LBF_N),
    "V": ("V", 1.0), "mV": ("V", 1e-3), "A": ("A", 1.0), "mA": ("A", 1e-3),
    "m/s": ("m/s", 1.0), "mm/s": ("m/s", 1e-3),
    "rad": ("rad", 1.0), "deg": ("rad", math.pi / 180.0),
    "rad/s": ("rad/s", 1.0), "deg/s": ("rad/s", math.pi / 180.0),
    "m^3/s": ("m^3/s", 1.0), "l/min": ("m^3/s", 1e-3 / 60.0), "L/min": ("m^3/s", 1e-3 / 60.0),
    "Hz": ("Hz", 1.0), "kHz": ("Hz", 1e3),
    "au": ("au", 1.0),
})

_SUFFIXES_LONGEST_FIRST = sorted(UNIT_SUFFIXES, key=len, reverse=True)
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


# ----------------------------------------------------------------------------------------------
# Column names


def column_unit(name: str) -> str:
    """The SI unit of a column, from its name's suffix.

    Parameters
    ----------
    name : str
        A column name such as ``"pressure_1_Pa"``.

    Returns
    -------
    str
        The unit, e.g. ``"Pa"``; the longest matching suffix wins (``"m/s"`` for
        ``"velocity_m_per_s"``).

    Raises
    ------
    StandDataError
        The name does not end in a known unit suffix.

    >>> column_unit("pressure_1_Pa"), column_unit("rod_velocity_m_per_s")
    ('Pa', 'm/s')
    """
    unit = suffix_unit(name)
    if unit is None:
        raise StandDataError(f"column {name!r}: {suffix_expectation()}, got {name!r}")
    return unit


def suffix_unit(name: str) -> str | None:
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        return None
    for suffix in _SUFFIXES_LONGEST_FIRST:
        if name.endswith("_" + suffix) and len(name) > len(suffix) + 1:
            return UNIT_SUFFIXES[suffix]
    return None


def suffix_expectation() -> str:
    listed = ", ".join("_" + s for s in UNIT_SUFFIXES)
    return f"expected a name of letters, digits and '_' ending in a unit suffix ({listed})"


# ----------------------------------------------------------------------------------------------
# Foreign CSVs


def _unit_list() -> str:
    return ", ".join(UNITS)


@dataclass(frozen=True)
class ColumnMapping:
    """How to read a CSV written by another stand: columns, units and CSV dialect.

    Parameters
    ----------
    columns : mapping
        Foreign column name -> ``(tlw column name, foreign unit)``, e.g.
        ``{"p_A [bar]": ("pressure_1_Pa", "bar")}``. Foreign columns not listed are ignored.
        Units are converted to SI with :data:`UNITS`. The time column may be listed here
        (mapped to ``time_s``) or given as `time_column`.
    time_column : str, optional
        Foreign name of the time column, if not in `columns`.
    time_unit : str, optional
        Unit of `time_column` (default ``"s"``).
    delimiter : str, optional
        Field separator, one character (default ``","``).
    decimal : {".", ","}, optional
        Decimal mark (default ``"."``).
    comment : str, optional
        Lines starting with this character are skipped, as is the rest of a line after it.
    skip_rows : int, optional
        Lines to skip before the header line (default 0).
    encoding : str, optional
        Text encoding of the file (default UTF-8).

    Raises
    ------
    StandDataError
        Unknown unit, a unit that does not fit the tlw column, duplicated targets, no or two
        time columns, or a bad dialect setting.

    >>> m = ColumnMapping.from_dict({"delimiter": ";", "columns": {
    ...     "t [ms]": ["time_s", "ms"], "p_A [bar]": ["pressure_1_Pa", "bar"]}})
    >>> m.entries
    (('t [ms]', 'time_s', 'ms'), ('p_A [bar]', 'pressure_1_Pa', 'bar'))
    """

    columns: Mapping[str, tuple[str, str]]
    time_column: str | None = None
    time_unit: str | None = None
    delimiter: str = ","
    decimal: str = "."
    comment: str | None = None
    skip_rows: int = 0
    encoding: str = "utf-8"

    def __post_init__(self) -> None:
        if not isinstance(self.columns, Mapping) or not self.columns:
            raise StandDataError(f"mapping columns: expected a non-empty mapping of foreign "
                                 f"name -> (tlw name, unit), got {self.columns!r}")
        columns: dict[str, tuple[str, str]] = {}
        targets: dict[str, str] = {}
        for foreign, spec in self.columns.items():
            where = f"mapping columns[{foreign!r}]"
            if not isinstance(foreign, str) or not foreign.strip():
                raise StandDataError(f"mapping columns: expected non-empty foreign column "
                                     f"names, got {foreign!r}")
            if (not isinstance(spec, (tuple, list)) or len(spec) != 2
                    or not all(isinstance(s, str) for s in spec)):
                raise StandDataError(f"{where}: expected (tlw column name, unit), got {spec!r}")
            target, unit = spec
            _check_target(target, unit, where)
            if target in targets:
                raise StandDataError(f"{where}: column {target!r} is already mapped from "
                                     f"{targets[target]!r}")
            targets[target] = foreign
            columns[foreign.strip()] = (target, unit)
        entries = [(f, t, u) for f, (t, u) in columns.items()]
        if self.time_column is not None:
            if not isinstance(self.time_column, str) or not self.time_column.strip():
                raise StandDataError(f"mapping time_column: expected a foreign column name, "
                                     f"got {self.time_column!r}")
            if "time_s" in targets:
                raise StandDataError(f"mapping time_column: {self.time_column!r} given, but "
                                     f"{targets['time_s']!r} is already mapped to 'time_s'")
            if self.time_column.strip() in columns:
                raise StandDataError(f"mapping time_column: {self.time_column!r} is also "
                                     "listed in columns")
            unit = "s" if self.time_unit is None else self.time_unit
            _check_target("time_s", unit, "mapping time_unit")
            entries.insert(0, (self.time_column.strip(), "time_s", unit))
        else:
            if self.time_unit is not None:
                raise StandDataError(f"mapping time_unit: {self.time_unit!r} given without "
                                     "time_column")
            if "time_s" not in targets:
                raise StandDataError("mapping: no time column; give time_column or map a "
                                     "column to 'time_s'")
            entries.sort(key=lambda e: e[1] != "time_s")
        if not isinstance(self.delimiter, str) or len(self.delimiter) != 1 \
                or self.delimiter in "\r\n\"":
            raise StandDataError(f"mapping delimiter: expected one character, got "
                                 f"{self.delimiter!r}")
        if self.decimal not in (".", ","):
            raise StandDataError(f"mapping decimal: expected '.' or ',', got {self.decimal!r}")
        if self.decimal == self.delimiter:
            raise StandDataError(f"mapping decimal: {self.decimal!r} is also the delimiter")
        if self.comment is not None and (not isinstance(self.comment, str)
                                         or len(self.comment) != 1
                                         or self.comment in (self.delimiter, self.decimal)):
            raise StandDataError(f"mapping comment: expected one character other than the "
                                 f"delimiter and decimal mark, got {self.comment!r}")
        if isinstance(self.skip_rows, bool) or not isinstance(self.skip_rows, int) \
                or self.skip_rows < 0:
            raise StandDataError(f"mapping skip_rows: expected a non-negative integer, got "
                                 f"{self.skip_rows!r}")
        try:
            codecs.lookup(self.encoding)
        except (LookupError, TypeError):
            raise StandDataError(f"mapping encoding: expected a text encoding such as "
                                 f"'utf-8', got {self.encoding!r}") from None
        object.__setattr__(self, "columns", FrozenMapping(columns))
        object.__setattr__(self, "_entries", tuple(entries))

    @property
    def entries(self) -> tuple[tuple[str, str, str], ...]:
        """``(foreign name, tlw name, foreign unit)`` per column read, time first."""
        return self._entries  # type: ignore[attr-defined, no-any-return]

    _KEYS = ("columns", "time_column", "time_unit", "delimiter", "decimal", "comment",
             "skip_rows", "encoding")

    @classmethod
    def from_dict(cls, settings: Mapping[str, Any]) -> ColumnMapping:
        """A mapping from a dict as read from TOML or JSON.

        Parameters
        ----------
        settings : mapping
            The keyword arguments of :class:`ColumnMapping`; each `columns` value is
            ``[tlw name, unit]`` or ``{"name": tlw name, "unit": unit}``.

        Returns
        -------
        ColumnMapping

        Raises
        ------
        StandDataError
            Unknown keys or malformed values.
        """
        if not isinstance(settings, Mapping):
            raise StandDataError(f"mapping: expected a table of settings, got "
                                 f"{type(settings).__name__}")
        unknown = [k for k in settings if k not in cls._KEYS]
        if unknown:
            raise StandDataError(f"mapping: unknown key(s) {', '.join(map(repr, unknown))} "
                                 f"(allowed: {', '.join(cls._KEYS)})")
        if "columns" not in settings:
            raise StandDataError("mapping: missing key 'columns'")
        raw = settings["columns"]
        if not isinstance(raw, Mapping):
            raise StandDataError(f"mapping columns: expected a table, got {type(raw).__name__}")
        columns = {}
        for foreign, spec in raw.items():
            if isinstance(spec, Mapping):
                if set(spec) != {"name", "unit"}:
                    raise StandDataError(f"mapping columns[{foreign!r}]: expected keys 'name' "
                                         f"and 'unit', got {sorted(spec)}")
                spec = (spec["name"], spec["unit"])
            columns[foreign] = tuple(spec) if isinstance(spec, (list, tuple)) else spec
        return cls(**{**settings, "columns": columns})

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> ColumnMapping:
        """A mapping from the TOML file ``path`` with the keys of :meth:`from_dict`."""
        p = Path(path)
        try:
            with p.open("rb") as f:
                settings = tomllib.load(f)
        except OSError as exc:
            raise StandDataError(f"{p}: cannot read the mapping: {exc.strerror or exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise StandDataError(f"{p}: not valid TOML: {exc}") from exc
        return cls.from_dict(settings)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict that :meth:`from_dict` reads back (TOML/JSON-able)."""
        out: dict[str, Any] = {"columns": {f: [t, u] for f, (t, u) in self.columns.items()}}
        if self.time_column is not None:
            out["time_column"] = self.time_column
            out["time_unit"] = "s" if self.time_unit is None else self.time_unit
        out.update(delimiter=self.delimiter, decimal=self.decimal, skip_rows=self.skip_rows,
                   encoding=self.encoding)
        if self.comment is not None:
            out["comment"] = self.comment
        return out


def _check_target(target: str, unit: str, where: str) -> None:
    wanted = suffix_unit(target)
    if wanted is None:
        raise StandDataError(f"{where}: tlw column {target!r}: {suffix_expectation()}")
    if unit not in UNITS:
        raise StandDataError(f"{where}: unknown unit {unit!r} (known: {_unit_list()})")
    si = UNITS[unit][0]
    if si != wanted:
        raise StandDataError(f"{where}: unit {unit!r} converts to {si}, but column {target!r} "
                             f"is in {wanted}")

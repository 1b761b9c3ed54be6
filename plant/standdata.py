"""Stand data: the one reader and the one writer of measured or simulated test-stand records.

A record is a CSV file in the *tlw stand-data format* (documented in ``data/README.md``)::

    # tlw-stand-data 1
    # metadata: {"sample_rate_Hz": 1000.0, "signal": {"kind": "prbs"}, "seed": 7}
    time_s,command_V,pressure_1_Pa,...
    0.0,0.0,1234567.8901234567,...

Every column name ends in its SI unit (``_s``, ``_V``, ``_Pa``, ``_m``, ``_N``, ...), rows are
time samples (time-first layout, ``shape (n_samples, n_signals)``), floats are written in the
shortest form that reads back bit-identically. :func:`read_stand_csv` validates everything and
raises :class:`~tlw.plant.errors.StandDataError` with a one-line message naming the file, the
1-based line and the column; with a :class:`ColumnMapping` it also reads CSVs from other stands
and converts their units to SI. In memory a record is a :class:`StandData`.

>>> import tempfile, pathlib
>>> import numpy as np, pandas as pd
>>> t_s = np.arange(5) / 1000.0
>>> frame = pd.DataFrame({"time_s": t_s, "command_V": np.sin(100.0 * t_s)})
>>> data = StandData.from_frame(frame, {"sample_rate_Hz": 1000.0, "signal": {"kind": "sine"}})
>>> path = write_stand_csv(pathlib.Path(tempfile.mkdtemp()) / "run.csv", data)
>>> print(path.read_text().splitlines()[2:4])
['time_s,command_V', '0.0,0.0']
>>> back = read_stand_csv(path)
>>> back == data, back.sample_rate_Hz, back.metadata["signal"]["kind"]
(True, 1000.0, 'sine')
"""

from __future__ import annotations

import codecs
import csv
import decimal
import json
import math
import os
import re
import tomllib
import types
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .atomic import atomic_write
from .errors import StandDataError

__all__ = [
    "FORMAT_NAME", "FORMAT_VERSION", "STANDARD_COLUMNS", "UNIT_SUFFIXES", "UNITS",
    "ColumnMapping", "StandData", "column_unit", "read_stand_csv", "write_stand_csv",
]

FORMAT_NAME = "tlw-stand-data"
FORMAT_VERSION = 1
_FORMAT_LINE = f"# {FORMAT_NAME} {FORMAT_VERSION}"
_METADATA_PREFIX = "# metadata:"
_HEADER_LINE = 3            # line number of the column names in a tlw file

#: The standard columns and what they hold; only ``time_s`` is required.
STANDARD_COLUMNS: Mapping[str, str] = types.MappingProxyType({
    "time_s": "time since the start of the record [s] (required, strictly increasing)",
    "command_V": "valve command voltage [V]",
    "supply_pressure_Pa": "supply pressure [Pa]",
    "pressure_1_Pa": "piston-side chamber pressure [Pa]",
    "pressure_2_Pa": "rod-side chamber pressure [Pa]",
    "stroke_m": "cylinder length S_AB, position of point B along the cylinder [m]",
    "piston_position_m": "stroke - stroke_min, 0 at the retracted end [m]",
    "force_N": "rod force [N]",
})

#: Column-name suffixes and the SI unit each stands for; every column name ends in one.
UNIT_SUFFIXES: Mapping[str, str] = types.MappingProxyType({
    "s": "s", "Hz": "Hz", "V": "V", "A": "A", "Pa": "Pa", "Pa_per_s": "Pa/s",
    "m": "m", "m_per_s": "m/s", "m_per_s2": "m/s^2", "m2": "m^2", "m3": "m^3",
    "m3_per_s": "m^3/s", "rad": "rad", "rad_per_s": "rad/s", "rad_per_s2": "rad/s^2",
    "N": "N", "N_m": "N m", "kg": "kg", "W": "W", "J": "J", "K": "K",
})

_LBF_N = 0.45359237 * 9.80665          # pound-force, exact by definition [N]

#: Units a foreign CSV may use: unit -> (SI unit, factor to SI).
UNITS: Mapping[str, tuple[str, float]] = types.MappingProxyType({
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
})

_SUFFIXES_LONGEST_FIRST = sorted(UNIT_SUFFIXES, key=len, reverse=True)
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_DEFAULT_RTOL = 1e-6
_RESAMPLE_METHODS = (None, "linear")
# pandas >= 3.1 always parses floats correctly rounded; older versions need to be asked.
_PANDAS_FLOAT = ({} if tuple(int(v) for v in re.findall(r"\d+", pd.__version__)[:2]) >= (3, 1)
                 else {"float_precision": "round_trip"})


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
    unit = _suffix_unit(name)
    if unit is None:
        raise StandDataError(f"column {name!r}: {_suffix_expectation()}, got {name!r}")
    return unit


def _suffix_unit(name: str) -> str | None:
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        return None
    for suffix in _SUFFIXES_LONGEST_FIRST:
        if name.endswith("_" + suffix) and len(name) > len(suffix) + 1:
            return UNIT_SUFFIXES[suffix]
    return None


def _suffix_expectation() -> str:
    listed = ", ".join("_" + s for s in UNIT_SUFFIXES)
    return f"expected a name of letters, digits and '_' ending in a unit suffix ({listed})"


def _check_names(names: list[str], place: str) -> tuple[str, ...]:
    """Validate column names; `place` is e.g. "run.csv line 3" or "frame"."""
    first: dict[str, int] = {}
    for j, name in enumerate(names):
        if not isinstance(name, str):
            raise StandDataError(f"{place} column {j + 1}: expected a column name (str), "
                                 f"got {name!r}")
        if name == "":
            raise StandDataError(f"{place} column {j + 1}: expected a column name, got an "
                                 "empty field")
        if name in first:
            raise StandDataError(f"{place} column {name!r}: duplicated column name (columns "
                                 f"{first[name] + 1} and {j + 1})")
        first[name] = j
        if _suffix_unit(name) is None:
            raise StandDataError(f"{place} column {name!r}: {_suffix_expectation()}, "
                                 f"got {name!r}")
    if "time_s" not in first:
        got = ", ".join(repr(n) for n in names) or "no columns"
        raise StandDataError(f"{place}: missing required column 'time_s' (got {got})")
    return tuple(names)


# ----------------------------------------------------------------------------------------------
# Metadata: JSON values, frozen


def _freeze(value: Any, where: str) -> Any:
    """A read-only copy of a JSON-like value: dicts become mappingproxies, lists tuples."""
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise StandDataError(f"{where}: expected str keys, got {key!r}")
            out[key] = _freeze(item, f"{where}[{key!r}]")
        return types.MappingProxyType(out)
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(item, f"{where}[{i}]") for i, item in enumerate(value))
    if isinstance(value, np.ndarray):
        return _freeze(value.tolist(), where)
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        number = float(value)
        if not math.isfinite(number):
            raise StandDataError(f"{where}: expected a finite number, got {number!r}")
        return number
    raise StandDataError(f"{where}: expected a JSON value (str, number, bool, None, list or "
                         f"dict), got {type(value).__name__}")


def _thaw(value: Any) -> Any:
    """A plain, mutable copy of a frozen JSON-like value."""
    if isinstance(value, Mapping):
        return {key: _thaw(item) for key, item in value.items()}
    if isinstance(value, tuple):
        return [_thaw(item) for item in value]
    return value


def _metadata_json(metadata: Mapping[str, Any]) -> str:
    """The metadata as one line of JSON (floats in round-trip form, ASCII only)."""
    return json.dumps(_thaw(metadata), allow_nan=False, ensure_ascii=True)


def _rate_from_metadata(metadata: Mapping[str, Any], place: str) -> float | None:
    if "sample_rate_Hz" not in metadata:
        return None
    rate = metadata["sample_rate_Hz"]
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0:
        raise StandDataError(f"{place}: sample_rate_Hz: expected a positive number, got {rate!r}")
    return float(rate)


# ----------------------------------------------------------------------------------------------
# Checking the samples


class _FramePlaces:
    """Where a sample sits, for messages about an in-memory frame."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.where = "frame"
        self.metadata = "metadata"
        self.resample_hint = "resample the samples (e.g. with numpy.interp)"

    def row(self, i: int) -> str:
        return f"frame row {i}"

    def short(self, i: int) -> str:
        return f"row {i}"

    def bad_cell(self, i: int, j: int, value: float) -> str:
        return f"frame row {i} column {self.names[j]!r}: expected a finite number, got {value!r}"


def _check_samples(values: np.ndarray, places: Any, rate: float | None, *, rtol: float,
                   resample: str | None) -> tuple[np.ndarray, float, dict[str, Any] | None]:
    """Check samples (time in column 0); return them (resampled if asked), the sample rate
    [Hz] and a description of the resampling, if one was done."""
    n = values.shape[0]
    if n < 2:
        raise StandDataError(f"{places.where}: expected at least 2 samples, got {n}")
    finite = np.isfinite(values)
    if not finite.all():
        i, j = (int(k) for k in np.argwhere(~finite)[0])      # first in row-major order
        raise StandDataError(places.bad_cell(i, j, float(values[i, j])))
    t = values[:, 0]
    name = places.names[0]
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = int(back[0]) + 1
        if t[i] == t[i - 1]:
            what = f"duplicated time stamp {float(t[i])!r} (also on {places.short(i - 1)})"
        else:
            what = (f"expected increasing time stamps, got {float(t[i])!r} after "
                    f"{float(t[i - 1])!r} on {places.short(i - 1)}")
        raise StandDataError(f"{places.row(i)} column {name!r}: {what}")
    step = float(np.median(dt))
    # Time stamps computed as k*step carry a rounding error of about one ulp of the largest.
    allowance = 8.0 * np.finfo(np.float64).eps * max(abs(float(t[0])), abs(float(t[-1])))
    tolerance = rtol * step + allowance
    if rate is not None and abs(rate * step - 1.0) > tolerance / step:
        raise StandDataError(f"{places.metadata}: sample_rate_Hz = {rate!r} disagrees with the "
                             f"time stamps (median step {step!r} s, i.e. {1.0 / step:.9g} Hz)")
    if rate is None:
        rate = float(f"{1.0 / step:.12g}")
    deviation = np.abs(dt - step)
    off = np.flatnonzero(deviation > tolerance)
    if off.size == 0:
        return values, rate, None
    if resample is None:
        i = int(off[0]) + 1
        raise StandDataError(
            f"{places.row(i)} column {name!r}: irregular sampling: time step "
            f"{float(dt[i - 1]):.9g} s deviates from the median step {step:.9g} s by "
            f"{float(deviation[i - 1]) / step:.3g} relative (tolerance {rtol:.3g}); "
            f"{places.resample_hint} onto a uniform {rate:.9g} Hz grid")
    count = int(math.floor((float(t[-1]) - float(t[0])) * rate * (1.0 + 1e-12))) + 1
    grid = float(t[0]) + np.arange(count) / rate
    out = np.empty((count, values.shape[1]))
    out[:, 0] = grid
    for j in range(1, values.shape[1]):
        out[:, j] = np.interp(grid, t, values[:, j])
    info = {"method": "linear", "original_samples": int(n), "samples": count,
            "max_step_deviation": float(deviation.max()) / step}
    return out, rate, info


# ----------------------------------------------------------------------------------------------
# StandData


def _readonly_frame(values: np.ndarray, names: tuple[str, ...]) -> pd.DataFrame:
    """A frame over `values` (owned by the caller, not shared) whose data cannot be changed."""
    values.flags.writeable = False
    return pd.DataFrame(values, columns=list(names), copy=False)


@dataclass(frozen=True, eq=False)
class StandData:
    """One record of a test stand, measured or simulated.

    Parameters
    ----------
    frame : pandas.DataFrame
        Time-first samples, ``shape (n_samples, n_signals)``: a ``time_s`` column [s],
        strictly increasing and uniformly sampled, plus any columns whose names end in a unit
        suffix (:data:`UNIT_SUFFIXES`). The frame is copied into float64, ``time_s`` moved to
        the front, the index dropped; its data is read-only (use :meth:`to_pandas`).
    metadata : mapping
        JSON values describing the record; ``sample_rate_Hz`` [Hz] is added from the time
        stamps if missing and must agree with them if given. Stored read-only (objects as
        mappings, arrays as tuples).
    source : path, optional
        The file the record was read from.

    Raises
    ------
    StandDataError
        Bad column names, non-finite values, time stamps not increasing or not uniform,
        metadata that is not JSON or a sample rate that disagrees with the time stamps.

    Notes
    -----
    Two records are equal when their columns, values and metadata are; ``source`` is not
    compared.
    """

    frame: pd.DataFrame = field(repr=False)
    metadata: Mapping[str, Any] = field(default_factory=dict, repr=False)
    source: Path | None = None

    def __post_init__(self) -> None:
        frame = self.frame
        if not isinstance(frame, pd.DataFrame):
            raise TypeError(f"StandData.frame: expected a pandas DataFrame, got "
                            f"{type(frame).__name__}")
        if "time_s" not in frame.columns and frame.index.name == "time_s":
            frame = frame.reset_index()
        names = _check_names(list(frame.columns), "frame")
        order = [names.index("time_s")] + [j for j, n in enumerate(names) if n != "time_s"]
        names = tuple(names[j] for j in order)
        for name in names:
            dtype = frame[name].dtype
            if not pd.api.types.is_numeric_dtype(dtype) or pd.api.types.is_bool_dtype(dtype):
                raise StandDataError(f"frame column {name!r}: expected numbers, got dtype "
                                     f"{dtype}")
        values = np.array(frame.iloc[:, order].to_numpy(dtype=np.float64, na_value=np.nan),
                          dtype=np.float64, order="C")
        if not isinstance(self.metadata, Mapping):
            raise StandDataError(f"metadata: expected a mapping, got "
                                 f"{type(self.metadata).__name__}")
        metadata = _freeze(self.metadata, "metadata")
        rate = _rate_from_metadata(metadata, "metadata")
        values, rate, _ = _check_samples(values, _FramePlaces(names), rate,
                                         rtol=_DEFAULT_RTOL, resample=None)
        if "sample_rate_Hz" not in metadata:
            metadata = types.MappingProxyType({"sample_rate_Hz": rate, **metadata})
        object.__setattr__(self, "frame", _readonly_frame(values, names))
        object.__setattr__(self, "metadata", metadata)
        if self.source is not None:
            object.__setattr__(self, "source", Path(self.source))

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, metadata: Mapping[str, Any] | None = None, *,
                   source: str | os.PathLike[str] | None = None) -> StandData:
        """Validate a frame and its metadata into a record (see :class:`StandData`).

        Parameters
        ----------
        frame : pandas.DataFrame
            Time-first samples with a ``time_s`` column [s] (or index).
        metadata : mapping, optional
            JSON values; ``sample_rate_Hz`` [Hz] is derived from the time stamps if absent.
        source : path, optional
            Where the samples came from.

        Returns
        -------
        StandData
        """
        return cls(frame, {} if metadata is None else metadata,
                   None if source is None else Path(source))

    @classmethod
    def _from_checked(cls, values: np.ndarray, names: tuple[str, ...],
                      metadata: Mapping[str, Any], source: Path | None) -> StandData:
        """A record from samples and frozen metadata the reader has already validated."""
        self = object.__new__(cls)
        object.__setattr__(self, "frame", _readonly_frame(values, names))
        object.__setattr__(self, "metadata", metadata)
        object.__setattr__(self, "source", source)
        return self

    @property
    def columns(self) -> tuple[str, ...]:
        """Column names, ``time_s`` first."""
        return tuple(self.frame.columns)

    @property
    def n_samples(self) -> int:
        """Number of samples (rows)."""
        return len(self.frame)

    @property
    def time_s(self) -> np.ndarray:
        """Time stamps [s], ``shape (n_samples,)``, read-only."""
        return self["time_s"]

    @property
    def sample_rate_Hz(self) -> float:
        """Sample rate [Hz]."""
        return float(self.metadata["sample_rate_Hz"])

    def __getitem__(self, name: str) -> np.ndarray:
        """One column as a read-only float64 array, ``shape (n_samples,)``."""
        if name not in self.frame.columns:
            raise KeyError(f"no column {name!r}; columns are {', '.join(self.columns)}")
        array = self.frame[name].to_numpy()
        array.flags.writeable = False
        return array

    def __len__(self) -> int:
        return self.n_samples

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StandData):
            return NotImplemented
        return (self.columns == other.columns and self.metadata == other.metadata
                and np.array_equal(self.frame.to_numpy(), other.frame.to_numpy()))

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        where = "" if self.source is None else f", source={str(self.source)!r}"
        return (f"StandData({self.n_samples} samples x {len(self.columns)} columns at "
                f"{self.sample_rate_Hz:g} Hz: {', '.join(self.columns)}{where})")

    def to_pandas(self) -> pd.DataFrame:
        """A writable copy of the samples, ``shape (n_samples, n_signals)``."""
        return self.frame.copy(deep=True)

    def metadata_dict(self) -> dict[str, Any]:
        """A plain, mutable copy of the metadata (dicts and lists)."""
        return _thaw(self.metadata)

    def with_metadata(self, **updates: Any) -> StandData:
        """A new record with metadata entries added or replaced (validated again)."""
        return StandData(self.frame, {**self.metadata_dict(), **updates}, self.source)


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
        object.__setattr__(self, "columns", types.MappingProxyType(columns))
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
        """A mapping from a TOML file with the keys of :meth:`from_dict`."""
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
    wanted = _suffix_unit(target)
    if wanted is None:
        raise StandDataError(f"{where}: tlw column {target!r}: {_suffix_expectation()}")
    if unit not in UNITS:
        raise StandDataError(f"{where}: unknown unit {unit!r} (known: {_unit_list()})")
    si = UNITS[unit][0]
    if si != wanted:
        raise StandDataError(f"{where}: unit {unit!r} converts to {si}, but column {target!r} "
                             f"is in {wanted}")


# ----------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class _Dialect:
    """How the data lines of a file are laid out, as told to pandas."""

    skip: int                       # raw lines up to and including the header
    delimiter: str = ","
    decimal: str = "."
    comment: str | None = None
    encoding: str = "utf-8"


def _data_lines(path: Path, dialect: _Dialect) -> Iterator[tuple[int, str]]:
    """(1-based line number, text) of each data line, skipping what pandas skips."""
    comment = dialect.comment
    with path.open(encoding=dialect.encoding, errors="replace", newline="") as f:
        for lineno, line in enumerate(f, 1):
            if lineno <= dialect.skip:
                continue
            if comment is not None and comment in line:
                line = line[:line.index(comment)]
            if line.isspace() or not line:
                continue
            yield lineno, line.rstrip("\r\n")


def _fields(text: str, dialect: _Dialect) -> list[str]:
    if '"' in text:
        return next(csv.reader([text], delimiter=dialect.delimiter))
    return text.split(dialect.delimiter)


class _FilePlaces:
    """Where a sample sits, for messages about a file; line numbers found only on demand."""

    def __init__(self, path: Path, dialect: _Dialect, names: tuple[str, ...],
                 positions: tuple[int, ...], n_fields: int | None, metadata_place: str) -> None:
        self.path = path
        self.dialect = dialect
        self.names = names              # as spelled in the file
        self.positions = positions      # field index of each column
        self.n_fields = n_fields        # exact number of fields per line (tlw) or None
        self.where = str(path)
        self.metadata = metadata_place
        self.resample_hint = "pass resample='linear' to resample"
        self._lines: dict[int, int] = {}

    def _line(self, i: int) -> int:
        if i not in self._lines:
            self._lines[i] = self.dialect.skip + 1 + i
            for k, (lineno, _) in enumerate(_data_lines(self.path, self.dialect)):
                if k == i:
                    self._lines[i] = lineno
                    break
        return self._lines[i]

    def row(self, i: int) -> str:
        return f"{self.path} line {self._line(i)}"

    def short(self, i: int) -> str:
        return f"line {self._line(i)}"

    def bad_cell(self, i: int, j: int, value: float) -> str:
        found = _first_bad_cell(self, i)
        if found is not None:
            return found
        return f"{self.row(i)} column {self.names[j]!r}: expected a finite number, got {value!r}"


def _first_bad_cell(places: _FilePlaces, start: int = 0) -> str | None:
    """The message for the first malformed data line or cell from data row `start` on, or
    None if all look fine."""
    need = max(places.positions) + 1
    dialect = places.dialect
    for k, (lineno, text) in enumerate(_data_lines(places.path, dialect)):
        if k < start:
            continue
        fields = _fields(text, dialect)
        where = f"{places.path} line {lineno}"
        if places.n_fields is not None and len(fields) != places.n_fields:
            hint = " (truncated line?)" if len(fields) < places.n_fields else ""
            return (f"{where}: expected {places.n_fields} comma-separated fields, got "
                    f"{len(fields)}{hint}")
        if len(fields) < need:
            return f"{where}: expected at least {need} fields, got {len(fields)} (truncated line?)"
        for name, pos in zip(places.names, places.positions):
            raw = fields[pos]
            cell = raw.strip()
            if dialect.decimal != ".":
                cell = cell.replace(dialect.decimal, ".")
            if _NUMBER.fullmatch(cell):
                if math.isfinite(float(cell)):
                    continue
                return f"{where} column {name!r}: expected a finite number, got {raw!r}"
            try:
                number = float(cell)
            except ValueError:
                number = 0.0
            if not math.isfinite(number):
                return f"{where} column {name!r}: expected a finite number, got {raw!r}"
            return f"{where} column {name!r}: expected a number, got {raw!r}"
    return None


def _read_options(places: _FilePlaces, options: dict[str, Any]) -> dict[str, Any]:
    d = places.dialect
    return dict(sep=d.delimiter, decimal=d.decimal, comment=d.comment, encoding=d.encoding,
                skiprows=d.skip, header=None, index_col=False, dtype=np.float64, engine="c",
                na_filter=False, skip_blank_lines=True, **_PANDAS_FLOAT, **options)


def _failing_chunk_start(path: Path, kwargs: dict[str, Any]) -> int:
    """Data rows parsed before the chunk in which pandas fails (0 if it does not)."""
    done = 0
    try:
        with pd.read_csv(path, chunksize=1 << 15, **kwargs) as chunks:
            for chunk in chunks:
                done += len(chunk)
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError):
        return done
    return 0


def _parse(path: Path, places: _FilePlaces, **options: Any) -> np.ndarray:
    """Parse the data lines with pandas' C engine; explain a failure by scanning the file
    from the chunk where it occurs."""
    kwargs = _read_options(places, options)
    try:
        frame = pd.read_csv(path, **kwargs)
    except pd.errors.EmptyDataError:
        raise StandDataError(f"{path}: expected at least 2 samples, got 0") from None
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        start = _failing_chunk_start(path, kwargs)
        found = _first_bad_cell(places, start) or (start and _first_bad_cell(places))
        detail = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise StandDataError(found or f"{path}: cannot parse the data lines: {detail}") from None
    if places.n_fields is None:
        frame = frame[list(places.positions)]
    return frame.to_numpy(dtype=np.float64)


def _open_text(path: Path, encoding: str) -> Any:
    try:
        if path.is_dir():
            raise StandDataError(f"{path}: expected a stand-data file, got a directory")
        return path.open(encoding=encoding, newline="")
    except FileNotFoundError:
        raise StandDataError(f"{path}: no such file") from None
    except OSError as exc:
        raise StandDataError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _first_lines(path: Path, count: int, encoding: str) -> list[str]:
    with _open_text(path, encoding) as f:
        try:
            lines = []
            for _ in range(count):
                line = f.readline()
                if not line:
                    break
                lines.append(line.rstrip("\r\n"))
        except UnicodeDecodeError as exc:
            raise StandDataError(f"{path}: expected {encoding} text, got undecodable bytes "
                                 f"near byte {exc.start}") from None
    if not lines:
        raise StandDataError(f"{path}: empty file")
    return lines


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not valid JSON (non-finite numbers are not allowed)")


def _short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


def _read_tlw(path: Path, lines: list[str], resample: str | None, rtol: float) -> StandData:
    match = re.fullmatch(r"#\s*" + re.escape(FORMAT_NAME) + r"\s+(\S+)\s*", lines[0])
    if match is None:
        raise StandDataError(f"{path} line 1: expected {_FORMAT_LINE!r}, got "
                             f"{_short(lines[0])!r}")
    if match.group(1) != str(FORMAT_VERSION):
        raise StandDataError(f"{path} line 1: unsupported format version {match.group(1)!r} "
                             f"(this tlw reads version {FORMAT_VERSION})")
    if len(lines) < 2 or not lines[1].startswith(_METADATA_PREFIX):
        got = repr(_short(lines[1])) if len(lines) >= 2 else "end of file"
        raise StandDataError(f"{path} line 2: expected '{_METADATA_PREFIX} {{...json...}}', "
                             f"got {got}")
    try:
        raw = json.loads(lines[1][len(_METADATA_PREFIX):], parse_constant=_reject_constant)
    except ValueError as exc:
        raise StandDataError(f"{path} line 2: metadata is not valid JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise StandDataError(f"{path} line 2: metadata: expected a JSON object, got "
                             f"{type(raw).__name__}")
    metadata = _freeze(raw, f"{path} line 2: metadata")
    rate = _rate_from_metadata(metadata, f"{path} line 2")
    if rate is None:
        raise StandDataError(f"{path} line 2: metadata: missing required key 'sample_rate_Hz'")
    if len(lines) < _HEADER_LINE or not lines[2].strip():
        raise StandDataError(f"{path} line 3: missing header line (expected column names "
                             "such as 'time_s,command_V,...')")
    if lines[2].startswith("#"):
        raise StandDataError(f"{path} line 3: expected the header line of column names, got "
                             f"the comment {_short(lines[2])!r}")
    names = _check_names([n.strip() for n in lines[2].split(",")], f"{path} line 3")
    dialect = _Dialect(skip=_HEADER_LINE)
    places = _FilePlaces(path, dialect, names, tuple(range(len(names))), len(names),
                         f"{path} line 2")
    values = _parse(path, places, names=list(range(len(names))))
    values, rate, info = _check_samples(values, places, rate, rtol=rtol, resample=resample)
    order = [names.index("time_s")] + [j for j, n in enumerate(names) if n != "time_s"]
    if order != list(range(len(names))):
        values = values[:, order]
        names = tuple(names[j] for j in order)
    if info is not None:
        metadata = _freeze({**_thaw(metadata), "sample_rate_Hz": rate, "resampled": info},
                           "metadata")
    return StandData._from_checked(values, names, metadata, path)


def _read_foreign(path: Path, lines: list[str], mapping: ColumnMapping,
                  resample: str | None, rtol: float) -> StandData:
    if lines[0].startswith(f"# {FORMAT_NAME}"):
        raise StandDataError(f"{path}: is a tlw stand-data file; read it without mapping=")
    header_at = None
    with _open_text(path, mapping.encoding) as f:
        try:
            for lineno, line in enumerate(f, 1):
                if lineno <= mapping.skip_rows:
                    continue
                text = line.rstrip("\r\n")
                if not text.strip() or (mapping.comment is not None
                                        and text.lstrip().startswith(mapping.comment)):
                    continue
                header_at = lineno
                break
        except UnicodeDecodeError as exc:
            raise StandDataError(f"{path}: expected {mapping.encoding} text, got undecodable "
                                 f"bytes near byte {exc.start}") from None
    if header_at is None:
        raise StandDataError(f"{path}: no header line found after skipping "
                             f"{mapping.skip_rows} line(s)")
    header = [n.strip().lstrip("\ufeff") for n in
              next(csv.reader([text], delimiter=mapping.delimiter))]
    positions = []
    for foreign, _, _ in mapping.entries:
        hits = [j for j, n in enumerate(header) if n == foreign]
        if not hits:
            listed = ", ".join(repr(n) for n in header)
            raise StandDataError(f"{path} line {header_at}: column {foreign!r} of the mapping "
                                 f"not found (columns: {listed})")
        if len(hits) > 1:
            raise StandDataError(f"{path} line {header_at} column {foreign!r}: duplicated "
                                 f"column name (columns {hits[0] + 1} and {hits[1] + 1})")
        positions.append(hits[0])
    dialect = _Dialect(skip=header_at, delimiter=mapping.delimiter, decimal=mapping.decimal,
                       comment=mapping.comment, encoding=mapping.encoding)
    foreign_names = tuple(e[0] for e in mapping.entries)
    places = _FilePlaces(path, dialect, foreign_names, tuple(positions), None,
                         f"{path} mapping")
    values = _parse(path, places, usecols=sorted(set(positions)))
    values = np.array(values, dtype=np.float64, copy=True)
    for j, (_, _, unit) in enumerate(mapping.entries):
        factor = UNITS[unit][1]
        if factor != 1.0:
            values[:, j] *= factor
    values, rate, info = _check_samples(values, places, None, rtol=rtol, resample=resample)
    metadata: dict[str, Any] = {"sample_rate_Hz": rate, "source_format": "csv",
                                "source_file": path.name, "mapping": mapping.to_dict()}
    if info is not None:
        metadata["resampled"] = info
    names = tuple(e[1] for e in mapping.entries)
    return StandData._from_checked(values, names, _freeze(metadata, "metadata"), path)


def read_stand_csv(path: str | os.PathLike[str], *, mapping: ColumnMapping | None = None,
                   resample: str | None = None, sampling_rtol: float = _DEFAULT_RTOL
                   ) -> StandData:
    """Read and validate a stand-data CSV.

    Parameters
    ----------
    path : str or path-like
        A file in the tlw stand-data format, or any CSV when `mapping` is given.
    mapping : ColumnMapping, optional
        How to read a CSV from another stand; its units are converted to SI and the
        metadata records ``source_format``, ``source_file``, ``mapping`` and the sample rate
        derived from the time stamps.
    resample : {None, "linear"}, optional
        What to do with irregular time stamps: None (default) raises; ``"linear"``
        interpolates every column onto a uniform grid at the median rate, starting at the
        first time stamp, and records it in ``metadata["resampled"]``. Regular data is never
        resampled.
    sampling_rtol : float, optional
        Allowed deviation of a time step from the median step, relative (default 1e-6), on top
        of the rounding of the time stamps themselves (8 ulp of the largest).

    Returns
    -------
    StandData
        With ``source`` set to `path`.

    Raises
    ------
    StandDataError
        Missing or empty file, bad first line, metadata or header, unknown or duplicated
        column names, a cell that is not a finite number, a truncated line, time stamps not
        strictly increasing or not uniform, or a sample rate that disagrees with them. The
        message names the file, the 1-based line and the column.
    """
    if resample not in _RESAMPLE_METHODS:
        raise ValueError(f"resample: expected one of {list(_RESAMPLE_METHODS)}, got {resample!r}")
    if isinstance(sampling_rtol, bool) or not isinstance(sampling_rtol, (int, float)) \
            or not 0 <= sampling_rtol < 1:
        raise ValueError(f"sampling_rtol: expected a number in [0, 1), got {sampling_rtol!r}")
    if mapping is not None and not isinstance(mapping, ColumnMapping):
        raise TypeError(f"mapping: expected a ColumnMapping, got {type(mapping).__name__}")
    p = Path(os.fspath(path))
    encoding = "utf-8" if mapping is None else mapping.encoding
    lines = _first_lines(p, _HEADER_LINE, encoding)
    if mapping is not None:
        return _read_foreign(p, lines, mapping, resample, float(sampling_rtol))
    if not lines[0].startswith("#"):
        raise StandDataError(f"{p} line 1: expected {_FORMAT_LINE!r}, got {_short(lines[0])!r}; "
                             "a CSV from another stand needs mapping=ColumnMapping(...)")
    return _read_tlw(p, lines, resample, float(sampling_rtol))


# ----------------------------------------------------------------------------------------------
# Writing


def write_stand_csv(path: str | os.PathLike[str], data: StandData, *,
                    force: bool = False) -> Path:
    """Write a record in the tlw stand-data format, atomically.

    Parameters
    ----------
    path : str or path-like
        The output file.
    data : StandData
        The record; its floats are written in the shortest form that reads back
        bit-identically, its metadata as one line of JSON.
    force : bool, optional
        Replace an existing file (default False).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    OutputExistsError
        The file exists and `force` is False.
    OutputError
        The directory is missing or not writable.
    """
    if not isinstance(data, StandData):
        raise TypeError(f"data: expected StandData, got {type(data).__name__}")
    head = (f"{_FORMAT_LINE}\n{_METADATA_PREFIX} {_metadata_json(data.metadata)}\n"
            f"{','.join(data.columns)}\n").encode("ascii")
    values = data.frame.to_numpy()

    def write(f: Any) -> None:
        f.write(head)
        for chunk in _csv_rows(values):
            f.write(chunk)

    return atomic_write(path, write, force=force, mode="wb")


# Shortest round-trip formatting of float64, vectorised.
#
# For each value a = |x| the decimal exponent e puts y = a * 10**(16 - e) into [1e16, 1e17);
# y is computed exactly enough as a double-double (Dekker's product with 10**k as a
# double-double). Rounding y to p significant digits gives the candidate nearest to a; it
# reads back as a if it lies within half the gap to the neighbouring doubles. The smallest
# such p gives Python's repr() digits. Values outside [1e-290, 1e290], powers of two (unequal
# gaps) and candidates within 1e-9 of a tie or of the gap edge go through repr() instead; the
# tests compare the whole output with repr() on random values over the full exponent range.

_KMIN, _KMAX = -274, 306
_DEKKER = 134217729.0                    # 2**27 + 1
_TIE_BAND = 1e-9


def _dekker_split(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = v * _DEKKER
    hi = c - (c - v)
    return hi, v - hi


def _pow10_tables() -> tuple[np.ndarray, ...]:
    hi, lo = [], []
    for k in range(_KMIN, _KMAX + 1):
        exact = Fraction(10) ** k
        h = float(exact)
        hi.append(h)
        lo.append(float(exact - Fraction(h)))
    hi_a = np.array(hi)
    scale = 2.0 ** 60                    # split scaled down so that it cannot overflow
    hh, hl = _dekker_split(hi_a / scale)
    return hi_a, np.array(lo), hh * scale, hl * scale


_P10, _P10_LO, _P10_H, _P10_L = _pow10_tables()
_I10 = 10 ** np.arange(19, dtype=np.int64)
_PAIRS = np.frombuffer(b"".join(b"%02d" % i for i in range(100)), dtype=np.uint16)


def _times_pow10(a: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = k - _KMIN
    ah, al = _dekker_split(a)
    p = a * _P10[i]
    err = ((ah * _P10_H[i] - p) + ah * _P10_L[i] + al * _P10_H[i]) + al * _P10_L[i]
    return p, err + a * _P10_LO[i]


def _shortest_digits(a: np.ndarray) -> tuple[np.ndarray, ...]:
    """Digits D, count P and exponent E with a = D * 10**(E - P + 1) as repr() prints it,
    for positive normal a that are not powers of two; and a mask of values left to repr()."""
    n = a.size
    e = np.floor(np.log10(a)).astype(np.int64)
    yh, yl = _times_pow10(a, 16 - e)
    up, down = yh >= 1e17, yh < 1e16
    fix = up | down
    if fix.any():
        e[fix] += up[fix].astype(np.int64) - down[fix]
        yh[fix], yl[fix] = _times_pow10(a[fix], 16 - e[fix])
    bad = (yh < 1e16) | (yh >= 1e17) | ((yh == 1e16) & (yl < 0))
    # Half the gap to the neighbouring doubles, scaled like y (> 0.555, so 17 digits always
    # round-trip).
    half_gap = 0.5 * np.spacing(a) * _P10[16 - e - _KMIN]
    base = yh.astype(np.int64)
    floor = np.floor(yl)
    digits = base + floor.astype(np.int64)
    frac = yl - floor
    digits += (frac > 0.5) | ((frac == 0.5) & (digits & 1 == 1))
    count = np.full(n, 17, np.int64)
    idx = np.flatnonzero(~bad)
    for p in range(16, 0, -1):
        if idx.size == 0:
            break
        q = _I10[17 - p]
        b = base[idx]
        lo = yl[idx]
        t = (b % q + lo) / q
        floor = np.floor(t)
        d = b // q + floor.astype(np.int64)
        frac = t - floor
        tie = frac == 0.5
        d += (frac > 0.5) | (tie & (d & 1 == 1))
        h = half_gap[idx]
        err = np.abs((d * q - b).astype(np.float64) - lo)
        ok = err < h
        unsure = np.abs(err - h) <= _TIE_BAND
        if q <= 10:          # only there can both neighbours of a near-tie read back as a
            unsure |= (np.abs(frac - 0.5) < _TIE_BAND) & ~tie
        if unsure.any():
            bad[idx[unsure]] = True
            ok &= ~unsure
        idx = idx[ok]
        digits[idx] = d[ok]
        count[idx] = p
    carry = digits >= _I10[count]
    if carry.any():
        digits[carry] //= 10
        e[carry] += 1
    while True:
        zero = (digits % 10 == 0) & (count > 1)
        if not zero.any():
            break
        digits[zero] //= 10
        count[zero] -= 1
    return digits, count, e, bad


def _decimal_parts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shortest round-trip digits, digit count and decimal exponent of finite x (1-D)."""
    a = np.abs(x)
    digits = np.zeros(a.size, np.int64)
    count = np.ones(a.size, np.int64)
    exponent = np.zeros(a.size, np.int64)
    regular = (a >= 1e-290) & (a <= 1e290) & (np.frexp(a)[0] != 0.5)
    ri = np.flatnonzero(regular)
    d, p, e, bad = _shortest_digits(a[ri])
    digits[ri], count[ri], exponent[ri] = d, p, e
    slow = ~regular & (a != 0)
    slow[ri[bad]] = True
    for i in np.flatnonzero(slow).tolist():
        parts = decimal.Decimal(repr(float(a[i]))).normalize().as_tuple()
        digits[i] = int("".join(map(str, parts.digits)))
        count[i] = len(parts.digits)
        exponent[i] = int(parts.exponent) + len(parts.digits) - 1
    return digits, count, exponent


# Each value is first spread over a 28-byte source slot, then gathered into its output bytes
# by a layout chosen by (sign, positional or exponent form, decimal point, digit count).
# Slot: 0 first digit, 1 '0', 2..17 digits 2..17, 18 '.', 19 '-', 20 'e', 21 '+',
# 22 exponent hundreds, 23 separator, 24..25 exponent tens and units.
_SLOT, _WIDTH = 28, 25
_CHUNK_VALUES = 16384


def _layouts() -> tuple[np.ndarray, np.ndarray]:
    def dig(i: int) -> int:
        return 0 if i == 0 else i + 1

    index = np.zeros((816, _WIDTH), np.int32)
    length = np.zeros(816, np.int64)

    def put(key: int, seq: list[int]) -> None:
        index[key, :len(seq)] = seq
        length[key] = len(seq)

    for neg in (0, 1):
        sign = [19] if neg else []
        for point in range(-3, 17):          # digits before the decimal point (repr style)
            for p in range(1, 18):
                if point <= 0:
                    seq = [1, 18] + [1] * (-point) + [dig(i) for i in range(p)]
                elif point >= p:
                    seq = [dig(i) for i in range(p)] + [1] * (point - p) + [18, 1]
                else:
                    seq = ([dig(i) for i in range(point)] + [18]
                           + [dig(i) for i in range(point, p)])
                put(408 * neg + (point + 3) * 17 + p - 1, sign + seq + [23])
        for p in range(1, 18):
            for three in (0, 1):
                for eneg in (0, 1):
                    seq = [0] + ([18] + [dig(i) for i in range(1, p)] if p > 1 else [])
                    seq += [20, 19 if eneg else 21] + ([22, 24, 25] if three else [24, 25])
                    put(408 * neg + 340 + (p - 1) * 4 + three * 2 + eneg, sign + seq + [23])
    return index, length


_LAYOUT, _LAYOUT_LEN = _layouts()


def _csv_rows(values: np.ndarray) -> Iterator[bytes]:
    """CSV lines of a finite float64 array ``(n_rows, n_cols)``, each value as repr() writes
    it, in chunks of bytes."""
    n, m = values.shape
    rows = max(1, _CHUNK_VALUES // m)
    src = np.empty((rows * m, _SLOT), np.uint8)
    src[:, 1], src[:, 18], src[:, 19], src[:, 20], src[:, 21] = b"0.-e+"
    seps = np.full(m, ord(","), np.uint8)
    seps[-1] = ord("\n")
    src[:, 23] = np.tile(seps, rows)
    pairs = src.view(np.uint16)
    offsets = (np.arange(rows * m, dtype=np.int32) * _SLOT)[:, None]
    positions = np.arange(_WIDTH)
    for r0 in range(0, n, rows):
        x = np.ascontiguousarray(values[r0:r0 + rows]).ravel()
        size = x.size
        digits, count, exponent = _decimal_parts(x)
        full = digits * _I10[17 - count]                 # exactly 17 digits
        lead = full // _I10[16]
        rest = full - lead * _I10[16]
        high = (rest // 100_000_000).astype(np.uint32)
        low = (rest % 100_000_000).astype(np.uint32)
        s, s2 = src[:size], pairs[:size]
        s[:, 0] = lead + 48
        for c in (4, 3, 2, 1):
            s2[:, c] = _PAIRS[high % 100]
            high //= 100
        for c in (8, 7, 6, 5):
            s2[:, c] = _PAIRS[low % 100]
            low //= 100
        mag = np.abs(exponent)
        s[:, 22] = mag // 100 + 48
        s2[:, 12] = _PAIRS[mag % 100]
        key = np.where((exponent >= -4) & (exponent <= 15), (exponent + 4) * 17 + count - 1,
                       340 + (count - 1) * 4 + (mag >= 100) * 2 + (exponent < 0))
        key += 408 * np.signbit(x)
        out = s.ravel()[offsets[:size] + _LAYOUT[key]]
        yield out[positions < _LAYOUT_LEN[key][:, None]].tobytes()

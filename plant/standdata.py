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
The unit suffixes, the unit table and :class:`ColumnMapping` live in :mod:`tlw.plant.units`
(and are re-exported here), the float formatter in :mod:`tlw.plant.floatfmt` and the checks
behind the reader in :mod:`tlw.plant.standdata_checks`.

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

import csv
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .atomic import atomic_write
from .errors import StandDataError
from .floatfmt import csv_rows as _csv_rows
from .limits import MAX_CSV_BYTES, check_input_file
from .standdata_checks import (
    _check_names, _check_samples, _Dialect, _FilePlaces, _FramePlaces, _freeze, _metadata_json,
    _parse, _rate_from_metadata, _thaw,
)
from .units import UNIT_SUFFIXES, UNITS, ColumnMapping, column_unit  # re-exported
from .frozen_mapping import FrozenMapping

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
STANDARD_COLUMNS: Mapping[str, str] = FrozenMapping({
    "time_s": "time since the start of the record [s] (required, strictly increasing)",
    "command_V": "valve command voltage [V]",
    "supply_pressure_Pa": "supply pressure [Pa]",
    "pressure_1_Pa": "piston-side chamber pressure [Pa]",
    "pressure_2_Pa": "rod-side chamber pressure [Pa]",
    "stroke_m": "cylinder length S_AB, position of point B along the cylinder [m]",
    "piston_position_m": "stroke - stroke_min, 0 at the retracted end [m]",
    "force_N": "rod force [N]",
})

_DEFAULT_RTOL = 1e-6
_RESAMPLE_METHODS = (None, "linear")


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
            metadata = FrozenMapping({"sample_rate_Hz": rate, **metadata})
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
# Reading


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
    dialect = _Dialect(skip=_HEADER_LINE, quoting=False)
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
    p = check_input_file(path, MAX_CSV_BYTES, what="stand-data file", error=StandDataError)
    encoding = "utf-8" if mapping is None else mapping.encoding
    lines = _first_lines(p, _HEADER_LINE, encoding)
    if mapping is not None:
        return _read_foreign(p, lines, mapping, resample, float(sampling_rtol))
    if not lines[0].startswith("#"):
        raise StandDataError(f"{p} line 1: expected {_FORMAT_LINE!r}, got {_short(lines[0])!r}; "
                             "a CSV from another stand needs a column mapping (tlw identify --mapping "
                             "FILE.toml; mapping=ColumnMapping(...) in Python)")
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
    OutputPathError
        The directory is missing or not writable.
    """
    return atomic_write(path, stand_csv_content(data), force=force)


def stand_csv_content(data: StandData):
    """``(write_fn, "wb")`` writing `data` in the stand-data format, for
    :func:`~tlw.plant.atomic.atomic_write_group` (a record written together with its plot)."""
    if not isinstance(data, StandData):
        raise TypeError(f"data: expected StandData, got {type(data).__name__}")
    head = (f"{_FORMAT_LINE}\n{_METADATA_PREFIX} {_metadata_json(data.metadata)}\n"
            f"{','.join(data.columns)}\n").encode("ascii")
    values = data.frame.to_numpy()

    def write(f: Any) -> None:
        f.write(head)
        for chunk in _csv_rows(values):
            f.write(chunk)

    return write, "wb"

"""Checks behind the stand-data reader and :class:`~tlw.plant.standdata.StandData`.

Internal helpers of :mod:`tlw.plant.standdata`, kept apart so that the format module stays
small: validating column names, freezing metadata into read-only JSON values, checking the
samples (finite, strictly increasing, uniformly sampled, or resampled onto a uniform grid),
and parsing the data lines of a file with pandas while pointing a failure at the 1-based
line and the column where it occurs. Every check raises
:class:`~tlw.plant.errors.StandDataError` with a one-line message.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .errors import StandDataError
from .units import suffix_expectation, suffix_unit
from .frozen_mapping import FrozenMapping

__all__: list[str] = []     # internal to tlw.plant.standdata

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
# pandas >= 3.1 always parses floats correctly rounded; older versions need to be asked.
_PANDAS_FLOAT = ({} if tuple(int(v) for v in re.findall(r"\d+", pd.__version__)[:2]) >= (3, 1)
                 else {"float_precision": "round_trip"})


# ----------------------------------------------------------------------------------------------
# Column names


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
        if suffix_unit(name) is None:
            raise StandDataError(f"{place} column {name!r}: {suffix_expectation()}, "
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
        return FrozenMapping(out)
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
# Parsing the data lines of a file, and locating a bad line


@dataclass(frozen=True)
class _Dialect:
    """How the data lines of a file are laid out, as told to pandas."""

    skip: int                       # raw lines up to and including the header
    delimiter: str = ","
    decimal: str = "."
    comment: str | None = None
    encoding: str = "utf-8"
    quoting: bool = True            # False: a quote is an error (the tlw format never quotes)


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
    if '"' in text and dialect.quoting:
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
            if not dialect.quoting and '"' in cell:
                return (f"{where} column {name!r}: expected a number, got the quoted field "
                        f"{raw!r} (stand data is never quoted)")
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
                na_filter=False, skip_blank_lines=True,
                quoting=csv.QUOTE_MINIMAL if d.quoting else csv.QUOTE_NONE, **_PANDAS_FLOAT, **options)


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

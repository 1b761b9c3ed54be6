"""Measured data from other sources, read through the same column mapping as foreign CSVs.

:func:`read_foreign_file` turns a CSV, a MATLAB ``.mat`` file (v4 or v5) or a whitespace-
separated ``.dat`` table into a :class:`~tlw.plant.standdata.StandData`, so that data no one
here wrote enter the workbench through the one public path stand data take. A
:class:`~tlw.plant.units.ColumnMapping` names the foreign signals and their units:

- in a ``.mat`` file a foreign name is a variable name (a vector of n samples);
- in a ``.dat`` file it is the 1-based column number as text (``"1"``, ``"2"``, ...);
- the special foreign name ``"@sample"`` is the sample index 0, 1, 2, ..., for files without
  a time signal: mapped to ``time_s`` with unit ``"ms"`` it means 1 kHz sampling, with
  ``"s"`` one sample per second (a data set that states no sample time; said in metadata).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.io

from .errors import StandDataError
from .standdata import StandData, read_stand_csv
from .units import UNITS, ColumnMapping

__all__ = ["read_foreign_file", "SAMPLE_INDEX"]

SAMPLE_INDEX = "@sample"


def _mat_signals(path: Path) -> dict[str, np.ndarray]:
    try:
        raw = scipy.io.loadmat(path)
    except (ValueError, OSError, NotImplementedError) as exc:
        raise StandDataError(f"{path}: not a readable MATLAB file ({exc})") from None
    return {k: np.asarray(v) for k, v in raw.items() if not k.startswith("__")}


def _dat_signals(path: Path) -> dict[str, np.ndarray]:
    try:
        table = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise StandDataError(f"{path}: expected a whitespace-separated numeric table ({exc})") from None
    return {str(j + 1): table[:, j] for j in range(table.shape[1])}


def read_foreign_file(path: str | os.PathLike[str], mapping: ColumnMapping) -> StandData:
    """The foreign record ``path`` (.csv, .mat or .dat) as stand data in SI units, its columns
    read through ``mapping`` (see the module doc)."""
    p = Path(path)
    if not p.is_file():
        raise StandDataError(f"{p}: file not found")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return read_stand_csv(p, mapping=mapping)
    if suffix == ".mat":
        signals = _mat_signals(p)
    elif suffix in (".dat", ".txt"):
        signals = _dat_signals(p)
    else:
        raise StandDataError(f"{p}: expected a .csv, .mat or .dat file, got {suffix!r}")
    n = None
    for foreign, _, _ in mapping.entries:
        if foreign == SAMPLE_INDEX:
            continue
        if foreign not in signals:
            raise StandDataError(f"{p}: signal {foreign!r} of the mapping not found "
                                 f"(signals: {sorted(signals)})")
        size = signals[foreign].size
        if n is not None and size != n:
            raise StandDataError(f"{p}: signal {foreign!r} has {size} samples, the others {n}")
        n = size
    if n is None:
        raise StandDataError(f"{p}: the mapping names no signal besides {SAMPLE_INDEX!r}")
    columns = {}
    for foreign, target, unit in mapping.entries:
        values = (np.arange(n, dtype=float) if foreign == SAMPLE_INDEX
                  else np.asarray(signals[foreign], dtype=float).reshape(-1))
        columns[target] = values * UNITS[unit][1]
    frame = pd.DataFrame(columns)
    t = frame["time_s"].to_numpy()
    metadata = {"sample_rate_Hz": float(1.0 / np.median(np.diff(t))), "source_format": suffix[1:],
                "source_file": p.name, "mapping": mapping.to_dict()}
    if any(f == SAMPLE_INDEX for f, _, _ in mapping.entries):
        metadata["time_from_sample_index"] = True
    return StandData.from_frame(frame, metadata, source=str(p))

"""One identification experiment: sampled inputs and outputs on a uniform time grid.

An :class:`Experiment` is what every estimator of the identification layer fits on. It is made
from a stand record (:class:`~tlw.plant.standdata.StandData`, which the plant's simulator and
the stand-data reader both give), from a pandas DataFrame, or from arrays. Signals are
time-first: ``u`` has shape (n, n_u), ``y`` shape (n, n_y); names carry their units
(``command_V``, ``stroke_m``).

>>> import numpy as np
>>> e = Experiment.from_arrays(u=np.arange(10.0), y=np.arange(10.0) ** 2, dt_s=0.01,
...                            input_names=("command_V",), output_names=("stroke_m",))
>>> est, val = e.split(0.6)
>>> est.n_samples, val.n_samples, val.t0_s
(6, 4, 0.06)
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from tlw.plant.standdata import StandData, read_stand_csv
from tlw.plant.errors import TlwError
from tlw.plant.frozen_mapping import FrozenMapping

__all__ = ["Experiment", "IdentificationError", "read_experiments", "file_sha256",
           "check_same_signals", "integer_setting"]


class IdentificationError(TlwError, ValueError):
    """Bad data or settings for an estimator: says what was expected and what was received."""


def _readonly_2d(name: str, a: Any, n: int | None = None) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise IdentificationError(f"{name}: expected shape (n,) or (n, k), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise IdentificationError(f"{name}: expected {n} samples like the other signals, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise IdentificationError(f"{name}: sample {int(bad[0])} of signal {int(bad[1])} is not finite")
    arr.flags.writeable = False
    return arr


def file_sha256(path: str | Path) -> str:
    """SHA-256 of the bytes of the file ``path`` (model files record the data they came from)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


@dataclass(frozen=True, eq=False)
class Experiment:
    """Inputs ``u`` (n, n_u) and outputs ``y`` (n, n_y) sampled every ``dt_s`` [s] from ``t0_s``.

    Arrays are read-only. Build with :meth:`from_stand`, :meth:`from_frame` or
    :meth:`from_arrays`.

    Attributes
    ----------
    u, y : ndarray
        Inputs (n, n_u) and outputs (n, n_y), in the units their names carry.
    dt_s, t0_s : float
        Sample time and time of the first sample [s].
    input_names, output_names : tuple of str
        Names of the columns of ``u`` and ``y``.
    name : str
        Name of the record (its file name), for messages and plots.
    source_sha256 : str or None
        SHA-256 of the file the data came from, if any.
    metadata : mapping
        Metadata of the record (read-only), e.g. the offsets removed by detrending.
    """

    u: np.ndarray
    y: np.ndarray
    dt_s: float
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    t0_s: float = 0.0
    name: str = ""
    source_sha256: str | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        u = _readonly_2d("u", self.u)
        y = _readonly_2d("y", self.y, u.shape[0])
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "y", y)
        if u.shape[0] < 2:
            raise IdentificationError(f"{self.name or 'experiment'}: expected at least 2 samples, got {u.shape[0]}")
        dt = float(self.dt_s)
        if not (math.isfinite(dt) and dt > 0):
            raise IdentificationError(f"dt_s: expected a positive sample time, got {self.dt_s}")
        object.__setattr__(self, "dt_s", dt)
        for attr, arr in (("input_names", u), ("output_names", y)):
            names = tuple(getattr(self, attr))
            if len(names) != arr.shape[1]:
                raise IdentificationError(f"{attr}: expected {arr.shape[1]} names, got {list(names)}")
            object.__setattr__(self, attr, names)
        object.__setattr__(self, "metadata", FrozenMapping(dict(self.metadata)))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_arrays(cls, u, y, dt_s: float, *, input_names: Sequence[str] = ("u",),
                    output_names: Sequence[str] = ("y",), t0_s: float = 0.0, name: str = "",
                    metadata: Mapping[str, Any] | None = None) -> "Experiment":
        """From arrays ``u`` (n, n_u) or (n,) and ``y`` (n, n_y) or (n,) sampled every ``dt_s``
        [s] from ``t0_s`` [s], with ``input_names``, ``output_names``, a ``name`` and
        ``metadata``."""
        return cls(u, y, dt_s, tuple(input_names), tuple(output_names), t0_s, name, None,
                   metadata or {})

    @classmethod
    def from_stand(cls, data: StandData, *, inputs: Sequence[str] = ("command_V",),
                   outputs: Sequence[str] = ("stroke_m",), name: str | None = None) -> "Experiment":
        """The columns ``inputs`` -> ``outputs`` of the stand record ``data`` (default: valve
        command -> stroke), named ``name`` (default the record's file name)."""
        frame = data.frame
        missing = [c for c in (*inputs, *outputs) if c not in frame.columns]
        if missing:
            raise IdentificationError(
                f"{data.source or 'stand data'}: missing column(s) {missing}; has {list(frame.columns)}")
        sha = file_sha256(data.source) if data.source and Path(data.source).is_file() else None
        t = frame["time_s"].to_numpy()
        return cls(frame[list(inputs)].to_numpy(), frame[list(outputs)].to_numpy(),
                   1.0 / data.sample_rate_Hz, tuple(inputs), tuple(outputs), float(t[0]),
                   name if name is not None else (Path(data.source).name if data.source else ""),
                   sha, dict(data.metadata))

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, *, inputs: Sequence[str], outputs: Sequence[str],
                   time_column: str = "time_s", name: str = "",
                   metadata: Mapping[str, Any] | None = None) -> "Experiment":
        """From the columns ``inputs`` -> ``outputs`` of ``frame``, a DataFrame with a uniformly
        sampled time column ``time_column`` [s] (validated like stand data), named ``name``,
        with ``metadata``."""
        data = StandData.from_frame(frame, dict(metadata or {})) if time_column == "time_s" else None
        if data is not None:
            return cls.from_stand(data, inputs=inputs, outputs=outputs, name=name)
        t = frame[time_column].to_numpy(dtype=float)
        dt = np.diff(t)
        if dt.size == 0 or not np.allclose(dt, dt[0], rtol=1e-6, atol=0):
            raise IdentificationError(f"{time_column}: expected uniform sampling")
        return cls(frame[list(inputs)].to_numpy(), frame[list(outputs)].to_numpy(), float(dt[0]),
                   tuple(inputs), tuple(outputs), float(t[0]), name, None, dict(metadata or {}))

    # ------------------------------------------------------------------ views
    @property
    def n_samples(self) -> int:
        return int(self.u.shape[0])

    @property
    def sample_rate_Hz(self) -> float:
        return 1.0 / self.dt_s

    @property
    def time_s(self) -> np.ndarray:
        """(n,) sample instants [s]."""
        return self.t0_s + self.dt_s * np.arange(self.n_samples)

    def window(self, start: int, stop: int | None = None, *, name: str | None = None) -> "Experiment":
        """Samples ``start:stop`` as a new experiment (its t0 moves with it), named ``name``
        (default this one's)."""
        stop = self.n_samples if stop is None else stop
        return Experiment(self.u[start:stop], self.y[start:stop], self.dt_s, self.input_names,
                          self.output_names, self.t0_s + start * self.dt_s,
                          self.name if name is None else name, self.source_sha256, self.metadata)

    def split(self, at: float | int) -> tuple["Experiment", "Experiment"]:
        """Estimation and validation parts: ``at`` a fraction in (0, 1) or a sample index."""
        k = int(round(at * self.n_samples)) if isinstance(at, float) else int(at)
        if not 2 <= k <= self.n_samples - 2:
            raise IdentificationError(f"split: expected a point leaving >= 2 samples each side, got {at}")
        return (self.window(0, k, name=f"{self.name}[:{k}]"),
                self.window(k, name=f"{self.name}[{k}:]"))

    def replace(self, **changes) -> "Experiment":
        """A copy with some fields changed (validated again)."""
        fields = dict(u=self.u, y=self.y, dt_s=self.dt_s, input_names=self.input_names,
                      output_names=self.output_names, t0_s=self.t0_s, name=self.name,
                      source_sha256=self.source_sha256, metadata=self.metadata)
        unknown = sorted(set(changes) - set(fields))
        if unknown:
            raise TypeError(f"unrecognized keyword(s): {unknown}")
        fields.update(changes)
        return Experiment(**fields)

    def to_pandas(self) -> pd.DataFrame:
        cols = {"time_s": self.time_s}
        cols.update({n: self.u[:, i] for i, n in enumerate(self.input_names)})
        cols.update({n: self.y[:, i] for i, n in enumerate(self.output_names)})
        return pd.DataFrame(cols)


def read_experiments(paths: Sequence[str | Path], *, inputs: Sequence[str] = ("command_V",),
                     outputs: Sequence[str] = ("stroke_m",), mapping=None) -> list[Experiment]:
    """Stand CSVs ``paths`` in the tlw format, or foreign files (CSV, .mat) through
    ``mapping``, a :class:`~tlw.plant.units.ColumnMapping`, as experiments of the signals
    ``inputs`` -> ``outputs``.

    >>> exps = read_experiments(["data/prbs_payload0kg.csv"])      # doctest: +SKIP
    """
    from tlw.plant.foreign import read_foreign_file
    return [Experiment.from_stand(read_foreign_file(p, mapping) if mapping is not None
                                  else read_stand_csv(p), inputs=inputs, outputs=outputs)
            for p in paths]


def check_same_signals(exps: Sequence[Experiment]) -> None:
    """Experiments ``exps`` fitted together must have the same signals and sample time."""
    first = exps[0]
    for e in exps[1:]:
        if (e.input_names, e.output_names) != (first.input_names, first.output_names):
            raise IdentificationError(f"{e.name or 'experiment'}: expected signals {first.input_names} -> "
                                      f"{first.output_names}, got {e.input_names} -> {e.output_names}")
        if not np.isclose(e.dt_s, first.dt_s, rtol=1e-9):
            raise IdentificationError(f"{e.name or 'experiment'}: expected sample time {first.dt_s} s, "
                                      f"got {e.dt_s} s")


def integer_setting(name: str, value, lo: int) -> int:
    """The setting ``value`` as an integer >= ``lo`` (bools refused), or IdentificationError
    naming it ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise IdentificationError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return int(value)

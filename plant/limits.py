"""Limits on what the workbench reads and computes, checked before the work starts.

A file or a request that cannot fit is refused up front with one line naming the limit,
instead of a ``MemoryError`` (or a hang) half-way through: input files are read only up to
a stated size, only from regular files (``/dev/zero`` never ends), and TOML/JSON nesting
deeper than Python's parser can follow is reported, not raised as ``RecursionError``.

>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "a.toml"
>>> _ = p.write_text("x = 1\\n")
>>> read_toml(p, what="study definition")
{'x': 1}
"""

from __future__ import annotations

import json
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from .errors import TlwError

__all__ = ["MAX_CSV_BYTES", "MAX_TOML_BYTES", "MAX_JSON_BYTES", "MAX_SAMPLES", "check_input_file",
           "read_text_limited", "read_toml", "read_json", "first_non_finite", "check_samples"]

#: Largest stand-data CSV read (1 GiB; about 10 million samples of every stand channel).
MAX_CSV_BYTES = 1 << 30
#: Largest study, specification, parameter or mapping file (TOML).
MAX_TOML_BYTES = 4 << 20
#: Largest model file (JSON).
MAX_JSON_BYTES = 16 << 20
#: Most samples of one simulated record (about 2.8 h at the stand's 1 kHz; ~1 GB in memory
#: with the plant states and the measured channels).
MAX_SAMPLES = 10_000_000


def _size_text(n: int) -> str:
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:g} {unit}"
    return f"{n} bytes"


def check_input_file(path: str | os.PathLike[str], max_bytes: int, *, what: str = "file",
                     error: type[TlwError] = TlwError) -> Path:
    """`path` as a Path after checking that it is a regular file of at most `max_bytes`.

    Raises `error` (one line) for a missing, unreadable or non-regular file (a directory, a
    device, a pipe) and for one that is too large; `what` names the file in the message.
    """
    p = Path(os.fspath(path))
    try:
        st = p.stat()
    except FileNotFoundError:
        raise error(f"{p}: cannot read the {what}: no such file") from None
    except OSError as exc:
        raise error(f"{p}: cannot read the {what}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{p}: expected a {what}, got a directory")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{p}: expected a regular file as the {what}, got a device, pipe or socket")
    if st.st_size > max_bytes:
        raise error(f"{p}: {_size_text(st.st_size)} is larger than the {_size_text(max_bytes)} "
                    f"a {what} may have")
    return p


def read_text_limited(path: str | os.PathLike[str], max_bytes: int, *, what: str = "file",
                      error: type[TlwError] = TlwError) -> str:
    """The UTF-8 text of a regular file `path` of at most `max_bytes`; `error` otherwise
    (`what` names the file in the message)."""
    p = check_input_file(path, max_bytes, what=what, error=error)
    try:
        with open(p, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{p}: cannot read the {what}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:          # grew since the check
        raise error(f"{p}: larger than the {_size_text(max_bytes)} a {what} may have")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: expected a {what} in UTF-8 text, got undecodable bytes near byte "
                    f"{exc.start} (a binary file?)") from None


def read_toml(path: str | os.PathLike[str], *, what: str = "TOML file",
              error: type[TlwError] = TlwError, max_bytes: int = MAX_TOML_BYTES) -> dict[str, Any]:
    """The TOML file `path` of at most `max_bytes` parsed, with every failure as one line of
    `error` naming the file as `what`."""
    text = read_text_limited(path, max_bytes, what=what, error=error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise error(f"{path}: the {what} is nested too deeply to read") from None


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed (expected finite numbers)")


def read_json(path: str | os.PathLike[str], *, what: str = "JSON file",
              error: type[TlwError] = TlwError, max_bytes: int = MAX_JSON_BYTES,
              finite: bool = True) -> Any:
    """The JSON file `path` of at most `max_bytes` parsed, with every failure as one line of
    `error` naming the file as `what`. NaN and Infinity (not
    JSON) are refused unless `finite` is False (for a caller that names the key itself,
    :func:`first_non_finite`)."""
    text = read_text_limited(path, max_bytes, what=what, error=error)
    try:
        return json.loads(text, **({"parse_constant": _reject_constant} if finite else {}))
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    except ValueError as exc:
        raise error(f"{path}: {exc}") from None
    except RecursionError:
        raise error(f"{path}: the {what} is nested too deeply to read") from None


def first_non_finite(obj: Any, where: str = "") -> tuple[str, float] | None:
    """(key path, value) of the first NaN or infinity in parsed JSON `obj`, None if there is
    none: ``system.num[0]``; `where` is the key path of `obj` itself."""
    if isinstance(obj, float):
        return None if obj == obj and abs(obj) != float("inf") else (where or "value", obj)
    if isinstance(obj, dict):
        items = ((f"{where}.{k}" if where else str(k), v) for k, v in obj.items())
    elif isinstance(obj, list):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(obj))
    else:
        return None
    for key, value in items:
        found = first_non_finite(value, key)
        if found is not None:
            return found
    return None


def check_samples(duration_s: float, sample_rate_Hz: float, *, error: type[TlwError] = TlwError,
                  where: str = "record", max_samples: int = MAX_SAMPLES) -> int:
    """The number of samples of a record of `duration_s` [s] at `sample_rate_Hz` [Hz], refused
    above `max_samples` with `error` naming the record as `where`."""
    n = float(duration_s) * float(sample_rate_Hz)
    if not n <= max_samples:
        raise error(f"{where}: {duration_s:g} s at {sample_rate_Hz:g} Hz is {n:.3g} samples, more "
                    f"than the {max_samples:,} samples one record may have (shorten it or lower "
                    f"the sample rate)")
    return int(n)

"""The checks every layer runs on its settings, in one place: each returns the value as the
type the caller uses, or raises the caller's error type (``error=``, a
:class:`~tlw.plant.errors.TlwError` subclass) with one line naming the setting.

>>> positive("dt_s", 0.001)
0.001
>>> positive("dt_s", 0)
Traceback (most recent call last):
...
tlw.plant.errors.ParameterError: dt_s: expected a positive finite number, got 0
>>> finite_or_none(float("inf")) is None
True
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import ParameterError

__all__ = ["real", "positive", "non_negative", "finite_array", "finite_or_none"]


def real(name: str, value: Any, *, error: type[Exception] = ParameterError) -> float:
    """``value`` as a finite real number (bool is not a number here); otherwise ``error``
    naming it ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"{name}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise error(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _bounded(name: str, value: Any, error, zero_ok: bool) -> float:
    what = "non-negative" if zero_ok else "positive"
    ok = (not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
          and math.isfinite(float(value)) and (float(value) >= 0 if zero_ok else float(value) > 0))
    if not ok:
        raise error(f"{name}: expected a {what} finite number, got {value!r}")
    return float(value)


def positive(name: str, value: Any, *, error: type[Exception] = ParameterError,
             zero_ok: bool = False) -> float:
    """``value`` as a finite number > 0 (>= 0 with ``zero_ok``); otherwise ``error`` naming it
    ``name``."""
    return _bounded(name, value, error, zero_ok)


def non_negative(name: str, value: Any, *, error: type[Exception] = ParameterError) -> float:
    """``value`` as a finite number >= 0; otherwise ``error`` naming it ``name``."""
    return _bounded(name, value, error, True)


def finite_array(name: str, x: Any, *, error: type[Exception] = ParameterError) -> np.ndarray:
    """``x`` as a float array with every entry finite; the ``error`` names ``name`` and the
    first bad entry."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{name}: expected a real number or array, got {x!r}") from None
    bad = ~np.isfinite(a)
    if bad.any():
        where = "" if a.ndim == 0 else f" at index {np.argwhere(bad)[0].tolist()}"
        raise error(f"{name}: expected finite values, got {a[bad][0]!r}{where} "
                    f"({int(bad.sum())} of {a.size} not finite)")
    return a


def finite_or_none(x: Any) -> float | None:
    """A figure for a table or JSON: ``x`` as a float, or None when it is not finite."""
    x = float(x)
    return x if math.isfinite(x) else None

"""One JSON encoding for everything tlw writes: files, ``--json`` output and summaries.

- Mappings become objects and sequences (lists, tuples, numpy arrays) arrays, all the way
  down; numpy scalars become numbers; paths become strings.
- A number that is not finite (NaN, +-inf) is written as ``null``: the JSON standard has no
  such numbers, and every JSON reader takes ``null``. A figure that is null has no finite
  value: a margin without a crossover, a settling time of a run that did not settle.
- ``tlw_version`` (and the seed, where one was used) head every top-level object, so a file
  says what wrote it.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import PurePath
from typing import Any

__all__ = ["jsonable", "dumps"]


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON types (dict, list, str, int, float, bool, None)."""
    kind = type(obj)
    if kind is float:                  # the common case first: traces are long lists of them
        return obj if math.isfinite(obj) else None
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    # numpy's types are looked up only when numpy is loaded: no numpy object exists
    # otherwise, and `tlw kinematics --json` starts without importing numpy.
    np = sys.modules.get("numpy")
    if np is not None and isinstance(obj, np.ndarray):
        if obj.dtype.kind in "iub" or (obj.dtype.kind == "f" and np.isfinite(obj).all()):
            return obj.tolist()        # plain numbers already, converted in C
        obj = obj.tolist()
    elif np is not None and isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, bool):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [v if type(v) is float and math.isfinite(v) else jsonable(v) for v in obj]
    if isinstance(obj, PurePath):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def dumps(obj: Any, *, seed: int | None = None, indent: int | None = None) -> str:
    """The JSON text of ``obj``; a top-level mapping is headed by ``tlw_version`` (and
    ``seed`` when given), indented by ``indent`` spaces (default one line)."""
    data = jsonable(obj)
    if isinstance(data, dict):
        from tlw import __version__
        head = {"tlw_version": __version__}
        if seed is not None:
            head["seed"] = int(seed)
        data = {**head, **{k: v for k, v in data.items() if k not in head}}
    return json.dumps(data, indent=indent, allow_nan=False)

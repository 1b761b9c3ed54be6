"""A read-only mapping that can be copied, pickled and sent to worker processes.

``types.MappingProxyType`` is read-only but cannot be pickled or deep-copied, so a frozen
result or a controller holding one could not be copied for a fresh run or sent to a worker of
the robustness study. :class:`FrozenMapping` holds a private dict and offers only the
read-only :class:`collections.abc.Mapping` interface.

>>> m = FrozenMapping({"max_iter": 200})
>>> m["max_iter"], dict(m)
(200, {'max_iter': 200})
>>> m["max_iter"] = 1
Traceback (most recent call last):
...
TypeError: 'FrozenMapping' object does not support item assignment
>>> import copy, pickle
>>> copy.deepcopy(m) == m == pickle.loads(pickle.dumps(m))
True
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

__all__ = ["FrozenMapping"]


class FrozenMapping(Mapping):
    """A read-only copy of a mapping (keys and values as given; values are not copied).

    Parameters
    ----------
    data : Mapping, optional
        The entries (default none).
    **items
        More entries, after those of ``data``.
    """

    __slots__ = ("_data",)

    def __init__(self, data: Mapping | None = None, **items: Any) -> None:
        object.__setattr__(self, "_data", {**(dict(data) if data is not None else {}), **items})

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self) -> Iterator:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __setattr__(self, name, value):
        raise AttributeError(f"'FrozenMapping' object is read-only (cannot set {name!r})")

    def __reduce__(self):
        return (FrozenMapping, (self._data,))

    def __repr__(self) -> str:
        return f"FrozenMapping({self._data!r})"

    def __or__(self, other: Mapping) -> "FrozenMapping":
        return FrozenMapping({**self._data, **other})

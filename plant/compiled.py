"""The compiled plant's first build, said out loud.

numba compiles the plant and the closed loop on their first use after installation (tens of
seconds on a 2-core machine) and keeps the result in the per-user cache
(:func:`tlw.compiled_cache_dir`); later runs load it in well under a second. Without a word
the first run looks hung, so the first build of each compiled entry point is announced once,
on stderr (never on stdout, which may carry JSON).
"""

from __future__ import annotations

import os
import sys

__all__ = ["announce_first_build"]

_checked: set[int] = set()


def _is_cached(dispatcher) -> bool:
    """Whether numba's cache holds an index for ``dispatcher`` (True when it cannot tell)."""
    if dispatcher.signatures:            # compiled in this process already
        return True
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:               # a numba without this layout: stay quiet
        return True


def announce_first_build(dispatcher, what: str, typical_s: float) -> None:
    """Print one line to stderr before ``dispatcher``'s first compilation on this machine,
    naming what is compiled (``what``) and the typical compile time ``typical_s`` [s].

    Checked once per process and entry point, so the hot paths pay a set lookup.
    """
    key = id(dispatcher)
    if key in _checked:
        return
    _checked.add(key)
    if not _is_cached(dispatcher):
        from tlw import compiled_cache_dir
        print(f"tlw: compiling {what}, once on this machine (about {typical_s:.0f} s on 2 cores); "
              f"later runs load it from {compiled_cache_dir()}", file=sys.stderr, flush=True)

"""tlw: identification and control design for electrohydraulic positioning systems.

Importing the package points numba's on-disk cache of the compiled plant at a per-user cache
directory (the platform's convention), unless the user has chosen one with NUMBA_CACHE_DIR:
compiled files must never be written inside the installed package, where they would outlive
``pip uninstall`` and shadow a later installation.
"""

import os
import sys
from pathlib import Path

__version__ = "0.1.0"


def compiled_cache_dir() -> Path:
    """Where numba keeps the compiled plant: $NUMBA_CACHE_DIR, else the user's cache folder."""
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if chosen:
        return Path(chosen)
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
        return base / "tlw" / "Cache" / "numba"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "tlw" / "numba"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tlw" / "numba"


def _point_numba_cache() -> None:
    os.environ["NUMBA_CACHE_DIR"] = str(compiled_cache_dir())
    numba = sys.modules.get("numba")       # imported before tlw: its config was already read
    if numba is not None:
        numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


_point_numba_cache()

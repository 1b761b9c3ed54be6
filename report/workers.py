"""Local worker processes that die with the process that started them.

On Linux the kernel sends a worker SIGKILL when its parent exits
(``prctl(PR_SET_PDEATHSIG)``); elsewhere, and as a fallback, a watchdog thread in the worker
ends it once its parent has gone (it is then re-parented, so ``os.getppid()`` changes). A
worker also ignores Ctrl-C, which reaches the whole process group: the parent alone decides
what to stop. This module imports nothing heavy, so that a worker starts fast.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

__all__ = ["WATCHDOG_PERIOD_S", "die_with_parent"]

#: Seconds between two looks of a worker's watchdog at its parent.
WATCHDOG_PERIOD_S = 0.5
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Initializer of a worker process (``ProcessPoolExecutor(initializer=...)``): end this
    process when the process `parent_pid` that started it ends."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:            # the parent ended before prctl took effect
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(WATCHDOG_PERIOD_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="tlw-parent-watchdog", daemon=True).start()

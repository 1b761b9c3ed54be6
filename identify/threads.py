"""One BLAS thread for the identification fits, whatever the machine's default.

The linear fits factor tall, thin matrices (100,000 rows, about ten columns) block by block and
take SVDs and pseudo-inverses of matrices of a few dozen rows: each BLAS call is too small to
share among threads, and OpenBLAS's idle workers spin waiting for the next call, taking a core
from whatever else runs. On 2 cores shared with other work (medians of 11 fits on 100,000
samples, ``python benchmarks/run.py --only identify``): ARX(4, 4, 1) 0.50 s with the default
2 threads, 0.18 s with one; N4SID of order 3 3.7 s and 1.9 s; an output-error fit on 20,000
samples 6.8 s and 3.3 s; the grey-box fit uses a third less CPU. :func:`single_blas_thread`
limits BLAS to one thread for the duration of a fit and gives back the caller's setting.
"""

from __future__ import annotations

import contextlib
import threading

__all__ = ["single_blas_thread"]

_lock = threading.Lock()
_controller = None      # threadpoolctl's view of the loaded BLAS libraries, built on first use
_limiter = None         # the limit in force while _depth > 0
_depth = 0              # fits running under the limit, in any Python thread


def _blas_controller():
    global _controller
    if _controller is None:
        # imported on the first fit, not with the package: `tlw --help` never needs it
        from threadpoolctl import ThreadpoolController
        _controller = ThreadpoolController()     # ~10 ms to list the libraries: once
    return _controller


@contextlib.contextmanager
def single_blas_thread():
    """Limit BLAS to one thread inside the block; restore the caller's limits on exit.

    Usable as ``with single_blas_thread():`` or as a decorator ``@single_blas_thread()``.
    Nested and concurrent uses (several Python threads fitting at once) share one limit:
    the first to enter sets it, the last to leave restores the original thread counts, also
    when the block raises. OpenBLAS keeps one thread count per process, so other Python
    threads doing BLAS work meanwhile run single-threaded too.
    """
    global _limiter, _depth
    with _lock:
        if _depth == 0:
            _limiter = _blas_controller().limit(limits=1, user_api="blas")
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _limiter.restore_original_limits()
                _limiter = None

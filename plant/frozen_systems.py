"""Read-only python-control systems, for the frozen results that hold them (a linearisation,
an identified model, a design model): their matrices cannot be changed in place afterwards."""

import copy

import numpy as np

__all__ = ["read_only_system"]


def read_only_system(sys):
    """A copy of ``sys``, a python-control StateSpace or TransferFunction (or None), whose
    matrices (or coefficient arrays) are read-only, so that a system held by a frozen result
    cannot be changed behind its back; python-control's operations return new systems and accept
    it."""
    if sys is None:
        return None
    sys = copy.deepcopy(sys)
    arrays = [getattr(sys, n) for n in ("A", "B", "C", "D") if isinstance(getattr(sys, n, None), np.ndarray)]
    for name in ("num_array", "den_array"):
        holder = getattr(sys, name, None)
        if isinstance(holder, np.ndarray):
            arrays += [a for a in holder.ravel() if isinstance(a, np.ndarray)] + [holder]
    for a in arrays:
        a.flags.writeable = False
    return sys

"""Maximum-length sequences: the LFSR feedback taps and the bit generator behind PRBS."""

from __future__ import annotations

from typing import Mapping

import numpy as np
from .frozen_mapping import FrozenMapping

__all__ = ["MLS_TAPS", "mls_bits"]

#: Feedback taps of maximum-length Fibonacci LFSRs, orders 2..20: register stages (1..n) whose
#: XOR is fed back into stage 1. Source: P. Alfke, "Efficient Shift Registers, LFSR Counters,
#: and Long Pseudo-Random Sequence Generators", Xilinx application note XAPP052 (1996),
#: Table 3. XAPP052 uses XNOR feedback; XOR feedback with the same taps has the same
#: (primitive) characteristic polynomial and locks up in the all-zero state instead of the
#: all-one state. ``tests/test_signals.py`` checks primitivity of every entry algebraically.
MLS_TAPS: Mapping[int, tuple[int, ...]] = FrozenMapping({
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
    9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1),
    14: (14, 5, 3, 1), 15: (15, 14), 16: (16, 15, 13, 4), 17: (17, 14), 18: (18, 11),
    19: (19, 6, 2, 1), 20: (20, 17),
})


def mls_bits(order: int, state: int, count: int) -> np.ndarray:
    """``count`` output bits (stage ``order``) of the Fibonacci LFSR of :data:`MLS_TAPS`
    started from the non-zero register ``state`` (bit i-1 holds stage i)."""
    tap_mask = sum(1 << (t - 1) for t in MLS_TAPS[order])
    mask, top = (1 << order) - 1, order - 1
    out = bytearray(count)
    for i in range(count):
        out[i] = (state >> top) & 1
        state = ((state << 1) & mask) | ((state & tap_mask).bit_count() & 1)
    return np.frombuffer(bytes(out), dtype=np.uint8)

r"""Shortest round-trip formatting of float64 arrays as CSV, fast and exactly as repr() prints.

:func:`csv_rows` writes each value with the digits of Python's ``repr(float)`` (the shortest
decimal that reads back bit-identically), vectorised with numpy rather than formatted value
by value. :func:`~tlw.plant.standdata.write_stand_csv` writes its samples with it.

>>> import numpy as np
>>> b"".join(csv_rows(np.array([[0.1, 1e22], [-2.5e-7, 5e-324]])))
b'0.1,1e+22\n-2.5e-07,5e-324\n'
"""

from __future__ import annotations

import decimal
from collections.abc import Iterator
from fractions import Fraction

import numpy as np

__all__ = ["csv_rows"]

# Shortest round-trip formatting of float64, vectorised.
#
# For each value a = |x| the decimal exponent e puts y = a * 10**(16 - e) into [1e16, 1e17);
# y is computed exactly enough as a double-double (Dekker's product with 10**k as a
# double-double). Rounding y to p significant digits gives the candidate nearest to a; it
# reads back as a if it lies within half the gap to the neighbouring doubles. The smallest
# such p gives Python's repr() digits. Values outside [1e-290, 1e290], powers of two (unequal
# gaps) and candidates within 1e-9 of a tie or of the gap edge go through repr() instead; the
# tests compare the whole output with repr() on random values over the full exponent range.

_KMIN, _KMAX = -274, 306
_DEKKER = 134217729.0                    # 2**27 + 1
_TIE_BAND = 1e-9


def _dekker_split(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = v * _DEKKER
    hi = c - (c - v)
    return hi, v - hi


def _pow10_tables() -> tuple[np.ndarray, ...]:
    hi, lo = [], []
    for k in range(_KMIN, _KMAX + 1):
        exact = Fraction(10) ** k
        h = float(exact)
        hi.append(h)
        lo.append(float(exact - Fraction(h)))
    hi_a = np.array(hi)
    scale = 2.0 ** 60                    # split scaled down so that it cannot overflow
    hh, hl = _dekker_split(hi_a / scale)
    return hi_a, np.array(lo), hh * scale, hl * scale


_P10, _P10_LO, _P10_H, _P10_L = _pow10_tables()
_I10 = 10 ** np.arange(19, dtype=np.int64)
_PAIRS = np.frombuffer(b"".join(b"%02d" % i for i in range(100)), dtype=np.uint16)


def _times_pow10(a: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i = k - _KMIN
    ah, al = _dekker_split(a)
    p = a * _P10[i]
    err = ((ah * _P10_H[i] - p) + ah * _P10_L[i] + al * _P10_H[i]) + al * _P10_L[i]
    return p, err + a * _P10_LO[i]


def _shortest_digits(a: np.ndarray) -> tuple[np.ndarray, ...]:
    """Digits D, count P and exponent E with a = D * 10**(E - P + 1) as repr() prints it,
    for positive normal a that are not powers of two; and a mask of values left to repr()."""
    n = a.size
    e = np.floor(np.log10(a)).astype(np.int64)
    yh, yl = _times_pow10(a, 16 - e)
    up, down = yh >= 1e17, yh < 1e16
    fix = up | down
    if fix.any():
        e[fix] += up[fix].astype(np.int64) - down[fix]
        yh[fix], yl[fix] = _times_pow10(a[fix], 16 - e[fix])
    bad = (yh < 1e16) | (yh >= 1e17) | ((yh == 1e16) & (yl < 0))
    # Half the gap to the neighbouring doubles, scaled like y (> 0.555, so 17 digits always
    # round-trip).
    half_gap = 0.5 * np.spacing(a) * _P10[16 - e - _KMIN]
    base = yh.astype(np.int64)
    floor = np.floor(yl)
    digits = base + floor.astype(np.int64)
    frac = yl - floor
    digits += (frac > 0.5) | ((frac == 0.5) & (digits & 1 == 1))
    count = np.full(n, 17, np.int64)
    idx = np.flatnonzero(~bad)
    for p in range(16, 0, -1):
        if idx.size == 0:
            break
        q = _I10[17 - p]
        b = base[idx]
        lo = yl[idx]
        t = (b % q + lo) / q
        floor = np.floor(t)
        d = b // q + floor.astype(np.int64)
        frac = t - floor
        tie = frac == 0.5
        d += (frac > 0.5) | (tie & (d & 1 == 1))
        h = half_gap[idx]
        err = np.abs((d * q - b).astype(np.float64) - lo)
        ok = err < h
        unsure = np.abs(err - h) <= _TIE_BAND
        if q <= 10:          # only there can both neighbours of a near-tie read back as a
            unsure |= (np.abs(frac - 0.5) < _TIE_BAND) & ~tie
        if unsure.any():
            bad[idx[unsure]] = True
            ok &= ~unsure
        idx = idx[ok]
        digits[idx] = d[ok]
        count[idx] = p
    carry = digits >= _I10[count]
    if carry.any():
        digits[carry] //= 10
        e[carry] += 1
    while True:
        zero = (digits % 10 == 0) & (count > 1)
        if not zero.any():
            break
        digits[zero] //= 10
        count[zero] -= 1
    return digits, count, e, bad


def _decimal_parts(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shortest round-trip digits, digit count and decimal exponent of finite x (1-D)."""
    a = np.abs(x)
    digits = np.zeros(a.size, np.int64)
    count = np.ones(a.size, np.int64)
    exponent = np.zeros(a.size, np.int64)
    regular = (a >= 1e-290) & (a <= 1e290) & (np.frexp(a)[0] != 0.5)
    ri = np.flatnonzero(regular)
    d, p, e, bad = _shortest_digits(a[ri])
    digits[ri], count[ri], exponent[ri] = d, p, e
    slow = ~regular & (a != 0)
    slow[ri[bad]] = True
    for i in np.flatnonzero(slow).tolist():
        parts = decimal.Decimal(repr(float(a[i]))).normalize().as_tuple()
        digits[i] = int("".join(map(str, parts.digits)))
        count[i] = len(parts.digits)
        exponent[i] = int(parts.exponent) + len(parts.digits) - 1
    return digits, count, exponent


# Each value is first spread over a 28-byte source slot, then gathered into its output bytes
# by a layout chosen by (sign, positional or exponent form, decimal point, digit count).
# Slot: 0 first digit, 1 '0', 2..17 digits 2..17, 18 '.', 19 '-', 20 'e', 21 '+',
# 22 exponent hundreds, 23 separator, 24..25 exponent tens and units.
_SLOT, _WIDTH = 28, 25
_CHUNK_VALUES = 16384


def _layouts() -> tuple[np.ndarray, np.ndarray]:
    def dig(i: int) -> int:
        return 0 if i == 0 else i + 1

    index = np.zeros((816, _WIDTH), np.int32)
    length = np.zeros(816, np.int64)

    def put(key: int, seq: list[int]) -> None:
        index[key, :len(seq)] = seq
        length[key] = len(seq)

    for neg in (0, 1):
        sign = [19] if neg else []
        for point in range(-3, 17):          # digits before the decimal point (repr style)
            for p in range(1, 18):
                if point <= 0:
                    seq = [1, 18] + [1] * (-point) + [dig(i) for i in range(p)]
                elif point >= p:
                    seq = [dig(i) for i in range(p)] + [1] * (point - p) + [18, 1]
                else:
                    seq = ([dig(i) for i in range(point)] + [18]
                           + [dig(i) for i in range(point, p)])
                put(408 * neg + (point + 3) * 17 + p - 1, sign + seq + [23])
        for p in range(1, 18):
            for three in (0, 1):
                for eneg in (0, 1):
                    seq = [0] + ([18] + [dig(i) for i in range(1, p)] if p > 1 else [])
                    seq += [20, 19 if eneg else 21] + ([22, 24, 25] if three else [24, 25])
                    put(408 * neg + 340 + (p - 1) * 4 + three * 2 + eneg, sign + seq + [23])
    return index, length


_LAYOUT, _LAYOUT_LEN = _layouts()


def csv_rows(values: np.ndarray) -> Iterator[bytes]:
    """CSV lines of ``values``, a finite float64 array ``(n_rows, n_cols)``, each value as
    repr() writes it, in chunks of bytes."""
    n, m = values.shape
    rows = max(1, _CHUNK_VALUES // m)
    src = np.empty((rows * m, _SLOT), np.uint8)
    src[:, 1], src[:, 18], src[:, 19], src[:, 20], src[:, 21] = b"0.-e+"
    seps = np.full(m, ord(","), np.uint8)
    seps[-1] = ord("\n")
    src[:, 23] = np.tile(seps, rows)
    pairs = src.view(np.uint16)
    offsets = (np.arange(rows * m, dtype=np.int32) * _SLOT)[:, None]
    positions = np.arange(_WIDTH)
    for r0 in range(0, n, rows):
        x = np.ascontiguousarray(values[r0:r0 + rows]).ravel()
        size = x.size
        digits, count, exponent = _decimal_parts(x)
        full = digits * _I10[17 - count]                 # exactly 17 digits
        lead = full // _I10[16]
        rest = full - lead * _I10[16]
        high = (rest // 100_000_000).astype(np.uint32)
        low = (rest % 100_000_000).astype(np.uint32)
        s, s2 = src[:size], pairs[:size]
        s[:, 0] = lead + 48
        for c in (4, 3, 2, 1):
            s2[:, c] = _PAIRS[high % 100]
            high //= 100
        for c in (8, 7, 6, 5):
            s2[:, c] = _PAIRS[low % 100]
            low //= 100
        mag = np.abs(exponent)
        s[:, 22] = mag // 100 + 48
        s2[:, 12] = _PAIRS[mag % 100]
        key = np.where((exponent >= -4) & (exponent <= 15), (exponent + 4) * 17 + count - 1,
                       340 + (count - 1) * 4 + (mag >= 100) * 2 + (exponent < 0))
        key += 408 * np.signbit(x)
        out = s.ravel()[offsets[:size] + _LAYOUT[key]]
        yield out[positions < _LAYOUT_LEN[key][:, None]].tobytes()

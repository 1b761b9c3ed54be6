"""Excitation signals for the stand: step, multisine, PRBS and APRBS valve commands.

The paper identified the plant with a step, a combination of harmonic signals
(multisine), random binary signals of constant amplitude (PRBS) and of variable amplitude
(APRBS), each fed to the valve amplifier as a voltage command. Every generator returns an
:class:`Excitation`: read-only ``time_s`` and ``command_V`` arrays of shape ``(n,)`` on the grid
``t_k = k / sample_rate_Hz``, ``k = 0 .. n-1``, ``n = round(duration_s * sample_rate_Hz)``, plus
the settings that regenerate it bit for bit (on the same numpy/scipy build)::

    make_excitation(exc.kind, **exc.settings)

Every setting is validated once; an invalid one raises :class:`SignalError` with a one-line
message naming the setting, what was expected and what was received.

>>> exc = prbs(duration_s=1.0, sample_rate_Hz=1000.0, amplitude_V=2.0, order=7, seed=3)
>>> exc.kind, exc.command_V.shape, exc.period_samples
('prbs', (1000,), 127)
>>> sorted(set(exc.command_V.tolist()))
[-2.0, 2.0]
>>> again = make_excitation(exc.kind, **exc.settings)
>>> bool((again.command_V == exc.command_V).all())
True
"""

from __future__ import annotations

import inspect
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .crest import clip_phases, cosines, crest_factor, lp_phases
from .errors import SignalError
from .mls import MLS_TAPS, mls_bits

__all__ = [
    "Excitation", "step", "multisine", "prbs", "aprbs", "make_excitation", "crest_factor",
    "KINDS", "MLS_TAPS",
]

#: Clock frequency of a PRBS per hertz of the band it must cover (see :func:`prbs`).
PRBS_CLOCK_PER_BAND = 2.5

_TOL = 1e-9  # relative slack when a time or frequency must fall on the sample grid


@dataclass(frozen=True, eq=False)
class Excitation:
    """A sampled valve command and the settings that made it.

    Build with :func:`step`, :func:`multisine`, :func:`prbs`, :func:`aprbs` or
    :func:`make_excitation` rather than directly.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    time_s : ndarray, shape (n,)
        Sample times ``k / sample_rate_Hz`` [s], read-only.
    command_V : ndarray, shape (n,)
        Valve-amplifier command [V], read-only.
    frequencies_Hz : ndarray, shape (n_lines,)
        Excited frequencies of a multisine [Hz] (integer multiples of ``1 / period``), read-only;
        empty for the other kinds.
    period_samples : int or None
        Samples per period of a periodic signal (multisine, PRBS); ``None`` for step and APRBS.
    settings_json : str
        The settings as JSON text; use :attr:`settings` for a dict.
    """

    kind: str
    time_s: np.ndarray
    command_V: np.ndarray
    frequencies_Hz: np.ndarray
    period_samples: int | None
    settings_json: str

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise SignalError(f"kind: expected one of {list(KINDS)}, got {self.kind!r}")
        arrays = {}
        for name in ("time_s", "command_V", "frequencies_Hz"):
            a = np.array(getattr(self, name), dtype=float, copy=True)
            if a.ndim != 1 or not np.all(np.isfinite(a)):
                raise SignalError(f"{name}: expected a finite 1-D array, got shape {a.shape}")
            a.setflags(write=False)
            arrays[name] = a
            object.__setattr__(self, name, a)
        if arrays["time_s"].shape != arrays["command_V"].shape or arrays["time_s"].size < 2:
            raise SignalError(
                f"command_V: expected the shape of time_s {arrays['time_s'].shape} with at least "
                f"2 samples, got {arrays['command_V'].shape}")
        period = self.period_samples
        if period is not None and (isinstance(period, bool) or not isinstance(period, int)
                                   or period < 1):
            raise SignalError(
                f"period_samples: expected None or a positive integer, got {period!r}")
        try:
            settings = json.loads(self.settings_json)
        except (TypeError, ValueError):
            settings = None
        if not isinstance(settings, dict):
            raise SignalError(f"settings_json: expected a JSON object, got {self.settings_json!r}")

    @property
    def settings(self) -> dict[str, Any]:
        """Every setting, seed included, as a fresh plain JSON-serialisable dict."""
        return json.loads(self.settings_json)

    @property
    def sample_rate_Hz(self) -> float:
        """Sample rate [Hz]."""
        return float(self.settings["sample_rate_Hz"])

    @property
    def n_samples(self) -> int:
        """Number of samples n."""
        return int(self.time_s.size)


# ---------------------------------------------------------------------------- validation


def _number(name: str, value: Any, *, rule: str = "finite") -> float:
    """A finite float obeying ``rule`` ('finite', 'positive', 'non-negative', 'non-zero')."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SignalError(f"{name}: expected a {rule} number, got {value!r}")
    v = float(value)
    ok = math.isfinite(v) and {
        "finite": True, "positive": v > 0, "non-negative": v >= 0, "non-zero": v != 0,
    }[rule]
    if not ok:
        raise SignalError(f"{name}: expected a {rule} finite number, got {value!r}")
    return v


def _integer(name: str, value: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise SignalError(f"{name}: expected an integer, got {value!r}")
    v = int(value)
    if v < lo or (hi is not None and v > hi):
        span = f"in {lo}..{hi}" if hi is not None else f">= {lo}"
        raise SignalError(f"{name}: expected an integer {span}, got {v}")
    return v


def _grid(duration_s: Any, sample_rate_Hz: Any) -> tuple[float, float, int]:
    duration = _number("duration_s", duration_s, rule="positive")
    rate = _number("sample_rate_Hz", sample_rate_Hz, rule="positive")
    n = int(round(duration * rate))
    if n < 2:
        raise SignalError(
            f"duration_s: expected at least 2 samples, got {duration} s * {rate} Hz "
            f"= {n} sample(s)")
    return duration, rate, n


def _check_range(peak_V: float, command_max_V: Any, what: str) -> float | None:
    """Raise if the largest |command| exceeds ``command_max_V`` (when given)."""
    if command_max_V is None:
        return None
    cmax = _number("command_max_V", command_max_V, rule="positive")
    if peak_V > cmax * (1 + _TOL):
        raise SignalError(f"{what}: expected a peak command of at most command_max_V = {cmax} V, "
                          f"got {peak_V} V")
    return cmax


def _samples(name: str, time_s: float, rate: float) -> int:
    """``time_s * rate`` as a whole number of samples, or raise."""
    k = round(time_s * rate)
    if abs(time_s * rate - k) > _TOL * max(1.0, abs(k)):
        raise SignalError(f"{name}: expected a whole number of sample periods 1/{rate} s, "
                          f"got {time_s} s = {time_s * rate} samples")
    return int(k)


def _finish(kind: str, rate: float, n: int, command: np.ndarray, settings: dict,
            frequencies_Hz: np.ndarray | None = None, period: int | None = None) -> Excitation:
    return Excitation(
        kind=kind, time_s=np.arange(n) / rate, command_V=command,
        frequencies_Hz=np.empty(0) if frequencies_Hz is None else frequencies_Hz,
        period_samples=period, settings_json=json.dumps(settings))


# ---------------------------------------------------------------------------- step


def step(duration_s: float, sample_rate_Hz: float, amplitude_V: float, *,
         step_time_s: float = 0.0, offset_V: float = 0.0,
         command_max_V: float | None = None) -> Excitation:
    """A step of ``amplitude_V`` on top of ``offset_V`` at ``step_time_s``.

    Parameters
    ----------
    duration_s : float
        Signal length [s].
    sample_rate_Hz : float
        Sample rate [Hz].
    amplitude_V : float
        Step height [V], non-zero; negative for a step down.
    step_time_s : float
        Time of the step [s], in ``[0, duration_s)``; the first sample at or after it takes
        ``offset_V + amplitude_V``, the samples before it ``offset_V``.
    offset_V : float
        Command before the step [V].
    command_max_V : float, optional
        Command range +-[V]; if given, both levels must lie in it.

    Returns
    -------
    Excitation

    >>> step(0.005, 1000.0, 2.0, step_time_s=0.002).command_V.tolist()
    [0.0, 0.0, 2.0, 2.0, 2.0]
    """
    duration, rate, n = _grid(duration_s, sample_rate_Hz)
    amp = _number("amplitude_V", amplitude_V, rule="non-zero")
    t_step = _number("step_time_s", step_time_s, rule="non-negative")
    if not t_step < duration:
        raise SignalError(f"step_time_s: expected a time in [0, duration_s = {duration}) s, "
                          f"got {t_step} s")
    offset = _number("offset_V", offset_V)
    cmax = _check_range(max(abs(offset), abs(offset + amp)), command_max_V, "amplitude_V")
    k_step = math.ceil(t_step * rate - _TOL * max(1.0, t_step * rate))
    command = np.full(n, offset)
    command[k_step:] = offset + amp
    settings = dict(duration_s=duration, sample_rate_Hz=rate, amplitude_V=amp,
                    step_time_s=t_step, offset_V=offset, command_max_V=cmax)
    return _finish("step", rate, n, command, settings)


# ---------------------------------------------------------------------------- multisine


def _harmonics(k_lo: int, k_hi: int, n_lines: int | None, grid: str) -> np.ndarray:
    available = k_hi - k_lo + 1
    if n_lines is None:
        if grid == "linear":
            return np.arange(k_lo, k_hi + 1)
        n_lines = min(available, int(round(20 * math.log10(k_hi / k_lo))) + 1)
    if n_lines > available:
        raise SignalError(f"n_lines: expected at most the {available} harmonics in the band, "
                          f"got {n_lines}")
    if grid == "linear":
        target = np.linspace(k_lo, k_hi, n_lines)
    else:
        target = np.geomspace(k_lo, k_hi, n_lines)
    k = np.round(target).astype(int)
    for i in range(1, n_lines):                    # distinct harmonics where the log grid
        k[i] = max(k[i], k[i - 1] + 1)             # is denser than the harmonic grid ...
    k[-1] = min(k[-1], k_hi)
    for i in range(n_lines - 2, -1, -1):           # ... kept inside [k_lo, k_hi]
        k[i] = min(k[i], k[i + 1] - 1)
    return k


def multisine(duration_s: float, sample_rate_Hz: float, amplitude_V: float, f_min_Hz: float,
              f_max_Hz: float, *, n_lines: int | None = None, grid: str = "log",
              period_s: float | None = None, phases: str = "optimised", seed: int = 0,
              offset_V: float = 0.0, command_max_V: float | None = None) -> Excitation:
    """A periodic sum of equal-amplitude cosines with a low crest factor.

    The excited frequencies are integer multiples of ``1 / period_s`` in
    ``[f_min_Hz, f_max_Hz]``, so an FFT over whole periods sees energy at those lines only.
    Phases (``phases="optimised"``): Schroeder's phases ``-(2 pi / F) sum_{l<i} (k_i - k_l)``
    for the F lines at harmonics ``k_1 < ... < k_F`` (IEEE Trans. Inf. Theory 16, 1970; this is
    ``-pi i (i-1) / F`` for consecutive harmonics), perturbed by a seeded uniform +-pi/8 rad
    per line so that each seed gives another realisation, improved by iterative clipping
    (Van der Ouderaa et al. 1988, 100 iterations at 0.9 x peak) and polished by Guillaume's
    L_p minimisation (p = 8..512). The
    optimisation runs on the period sampled with ``min(n_period, max(2048, 32 k_max))`` points
    (k_max the highest harmonic), which keeps long periods fast (a 10^5-sample period takes
    1-2 s). The result is scaled so that ``max|command_V - offset_V| = amplitude_V``.
    Measured crest factors: 1.35-1.43 on linear grids of 20 to 20 000 lines (Schroeder alone
    1.66-1.90, random phases 2.4-4.7); about 2.0-2.3 on sparse log grids of 40-60 lines over
    2.8-3 decades (Schroeder 3.2-3.9, random 3.3-4.1), where few lines share each octave.

    Parameters
    ----------
    duration_s : float
        Signal length [s]; a whole number of periods.
    sample_rate_Hz : float
        Sample rate [Hz].
    amplitude_V : float
        Peak deviation from ``offset_V`` [V], positive.
    f_min_Hz, f_max_Hz : float
        Band [Hz], ``0 < f_min_Hz < f_max_Hz < sample_rate_Hz / 2``.
    n_lines : int, optional
        Number of excited lines. Default: every harmonic in the band on the linear grid,
        20 lines per decade (at most every harmonic) on the log grid.
    grid : {"log", "linear"}
        Spacing of the lines; on the log grid the lines are the nearest distinct harmonics to
        a geometric sequence from the lowest to the highest harmonic in the band.
    period_s : float, optional
        Period [s], a whole number of samples; default ``duration_s``.
    phases : {"optimised", "schroeder", "random"}
        Phase choice: optimised as above; Schroeder's phases alone (seed unused); or phases
        uniform in [0, 2 pi) drawn from the seed (a random-phase multisine).
    seed : int
        Seed of ``np.random.default_rng``, >= 0.
    offset_V : float
        Mean command [V].
    command_max_V : float, optional
        Command range +-[V]; if given, ``|offset_V| + amplitude_V`` must lie in it.

    Returns
    -------
    Excitation
        With ``frequencies_Hz`` the excited lines and ``period_samples`` the period.

    >>> exc = multisine(10.0, 1000.0, 1.0, 0.5, 20.0, grid="linear")
    >>> exc.frequencies_Hz[:3].tolist(), exc.frequencies_Hz.size
    ([0.5, 0.6, 0.7], 196)
    >>> float(np.max(np.abs(exc.command_V))), crest_factor(exc.command_V) < 1.5
    (1.0, True)
    """
    duration, rate, n = _grid(duration_s, sample_rate_Hz)
    amp = _number("amplitude_V", amplitude_V, rule="positive")
    f_lo = _number("f_min_Hz", f_min_Hz, rule="positive")
    f_hi = _number("f_max_Hz", f_max_Hz, rule="positive")
    if not f_lo < f_hi:
        raise SignalError(f"f_min_Hz: expected below f_max_Hz = {f_hi} Hz, got {f_lo} Hz")
    if not f_hi < rate / 2:
        raise SignalError(f"f_max_Hz: expected below the Nyquist frequency sample_rate_Hz / 2 = "
                          f"{rate / 2} Hz, got {f_hi} Hz")
    if grid not in ("log", "linear"):
        raise SignalError(f"grid: expected 'log' or 'linear', got {grid!r}")
    if phases not in ("optimised", "schroeder", "random"):
        raise SignalError(f"phases: expected 'optimised', 'schroeder' or 'random', got {phases!r}")
    if n_lines is not None:
        n_lines = _integer("n_lines", n_lines, 1)
    seed = _integer("seed", seed, 0)
    offset = _number("offset_V", offset_V)
    cmax = _check_range(abs(offset) + amp, command_max_V, "amplitude_V")
    if period_s is None:
        n_period = n
    else:
        period_s = _number("period_s", period_s, rule="positive")
        n_period = _samples("period_s", period_s, rate)
        if n_period < 2 or n % n_period:
            raise SignalError(f"period_s: expected a whole fraction of duration_s = {duration} s "
                              f"(n = {n} samples), got {period_s} s = {n_period} samples")
    df = rate / n_period
    k_lo = max(1, math.ceil(f_lo / df - _TOL))
    k_hi = math.floor(f_hi / df + _TOL)
    if k_hi < k_lo:
        raise SignalError(f"f_min_Hz, f_max_Hz: expected a band holding a harmonic of "
                          f"1/period = {df} Hz, got [{f_lo}, {f_hi}] Hz")
    lines = _harmonics(k_lo, k_hi, n_lines, grid)

    rng = np.random.default_rng(seed)
    if phases == "random":
        ph = rng.uniform(0.0, 2 * np.pi, lines.size)
    else:                                 # Schroeder: -2 pi / F sum_{l<i} (k_i - k_l)
        ph = -2 * np.pi / lines.size * (np.arange(lines.size) * lines - np.cumsum(lines)
                                        + lines)
    if phases == "optimised" and lines.size > 1:
        ph = ph + rng.uniform(-np.pi / 8, np.pi / 8, lines.size)
        n_opt = min(n_period, max(2048, 32 * int(lines[-1])))
        start = clip_phases(n_opt, lines, ph)
        polished = lp_phases(n_opt, lines, start)
        peaks = [np.max(np.abs(cosines(n_opt, lines, p))) for p in (start, polished)]
        ph = polished if peaks[1] <= peaks[0] else start
    x = cosines(n_period, lines, ph)
    x = x / np.max(np.abs(x))
    command = offset + amp * np.tile(x, n // n_period)
    settings = dict(duration_s=duration, sample_rate_Hz=rate, amplitude_V=amp, f_min_Hz=f_lo,
                    f_max_Hz=f_hi, n_lines=n_lines, grid=grid, period_s=period_s,
                    phases=phases, seed=seed, offset_V=offset, command_max_V=cmax)
    return _finish("multisine", rate, n, command, settings, lines * rate / n_period, n_period)


# ---------------------------------------------------------------------------- PRBS


def prbs(duration_s: float, sample_rate_Hz: float, amplitude_V: float, *,
         order: int | None = None, clock_period_s: float | None = None,
         band_Hz: float | None = None, seed: int = 0, offset_V: float = 0.0,
         command_max_V: float | None = None) -> Excitation:
    """A maximum-length binary sequence: levels ``offset_V +- amplitude_V``.

    The bits come from the Fibonacci LFSR of order ``order`` with the taps of
    :data:`MLS_TAPS`; a period holds ``2**order - 1`` clocks, one more +amplitude than
    -amplitude clock, and its periodic autocorrelation is ``-1/(2**order - 1)`` off the peak.
    Each clock lasts a whole number m of samples. The sequence repeats (or is cut) to fill the
    duration.

    Parameters
    ----------
    duration_s : float
        Signal length [s].
    sample_rate_Hz : float
        Sample rate [Hz].
    amplitude_V : float
        Level deviation from ``offset_V`` [V], positive.
    order : int, optional
        Register length, 2..20. Default: the largest order whose period fits in the duration.
    clock_period_s : float, optional
        Clock period [s], a whole number of samples. Give this or ``band_Hz``, not both.
    band_Hz : float, optional
        Upper edge of the band to excite [Hz]. Rule: m = floor(sample_rate_Hz / (2.5 band_Hz)),
        the slowest whole-sample clock at or above 2.5 band_Hz, so at the band edge the PRBS
        spectrum ``sinc^2(f / f_clock)`` is at most 2.4 dB below its low-frequency level (-3 dB
        is at 0.443 f_clock). Neither given: one sample per clock.
    seed : int
        Seed of ``np.random.default_rng``, >= 0; draws the non-zero initial register state,
        i.e. which cyclic shift of the sequence is output.
    offset_V : float
        Mean level [V].
    command_max_V : float, optional
        Command range +-[V]; if given, ``|offset_V| + amplitude_V`` must lie in it.

    Returns
    -------
    Excitation
        With ``period_samples = (2**order - 1) * m``.

    >>> prbs(0.014, 1000.0, 1.0, order=3, clock_period_s=0.002).command_V.tolist()
    [1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0]
    """
    duration, rate, n = _grid(duration_s, sample_rate_Hz)
    amp = _number("amplitude_V", amplitude_V, rule="positive")
    seed = _integer("seed", seed, 0)
    offset = _number("offset_V", offset_V)
    cmax = _check_range(abs(offset) + amp, command_max_V, "amplitude_V")
    if clock_period_s is not None and band_Hz is not None:
        raise SignalError(f"band_Hz: expected either clock_period_s or band_Hz, got both "
                          f"(clock_period_s = {clock_period_s}, band_Hz = {band_Hz})")
    if clock_period_s is not None:
        clock_period_s = _number("clock_period_s", clock_period_s, rule="positive")
        m = _samples("clock_period_s", clock_period_s, rate)
        if m < 1:
            raise SignalError(f"clock_period_s: expected at least one sample period 1/{rate} s, "
                              f"got {clock_period_s} s")
    elif band_Hz is not None:
        band_Hz = _number("band_Hz", band_Hz, rule="positive")
        limit = rate / PRBS_CLOCK_PER_BAND
        if band_Hz > limit * (1 + _TOL):
            raise SignalError(f"band_Hz: expected at most sample_rate_Hz / {PRBS_CLOCK_PER_BAND}"
                              f" = {limit} Hz so the clock fits the sample rate, got {band_Hz} Hz")
        m = max(1, math.floor(rate / (PRBS_CLOCK_PER_BAND * band_Hz) + _TOL))
    else:
        m = 1
    if order is None:
        fits = [k for k in MLS_TAPS if (2 ** k - 1) * m <= n]
        if not fits:
            raise SignalError(f"duration_s: expected room for one period of order 2 (3 clocks of "
                              f"{m} samples), got {n} samples")
        nbits = max(fits)
    else:
        nbits = _integer("order", order, min(MLS_TAPS), max(MLS_TAPS))
    period = 2 ** nbits - 1
    state = int(np.random.default_rng(seed).integers(1, period + 1))
    bits = mls_bits(nbits, state, min(period, -(-n // m)))
    chips = np.resize(bits, -(-n // m))
    command = offset + amp * (2.0 * np.repeat(chips, m)[:n] - 1.0)
    settings = dict(duration_s=duration, sample_rate_Hz=rate, amplitude_V=amp, order=order,
                    clock_period_s=clock_period_s, band_Hz=band_Hz, seed=seed, offset_V=offset,
                    command_max_V=cmax)
    return _finish("prbs", rate, n, command, settings, period=period * m)


# ---------------------------------------------------------------------------- APRBS


def aprbs(duration_s: float, sample_rate_Hz: float, amplitude_min_V: float,
          amplitude_max_V: float, min_hold_s: float, max_hold_s: float, *, seed: int = 0,
          symmetric: bool = True, offset_V: float = 0.0,
          command_max_V: float | None = None) -> Excitation:
    """An amplitude-modulated random binary signal: random levels held for random times.

    Each segment draws its hold time uniformly from the whole numbers of samples in
    ``[min_hold_s, max_hold_s]`` and its level uniformly from
    ``[-amplitude_max_V, -amplitude_min_V] U [amplitude_min_V, amplitude_max_V]``
    (``symmetric=True``: a uniform magnitude with a fair random sign) or from
    ``[amplitude_min_V, amplitude_max_V]`` (``symmetric=False``); the command is
    ``offset_V + level``. The last segment is cut at the end of the duration.

    Parameters
    ----------
    duration_s : float
        Signal length [s].
    sample_rate_Hz : float
        Sample rate [Hz].
    amplitude_min_V, amplitude_max_V : float
        Level range [V]; symmetric: ``0 <= min <= max``, ``max > 0``; else ``min < max``.
    min_hold_s, max_hold_s : float
        Hold-time range [s], positive, holding at least one whole number of samples.
    seed : int
        Seed of ``np.random.default_rng``, >= 0.
    symmetric : bool
        Level set, see above.
    offset_V : float
        Command the levels are added to [V].
    command_max_V : float, optional
        Command range +-[V]; if given, every possible level must lie in it.

    Returns
    -------
    Excitation

    >>> exc = aprbs(2.0, 1000.0, 0.5, 2.0, 0.05, 0.2, seed=1)
    >>> bool(np.all((np.abs(exc.command_V) >= 0.5) & (np.abs(exc.command_V) <= 2.0)))
    True
    """
    duration, rate, n = _grid(duration_s, sample_rate_Hz)
    a_lo = _number("amplitude_min_V", amplitude_min_V)
    a_hi = _number("amplitude_max_V", amplitude_max_V)
    if not isinstance(symmetric, bool):
        raise SignalError(f"symmetric: expected True or False, got {symmetric!r}")
    if symmetric and not (0 <= a_lo <= a_hi and a_hi > 0):
        raise SignalError(f"amplitude_min_V: expected 0 <= amplitude_min_V <= amplitude_max_V = "
                          f"{a_hi} V (and amplitude_max_V > 0) for symmetric levels, got {a_lo} V")
    if not symmetric and not a_lo < a_hi:
        raise SignalError(f"amplitude_min_V: expected below amplitude_max_V = {a_hi} V, "
                          f"got {a_lo} V")
    t_lo = _number("min_hold_s", min_hold_s, rule="positive")
    t_hi = _number("max_hold_s", max_hold_s, rule="positive")
    h_lo = max(1, math.ceil(t_lo * rate - _TOL * max(1.0, t_lo * rate)))
    h_hi = math.floor(t_hi * rate + _TOL * max(1.0, t_hi * rate))
    if h_hi < h_lo:
        raise SignalError(f"max_hold_s: expected a range [min_hold_s, max_hold_s] holding a whole "
                          f"number of samples, at least {h_lo} / {rate} s, got {t_hi} s")
    seed = _integer("seed", seed, 0)
    offset = _number("offset_V", offset_V)
    peak = max(abs(offset + a_hi), abs(offset - a_hi) if symmetric else abs(offset + a_lo))
    cmax = _check_range(peak, command_max_V, "amplitude_max_V")
    rng = np.random.default_rng(seed)
    count = -(-n // h_lo)                       # enough segments even if all are shortest
    holds = rng.integers(h_lo, h_hi + 1, size=count)
    levels = rng.uniform(a_lo, a_hi, size=count)
    if symmetric:
        levels = levels * rng.choice(np.array([-1.0, 1.0]), size=count)
    command = offset + np.repeat(levels, holds)[:n]
    settings = dict(duration_s=duration, sample_rate_Hz=rate, amplitude_min_V=a_lo,
                    amplitude_max_V=a_hi, min_hold_s=t_lo, max_hold_s=t_hi, seed=seed,
                    symmetric=symmetric, offset_V=offset, command_max_V=cmax)
    return _finish("aprbs", rate, n, command, settings)


# ---------------------------------------------------------------------------- dispatch

_GENERATORS = {"step": step, "multisine": multisine, "prbs": prbs, "aprbs": aprbs}
#: The excitation kinds :func:`make_excitation` knows.
KINDS: tuple[str, ...] = tuple(_GENERATORS)


def make_excitation(kind: str, **settings: Any) -> Excitation:
    """Build an excitation of ``kind`` from keyword settings (the inverse of ``.settings``).

    Parameters
    ----------
    kind : {"step", "multisine", "prbs", "aprbs"}
        The generator: :func:`step`, :func:`multisine`, :func:`prbs` or :func:`aprbs`.
    **settings
        That generator's arguments by name; unknown or missing names raise
        :class:`SignalError`.

    Returns
    -------
    Excitation

    >>> exc = make_excitation("step", duration_s=1.0, sample_rate_Hz=100.0, amplitude_V=1.0)
    >>> exc.settings["step_time_s"]
    0.0
    >>> try:
    ...     make_excitation("chirp", duration_s=1.0)
    ... except SignalError as err:
    ...     print(err)
    kind: expected one of ['step', 'multisine', 'prbs', 'aprbs'], got 'chirp'
    """
    if not isinstance(kind, str) or kind not in _GENERATORS:
        raise SignalError(f"kind: expected one of {list(KINDS)}, got {kind!r}")
    generator = _GENERATORS[kind]
    params = inspect.signature(generator).parameters
    unknown = sorted(set(settings) - set(params))
    if unknown:
        raise SignalError(f"{kind} settings: expected keywords among {list(params)}, "
                          f"got unknown {unknown}")
    missing = [p for p, v in params.items() if v.default is inspect.Parameter.empty
               and p not in settings]
    if missing:
        raise SignalError(f"{kind} settings: expected the required keywords {missing}, "
                          f"got only {sorted(settings)}")
    return generator(**settings)

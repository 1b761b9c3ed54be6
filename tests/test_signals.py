"""Tests of tlw.plant.signals: time grid, regeneration, multisine spectrum and crest factor,
PRBS maximum-length properties, APRBS ranges and the validation messages."""

import dataclasses
import json
import math

import numpy as np
import pytest

from tlw.plant.errors import SignalError
from tlw.plant.signals import (KINDS, MLS_TAPS, Excitation, aprbs, crest_factor,
                               make_excitation, multisine, prbs, step)

FS = 1000.0

EXAMPLES = {
    "step": dict(duration_s=0.5, sample_rate_Hz=FS, amplitude_V=2.0, step_time_s=0.1,
                 offset_V=-0.5),
    "multisine": dict(duration_s=2.0, sample_rate_Hz=FS, amplitude_V=3.0, f_min_Hz=0.5,
                      f_max_Hz=40.0, period_s=1.0, grid="log", n_lines=25, seed=4,
                      offset_V=0.25, command_max_V=10.0),
    "prbs": dict(duration_s=1.3, sample_rate_Hz=FS, amplitude_V=1.5, band_Hz=80.0, seed=9),
    "aprbs": dict(duration_s=1.0, sample_rate_Hz=FS, amplitude_min_V=0.2, amplitude_max_V=4.0,
                  min_hold_s=0.01, max_hold_s=0.05, seed=2),
}


# ---------------------------------------------------------------- common contract

@pytest.mark.parametrize("kind", KINDS)
def test_time_grid_is_k_over_rate(kind):
    exc = make_excitation(kind, **EXAMPLES[kind])
    n = round(EXAMPLES[kind]["duration_s"] * FS)
    assert exc.n_samples == n and exc.command_V.shape == (n,)
    np.testing.assert_array_equal(exc.time_s, np.arange(n) / FS)  # exact: same arithmetic
    assert exc.kind == kind and exc.sample_rate_Hz == FS


@pytest.mark.parametrize("kind", KINDS)
def test_settings_regenerate_bit_for_bit_through_json(kind):
    exc = make_excitation(kind, **EXAMPLES[kind])
    settings = json.loads(json.dumps(exc.settings))   # plain JSON, as stored in a data file
    again = make_excitation(exc.kind, **settings)
    assert again.command_V.tobytes() == exc.command_V.tobytes()
    assert again.time_s.tobytes() == exc.time_s.tobytes()
    assert again.frequencies_Hz.tobytes() == exc.frequencies_Hz.tobytes()
    assert "seed" in settings or kind == "step"


@pytest.mark.parametrize("kind", KINDS)
def test_excitation_is_immutable(kind):
    exc = make_excitation(kind, **EXAMPLES[kind])
    with pytest.raises(ValueError):
        exc.command_V[0] = 0.0
    with pytest.raises(ValueError):
        exc.time_s[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        exc.kind = "step"
    exc.settings["duration_s"] = 99.0                  # a fresh copy each time
    assert exc.settings["duration_s"] == EXAMPLES[kind]["duration_s"]


def test_excitation_constructor_copies_its_arrays():
    u = np.zeros(3)
    exc = Excitation("step", np.arange(3.0), u, np.empty(0), None, "{}")
    u[0] = 5.0
    assert exc.command_V[0] == 0.0


# ---------------------------------------------------------------- step

def test_step_levels_and_switch_sample():
    exc = step(0.5, FS, 2.0, step_time_s=0.1, offset_V=-0.5)
    k = np.arange(exc.n_samples)
    np.testing.assert_array_equal(exc.command_V, np.where(k >= 100, 1.5, -0.5))


# ---------------------------------------------------------------- multisine

def _line_spectrum(exc):
    """Power at every FFT bin of the whole record (an integer number of periods)."""
    u = exc.command_V - exc.settings["offset_V"]
    return np.abs(np.fft.rfft(u)) ** 2, np.fft.rfftfreq(u.size, 1 / exc.sample_rate_Hz)


def test_multisine_excites_only_its_lines():
    exc = make_excitation("multisine", **EXAMPLES["multisine"])
    power, f = _line_spectrum(exc)
    excited = np.isin(np.round(f, 9), np.round(exc.frequencies_Hz, 9))
    assert excited.sum() == exc.frequencies_Hz.size == 25
    # Off-line power is floating-point rounding only (~1e-32 relative); 1e-20 leaves margin.
    assert power[~excited].sum() < 1e-20 * power.sum()
    # Equal amplitudes on every line; rtol 1e-9 covers FFT rounding.
    np.testing.assert_allclose(power[excited], power[excited].mean(), rtol=1e-9)


def test_multisine_lines_are_harmonics_of_the_period_in_the_band():
    exc = multisine(4.0, FS, 1.0, 0.3, 12.0, grid="linear", period_s=2.0)
    k = exc.frequencies_Hz * 2.0
    np.testing.assert_array_equal(k, np.arange(1, 25))   # 0.5 .. 12 Hz in 0.5 Hz steps
    assert exc.period_samples == 2000
    u = exc.command_V
    np.testing.assert_array_equal(u[:2000], u[2000:])     # exactly periodic


def test_multisine_log_grid_is_distinct_and_geometric():
    exc = multisine(10.0, FS, 1.0, 0.1, 100.0, grid="log", n_lines=30)
    f = exc.frequencies_Hz
    assert f.size == 30 and np.all(np.diff(f) > 0)
    assert f[0] == pytest.approx(0.1) and f[-1] == pytest.approx(100.0)
    ratios = f[10:] / np.geomspace(0.1, 100.0, 30)[10:]
    # Above the crowded low end each line is the nearest harmonic: within half a 0.1 Hz bin.
    assert np.all(np.abs(ratios - 1) < 0.05)


def test_multisine_peak_equals_amplitude():
    exc = multisine(1.0, FS, 2.5, 1.0, 50.0, grid="linear", seed=1)
    assert np.max(np.abs(exc.command_V)) == 2.5                # offset 0: exact scaling
    shifted = multisine(1.0, FS, 2.5, 1.0, 50.0, grid="linear", seed=1, offset_V=1.0)
    # Adding then removing the offset costs at most one rounding of 3.5 V (~4.4e-16 V).
    assert np.max(np.abs(shifted.command_V - 1.0)) == pytest.approx(2.5, abs=1e-15)


@pytest.mark.parametrize("f_max_Hz", [20.0, 40.0, 100.0])
def test_multisine_crest_factor_on_linear_grids(f_max_Hz):
    # 20, 40 and 100 consecutive harmonics of 1 Hz.
    opt = multisine(1.0, FS, 1.0, 1.0, f_max_Hz, grid="linear", seed=0)
    rand = [crest_factor(multisine(1.0, FS, 1.0, 1.0, f_max_Hz, grid="linear", seed=s,
                                   phases="random").command_V) for s in range(5)]
    schroeder = multisine(1.0, FS, 1.0, 1.0, f_max_Hz, grid="linear", phases="schroeder")
    cf = crest_factor(opt.command_V)
    assert cf <= 1.5                                  # the floor: at most about 1.5-1.7
    assert cf < crest_factor(schroeder.command_V)     # the optimisation improves its start
    assert cf < min(rand) - 0.5                       # clearly below random phases


def test_multisine_crest_factor_on_a_log_grid():
    # Sparse log grids cannot reach 1.4 (few lines per octave at the top); still far below
    # random phases and below the Schroeder start.
    args = (10.0, FS, 1.0, 0.1, 100.0)
    cf = crest_factor(multisine(*args, seed=0).command_V)
    rand = [crest_factor(multisine(*args, seed=s, phases="random").command_V) for s in range(5)]
    assert cf <= 2.1
    assert cf < crest_factor(multisine(*args, phases="schroeder").command_V)
    assert cf < min(rand) - 0.8


def test_multisine_seed_gives_realisations():
    a, b = (multisine(1.0, FS, 1.0, 1.0, 30.0, grid="linear", seed=s) for s in (0, 1))
    assert not np.array_equal(a.command_V, b.command_V)
    np.testing.assert_array_equal(a.frequencies_Hz, b.frequencies_Hz)
    again = multisine(1.0, FS, 1.0, 1.0, 30.0, grid="linear", seed=0)
    assert again.command_V.tobytes() == a.command_V.tobytes()


# ---------------------------------------------------------------- PRBS

def _gf2_mulmod(a, b, poly, order):
    result = 0
    while b:
        if b & 1:
            result ^= a
        b >>= 1
        a <<= 1
        if a >> order & 1:
            a ^= poly
    return result


def _x_power(e, poly, order):
    result, base = 1, 2   # the polynomials 1 and x
    while e:
        if e & 1:
            result = _gf2_mulmod(result, base, poly, order)
        base = _gf2_mulmod(base, base, poly, order)
        e >>= 1
    return result


def _prime_factors(m):
    out, p = set(), 2
    while p * p <= m:
        while m % p == 0:
            out.add(p)
            m //= p
        p += 1
    return out | ({m} if m > 1 else set())


@pytest.mark.parametrize("order", sorted(MLS_TAPS))
def test_tap_table_polynomials_are_primitive(order):
    # Independent of the LFSR code: x has multiplicative order 2^n - 1 modulo the feedback
    # polynomial 1 + sum x^t (t in taps), which holds iff the polynomial is primitive.
    poly = 1
    for t in MLS_TAPS[order]:
        poly |= 1 << t
    period = 2 ** order - 1
    assert _x_power(period, poly, order) == 1
    for q in _prime_factors(period):
        assert _x_power(period // q, poly, order) != 1


def _bits(order, seed=0, periods=1):
    n = (2 ** order - 1) * periods
    exc = prbs(n / FS, FS, 1.0, order=order, seed=seed)
    return exc.command_V


@pytest.mark.parametrize("order", sorted(MLS_TAPS))
def test_prbs_period_and_balance(order):
    N = 2 ** order - 1
    u = _bits(order, periods=2 if order <= 16 else 1)
    if order <= 16:
        np.testing.assert_array_equal(u[:N], u[N:])            # period divides N ...
    b = (u[:N] > 0).astype(np.int64)
    cyclic = np.concatenate([b, b[:order - 1]])
    windows = np.zeros(N, dtype=np.int64)
    for i in range(order):                                     # ... and is not shorter:
        windows |= cyclic[i:i + N] << i                        # all N register states occur
    counts = np.bincount(windows, minlength=N + 1)
    assert counts[0] == 0 and np.all(counts[1:] == 1)
    assert np.sum(u[:N] > 0) - np.sum(u[:N] < 0) == 1          # balance property


@pytest.mark.parametrize("order", [2, 3, 5, 7, 10])
def test_prbs_two_level_autocorrelation_exact(order):
    N = 2 ** order - 1
    s = _bits(order, seed=order).astype(np.int64)
    r = np.array([np.dot(s, np.roll(s, tau)) for tau in range(N)])   # integer arithmetic
    assert r[0] == N and np.all(r[1:] == -1)


@pytest.mark.parametrize("order", [15, 20])
def test_prbs_two_level_autocorrelation_long(order):
    N = 2 ** order - 1
    s = _bits(order)
    r = np.fft.irfft(np.abs(np.fft.rfft(s)) ** 2, N) / N
    # FFT rounding grows like eps * log2(N) * N; 1e-9 is far above it and far below 1/N.
    np.testing.assert_allclose(r[1:], -1 / N, atol=1e-9)
    assert r[0] == pytest.approx(1.0, abs=1e-9)


def test_prbs_seed_selects_a_cyclic_shift():
    a, b = _bits(8, seed=0), _bits(8, seed=1)
    assert not np.array_equal(a, b)
    shifts = [k for k in range(255) if np.array_equal(np.roll(a, k), b)]
    assert len(shifts) == 1


def test_prbs_clock_holds_whole_samples_and_levels():
    exc = prbs(2.0, FS, 2.0, order=6, clock_period_s=0.004, offset_V=1.0)
    u = exc.command_V
    assert set(np.unique(u).tolist()) == {-1.0, 3.0}
    edges = np.flatnonzero(np.diff(u)) + 1
    assert np.all(edges % 4 == 0)
    assert exc.period_samples == 63 * 4
    np.testing.assert_array_equal(u[:252], u[252:504])


@pytest.mark.parametrize("band_Hz, m", [(40.0, 10), (30.0, 13), (400.0, 1)])
def test_prbs_clock_rule_from_band(band_Hz, m):
    exc = prbs(5.0, FS, 1.0, order=7, band_Hz=band_Hz)
    assert exc.period_samples == 127 * m
    assert FS / m >= 2.5 * band_Hz > FS / (m + 1)


def test_prbs_default_order_is_the_longest_whole_period():
    assert prbs(1.0, FS, 1.0).period_samples == 511          # 511 <= 1000 < 1023
    assert prbs(1.0, FS, 1.0, clock_period_s=0.002).period_samples == 2 * 255


# ---------------------------------------------------------------- APRBS

def _runs(u):
    edges = np.flatnonzero(np.diff(u)) + 1
    return np.diff(np.concatenate([[0], edges, [u.size]])), u[np.concatenate([[0], edges])]


def test_aprbs_symmetric_levels_and_holds():
    exc = aprbs(20.0, FS, 0.5, 3.0, 0.02, 0.08, seed=5, offset_V=1.0)
    lengths, levels = _runs(exc.command_V)
    levels = levels - 1.0
    assert np.all(lengths[:-1] >= 20) and np.all(lengths[:-1] <= 80) and lengths[-1] <= 80
    assert np.all((np.abs(levels) >= 0.5) & (np.abs(levels) <= 3.0))
    # About 400 segments: each sign and both ends of the range are visited (a miss has
    # probability below 1e-9 for the signs and about 1e-4 for a 10 % band at either end).
    assert (levels > 0).any() and (levels < 0).any()
    assert np.abs(levels).min() < 0.75 and np.abs(levels).max() > 2.75
    assert lengths.min() < 30 and lengths.max() > 70


def test_aprbs_one_sided_levels():
    exc = aprbs(5.0, FS, -1.0, 2.0, 0.01, 0.02, seed=1, symmetric=False)
    assert exc.command_V.min() >= -1.0 and exc.command_V.max() <= 2.0
    assert exc.command_V.min() < 0 < exc.command_V.max()


def test_aprbs_seeds():
    a, b, c = (aprbs(1.0, FS, 0.1, 1.0, 0.01, 0.05, seed=s).command_V for s in (0, 0, 1))
    assert a.tobytes() == b.tobytes() and not np.array_equal(a, c)


# ---------------------------------------------------------------- validation

def _message(kind, **changes):
    settings = {**EXAMPLES[kind], **changes}
    with pytest.raises(SignalError) as info:
        make_excitation(kind, **settings)
    text = str(info.value)
    assert "\n" not in text and "expected" in text and "got" in text
    return text


@pytest.mark.parametrize("kind, changes, names", [
    ("step", dict(duration_s=0.0), ["duration_s"]),
    ("prbs", dict(duration_s=-1.0), ["duration_s"]),
    ("aprbs", dict(sample_rate_Hz=0.0), ["sample_rate_Hz"]),
    ("multisine", dict(sample_rate_Hz=math.inf), ["sample_rate_Hz"]),
    ("step", dict(duration_s=0.001), ["duration_s", "2 samples"]),
    ("step", dict(amplitude_V=12.0, command_max_V=10.0), ["amplitude_V", "10.0"]),
    ("multisine", dict(amplitude_V=10.0), ["amplitude_V", "command_max_V"]),
    ("prbs", dict(amplitude_V=11.0, command_max_V=10.0), ["amplitude_V"]),
    ("aprbs", dict(amplitude_max_V=10.5, command_max_V=10.0), ["amplitude_max_V"]),
    ("multisine", dict(f_max_Hz=600.0), ["f_max_Hz", "Nyquist", "500.0"]),
    ("multisine", dict(f_min_Hz=40.0), ["f_min_Hz", "f_max_Hz"]),
    ("multisine", dict(f_min_Hz=50.0), ["f_min_Hz", "f_max_Hz"]),
    ("multisine", dict(grid="octave"), ["grid", "'octave'"]),
    ("multisine", dict(n_lines=1000), ["n_lines"]),
    ("multisine", dict(period_s=0.3), ["period_s"]),
    ("multisine", dict(seed=-1), ["seed"]),
    ("prbs", dict(order=21), ["order", "2..20"]),
    ("prbs", dict(clock_period_s=0.01), ["clock_period_s", "band_Hz"]),
    ("prbs", dict(band_Hz=450.0), ["band_Hz"]),
    ("prbs", dict(amplitude_V="2"), ["amplitude_V", "'2'"]),
    ("aprbs", dict(min_hold_s=0.1, max_hold_s=0.05), ["max_hold_s"]),
    ("aprbs", dict(min_hold_s=0.0001, max_hold_s=0.0005), ["max_hold_s"]),
    ("aprbs", dict(min_hold_s=-0.01), ["min_hold_s"]),
    ("aprbs", dict(amplitude_min_V=5.0), ["amplitude_min_V"]),
    ("step", dict(step_time_s=0.5), ["step_time_s"]),
    ("step", dict(bogus=1), ["bogus"]),
    ("multisine", dict(n_line=3), ["n_line"]),
])
def test_invalid_settings_name_the_setting(kind, changes, names):
    if kind == "multisine" and "amplitude_V" in changes:
        changes = {**changes, "command_max_V": 10.0, "offset_V": 0.5}
    text = _message(kind, **changes)
    for name in names:
        assert name in text, text


def test_unknown_kind_names_the_valid_kinds():
    with pytest.raises(SignalError, match=r"kind: expected one of \['step', 'multisine', "
                                          r"'prbs', 'aprbs'\], got 'chirp'"):
        make_excitation("chirp", duration_s=1.0)


def test_missing_required_setting():
    with pytest.raises(SignalError, match="amplitude_V"):
        make_excitation("step", duration_s=1.0, sample_rate_Hz=FS)


def test_generators_refuse_unknown_keywords_directly():
    with pytest.raises(TypeError, match="bogus"):
        step(1.0, FS, 1.0, bogus=2)


def test_crest_factor_refuses_a_zero_signal():
    with pytest.raises(SignalError, match="rms"):
        crest_factor(np.zeros(4))

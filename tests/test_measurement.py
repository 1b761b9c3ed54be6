"""Tests of tlw.plant.measurement: noise levels, encoder quantisation, seeding, the DAC."""

import dataclasses
import math

import numpy as np
import pytest

from tlw.plant.errors import ParameterError, SignalError
from tlw.plant.measurement import MeasurementChain, quantise, quantise_command
from tlw.plant.params import load_params

N = 200_000
# The sample std of N independent Gaussian values has relative standard error 1/sqrt(2N)
# = 0.16 %; rtol 1 % is six standard errors (false alarm below 1e-8).
STD_RTOL = 0.01

STAND = load_params().stand
CHAIN = MeasurementChain.from_stand(STAND)
Q = STAND.position_quantum_m


def _true(n=N):
    rng = np.random.default_rng(123)
    stroke = 0.6 + 0.05 * np.sin(np.linspace(0.0, 20.0, n)) + rng.uniform(0, Q, n)
    return {
        "time_s": np.arange(n) / STAND.sample_rate_Hz,
        "command_V": np.linspace(-10.0, 10.0, n),
        "stroke_m": stroke,
        "piston_position_m": stroke - 0.1,
        "supply_pressure_Pa": np.full(n, 21e6),
        "pressure_1_Pa": np.full(n, 8e6),
        "pressure_2_Pa": np.full(n, 4e6),
        "force_N": np.full(n, -300.0),
    }


TRUE = _true()
REC = CHAIN.measure(TRUE, seed=7)


def test_chain_takes_the_stand_values():
    assert CHAIN == MeasurementChain(position_quantum_m=0.5e-6, position_noise_m=0.2e-6,
                                     pressure_noise_Pa=1e4, force_noise_N=5.0,
                                     pressure_quantum_Pa=100.0, force_quantum_N=0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        CHAIN.force_noise_N = 0.0


@pytest.mark.parametrize("name, sigma", [
    ("supply_pressure_Pa", STAND.pressure_noise_Pa), ("pressure_1_Pa", STAND.pressure_noise_Pa),
    ("pressure_2_Pa", STAND.pressure_noise_Pa), ("force_N", STAND.force_noise_N)])
def test_noise_std_and_mean(name, sigma):
    e = REC[name] - TRUE[name]
    assert np.std(e) == pytest.approx(sigma, rel=STD_RTOL)
    # The sample mean has standard error sigma/sqrt(N); five of them allow 6e-7 false alarms.
    assert abs(np.mean(e)) < 5 * sigma / math.sqrt(N)


def test_position_error_is_noise_plus_uniform_quantisation():
    # The true stroke is spread uniformly within each quantum, so the rounding error is
    # uniform on [-q/2, q/2] and independent of the noise: var = sigma^2 + q^2/12 exactly.
    e = REC["stroke_m"] - TRUE["stroke_m"]
    expected = math.sqrt(STAND.position_noise_m ** 2 + Q ** 2 / 12)
    # Same reasoning as STD_RTOL; the error's kurtosis is below the Gaussian one (the uniform
    # part is platykurtic), so the standard error is no larger.
    assert np.std(e) == pytest.approx(expected, rel=STD_RTOL)


@pytest.mark.parametrize("name", ["stroke_m", "piston_position_m"])
def test_positions_lie_on_the_encoder_grid(name):
    codes = REC[name] / Q
    # k * q / q returns k up to one rounding of a 1e6-sized integer: 1e-9 is ample.
    np.testing.assert_allclose(codes, np.round(codes), rtol=0, atol=1e-9)
    # A slow ramp over 200 quanta (1000 samples per quantum) visits every code.
    ramp = {name: 0.6 + np.linspace(0.0, 200 * Q, 200_001)}
    steps = np.diff(np.unique(CHAIN.measure(ramp, seed=1)[name]))
    assert steps.size >= 200
    # One quantum exactly, up to representing k*q at 0.6 m in binary (1e-16 m): rtol 1e-9.
    np.testing.assert_allclose(steps, 0.5e-6, rtol=1e-9)


def test_quantisation_error_is_bounded_without_noise():
    chain = dataclasses.replace(CHAIN, position_noise_m=0.0)
    rec = chain.measure({"stroke_m": TRUE["stroke_m"]}, seed=0)
    err = rec["stroke_m"] - TRUE["stroke_m"]
    # |error| <= q/2 plus one rounding of a 0.65 m value (1.2e-16 m).
    assert np.max(np.abs(err)) <= Q / 2 + 1e-15
    assert np.max(np.abs(err)) > 0.49 * Q          # the bound is attained, not loose


def test_both_positions_share_one_noise_realisation():
    # The 0.1 m between them is 200000 quanta, so the records differ by exactly 0.1 m
    # (atol 1e-12: rounding of 0.6 m values).
    np.testing.assert_allclose(REC["stroke_m"] - REC["piston_position_m"], 0.1, atol=1e-12)
    alone = CHAIN.measure({"piston_position_m": TRUE["piston_position_m"]}, seed=7)
    np.testing.assert_array_equal(alone["piston_position_m"], REC["piston_position_m"])


def test_channels_have_independent_noise():
    e1 = REC["pressure_1_Pa"] - TRUE["pressure_1_Pa"]
    e2 = REC["pressure_2_Pa"] - TRUE["pressure_2_Pa"]
    es = REC["supply_pressure_Pa"] - TRUE["supply_pressure_Pa"]
    # The sample correlation of independent series has standard error 1/sqrt(N); 5 of them.
    for a, b in [(e1, e2), (e1, es), (e2, es)]:
        assert abs(np.corrcoef(a, b)[0, 1]) < 5 / math.sqrt(N)


def test_noise_of_a_channel_ignores_the_other_channels_and_their_order():
    subset = {k: TRUE[k] for k in ("force_N", "pressure_2_Pa")}
    rec = CHAIN.measure(subset, seed=7)
    assert list(rec) == ["force_N", "pressure_2_Pa"]
    for k in subset:
        np.testing.assert_array_equal(rec[k], REC[k])


def test_command_and_time_pass_unchanged():
    for k in ("time_s", "command_V"):
        assert REC[k].tobytes() == TRUE[k].tobytes()
        assert REC[k] is not TRUE[k]
        with pytest.raises(ValueError):
            REC[k][0] = 1.0                          # read-only record


def test_same_seed_same_record_other_seed_other_record():
    small = {k: v[:1000] for k, v in TRUE.items()}
    a, b, c = CHAIN.measure(small, seed=3), CHAIN.measure(small, seed=3), CHAIN.measure(small, 4)
    for k in small:
        assert a[k].tobytes() == b[k].tobytes()
    for k in ("stroke_m", "pressure_1_Pa", "force_N"):
        assert not np.array_equal(a[k], c[k])


def test_unknown_channel_raises_with_its_name():
    with pytest.raises(SignalError, match=r"channel 'pressure_A_bar'.*expected one of"):
        CHAIN.measure({"pressure_A_bar": np.zeros(3)}, seed=0)


@pytest.mark.parametrize("channels, match", [
    ({"force_N": np.zeros(3), "pressure_1_Pa": np.zeros(4)},
     r"'pressure_1_Pa': expected shape \(3,\)"),
    ({"force_N": np.zeros((3, 2))}, r"'force_N': expected shape"),
    ({"force_N": np.array([0.0, np.nan])}, r"force_N: expected finite"),
])
def test_malformed_channels_raise(channels, match):
    with pytest.raises(SignalError, match=match):
        CHAIN.measure(channels, seed=0)


@pytest.mark.parametrize("seed", [-1, 1.5, True, "0"])
def test_bad_seed_raises(seed):
    with pytest.raises(SignalError, match="seed: expected a non-negative integer"):
        CHAIN.measure({"force_N": np.zeros(3)}, seed=seed)


def test_chain_validates_its_parameters():
    with pytest.raises(ParameterError, match="position_quantum_m: expected a positive"):
        MeasurementChain(0.0, 1e-7, 1e4, 5.0)
    with pytest.raises(ParameterError, match="force_noise_N: expected a non-negative"):
        MeasurementChain(5e-7, 1e-7, 1e4, -1.0)


def test_quantise_rounds_to_the_nearest_multiple():
    x = np.array([0.24, 0.26, 0.76, -0.26, -1.1]) * 1e-6
    np.testing.assert_allclose(quantise(x, 0.5e-6), np.array([0.0, 0.5, 1.0, -0.5, -1.0]) * 1e-6,
                               rtol=0, atol=1e-20)   # exact up to representation
    with pytest.raises(ParameterError, match="quantum: expected a positive"):
        quantise(x, 0.0)


def test_quantise_command_saturates_then_quantises():
    q, cmax = STAND.command_quantum_V, load_params().valve.command_max_V
    u = np.array([-25.0, -10.0, -3.3, 0.001, 0.003, 4.0, 9.999, 10.2])
    out = quantise_command(u, q, cmax)
    # 12-bit over +-10 V, q = 20/4096 V: codes by hand (-3.3/q = -675.84, 4/q = 819.2,
    # 9.999/q = 2047.8); q is a power of two times 5, so code * q is exact in binary.
    codes = np.array([-2048, -2048, -676, 0, 1, 819, 2048, 2048])
    np.testing.assert_array_equal(out, codes * q)
    assert np.all(np.abs(out) <= cmax)
    inside = np.linspace(-9.9, 9.9, 10001)
    assert np.max(np.abs(quantise_command(inside, q, cmax) - inside)) <= q / 2 + 1e-15


def test_quantise_command_stays_in_range_when_range_is_not_a_multiple():
    out = quantise_command(np.array([-20.0, 20.0]), 0.3, 10.0)
    np.testing.assert_allclose(out, [-9.9, 9.9], rtol=1e-15)   # code 33 of step 0.3
    with pytest.raises(ParameterError, match="quantum_V: expected below command_max_V"):
        quantise_command(out, 20.0, 10.0)


def test_pressure_and_force_recorded_at_their_resolution():
    """ADC channels: multiples of the quantum, printed short (no 0.30000000000000004)."""
    for name, q in (("pressure_1_Pa", STAND.pressure_quantum_Pa), ("force_N", STAND.force_quantum_N)):
        steps = REC[name] / q
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
        assert max(len(repr(float(v))) for v in REC[name]) <= 12
    unrounded = MeasurementChain(position_quantum_m=0.5e-6, position_noise_m=0.2e-6,
                                 pressure_noise_Pa=1e4, force_noise_N=5.0).measure(TRUE, seed=7)
    # Same noise stream, so rounding is the only difference: at most half a quantum.
    assert np.max(np.abs(unrounded["pressure_1_Pa"] - REC["pressure_1_Pa"])) <= 50.0 + 1e-6

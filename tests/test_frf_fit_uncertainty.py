"""FRFFit's standard errors and bias against a Monte Carlo over noise seeds.

A known servo like the plant linearised about mid-stroke (a lightly damped hydraulic
resonance near 26 rad/s, with or without the cylinder's integrator), sampled at 1 kHz through
a zero-order hold, its output measured in white noise; the FRF from the workbench's own
:func:`~tlw.identify.frf.estimate_frf`, the fit from :class:`~tlw.identify.frf_fit.FRFFit`.
Over the seeds the spread of each estimate must match its mean reported standard error
(ratio in [0.7, 1.4]) and the mean estimate must lie within one standard error of the truth.
The theory (Pintelon & Schoukens, System Identification: A Frequency Domain Approach, 2012,
ch. 2 and 10): a periodic excitation in steady state has no leakage and an FRF variance
from M periods with M - 1 degrees of freedom; a Welch FRF is the response smoothed by the
window's spectral kernel. The systems and settings are made up for the tests.
"""

import dataclasses
import warnings

import control
import numpy as np
import pytest
import scipy.signal

from tlw.identify.experiment import Experiment
from tlw.identify.frf import estimate_frf
from tlw.identify.frf_fit import FRFFit
from tlw.plant.signals import multisine

DT = 1e-3
WN, GAIN = 26.0, 0.05                     # rad/s; (m/s)/V with the integrator, m/V without
PERIOD = 2000                             # samples: a 2 s period, lines 0.5 Hz apart


def _servo(zeta, integrator):
    g = control.tf([GAIN * WN ** 2], [1.0, 2 * zeta * WN, WN ** 2])
    g = g * control.tf([1.0], [1.0, 0.0]) if integrator else g
    d = control.c2d(g, DT, "zoh")
    num, den = np.asarray(d.num[0][0], float), np.asarray(d.den[0][0], float)
    return np.r_[np.zeros(den.size - num.size), num], den


def _truth(zeta):
    return np.array([GAIN * WN ** 2, WN ** 2, 2 * zeta * WN])     # b0, a0, a1


def _summary(params, stds, truth):
    spread = np.std(params, axis=0, ddof=1)
    se = np.mean(stds, axis=0)
    return spread / se, (np.mean(params, axis=0) - truth) / se


def _periodic_fits(zeta, integrator, seeds, **options):
    """Three periods of a log multisine 0.5-20 Hz (the stand's default band) after a run-in
    of five (the resonance decays as exp(-zeta wn t): 1.3 s at zeta = 0.03), noise 30 % of
    the output's std; estimate_frf skips the first period: M = 2 averages."""
    exc = multisine(6.0, 1000.0, 1.0, 0.5, 20.0, grid="log", period_s=2.0, seed=1)
    num, den = _servo(zeta, integrator)
    clean = scipy.signal.lfilter(num, den, np.tile(exc.command_V[:PERIOD], 8))[5 * PERIOD:]
    params, stds = [], []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        y = clean + 0.3 * np.std(clean) * rng.standard_normal(clean.size)
        frf = estimate_frf(Experiment.from_arrays(exc.command_V, y, DT), frequencies_Hz=exc)
        fit = FRFFit(3 if integrator else 2, 0, integrator=integrator, **options).fit(frf)
        params.append(fit.model_.parameters)
        stds.append(fit.model_.parameter_std)
    assert frf.n_averages == 2 and frf.periodic
    return np.array(params), np.array(stds)


@pytest.mark.parametrize("zeta, integrator", [(0.1, True), (0.03, False)])
def test_periodic_standard_errors_match_the_spread(zeta, integrator):
    params, stds = _periodic_fits(zeta, integrator, 200)
    ratio, bias = _summary(params, stds, _truth(zeta))
    print(f"\nperiodic zeta {zeta}, integrator {integrator}: SD/SE {np.round(ratio, 2)}, "
          f"bias/SE {np.round(bias, 2)}")
    # 200 seeds give the spread to 5 %: [0.7, 1.4] is 6 sigma wide of an honest 1 (measured
    # 0.93-1.22; before pooling 1.34-2.34), and the mean to 0.07 SD: one SE is far beyond
    # chance (measured |bias| <= 0.08 SE).
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio
    assert np.all(np.abs(bias) < 1.0), bias


def test_unpooled_weights_from_two_periods_understate_the_errors():
    """Each line's own variance from M = 2 periods (1 complex degree of freedom) as weight:
    the weights' noise makes the fit inefficient and its errors understated; the fit says so."""
    with pytest.warns(UserWarning, match="degrees of freedom"):
        params, stds = _periodic_fits(0.1, True, 100, pool_lines=1)
    ratio, _ = _summary(params, stds, _truth(0.1))
    print(f"\nunpooled weights, M = 2: SD/SE {np.round(ratio, 2)}")
    # Measured 2.0 on b0 (pooled, above: 1.22): the effect, far beyond the 7 % sampling
    # error of 100 seeds.
    assert ratio[0] > 1.4, ratio


def _welch_frfs(zeta, seeds):
    """12 s of white noise per seed, Welch over 2 s Hann segments (0.5 Hz bins, wider than
    the resonance's half-power band 2 zeta wn = 0.25 Hz at zeta = 0.03), 5 % output noise."""
    num, den = _servo(zeta, False)
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        u = rng.standard_normal(6 * PERIOD)
        y = scipy.signal.lfilter(num, den, u)
        y = y + 0.05 * np.std(y) * rng.standard_normal(y.size)
        frf = estimate_frf(Experiment.from_arrays(u, y, DT), segment=PERIOD)
        keep = (frf.frequencies_Hz >= 0.4) & (frf.frequencies_Hz <= 20.0)
        yield dataclasses.replace(frf, frequencies_Hz=frf.frequencies_Hz[keep], H=frf.H[keep],
                                  coherence=frf.coherence[keep], variance=frf.variance[keep])


def test_welch_leakage_is_predicted_and_compensated():
    zeta, seeds = 0.03, 100
    runs = {"warn": ([], []), "compensate": ([], [])}
    predicted, warned = [], 0
    for frf in _welch_frfs(zeta, seeds):
        assert not frf.periodic
        for mode, (params, stds) in runs.items():
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                fit = FRFFit(2, 0, leakage=mode).fit(frf)
            params.append(fit.model_.parameters)
            stds.append(fit.model_.parameter_std)
            if mode == "warn":
                predicted.append(fit.leakage_bias_ / fit.model_.parameter_std)
                warned += any("leakage" in str(w.message) for w in caught)
    truth = _truth(zeta)
    ratio_w, bias_w = _summary(*map(np.array, runs["warn"]), truth)
    ratio_c, bias_c = _summary(*map(np.array, runs["compensate"]), truth)
    predicted = np.mean(predicted, axis=0)
    print(f"\nWelch zeta {zeta}: line by line SD/SE {np.round(ratio_w, 2)}, bias/SE "
          f"{np.round(bias_w, 2)} (predicted {np.round(predicted, 2)}); compensated SD/SE "
          f"{np.round(ratio_c, 2)}, bias/SE {np.round(bias_c, 2)}")
    # Line by line the damping is biased (measured +2.1 SE on a1, +1.25 on b0), the fit
    # predicts it from its own model (measured +1.9, +1.4) and warns on every seed.
    assert bias_w[2] > 1.0 and predicted[2] > 1.0
    assert abs(predicted[2] / bias_w[2] - 1) < 0.35         # first-order prediction
    assert warned == seeds
    # Compensated through the Hann kernel: unbiased (100 seeds: the mean to 0.1 SD; measured
    # |bias| <= 0.14 SE), b0 and a1 with honest errors (spread to 7 %, measured 1.07, 1.00).
    assert np.all(np.abs(bias_c) < 1.0), bias_c
    assert 0.7 < ratio_c[0] < 1.4 and 0.7 < ratio_c[2] < 1.4, ratio_c
    # a0's error is conservative on Welch data (measured 0.63-0.85): the window and the 50 %
    # overlap correlate neighbouring lines' errors, which the independent-line covariance
    # ignores; a0 (the resonance's position) gains from that correlation.
    assert 0.5 < ratio_c[1] < 1.4, ratio_c

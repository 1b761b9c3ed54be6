"""FRF estimation (periodic and Welch) and parametric FRF fits: truth recovery.

References: Pintelon & Schoukens, System Identification: A Frequency Domain Approach (2012),
ch. 2: with a periodic input in steady state, the DFT over whole periods at the excited lines
gives Y = G(e^(j w T)) U exactly (no leakage), and averaging M periods gives the variance of
the mean; ch. 9 for the frequency-domain fit. scipy.signal.csd / welch / coherence are the
independent implementation of Welch's H1. The known systems are made up for the tests.
"""

import io
import warnings

import control
import numpy as np
import pytest
import scipy.signal
from matplotlib.figure import Figure

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.frf import FrequencyResponse, estimate_frf
from tlw.identify.frf_fit import FRFFit, plot_bode
from tlw.plant import load_params
from tlw.plant.experiments import stand_data_from_result
from tlw.plant.linearise import linearise
from tlw.plant.measurement import quantise_command
from tlw.plant.operating import steady_state
from tlw.plant.signals import multisine
from tlw.plant.simulate import simulate

DT = 1e-3
# A 3rd-order discrete system with fast transients (|poles| <= 0.8: 0.8^1000 ~ 1e-97).
POLES = np.array([0.6, 0.8 * np.exp(0.4j), 0.8 * np.exp(-0.4j)])
G = control.tf([0.3, 0.1, -0.05], np.real(np.poly(POLES)), DT)


def _lfilter(sys, u):
    num, den = np.asarray(sys.num[0][0]), np.asarray(sys.den[0][0])
    return scipy.signal.lfilter(np.r_[np.zeros(den.size - num.size), num], den, u)


def _truth(sys, f_Hz):
    return np.asarray(sys(np.exp(2j * np.pi * f_Hz * sys.dt))).reshape(-1)


def _periodic_experiment(periods, noise=0.0, seed=0):
    exc = multisine(float(periods), 1000.0, 1.0, 1.0, 200.0, grid="linear", period_s=1.0,
                    seed=seed)
    y = _lfilter(G, exc.command_V)
    y = y + noise * np.random.default_rng(seed + 100).standard_normal(y.size)
    meta = {"signal": "multisine", "signal_settings": exc.settings}
    return exc, Experiment.from_arrays(exc.command_V, y, DT, input_names=("command_V",),
                                       output_names=("stroke_m",), metadata=meta)


def test_periodic_noise_free_is_exact():
    exc, exp = _periodic_experiment(4)
    frf = estimate_frf(exp, frequencies_Hz=exc)
    np.testing.assert_allclose(frf.frequencies_Hz, exc.frequencies_Hz, rtol=1e-12)
    # Steady state (the skipped first period holds the transient): exact up to rounding.
    np.testing.assert_allclose(frf.H, _truth(G, frf.frequencies_Hz), rtol=1e-10)
    assert np.all(1 - frf.coherence < 1e-10)             # noise-free: coherence 1
    assert frf.n_averages == 3 and frf.periodic and frf.H.shape == (200,)
    # The same lines and result from the stand metadata, and from n_periods alone.
    for other in (estimate_frf(exp), estimate_frf(exp, n_periods=4)):
        np.testing.assert_allclose(other.frequencies_Hz, frf.frequencies_Hz, rtol=1e-12)
        np.testing.assert_allclose(other.H, frf.H, rtol=1e-10)


def test_periodic_noise_within_its_standard_deviation():
    _, exp = _periodic_experiment(16, noise=0.05, seed=1)
    frf = estimate_frf(exp)
    z2 = np.abs(frf.H - _truth(G, frf.frequencies_Hz)) ** 2 / frf.variance
    # |error|^2 / variance is F-distributed (2, 2(M-1)) with mean (M-1)/(M-2) = 1.08 for
    # M = 15 averages; over 200 lines its mean has a spread of ~8 %: [0.8, 1.35] is ~3 sigma.
    assert 0.8 < z2.mean() < 1.35
    assert np.mean(z2 < 4.0) > 0.9                        # within 2 std: 98 % expected
    assert np.all(frf.coherence < 1) and np.median(frf.coherence) > 0.99


def test_welch_matches_scipy_and_the_truth():
    rng = np.random.default_rng(3)
    u = rng.standard_normal(20000)
    exp = Experiment.from_arrays(u, _lfilter(G, u), DT)
    frf = estimate_frf(exp, segment=512, detrend=0)
    assert not frf.periodic
    f, puu = scipy.signal.welch(u, fs=1000.0, nperseg=512, detrend="constant")
    _, puy = scipy.signal.csd(u, exp.y[:, 0], fs=1000.0, nperseg=512, detrend="constant")
    _, coh = scipy.signal.coherence(u, exp.y[:, 0], fs=1000.0, nperseg=512, detrend="constant")
    inner = slice(1, 256)                                 # no DC, no Nyquist bin
    np.testing.assert_allclose(frf.frequencies_Hz, f[inner], rtol=1e-12)
    # Two implementations of the same estimator: agree to rounding.
    np.testing.assert_allclose(frf.H, puy[inner] / puu[inner], rtol=1e-10)
    np.testing.assert_allclose(frf.coherence, coh[inner], rtol=1e-10)
    # Against the truth: only the Hann window's leakage bias remains (measured median 0.3 %).
    assert np.median(np.abs(frf.H / _truth(G, frf.frequencies_Hz) - 1)) < 0.01


def test_mimo_periodic_from_two_experiments():
    g2 = control.ss(np.diag([0.5, -0.3, 0.7]), [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]],
                    [[1.0, 0.0, 0.5], [0.0, 1.0, -0.5]], [[0.1, 0.0], [0.0, 0.2]], DT)
    exps = []
    for seed in (1, 2):
        u = np.column_stack([multisine(3.0, 1000.0, 1.0, 1.0, 100.0, grid="linear",
                                       period_s=1.0, seed=2 * seed + k).command_V for k in (0, 1)])
        y = control.forced_response(g2, U=u.T).outputs.T
        exps.append(Experiment.from_arrays(u, y, DT, input_names=("a_V", "b_V"),
                                           output_names=("c_m", "d_m")))
    frf = estimate_frf(exps, n_periods=3)
    truth = np.moveaxis(np.asarray(g2(np.exp(2j * np.pi * frf.frequencies_Hz * DT))), -1, 0)
    np.testing.assert_allclose(frf.H, truth, rtol=1e-9, atol=1e-12)      # exact, as SISO
    assert frf.H.shape == (100, 2, 2) and frf.coherence.shape == (100, 2)
    frd = frf.to_frd()
    assert (frd.noutputs, frd.ninputs) == (2, 2)
    np.testing.assert_allclose(frd.omega, 2 * np.pi * frf.frequencies_Hz)
    np.testing.assert_allclose(frd.frdata[1, 0], frf.H[:, 1, 0])
    # One experiment repeats the same input pattern every period: S_uu is singular.
    with pytest.raises(IdentificationError, match="independent input"):
        estimate_frf(exps[0], n_periods=3)


# ---------------------------------------------------------------------------- FRFFit
WN, ZETA, GAIN = 2 * np.pi * 5.0, 0.15, 2.0
SECOND = control.tf([GAIN * WN ** 2], [1.0, 2 * ZETA * WN, WN ** 2])


def _wn_zeta_gain(sys, integrator=False):
    den = np.asarray(sys.den[0][0], float)
    if integrator:
        den = den[:-1]
    den = den / den[0]
    wn = np.sqrt(den[-1])
    return wn, den[-2] / (2 * wn), np.asarray(sys.num[0][0])[-1] / den[0] / wn ** 2


@pytest.mark.parametrize("integrator", [False, True])
def test_fit_recovers_a_continuous_second_order_system(integrator):
    plant = SECOND * control.tf([1.0], [1.0, 0.0]) if integrator else SECOND
    exc = multisine(8.0, 1000.0, 1.0, 0.5, 50.0, grid="log", period_s=2.0, seed=4)
    y = control.forced_response(control.c2d(plant, DT, "zoh"), U=exc.command_V).outputs
    y = y + 1e-4 * np.std(y) * np.random.default_rng(5).standard_normal(y.size)
    frf = estimate_frf(Experiment.from_arrays(exc.command_V, y, DT), frequencies_Hz=exc)
    fit = FRFFit(3 if integrator else 2, 0, integrator=integrator).fit(frf)
    wn, zeta, gain = _wn_zeta_gain(fit.model_.sys, integrator)
    # The floor is 1 %; the ZOH-corrected fit to a sampled plant is within 0.1 %
    # (measured; the rest is aliasing, neglected by the ZOH correction).
    assert wn == pytest.approx(WN, rel=0.01)
    assert zeta == pytest.approx(ZETA, rel=0.01)
    assert gain == pytest.approx(GAIN, rel=0.01)
    m = fit.model_
    assert m.kind == "frf" and m.K is None and m.dt_s == DT and m.is_continuous
    # Without the ZOH correction the half-sample delay biases the damping visibly.
    raw = FRFFit(3 if integrator else 2, 0, integrator=integrator, intersample=None).fit(frf)
    assert abs(_wn_zeta_gain(raw.model_.sys, integrator)[1] / ZETA - 1) > 0.02


def _exact_frf(sys, f_Hz, rel_std=1e-6):
    h = np.asarray(sys(2j * np.pi * f_Hz)).reshape(-1)
    return FrequencyResponse(f_Hz, h, np.ones(f_Hz.size), (rel_std * np.abs(h)) ** 2, 10, DT)


def test_fit_noise_free_exact_and_covariance_from_the_jacobian():
    f = np.geomspace(0.5, 50.0, 60)
    frf = _exact_frf(SECOND, f)
    fit = FRFFit(2, 0, weighting="relative", intersample=None).fit(frf)
    np.testing.assert_allclose(fit.model_.parameters, [GAIN * WN ** 2, WN ** 2, 2 * ZETA * WN],
                               rtol=1e-8)                # exact data: rounding only
    assert fit.model_.parameter_names == ("b0", "a0", "a1")
    # Monte Carlo: complex Gaussian noise of the stated variance on the exact FRF; the
    # spread of the fitted parameters against the Jacobian covariance.
    rng = np.random.default_rng(6)
    noisy = _exact_frf(SECOND, f, rel_std=0.02)
    fits = []
    for _ in range(40):
        e = (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) * np.sqrt(noisy.variance / 2)
        data = FrequencyResponse(f, noisy.H + e, noisy.coherence, noisy.variance, 10, DT)
        fits.append(FRFFit(2, 0, weighting="variance", intersample=None).fit(data))
    spread = np.std([ft.model_.parameters for ft in fits], axis=0, ddof=1)
    predicted = np.mean([ft.model_.parameter_std for ft in fits], axis=0)
    # 40 runs give the spread to ~11 %: a factor 1.4 is ~3 sigma.
    assert np.all(spread / predicted < 1.4) and np.all(spread / predicted > 1 / 1.4)


def test_discrete_fit():
    _, exp = _periodic_experiment(4)
    # G has a one-sample delay: B(z^-1) = b0 + ... + b3 z^-3 with b0 = 0.
    fit = FRFFit(3, 3, continuous=False, weighting="relative").fit(estimate_frf(exp))
    m = fit.model_
    assert m.sys.dt == DT
    # Exact periodic FRF of a discrete system in the model set: rounding only.
    poles = np.roots(np.asarray(m.sys.den[0][0]))
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(POLES), atol=1e-8)
    assert abs(m.parameters[0]) < 1e-9


# ---------------------------------------------------------------------------- the tlw plant
def test_plant_multisine_about_mid_stroke_against_the_linearisation():
    """The tlw plant retracting through mid-stroke at -1 V with a 0.05 V multisine: FRF and
    a fit with an integrator against the plant linearised at 2.0 m, -1 V."""
    params = load_params()
    offset, n_periods = -1.0, 5
    exc = multisine(float(n_periods), 1000.0, 0.05, 1.0, 20.0, grid="log", period_s=1.0,
                    offset_V=offset, seed=1, command_max_V=10.0)
    speed = steady_state(params, 2.0, offset).stroke_rate_m_per_s
    start = steady_state(params, 2.0 - speed * n_periods / 2, offset)   # centred on 2.0 m
    command = quantise_command(exc.command_V, params.stand.command_quantum_V,
                               params.valve.command_max_V)
    result = simulate(params, command, sample_rate_Hz=1000.0, initial=start)
    data = stand_data_from_result(result, seed=3, metadata={"signal": "multisine",
                                                            "signal_settings": exc.settings})
    frf = estimate_frf(Experiment.from_stand(data))
    fit = FRFFit(3, 0, integrator=True).fit(frf)
    with warnings.catch_warnings():                      # ss2tf's cancelling zero at -6.2
        warnings.simplefilter("ignore")
        lin = linearise(params, 2.0, offset)
    w = frf.omega_rad_per_s
    h_lin = np.asarray(lin.ss(1j * w)).reshape(-1)
    zoh = np.exp(-0.5j * w * DT)                          # the sampled data's half-sample lag
    d_frf = frf.H / (h_lin * zoh)
    d_fit = np.asarray(fit.model_.sys(1j * w)).reshape(-1) / h_lin
    db = lambda r: 20 * np.log10(np.abs(r))               # noqa: E731
    deg = lambda r: np.degrees(np.angle(r))               # noqa: E731
    res_fit = np.max(np.abs(np.imag(fit.model_.sys.poles())))
    res_lin = np.max(np.abs(np.imag(lin.ss.poles())))
    print(f"\nplant FRF ({frf.n_averages} periods, {w.size} lines 1-20 Hz, stroke "
          f"{result.stroke_m.min():.3f}-{result.stroke_m.max():.3f} m) vs linearised at 2.0 m, "
          f"{offset} V: median |dB| {np.median(np.abs(db(d_frf))):.2f}, max |dB| "
          f"{np.max(np.abs(db(d_frf))):.2f}, max |deg| {np.max(np.abs(deg(d_frf))):.1f}")
    print(f"FRFFit(3, 0, integrator) vs linearised: max |dB| {np.max(np.abs(db(d_fit))):.2f}, "
          f"max |deg| {np.max(np.abs(deg(d_fit))):.1f}; poles {np.round(fit.model_.sys.poles(), 2)}"
          f" vs {np.round(lin.ss.poles(), 2)} (the -6.2 pole cancels a zero at -6.17)")
    # Measured: lines within 0.5 dB median, 3.3 dB / 14 deg worst (the operating point drifts
    # 0.4 m over the record, which a linear time-invariant model does not capture); the fit
    # within 0.9 dB and 3.4 deg, its resonance within 0.5 % of the linearisation's.
    assert np.median(np.abs(db(d_frf))) < 0.6
    assert np.max(np.abs(db(d_fit))) < 1.5 and np.max(np.abs(deg(d_fit))) < 6.0
    assert res_fit == pytest.approx(res_lin, rel=0.02)
    assert np.median(frf.coherence) > 0.99


# ---------------------------------------------------------------------------- plot, errors
def test_plot_bode_is_an_object_oriented_figure():
    _, exp = _periodic_experiment(6, noise=0.01, seed=2)
    frf = estimate_frf(exp)
    fit = FRFFit(3, 3, continuous=False, weighting="variance").fit(frf)
    fig = plot_bode(frf, [fit.model_, G], labels=["fit", "truth"])
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    ax_m = fig.axes[0]
    assert [t.get_text() for t in ax_m.get_legend().get_texts()] == ["FRF estimate", "+-2 std", "fit", "truth"]
    assert "[dB]" in ax_m.get_ylabel() and "[deg]" in fig.axes[1].get_ylabel()
    fig.savefig(io.BytesIO(), format="png")                # renders without pyplot


def test_bad_arguments_raise():
    exc, exp = _periodic_experiment(3)
    with pytest.raises(IdentificationError, match="method"):
        estimate_frf(exp, method="h3")
    with pytest.raises(IdentificationError, match="segment"):
        estimate_frf(exp, segment=256, n_periods=3)
    with pytest.raises(IdentificationError, match="frequencies_Hz"):
        estimate_frf(exp, frequencies_Hz=[1.05, 2.0], n_periods=3)
    single = estimate_frf(exp.window(0, 1000), frequencies_Hz=exc.frequencies_Hz, n_periods=1)
    assert single.n_averages == 1 and np.all(np.isnan(single.variance))
    with pytest.raises(IdentificationError, match="weighting 'variance'"):
        FRFFit(3, 3, continuous=False, weighting="variance").fit(single)
    with pytest.raises(IdentificationError, match="n_zeros"):
        FRFFit(2, 3).fit(single)
    two = estimate_frf(exp)
    mimo = FrequencyResponse(two.frequencies_Hz, two.H[:, None, None].repeat(2, axis=2),
                             two.coherence[:, None], two.variance[:, None, None].repeat(2, axis=2),
                             two.n_averages, DT, ("a", "b"), ("y",))
    with pytest.raises(IdentificationError, match="one input and one output"):
        FRFFit(2, 0).fit(mimo)

"""Output-error (``OutputError``) and continuous transfer-function (``TransferFunctionEstimator``)
estimators: truth recovery on known systems, standard errors against Monte-Carlo scatter, and
the tlw plant's hydraulic resonance against its linearisation.

References: Ljung, *System Identification*, 2nd ed. 1999 (OE model sec. 4.2; asymptotic
covariance of prediction-error estimates sec. 9.3: cov = sigma^2 (J^T J)^-1; ARX bias under
coloured equation error sec. 8.3); Garnier, Wang & Young 2008 (SRIVC) for the continuous
estimates; Franklin, Powell & Workman, *Digital Control of Dynamic Systems*, sec. 6.3 (ZOH
with a fractional delay) for ``zoh_filter``.
"""

import warnings

import control
import numpy as np
import pytest
from scipy.signal import lfilter

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.oe import IdentificationWarning, OutputError, stabilise
from tlw.identify.tfest import TransferFunctionEstimator, zoh_filter
from tlw.plant import load_params
from tlw.plant.linearise import linearise
from tlw.plant.operating import steady_state
from tlw.plant.signals import prbs
from tlw.plant.simulate import simulate

B_TRUE, F_TRUE = np.array([1.0, 0.5]), np.array([-1.5, 0.7])   # poles 0.75 +- 0.37j
THETA_TRUE = np.concatenate([B_TRUE, F_TRUE])


def _oe_data(rng, n=800, sigma=0.0, nb_f=(B_TRUE, F_TRUE), nk=1, preamble=50):
    """Output of B/F q^-nk u plus white output noise; the preamble makes the initial state
    non-zero at the first kept sample."""
    b, f = nb_f
    u = rng.standard_normal(n + preamble)
    y = lfilter(np.concatenate([np.zeros(nk), b]), np.concatenate([[1.0], f]), u)
    y = y[preamble:] + sigma * rng.standard_normal(n)
    return Experiment.from_arrays(u[preamble:], y, 0.01, input_names=("command_V",),
                                  output_names=("stroke_m",))


def _fit_percent(y, yhat):
    return 100.0 * (1.0 - np.linalg.norm(y - yhat) / np.linalg.norm(y - y.mean()))


# ---------------------------------------------------------------------------- OE
@pytest.mark.parametrize("b, f, nk", [(B_TRUE, F_TRUE, 1), (np.array([0.2, -0.1, 0.4]), F_TRUE, 3),
                                      (np.array([0.5]), np.array([-0.9]), 0)])
def test_oe_exact_without_noise(b, f, nk):
    exp = _oe_data(np.random.default_rng(1), n=500, nb_f=(b, f), nk=nk)
    est = OutputError(b.size, f.size, nk).fit(exp)
    # Noise-free data and a non-zero initial state that is estimated: the optimum is the truth;
    # 1e-8 leaves room for the optimiser's tolerance 1e-10 on a conditioned problem.
    np.testing.assert_allclose(est.model_.parameters, np.concatenate([b, f]), atol=1e-8)
    assert est.converged_ and est.stable_ and est.fit_percent_ > 100 - 1e-6
    names = tuple(f"b{i}" for i in range(1, b.size + 1)) + tuple(f"f{i}" for i in range(1, f.size + 1))
    assert est.model_.parameter_names == names
    # Two implementations agree: LinearModel.simulate (state space of model_.sys, its own
    # least-squares initial state) reproduces the data (rtol: the LS initial state over 500
    # samples of a well-damped model, measured ~1e-12).
    sim = est.model_.simulate(exp)[:, 0]
    np.testing.assert_allclose(sim, exp.y[:, 0], atol=1e-8 * np.abs(exp.y).max())
    assert est.model_.kind == "oe" and est.model_.K is None and est.model_.sys.dt == 0.01


def test_oe_truth_within_three_standard_errors():
    est = OutputError(2, 2, 1).fit(_oe_data(np.random.default_rng(7), n=1000, sigma=0.5))
    z = (est.model_.parameters - THETA_TRUE) / est.model_.parameter_std
    # Asymptotically normal estimate: |z| < 3 for each of 4 parameters (fails by chance ~1 %).
    assert np.all(np.abs(z) < 3), z
    # The output noise is white with variance 0.25: sigma^2 within 10 % (1000 samples: the
    # sample variance has a relative spread of 4.5 %).
    assert est.model_.noise_variance[0] == pytest.approx(0.25, rel=0.1)
    assert est.model_.covariance.shape == (4, 4)
    assert est.aic_ < est.bic_                          # d ln N > 2 d for N > e^2


def test_oe_standard_errors_match_monte_carlo():
    """Reported standard errors vs the scatter of 30 estimates on the same input."""
    rng = np.random.default_rng(3)
    u = rng.standard_normal(800)
    y0 = lfilter([0.0, *B_TRUE], [1.0, *F_TRUE], u)
    estimates, stds = [], []
    for _ in range(30):
        exp = Experiment.from_arrays(u, y0 + 0.5 * rng.standard_normal(u.size), 1.0)
        est = OutputError(2, 2, 1).fit(exp)
        estimates.append(est.model_.parameters)
        stds.append(est.model_.parameter_std)
    scatter = np.std(estimates, axis=0, ddof=1)
    reported = np.mean(stds, axis=0)
    # 30 runs: the sample standard deviation is itself uncertain by ~13 % (1/sqrt(2 * 29)), so
    # 25 % is a ~2-sigma band (measured ratios 0.99 .. 1.12).
    np.testing.assert_allclose(scatter / reported, 1.0, atol=0.25)
    # ... and the estimate is unbiased: the mean within 3 standard errors of the mean.
    assert np.all(np.abs(np.mean(estimates, axis=0) - THETA_TRUE) < 3 * reported / np.sqrt(30))


def _arx(u, y, na, nb, nk):
    """Plain ARX least squares (independent of tlw): theta = [a, b]."""
    lag, n = max(na, nk + nb - 1), y.size
    phi = np.column_stack([-y[lag - i:n - i] for i in range(1, na + 1)]
                          + [u[lag - k:n - k] for k in range(nk, nk + nb)])
    return np.linalg.lstsq(phi, y[lag:], rcond=None)[0]


def test_oe_beats_arx_when_noise_is_output_only():
    rng = np.random.default_rng(11)
    exp = _oe_data(rng, n=1000, sigma=0.5)
    val = _oe_data(rng, n=1000, sigma=0.0)
    est = OutputError(2, 2, 1).fit(exp)
    th = _arx(exp.u[:, 0], exp.y[:, 0], 2, 2, 1)
    y_arx = lfilter([0.0, *th[2:]], [1.0, *th[:2]], val.u[:, 0])    # ARX free run
    fit_oe = _fit_percent(val.y[:, 0], est.model_.simulate(val)[:, 0])
    fit_arx = _fit_percent(val.y[:, 0], y_arx)
    # Output noise is coloured equation error F e for ARX, which biases it (Ljung sec. 8.3):
    # measured fits on noise-free validation data: OE 99.2 %, ARX 77.5 %.
    assert fit_oe > 97.0
    assert fit_oe > fit_arx + 10.0, (fit_oe, fit_arx)
    # The ARX f1 is off by many OE standard errors; the OE estimate is not.
    se = est.model_.parameter_std
    assert abs(th[0] - F_TRUE[0]) > 10 * se[2]
    assert abs(est.model_.parameters[2] - F_TRUE[0]) < 3 * se[2]


def test_oe_zero_initial_conditions_and_several_experiments():
    rng = np.random.default_rng(5)
    exps = [_oe_data(rng, n=600, sigma=0.1, preamble=0) for _ in range(2)]   # start at rest
    zero = OutputError(2, 2, 1, initial="zero", method="trf").fit(exps)
    free = OutputError(2, 2, 1).fit(exps)
    for est in (zero, free):
        z = (est.model_.parameters - THETA_TRUE) / est.model_.parameter_std
        assert np.all(np.abs(z) < 3), z                 # as above: asymptotic normality
    assert zero.initial_conditions_ == [] and len(free.initial_conditions_) == 2
    assert zero.model_.settings["discard"] == 20         # default 10 * max(nf, nk + nb - 1)
    # Started at rest, the estimated initial conditions are small: |C| below 3 noise sd.
    assert np.all(np.abs(np.concatenate(free.initial_conditions_)) < 0.3)


def test_oe_reports_an_unstable_optimum():
    # An unstable truth (pole 1.01): the start is stabilised, the optimum is not, and says so.
    exp = _oe_data(np.random.default_rng(2), n=150, nb_f=(np.array([1.0]), np.array([-1.01])), preamble=0)
    with pytest.warns(IdentificationWarning, match="outside the unit circle"):
        est = OutputError(1, 1, 1).fit(exp)
    assert not est.stable_
    assert est.model_.parameters[1] == pytest.approx(-1.01, abs=1e-8)  # noise-free: exact


def _integrating_data(rng, n=800, sigma=0.0):
    """B / ((1 - q^-1) F0) q^-1 u plus white output noise, from a non-zero initial state."""
    den = np.convolve([1.0, *F_TRUE], [1.0, -1.0])
    u = rng.standard_normal(n + 50)
    y = lfilter([0.0, 0.1, 0.05], den, u)[50:] + sigma * rng.standard_normal(n)
    return Experiment.from_arrays(u[50:], y, 0.01, input_names=("command_V",), output_names=("stroke_m",))


def test_oe_integrator_exact_without_noise():
    from tlw.identify.model_draws import system_from_parameters
    exp = _integrating_data(np.random.default_rng(4))
    est = OutputError(2, 3, 1, integrator=True).fit(exp)
    m = est.model_
    # nf counts the fixed pole: the two estimated f are F0's, the truth's exactly.
    assert m.parameter_names == ("b1", "b2", "f1", "f2") and m.settings["integrator"]
    np.testing.assert_allclose(m.parameters, [0.1, 0.05, *F_TRUE], atol=1e-8)
    assert np.min(np.abs(m.sys.poles() - 1.0)) < 1e-12 and est.stable_ and est.converged_
    np.testing.assert_allclose(m.simulate(exp)[:, 0], exp.y[:, 0], atol=1e-8 * np.abs(exp.y).max())
    # The draws' rebuild of the system from the parameters is the model's own system.
    z = np.exp(1j * np.array([0.01, 0.3, 2.0]))
    np.testing.assert_allclose(system_from_parameters(m, m.parameters)(z), m.sys(z), rtol=1e-10)


def test_oe_integrator_standard_errors_match_monte_carlo():
    exp0, rng = _integrating_data(np.random.default_rng(8)), np.random.default_rng(108)
    estimates, stds = [], []
    for _ in range(60):
        exp = exp0.replace(y=exp0.y + 0.05 * rng.standard_normal(exp0.y.shape))
        est = OutputError(2, 3, 1, integrator=True).fit(exp)
        estimates.append(est.model_.parameters)
        stds.append(est.model_.parameter_std)
    scatter, reported = np.std(estimates, axis=0, ddof=1), np.mean(stds, axis=0)
    # 60 runs: the sample standard deviation is uncertain by ~9 %, so 25 % is a ~2.7-sigma band
    # (measured over 150 runs on two inputs: ratios 0.99-1.04).
    np.testing.assert_allclose(scatter / reported, 1.0, atol=0.25)
    assert np.all(np.abs(np.mean(estimates, axis=0) - [0.1, 0.05, *F_TRUE]) < 3 * reported / np.sqrt(60))


def test_integrator_only_where_a_structure_has_one():
    from tlw.identify.workflow import identify_experiments
    exp = _integrating_data(np.random.default_rng(0), n=300)
    for structure in ("arx", "ss"):
        with pytest.raises(IdentificationError, match=f"integrator: the {structure} structure places"):
            identify_experiments([exp], [exp], structure=structure, integrator=True)


def test_stabilise_reflects_roots():
    f = np.poly([2.0, 0.5])[1:]                          # roots 2 and 0.5
    np.testing.assert_allclose(np.sort(np.roots([1.0, *stabilise(f)])), [0.5, 0.5], atol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    (dict(nb=0, nf=2), "nb: expected an integer >= 1, got 0"),
    (dict(nb=2, nf=-1), "nf: expected an integer >= 0"),
    (dict(nb=2, nf=2, nk=1.5), "nk: expected an integer"),
    (dict(nb=2, nf=2, initial="auto"), "initial: expected one of"),
    (dict(nb=2, nf=2, method="dogbox"), "method: expected one of"),
    (dict(nb=2, nf=2, n_starts=9), "n_starts: expected at most 4"),
    (dict(nb=2, nf=0, integrator=True), "nf: expected >= 1 with the integrator"),
    (dict(nb=2, nf=2, integrator="yes"), "integrator: expected True or False"),
])
def test_oe_bad_settings(kwargs, match):
    with pytest.raises(IdentificationError, match=match):
        OutputError(**kwargs).fit(_oe_data(np.random.default_rng(0), n=100))


def test_oe_bad_data():
    rng = np.random.default_rng(0)
    mimo = Experiment.from_arrays(rng.standard_normal((50, 2)), rng.standard_normal(50), 0.01,
                                  input_names=("a", "b"))
    with pytest.raises(IdentificationError, match="expected one input and one output"):
        OutputError(2, 2).fit(mimo)
    with pytest.raises(IdentificationError, match="expected an Experiment"):
        OutputError(2, 2).fit(np.zeros(10))
    with pytest.raises(IdentificationError, match="samples in the criterion"):
        OutputError(2, 2, initial="zero").fit(_oe_data(rng, n=20))


# ---------------------------------------------------------------------------- ZOH discretisation
def test_zoh_filter_matches_control_and_fine_grid_delay():
    u = np.random.default_rng(0).standard_normal(400)
    for num, den in (([800.0], [1.0, 12.0, 400.0]), ([3.0, 1.0], [1.0, 5.0, 30.0, 0.0])):
        b, a = zoh_filter(num, den, 1e-3)
        ref = control.forced_response(control.c2d(control.tf(num, den), 1e-3, "zoh"), U=u).outputs
        # Same ZOH map, two implementations (expm + Markov parameters vs python-control):
        # measured 2e-13 (stable) and 5e-9 (with the pole at s = 0, where the numerator is a
        # small difference of O(1) coefficients).
        np.testing.assert_allclose(lfilter(b, a, u), ref, atol=1e-7 * np.abs(ref).max())
    # A fractional delay of 2.5 samples against the exact ZOH map at a 10x finer grid with a
    # whole-sample delay of 25 fine samples (the input is held over each coarse sample).
    b, a = zoh_filter([800.0], [1.0, 12.0, 400.0], 1e-3, 2.5e-3)
    bf, af = zoh_filter([800.0], [1.0, 12.0, 400.0], 1e-4)
    fine = lfilter(bf, af, np.concatenate([np.zeros(25), np.repeat(u, 10)])[:4000])[::10]
    np.testing.assert_allclose(lfilter(b, a, u), fine, atol=1e-9 * np.abs(fine).max())  # measured 1e-11


# ---------------------------------------------------------------------------- tfest
DT = 1e-3
U_PRBS = prbs(5.0, 1000.0, 1.0, band_Hz=10.0, seed=1).command_V
G2_NUM, G2_DEN = [2.0 * 20.0 ** 2], [1.0, 2 * 0.3 * 20.0, 20.0 ** 2]   # wn 20 rad/s, zeta 0.3, gain 2
G2_TRUE = np.array([800.0, 12.0, 400.0])                               # [b0, a1, a2]


def _ct_data(num, den, u, *, sigma=0.0, rng=None, delay_s=0.0, offset=0.0):
    b, a = zoh_filter(num, den, DT, delay_s)
    y = offset + lfilter(b, a, u)
    if sigma:
        y = y + sigma * rng.standard_normal(y.size)
    return Experiment.from_arrays(u, y, DT, input_names=("command_V",), output_names=("stroke_m",))


def test_tfest_second_order_without_noise():
    est = TransferFunctionEstimator(2, 0).fit(_ct_data(G2_NUM, G2_DEN, U_PRBS))
    # The floor is 1 %; exact ZOH simulation makes the noise-free optimum the truth
    # (measured 1e-12), so 1e-6 is a far tighter and still safe check.
    np.testing.assert_allclose(est.model_.parameters, G2_TRUE, rtol=1e-6)
    np.testing.assert_allclose(est.srivc_parameters_, G2_TRUE, rtol=1e-2)   # SRIVC alone: 1 %
    sys = est.model_.sys
    assert sys.dt == 0 and est.model_.kind == "tf" and est.model_.dt_s == DT
    assert est.model_.parameter_names == ("b0", "a1", "a2")
    assert est.fit_percent_ > 99.999
    np.testing.assert_allclose(control.dcgain(sys), 2.0, rtol=1e-6)
    # LinearModel.simulate (python-control c2d + its own initial state) agrees with the data.
    sim = est.model_.simulate(_ct_data(G2_NUM, G2_DEN, U_PRBS))[:, 0]
    assert _fit_percent(_ct_data(G2_NUM, G2_DEN, U_PRBS).y[:, 0], sim) > 99.99


def test_tfest_second_order_with_noise_and_monte_carlo():
    rng = np.random.default_rng(4)
    estimates, stds = [], []
    for _ in range(30):
        est = TransferFunctionEstimator(2, 0).fit(_ct_data(G2_NUM, G2_DEN, U_PRBS, sigma=0.1, rng=rng))
        estimates.append(est.model_.parameters)
        stds.append(est.model_.parameter_std)
    z = (np.array(estimates) - G2_TRUE) / np.array(stds)
    # Each estimate within 4 standard errors (90 draws of |N(0,1)|: P(any > 4) ~ 0.6 %).
    assert np.all(np.abs(z) < 4), np.abs(z).max()
    # Finite-difference covariance vs the scatter of 30 runs: within 30 % (the sample sd of 30
    # draws is uncertain by ~13 %; measured ratios 0.80 .. 0.95 here, 0.90 .. 1.09 over 100 runs).
    ratio = np.std(estimates, axis=0, ddof=1) / np.mean(stds, axis=0)
    np.testing.assert_allclose(ratio, 1.0, atol=0.30)
    assert est.fit_percent_ > 90                        # SNR ~ 10 on this PRBS


def test_tfest_integrating_third_order_plant():
    num, den = [0.5 * 900.0], np.polymul([1.0, 0.0], [1.0, 2 * 0.4 * 30.0, 900.0])   # 1/s * 2nd order
    truth = np.array([450.0, 24.0, 900.0])
    u = U_PRBS - U_PRBS.mean()
    exact = TransferFunctionEstimator(2, 0, integrator=True).fit(_ct_data(num, den, u, offset=2.0))
    # Noise-free, output offset 2 m (absorbed by the estimated initial state): exact up to the
    # ZOH map's rounding with a pole at s = 0 (measured 3e-10).
    np.testing.assert_allclose(exact.model_.parameters, truth, rtol=1e-6)
    assert exact.model_.settings["integrator"] is True
    np.testing.assert_allclose(np.sort(np.abs(exact.model_.sys.poles())), [0.0, 30.0, 30.0], atol=1e-5)
    noisy = TransferFunctionEstimator(2, 0, integrator=True).fit(
        _ct_data(num, den, u, sigma=1e-3, rng=np.random.default_rng(8), offset=2.0))
    z = (noisy.model_.parameters - truth) / noisy.model_.parameter_std
    assert np.all(np.abs(z) < 3), z                     # asymptotic normality, 3 parameters


def test_tfest_known_fractional_input_delay():
    exp = _ct_data(G2_NUM, G2_DEN, U_PRBS, delay_s=2.5e-3)
    est = TransferFunctionEstimator(2, 0, input_delay_s=2.5e-3).fit(exp)
    np.testing.assert_allclose(est.model_.parameters, G2_TRUE, rtol=1e-6)   # exact, as above
    assert est.model_.settings["input_delay_s"] == 2.5e-3
    # Ignoring the delay leaves a model that fits worse than the delayed one.
    blind = TransferFunctionEstimator(2, 0).fit(exp)
    assert blind.fit_percent_ < est.fit_percent_ - 1e-3


def test_tfest_tlw_plant_hydraulic_resonance():
    """Noise-free small-amplitude PRBS about a moving operating point of the nonlinear plant.

    At 2 V the piston travels ~0.5 m/s; the record starts at 1.6 m and ends near 2.08 m. The
    deviation from the 2 V base run is fitted by B(s) / (s A(s)) with 2 poles: the linearised
    plant's real pole at -22 rad/s is all but cancelled by its zero at -21.5 rad/s, so two
    poles and the integrator describe it. Measured: poles -8.14 +- 24.38j against
    -8.28 +- 24.15j from ``linearise`` at the mid-record stroke (-8.13 +- 22.72j at the start):
    the estimate averages a resonance that moves as the stroke (and with it the lever and
    chamber volumes) changes. The PRBS (+-0.02 V) stays far outside the 0.3 V dead zone, where
    the compensated and physical linearisations coincide; crossing it would make the gain
    amplitude-dependent and no linear model would fit this well.
    """
    params = load_params()
    c0, s0 = 2.0, 1.6
    exc = prbs(1.0, 1000.0, 0.02, band_Hz=20.0, seed=2).command_V
    op = steady_state(params, s0, c0)
    base = simulate(params, np.full(exc.size, c0), initial=op, rtol=1e-8)
    pert = simulate(params, c0 + exc, initial=op, rtol=1e-8)
    exp = Experiment.from_arrays(exc, pert.stroke_m - base.stroke_m, DT, input_names=("command_V",),
                                 output_names=("stroke_m",))
    est = TransferFunctionEstimator(2, 0, integrator=True).fit(exp)
    mid = 0.5 * (base.stroke_m[0] + base.stroke_m[-1])
    lin = linearise(params, mid, c0)
    lin_poles = lin.ss.poles()
    p_lin = lin_poles[np.argmax(lin_poles.imag)]
    poles = est.model_.sys.poles()
    p_est = poles[np.argmax(poles.imag)]
    # Resonance within 10 % in real part and 5 % in frequency: the operating point moves
    # (the imaginary part changes by 6 % from start to middle of the record); measured 2 % and 1 %.
    assert p_est.real == pytest.approx(p_lin.real, rel=0.10)
    assert p_est.imag == pytest.approx(p_lin.imag, rel=0.05)
    assert abs(p_est) == pytest.approx(abs(p_lin), rel=0.05)
    # Velocity gain per volt, N(0) / D'(0) (the linearised pole "at 0" is 5e-4 rad/s, the leakage
    # creep): 0.2706 identified vs 0.2709 linearised.
    b0, a1, a2 = est.model_.parameters
    num, den = lin.tf.num[0][0], lin.tf.den[0][0]
    lin_gain = num[-1] / den[-2]
    assert b0 / a2 == pytest.approx(lin_gain, rel=0.03)
    assert est.fit_percent_ > 95                        # measured 96.3 %: the rest is the moving point
    # A discrete OE model (3 poles) of the same data, with the absolute stroke as output (the
    # 1.6 m offset is absorbed by its estimated initial state), finds the same resonance:
    # s = ln(z) / dt = -8.37 +- 24.29j, within 3 % of the continuous estimate.
    oe = OutputError(3, 3, 1).fit(exp.replace(y=s0 + exp.y))
    s_oe = np.log(oe.model_.sys.poles().astype(complex)) / DT
    assert np.min(np.abs(s_oe - p_est)) < 0.03 * abs(p_est)
    assert np.min(np.abs(s_oe)) < 1e-3                  # and the integrator, z = 1 to 1e-6


@pytest.mark.parametrize("args, kwargs, match", [
    ((2, 2), {}, "n_zeros: expected 0 <= n_zeros < n_poles"),
    ((0, 0), {}, "n_zeros: expected 0 <= n_zeros < n_poles"),
    ((2, 0), dict(input_delay_s=-1e-3), "input_delay_s: expected a delay >= 0 s"),
    ((2, 0), dict(integrator=1), "integrator: expected True or False"),
    ((2, 0), dict(method="dogbox"), "method: expected one of"),
    ((-1, 0), {}, "n_poles: expected an integer >= 0"),
])
def test_tfest_bad_settings(args, kwargs, match):
    with pytest.raises(IdentificationError, match=match):
        TransferFunctionEstimator(*args, **kwargs).fit(_ct_data(G2_NUM, G2_DEN, U_PRBS[:200]))


def test_tfest_bad_data():
    with pytest.raises(IdentificationError, match="expected one input and one output"):
        TransferFunctionEstimator(2, 0).fit(
            Experiment.from_arrays(np.zeros((50, 2)), np.zeros(50), DT, input_names=("a", "b")))
    with pytest.raises(IdentificationError, match="samples for 3 parameters"):
        TransferFunctionEstimator(2, 0).fit(_ct_data(G2_NUM, G2_DEN, U_PRBS[:5]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # a clean fit raises no warning
        TransferFunctionEstimator(1, 0).fit(_ct_data([5.0], [1.0, 5.0], U_PRBS[:500]))

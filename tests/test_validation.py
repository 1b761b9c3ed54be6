"""Validation: NRMSE fit (MATLAB compare), named prediction modes, residual tests (MATLAB resid,
Ljung-Box 1978), and the two figures."""

import dataclasses

import numpy as np
import pytest
import scipy.signal
import scipy.stats
from matplotlib.figure import Figure

from tlw.identify.arx import ARX
from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.validation import (Comparison, ResidualTest, compare, fit_percent, plot_compare,
                                     plot_residuals, residual_analysis)

A_TRUE = np.array([1.0, -1.5, 0.7])
B_TRUE = np.array([0.0, 1.0, 0.5])


def arx_data(n=2000, sigma=0.5, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    y = scipy.signal.lfilter(B_TRUE, A_TRUE, u) + scipy.signal.lfilter([1.0], A_TRUE, sigma * rng.standard_normal(n))
    return Experiment.from_arrays(u, y, 0.01, input_names=("u_V",), output_names=("y_m",), name="arx")


# ---------------------------------------------------------------------------- fit_percent
def test_fit_percent_reference_values():
    y = np.array([1.0, 2.0, 3.0])
    assert fit_percent(y, y).tolist() == [100.0]                      # perfect model
    assert fit_percent(y, np.full(3, 2.0)).tolist() == [0.0]          # the mean predictor
    # ||e|| = 1, ||y - mean|| = sqrt(2): 100 (1 - 1/sqrt 2) (MATLAB goodnessOfFit, 'NRMSE')
    assert fit_percent(y, [1.0, 2.0, 4.0])[0] == pytest.approx(100 * (1 - 1 / np.sqrt(2)), rel=1e-14)
    assert fit_percent(y, -y)[0] < 0                                  # worse than the mean
    two = fit_percent(np.column_stack([y, 2 * y]), np.column_stack([y, np.full(3, 4.0)]))
    np.testing.assert_array_equal(two, [100.0, 0.0])                  # per output
    with pytest.raises(IdentificationError, match="expected a varying output"):
        fit_percent(np.ones(3), np.ones(3))
    with pytest.raises(IdentificationError, match=r"expected shape \(3, 1\) like y"):
        fit_percent(y, np.ones(4))


# ---------------------------------------------------------------------------- compare
def test_compare_modes_and_figures():
    est, val = arx_data(seed=1), arx_data(seed=2)
    model = ARX(2, 2, 1).fit(est).model_
    sim = compare(model, val)
    one = compare(model, val, "prediction")
    ten = compare(model, val, "prediction", 10)
    assert all(isinstance(c, Comparison) for c in (sim, one, ten))
    assert (sim.mode, one.mode, ten.mode) == ("simulation", "1-step prediction", "10-step prediction")
    assert (sim.horizon, one.horizon, ten.horizon) == (None, 1, 10)
    assert sim.label == "ARX(2,2,1)" and "fit" in sim.summary() and "(simulation)" in sim.summary()
    np.testing.assert_array_equal(sim.yhat, model.simulate(val))
    np.testing.assert_array_equal(ten.yhat, model.predict(val, 10))
    assert sim.rmse[0] == pytest.approx(np.sqrt(np.mean((val.y - sim.yhat) ** 2)), rel=1e-12)
    # With equation noise 1/A e, one-step prediction is the best and free run the worst.
    assert one.fit_percent[0] > ten.fit_percent[0] > sim.fit_percent[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        sim.mode = "prediction"
    with pytest.raises(ValueError):
        sim.yhat[0, 0] = 0.0                                          # read-only array


def test_true_model_on_noise_free_data_fits_100_percent():
    e = arx_data(sigma=0.0, seed=3)
    model = ARX(2, 2, 1).fit(e).model_
    for c in (compare(model, e), compare(model, e, "prediction", 5)):
        assert c.fit_percent[0] == pytest.approx(100.0, abs=1e-8)     # exact model, rounding only


@pytest.mark.parametrize("args, message", [
    (("simulation", 3), "horizon: expected None for mode='simulation'"),
    (("prediction", 0), "horizon: expected an integer >= 1"),
    (("free run", None), "mode: expected 'simulation' or 'prediction'"),
])
def test_compare_rejects_bad_modes(args, message):
    e = arx_data(n=200)
    model = ARX(2, 2, 1).fit(e).model_
    with pytest.raises(IdentificationError, match=message):
        compare(model, e, *args)


# ---------------------------------------------------------------------------- residuals
def test_true_model_residuals_are_white_and_independent():
    est, val = arx_data(seed=4), arx_data(seed=5)
    test = residual_analysis(ARX(2, 2, 1).fit(est).model_, val, max_lag=25, confidence=0.99)
    assert isinstance(test, ResidualTest)
    assert test.white and test.independent, (test.ljung_box_p_value, test.cross_p_value)
    assert test.lags.tolist() == list(range(-25, 26)) and test.cross_correlation.shape == (51, 1)
    # z_0.995 / sqrt(N) (MATLAB resid's 99 % band)
    assert test.band == pytest.approx(2.5758293035489 / np.sqrt(2000), rel=1e-12)
    assert test.autocorrelation[25] == pytest.approx(1.0, rel=1e-14)
    np.testing.assert_allclose(test.autocorrelation, test.autocorrelation[::-1], rtol=0, atol=1e-15)  # symmetric by construction
    with pytest.raises(dataclasses.FrozenInstanceError):
        test.white = False


def test_under_modelled_residuals_are_not_white_nor_independent():
    est, val = arx_data(seed=4), arx_data(seed=5)
    first = residual_analysis(ARX(1, 1, 1).fit(est).model_, val)      # one pole short
    assert not first.white and first.ljung_box_p_value < 1e-10
    assert not first.autocorrelation_in_band
    missing_b2 = residual_analysis(ARX(2, 1, 1).fit(est).model_, val)  # b2 u(t-2) left out
    assert not missing_b2.independent and missing_b2.cross_p_value[0] < 1e-10
    # the missing term shows where it belongs: the largest cross-correlation is at lag 2
    assert missing_b2.lags[np.argmax(np.abs(missing_b2.cross_correlation[:, 0]))] == 2


def test_correlations_and_ljung_box_against_a_direct_implementation():
    est, val = arx_data(seed=6), arx_data(n=500, seed=7)
    model = ARX(1, 1, 1).fit(est).model_
    test = residual_analysis(model, val, max_lag=8)
    e = (val.y - model.predict(val, 1))[:, 0]
    np.testing.assert_array_equal(test.residuals, e)
    ec, uc, n = e - e.mean(), val.u[:, 0] - val.u[:, 0].mean(), len(e)
    r = [sum(ec[t] * ec[t - k] for t in range(k, n)) / sum(ec ** 2) for k in range(9)]
    ru = [sum(ec[t] * uc[t - k] for t in range(max(k, 0), min(n, n + k))) / np.sqrt(sum(ec ** 2) * sum(uc ** 2))
          for k in range(-8, 9)]
    np.testing.assert_allclose(test.autocorrelation[8:], r, rtol=1e-10)     # same sums, other order
    np.testing.assert_allclose(test.cross_correlation[:, 0], ru, rtol=1e-10, atol=1e-14)
    q = n * (n + 2) * sum(r[k] ** 2 / (n - k) for k in range(1, 9))         # Ljung & Box 1978, eq. 2.2
    assert test.ljung_box_statistic == pytest.approx(q, rel=1e-10)
    assert test.ljung_box_p_value == pytest.approx(scipy.stats.chi2.sf(q, 8), rel=1e-9)


def test_residual_analysis_rejects_bad_settings():
    e = arx_data(n=100)
    model = ARX(2, 2, 1).fit(e).model_
    with pytest.raises(IdentificationError, match=r"max_lag: expected an integer in 1 \.\. 49"):
        residual_analysis(model, e, max_lag=50)
    with pytest.raises(IdentificationError, match="confidence: expected a probability"):
        residual_analysis(model, e, confidence=1.5)


# ---------------------------------------------------------------------------- plots
def test_plots_are_figures_with_modes_and_bands():
    est, val = arx_data(n=500, seed=8), arx_data(n=500, seed=9)
    model = ARX(2, 2, 1).fit(est).model_
    comps = [compare(model, val), compare(model, val, "prediction", 5)]
    fig = plot_compare(val, comps)
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    texts = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert texts[0] == "measured"
    assert texts[1] == f"ARX(2,2,1): {comps[0].fit_percent[0]:.1f} % (simulation)"
    assert texts[2].endswith("(5-step prediction)")
    res = residual_analysis(model, val, max_lag=10)
    fig = plot_residuals(res)
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    assert len(fig.axes[0].patches) >= 11 and len(fig.axes[1].patches) >= 21   # bars (+ band patch)
    with pytest.raises(IdentificationError, match="expected yhat of shape"):
        plot_compare(est.window(0, 100), comps)

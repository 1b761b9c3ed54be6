"""ARX least squares: truth recovery, its standard errors, order and delay selection, the
innovations form's predictor, multi-experiment fits, and a fit of the simulated plant.

Reference system (a classic second-order ARX, e.g. Ljung 1999, example 4.1 style):
A(q) = 1 - 1.5 q^-1 + 0.7 q^-2, B(q) = q^-1 + 0.5 q^-2, white input and white equation noise.
"""

import time

import numpy as np
import pytest
import scipy.signal

from tlw.identify.arx import (ARX, OrderSelection, RankDeficientError, arx_regressors,
                              select_arx_order)
from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.validation import compare

A_TRUE = np.array([1.0, -1.5, 0.7])
B_TRUE = np.array([0.0, 1.0, 0.5])          # nk = 1, nb = 2
THETA_TRUE = np.array([-1.5, 0.7, 1.0, 0.5])


def arx_data(n=2000, sigma=0.5, seed=0, a=A_TRUE, b=B_TRUE, dt=0.01):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = sigma * rng.standard_normal(n)
    y = scipy.signal.lfilter(b, a, u) + scipy.signal.lfilter([1.0], a, e)
    return Experiment.from_arrays(u, y, dt, input_names=("u_V",), output_names=("y_m",))


def test_truth_recovery_within_standard_errors():
    est = ARX(2, 2, 1).fit(arx_data(seed=1))
    m = est.model_
    assert m.kind == "arx" and m.parameter_names == ("a1", "a2", "b1", "b2")
    # 4 standard errors: a two-sided normal tail of 6e-5 per parameter.
    assert np.all(np.abs(m.parameters - THETA_TRUE) < 4 * m.parameter_std)
    # sigma^2 = RSS / (N - d) estimates the equation-noise variance 0.25 (N = 1998: ~3 % scatter).
    assert m.noise_variance[0] == pytest.approx(0.25, rel=0.1)


def test_reported_standard_errors_match_monte_carlo_scatter():
    runs = [ARX(2, 2, 1).fit(arx_data(n=1000, seed=100 + r)).model_ for r in range(100)]
    theta = np.array([m.parameters for m in runs])
    reported = np.mean([m.parameter_std for m in runs], axis=0)
    empirical = theta.std(axis=0, ddof=1)
    # 100 runs: an empirical std scatters by 1/sqrt(2 * 99) = 7 %; 20 % is ~3 of those.
    np.testing.assert_allclose(reported, empirical, rtol=0.2)
    # and the estimator is unbiased for ARX data (mean within 4 standard errors of the mean).
    assert np.all(np.abs(theta.mean(axis=0) - THETA_TRUE) < 4 * empirical / np.sqrt(100))


def test_exact_recovery_without_noise_siso_and_miso():
    e = arx_data(sigma=0.0, n=400)
    np.testing.assert_allclose(ARX(2, 2, 1).fit(e).model_.parameters, THETA_TRUE, atol=1e-10)  # LS on exact data: rounding only
    rng = np.random.default_rng(5)
    u = rng.standard_normal((500, 2))
    y = (scipy.signal.lfilter([0, 0, 2.0, -1.0, 0.3], [1, -0.6], u[:, 0])
         + scipy.signal.lfilter([0.4], [1, -0.6], u[:, 1]))        # nk = (2, 0), nb = (3, 1)
    exp = Experiment.from_arrays(u, y, 0.1, input_names=("u1_V", "u2_V"), output_names=("y_m",))
    est = ARX(1, (3, 1), (2, 0)).fit(exp)
    np.testing.assert_allclose(est.model_.parameters, [-0.6, 2.0, -1.0, 0.3, 0.4], atol=1e-10)  # rounding only
    assert est.model_.parameter_names == ("a1", "b1(u1_V)", "b2(u1_V)", "b3(u1_V)", "b1(u2_V)")
    # the fitted system reproduces the data in free run (direct feedthrough of u2 included)
    np.testing.assert_allclose(est.model_.simulate(exp), exp.y, atol=1e-9)   # exact model, rounding only
    np.testing.assert_allclose(est.tf_.num[0][1], [0.4, 0, 0, 0, 0], atol=1e-12)  # exact coefficient copy
    z = np.exp(1j * np.array([0.1, 1.0, 2.5]))
    # tf_ and the observer-form sys are one system (two evaluations of the same rational function)
    np.testing.assert_allclose(est.tf_(z), est.model_.sys(z), rtol=1e-10)


def test_static_and_noise_free_edge_cases():
    rng = np.random.default_rng(9)
    u = rng.standard_normal(100)
    static = ARX(0, 1, 0).fit(Experiment.from_arrays(u, 2.0 * u, 0.1))   # y = 2 u: no dynamics
    np.testing.assert_allclose(static.model_.parameters, [2.0], atol=1e-12)   # rounding only
    np.testing.assert_allclose(static.model_.simulate(Experiment.from_arrays(u, 2.0 * u, 0.1))[:, 0],
                               2.0 * u, atol=1e-12)
    # Noise-free ARX(2,2,1) data make ARX(3,3,1) rank deficient: reported, and left out of the
    # order selection (NaN row) instead of stopping it.
    e = arx_data(sigma=0.0, n=300)
    with pytest.raises(RankDeficientError, match="expected full column rank 6"):
        ARX(3, 3, 1).fit(e)
    sel = select_arx_order(e, na_range=(1, 2, 3), nb_range=(2, 3), criterion="bic")
    assert sel.table.query("na == 3 and nb == 3").aic.isna().all()
    # (among exact models the criteria only compare rounding errors, so no order is asserted)
    assert sel.order != (3, 3, 1) and sel.estimator.loss_ < 1e-20


def _hand_predictor(y, u, a, b, nk):
    """yhat(t) = -sum a_i y(t-i) + sum b_j u(t-nk-j+1), written out sample by sample."""
    out = np.full(len(y), np.nan)
    start = max(len(a), nk + len(b) - 1)
    for t in range(start, len(y)):
        out[t] = -sum(a[i] * y[t - 1 - i] for i in range(len(a))) + sum(
            b[j] * u[t - nk - j] for j in range(len(b)))
    return out, start


@pytest.mark.parametrize("na, nb, nk", [(2, 2, 1), (3, 2, 0), (1, 3, 2), (2, 1, 4)])
def test_one_step_prediction_equals_hand_written_arx_predictor(na, nb, nk):
    e = arx_data(n=600, seed=7)
    m = ARX(na, nb, nk).fit(e).model_
    a, b = m.parameters[:na], m.parameters[na:]
    ref, start = _hand_predictor(e.y[:, 0], e.u[:, 0], a, b, nk)
    got = m.predict(e, 1)[:, 0]
    # K = -a makes A - K C nilpotent: after `start` samples the predictor is exactly ARX's
    # (tolerance: a few ulps of |y| ~ 10 accumulated over the n-state recursion).
    np.testing.assert_allclose(got[start:], ref[start:], rtol=0, atol=1e-10)
    # and the K gain is the observer-canonical -a (the noise model is 1/A)
    assert np.allclose(m.K[:na, 0], -a, atol=0) and np.all(m.K[na:, 0] == 0)


def test_multi_experiment_fit_stacks_regressors_not_samples():
    # Two noise-free records of the same system that start in different states.
    e1 = arx_data(n=150, sigma=0.0, seed=11)
    e2 = arx_data(n=150, sigma=0.0, seed=12)
    e2 = e2.replace(y=e2.y + 5.0 * scipy.signal.lfilter([1.0], A_TRUE, np.r_[1.0, np.zeros(149)])[:, None])
    joint = ARX(2, 2, 1).fit([e1, e2])
    rows = [arx_regressors(e, 2, (2,), (1,)) for e in (e1, e2)]
    phi, target = np.vstack([r[0] for r in rows]), np.concatenate([r[1] for r in rows])
    ref = np.linalg.lstsq(phi, target, rcond=None)[0]
    np.testing.assert_allclose(joint.model_.parameters, ref, atol=1e-10)          # same LS problem
    np.testing.assert_allclose(joint.model_.parameters, THETA_TRUE, atol=1e-10)   # noise-free data
    assert joint.n_rows_ == 2 * (150 - 2)
    naive = Experiment.from_arrays(np.r_[e1.u, e2.u], np.r_[e1.y, e2.y], e1.dt_s,
                                   input_names=("u_V",), output_names=("y_m",))
    # Concatenating samples regresses across the jump between the records: biased.
    assert np.max(np.abs(ARX(2, 2, 1).fit(naive).model_.parameters - THETA_TRUE)) > 1e-3


def test_information_criteria_definitions_and_ridge():
    e = arx_data(seed=3)
    est = ARX(2, 2, 1).fit(e)
    phi, target = arx_regressors(e, 2, (2,), (1,))
    rss = np.sum((target - phi @ est.model_.parameters) ** 2)
    n, d = phi.shape
    assert est.loss_ == pytest.approx(rss / n, rel=1e-12)                 # same sum, rounding only
    assert est.aic_ == pytest.approx(n * np.log(rss / n) + 2 * d, rel=1e-12)
    assert est.bic_ == pytest.approx(n * np.log(rss / n) + d * np.log(n), rel=1e-12)
    lam = 50.0
    ridge = ARX(2, 2, 1, ridge=lam).fit(e).model_.parameters
    closed = np.linalg.solve(phi.T @ phi + lam * np.eye(d), phi.T @ target)
    np.testing.assert_allclose(ridge, closed, rtol=1e-9)                # normal equations, well conditioned
    assert np.linalg.norm(ridge) < np.linalg.norm(est.model_.parameters)


def test_aic_and_bic_pick_the_true_order():
    est, val = arx_data(n=3000, seed=21), arx_data(n=1000, seed=22)
    grids = dict(na_range=range(1, 5), nb_range=range(1, 5), nk_range=(1, 2))
    for criterion in ("aic", "bic"):
        sel = select_arx_order(est, **grids, criterion=criterion)
        assert isinstance(sel, OrderSelection) and sel.order == (2, 2, 1), sel.table
    # Validation fit does not penalise extra parameters (here ARX(2,3,1) wins by 0.03 %), so
    # only check that "fit" takes the table's best row; BIC then picks the true order again.
    small = dict(na_range=range(1, 4), nb_range=range(1, 4))
    by_fit = select_arx_order(est, val, **small, criterion="fit")
    best = by_fit.table.loc[by_fit.table.fit_percent.idxmax()]
    assert by_fit.order == (best.na, best.nb, best.nk)
    sel = select_arx_order(est, val, **small, criterion="bic")
    assert sel.order == (2, 2, 1), sel.table
    assert list(sel.table.columns[:3]) == ["na", "nb", "nk"] and len(sel.table) == 9
    assert {"aic", "bic", "fit_percent"} <= set(sel.table.columns)
    # the chosen model is the one ARX(2, 2, 1).fit gives, and its validation fit is in the table
    np.testing.assert_allclose(sel.model.parameters, ARX(2, 2, 1).fit(est).model_.parameters, rtol=1e-12)
    row = sel.table.query("na == 2 and nb == 2 and nk == 1").iloc[0]
    assert row.fit_percent == pytest.approx(compare(sel.model, val).fit_percent[0], rel=1e-12)
    # under-modelling costs validation fit
    assert row.fit_percent > sel.table.query("na == 1 and nb == 1 and nk == 1").iloc[0].fit_percent + 5


def test_large_fit_runs():
    rng = np.random.default_rng(0)
    n = 100_000
    u = rng.standard_normal(n)
    y = scipy.signal.lfilter(B_TRUE, A_TRUE, u) + scipy.signal.lfilter([1.0], A_TRUE, 0.1 * rng.standard_normal(n))
    e = Experiment.from_arrays(u, y, 1e-3)
    t0 = time.perf_counter()
    est = ARX(4, 4, 1).fit(e)
    print(f"ARX(4,4,1) on {n} samples: {time.perf_counter() - t0:.3f} s")
    # over-parameterised but consistent: the extra a's, b's and the noise model absorb each other,
    # so check the fit through the transfer function's steady-state gain B(1)/A(1) = 1.5/0.2.
    num, den = est.tf_.num[0][0], est.tf_.den[0][0]
    assert np.sum(num) / np.sum(den) == pytest.approx(7.5, rel=0.01)   # N = 1e5: gain error ~0.1 %


@pytest.mark.parametrize("kwargs, message", [
    (dict(na=-1, nb=2), "na: expected an integer >= 0"),
    (dict(na=2, nb=(2, 1)), "nb: expected an integer or 1 of them"),
    (dict(na=2, nb=2, nk=1.5), "nk: expected an integer >= 0"),
    (dict(na=0, nb=0), "expected at least one parameter"),
    (dict(na=2, nb=2, ridge=-1.0), "ridge: expected a finite number >= 0"),
])
def test_bad_settings_raise_at_fit(kwargs, message):
    est = ARX(**kwargs)                                   # __init__ only stores
    with pytest.raises(IdentificationError, match=message):
        est.fit(arx_data(n=100))


def test_bad_data_raise():
    e = arx_data(n=100)
    with pytest.raises(IdentificationError, match="expected more than 9 samples"):
        ARX(9, 2).fit(e.window(0, 8))
    with pytest.raises(IdentificationError, match="expected sample time"):
        ARX(2, 2).fit([e, arx_data(n=100, dt=0.02)])
    with pytest.raises(IdentificationError, match="all zero"):
        ARX(2, 2).fit(e.replace(u=np.zeros(100)))
    with pytest.raises(IdentificationError, match="full column rank"):
        ARX(2, 2).fit(e.replace(u=np.ones(100), y=np.ones(100)))
    with pytest.raises(IdentificationError, match="'fit' needs validation data"):
        select_arx_order(e, criterion="fit")


# ---------------------------------------------------------------------------- the plant
def _plant_experiment(params, seed, duration_s):
    from tlw.plant.experiments import default_excitation, run_experiment
    exc = default_excitation("prbs", duration_s, seed=seed, sample_rate_Hz=50.0, band_Hz=2.0)
    data, _ = run_experiment(params, exc, seed=seed, noise=False)
    e = Experiment.from_stand(data)
    # Stroke deviation from the start, and a constant input: the axis integrates, and the
    # differential cylinder moves faster out than in, so the command that holds it still is not
    # the command's mean. A constant regressor (the ARX offset term) learns that offset.
    return e.replace(y=e.y - e.y[0], u=np.column_stack([e.u[:, 0], np.ones(e.n_samples)]),
                     input_names=("command_V", "one"))


def test_arx_on_the_simulated_plant():
    from tlw.plant import load_params
    params = load_params()
    est, val = _plant_experiment(params, 1, 30.0), _plant_experiment(params, 2, 10.0)
    model = ARX(4, (4, 1), (1, 1)).fit(est).model_
    c = compare(model, val)
    print(f"plant ARX(4,4,1)+offset at 50 Hz: validation {c.summary()}")
    # measured 98.6 %; the floor is 90 % (the plant is nonlinear: dead zone, asymmetric areas)
    assert c.fit_percent[0] > 90.0
    poles = np.linalg.eigvals(model.state_space()[0])
    assert np.min(np.abs(poles - 1.0)) < 0.01                 # the integrator is found near z = 1

"""The Monte-Carlo draws of identified parameters (tlw.report.identified, via the study's
scenarios), from grey-box model files written here with a known distribution.

The model file below mixes the scales of the paper's plant as the grey-box fit reports them:
resistances of ~1e12 Pa s^2/m^6 next to a capacity of 2.9e-12 m^3/Pa with a standard error of
1.6e-18 m^3/Pa, with correlations up to 0.99 (the fit's extend/retract pair). The grey-box fit
estimates its covariance in log(v / v0) (tlw.identify.greybox_stats), so the draws must have:
log(v / est) with mean 0, standard deviations std / est and correlation R. Tolerances are 4
standard errors of each estimator for n draws: the mean sigma / sqrt(n), a standard deviation
sigma / sqrt(2 (n - 1)) (normal data), a correlation (1 - rho^2) / sqrt(n - 1).
"""

import math

import numpy as np
import pytest

from tlw.identify.greybox_params import apply_to_params, resolve_free
from tlw.identify.modelfile import GreyBoxModel, ModelFileError, save_model
from tlw.plant.params import load_params
from tlw.report.identified import MAX_ATTEMPTS, IdentifiedDistribution
from tlw.report.scenarios import StudyDefinition, StudyError, scenarios

N = 2000
NAMES = ("extend", "retract", "capacity", "viscous_friction", "coulomb_friction")
EST = np.array([7.27e11, 2.5e12, 2.9e-12, 1000.0, 920.0])
STD = np.array([3.7e8, 1.5e9, 1.6e-18, 0.5, 1.5])
CORR = np.array([[1.0, 0.99, 0.3, -0.2, 0.1],
                 [0.99, 1.0, 0.25, -0.15, 0.12],
                 [0.3, 0.25, 1.0, 0.4, -0.5],
                 [-0.2, -0.15, 0.4, 1.0, -0.7],
                 [0.1, 0.12, -0.5, -0.7, 1.0]])


def _model_file(tmp_path, names, est, std, corr, settings=None, name="gb.json"):
    model = GreyBoxModel(load_params(), dict(zip(names, est)), dict(zip(names, std)), corr,
                         settings or {})
    return str(save_model(tmp_path / name, model))


def _draws(path, n, seed=5):
    d = StudyDefinition(ranges={}, grid={}, n_montecarlo=n, seed=seed, model_file=path)
    return [s.identified for s in scenarios(d) if s.kind == "montecarlo"]


@pytest.fixture(scope="module")
def extreme(tmp_path_factory):
    path = _model_file(tmp_path_factory.mktemp("gb"), NAMES, EST, STD, CORR)
    draws = _draws(path, N)
    return path, np.array([[d[n] for n in NAMES] for d in draws])


def test_draws_match_the_model_files_distribution_in_log_space(extreme):
    _, x = extreme
    rel = STD / EST
    logs = np.log(x / EST)
    assert np.all(np.abs(logs.mean(axis=0)) < 4 * rel / np.sqrt(N))
    assert np.all(np.abs(logs.std(axis=0, ddof=1) / rel - 1.0) < 4 / np.sqrt(2 * (N - 1)))
    r = np.corrcoef(logs.T)
    assert np.all(np.abs(r - CORR) <= 4 * (1 - CORR ** 2) / np.sqrt(N - 1) + 1e-12)


def test_draws_match_in_SI_units_and_stay_within_a_few_standard_errors(extreme):
    _, x = extreme
    # The relative errors are below 1e-3, so the log-normal's mean bias exp(s^2/2) - 1 < 1e-6
    # of a standard error is invisible: the SI sample matches the file's figures directly.
    assert np.all(np.abs(x.mean(axis=0) - EST) < 4 * STD / np.sqrt(N))
    assert np.all(np.abs(x.std(axis=0, ddof=1) / STD - 1.0) < 4 / np.sqrt(2 * (N - 1)))
    # 6 standard errors: P(|z| > 6) = 2e-9 per draw; the absolute-unit draw this replaces put
    # capacities anywhere from 1e-10 to 3e-8 m^3/Pa.
    cap = x[:, NAMES.index("capacity")]
    assert np.all(np.abs(cap - 2.9e-12) < 6 * 1.6e-18)


def test_no_draw_is_invalid(extreme):
    _, x = extreme
    assert np.all(np.isfinite(x)) and np.all(x > 0)
    p = load_params()
    free = resolve_free(NAMES, p)
    for row in x[:200]:                        # the parameter set validates every section
        apply_to_params(p, free, row)


def test_draws_are_reproducible_and_prefix_stable(extreme):
    path, x = extreme
    again = np.array([[d[n] for n in NAMES] for d in _draws(path, 10)])
    np.testing.assert_array_equal(again, x[:10])


def test_refused_draws_are_redrawn_and_counted(tmp_path):
    # dead zone 8 V +-25 %: a draw above the 10 V command range is refused by the parameter
    # set (q = P(log-normal > 10 V) = P(z > ln(1.25) / 0.25) = 18.6 %) and drawn again.
    path = _model_file(tmp_path, ("dead_zone_V",), [8.0], [2.0], [[1.0]])
    dist = IdentifiedDistribution.from_file(path)
    d = StudyDefinition(ranges={}, grid={}, n_montecarlo=300, seed=2, model_file=path)
    values = np.array([s.identified["dead_zone_V"] for s in scenarios(d, distribution=dist)
                       if s.kind == "montecarlo"])
    assert np.all((values > 0) & (values < 10.0))
    info = dist.describe()
    assert info["n_draws"] == 300 and info["n_rejected"] > 0 and info["scale"] == "log"
    # redraws per draw are geometric: mean q / (1 - q), std sqrt(q) / (1 - q); 4 standard errors
    q = 0.5 * math.erfc(math.log(1.25) / 0.25 / math.sqrt(2.0))
    assert abs(info["n_rejected"] / 300 - q / (1 - q)) < 4 * math.sqrt(q) / (1 - q) / math.sqrt(300)


def test_rejection_is_bounded(tmp_path):
    path = _model_file(tmp_path, ("dead_zone_V",), [20.0], [1e-6], [[1.0]])
    with pytest.raises(StudyError, match=f"{MAX_ATTEMPTS} draws .* in a row were not valid"):
        _draws(path, 1)


def test_singular_correlation_is_factored_without_failing(tmp_path):
    # rho = 1 exactly: no Cholesky factor; the eigen-decomposition draws one common deviate.
    path = _model_file(tmp_path, ("extend", "retract"), [7.27e11, 2.5e12], [7.27e9, 5.0e10],
                       np.ones((2, 2)))
    x = np.array([[d["extend"], d["retract"]] for d in _draws(path, 50)])
    z = np.log(x / [7.27e11, 2.5e12]) / [0.01, 0.02]
    np.testing.assert_allclose(z[:, 0], z[:, 1], rtol=0, atol=1e-6)   # rounding of exp/log


def test_linear_scale_when_the_file_says_so(tmp_path):
    path = _model_file(tmp_path, ("viscous_friction",), [1000.0], [100.0], [[1.0]],
                       settings={"parameter_scale": "linear"})
    v = np.array([d["viscous_friction"] for d in _draws(path, N)])
    assert abs(v.mean() - 1000.0) < 4 * 100.0 / np.sqrt(N)
    assert abs(v.std(ddof=1) / 100.0 - 1) < 4 / np.sqrt(2 * (N - 1))


@pytest.mark.parametrize("std, corr, error, message", [
    # A non-finite standard error is written as null and refused when the file is read.
    ([np.inf], [[1.0]], ModelFileError, "std_errors.viscous_friction_N_s_per_m: expected finite numbers"),
    ([1.0], [[2.0]], StudyError, "unit diagonal"),
])
def test_bad_distributions_are_refused(tmp_path, std, corr, error, message):
    path = _model_file(tmp_path, ("viscous_friction",), [1000.0], std, corr)
    with pytest.raises(error, match=message):
        _draws(path, 1)


def test_bad_correlation_matrix_is_refused():
    with pytest.raises(StudyError, match="positive semi-definite"):
        IdentifiedDistribution(("extend", "retract", "capacity"), [1.0, 1.0, 1.0], [0.1] * 3,
                               [[1, 0.9, -0.9], [0.9, 1, 0.9], [-0.9, 0.9, 1]])

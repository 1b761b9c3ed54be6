"""Grey-box estimation of the plant's physical parameters (tlw.identify.greybox).

Truth recovery: stand records are simulated by the plant itself
(tlw.plant.experiments.run_experiment) with KNOWN parameters, the paper's values perturbed by
-20..+30 %, with and without the stand's noise and quantisation, and the fit starts from the
paper's values. The model is then exact, so without noise the estimates must come back to
the simulator's precision and with noise within a few of their own std errors.
"""

import math

import numpy as np
import pandas as pd
import pytest

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.greybox import GreyBoxFit
from tlw.identify.greybox_params import apply_to_params, resolve_free
from tlw.identify.greybox_stats import uncertainty
from tlw.plant import load_params
from tlw.plant.experiments import default_excitation, run_experiment
from tlw.plant.operating import steady_state

PAPER = load_params()
FREE = ("open_resistance_1", "open_resistance_2", "open_resistance_3", "open_resistance_4",
        "capacity_1", "capacity_2", "viscous_friction", "coulomb_friction", "link_inertia")
# The link inertia carries 82-87 % of the mass on the stroke (I_0 k3^2 against I_s = 150 kg),
# so I_0 is the free mass parameter and the piston mass stays at the paper's value.
FACTORS = dict(zip(FREE, (1.2, 0.85, 1.1, 0.8, 1.25, 0.8, 1.3, 0.9, 1.15)))
DURATION_S = 4.0


def _truth(factors, base=PAPER):
    free = resolve_free(tuple(factors), base)
    return apply_to_params(base, free, [f.initial * factors[f.name] for f in free]), \
        {f.name: f.initial * factors[f.name] for f in free}


TRUTH, TRUE_VALUES = _truth(FACTORS)


def _records(truth, plan, *, noise, duration_s=DURATION_S):
    out = []
    for j, (kind, s0, extra) in enumerate(plan):
        exc = default_excitation(kind, duration_s, seed=j + 1, **extra)
        out.append(run_experiment(truth, exc, seed=20 + j, initial_stroke_m=s0, noise=noise)[0])
    return out


# Step (extension only), multisine and PRBS (both directions): every edge of the valve opens.
PLAN = [("step", 1.6, {}), ("multisine", 2.0, {}), ("prbs", 2.0, {})]
# A multisine of 0.25 V stays inside the 0.3 V dead zone: the valve never opens.
HOLD = [("multisine", 2.0, {"amplitude_V": 0.25})]
TINY = [("step", 1.6, {"step_time_s": 0.02})]


@pytest.fixture(scope="module")
def noisy_fit():
    return GreyBoxFit(FREE).fit(_records(TRUTH, PLAN, noise=True), PAPER)


@pytest.fixture(scope="module")
def clean_fit():
    return GreyBoxFit(FREE).fit(_records(TRUTH, PLAN, noise=False), PAPER)


def _errors(fit):
    return {n: fit.estimates_[n] / TRUE_VALUES[n] - 1.0 for n in FREE}


def test_recovers_truth_without_noise(clean_fit):
    errors = _errors(clean_fit)
    # The floor is 0.1 %; the model is exact and the fit reaches the simulator's
    # precision (measured: |error| <= 1e-12 relative for all nine).
    assert max(abs(e) for e in errors.values()) < 1e-3, errors
    assert clean_fit.converged_ and clean_fit.warnings_ == []
    assert clean_fit.params_.valve.open_resistance_1_Pa_s2_per_m6 == pytest.approx(
        TRUE_VALUES["open_resistance_1"], rel=1e-3)


def test_recovers_truth_with_stand_noise(noisy_fit):
    errors = _errors(noisy_fit)
    # The floor is 2 % (measured: |error| <= 0.0008 %, std errors 0.00007-0.0016 %).
    assert max(abs(e) for e in errors.values()) < 0.02, errors
    assert noisy_fit.converged_ and noisy_fit.warnings_ == []
    # Weights 1/sigma and an exact model: s^2 is a chi-square / dof with 36 000 dof (sd 0.0075).
    assert noisy_fit.residual_variance_ == pytest.approx(1.0, abs=0.05)


def test_std_errors_describe_the_actual_errors(noisy_fit):
    z = {n: (noisy_fit.estimates_[n] - TRUE_VALUES[n]) / noisy_fit.std_errors_[n] for n in FREE}
    # Gaussian errors: |z| < 4 for each of 9 has probability 0.9994 (measured: |z| <= 0.9).
    assert max(abs(v) for v in z.values()) < 4.0, z
    lo, hi = noisy_fit.confidence_intervals_["capacity_1"]
    assert lo < noisy_fit.estimates_["capacity_1"] < hi
    assert hi - lo == pytest.approx(2 * 1.96 * noisy_fit.std_errors_["capacity_1"], rel=1e-3)
    c = noisy_fit.correlation_
    assert c.shape == (9, 9) and np.allclose(c, c.T) and np.allclose(np.diag(c), 1.0)


def test_summary_table(noisy_fit):
    table = noisy_fit.summary()
    assert isinstance(table, pd.DataFrame)
    assert list(table.columns) == ["parameter", "unit", "initial", "estimate", "std error",
                                   "relative std error %"]
    row = table.set_index("parameter").loc["viscous_friction"]
    assert row["unit"] == "N s/m" and row["initial"] == 1000.0
    assert row["estimate"] == noisy_fit.estimates_["viscous_friction"]
    assert row["relative std error %"] == pytest.approx(
        100 * row["std error"] / row["estimate"], rel=1e-12)


@pytest.fixture(scope="module")
def capacity_records():
    truth, values = _truth({"capacity_1": 1.2, "capacity_2": 0.85})
    return values, _records(truth, HOLD, noise=True), _records(truth, PLAN[1:2], noise=True, duration_s=2.0)


def test_position_only_hold_warns_capacity(capacity_records):
    values, hold, moving = capacity_records
    fit = GreyBoxFit(("capacity_1", "capacity_2"), outputs=("stroke_m",)).fit(hold, PAPER)
    # With the valve shut the stroke only creeps on the leakage; the capacities act through
    # pressure changes that hardly happen (measured: relative std errors 5300 and 18000 %).
    assert any("'capacity_1'" in w and "poorly identifiable" in w for w in fit.warnings_)
    assert fit.std_errors_["capacity_1"] > 0.5 * fit.estimates_["capacity_1"]
    # The pressure channels see what the stroke does not (measured: 34-49x smaller std errors).
    full = GreyBoxFit(("capacity_1", "capacity_2")).fit(hold, PAPER)
    assert full.std_errors_["capacity_2"] < 0.2 * fit.std_errors_["capacity_2"]


def test_position_only_moving_record_determines_capacity(capacity_records):
    values, hold, moving = capacity_records
    fit = GreyBoxFit(("capacity_1", "capacity_2"), outputs=("stroke_m",)).fit(moving, PAPER)
    # 1 MPa in a chamber compresses C * 1 MPa = 2.9 ul of oil, 2.5 mm of stroke: the 0.5 um
    # encoder sees the capacities whenever the pressures move (measured: 0.0004-0.0007 %).
    assert fit.warnings_ == []
    for name, true in values.items():
        assert fit.std_errors_[name] < 1e-3 * true
        assert abs(fit.estimates_[name] - true) < 4 * fit.std_errors_[name]


def test_closed_valve_makes_the_jacobian_rank_deficient(capacity_records):
    _, hold, _ = capacity_records
    fit = GreyBoxFit(("open_resistance_1", "capacity_1")).fit(hold, PAPER)
    # R_1 never acts while the spool is centred: its column of J is exactly zero.
    assert any("rank-deficient" in w and "'open_resistance_1'" in w for w in fit.warnings_)
    assert math.isinf(fit.std_errors_["open_resistance_1"])


def test_piston_mass_and_link_inertia_are_reported_as_a_combination():
    truth, _ = _truth({"piston_mass": 1.2, "link_inertia": 0.9})
    recs = _records(truth, PLAN[1:2], noise=True, duration_s=2.0)
    fit = GreyBoxFit(("piston_mass", "link_inertia")).fit(recs, PAPER)
    # 2 s about mid-stroke: k3^2 varies by < 1 %, so M(S) = I_s + I_0 k3^2 fixes one
    # combination (measured rho = -0.99999).
    assert any("correlated" in w and "'piston_mass'" in w and "'link_inertia'" in w
               for w in fit.warnings_)


def test_tied_pairs_and_equivalent_mass_recover_a_common_scale():
    factors = {"extend": 1.2, "retract": 0.9, "equivalent_mass": 1.1}
    truth, values = _truth(factors)
    assert truth.valve.open_resistance_4_Pa_s2_per_m6 == truth.valve.open_resistance_1_Pa_s2_per_m6
    recs = _records(truth, PLAN[1:], noise=False, duration_s=2.0)
    fit = GreyBoxFit(tuple(factors)).fit(recs, PAPER)
    for name, true in values.items():
        # Exact model, no noise: the simulator's precision (measured < 1e-9 relative).
        assert fit.estimates_[name] == pytest.approx(true, rel=1e-4)
    p = fit.params_
    assert p.valve.open_resistance_4_Pa_s2_per_m6 == p.valve.open_resistance_1_Pa_s2_per_m6
    ratio = p.link.inertia_kg_m2 / p.cylinder.piston_mass_kg
    assert ratio == pytest.approx(PAPER.link.inertia_kg_m2 / PAPER.cylinder.piston_mass_kg, rel=1e-12)


def test_record_initial_state_matches_steady_start():
    factors = {"extend": 1.2, "coulomb_friction": 0.9}
    truth, values = _truth(factors)
    recs = _records(truth, PLAN[1:2], noise=False, duration_s=2.0)
    fit = GreyBoxFit(tuple(factors), initial="record").fit(recs, PAPER)
    for name, true in values.items():
        # Initial rate and pressures estimated from the record, exact model, no noise
        # (measured: 1e-13 relative).
        assert fit.estimates_[name] == pytest.approx(true, rel=1e-6)
    start = steady_state(truth, 2.0).state()[:4]
    # The estimated start is the truth's holding state (measured: within 2e-5 Pa, 3e-12 m/s).
    np.testing.assert_allclose(fit.initial_states_[0], start, rtol=1e-9, atol=1e-9)


def test_experiment_input_and_multistart():
    truth, values = _truth({"viscous_friction": 1.3})
    recs = _records(truth, PLAN[1:2], noise=True, duration_s=1.0)
    exps = [Experiment.from_stand(r, outputs=("stroke_m", "pressure_1_Pa", "pressure_2_Pa")) for r in recs]
    a = GreyBoxFit(("viscous_friction",)).fit(recs, PAPER)
    b = GreyBoxFit(("viscous_friction",), n_starts=3, random_state=1).fit(exps, PAPER)
    assert len(b.start_costs_) == 3 and b.cost_ == pytest.approx(min(b.start_costs_), rel=1e-12)
    # Same data through both record types and a convex 1-D problem: the same optimum to well
    # inside one std error (1e-3 of it).
    assert abs(a.estimates_["viscous_friction"] - b.estimates_["viscous_friction"]) \
        < 1e-3 * a.std_errors_["viscous_friction"]
    assert a.n_evaluations_ > 0 and b.n_evaluations_ > a.n_evaluations_


def test_uncertainty_of_a_linear_problem_matches_the_closed_form():
    # Linear LS in theta: r = J theta - e; covariance s^2 (J^T J)^-1 (e.g. Seber & Wild,
    # Nonlinear Regression, 1989, sec. 2.1), mapped to v = v0 exp(theta) by dv = v dtheta.
    rng = np.random.default_rng(3)
    J = rng.standard_normal((200, 3))
    r = rng.standard_normal(200)
    v = np.array([2.0, -5.0, 1e-12])
    u = uncertainty(J, r, v, ("a", "b", "c"))
    s2 = r @ r / 197
    cov = s2 * np.linalg.inv(J.T @ J) * np.outer(v, v)
    np.testing.assert_allclose(u.covariance, cov, rtol=1e-10)   # two LS inversions, round-off
    np.testing.assert_allclose(u.std_errors, np.sqrt(np.diag(cov)), rtol=1e-10)
    assert u.warnings == ()


@pytest.mark.parametrize("kwargs, free, message", [
    ({}, ("open_resistance_9",), "unknown parameter 'open_resistance_9'"),
    ({}, ("extend", "open_resistance_4"), "both set"),
    ({}, ("bulk_modulus",), "does not apply to capacity_model 'constant'"),
    ({"outputs": ("force_N",)}, ("extend",), "outputs: expected distinct names"),
    ({"n_starts": 0}, ("extend",), "n_starts: expected an integer >= 1"),
    ({"bounds": {"extend": (1e13, 1e14)}}, ("extend",), "bounds['extend']: expected (low, high) around"),
    ({"weights": {"stroke_m": 1.0}}, ("extend",), "weights: expected one per output"),
])
def test_bad_settings_raise(kwargs, free, message):
    recs = _records(PAPER, TINY, noise=False, duration_s=0.1)
    with pytest.raises(IdentificationError) as err:
        GreyBoxFit(free, **kwargs).fit(recs, PAPER)
    assert message in str(err.value)


def test_bad_records_raise():
    rec = _records(PAPER, TINY, noise=False, duration_s=0.1)[0]
    fit = GreyBoxFit(("extend",))
    with pytest.raises(IdentificationError, match="non-empty list"):
        fit.fit([], PAPER)
    no_p = Experiment.from_stand(rec, outputs=("stroke_m",))
    with pytest.raises(IdentificationError, match=r"missing column\(s\) \['pressure_1_Pa'"):
        fit.fit([no_p], PAPER)
    other_rate = Experiment.from_arrays(no_p.u, no_p.y, 2e-3, input_names=("command_V",),
                                        output_names=("stroke_m",))
    with pytest.raises(IdentificationError, match="one sample rate"):
        GreyBoxFit(("extend",), outputs=("stroke_m",)).fit([no_p, other_rate], PAPER)
    with pytest.raises(IdentificationError, match="call fit first"):
        GreyBoxFit(("extend",)).summary()

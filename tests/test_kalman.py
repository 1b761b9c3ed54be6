"""State and joint state-parameter estimation on the nonlinear plant (tlw.identify.kalman).

Truth recovery: the paper's plant is simulated, measured through the
stand's chain (noise and quantisation), and filtered with the same model; the estimates are
compared to the simulated states. References: Simon, Optimal State Estimation, 2006, ch. 13-14
(EKF, UKF; parameter estimation by state augmentation, sec. 13.4); Wan & van der Merwe, "The
unscented Kalman filter for nonlinear estimation", IEEE AS-SPCC 2000 (scaled sigma points).
"""

import numpy as np
import pytest

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.kalman import EstimationResult, PlantStateEstimator
from tlw.plant import load_params
from tlw.plant.experiments import default_excitation, run_experiment
from tlw.plant.measurement import MeasurementChain, quantise_command
from tlw.plant.simulate import simulate

PARAMS = load_params()
ALL = ("stroke_m", "pressure_1_Pa", "pressure_2_Pa")
DT = 1e-3
# The filter's start: right stroke, rate off by 10 mm/s, pressures off by +1 / -0.8 MPa.
X0_ERROR = np.array([0.0, 0.01, 1.0e6, -0.8e6])


@pytest.fixture(scope="module")
def record():
    """3 s of the default APRBS from mid-stroke: the stand record and the noise-free truth."""
    return run_experiment(PARAMS, default_excitation("aprbs", 3.0, seed=1), seed=2)


@pytest.fixture(scope="module")
def load_change():
    """3 s of APRBS; the payload at D jumps 0 -> 300 kg at 1 s (two simulated segments, the
    second starting from the first's final state). Returns command, states, change index."""
    exc = default_excitation("aprbs", 3.0, seed=3)
    u = quantise_command(exc.command_V, PARAMS.stand.command_quantum_V, PARAMS.valve.command_max_V)
    n1 = 1000
    first = simulate(PARAMS, u[:n1 + 1])
    second = simulate(PARAMS.with_load(payload_kg=300.0), u[n1:], initial=first.states[-1])
    states = np.vstack([first.states[:n1], second.states])
    measured = MeasurementChain.from_stand(PARAMS.stand).measure(
        {name: states[:, i] for name, i in zip(ALL, (0, 2, 3))}, seed=4)
    return u, states, measured, n1


def _run_with_error(record, method, measured):
    data, truth = record
    est = PlantStateEstimator(PARAMS, method=method, measured=measured)
    x0 = est.initial_state(data["stroke_m"][0]) + X0_ERROR
    return est.run(data, x0=x0), truth


@pytest.mark.parametrize("method", ["ukf", "ekf"])
def test_position_only_gives_velocity_and_pressures(record, method):
    result, truth = _run_with_error(record, method, ("stroke_m",))
    data = record[0]
    err = result.states - truth.states[:, :4]
    late = slice(1000, None)                          # after 1 s
    rms_v = np.sqrt(np.mean(err[late, 1] ** 2))
    s = data["stroke_m"]
    central = np.sqrt(np.mean((np.gradient(s, DT) - truth.stroke_rate_m_per_s)[late] ** 2))
    backward = np.sqrt(np.mean((np.r_[0.0, np.diff(s)] / DT - truth.stroke_rate_m_per_s)[late] ** 2))
    # Measured: filter 7.3e-5 m/s; central difference 1.8e-4 m/s (0.25 um position noise over
    # 2 ms, non-causal), backward difference 8.7e-4 m/s (causal: adds a half-sample lag).
    assert rms_v < 0.5 * central and rms_v < 0.15 * backward
    # Pressures are not measured: they start 1 MPa off and converge through the dynamics.
    # Measured max error after 0.5 s: 64 kPa (UKF), 18 kPa (EKF); RMS after 1 s: 1.5 kPa.
    assert np.max(np.abs(err[500:, 2:4])) < 200e3
    assert np.all(np.sqrt(np.mean(err[late, 2:4] ** 2, axis=0)) < 20e3)
    assert np.max(np.abs(err[:5, 2])) > 500e3        # the start really was wrong
    # The time per step is recorded (UKF 0.3-0.46 ms, EKF 0.15-0.27 ms on a shared 2-core
    # machine), not asserted: no test judges wall-clock time.
    assert result.settings["time_per_step_s"] > 0


@pytest.mark.parametrize("method", ["ukf", "ekf"])
def test_measured_pressures_are_estimated_at_noise_level(record, method):
    result, truth = _run_with_error(record, method, ALL)
    err = result.states[200:, 2:4] - truth.states[200:, 2:4]
    sigma = PARAMS.stand.pressure_noise_Pa            # 10 kPa per transducer
    # Filtering with the model averages the noise down: measured RMS 3.2 kPa.
    assert np.all(np.sqrt(np.mean(err ** 2, axis=0)) < sigma)
    # Consistent innovations: normalised innovation squared of each channel ~ 1
    # (measured 0.82-0.91; a factor of 2 off would mean a wrong R or an overconfident P).
    nis = np.mean((result.innovations[200:] / result.innovation_std[200:]) ** 2, axis=0)
    assert np.all((nis > 0.5) & (nis < 1.5))


@pytest.mark.parametrize("method, measured, settle_s", [
    ("ukf", ALL, 0.5), ("ekf", ALL, 0.5), ("ukf", ("stroke_m",), 1.0), ("ekf", ("stroke_m",), 1.0)])
def test_payload_estimate_converges_after_load_change(load_change, method, measured, settle_s):
    u, states, meas, n1 = load_change
    est = PlantStateEstimator(PARAMS, method=method, measured=measured, estimate=("payload_kg",))
    result = est.run(u, np.column_stack([meas[m] for m in measured]))
    mass = result.state("payload_kg")
    assert result.state_names[-1] == "payload_kg"
    # Before the change the estimate sits at the true 0 kg (UKF: +6 kg from clipping the
    # sigma points at the bound 0) ...
    assert np.max(np.abs(mass[500:n1])) < 30.0
    # ... and after it within 10 % of the new 300 kg from settle_s on (measured: 0.36-0.37 s
    # with the pressures measured, 0.52-0.54 s from position alone).
    after = mass[n1 + int(settle_s / DT):]
    assert np.all(np.abs(after - 300.0) < 30.0)
    # The filter's own uncertainty covers the final error (2 sigma).
    assert abs(mass[-1] - 300.0) < 2 * result.std[-1, -1]
    # The stroke follows the truth to the encoder's quantum (0.5 um; measured 0.58 um max).
    np.testing.assert_allclose(result.states[n1 + 1000:, 0], states[n1 + 1000:, 0], atol=2e-6)


def test_coulomb_friction_is_estimated_from_position():
    truth_params = PARAMS.replace("cylinder", coulomb_friction_N=600.0)   # model says 920 N
    data, _ = run_experiment(truth_params, default_excitation("aprbs", 1.5, seed=5), seed=6)
    result = PlantStateEstimator(PARAMS, method="ekf", estimate=("coulomb_friction_N",)).run(data)
    f = result.state("coulomb_friction_N")
    assert f[0] == pytest.approx(920.0, rel=1e-12)          # starts at the nominal value
    # Measured: within 2 % of 600 N from 0.25 s on.
    assert np.all(np.abs(f[500:] - 600.0) < 30.0)


def test_step_interface_equals_run(record):
    data, _ = record
    n = 300
    u, z = data["command_V"][:n], np.column_stack([data[c] for c in ALL])[:n]
    ran = PlantStateEstimator(PARAMS, measured=ALL).run(u, z)
    est = PlantStateEstimator(PARAMS, measured=ALL)
    est.initialise(est.initial_state(z[0, 0]))
    stepped = [est.update(z[0])] + [est.step(u[k - 1], z[k]) for k in range(1, n)]
    np.testing.assert_array_equal(np.array(stepped), ran.states)   # the same calls in order
    exp = Experiment.from_stand(data, inputs=("command_V",), outputs=ALL).window(0, n)
    from_exp = PlantStateEstimator(PARAMS, measured=ALL).run(exp)
    np.testing.assert_array_equal(from_exp.states, ran.states)
    assert isinstance(ran, EstimationResult) and ran.states.shape == (n, 4)
    frame = ran.to_pandas()
    assert "pressure_1_Pa_std" in frame and "stroke_m_innovation" in frame


def test_pressures_are_kept_physical():
    p_atm = PARAMS.supply.atmospheric_pressure_Pa
    est = PlantStateEstimator(PARAMS, method="ukf", measured=ALL)
    x0 = est.initial_state(2.0)
    x0[2] = -3e6                                       # below absolute zero
    est.initialise(x0, P0=np.array([1e-10, 1e-4, 4e12, 4e12]))
    assert est.x_[2] == -p_atm
    x = est.step(0.0, [2.0, -2e6, 4e6])               # a measurement below absolute zero too
    assert x[2] >= -p_atm and np.all(np.isfinite(est.P_))


def test_settings_and_inputs_are_validated(record):
    data, _ = record
    with pytest.raises(IdentificationError, match="method: expected 'ukf' or 'ekf', got 'pf'"):
        PlantStateEstimator(PARAMS, method="pf").run(data)
    with pytest.raises(IdentificationError, match="measured: expected distinct channels"):
        PlantStateEstimator(PARAMS, measured=("force_N",)).run(data)
    with pytest.raises(IdentificationError, match="estimate: expected distinct names"):
        PlantStateEstimator(PARAMS, estimate=("mass",)).run(data)
    with pytest.raises(IdentificationError, match="call initialise"):
        PlantStateEstimator(PARAMS).step(0.0, [2.0])
    est = PlantStateEstimator(PARAMS).initialise(np.r_[2.0, 0.0, 4e6, 5e6])
    with pytest.raises(IdentificationError, match="measurement: expected 1 finite value"):
        est.update([2.0, 3.0])
    with pytest.raises(IdentificationError, match="x0: expected 4 finite values"):
        PlantStateEstimator(PARAMS).initialise([2.0, 0.0])
    with pytest.raises(IdentificationError, match="sample time"):
        PlantStateEstimator(PARAMS, sample_time_s=2e-3).run(data)
    with pytest.raises(IdentificationError, match="process_noise: unknown state"):
        PlantStateEstimator(PARAMS, process_noise={"payload_kg": 1.0}).run(data)

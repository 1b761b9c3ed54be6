"""The compiled closed loop (tlw.design.fastloop) against the Python runner.

Reference: two independent implementations of the same loop agreeing -- the runner calling
``controller.step`` in Python and the numba kernel with the law rebuilt from the controller's
arrays -- on the nonlinear plant, with the stand's noise and quantisation, sample by sample.
"""

import numpy as np
import pytest

from tlw.design.adaptive import GainScheduledController
from tlw.design.base import MEASURED, DeadZoneCompensation, DesignError
from tlw.design.catalogue import build_controller
from tlw.design.deadbeat import DampedDeadBeat
from tlw.design.fastloop import run_closed_loop_compiled, supports
from tlw.design.fuzzy import FuzzyPD
from tlw.design.mpc import MPC
from tlw.design.pid import PID
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sequence import default_sequence
from tlw.design.statefb import StateFeedback
from tlw.plant.integrate import METHODS, STATE_SCALE, step_into, _step_one, make_stepper
from tlw.plant.layout import N_STATES, pack
from tlw.plant.operating import steady_state
from tlw.plant.params import load_params
from tlw.plant.signals import prbs

# Commands: the kernels evaluate the same expressions in the same order, except that numpy's
# dot products (OpenBLAS, FMA) round differently, about 1e-16 relative; the observers' SI
# gains (pressures of 1e7 Pa) and the MPC's condensed gains amplify that to at most about
# 4e-10 V (the dead-beat's and the sequence's Kalman filters 4e-11 V), under 1e-9 V.
U_TOL_V = 1e-9
# Strokes: the same plant kernel driven by commands equal to 1e-10 V.
S_TOL_M = 1e-12

NAMES = ("pi", "pid", "statefb", "lqr", "mpc", "deadbeat", "sequence", "gainsched", "fuzzy",
         "adaptive")
SCENARIOS = {
    "step": Scenario(duration_s=1.5, step_m=0.01, step_time_s=0.1, seed=3),
    "force": Scenario(duration_s=1.5, step_m=0.0, force_step_N=2000.0, force_step_time_s=0.3,
                      seed=3),
    "saturating": Scenario(duration_s=1.5, step_m=0.2, step_time_s=0.1, seed=5, command_dac=True),
}


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def model(params):
    return design_model_from_plant(params)


@pytest.fixture(scope="module")
def controllers(model):
    return {name: build_controller(name, model) for name in NAMES}


def _assert_same(py, cc):
    assert cc.command_V.shape == py.command_V.shape
    np.testing.assert_allclose(cc.command_V, py.command_V, rtol=0, atol=U_TOL_V)
    np.testing.assert_allclose(cc.stroke_m, py.stroke_m, rtol=0, atol=S_TOL_M)
    # Measured stroke: quantised to 0.5 um from strokes equal to 1e-12 m, so identical unless
    # a stroke sits within 1e-12 m of a rounding boundary; pressures: ADC steps of equal states.
    np.testing.assert_allclose(cc.measured[:, 0], py.measured[:, 0], rtol=0, atol=S_TOL_M)
    np.testing.assert_allclose(cc.measured[:, 1:], py.measured[:, 1:], rtol=1e-12, atol=1e-3)
    np.testing.assert_array_equal(cc.saturated, py.saturated)
    np.testing.assert_array_equal(cc.reference_m, py.reference_m)
    np.testing.assert_array_equal(cc.time_s, py.time_s)
    assert set(cc.settings) - {"path"} == set(py.settings) - {"path"}
    assert cc.settings["path"] == "compiled"
    for key in ("stopped", "plant_failure", "command_limit_V", "stroke_range_m",
                "initial_stroke_m"):
        assert cc.settings[key] == py.settings[key], key


@pytest.mark.parametrize("case", list(SCENARIOS))
@pytest.mark.parametrize("name", NAMES)
def test_catalogue_controllers_match_the_python_runner(params, controllers, name, case):
    ctl = controllers[name]
    assert supports(ctl)
    scenario = SCENARIOS[case]
    py = run_closed_loop(ctl, params, scenario, path="python")
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    if case == "saturating" and name in ("statefb", "lqr", "deadbeat"):
        assert py.saturated.sum() > 50          # the limit and the anti-windup are exercised
    if name == "sequence":
        phases = {p for _, p in ctl.phase_log_}
        # the 0.2 m step passes through all three phases; 10 mm and the force stay in "fine"
        assert phases == ({"traverse", "brake", "fine"} if case == "saturating" else {"fine"})
    if case == "force":
        assert np.ptp(py.stroke_m) > 1e-5       # the force step moves the axis


@pytest.mark.parametrize("anti_windup", ["back-calculation", "clamping", None])
def test_pid_options_under_saturation(params, model, anti_windup):
    # A high-gain PID (kp 60 V/m: 14 V at the 0.3 m step with b = 0.8) with set-point weights,
    # dead-zone compensation and a feed-forward: about 100 samples at the limit.
    ctl = PID(60.0, 30.0, 0.6, sample_time_s=model.sample_time_s, setpoint_weight_b=0.8,
              setpoint_weight_c=0.5, anti_windup=anti_windup, feedforward=0.05,
              dead_zone=DeadZoneCompensation(model.dead_zone_V))
    scenario = Scenario(duration_s=1.0, step_m=0.3, step_time_s=0.05, seed=11)
    py = run_closed_loop(ctl, params, scenario, path="python")
    state_py = (ctl._i, ctl._d, ctl._yd_old)
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    assert py.saturated.sum() > 50
    # The controller ends in the state the Python loop leaves it in.
    np.testing.assert_allclose((ctl._i, ctl._d, ctl._yd_old), state_py, rtol=0, atol=1e-12)


def test_bumpless_start_without_reset(params, model):
    # reset=False keeps a pending bumpless command: the first command is 1.5 V on both paths.
    ctl = PID(5.0, 3.0, sample_time_s=model.sample_time_s, anti_windup="clamping")
    scenario = Scenario(duration_s=0.5, step_m=0.01, seed=2)
    ctl.reset(command_V=1.5)
    py = run_closed_loop(ctl, params, scenario, reset=False, path="python")
    ctl.reset(command_V=1.5)
    cc = run_closed_loop_compiled(ctl, params, scenario, reset=False)
    _assert_same(py, cc)
    assert py.command_V[0] == pytest.approx(1.5, abs=1e-12)     # bumpless: exactly the command


@pytest.mark.parametrize("kwargs", [dict(method="place", reference="direct"),
                                    dict(method="lqr", measured=("stroke_m", "pressure_1_Pa",
                                                                 "pressure_2_Pa"))])
def test_state_feedback_variants(params, model, kwargs):
    ctl = StateFeedback(model, **kwargs)
    scenario = Scenario(duration_s=1.0, step_m=0.05, seed=7)
    py = run_closed_loop(ctl, params, scenario, path="python")
    x_py, xi_py = ctl.x_hat_.copy(), ctl._xi
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    # The observer's estimate is in SI deviations (pressures ~1e6 Pa): relative tolerance.
    np.testing.assert_allclose(ctl.x_hat_, x_py, rtol=1e-9, atol=1e-12)
    assert ctl._xi == pytest.approx(xi_py, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("kwargs", [dict(move_limits=None),
                                    dict(move_limits=None, rate_limit_V_per_sample=0.5,
                                         offset_free="integral"),
                                    dict(move_limits=None, solver_settings={"max_iter": 3})])
def test_mpc_with_active_constraints(params, model, kwargs):
    # Without the move profile a 0.2 m step drives the input limit (and the rate limit): the
    # QP is solved on about 100 samples; with 3 iterations allowed it fails and falls back
    # (shifted plan, then the clipped LQ input).
    ctl = MPC(model, horizon=20, **kwargs)
    scenario = Scenario(duration_s=1.0, step_m=0.2, seed=5)
    py = run_closed_loop(ctl, params, scenario, path="python")
    log_py, fallbacks_py, est_py = list(ctl.status_log_), ctl.fallbacks_, dict(ctl.estimate_)
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    assert ctl.status_log_ == log_py and ctl.fallbacks_ == fallbacks_py
    counts = {s: log_py.count(s) for s in set(log_py)}
    if "solver_settings" in kwargs:
        assert fallbacks_py > 50 and any("shifted plan" in s for s in counts)
    else:
        assert counts.get("solved", 0) > 50
    for key, value in est_py.items():          # the last sample's estimate, SI deviations
        np.testing.assert_allclose(ctl.estimate_[key], value, rtol=1e-9, atol=1e-12, err_msg=key)


def test_explicit_reference(params, controllers):
    # A 1 Hz, 5 mm sine about mid-stroke as an explicit reference (read-only array).
    t = np.arange(800) * 1e-3
    scenario = Scenario(duration_s=0.8, reference_m=2.0 + 0.005 * np.sin(2 * np.pi * t), seed=9)
    ctl = controllers["pid"]
    _assert_same(run_closed_loop(ctl, params, scenario, path="python"),
                 run_closed_loop_compiled(ctl, params, scenario))


def test_until_settled_stops_where_the_runner_stops(params, model):
    # A high-gain PID from 0.1 m below the end stop: the overshoot reaches the stop, and the
    # stopping rule (checked every 0.25 s after duration_s) ends the run at its second check.
    ctl = PID(60.0, 30.0, 0.6, sample_time_s=model.sample_time_s,
              dead_zone=DeadZoneCompensation(model.dead_zone_V))
    scenario = Scenario(duration_s=0.3, step_m=0.095, initial_stroke_m=2.5, seed=3,
                        until_settled=True, max_duration_s=6.0)
    py = run_closed_loop(ctl, params, scenario, path="python")
    cc = run_closed_loop_compiled(ctl, params, scenario)
    assert py.settings["stopped"] == "end stop"
    assert py.time_s[-1] < 1.0                  # stopped by the rule, not by the length
    _assert_same(py, cc)


def test_unsupported_controllers_raise(params, model):
    ukf = StateFeedback(model, observer="ukf")
    assert not supports(ukf)
    with pytest.raises(DesignError, match="observer='ukf'"):
        run_closed_loop_compiled(ukf, params, Scenario(duration_s=0.1))
    scheduled = GainScheduledController(params, masses_kg=(0.0, 400.0),
                                        schedule=lambda measurement, last_V: 100.0)
    assert not supports(scheduled)
    with pytest.raises(DesignError, match="with a schedule"):
        run_closed_loop_compiled(scheduled, params, Scenario(duration_s=0.1))
    # a fine phase whose operating point needs the state estimator (stroke only, none given)
    assert not supports(default_sequence(model, fine=StateFeedback(model)))

    class Louder(DampedDeadBeat):               # a user's subclass runs through Python
        pass

    assert not supports(Louder(model))

    class Doubled(PID):                         # a subclass may change the law
        def _step(self, reference_m, measurement):
            return 2.0 * super()._step(reference_m, measurement)

    assert not supports(Doubled(1.0, sample_time_s=1e-3))
    osqp_mpc = MPC(model, solver="osqp-direct")
    assert not supports(osqp_mpc)
    with pytest.raises(DesignError, match="solver='osqp-direct'"):
        run_closed_loop_compiled(osqp_mpc, params, Scenario(duration_s=0.1))
    assert not supports(object())


def _compare_state(ctl, names, before):
    for key, value in zip(names, before):
        got = getattr(ctl, key)
        if value is None or isinstance(value, (str, list, tuple)):
            assert got == value, key
        else:                                   # SI deviations, pressures ~1e6 Pa: relative
            np.testing.assert_allclose(got, value, rtol=1e-9, atol=1e-12, err_msg=key)


def _state(ctl, names):
    return [v.copy() if isinstance(v, np.ndarray) else (list(v) if isinstance(v, list) else v)
            for v in (getattr(ctl, k) for k in names)]


@pytest.mark.parametrize("measured", [MEASURED, MEASURED[:1]])
def test_damped_deadbeat_and_its_stroke_only_form(params, model, measured):
    # The stroke-only Kalman filter is the form identified models (no pressures) get.
    ctl = DampedDeadBeat(model, measured=measured)
    scenario = Scenario(duration_s=1.0, step_m=0.01, step_time_s=0.1, seed=4,
                        force_step_N=1500.0, force_step_time_s=0.6)
    keys = ("_op", "_g", "_xs", "_xi")
    py = run_closed_loop(ctl, params, scenario, path="python")
    before = _state(ctl, keys) + [ctl.kalman.x_.copy(), ctl.kalman._prior.copy()]
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    _compare_state(ctl, keys, before[:4])
    np.testing.assert_allclose(ctl.kalman.x_, before[4], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ctl.kalman._prior, before[5], rtol=1e-9, atol=1e-12)


def test_sequence_rebuilds_its_phase_log_and_state(params, model):
    # A 0.3 m retraction: traverse, brake, fine; the phase log, the speed estimate and the
    # fine controller's state end as the Python loop leaves them.
    ctl = build_controller("sequence", model)
    scenario = Scenario(duration_s=1.5, step_m=-0.3, step_time_s=0.1, seed=6)
    keys = ("phase_", "phase_log_", "_k", "_y_old", "_v", "_f1", "_f2", "_force_hp",
            "_direction", "_r_seq")
    fine_keys = ("_op", "_xi", "_xm", "_u_applied", "x_hat_")
    py = run_closed_loop(ctl, params, scenario, path="python")
    before, fine_before = _state(ctl, keys), _state(ctl.fine, fine_keys)
    transitions = ctl.describe()["phase_transitions"]
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    assert [p for _, p in before[1]] == ["fine", "traverse", "brake", "fine"]
    _compare_state(ctl, keys, before)
    _compare_state(ctl.fine, fine_keys, fine_before)
    assert ctl.describe()["phase_transitions"] == transitions
    np.testing.assert_array_equal(ctl.phases(cc.time_s.size), ctl.phases(py.time_s.size))


def test_gain_scheduled_at_a_heavy_payload(params, model):
    # The payload set before the run (held: no schedule) picks the interpolated gains.
    ctl = GainScheduledController(params, masses_kg=(0.0, 200.0, 400.0), payload_kg=300.0)
    scenario = Scenario(duration_s=1.0, step_m=0.05, step_time_s=0.1, seed=8)
    py = run_closed_loop(ctl, params, scenario, path="python")
    state_py = (ctl._integral_V, ctl._last)
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    assert (ctl._integral_V, ctl._last) == pytest.approx(state_py, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("kwargs", [dict(membership="gaussian", inference="sugeno", n_sets=7),
                                    dict(integral=True, integral_gain_V_per_m_s=20.0)])
def test_fuzzy_variants(params, model, kwargs):
    # A 12 V output scale (100 V/m at the origin) on a 0.2 m step: about 120 samples at the
    # limit, so the conditional integration's saturated branch runs too.
    ctl = FuzzyPD.from_pd_gains(100.0, 2.0, output_scale_V=12.0,
                                sample_time_s=model.sample_time_s,
                                dead_zone_V=model.dead_zone_V, **kwargs)
    scenario = Scenario(duration_s=1.0, step_m=0.2, step_time_s=0.1, seed=9)
    py = run_closed_loop(ctl, params, scenario, path="python")
    state_py = (ctl._y_prev, ctl._rate, ctl._integral_V)
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    assert py.saturated.sum() > 50
    assert (ctl._y_prev, ctl._rate, ctl._integral_V) == pytest.approx(state_py, rel=1e-12,
                                                                       abs=1e-15)


def test_allocation_free_plant_step_is_bit_identical(params):
    # The whole plant trajectory under a +-2 V PRBS (2 s, 1 kHz, 5 ms clocks) through
    # _step_one and through step_into (the kernel of make_stepper and of the compiled loop):
    # the same operations in the same order, so exactly the same bits, also with dp45.
    u = np.asarray(prbs(2.0, 1000.0, 2.0, clock_period_s=5e-3, seed=1).command_V)
    pv = pack(params)
    y0 = np.array(steady_state(params, 2.0, 0.0).state(), float)
    for method in ("bs23", "dp45"):
        a, b, e, expo, _ = METHODS[method]
        out, cmd = np.empty((2, N_STATES)), np.empty(2)
        out2, k, tmp = np.empty((2, N_STATES)), np.empty((b.size, N_STATES)), np.empty(N_STATES)
        stepper = make_stepper(method)
        y_old, y_new, y_st = y0.copy(), y0.copy(), y0.copy()
        old, new, via = [y0], [y0], [y0]
        for uk in u[:-1]:
            assert _step_one(y_old, uk, 1e-3, pv, 1e-7, a, b, e, expo, STATE_SCALE, out, cmd) == 0
            y_old = out[1].copy()
            assert step_into(y_new, uk, 1e-3, pv, 1e-7, a, b, e, expo, STATE_SCALE, out2, k,
                              tmp) == 0
            np.testing.assert_array_equal(out2[0], y_new)     # out[0]: the start, as before
            y_new = out2[1].copy()
            y_st, status = stepper(y_st, uk, 1e-3, pv, 1e-7)
            assert status == 0
            old.append(y_old)
            new.append(y_new)
            via.append(y_st)
        old, new, via = np.array(old), np.array(new), np.array(via)
        assert np.ptp(old[:, 0]) > 1e-3             # the PRBS moves the piston
        np.testing.assert_array_equal(new, old)
        np.testing.assert_array_equal(via, old)


def test_self_tuning_law_runs_in_python_between_held_samples(params, model):
    # The self-tuner's law (RLS update and RST redesign) runs in Python every 20th sample,
    # the held command in the kernel in between: the same run, and the estimator ends where
    # the Python loop leaves it. 3 s of a 0.2 m step: the estimate adapts (leaves the fallback).
    ctl = build_controller("adaptive", model)
    scenario = Scenario(duration_s=3.0, step_m=0.2, step_time_s=0.1, seed=5)
    py = run_closed_loop(ctl, params, scenario, path="python")
    state_py = (ctl._k, ctl.using_fallback, ctl.n_rejected, ctl.rls.n_updates,
                ctl.rls.theta.copy(), ctl._u.copy(), ctl._held)
    cc = run_closed_loop_compiled(ctl, params, scenario)
    _assert_same(py, cc)
    assert not state_py[1] and state_py[3] > 10
    assert (ctl._k, ctl.using_fallback, ctl.n_rejected, ctl.rls.n_updates) == state_py[:4]
    np.testing.assert_array_equal(ctl.rls.theta, state_py[4])     # the same Python calls
    np.testing.assert_array_equal(ctl._u, state_py[5])
    assert ctl._held == state_py[6]

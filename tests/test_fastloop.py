"""The compiled closed loop (tlw.design.fastloop) against the Python runner.

Reference: two independent implementations of the same loop agreeing -- the runner calling
``controller.step`` in Python and the numba kernel with the law rebuilt from the controller's
arrays -- on the nonlinear plant, with the stand's noise and quantisation, sample by sample.
"""

import numpy as np
import pytest

from tlw.design.base import DeadZoneCompensation, DesignError
from tlw.design.catalogue import build_controller
from tlw.design.fastloop import run_closed_loop_compiled, supports
from tlw.design.mpc import MPC
from tlw.design.pid import PID
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.statefb import StateFeedback
from tlw.plant.params import load_params

# Commands: the kernels evaluate the same expressions in the same order, except that numpy's
# dot products (OpenBLAS, FMA) round differently, about 1e-16 relative; the observers' SI
# gains (pressures of 1e7 Pa) and the MPC's condensed gains amplify that to at most about
# 4e-10 V, under 1e-9 V.
U_TOL_V = 1e-9
# Strokes: the same plant kernel driven by commands equal to 1e-10 V.
S_TOL_M = 1e-12

NAMES = ("pi", "pid", "statefb", "lqr", "mpc")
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
    if case == "saturating" and name in ("statefb", "lqr"):
        assert py.saturated.sum() > 50          # the limit and the anti-windup are exercised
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
    fuzzy = build_controller("fuzzy", model)
    assert not supports(fuzzy)
    with pytest.raises(DesignError, match="compiled law"):
        run_closed_loop_compiled(fuzzy, params, Scenario(duration_s=0.1))

    class Doubled(PID):                         # a subclass may change the law
        def _step(self, reference_m, measurement):
            return 2.0 * super()._step(reference_m, measurement)

    assert not supports(Doubled(1.0, sample_time_s=1e-3))
    osqp_mpc = MPC(model, solver="osqp-direct")
    assert not supports(osqp_mpc)
    with pytest.raises(DesignError, match="solver='osqp-direct'"):
        run_closed_loop_compiled(osqp_mpc, params, Scenario(duration_s=0.1))
    assert not supports(object())

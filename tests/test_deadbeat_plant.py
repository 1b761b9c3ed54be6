"""The default dead-beat design (finite settling around a damped loop) on the nonlinear plant.

The acceptance of ``tlw design --controller deadbeat``: a 10 mm step from mid-stroke on the
nominal nonlinear plant with the stand's noise and quantisation settles with at most 5 %
overshoot of the reference, without a limit cycle and without the command flipping between its
limits, and the same controller stays stable with at most 25 % overshoot over the load-mass
sweep 0.5x ... 2x. On the linear design model the stroke reaches the reference after the stated
number of dead-beat periods (finite settling, Astrom & Wittenmark, Computer-Controlled Systems,
3rd ed. 1997, ch. 5), and the controller's linear law reproduces its step() exactly.
"""

import json

import control
import numpy as np
import pytest

from tlw.design.base import MEASURED
from tlw.design.deadbeat import (DampedDeadBeat, check_command, choose_settling_period,
                                 default_deadbeat, pressure_usage)
from tlw.design.metrics import loop_margins
from tlw.design.plant_model import DesignModel, design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sweeps import load_mass_variants
from tlw.design.verdict import judge
from tlw.plant import load_params

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)          # the paper's plant, 1 ms
STEP_M = 0.01
#: The stand's scenario: 10 mm at 0.2 s from mid-stroke, noise and quantisation, 4 s (the
#: damping loop's friction transient is over by about 2.5 s, so the last second is the tail).
SCENARIO = Scenario(duration_s=4.0, step_m=STEP_M, step_time_s=0.2, noise=True, quantise=True, seed=0)


@pytest.fixture(scope="module")
def controller():
    return default_deadbeat(DM, STEP_M)


def _figures(res):
    """Overshoot of the reference [%], tail peak-to-peak of the true stroke over the last 1 s
    [m], fraction of samples at the command limit, and the verdict."""
    t, y, r = res.time_s, res.stroke_m, res.reference_m
    after = t >= SCENARIO.step_time_s
    overshoot = 100.0 * max(0.0, float(np.max(y[after] - r[-1]))) / STEP_M
    tail = y[t >= t[-1] - 1.0]
    return overshoot, float(np.ptp(tail)), float(np.mean(res.saturated)), judge(res)


def test_default_is_the_damped_design_sized_by_the_pressures(controller):
    d = json.loads(json.dumps(controller.describe()))
    assert d["measured"] == list(MEASURED) and "pressures" in d["structure"]
    ts = controller.control_sample_time_s
    assert d["hold_samples"] * 1e-3 == pytest.approx(ts) and d["settling_samples"] == 3
    # The period is the shortest whose move keeps the chamber pressures within 2/3 of their room
    # to supply and tank; the voltage limit alone would allow a shorter one.
    assert pressure_usage(DM, STEP_M, ts) <= 2.0 / 3.0 < pressure_usage(DM, STEP_M, ts - 1e-3)
    assert check_command(DM, "ripple_free", STEP_M, ts - 1e-3) < 0.8 * (10.0 - 0.3)
    assert choose_settling_period(DM, STEP_M, command_limit_V=9.7) == pytest.approx(ts)


def test_nominal_step_settles_without_limit_cycle_or_chatter(controller):
    res = run_closed_loop(controller, PARAMS, SCENARIO)
    overshoot, tail_pp, saturated, v = _figures(res)
    assert v.status == "settled" and v.passed, v.failures
    assert overshoot <= 5.0                    # measured 0.6 %
    assert tail_pp <= 10e-6                    # no limit cycle: measured 0.6 um (encoder 0.5 um)
    assert saturated == 0.0                    # the move never reaches the +-10 V limit
    # No flipping between the limits: no command increment above 2 V reverses (the verdict's
    # chatter); the dither across the dead-zone compensation at rest is 0.6 V steps.
    assert v.chatter_per_s < 1.0
    assert np.max(np.abs(np.diff(res.command_V))) < 5.0
    assert v.settling_time_s < 0.3             # measured 0.11 s: 3 periods of 44 ms
    assert abs(v.offset_m) < 2e-6              # within 4 encoder counts


def test_load_mass_sweep_stays_stable_within_a_quarter_of_the_step(controller):
    worst = 0.0
    for factor, params in load_mass_variants(PARAMS, np.linspace(0.5, 2.0, 7)):
        res = run_closed_loop(controller, params, SCENARIO)
        overshoot, tail_pp, _, v = _figures(res)
        assert v.status == "settled", f"mass factor {factor}: {v.failures}"
        assert tail_pp <= 10e-6, f"mass factor {factor}: tail {tail_pp:.3g} m"
        worst = max(worst, overshoot)
    assert worst <= 25.0                       # measured 12 % at 2x (the heaviest load)


def test_finite_settling_exactly_on_the_linear_model():
    # The linear design model (states: stroke, rate, p1, p2 deviations; its dead zone
    # compensated, so no compensation in the controller) with its own pressures as the
    # measurements; the step at sample 10.
    ctrl = DampedDeadBeat(DM, dead_zone=False)
    a, b = (np.asarray(m, float) for m in (DM.sys_d.A, DM.sys_d.B))
    op = np.array([2.0, 3.6e6, 5.7e6])
    h, n = ctrl.hold_samples, ctrl.settling_samples
    k0, total = 10, 10 + (n + 6) * h
    x, y, u = np.zeros(4), np.empty(total), np.empty(total)
    for k in range(total):
        y[k] = x[0]
        u[k] = ctrl.step(op[0] + (STEP_M if k >= k0 else 0.0), op + x[[0, 2, 3]])
        x = a @ x + b[:, 0] * u[k]
    settled = k0 + n * h
    # The stroke is at the reference n periods after the step and stays, up to 1e-5 of the
    # step: the reference filter cancels the slow pressure-sum pair at 1 ms, the staircase was
    # designed on the dead-beat period's model without it (their mismatch, measured 8e-6).
    np.testing.assert_allclose(y[settled:], STEP_M, rtol=1e-5)
    assert abs(y[settled - h] - STEP_M) > 0.05 * STEP_M          # not one period before
    # Ripple-free: the command is constant once the stroke is there (the slow pair's tail, 1e-5 V).
    np.testing.assert_allclose(u[settled:], u[settled], atol=1e-4)


def test_measurement_law_reproduces_step():
    op = np.array([2.0, 3.6e6, 5.7e6])
    ctrl = DampedDeadBeat(DM, operating_point=op, dead_zone=False)
    law = ctrl.measurement_law()
    assert law.dt == ctrl.sample_time_s and list(law.input_labels) == ["reference_m", *MEASURED]
    rng = np.random.default_rng(7)
    n = 3 * ctrl.settling_samples * ctrl.hold_samples       # covers the whole reference filter
    dev = np.c_[rng.normal(0, 1e-4, n), rng.normal(0, 1e-5, n), rng.normal(0, 2e4, n),
                rng.normal(0, 2e4, n)]
    u = np.array([ctrl.step(op[0] + d[0], op + d[1:]) for d in dev])
    assert np.abs(u).max() < 0.5 * ctrl.command_limit_V      # nothing saturates
    out = control.forced_response(law, U=dev.T).outputs
    np.testing.assert_allclose(u, np.ravel(out), rtol=0, atol=1e-9)   # same arithmetic, reordered
    # No state of the law grows: the reference path has no pole outside the unit circle (the
    # model's integrator, 1 + 4e-8, is cancelled), the integral's pole is at 1 (round-off 1e-12).
    assert np.abs(np.linalg.eigvals(np.asarray(law.A))).max() <= 1.0 + 1e-12


def test_loop_transfer_has_margins_for_the_directional_flow_gain(controller):
    """The loop broken at the plant input, on the linearisation with pressure outputs: room
    for the +25 % extending flow gain and the halved retracting one, phase margin above 40 deg."""
    m = loop_margins(controller.loop_transfer())
    assert m.closed_loop_stable
    up = [g for g in m.gain_margins if g > 1.0]
    down = [g for g in m.gain_margins if 1e-2 < g < 1.0]
    assert min(up) > 2.0                                     # measured 6.8
    assert max(down) < 0.5                                   # measured 0.19
    assert m.phase_margin_deg > 40.0                         # measured 57 deg


def test_identified_stroke_model_falls_back_to_observer_damping():
    # A command -> stroke model with states of unknown meaning (as from a model file).
    dm = DesignModel(DM.sys_c, DM.sys_d, DM.sample_time_s, PARAMS, DM.operating_stroke_m,
                     "model file identified.json")
    ctrl = DampedDeadBeat(dm)
    d = ctrl.describe()
    assert d["measured"] == ["stroke_m"] and "stroke only" in d["structure"]
    law = ctrl.measurement_law()
    assert np.all(np.asarray(law.D)[0, 2:] == 0.0) and np.all(np.asarray(law.B)[:, 2:] == 0.0)
    res = run_closed_loop(ctrl, PARAMS, SCENARIO)
    overshoot, tail_pp, _, v = _figures(res)
    assert v.status == "settled" and overshoot <= 5.0 and tail_pp <= 10e-6, v.failures

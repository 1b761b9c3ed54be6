"""Verdicts on closed-loop runs (tlw.design.verdict): closed-form trajectories whose verdict is
known, then the runner's stopping rule and real runs on the nonlinear plant."""

import math

import numpy as np
import pytest

from tlw.design.base import DesignError
from tlw.design.catalogue import build_controller
from tlw.design.closed_loop import SETTLE_RULE, stop_reason, sustained_oscillation
from tlw.design.pid import PI
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.verdict import VerdictSettings, judge, judge_arrays
from tlw.plant.params import load_params

DT = 1e-3
T_STEP = 0.2
STEP = 0.01
S0 = 2.0
LIMIT = 10.0
RANGE = (1.4, 2.6)


def _record(y_after, t_end=6.0):
    """t, r, y for a step of STEP at T_STEP from S0, y_after(tau) the response after it."""
    t = np.arange(0.0, t_end, DT)
    tau = t - T_STEP
    r = np.where(t >= T_STEP - 1e-12, S0 + STEP, S0)
    y = np.where(tau >= 0, S0 + y_after(np.maximum(tau, 0.0)), S0)
    return t, r, y


def _judge(t, r, y, u=None, **kw):
    u = np.zeros_like(t) if u is None else u
    return judge_arrays(t, r, y, u, step_time_s=T_STEP, command_limit_V=LIMIT,
                        stroke_range_m=RANGE, **kw)


def test_first_order_settles_with_closed_form_figures():
    tau = 0.1
    t, r, y = _record(lambda x: STEP * (1 - np.exp(-x / tau)))
    v = _judge(t, r, y)
    assert v.status == "settled" and v.passed and v.failures == ()
    # Against the reference: rise 10-90 % = tau ln 9, settling (2 %) = tau ln 50; linear
    # interpolation between 1 ms samples errs by < 1e-5 s here.
    assert v.rise_time_s == pytest.approx(tau * math.log(9), abs=1e-5)
    assert v.settling_time_s == pytest.approx(tau * math.log(50), abs=1e-5)
    assert v.overshoot_percent == 0.0
    # exp(-58) of the step: the offset is zero and below the encoder's resolution.
    assert abs(v.offset_m) < 1e-15 and v.offset_below_resolution


def test_overshoot_is_against_the_reference_not_the_output():
    # A response that overshoots the target by 30 % and then settles 20 % SHORT of it: against
    # its own final value it "overshoots" 62.5 %; against the target 30 % and it never settles.
    def resp(x):        # a ramp to 1.3 steps, held to 0.5 s, then 0.8 steps
        return STEP * np.where(x < 0.5, 1.3 * np.minimum(x / 0.25, 1.0), 0.8)
    t, r, y = _record(resp)
    v = _judge(t, r, y)
    assert v.overshoot_percent == pytest.approx(30.0, abs=1e-9)
    assert v.status == "not_settled" and not v.passed
    assert v.settling_time_s is None and v.offset_m is None
    assert any(f.startswith("not settled") for f in v.failures)


def test_steady_offset_is_measured_and_not_settled_beyond_the_band():
    # Settles 100 um short of a 10 mm target: inside the 2 % band (200 um), offset 100 um.
    t, r, y = _record(lambda x: (STEP - 100e-6) * (1 - np.exp(-x / 0.05)))
    v = _judge(t, r, y)
    assert v.status == "settled"
    assert v.offset_m == pytest.approx(100e-6, rel=1e-9)
    assert not v.offset_below_resolution


@pytest.mark.parametrize("amp_m, freq_Hz", [(20e-6, 11.0), (235e-6, 3.5)])
def test_limit_cycle_amplitude_and_frequency(amp_m, freq_Hz):
    t, r, y = _record(lambda x: STEP + amp_m * np.sin(2 * math.pi * freq_Hz * x))
    v = _judge(t, r, y)
    assert v.status == "limit_cycle" and not v.passed
    # Sampled sine: the peak-to-peak of 1 ms samples misses the true 2A by < (pi f dt)^2 A.
    assert v.tail_peak_to_peak_m == pytest.approx(2 * amp_m, rel=(math.pi * freq_Hz * DT) ** 2 + 1e-9)
    # Mean crossings over a 1 s tail: the count is exact to one crossing (1 / (2 s) = 0.5 Hz).
    assert abs(v.tail_frequency_Hz - freq_Hz) <= 0.5 + 1e-9
    assert v.settling_time_s is None and v.offset_m is None


def test_small_ripple_below_the_threshold_is_settled():
    t, r, y = _record(lambda x: STEP * (1 - np.exp(-x / 0.05)) + 2e-6 * np.sin(2 * math.pi * 11 * x))
    v = _judge(t, r, y)
    assert v.status == "settled" and v.tail_peak_to_peak_m < 10e-6


def test_end_stop_and_divergence():
    t, r, y = _record(lambda x: np.minimum(0.2 * x, RANGE[1] - S0))       # runs to the stop
    v = _judge(t, r, y)
    assert v.status == "diverged" or v.status == "end_stop"
    assert v.end_stop_contact and any(f.startswith("end stop") for f in v.failures)
    t, r, y = _record(lambda x: STEP * np.exp(x) * np.sin(20 * x))        # growing oscillation
    y = np.clip(y, 1.5, 2.5)                                              # inside the range
    v = _judge(t, r, y)
    assert v.status == "diverged" and not v.end_stop_contact
    y[-5] = np.nan
    assert _judge(t, r, y).status == "diverged"


def test_command_chatter_between_the_limits_fails_but_dither_does_not():
    t, r, y = _record(lambda x: STEP * (1 - np.exp(-x / 0.05)))
    bang = np.where(np.arange(t.size) % 2 == 0, LIMIT, -LIMIT)
    v = _judge(t, r, y, bang)
    assert v.tail_chatter_per_s == pytest.approx(1000.0, rel=2e-3)      # every sample
    assert v.saturated_fraction == pytest.approx(1.0)
    assert not v.passed and any(f.startswith("command chatter") for f in v.failures)
    dither = 0.01 * np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)     # 20 mV: not chatter
    v = _judge(t, r, y, dither)
    assert v.passed and v.tail_chatter_per_s == 0.0


def test_bad_input_is_refused_in_one_line():
    t, r, y = _record(lambda x: STEP + 0 * x)
    with pytest.raises(DesignError, match="one length"):
        judge_arrays(t, r[:-1], y, y, step_time_s=T_STEP, command_limit_V=LIMIT)
    with pytest.raises(DesignError, match="step_time_s"):
        judge_arrays(t, r, y, y, step_time_s=100.0, command_limit_V=LIMIT)
    with pytest.raises(DesignError, match="VerdictSettings.hold_s"):
        VerdictSettings(hold_s=-1.0)


# --- on the plant ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plant():
    params = load_params()
    return params, design_model_from_plant(params)


def test_run_until_settled_stops_at_rest_and_matches_the_full_run(plant):
    params, dm = plant
    lqr = build_controller("lqr", dm)
    short = run_closed_loop(lqr, params, Scenario(duration_s=1.0, step_m=STEP, step_time_s=T_STEP,
                                                  until_settled=True, max_duration_s=20.0))
    assert short.settings["stopped"] == "settled"
    n = short.time_s.size
    assert n < 20000
    full = run_closed_loop(lqr, params, Scenario(duration_s=n * DT, step_m=STEP,
                                                 step_time_s=T_STEP))
    # Same noise streams and the same law: the early stop is only a shorter record.
    np.testing.assert_array_equal(short.command_V, full.command_V[:n])
    v = judge(short)
    assert v.status == "settled"
    # The stopping rule is stricter than the verdict's band: at rest within 1 um.
    assert abs(v.offset_m) < 1e-6


def test_an_aggressive_pi_is_judged_a_limit_cycle_or_divergence_on_the_plant(plant):
    params, dm = plant
    pi = PI(400.0, 0.0, sample_time_s=dm.sample_time_s, command_limit_V=10.0)
    res = run_closed_loop(pi, params, Scenario(duration_s=2.0, step_m=STEP, step_time_s=T_STEP,
                                               until_settled=True, max_duration_s=4.0))
    v = judge(res)
    assert not v.passed and v.status in ("limit_cycle", "diverged", "end_stop")


# --- the runner's early stops ----------------------------------------------------------------

def test_sustained_oscillation_is_told_from_decaying_ringing():
    t = np.arange(0.0, 8.0, DT)
    cycle = S0 + 20e-6 * np.sin(2 * math.pi * 3.0 * t)
    ringing = S0 + 60e-6 * np.exp(-t / 3.0) * np.sin(2 * math.pi * 3.0 * t)
    assert sustained_oscillation(cycle, 10e-6, 0.9)
    # The second half swings exp(-4/3) = 0.26 of the first: it is going to rest.
    assert not sustained_oscillation(ringing, 10e-6, 0.9)
    assert not sustained_oscillation(S0 + 4e-6 * np.sin(2 * math.pi * 3.0 * t), 10e-6, 0.9)


def test_stop_reasons_on_known_records():
    n_hold = 1000                                   # 1 s at 1 kHz
    rule = SETTLE_RULE
    t = np.arange(0.0, 20.0, DT)
    target, step = S0 + STEP, STEP
    k = t.size - 1
    stuck = np.full(t.size, S0 + 0.5 * STEP)        # at rest half way: 5 mm outside the band
    assert stop_reason(stuck, k, target, step, rule, RANGE, n_hold) == "stuck"
    cycle = target + 30e-6 * np.sin(2 * math.pi * 2.0 * t)
    assert stop_reason(cycle, k, target, step, rule, RANGE, n_hold) == "limit cycle"
    rest = np.full(t.size, target - 0.3e-6)
    assert stop_reason(rest, k, target, step, rule, RANGE, n_hold) == "settled"
    creep = target - 50e-6 * np.exp(-t / 5.0)       # still drifting 0.5 um per half second
    assert stop_reason(creep, 8000, target, step, rule, RANGE, n_hold) is None
    assert stop_reason(np.full(t.size, RANGE[1]), k, target, step, rule, RANGE, n_hold) == "end stop"

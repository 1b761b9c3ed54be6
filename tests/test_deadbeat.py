"""Dead-beat control (tlw.design.deadbeat).

References: Astrom & Wittenmark, Computer-Controlled Systems, 3rd ed. 1997, sec. 2.6 (the
sampling zeros of a plant of relative degree 3 tend to -2 +- sqrt(3) as the sample time
shrinks; Astrom, Hagander & Sternby, Automatica 20, 1984), ch. 5 (polynomial design through
the Diophantine equation, dead-beat, cancellation of zeros) and ch. 4 (state dead-beat);
Kuo, Digital Control Systems, 2nd ed. 1992 (minimal-prototype design and its inter-sample
ripple, ripple-free dead-beat).
"""

import json
import math

import control
import numpy as np
import pytest

from tlw.design.base import DesignError
from tlw.design.deadbeat import (VARIANTS, DeadBeat, check_command, choose_sample_time,
                                 plant_polynomials, solve_diophantine)
from tlw.design.plant_model import DesignModel, design_model_from_plant
from tlw.plant import load_params

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)          # the paper's plant, 1 ms
MS = 1e-3


def _model(sys_c, ts):
    """A DesignModel of a given continuous plant (no nearly cancelled pairs)."""
    sys_c = control.ss(sys_c)
    return DesignModel(sys_c, control.c2d(sys_c, ts, "zoh"), ts, PARAMS, 2.0, "test plant")


#: The default model without its pressure-sum mode: 151.5 / (s (s^2 + 1.54 s + 679)) m/V.
AXIS = _model(control.tf([151.5], [1.0, 1.54, 679.0, 0.0]), 0.023)
#: A plant of relative degree 2, whose ZOH zero at Ts = 0.1 s is -0.967 (near -1).
NEAR_MINUS_ONE = _model(control.tf([1.0], [1.0, 1.0, 0.0]), 0.1)


def _run(ctrl, dm, reference, n, sub=40, offset_V=0.0, offset_from=None):
    """The controller on dm's continuous plant, ZOH, called every ctrl.sample_time_s; returns
    the output at the calls, on a grid ``sub`` times finer, and the commands."""
    fine = control.c2d(dm.sys_c, ctrl.sample_time_s / sub, "zoh")
    a, b, c = (np.asarray(m, float) for m in (fine.A, fine.B, fine.C))
    x = np.zeros(a.shape[0])
    y, yf, u = np.empty(n), np.empty(n * sub), np.empty(n)
    for k in range(n):
        y[k] = c[0] @ x
        u[k] = ctrl.step(1.0 + reference, np.r_[1.0 + y[k], 0.0, 0.0])
        d = offset_V if offset_from is not None and k >= offset_from else 0.0
        for j in range(sub):
            yf[k * sub + j] = c[0] @ x
            x = a @ x + b[:, 0] * (u[k] + d)
    return y, yf, u


def test_diophantine_matches_the_hand_solution():
    # (z^2 - 1.5 z + 0.5)(z + r1) + (z + 0.5)(s0 z + s1) = z^3: equating coefficients gives
    # r1 = 5/12, s0 = 13/12, s1 = -5/12.
    r, s = solve_diophantine([1.0, -1.5, 0.5], [1.0, 0.5], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(r, [1.0, 5 / 12], rtol=1e-14)      # a 4x4 solve: round-off
    np.testing.assert_allclose(s, [13 / 12, -5 / 12], rtol=1e-14)


def test_diophantine_refuses_a_common_factor():
    with pytest.raises(DesignError, match="share a factor"):
        solve_diophantine(np.convolve([1, -0.5], [1, -0.2]), [1.0, -0.5], [1, 0, 0, 0])


def test_plant_polynomials_remove_the_slow_mode_and_keep_the_sampling_zeros():
    poly = plant_polynomials(DM)
    assert poly.order == 3 and poly.removed_poles.size == 1
    assert abs(math.log(poly.removed_poles[0].real) / MS + 0.345) < 0.005   # the ~-0.345 rad/s mode
    # Relative degree 3 at fast sampling: zeros -> -2 -+ sqrt(3) (Astrom & Wittenmark, sec. 2.6);
    # at omega Ts = 0.026 they are within 0.1 % of the limit.
    np.testing.assert_allclose(np.sort(poly.zeros.real), [-2 - math.sqrt(3), -2 + math.sqrt(3)], rtol=1e-3)


def test_state_dead_beat_loop_and_observer_are_nilpotent():
    ctrl = DeadBeat(DM, variant="state", sample_time_s=0.023)
    d = ctrl.design
    m = d.closed_loop_matrix()
    n = m.shape[0]
    # (A - B K)^(n) = 0 relative to ||A - B K||^n: 1e-9 (round-off of the balanced realisation)
    assert np.abs(np.linalg.matrix_power(m, n)).max() < 1e-9 * np.abs(m).max() ** n
    # ... and not before: one input gives one Jordan block at 0, of index exactly n
    assert np.abs(np.linalg.matrix_power(m, n - 1)).max() > 1e-6 * np.abs(m).max() ** (n - 1)
    e = (np.eye(n - 1) - np.outer(d.M, d.C[0])) @ d.A
    assert np.abs(np.linalg.matrix_power(e, n - 1)).max() < 1e-9 * max(np.abs(e).max(), 1.0) ** (n - 1)


@pytest.mark.parametrize("variant", ["state", "ripple_free"])
def test_dead_beat_settles_in_n_samples_and_rejects_an_offset_in_2n_plus_1(variant):
    ctrl = DeadBeat(AXIS, variant=variant, sample_time_s=0.023, base_sample_time_s=0.023, dead_zone=False)
    step = 0.01
    y, yf, u = _run(ctrl, AXIS, step, 40, offset_V=0.5, offset_from=20)
    n = 3
    # The output reaches the step after n = 3 samples and stays (round-off: 1e-12 of the step);
    # a 0.5 V input offset at sample 20 is gone 2n + 1 = 7 samples later (observer n, loop n + 1).
    np.testing.assert_allclose(y[n:21], step, rtol=1e-9)
    np.testing.assert_allclose(y[21 + 2 * n + 1:], step, rtol=1e-9)
    assert abs(y[n - 1] - step) > 0.05 * step                 # not before: finite settling, n samples
    np.testing.assert_allclose(u[n:20], u[n], atol=1e-9)      # constant command, ...
    np.testing.assert_allclose(yf[n * 40:20 * 40], step, rtol=1e-9)   # ... no ripple between samples


def test_minimal_prototype_ripples_between_samples_where_ripple_free_does_not():
    # Kuo: cancelling the zero at -0.967 puts a pole there in the controller: the samples are
    # exact after one period but the command alternates and the output swings between them.
    ts = 0.1
    assert abs(plant_polynomials(NEAR_MINUS_ONE).zeros[0] + 0.967) < 1e-3
    common = dict(sample_time_s=ts, base_sample_time_s=ts, dead_zone=False, command_limit_V=1e6)
    y, yf, u = _run(DeadBeat(NEAR_MINUS_ONE, variant="minimal", **common), NEAR_MINUS_ONE, 1.0, 30)
    np.testing.assert_allclose(y[1:], 1.0, rtol=1e-9)          # samples exact from k = 1 on
    assert np.abs(yf[40:] - 1.0).max() > 0.3                   # ripple: 48 % of the step, measured
    assert np.all(np.sign(u[1:10]) == -np.sign(u[:9]))         # alternating command
    y, yf, u = _run(DeadBeat(NEAR_MINUS_ONE, variant="ripple_free", **common), NEAR_MINUS_ONE, 1.0, 30)
    np.testing.assert_allclose(yf[2 * 40:], 1.0, rtol=1e-9)    # n = 2 samples, then flat


@pytest.mark.parametrize("variant", VARIANTS)
def test_check_command_is_the_peak_of_the_simulated_loop(variant):
    ctrl = DeadBeat(AXIS, variant=variant, sample_time_s=0.03, base_sample_time_s=0.03, dead_zone=False)
    _, _, u = _run(ctrl, AXIS, 0.01, 60, sub=1)
    # Two computations: the closed-form u/r = A / (B+ B-(1) z^(n - deg B+)) and the controller
    # in the loop; they differ by round-off (and the minimal variant's tail below 1e-9).
    assert check_command(AXIS, variant, 0.01, 0.03) == pytest.approx(np.abs(u).max(), rel=1e-8)


@pytest.mark.parametrize("variant", VARIANTS)
def test_choose_sample_time_takes_the_shortest_that_fits(variant):
    ts = choose_sample_time(DM, 0.01, variant, command_limit_V=10.0)
    k = round(ts / MS)
    assert math.isclose(ts, k * MS, rel_tol=1e-9) and k > 1
    assert check_command(DM, variant, 0.01, ts) <= 10.0
    assert check_command(DM, variant, 0.01, (k - 1) * MS) > 10.0
    # At 1 ms the n-sample dead-beat needs ~1e5 V for 10 mm: u(0) = step / B(1), B(1) ~ Ts^3.
    assert check_command(DM, variant, 0.01, MS) > 1e4


def test_impossible_limit_is_a_one_line_design_error():
    message = r"beyond the 0.001 V limit at every sample time up to 0.02 s"
    with pytest.raises(DesignError, match=message) as info:
        choose_sample_time(DM, 0.01, "ripple_free", command_limit_V=1e-3, candidates=np.arange(1, 21) * MS)
    assert "\n" not in str(info.value)


def test_runner_rate_calls_hold_the_command_between_dead_beat_samples():
    # Called every 1 ms with a 23 ms dead-beat period: a new command every 23 calls, held; on
    # the full design model (with its pressure-sum mode) the stroke at the dead-beat instants
    # reaches the step after n = 3 periods up to that mode's residue (measured 1e-5 of the step).
    ctrl = DeadBeat(DM, variant="ripple_free", sample_time_s=0.023, dead_zone=False)
    assert ctrl.sample_time_s == MS and ctrl.hold_samples == 23
    a, b, c = (np.asarray(m, float) for m in (DM.sys_d.A, DM.sys_d.B, DM.sys_d.C))
    x, y, u = np.zeros(4), np.empty(400), np.empty(400)
    for k in range(400):
        y[k] = c[0] @ x
        u[k] = ctrl.step(2.01, np.r_[2.0 + y[k], 0.0, 0.0])
        x = a @ x + b[:, 0] * u[k]
    changes = np.flatnonzero(np.diff(u)) + 1
    assert np.all(changes % 23 == 0)
    np.testing.assert_allclose(y[3 * 23::23], 0.01, rtol=1e-4)


def test_default_sample_time_leaves_room_for_the_dead_zone_and_describe_is_json():
    ctrl = DeadBeat(DM, variant="state")
    d = json.loads(json.dumps(ctrl.describe()))
    assert d["peak_command_V"] <= 10.0 - PARAMS.valve.dead_zone_V
    assert d["control_sample_time_s"] == pytest.approx(ctrl.hold_samples * MS)
    assert len(d["K"]) == 3 and d["settling_samples"] == 3


@pytest.mark.parametrize("kwargs, message", [
    (dict(variant="deadbeat"), "variant: expected one of"),
    (dict(sample_time_s=0.0235), "expected a multiple of the base sample time"),
    (dict(variant="state", observer="ukf", sample_time_s=0.03), "observer: expected 'deadbeat' or 'kalman'"),
])
def test_bad_settings_raise_design_errors(kwargs, message):
    with pytest.raises(DesignError, match=message):
        DeadBeat(DM, **kwargs)


def test_loop_transfer_shows_the_fragility():
    """1 + L has all its roots at z = 0 (finite settling), and the ripple-free loop's gain
    margins bracket 1 within about +-9 %: the number behind the nonlinear plant's failure of
    the dead-beat loop, and why the default puts finite settling around a damped loop instead."""
    from tlw.design.metrics import loop_margins
    ts = choose_sample_time(DM, 0.01, "ripple_free", command_limit_V=DM.command_limit_V)
    c = DeadBeat(DM, variant="ripple_free", sample_time_s=ts)
    loop = c.loop_transfer()
    char = np.polyadd(loop.den[0][0], loop.num[0][0])
    roots = np.roots(char / char[0])
    assert np.max(np.abs(roots)) < 1e-2               # a 6-fold root at 0: |roots| ~ eps^(1/6)
    m = loop_margins(loop)
    assert m.closed_loop_stable and abs(m.gain_margin_dB) < 1.0   # measured 0.71 dB

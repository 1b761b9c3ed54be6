"""Sequence controller (tlw.design.sequence): traverse, brake, fine, on the nonlinear plant.

The paper ("Position modelling of planar two-link manipulator with electrohydraulic control
system", Sec. 4, Fig. 10) shows a sequence controller's transient without its law; the phases
checked here are the workbench's reading (module docstring). Runs: the nominal plant with the
stand's noise and the 0.5 um encoder, seed 0, 1 ms, steps at 0.1 s.
"""

import json

import numpy as np
import pytest
from matplotlib.figure import Figure

from tlw.design.base import DesignError
from tlw.design.catalogue import build_controller
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sequence import (PHASES, SequenceController, braking_deceleration,
                                 default_sequence, plot_sequence_transient)
from tlw.plant.params import load_params

TOL_M = 1e-4          # the positioning tolerance of the comparison: 0.1 mm
STEP_TIME_S = 0.1


@pytest.fixture(scope="module")
def plant():
    params = load_params()
    return params, design_model_from_plant(params)


def _run(plant, step_m, start_m, duration_s):
    params, dm = plant
    ctrl = default_sequence(dm)
    res = run_closed_loop(ctrl, params, Scenario(duration_s=duration_s, step_m=step_m,
                                                 initial_stroke_m=start_m, step_time_s=STEP_TIME_S))
    return ctrl, res


@pytest.fixture(scope="module")
def long_up(plant):
    return _run(plant, 0.3, 2.0, 3.0)


@pytest.fixture(scope="module")
def long_down(plant):
    return _run(plant, -0.3, 2.0, 3.0)


def _time_to_position(res, tol_m=TOL_M):
    e = res.reference_m - res.stroke_m
    outside = np.flatnonzero(np.abs(e) > tol_m)
    k = outside[-1] + 1
    return None if k >= e.size else res.time_s[k] - STEP_TIME_S


@pytest.mark.parametrize("case", ["long_up", "long_down"])
def test_long_step_reaches_and_holds_within_a_tenth_of_a_millimetre(plant, case, request):
    ctrl, res = request.getfixturevalue(case)
    params, _ = plant
    t_pos = _time_to_position(res)
    # Measured 0.71 s (up) and 0.79 s (down); 1.5 s leaves the last 1.4 s of the run as the hold.
    assert t_pos is not None and t_pos < 1.5, t_pos
    g = params.geometry
    assert g.stroke_min_m < res.stroke_m.min() and res.stroke_m.max() < g.stroke_max_m
    assert not res.saturated[res.time_s > 1.6].any()     # holding, not pushing against the limit


def test_small_step_settles(plant):
    ctrl, res = _run(plant, 0.01, 2.0, 1.5)
    t_pos = _time_to_position(res)
    # 10 mm is inside the hysteresis band (30 mm): the fine phase alone, measured 0.40 s;
    # 1 s is two and a half times that.
    assert t_pos is not None and t_pos < 1.0, t_pos
    assert [p for _, p in ctrl.phase_log_] == ["fine"]


@pytest.mark.parametrize("case", ["long_up", "long_down"])
def test_phases_occur_in_order(case, request):
    ctrl, res = request.getfixturevalue(case)
    k_step = int(round(STEP_TIME_S / ctrl.sample_time_s))
    log = ctrl.phase_log_
    assert log[0] == (0, "fine")                         # at rest on the target before the step
    assert [p for _, p in log[1:]] == ["traverse", "brake", "fine"]
    assert log[1][0] == k_step                           # the traverse starts with the step
    assert log[1][0] < log[2][0] < log[3][0]
    ph = ctrl.phases(res.time_s.size)
    assert ph[k_step - 1] == PHASES.index("fine") and ph[k_step] == PHASES.index("traverse")
    assert ph[-1] == PHASES.index("fine")


@pytest.mark.parametrize("case", ["long_up", "long_down"])
def test_braking_begins_before_the_target(case, request):
    ctrl, res = request.getfixturevalue(case)
    step = res.reference_m[-1] - res.reference_m[0]
    k_brake = ctrl.phase_log_[2][0]
    remaining = (res.reference_m[k_brake] - res.stroke_m[k_brake]) * np.sign(step)
    speed = np.diff(res.stroke_m)[k_brake - 1] / ctrl.sample_time_s * np.sign(step)
    # Braking starts with the target still ahead by at least half the stopping distance at
    # the profile's deceleration (the look-ahead adds to it; half allows for the speed filter).
    assert remaining > 0.5 * speed ** 2 / (2 * ctrl.deceleration_m_per_s2) > 0
    overshoot = np.max((res.stroke_m - res.reference_m) * np.sign(step))
    # Measured 0.08 mm; 0.5 mm: a brake timed late at ~1 m/s would overshoot by centimetres.
    assert overshoot < 0.5e-3, overshoot


def test_reset_restores_the_initial_state_and_runs_repeat(plant):
    params, dm = plant
    ctrl = default_sequence(dm)
    fresh = json.dumps(ctrl.describe(), sort_keys=True)
    scen = Scenario(duration_s=0.6, step_m=0.1, initial_stroke_m=2.0, step_time_s=STEP_TIME_S)
    first = run_closed_loop(ctrl, params, scen)
    assert ctrl.phase_ is not None and ctrl.phase_log_
    ctrl.reset()
    assert ctrl.phase_ is None and ctrl.phase_log_ == [] and ctrl.speed_m_per_s == 0.0
    assert json.dumps(ctrl.describe(), sort_keys=True) == fresh
    second = run_closed_loop(ctrl, params, scen, reset=False)
    np.testing.assert_array_equal(first.command_V, second.command_V)   # deterministic


def test_catalogue_entry_describe_and_no_linear_law(plant):
    _, dm = plant
    ctrl = build_controller("sequence", dm)
    assert isinstance(ctrl, SequenceController) and ctrl.name == "sequence"
    assert ctrl.measurement_law() is None
    d = json.loads(json.dumps(ctrl.describe()))
    assert d["controller"] == "sequence" and d["fine"]["controller"] == "statefb"
    # The default deceleration: half of A_2 p_s over the largest inflated mass (1192 kg at
    # S_ABmin): 0.5 * 0.63e-3 * 10e6 / 1192 = 2.64 m/s^2; 1e-3 relative for the mass's grid.
    assert d["deceleration_m_per_s2"] == pytest.approx(2.643, rel=1e-3)
    assert 0.0 < d["speed_gain_retract_m_per_s_V"] < d["speed_gain_extend_m_per_s_V"]


def test_plot_sequence_transient(long_up):
    _, res = long_up
    fig = plot_sequence_transient(res)
    assert isinstance(fig, Figure)
    ax_y, ax_e = fig.axes
    assert ax_y.get_ylabel() == "stroke S_AB [m]"
    assert ax_e.get_ylabel() == "control error [mm]" and ax_e.get_xlabel() == "time t [s]"
    labels = {t.get_text() for t in ax_y.get_legend().get_texts()}
    assert {"traverse", "brake", "fine"} <= labels


@pytest.mark.parametrize("override, word", [
    (dict(fine_entry_m=0.05), "fine_entry_m"),            # not below traverse_entry_m (30 mm)
    (dict(deceleration_m_per_s2=-1.0), "deceleration_m_per_s2"),
    (dict(traverse_command_V=12.0), "traverse_command_V"),
    (dict(look_ahead_s=float("nan")), "look_ahead_s"),
    (dict(traverse_fraction=1.5), "traverse_fraction"),
    (dict(brake_fraction=0.0), "brake_fraction"),
    (dict(damping_ratio=1.2), "damping_ratio"),
])
def test_bad_settings_raise_one_line(plant, override, word):
    _, dm = plant
    with pytest.raises(DesignError) as err:
        default_sequence(dm, **override)
    msg = str(err.value)
    assert word in msg and "\n" not in msg


def test_bad_fine_controller_and_unknown_keyword(plant):
    _, dm = plant
    other = build_controller("pi", dm.with_sample_time(2e-3))
    with pytest.raises(DesignError, match="fine: expected the sample time"):
        default_sequence(dm, fine=other)
    with pytest.raises(TypeError, match="unrecognized keyword"):
        default_sequence(dm, fine_band_m=1e-3)


def test_braking_deceleration_scales_with_the_payload(plant):
    params, _ = plant
    heavy = params.with_load(payload_kg=200.0)
    # A payload at D adds m_D l_CD^2 to the link's inertia: a heavier axis brakes more gently.
    assert braking_deceleration(heavy) < braking_deceleration(params)
    with pytest.raises(DesignError, match="brake_fraction"):
        braking_deceleration(params, 2.0)

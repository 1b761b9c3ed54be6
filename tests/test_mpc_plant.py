"""The catalogue's MPC (margin-tuned, tlw.design.mpc.margin_tuned) on the nonlinear plant.

The acceptance of ``tlw design --controller mpc``: the unconstrained law, its Kalman filter
included, keeps the plant verification's targets (6 dB, 30 deg, disk margin 0.4; Seiler,
Packard & Gahinet, IEEE Control Systems Magazine 40(5), 2020) at the task's point -- holding
at mid-stroke with the nominal load, the plant's own linearisation -- and its loop is stable
at every point of the verification; the 10 mm step of the evaluation settles on the nonlinear
plant, with the stand's noise and encoder quantum, without a limit cycle, at the nominal load,
0.5x and 2x the load mass and under a static -2000 N rod force (where the friction limit cycle
at rest is likeliest). The same for a design from the third-order model that ``tlw identify
--hold`` gives from the stand's sliding records, designed without the plant.
"""

import control
import pytest

from tlw.design.catalogue import build_controller
from tlw.design.evaluate import DEFAULT_SCENARIO, gating_failures
from tlw.design.mpc import MPC
from tlw.design.plant_model import DesignModel, design_model_from_plant
from tlw.design.runner import run_closed_loop
from tlw.design.sweeps import load_mass_variants
from tlw.design.verdict import judge
from tlw.design.verification import MarginTargets, verify_on_plant
from tlw.plant import load_params

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)                    # the paper's plant, 1 ms
TS = DM.sample_time_s
TASK_POINT = "hold 2 m"                                 # mid-stroke, centred valve, nominal load


def _hold_model(k_v=0.2111, wn=25.97, zeta=0.0296) -> DesignModel:
    """K_v wn^2 / (s (s^2 + 2 zeta wn s + wn^2)) [m/V]: the figures ``identify --hold`` prints
    for the stand's 0 kg sliding records at the centred valve (both directions' mean)."""
    sys_c = control.ss(control.tf([k_v * wn ** 2], [1.0, 2 * zeta * wn, wn ** 2, 0.0]))
    return DesignModel(sys_c, control.c2d(sys_c, TS, "zoh"), TS, PARAMS,
                       DM.operating_stroke_m, "third-order hold model")


@pytest.fixture(scope="module", params=["linearisation", "hold model"])
def design(request):
    dm = DM if request.param == "linearisation" else _hold_model()
    ctrl = build_controller("mpc", dm)
    return dm, ctrl, verify_on_plant(ctrl, PARAMS, design_model=dm, name="mpc")


def test_margins_at_the_task_point_and_stable_everywhere(design):
    dm, ctrl, pv = design
    assert ctrl.tuning_["met"]
    hard, _ = gating_failures(pv, PARAMS)
    assert hard == []
    point = next(p for p in pv.plant_points if p.label == TASK_POINT)
    t = MarginTargets()
    # measured 7.4 / 6.8 dB, 33.2 / 33.3 deg, 0.60 / 0.59 (linearisation / hold model): the
    # design's reserve (1 dB, 3 deg, 0.18) is what the hold model's error eats on the plant
    assert abs(point.gain_margin_dB) >= t.gain_margin_dB + 0.5
    assert point.phase_margin_deg >= t.phase_margin_deg + 2.0
    assert point.disk.alpha >= t.disk_margin + 0.15
    assert all(p.closed_loop_stable for p in pv.plant_points)


def test_the_default_weights_fail_the_same_check():
    """The check can fail: the untuned MPC misses every target at the task point (3.9 dB,
    20 deg, 0.35) and is unstable at half the load mass."""
    pv = verify_on_plant(MPC(DM, horizon=20), PARAMS, design_model=DM, name="mpc")
    hard, _ = gating_failures(pv, PARAMS)
    assert any(f.startswith(f"{TASK_POINT}: gain margin") for f in hard)
    assert any("mass x0.5: closed loop unstable" in f for f in hard)


@pytest.mark.parametrize("case", ["nominal", "mass x0.5", "mass x2", "force -2000 N"])
def test_step_settles_on_the_nonlinear_plant(design, case):
    _, ctrl, _ = design
    if case.startswith("mass"):
        factor = float(case.split("x")[1])
        params = dict(load_mass_variants(PARAMS, (factor,)))[factor]
    elif case.startswith("force"):
        params = PARAMS.with_load(external_force_N=-2000.0)
    else:
        params = PARAMS
    v = judge(run_closed_loop(ctrl, params, DEFAULT_SCENARIO))
    assert v.passed and v.status == "settled", v.failures
    assert not v.end_stop_contact
    # 0.7 s: measured 0.555 s in every case, as with the default weights (the move profile
    # and the stroke-rate weight set the approach, not the input weight)
    assert v.settling_time_s < 0.7
    # 1 %: measured under 0.06 %, the stroke-rate weight damps the approach
    assert v.overshoot_percent < 1.0
    # measured 2-9 um (the verdict's limit-cycle line is 10 um): the friction at rest
    assert v.tail_peak_to_peak_m <= 10e-6

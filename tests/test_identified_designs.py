"""Controllers designed from a model identified at the centred valve work on the nonlinear
plant (the whole grid, every structure and controller with all sweeps, is
``python -m tlw.identified_designs``; here a few of its cells, nominal and at twice the mass)."""

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from tlw.cli import main
from tlw.design.base import DeadZoneCompensation
from tlw.design.catalogue import build_controller
from tlw.design.evaluate import DEFAULT_SCENARIO, evaluate_controller, judged_run
from tlw.design.plant_model import design_model_from_file, design_model_from_plant
from tlw.design.statefb import DEAD_ZONE_RAMP_V, STROKE_ONLY_INTEGRAL_SCALE, output_rate_weight
from tlw.design.sweeps import load_mass_variants
from tlw.design.verification import verify_on_plant
from tlw.identified_designs import IAE_RATIO_LIMIT, markdown_table
from tlw.plant.params import load_params

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def hold_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("hold") / "ss_hold.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["identify", *map(str, sorted(DATA.glob("sliding_*_payload0kg.csv"))), "--hold",
                     "--model", "ss", "--order", "4", "--no-feedthrough", "--decimate", "10",
                     "--out", str(path)])
    assert code == 0
    return design_model_from_file(path, load_params())


@pytest.mark.parametrize("name", ["pi", "statefb", "deadbeat"])
def test_designs_from_the_hold_model_settle_on_the_plant(hold_model, name):
    params = load_params()
    controller = build_controller(name, hold_model)
    assert hold_model.kind == "identified"
    for factor, variant in load_mass_variants(params, (1.0, 2.0)):
        _, verdict = judged_run(controller, variant, DEFAULT_SCENARIO)
        assert verdict.status == "settled", (name, factor, verdict.failures)
    # The linear law on the plant's own centred valve meets the gate's targets.
    pv = verify_on_plant(controller, params, design_model=hold_model)
    hold = next(p for p in pv.plant_points if p.label == "hold 2 m")
    assert hold.closed_loop_stable and abs(hold.gain_margin_dB) >= 6.0 and hold.phase_margin_deg >= 30.0


def test_lqr_from_the_hold_model_passes_within_the_iae_limit(hold_model):
    """Stroke-only, the LQR is damped by its weight on the stroke's rate: it passes the plant
    verification (no limit cycle under the force steps) within 1.5x the plant LQR's IAE."""
    params = load_params()
    ev = evaluate_controller("lqr", hold_model)
    assert ev.passed, ev.failures[:3]
    plant = evaluate_controller("lqr", design_model_from_plant(params))
    ratio = (np.nanmax(ev.mass_sweep["iae_m_s"].to_numpy(float))
             / np.nanmax(plant.mass_sweep["iae_m_s"].to_numpy(float)))
    assert ratio <= IAE_RATIO_LIMIT, ratio
    assert np.any(output_rate_weight(hold_model) != 0.0)
    assert not np.any(output_rate_weight(design_model_from_plant(params)))


def test_stroke_only_lqr_holds_without_the_noise_dither(hold_model):
    """With the stand's noise off nothing dithers the hold: through the inverse dead zone's
    1 mV ramp the stroke-only LQR settles (measured 1.1-2.5 um peak-to-peak over 0.5x-2x the
    mass); through a 10 mV ramp, which passes nothing below 9.7 mV, it hunts (measured
    23 um peak-to-peak at 0.9 Hz at 0.5x-1.4x, for the ARX and OE models too)."""
    params = load_params()
    controller = build_controller("lqr", hold_model)
    assert controller.dead_zone.threshold_V == DEAD_ZONE_RAMP_V == 1e-3
    quiet = dataclasses.replace(DEFAULT_SCENARIO, noise=False)
    for factor, variant in load_mass_variants(params, (0.5, 1.0)):
        _, verdict = judged_run(controller, variant, quiet)
        assert verdict.status == "settled" and verdict.tail_peak_to_peak_m < 5e-6, (factor, verdict.failures)
    controller.dead_zone = DeadZoneCompensation(controller.dead_zone.width_V, threshold_V=0.01)
    _, verdict = judged_run(controller, params, quiet)
    assert verdict.status == "limit_cycle" and verdict.tail_peak_to_peak_m > 15e-6, verdict.failures


def test_stroke_only_state_feedback_has_a_reduced_integral(hold_model):
    sf = build_controller("statefb", hold_model)
    assert sf.measured == ("stroke_m",) and sf.integral_gain_scale == STROKE_ONLY_INTEGRAL_SCALE
    full = build_controller("statefb", design_model_from_plant(load_params()))
    assert full.integral_gain_scale == 1.0 and "pressure_1_Pa" in full.measured


def test_the_table_marks_failures():
    grid = {"plant": {c: {"passed": True, "worst_mass_sweep_iae_m_s": 1e-3, "iae_ratio_to_plant_design": 1.0}
                      for c in ("pi", "pid", "statefb", "lqr", "deadbeat", "mpc")}}
    grid["ss"] = {c: {"passed": c != "lqr", "worst_mass_sweep_iae_m_s": 2e-3, "iae_ratio_to_plant_design": 2.0}
                  for c in grid["plant"]}
    grid["ss"]["mpc"] = {"passed": False, "error": "refused"}
    table = markdown_table(grid).splitlines()
    assert table[2].startswith("| plant | PASS, IAE 1.00 mm s")
    assert "| ss | PASS, IAE x2.00" in table[3] and "FAIL, IAE x2.00" in table[3] and "design refused" in table[3]

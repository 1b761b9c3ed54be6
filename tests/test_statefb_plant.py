"""The catalogue's state-feedback designs on the NONLINEAR plant (tlw.design.statefb).

The plant has what the design model leaves out: Coulomb friction (920 N, tanh with 1 mm/s),
the amplifier's dead zone behind its inverse, the stand's noise and 0.5 um encoder
quantisation. Each run is the evaluation's nominal task (a 10 mm step from mid-stroke, run
until the stroke comes to rest, seed 0) judged by :func:`tlw.design.verdict.judge`.
"""

import numpy as np
import pytest

from tlw.design.catalogue import build_controller
from tlw.design.evaluate import DEFAULT_SCENARIO, judged_run
from tlw.design.plant_model import design_model_from_plant
from tlw.design.statefb import StateFeedback
from tlw.design.sweeps import load_mass_variants
from tlw.design.verdict import VerdictSettings
from tlw.plant import load_params

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)
FACTORS = (0.5, 0.8, 1.0, 2.0)
VARIANTS = dict(load_mass_variants(PARAMS, FACTORS))
LIMIT_PP_M = VerdictSettings().limit_cycle_pp_m      # 10 um: the verdict's limit-cycle threshold


@pytest.fixture(scope="module")
def designs():
    return {name: build_controller(name, DM) for name in ("statefb", "lqr")}


@pytest.mark.parametrize("factor", FACTORS)
@pytest.mark.parametrize("name", ["statefb", "lqr"])
def test_catalogue_design_settles_without_a_limit_cycle(designs, name, factor):
    _, v = judged_run(designs[name], VARIANTS[factor], DEFAULT_SCENARIO)
    assert v.status == "settled" and v.passed, (name, factor, v.failures)
    # Half the limit-cycle threshold: the tail is the encoder and noise, not a hunt (measured
    # 0.8-2.7 um peak-to-peak at these masses).
    assert v.tail_peak_to_peak_m is None or v.tail_peak_to_peak_m < 0.5 * LIMIT_PP_M, (name, factor)
    # The 2 % band about the reference within 0.6 s of the step (measured <= 0.52 s, at 2x mass).
    assert v.settling_time_s is not None and v.settling_time_s < 0.6, (name, factor)


@pytest.mark.parametrize("force_N", [-2000.0, 2000.0])
def test_catalogue_lqr_settles_under_a_static_rod_force(designs, force_N):
    _, v = judged_run(designs["lqr"], PARAMS.with_load(external_force_N=force_N), DEFAULT_SCENARIO)
    assert v.status == "settled" and v.passed, (force_N, v.failures)


def test_stroke_only_observer_hunts_where_the_catalogue_design_settles(designs):
    # The same LQR weights observing the stroke alone: with friction holding the piston the
    # loop is unstable (margin_tuning.held_piston_radius), and the stroke hunts in a limit cycle
    # about the target at 0.8x mass (measured 19 um peak-to-peak at 2.8 Hz). This is what the
    # default of observing the pressures removes.
    stroke_only = StateFeedback(DM, method="lqr")
    _, v = judged_run(stroke_only, VARIANTS[0.8], DEFAULT_SCENARIO)
    assert v.status == "limit_cycle"
    assert v.tail_peak_to_peak_m > LIMIT_PP_M and 1.0 < v.tail_frequency_Hz < 6.0
    _, v = judged_run(designs["lqr"], VARIANTS[0.8], DEFAULT_SCENARIO)
    assert v.status == "settled"
    assert np.isfinite(v.settling_time_s)

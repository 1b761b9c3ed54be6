"""The catalogue's PI and PID on the nonlinear plant: they settle, without hunting.

The acceptance of ``tlw design --controller pi`` / ``pid`` in small: the 10 mm step from
mid-stroke of :data:`tlw.design.evaluate.DEFAULT_SCENARIO` (stand noise and quantisation, run
until the stroke has come to rest or 40 s) is judged settled by :func:`tlw.design.verdict.judge`
at the ends of the load-mass sweep, at mid-stroke nominal load and under the -2 kN static
force (the slowest case: the integral has to learn the largest holding opening), and each
comes to rest without a limit cycle. And why the inverse dead zone's ramp is 10 uV wide: the
former 10 mV ramp, followed by the valve's 0.3 V dead zone, passes nothing below 9.7 mV (some
3 mm of error at the PI's gain) and has a slope of 31 up to 10 mV, where the holding opening (a
few mV, against the valve's leakage) lies; with it the same tuning fails on the plant.
"""

import numpy as np
import pytest

from tlw.design.base import DeadZoneCompensation
from tlw.design.catalogue import build_controller
from tlw.design.evaluate import DEFAULT_SCENARIO
from tlw.design.pid import PID
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import run_closed_loop
from tlw.design.sweeps import load_mass_variants
from tlw.design.verdict import judge
from tlw.plant import load_params
from tlw.plant.hydraulics import spool_target
from tlw.plant.layout import pack

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)
MASSES = (0.5, 2.0)   # the ends of the 0.5x-2x sweep (the nominal is run on its own)


@pytest.fixture(scope="module", params=["pi", "pid"])
def design(request):
    return request.param, build_controller(request.param, DM)


def _verdict(ctl, params):
    result = run_closed_loop(ctl, params, DEFAULT_SCENARIO)
    return result, judge(result)


def test_nominal_step_settles_with_little_overshoot(design):
    name, ctl = design
    _, v = _verdict(ctl, PARAMS)
    assert v.passed and v.status == "settled", (name, v.failures)
    # Measured 2.3 % (PI) and 3.6 % (PID); pidtune's 60 deg design overshot by 35 %.
    assert v.overshoot_percent < 10.0, (name, v.overshoot_percent)
    # Within the 40 s run with a reserve of a quarter (measured 20 s PI, 21 s PID).
    assert v.settling_time_s < 30.0, (name, v.settling_time_s)


def test_no_limit_cycle_over_the_mass_sweep_and_under_load(design):
    name, ctl = design
    cases = [(f"mass x{f:g}", p) for f, p in load_mass_variants(PARAMS, MASSES)]
    cases.append(("force -2000 N", PARAMS.with_load(external_force_N=-2000.0)))
    for label, params in cases:
        result, v = _verdict(ctl, params)
        assert v.passed and v.status == "settled", (name, label, v.failures)
        # The end of the run: at rest (the last second's swing within the verdict's 10 um
        # limit-cycle threshold), or, under the -2 kN force, still creeping towards the
        # reference (the integral learning the last of the holding opening), not swinging.
        t, e = result.time_s, result.reference_m - result.stroke_m
        last = t >= t[-1] - 1.0
        creeping = e[last][0] * e[-1] > 0 and abs(e[-1]) < abs(e[last][0])
        assert np.ptp(e[last]) <= 10e-6 or creeping, (name, label, np.ptp(e[last]))


def test_the_compensation_is_exact_outside_its_ramp():
    # The inverse dead zone followed by the valve's own (tlw.plant.hydraulics.spool_target):
    # the spool opening is the law's output, rescaled, for every output beyond the 10 uV ramp.
    ctl = build_controller("pi", DM)
    p = pack(PARAMS)
    span = PARAMS.valve.command_max_V - PARAMS.valve.dead_zone_V
    for v in (-2e-2, -9e-3, -1e-4, 1e-4, 5e-4, 9e-3):
        opening = spool_target(float(ctl.dead_zone(v)), p) * span
        assert opening == pytest.approx(v, rel=1e-9, abs=1e-15), v   # rounding only
    # The former 10 mV ramp: nothing passes below 0.3 V / 31 = 9.68 mV.
    old = DeadZoneCompensation(DM.dead_zone_V, threshold_V=0.01)
    for v in (-9.6e-3, -1e-3, 1e-3, 9.6e-3):
        assert spool_target(float(old(v)), p) == 0.0, v


def test_the_former_ramp_fails_on_the_plant():
    # The catalogue's tuning with the 10 mV ramp, at twice the load mass (passed above with
    # the 10 uV ramp): the residual dead zone and the 31x slope leave it swinging at 40 s.
    good = build_controller("pi", DM)
    old = PID(good.kp, good.ki, sample_time_s=good.sample_time_s,
              setpoint_weight_b=good.setpoint_weight_b, command_limit_V=good.command_limit_V,
              dead_zone=DeadZoneCompensation(DM.dead_zone_V, threshold_V=0.01))
    (_, heavy), = load_mass_variants(PARAMS, (2.0,))
    _, v = _verdict(old, heavy)
    assert not v.passed and v.status in ("not_settled", "limit_cycle"), v.summary()

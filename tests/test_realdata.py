"""Measured data no one here wrote (shared/data/real), on their standard splits.

The figures guarded here are in the README beside those the data sets' own READMEs name:
the hydraulic actuator's ARX(3,2,1) baseline (validation free-run RMSE 1.014, one-step 0.112),
the robot arm's "94-96 % fit at order 6-8", and for EMPS the inverse-dynamics reference model
of Janot, Gautier & Brunot ("Data Set and Reference Models of EMPS", 2019: its parameters and
force errors reproduced) and the benchmark's closed loop around it on the validation record
(with its pulses added to the drive command, where the record shows them).
"""

import os
from dataclasses import replace

import numpy as np
import pytest

from tlw.identify import realdata
from tlw.identify.arx import ARX
from tlw.identify.experiment import Experiment
from tlw.identify.idim import filtered_derivatives, fit_axis_dynamics
from tlw.identify.oe import OutputError
from tlw.identify.preprocess import derivative
from tlw.identify.validation import compare

try:
    ROOT = realdata.real_data_root()
except Exception:  # noqa: BLE001
    ROOT = None
if ROOT is not None and not ROOT.is_dir():
    ROOT = None
# Where the data must be checked (CI sets TLW_REQUIRE_REAL_DATA=1), missing data is a failure
# (test_real_data_present), not a quiet skip; elsewhere the skips are listed by reason at the
# end of the run (tests/conftest.py).
REQUIRED = os.environ.get("TLW_REQUIRE_REAL_DATA", "") not in ("", "0")
MISSING = "real-data checks: shared/data/real not found beside the clone (set TLW_REAL_DATA)"
needs_data = pytest.mark.skipif(ROOT is None, reason=MISSING)


def test_real_data_present():
    if ROOT is None and REQUIRED:
        pytest.fail(MISSING + "; TLW_REQUIRE_REAL_DATA is set, so this is a failure")
    if ROOT is None:
        pytest.skip(MISSING)


def _whole(est, val):
    return Experiment(np.r_[est.u, val.u], np.r_[est.y, val.y], est.dt_s, est.input_names, est.output_names)


@needs_data
def test_hydraulic_actuator():
    est, val = realdata.hydraulic_actuator()
    m = ARX(3, 2, 1).fit(est).model_
    # The README's protocol: simulate the whole record from rest, score samples 513-1024.
    ys = m.simulate(_whole(est, val), x0=np.zeros(3))[512:, 0]
    rmse = float(np.sqrt(np.mean((ys - val.y[:, 0]) ** 2)))
    assert rmse == pytest.approx(1.014, abs=0.002)          # README: 1.014
    one_step = compare(m, val, mode="prediction", horizon=1).rmse[0]
    assert one_step == pytest.approx(0.112, abs=0.002)      # README: 0.112
    oe = OutputError(2, 2, 1).fit(est).model_
    assert compare(oe, val, mode="simulation").rmse[0] < 1.02


@needs_data
def test_robot_arm():
    est, val = realdata.robot_arm()
    fits = {}
    for order in (6, 8):
        m = ARX(order, order, 1).fit(est).model_
        ys = m.simulate(_whole(est, val), x0=np.zeros(order))[512:, 0]
        fits[order] = 100 * (1 - np.linalg.norm(ys - val.y[:, 0]) / np.linalg.norm(val.y[:, 0] - val.y[:, 0].mean()))
    assert fits[6] == pytest.approx(94.0, abs=0.3)           # README: 94.0 %
    assert fits[8] > 95.0                                    # README: 95.7 % (ours 95.3 %)
    oe = OutputError(6, 6, 1).fit(est).model_
    assert compare(oe, val, mode="simulation").fit_percent[0] > 96.5   # measured 96.9 %


def _emps_records():
    est, val = realdata.emps(inputs=("command_V", "reference_position_m"), outputs=("position_m",))
    loop = realdata.emps_loop()
    dyn = fit_axis_dynamics(est.y[:, 0], loop.drive_gain_N_per_V * est.u[:, 0], est.dt_s)
    return est, val, loop, dyn


@needs_data
def test_emps_inverse_dynamics_reproduces_the_reference():
    est, val, loop, dyn = _emps_records()
    ref = realdata.EMPS_REFERENCE
    # The reference's own recipe (Butterworth filtfilt, central differences, decimation by 10):
    # measured M 95.1089 kg, F_v 203.5034 N s/m, F_c 20.3935 N, offset -3.1648 N. The published
    # values have 4 decimals (rounding alone: 2.5e-6 relative on F_c); 2e-5 leaves room for
    # floating-point differences between scipy's and MATLAB's filters.
    for name in ("mass_kg", "viscous_friction_N_s_per_m", "coulomb_friction_N", "force_offset_N"):
        assert getattr(dyn, name) == pytest.approx(ref[name], rel=2e-5), name
    # Force relative errors, published to 2 decimals: 4.08 % (estimation), 5.98 % (cross-test).
    assert dyn.relative_error_percent == pytest.approx(ref["force_relative_error_percent"], abs=0.005)
    cross = dyn.force_relative_error_percent(val.y[:, 0], loop.drive_gain_N_per_V * val.u[:, 0], val.dt_s)
    assert cross == pytest.approx(ref["force_relative_error_cross_test_percent"], abs=0.005)
    # Why not Savitzky-Golay 20 ms / 40 ms windows: they flatten the bang-bang acceleration and
    # overstate the mass (measured 99.6 kg, +4.8 %); 3 % is well clear of the estimate's 0.1 % std.
    v = derivative(est.y[:, 0], est.dt_s, order=1, window_s=0.02)
    a = derivative(est.y[:, 0], est.dt_s, order=2, window_s=0.04)
    x = np.c_[a, v, np.sign(v), np.ones_like(v)][100:-100]
    m_sg = np.linalg.lstsq(x, loop.drive_gain_N_per_V * est.u[100:-100, 0], rcond=None)[0][0]
    assert m_sg > 1.03 * ref["mass_kg"]


@needs_data
def test_emps_pulses_enter_as_volts_at_the_drive_command():
    est, val, loop, _ = _emps_records()
    # The controller law of the description explains the recorded vir sample by sample with no
    # delay: measured 0.0037 V RMS (with a one-sample delay it would be 0.054 V).
    law = loop.command_V(est.u[:, 1], est.y[:, 0], est.dt_s)
    assert np.sqrt(np.mean((est.u[5:, 0] - law[5:]) ** 2)) < 0.01      # 5 samples: filter start
    pulses = realdata.emps_pulses_V()
    assert set(np.unique(pulses)) == {0.0, 5.0}
    resid = val.u[:, 0] - loop.command_V(val.u[:, 1], val.y[:, 0], val.dt_s, pulse_V=pulses)
    on = pulses > 0
    # With the stored 5 added in volts before the +-10 V limit, vir is explained to within
    # 0.07 V while the pulses are on (5.07 V measured: 1.4 %) and 0.005 V RMS otherwise. Were
    # they 5 N of force (0.14 V of command), the residual would be 4.9 V.
    assert abs(resid[on].mean()) < 0.02 * 5.0                          # pulse height within 2 %
    assert np.sqrt(np.mean(resid[~on][5:] ** 2)) < 0.01
    # The law alone reaches -10.9 V during pulses (14 samples) and vir follows law + pulse there
    # (-5.84 V, not -10 + 5): the pulse is added before the limit, not after it as in the
    # description's Simulink model (that would leave residuals up to 0.84 V).
    nu = replace(loop, command_limit_V=1e6).command_V(val.u[:, 1], val.y[:, 0], val.dt_s)
    beyond = nu < -loop.command_limit_V
    assert beyond.sum() >= 10 and np.all(on[beyond])
    assert np.max(np.abs(resid[beyond])) < 0.1   # measured 0.08 V


def _rms_mm(q, y):
    return 1e3 * float(np.sqrt(np.mean((q - y) ** 2)))


@needs_data
def test_emps_closed_loop_reproduces_the_validation_record():
    est, val, loop, dyn = _emps_records()
    pulses = realdata.emps_pulses_V()
    run = realdata.simulate_emps_loop(dyn, loop, val.u[:, 1], val.dt_s, pulse_V=pulses,
                                      position0_m=val.y[0, 0])
    # Measured 0.0025 mm RMS (0.033 mm at worst) on a 0.25 m stroke; 5 to 20 integration steps
    # per sample give the same to 1e-5 mm, the band is for the fitted parameters' last digits.
    assert _rms_mm(run.position_m, val.y[:, 0]) == pytest.approx(0.0025, abs=0.0003)
    assert np.max(np.abs(run.position_m - val.y[:, 0])) < 0.04e-3
    # The description's metric (relative error to the 100 Hz filtered position from sample 50):
    # measured 0.0016 %, below the 0.0080 % of its Simulink loop (which delays the command by
    # one sample; here the record's vir(k) follows from qm(k)).
    q_f = filtered_derivatives(val.y[:, 0], val.dt_s)[0][49:]
    relerr = 100 * np.linalg.norm(q_f - run.position_m[49:]) / np.linalg.norm(q_f)
    assert relerr < realdata.EMPS_REFERENCE["closed_loop_position_relative_error_percent"]
    # Pulses taken as 5 N of force instead of 5 V of command: 0.090 mm, 36x worse.
    wrong = realdata.simulate_emps_loop(dyn, loop, val.u[:, 1], val.dt_s, position0_m=val.y[0, 0],
                                        pulse_V=pulses / loop.drive_gain_N_per_V)
    assert _rms_mm(wrong.position_m, val.y[:, 0]) > 0.08
    # The estimation record (no pulses): measured 0.0018 mm RMS.
    est_run = realdata.simulate_emps_loop(dyn, loop, est.u[:, 1], est.dt_s, position0_m=est.y[0, 0])
    assert _rms_mm(est_run.position_m, est.y[:, 0]) == pytest.approx(0.0018, abs=0.0003)


@needs_data
def test_emps_reference_to_position_arx():
    est, val = realdata.emps(inputs=("reference_position_m",), outputs=("position_m",))
    # The closed loop reference -> position as a linear model, validated on the pulses record.
    m = ARX(2, 2, 1).fit(est).model_
    assert compare(m, val, mode="simulation").fit_percent[0] > 99.8    # measured 99.89 %

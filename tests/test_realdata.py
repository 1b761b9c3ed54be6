"""Measured data no one here wrote (shared/data/real), on their standard splits.

The figures guarded here are in the README beside those the data sets' own READMEs name:
the hydraulic actuator's ARX(3,2,1) baseline (validation free-run RMSE 1.014, one-step 0.112),
the robot arm's "94-96 % fit at order 6-8", and for EMPS the inverse-dynamics parameters and a
closed-loop simulation of the validation record (with force pulses).
"""

import os

import numpy as np
import pytest
import scipy.io

from tlw.identify import realdata
from tlw.identify.arx import ARX
from tlw.identify.experiment import Experiment
from tlw.identify.idim import fit_axis_dynamics
from tlw.identify.oe import OutputError
from tlw.identify.validation import compare

try:
    ROOT = realdata.real_data_root()
except Exception:  # noqa: BLE001
    ROOT = None
# On CI the shared folder lies beside the clone: there a missing data set is a failure.
if ROOT is None and os.environ.get("CI"):
    raise RuntimeError("shared/data/real not found beside the project (set TLW_REAL_DATA)")
pytestmark = pytest.mark.skipif(ROOT is None, reason="shared/data/real not found")


def _whole(est, val):
    return Experiment(np.r_[est.u, val.u], np.r_[est.y, val.y], est.dt_s, est.input_names, est.output_names)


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


def _emps_closed_loop(val, dyn, kp, kv, gtau, pulses):
    """The benchmark's closed loop (controller of the EMPS description) around the model."""
    dt = val.dt_s
    qg = val.u[:, 1]
    n = val.n_samples
    q = np.empty(n)
    q[0] = val.y[0, 0]
    v, qf_prev = 0.0, q[0]
    for k in range(n - 1):
        qf = 0.5 * q[k] + 0.5 * q[max(k - 1, 0)]
        u = min(max(kp * kv * (qg[k] - q[k]) - kv * (qf - qf_prev) / dt, -10.0), 10.0)
        qf_prev = qf
        force = gtau * u + pulses[k]
        for _ in range(10):                        # 0.1 ms steps; Coulomb smoothed at 0.1 mm/s
            v += dt / 10 * (force - dyn.viscous_friction_N_s_per_m * v
                            - dyn.coulomb_friction_N * np.tanh(v / 1e-4) - dyn.force_offset_N) / dyn.mass_kg
        q[k + 1] = q[k] + v * dt
    return q


def test_emps_inverse_dynamics_and_closed_loop():
    est, val = realdata.emps(inputs=("command_V", "reference_position_m"), outputs=("position_m",))
    raw = scipy.io.loadmat(ROOT / "emps" / "DATA_EMPS.mat")
    gtau, kp, kv = (float(raw[k].squeeze()) for k in ("gtau", "kp", "kv"))
    dyn = fit_axis_dynamics(est.y[:, 0], gtau * est.u[:, 0], est.dt_s)
    # Measured: M 99.6 kg, Fv 205 N s/m, Fc 20.2 N, offset -3.16 N (Janot et al. 2019 give a
    # reference model of the same form; its values are not reproduced here).
    assert 90 < dyn.mass_kg < 110 and 190 < dyn.viscous_friction_N_s_per_m < 220
    assert 18 < dyn.coulomb_friction_N < 23 and -4 < dyn.force_offset_N < -2
    pulses = scipy.io.loadmat(ROOT / "emps" / "DATA_EMPS_PULSES.mat")["pulses_N"].astype(float).reshape(-1)
    q = _emps_closed_loop(val, dyn, kp, kv, gtau, pulses)
    rms_mm = 1e3 * np.sqrt(np.mean((q - val.y[:, 0]) ** 2))
    assert rms_mm < 0.12                                    # measured 0.09 mm on a 0.25 m stroke
    # The closed loop reference -> position as a linear model, validated on the pulses record.
    m = ARX(2, 2, 1).fit(est.replace(u=est.u[:, 1:], input_names=("reference_position_m",))).model_
    c = compare(m, val.replace(u=val.u[:, 1:], input_names=("reference_position_m",)), mode="simulation")
    assert c.fit_percent[0] > 99.8                           # measured 99.89 %

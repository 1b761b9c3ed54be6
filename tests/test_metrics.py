"""Closed-loop figures of merit (tlw.design.metrics).

References:
- MATLAB ``stepinfo`` figures (MathWorks documentation of stepinfo, the example
  tf([1 5 5], [1 1.65 5 6.5 2]); the other systems as tabulated in python-control's
  control/tests/timeresp_test.py, which tests its ``step_info`` against them).
- Closed forms: first order 1 - exp(-t/tau) has rise time (10-90 %) tau ln 9, settling time
  (2 %) tau ln 50, IAE tau, ISE tau/2, ITAE tau^2; second order overshoot
  exp(-pi zeta / sqrt(1 - zeta^2)) at t_p = pi / (w_n sqrt(1 - zeta^2)) (Ogata, Modern Control
  Engineering, 5th ed., sec. 5-3).
- Margins: L = K / (s (s + 1)(s + 2)) has its phase crossover at sqrt(2) rad/s with
  |L| = K / 6 there (Routh: K < 6), so GM = 6 / K; the discrete integrator L = K / (z - 1)
  has |L| = K / (2 sin(theta / 2)), arg L = -(pi + theta) / 2 at theta = w T, so its gain
  crossover is theta_c = 2 asin(K / 2), PM = pi/2 - theta_c/2, GM = 2 / K at the Nyquist
  frequency, Ms = 2 / (2 - K) there and |T| = 1/sqrt(2) where 2 - 2 cos(theta) = K^2 / (1 - K).
- python-control's ``stability_margins`` (returnall=True, the allmargin analogue) and
  ``step_info`` as independent implementations.
"""

import math
import warnings

import control
import numpy as np
import pytest

from tlw.design.base import DesignError
from tlw.design.metrics import loop_margins, sensitivity_table, step_metrics


def _first_order(tau=0.5, dt=1e-3, t_end=10.0, t_step=0.0):
    t = np.arange(0.0, t_end + dt / 2, dt)
    y = np.where(t >= t_step, 1.0 - np.exp(-(t - t_step) / tau), 0.0)
    return t, y


# --- step metrics: closed forms -----------------------------------------------------------

@pytest.mark.parametrize("t_step", [0.0, 1.0])
def test_first_order_closed_forms(t_step):
    tau = 0.5
    t, y = _first_order(tau, t_end=10.0 + t_step, t_step=t_step)
    r = np.where(t >= t_step, 1.0, 0.0)
    m = step_metrics(t, y, r, step_time_s=t_step)
    # Linear interpolation of a crossing errs by ~dt^2/(8 tau) = 2.5e-7 s at dt = 1 ms.
    assert m.rise_time_s == pytest.approx(tau * math.log(9.0), abs=1e-6)
    assert m.settling_time_s == pytest.approx(tau * math.log(50.0), abs=1e-6)
    # Trapezoidal integrals: relative error ~dt^2 / (12 tau^2) = 3e-7; tail exp(-20) negligible.
    assert m.iae_m_s == pytest.approx(tau, rel=1e-5)
    assert m.ise_m2_s == pytest.approx(tau / 2, rel=1e-5)
    assert m.itae_m_s2 == pytest.approx(tau ** 2, rel=1e-5)
    # The final value (the mean of the last 5 %) is 1 - 4e-9: an "overshoot" of that size.
    assert m.overshoot_percent < 1e-6 and m.undershoot_percent == 0.0
    # The final 5 % of a 20 tau record is within exp(-19) = 6e-9 of 1.
    assert abs(m.offset_m) < 1e-8 and m.abs_offset_m == abs(m.offset_m)
    assert m.step_time_s == pytest.approx(t_step, abs=1e-12)


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_second_order_overshoot_and_peak_time(direction):
    zeta, wn = 0.3, 2.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.arange(0.0, 30.0, 1e-4)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    y0 = 5.0                           # an offset start: metrics are about the step, not zero
    m = step_metrics(t, y0 + direction * y, y0 + direction * np.ones_like(t))
    expected = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    # The sampled maximum misses the true one by ~(dt w_d)^2 / 2 * overshoot: below 1e-6 %.
    assert m.overshoot_percent == pytest.approx(expected, abs=1e-5)
    assert m.peak_time_s == pytest.approx(math.pi / wd, abs=1e-4)       # one sample
    assert m.peak_m == pytest.approx(y0 + direction * (1 + expected / 100), abs=1e-7)
    # The last 5 % of the record still rings at exp(-zeta w_n 28.5 s) = 4e-8.
    assert m.step_size_m == pytest.approx(direction, abs=1e-7)


# --- step metrics: MATLAB stepinfo figures ------------------------------------------------

# (system, T, y_initial, y_final, MATLAB figures, python-control's time tolerance = its ideal
# grid step for the system, since MATLAB evaluates on its own grid; amplitudes to 0.5 % as in
# python-control's test).
_MATLAB = [
    (control.tf([1, 5, 5], [1, 1.65, 5, 6.5, 2]), np.linspace(0, 90, 90001), None, 2.5,
     dict(rise_time_s=3.8456, settling_time_s=27.9762, overshoot_percent=7.4915, undershoot_percent=0.0,
          peak_m=2.6873, peak_time_s=8.0530), 0.121),
    (control.tf([-1, 1], [1, 1, 1]), np.linspace(0, 30, 30001), None, 1.0,
     dict(rise_time_s=1.242, settling_time_s=9.110, overshoot_percent=20.840, undershoot_percent=28.0,
          peak_m=1.208, peak_time_s=4.282), 0.251),
    # Feedthrough -1: MATLAB's stepinfo of a system takes y_initial = 0 (the rest state).
    (control.tf([-1, 1], [1, 1]), np.arange(0, 5, 1e-3), 0.0, 1.0,
     dict(rise_time_s=2.197, settling_time_s=4.605, overshoot_percent=0.0, undershoot_percent=100.0),
     0.138),
    (control.ss([[0.68, -0.34], [0.34, 0.68]], [[0.18], [0.04]], [[-1.12, -1.10]], [[0.06]], 0.2),
     np.arange(0, 4.6 + 1e-9, 0.2), 0.0, -0.5394,
     dict(rise_time_s=0.4, settling_time_s=2.8, overshoot_percent=24.6476, undershoot_percent=11.1224,
          peak_m=-0.6724, peak_time_s=1.0), 0.2),
]


@pytest.mark.parametrize("sys, t, y_init, y_final, ref, t_tol", _MATLAB,
                         ids=["matlab-doc", "kpos", "from-neg1", "discrete"])
def test_step_metrics_match_matlab_stepinfo(sys, t, y_init, y_final, ref, t_tol):
    y = control.step_response(sys, T=t).outputs
    m = step_metrics(t, y, np.ones_like(t), y_final=y_final, y_initial=y_init)
    for key, value in ref.items():
        if key.endswith("_s"):
            assert getattr(m, key) == pytest.approx(value, abs=t_tol), key
        elif value == 0.0:
            assert getattr(m, key) == 0.0, key
        else:
            assert getattr(m, key) == pytest.approx(value, rel=5e-3), key


def test_step_metrics_agree_with_python_control_step_info():
    sys = control.tf([-1, 1], [1, 1, 1])
    t = np.linspace(0, 30, 30001)
    y = control.step_response(sys, T=t).outputs
    m = step_metrics(t, y, 1.0, y_final=1.0)
    ref = control.step_info(y, T=t, yfinal=1.0)
    # Same samples, same extremum: equal to rounding.
    assert m.overshoot_percent == pytest.approx(ref["Overshoot"], rel=1e-12)
    assert m.undershoot_percent == pytest.approx(ref["Undershoot"], rel=1e-12)
    assert m.peak_m == pytest.approx(ref["Peak"], rel=1e-12)
    assert m.peak_time_s == pytest.approx(ref["PeakTime"], abs=1e-12)
    # python-control takes the first sample past a crossing, this module interpolates: the
    # two differ by less than one sample (1 ms).
    assert m.rise_time_s == pytest.approx(ref["RiseTime"], abs=1e-3)
    assert ref["SettlingTime"] - 1e-3 <= m.settling_time_s <= ref["SettlingTime"]


def test_control_effort_and_saturation_time():
    t = np.arange(0.0, 2.0 + 1e-12, 0.01)
    y = np.clip(t - 0.5, 0.0, 1.0)
    u = np.where(t < 1.0, 10.0, 2.0)
    m = step_metrics(t, y, np.where(t >= 0.5, 1.0, 0.0), u, step_time_s=0.5, command_limit_V=10.0)
    # u is held over each interval: from 0.5 s, 0.5 s at 10 V then 1.0 s at 2 V, exactly.
    assert m.control_energy_V2_s == pytest.approx(0.5 * 100 + 1.0 * 4, rel=1e-12)
    assert m.control_abs_V_s == pytest.approx(0.5 * 10 + 1.0 * 2, rel=1e-12)
    assert m.saturation_time_s == pytest.approx(0.5, rel=1e-12)
    no_u = step_metrics(t, y, 1.0, step_time_s=0.5)
    assert math.isnan(no_u.control_energy_V2_s) and math.isnan(no_u.saturation_time_s)


def test_unsettled_and_flat_records():
    t = np.linspace(0, 1, 101)
    growing = step_metrics(t, np.sin(40 * t) * t, 0.0, y_final=0.5)   # outside at the end
    assert math.isnan(growing.settling_time_s)
    flat = step_metrics(t, np.zeros_like(t), 0.0)
    assert math.isnan(flat.overshoot_percent) and math.isnan(flat.rise_time_s)
    assert flat.iae_m_s == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(t=[0, 1, 1, 2], y=[0, 1, 1, 1], r=1.0), "strictly increasing"),
    (dict(t=[0, 1, 2, 3], y=[0, 1, 1], r=1.0), "y: expected a finite 1-D array of 4 samples"),
    (dict(t=[0, 1, 2, 3], y=[0, 1, np.nan, 1], r=1.0), "y: expected a finite"),
    (dict(t=[0, 1, 2, 3], y=[0, 1, 1, 1], r=1.0, step_time_s=5.0), "step_time_s"),
])
def test_step_metrics_errors(kwargs, match):
    with pytest.raises(DesignError, match=match):
        step_metrics(**kwargs)


# --- loop margins -------------------------------------------------------------------------

s = control.tf("s")


@pytest.mark.parametrize("k", [1.0, 2.0])
def test_margins_third_order_closed_form(k):
    loop = k / (s * (s + 1) * (s + 2))
    m = loop_margins(loop)
    # Root-finding to 1e-14: the closed forms hold to rounding.
    assert m.gain_margin == pytest.approx(6.0 / k, rel=1e-9)
    assert m.gain_margin_dB == pytest.approx(20 * math.log10(6.0 / k), rel=1e-9)
    assert m.gain_margin_frequency_rad_per_s == pytest.approx(math.sqrt(2.0), rel=1e-9)
    # |L(jw)| = 1: w^2 (w^2 + 1)(w^2 + 4) = k^2, a cubic in w^2.
    w2 = max(r.real for r in np.roots([1, 5, 4, -k ** 2]) if abs(r.imag) < 1e-12 and r.real > 0)
    wc = math.sqrt(w2)
    pm = 90.0 - math.degrees(math.atan(wc) + math.atan(wc / 2))
    assert m.crossover_frequency_rad_per_s == pytest.approx(wc, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-9)
    assert m.delay_margin_s == pytest.approx(math.radians(pm) / wc, rel=1e-9)
    assert m.closed_loop_stable
    # Ms = 1 / min |1 + L|: python-control's stability margin, to its optimiser's accuracy.
    sm = control.stability_margins(loop)[2]
    assert m.peak_sensitivity == pytest.approx(1.0 / sm, rel=1e-6)


def test_margins_integrator_bandwidth_and_delay_margin():
    k = 3.0
    m = loop_margins(k / s, dt=0.01)
    # L = k/s: T = k/(s + k), -3 dB at k; PM 90 deg at w = k, DM = (pi/2)/k.
    assert m.bandwidth_rad_per_s == pytest.approx(k, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(90.0, abs=1e-9)
    assert m.delay_margin_s == pytest.approx(math.pi / 2 / k, rel=1e-9)
    assert m.delay_margin_samples == pytest.approx(math.pi / 2 / k / 0.01, rel=1e-9)
    assert math.isinf(m.gain_margin) and m.gain_margins == ()


def test_margins_discrete_integrator_closed_form():
    k, ts = 0.5, 0.01
    loop = control.tf([k], [1, -1], ts)
    m = loop_margins(loop)
    theta_c = 2 * math.asin(k / 2)
    pm = math.pi / 2 - theta_c / 2
    # Exact up to root-finding (1e-14) and rounding.
    assert m.crossover_frequency_rad_per_s == pytest.approx(theta_c / ts, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(math.degrees(pm), rel=1e-9)
    assert m.delay_margin_samples == pytest.approx(pm / theta_c, rel=1e-9)
    # The phase reaches -180 deg only at the Nyquist frequency (python-control 0.10 does not
    # report this crossing; allmargin does).
    assert m.gain_margin == pytest.approx(2 / k, rel=1e-12)
    assert m.gain_margin_frequency_rad_per_s == pytest.approx(math.pi / ts, rel=1e-12)
    assert m.peak_sensitivity == pytest.approx(2 / (2 - k), rel=1e-9)
    theta_bw = math.acos(1 - k ** 2 / (2 * (1 - k)))
    assert m.bandwidth_rad_per_s == pytest.approx(theta_bw / ts, rel=1e-9)
    assert m.sample_time_s == ts


def test_margins_all_crossings_match_python_control_continuous():
    # An integrator on a lightly damped mode (the valve-controlled axis under P control, at a
    # gain too high): three gain crossovers, one phase crossover, unstable.
    resonant = 2 / s * 26 ** 2 / (s ** 2 + 2 * 0.03 * 26 * s + 26 ** 2)
    # A conditionally stable loop: two phase crossovers (a gain-reduction margin below 1).
    conditional = 2000 * (s + 1) ** 2 / (s ** 3 * (s + 10) * (s + 50))
    for loop, stable in ((resonant, False), (conditional, True)):
        m = loop_margins(loop)
        gm, pm, sm, w180, wc, _ = control.stability_margins(loop, returnall=True)
        # Polynomial roots (python-control) against root-finding on the response (here).
        np.testing.assert_allclose(m.gain_margins, gm, rtol=1e-8)
        np.testing.assert_allclose(m.gain_margin_frequencies_rad_per_s, w180, rtol=1e-8)
        np.testing.assert_allclose(m.phase_margins_deg, pm, rtol=1e-8)
        np.testing.assert_allclose(m.crossover_frequencies_rad_per_s, wc, rtol=1e-8)
        assert m.closed_loop_stable is stable
        # The minima: GM of smallest |dB|, PM of smallest magnitude (as python-control).
        gm_min, pm_min = control.stability_margins(loop)[:2]
        assert m.gain_margin == pytest.approx(gm_min, rel=1e-8)
        assert m.phase_margin_deg == pytest.approx(pm_min, rel=1e-8)
        assert m.peak_sensitivity == pytest.approx(1 / np.min(sm), rel=1e-6)
    assert len(loop_margins(resonant).phase_margins_deg) == 3
    assert len(loop_margins(conditional).gain_margins) == 2


def test_margins_all_crossings_match_python_control_discrete():
    loop = control.c2d(2000 * (s + 1) ** 2 / (s ** 3 * (s + 10) * (s + 50)), 0.01)
    m = loop_margins(loop)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # python-control falls back to its FRD method here
        gm, pm, sm, w180, wc, _ = control.stability_margins(loop, returnall=True)
    # python-control interpolates a sampled response (FRD): agreement to ~1e-7.
    np.testing.assert_allclose(m.gain_margins, gm, rtol=1e-6)
    np.testing.assert_allclose(m.gain_margin_frequencies_rad_per_s, w180, rtol=1e-6)
    np.testing.assert_allclose(m.phase_margins_deg, pm, rtol=1e-6)
    np.testing.assert_allclose(m.crossover_frequencies_rad_per_s, wc, rtol=1e-6)
    assert m.delay_margins_samples == pytest.approx(
        [math.radians(p) / w / 0.01 for p, w in zip(pm, wc)], rel=1e-6)
    assert m.peak_sensitivity == pytest.approx(1 / np.min(sm), rel=1e-5)
    assert m.to_dict()["gain_margins"] == list(m.gain_margins)


def test_margins_crossing_at_zero_frequency():
    # L = -0.5 / (s + 1) is real and negative at w = 0: GM = 2 there (python-control and
    # allmargin report the same), and |L| < 1 everywhere: no phase margin.
    m = loop_margins(-0.5 / (s + 1))
    assert m.gain_margins == (2.0,) and m.gain_margin_frequencies_rad_per_s == (0.0,)
    assert m.phase_margins_deg == () and math.isinf(m.phase_margin_deg)
    assert m.closed_loop_stable          # the closed-loop pole at -0.5


def test_margins_errors():
    with pytest.raises(DesignError, match="SISO"):
        loop_margins(control.ss(-np.eye(2), np.eye(2), np.eye(2), 0))
    with pytest.raises(DesignError, match="dt: expected the sample time"):
        loop_margins(control.tf([1], [1, -1], True))
    with pytest.raises(DesignError, match="dt: expected the loop's sample time 0.01"):
        loop_margins(control.tf([1], [1, -1], 0.01), dt=0.02)


# --- sensitivity table --------------------------------------------------------------------

def test_sensitivity_table_relative_changes():
    t = np.linspace(0, 40, 40001)     # 20 tau of the slowest: final values to 2e-9
    rows = []
    for tau in (0.5, 1.0, 2.0):
        rows.append((tau, step_metrics(t, 1 - np.exp(-t / tau), 1.0)))
    table = sensitivity_table(rows, nominal=1.0, value_name="tau_s")
    assert table.index.name == "tau_s" and table.index.tolist() == [0.5, 1.0, 2.0]
    # Rise time is proportional to tau: -50 % and +100 % (to the interpolation's 1e-6).
    np.testing.assert_allclose(table["rise_time_s_change_percent"], [-50.0, 0.0, 100.0], atol=1e-3)
    assert table.loc[1.0, "rise_time_s"] == pytest.approx(math.log(9), abs=1e-5)
    assert table["overshoot_percent_change_percent"].isna().all()      # nominal 0: no relative change
    with pytest.raises(DesignError, match="nominal: expected one of the swept values"):
        sensitivity_table(rows, nominal=3.0)
    with pytest.raises(DesignError, match="results_by_value"):
        sensitivity_table([(1.0, "not metrics")])

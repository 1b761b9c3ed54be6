"""Tests of tlw.identify.preprocess against closed-form references: detrending a line, the
Butterworth magnitude, decimation of a two-tone signal, Savitzky-Golay exactness on polynomials
and its noise gain, the quantised-encoder velocity, delay recovery on known ARX systems, the
metadata trail and the validation messages."""

import json
import math

import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.preprocess import (DEFAULT_WINDOW_S, decimate, derivative, detrend,
                                     estimate_input_delay, lowpass, savgol_noise_gain,
                                     savgol_relative_bias, savgol_window, trim,
                                     with_derivatives)

FS = 1000.0
DT = 1.0 / FS


def _exp(u, y, dt=DT, **kw):
    return Experiment.from_arrays(u=u, y=y, dt_s=dt, input_names=("command_V",),
                                  output_names=("stroke_m",), **kw)


def _sine_exp(f_Hz, n=4000, amp=1.0, offset=0.0):
    t = np.arange(n) * DT
    x = offset + amp * np.sin(2 * np.pi * f_Hz * t)
    return _exp(x, x), t


# ---------------------------------------------------------------- detrend

def test_linear_detrend_of_a_line_leaves_zeros():
    t = np.arange(500) * DT + 3.0
    e = _exp(0.5 - 2.0 * t, 2.0 + 0.1 * t, t0_s=3.0)
    d = detrend(e, kind="linear")
    np.testing.assert_allclose(d.u, 0.0, atol=1e-12)   # round-off of values ~ 10
    np.testing.assert_allclose(d.y, 0.0, atol=1e-12)
    step = d.metadata["preprocessing"][-1]
    assert step["slopes_per_s"]["stroke_m"] == pytest.approx(0.1, rel=1e-12)   # round-off
    assert step["slopes_per_s"]["command_V"] == pytest.approx(-2.0, rel=1e-12)
    # the removed offset is the line's value at the mean time
    assert d.metadata["offsets"]["stroke_m"] == pytest.approx(2.0 + 0.1 * step["t_ref_s"], rel=1e-12)


def test_constant_detrend_offsets_restore_the_raw_data_and_accumulate():
    rng = np.random.default_rng(1)
    e = _exp(1.5 + rng.normal(size=300), 2.0 + rng.normal(size=300) * 1e-3)
    d = detrend(e)
    np.testing.assert_allclose(d.y.mean(), 0.0, atol=1e-15)   # round-off of values ~ 2e-3
    off = d.metadata["offsets"]
    np.testing.assert_allclose(d.u[:, 0] + off["command_V"], e.u[:, 0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(d.y[:, 0] + off["stroke_m"], e.y[:, 0], rtol=0, atol=1e-14)
    # a second pass on shifted data adds to the recorded offsets
    shifted = d.replace(y=d.y + 0.25)
    assert detrend(shifted).metadata["offsets"]["stroke_m"] == pytest.approx(off["stroke_m"] + 0.25,
                                                                             rel=1e-12)


def test_detrend_of_outputs_only_leaves_inputs():
    e = _exp(np.full(50, 3.0), np.arange(50.0))
    d = detrend(e, signals="outputs")
    np.testing.assert_array_equal(d.u, e.u)
    assert list(d.metadata["offsets"]) == ["stroke_m"]
    assert detrend(e, signals=["command_V"]).metadata["offsets"] == {"command_V": 3.0}


# ---------------------------------------------------------------- lowpass

def _gain(before, after, f_Hz, t):
    """Amplitude ratio of the f component (least squares on sin/cos), interior samples."""
    X = np.column_stack([np.sin(2 * np.pi * f_Hz * t), np.cos(2 * np.pi * f_Hz * t)])
    a, *_ = np.linalg.lstsq(X, after, rcond=None)
    b, *_ = np.linalg.lstsq(X, before, rcond=None)
    return np.hypot(*a) / np.hypot(*b)


@pytest.mark.parametrize("order", [2, 4])
def test_lowpass_gain_is_butterworth_squared(order):
    fc = 20.0
    e, t = _sine_exp(2 * fc, n=6000)
    f = lowpass(e, fc, order=order)
    s = slice(1000, 5000)      # away from the edge padding
    g = _gain(e.y[s, 0], f.y[s, 0], 2 * fc, t[s])
    # Reference: digital Butterworth by the bilinear transform, |H|^2 = 1 / (1 + r^(2N)) with
    # r = tan(pi f / fs) / tan(pi fc / fs) (Oppenheim & Schafer, 3rd ed., sec. 7.3); filtfilt
    # squares it.
    r = math.tan(math.pi * 2 * fc / FS) / math.tan(math.pi * fc / FS)
    assert g == pytest.approx(1.0 / (1.0 + r ** (2 * order)), rel=1e-3)  # LS fit on 4 s of a pure tone
    assert g < 1.0 / math.sqrt(1.0 + 2.0 ** (2 * order))                 # below analog single pass
    np.testing.assert_allclose(f.u, f.y)          # both sides filtered alike


def test_lowpass_passes_dc_exactly_and_filters_only_chosen_signals():
    e = _exp(np.full(400, 2.0), np.full(400, -1.25))
    f = lowpass(e, 30.0, signals="outputs")
    np.testing.assert_allclose(f.y, -1.25, rtol=0, atol=1e-12)   # DC gain 1 up to round-off
    np.testing.assert_array_equal(f.u, e.u)
    assert f.metadata["preprocessing"][-1]["signals"] == ["stroke_m"]


# ---------------------------------------------------------------- decimate

def test_decimate_keeps_a_low_sine_and_removes_a_high_one():
    n = 5000
    t = np.arange(n) * DT
    low = 2.0 + 0.01 * np.sin(2 * np.pi * 2.0 * t)
    high = 0.01 * np.sin(2 * np.pi * 130.0 * t)       # would alias to 30 Hz at 100 Hz
    e = _exp(low + high, low + high, metadata={"sample_rate_Hz": FS})
    d = decimate(e, 10)
    assert d.dt_s == pytest.approx(0.01, rel=1e-15) and d.n_samples == 500 and d.t0_s == e.t0_s
    assert d.metadata["sample_rate_Hz"] == pytest.approx(100.0)
    s = slice(20, -20)                                # away from the edge padding
    err = np.abs(d.y[s, 0] - low[::10][s]).max()
    # Butterworth 8 at 40 Hz, filtfilt: 2 Hz passes within 1e-20, 130 Hz is attenuated 85 dB;
    # 1e-6 of the 0.01 amplitudes leaves room for edge transients.
    assert err < 1e-6
    assert np.abs(e.y[::10][s, 0] - low[::10][s]).max() > 1e-3   # plain slicing keeps the alias
    np.testing.assert_allclose(decimate(e, 1).y, e.y)


# ---------------------------------------------------------------- derivatives

@pytest.mark.parametrize("polyorder", [3, 4])
def test_savgol_derivatives_are_exact_on_polynomials(polyorder):
    t = np.arange(800) * DT
    x = 1.0 + 2.0 * t - 3.0 * t ** 2 + 4.0 * t ** 3
    v = derivative(x, DT, 1, polyorder=polyorder)
    a = derivative(x[:, None], DT, 2, polyorder=polyorder)
    inner = slice(50, -50)          # away from the edge windows
    # exact for degree <= polyorder (Savitzky & Golay 1964): only round-off, ~1e-9 for a
    # 51-point fit differentiated twice at dt = 1 ms
    np.testing.assert_allclose(v[inner], 2.0 - 6.0 * t[inner] + 12.0 * t[inner] ** 2, rtol=1e-9)
    np.testing.assert_allclose(a[inner, 0], -6.0 + 24.0 * t[inner], rtol=1e-7, atol=1e-7)
    assert a.shape == (800, 1)


def test_savgol_velocity_beats_gradient_on_a_quantised_noisy_sine():
    # the stand's encoder: noise 0.2 um sigma, then rounded to 0.5 um steps, at 1 kHz
    rng = np.random.default_rng(7)
    t = np.arange(5000) * DT
    A, f = 2e-3, 2.0
    x_true = 2.0 + A * np.sin(2 * np.pi * f * t)
    v_true = A * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    q = 0.5e-6
    x = q * np.round((x_true + rng.normal(0, 0.2e-6, t.size)) / q)
    inner = slice(100, -100)        # both methods away from their edge formulas
    rms_sg = np.sqrt(np.mean((derivative(x, DT) - v_true)[inner] ** 2))
    rms_grad = np.sqrt(np.mean((np.gradient(x, DT) - v_true)[inner] ** 2))
    assert rms_grad / rms_sg >= 10.0        # the requirement
    # and both agree with the white-noise gains: sigma^2 = 0.2^2 + 0.5^2 / 12 um^2
    sigma = math.sqrt(0.2e-6 ** 2 + q ** 2 / 12)
    assert rms_grad == pytest.approx(math.sqrt(0.5) * sigma / DT, rel=0.1)   # 5000 samples
    assert rms_sg == pytest.approx(savgol_noise_gain(DEFAULT_WINDOW_S, DT) * sigma, rel=0.25)
    # (the S-G error averages only ~100 independent windows, hence the wider tolerance)


@pytest.mark.parametrize("order,polyorder", [(1, 2), (1, 3), (2, 2), (2, 3), (2, 4)])
def test_noise_gain_matches_the_filter_coefficients(order, polyorder):
    L = savgol_window(0.04, DT, polyorder)
    c = savgol_coeffs(L, polyorder, deriv=order, delta=DT)     # scipy, independent
    assert savgol_noise_gain(0.04, DT, order, polyorder) == pytest.approx(np.linalg.norm(c),
                                                                          rel=1e-9)  # round-off
    if order == 1 and polyorder == 2:     # closed form sqrt(3 / (m (m+1) (2m+1))) / dt
        m = (L - 1) // 2
        assert np.linalg.norm(c) == pytest.approx(math.sqrt(3 / (m * (m + 1) * (2 * m + 1))) / DT,
                                                  rel=1e-12)


@pytest.mark.parametrize("order,polyorder,power,const",
                         [(1, 2, 2, 10), (1, 3, 4, 504), (2, 3, 2, 14), (2, 4, 4, 792)])
def test_relative_bias_follows_the_documented_asymptotes(order, polyorder, power, const):
    T = 0.05       # half window [s]: m = 50 at 1 kHz
    w = 2 * np.pi * 2.0
    bias = savgol_relative_bias(2.0, 2 * T, DT, order, polyorder)
    # continuous-time limit of the LS fit (Legendre projection); m = 50 is within 5 % of it
    assert bias == pytest.approx((w * T) ** power / const, rel=0.05)


def test_with_derivatives_appends_rate_and_acceleration():
    e, t = _sine_exp(2.0, n=3000, amp=2e-3, offset=2.0)
    d = with_derivatives(e)
    assert d.output_names == ("stroke_m", "stroke_rate_m_per_s", "stroke_accel_m_per_s2")
    w = 2 * np.pi * 2.0
    inner = slice(100, -100)
    # relative biases at 2 Hz, T = 25 ms: (wT)^4/504 = 1.9e-5 (velocity), (wT)^2/14 = 7e-3 (accel)
    np.testing.assert_allclose(d.y[inner, 1], 2e-3 * w * np.cos(w * t[inner]), atol=2e-3 * w * 2.5e-5)
    np.testing.assert_allclose(d.y[inner, 2], -2e-3 * w ** 2 * np.sin(w * t[inner]),
                               atol=2e-3 * w ** 2 * 1e-2)
    np.testing.assert_array_equal(d.y[:, 0], e.y[:, 0])
    assert d.metadata["preprocessing"][-1]["window_samples"] == [51, 51]
    with pytest.raises(IdentificationError, match="output"):
        with_derivatives(d)                        # names exist already
    with pytest.raises(IdentificationError, match="output"):
        with_derivatives(e, output="pressure_Pa")


def test_derivative_of_an_experiment_uses_its_outputs_and_dt():
    e, _ = _sine_exp(1.0, n=500)
    np.testing.assert_array_equal(derivative(e), derivative(e.y, DT))
    with pytest.raises(IdentificationError, match="dt_s"):
        derivative(e, dt_s=0.002)


# ---------------------------------------------------------------- input delay

def _colored_input(rng, n):
    u = np.zeros(n)
    e = rng.normal(size=n)
    for k in range(1, n):                  # AR(1), pole 0.8: far from white
        u[k] = 0.8 * u[k - 1] + e[k]
    return u


def test_delay_of_an_integrating_fir_plant_is_found():
    rng = np.random.default_rng(3)
    n, d = 4000, 7
    u = _colored_input(rng, n)
    dy = np.zeros(n)
    dy[d:] = 0.5 * u[:-d]
    dy[d + 1:] += 0.3 * u[:-d - 1]
    dy[d + 2:] += 0.1 * u[:-d - 2]
    y = np.cumsum(dy) + rng.normal(0, 0.05, n)          # integrator plus sensor noise
    est = estimate_input_delay(_exp(u, y), max_delay_s=0.03)
    assert est.samples == d and est.seconds == pytest.approx(d * DT)
    assert est.first_significant_samples == d
    assert est.p_value < 1e-12 and est.confidence > 0.999
    assert est.lags.shape == est.correlations.shape == (31,)


def test_delay_of_a_stable_arx_plant_without_differencing():
    rng = np.random.default_rng(4)
    n, d = 4000, 7
    u = _colored_input(rng, n)
    y = np.zeros(n)
    e = rng.normal(0, 0.5, n)
    for k in range(d, n):                  # y(t) = 0.7 y(t-1) + u(t-7) + e(t)
        y[k] = 0.7 * y[k - 1] + u[k - d] + e[k]
    est = estimate_input_delay(_exp(u, y), 0.03, difference=False)
    assert est.samples == d and est.p_value < 1e-12


def test_no_delay_is_claimed_for_an_unrelated_output():
    rng = np.random.default_rng(5)
    u, y = _colored_input(rng, 3000), np.cumsum(rng.normal(size=3000))
    est = estimate_input_delay(_exp(u, y), 0.03)
    # under the null the Bonferroni p-value is uniform-or-larger: seed 5 gives no false alarm
    assert est.p_value > 0.01 and est.first_significant_samples is None


# ---------------------------------------------------------------- trim, split, metadata

def test_trim_drops_the_start_and_moves_t0():
    e = _exp(np.arange(100.0), np.arange(100.0), t0_s=1.0)
    tr = trim(e, 0.0105, 0.05)
    assert tr.n_samples == 39 and tr.u[0, 0] == 11.0 and tr.t0_s == pytest.approx(1.011)
    assert trim(e, 0.01).n_samples == 90
    ests, vals = zip(*(x.split(0.5) for x in (e, tr)))
    assert [x.n_samples for x in ests] == [50, 20] and [x.n_samples for x in vals] == [50, 19]


def test_steps_are_recorded_in_order_and_the_input_is_not_changed():
    rng = np.random.default_rng(0)
    raw = _exp(rng.normal(size=2000), 2.0 + rng.normal(size=2000),
               metadata={"preprocessing": [{"step": "acquired"}]})
    u0, y0 = raw.u.copy(), raw.y.copy()
    out = with_derivatives(decimate(lowpass(detrend(trim(raw, 0.1)), 100.0), 2))
    steps = [s["step"] for s in out.metadata["preprocessing"]]
    assert steps == ["acquired", "trim", "detrend", "lowpass", "decimate", "with_derivatives"]
    json.dumps(out.metadata["preprocessing"])      # plain JSON for model files
    json.dumps(out.metadata["offsets"])
    np.testing.assert_array_equal(raw.u, u0)
    np.testing.assert_array_equal(raw.y, y0)
    assert [s["step"] for s in raw.metadata["preprocessing"]] == ["acquired"]
    assert "offsets" not in raw.metadata


# ---------------------------------------------------------------- bad settings

_E = _exp(np.random.default_rng(2).normal(size=200), np.arange(200.0))


@pytest.mark.parametrize("call,setting", [
    (lambda: detrend(_E, kind="quadratic"), "kind"),
    (lambda: detrend(_E, signals="all"), "signals"),
    (lambda: detrend(_E, signals=["pressure_Pa"]), "signals"),
    (lambda: lowpass(_E, 500.0), "cutoff_Hz"),
    (lambda: lowpass(_E, -1.0), "cutoff_Hz"),
    (lambda: lowpass(_E, 10.0, order=0), "order"),
    (lambda: lowpass(_E.window(0, 10), 10.0), "samples"),
    (lambda: decimate(_E, 0), "factor"),
    (lambda: decimate(_E, 2.5), "factor"),
    (lambda: decimate(_E, 150), "factor"),
    (lambda: derivative(_E.y, DT, order=3), "order"),
    (lambda: derivative(_E.y, DT, polyorder=1, order=2), "polyorder"),
    (lambda: derivative(_E.y, DT, window_s=0.002), "window_s"),
    (lambda: derivative(_E.y, DT, window_s=1.0), "window_s"),
    (lambda: derivative(_E.y), "dt_s"),
    (lambda: estimate_input_delay(_E, 0.0), "max_delay_s"),
    (lambda: estimate_input_delay(_E, 1.0), "max_delay_s"),
    (lambda: estimate_input_delay(_E, 0.01, ar_order=-1), "ar_order"),
    (lambda: estimate_input_delay(_E, 0.01, input="x"), "input"),
    (lambda: estimate_input_delay(_E, 0.01, alpha=1.5), "alpha"),
    (lambda: estimate_input_delay(_E.replace(u=np.ones(200)), 0.01), "input"),
    (lambda: trim(_E, -1.0), "start_s"),
    (lambda: trim(_E, 0.1, 0.1), "stop_s"),
    (lambda: trim(_E, 0.1, float("nan")), "stop_s"),
    (lambda: trim(_E, 0.1, 0.1005), "stop_s"),      # less than 2 samples
])
def test_bad_settings_raise_with_the_setting_named(call, setting):
    with pytest.raises(IdentificationError, match=setting):
        call()

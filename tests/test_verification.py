"""Linear laws of the controllers, their verification on the plant's linearisations, the plots.

References: the balanced disk margin alpha = 1 / max_w |S - 1/2| (Seiler, Packard & Gahinet,
"An introduction to disk margins", IEEE Control Systems Magazine 40(5), 2020), whose closed
forms for k/(s(s+1)) and k/(z-1) are derived in the tests' docstrings.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import control
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tlw.design.base import MEASURED, Controller, DeadZoneCompensation, DesignError
from tlw.design.catalogue import build_controller
from tlw.design.metrics import loop_margins
from tlw.design.loopplots import (plot_loop_bode, plot_loop_views, plot_nyquist,
                                  plot_sensitivities)
from tlw.design.mpc import MPC
from tlw.design.pid import PID
from tlw.design.pid_tuning import tune_pid
from tlw.design.plant_model import DesignModel, design_model_from_plant
from tlw.design import verification
from tlw.design.statefb import StateFeedback
from tlw.design.verification import (MarginTargets, OperatingPointSpec, PlantVerification,
                                     default_operating_points, disk_margin, verify_on_plant)
from tlw.plant.params import load_params

OP = np.array([2.0, 4.0e6, 5.0e6])     # stroke [m], pressures [Pa] of the law tests


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def dm(params):
    return design_model_from_plant(params)


@pytest.fixture(scope="module")
def pi_verification(params, dm):
    pi = build_controller("pi", dm)
    return pi, verify_on_plant(pi, params, design_model=dm, name="pi")


# ------------------------------------------------------------------ disk margin


@pytest.mark.parametrize("k", [0.5, 1.0, 4.0])
def test_disk_margin_closed_form_continuous(k):
    """L = k/(s(s+1)): |S - 1/2|^2 = 1/4 (1 + 4 k x / ((k - x)^2 + x)), x = w^2, largest at
    x = k, so alpha = 2 / sqrt(1 + 4k) at w = sqrt(k); the disk phase margin 2 atan(alpha/2)."""
    dm = disk_margin(control.tf([k], [1.0, 1.0, 0.0]))
    alpha = 2.0 / math.sqrt(1.0 + 4.0 * k)
    # 1e-7: the peak is refined to ~1e-5 in frequency, alpha's error is second order in it.
    assert dm.alpha == pytest.approx(alpha, rel=1e-7)
    assert dm.frequency_rad_per_s == pytest.approx(math.sqrt(k), rel=1e-3)   # flat maximum
    assert dm.phase_margin_deg == pytest.approx(math.degrees(2 * math.atan(alpha / 2)), rel=1e-7)
    lo, hi = dm.gain_range
    assert lo * hi == pytest.approx(1.0, rel=1e-12)        # balanced: symmetric in dB
    assert hi == pytest.approx((1 + alpha / 2) / (1 - alpha / 2), rel=1e-6)


def test_disk_margin_closed_form_discrete():
    """L = k/(z-1): S - 1/2 = (z - 1 - k) / (2 (z - 1 + k)), on the unit circle largest at
    z = -1: (2 + k)/(2 (2 - k)), so alpha = 2 (2 - k)/(2 + k) at the Nyquist frequency."""
    k, ts = 0.5, 0.01
    dm = disk_margin(control.tf([k], [1.0, -1.0], ts))
    assert dm.alpha == pytest.approx(2 * (2 - k) / (2 + k), rel=1e-9)     # the grid ends at pi/T
    assert dm.frequency_rad_per_s == pytest.approx(math.pi / ts, rel=1e-12)


def test_disk_margin_integrator_is_two():
    """L = 1/s: S - 1/2 = (s - 1)/(2 (s + 1)) is all-pass of gain 1/2: alpha = 2 (any gain
    increase, gain reductions down to 0)."""
    dm = disk_margin(control.tf([1.0], [1.0, 0.0]))
    assert dm.alpha == pytest.approx(2.0, rel=1e-9)    # all-pass: exact at every frequency
    lo, hi = dm.gain_range
    assert lo < 1e-12 and hi > 1e12      # 0 and inf up to alpha's rounding below 2


def test_disk_margin_rejects_mimo():
    with pytest.raises(DesignError, match="SISO"):
        disk_margin(control.ss(-np.eye(2), np.eye(2), np.eye(2), 0))


# ------------------------------------------------------------------ measurement laws


def _law_error(controller, law, amp_m, seed, n=300):
    """max |step() - law| [V] on a random sequence around OP (first sample at OP: the
    controllers' first-sample initialisation is then the law's zero state)."""
    rng = np.random.default_rng(seed)
    w = np.zeros((n, 4))
    w[1:, :2] = amp_m * rng.standard_normal((n - 1, 2))
    w[1:, 2:] = 3e3 * rng.standard_normal((n - 1, 2))
    controller.reset()
    u = np.array([controller.step(OP[0] + w[k, 0], OP + w[k, 1:]) for k in range(n)])
    y = control.forced_response(law, T=np.arange(n) * law.dt, U=w.T).outputs
    assert np.max(np.abs(u)) < 0.9 * controller.command_limit_V          # never saturates
    return float(np.max(np.abs(u - np.asarray(y).reshape(-1))))


def _loop_gap(loop_a, loop_b, ts):
    z = np.exp(1j * np.logspace(-1, math.log10(math.pi / ts), 30) * ts)
    a, b = np.asarray(loop_a(z)), np.asarray(loop_b(z))
    return float(np.max(np.abs(a - b) / np.abs(a)))


def test_pid_measurement_law_matches_step(dm):
    pid = PID(3.4, 1.7, 0.06, sample_time_s=1e-3, setpoint_weight_b=0.7, setpoint_weight_c=0.3)
    law = pid.measurement_law()
    assert law.dt == pid.sample_time_s and law.input_labels == ["reference_m", *MEASURED]
    assert _law_error(pid, law, 1e-4, seed=1) < 1e-9                       # rounding only
    # Against the error-form transfer function: u = C (r - y) for b = c = 1.
    pid1 = PID(3.4, 1.7, 0.06, sample_time_s=1e-3)
    assert _loop_gap(-pid1.measurement_law()[:, 1], pid1.to_tf(), 1e-3) < 1e-9


def test_catalogue_pi_law_with_dead_zone_subtracted(dm):
    """The catalogue PI compensates the dead zone: step() minus the compensation is the law."""
    pi = build_controller("pi", dm)
    dz = pi.dead_zone
    rng = np.random.default_rng(3)
    n = 200
    w = np.zeros((n, 4))
    w[1:, :2] = 2e-2 * rng.standard_normal((n - 1, 2))
    pi.reset()
    u = np.array([pi.step(OP[0] + w[k, 0], OP + w[k, 1:]) for k in range(n)])
    assert np.max(np.abs(u)) < 0.5 * pi.command_limit_V                   # never saturates
    law = control.forced_response(pi.measurement_law(), T=np.arange(n) * 1e-3, U=w.T).outputs
    # The inverse of DeadZoneCompensation: the shift outside, the ramp inside +-threshold.
    outside = np.abs(u) >= dz.threshold_V + dz.width_V
    v = np.where(outside, u - np.copysign(dz.width_V, u), u / (1.0 + dz.width_V / dz.threshold_V))
    assert np.max(np.abs(v - np.asarray(law).reshape(-1))) < 1e-9          # rounding only


@pytest.mark.parametrize("method,reference,measured", [
    ("place", "model", MEASURED[:1]), ("lqr", "model", MEASURED[:1]),
    ("lqr", "direct", MEASURED), ("place", "direct", MEASURED[:1])])
def test_statefb_measurement_law_matches_step(dm, method, reference, measured):
    sf = StateFeedback(dm, method=method, reference=reference, measured=measured,
                       dead_zone=False, operating_point=OP)
    law = sf.measurement_law()
    # 1e-9 V: the law and step() round differently in the 1e7 Pa pressure coordinates.
    assert _law_error(sf, law, 1e-5, seed=2) < 1e-9
    if measured == MEASURED[:1]:
        # Two independent statements of the same loop (loop_transfer builds it separately).
        assert _loop_gap(sf.loop_transfer(dm), -control.series(dm.sys_d, law[:, 1]), 1e-3) < 1e-9


@pytest.mark.parametrize("offset_free", ["disturbance", "integral"])
def test_mpc_measurement_law_matches_step(dm, offset_free):
    # Without the move profile: a nonlinear reference generator in front of the law.
    mpc = MPC(dm, horizon=20, dead_zone=False, operating_stroke_m=OP[0], offset_free=offset_free,
              move_limits=None)
    law = mpc.measurement_law()
    assert _law_error(mpc, law, 1e-6, seed=4) < 1e-9                       # rounding only
    assert set(mpc.status_log_) == {"unconstrained"}     # the QP's unconstrained solution
    assert _loop_gap(mpc.loop_transfer(dm), -control.series(dm.sys_d, law[:, 1]), 1e-3) < 1e-9


# ------------------------------------------------------------------ verification


def test_catalogue_pi_is_stable_at_every_plant_point(pi_verification, params):
    pi, v = pi_verification
    assert isinstance(v, PlantVerification)
    assert [p.label for p in v.plant_points] == [s.label for s in default_operating_points(params)]
    for p in v.points:
        assert p.closed_loop_stable and p.spectral_radius < 1.0, p.label
        for value in (p.gain_margin_dB, p.phase_margin_deg, p.delay_margin_s, p.disk.alpha,
                      p.peak_sensitivity, p.peak_complementary):
            assert math.isfinite(value) and value != 0.0, p.label
        # Two grids, one peak: loop_margins' own refined max |S| (1e-6: both refine a smooth max).
        assert p.peak_sensitivity == pytest.approx(loop_margins(p.loop).peak_sensitivity, rel=1e-6)
        # The disk is inside the classical margins: it allows gain AND phase together.
        assert p.disk.gain_margin_dB <= abs(p.gain_margin_dB) + 1e-9, p.label
        assert p.disk.phase_margin_deg <= abs(p.phase_margin_deg) + 1e-9, p.label
    # The design model is the plant's holding point at mid-stroke: the same loop.
    d, hold = v.design_point, v.plant_points[1]
    assert hold.label == "hold 2 m"
    assert d.gain_margin_dB == pytest.approx(hold.gain_margin_dB, abs=1e-3)   # two realisations
    # The tuning's own targets (6 dB and its phase margin) are what the design point shows.
    assert d.gain_margin_dB == pytest.approx(6.0, abs=1e-3)
    assert d.phase_margin_deg == pytest.approx(pi.tuning_.target_phase_margin_deg, abs=1e-3)
    # Moving points sit at a constant speed, the extending one faster (larger piston area).
    ext, ret = (p for p in v.plant_points if p.label.startswith(("extend", "retract")))
    assert ext.stroke_rate_m_per_s > 0.01 > -0.01 > ret.stroke_rate_m_per_s
    d = v.to_dict()
    assert d["points"][0]["kind"] == "design_model" and "loop" not in d["points"][0]


def test_design_on_a_wrong_model_fails_on_the_plant(params, dm):
    """A PI tuned on a model whose valve gain is 0.4x the plant's passes its own model (it is
    tuned to it) and is 2.5x too aggressive on the plant: GM 6 dB - 8 dB, unstable."""
    wrong_c = 0.4 * dm.sys_c
    wrong = DesignModel(wrong_c, control.c2d(wrong_c, dm.sample_time_s, "zoh"), dm.sample_time_s,
                        params, dm.operating_stroke_m, "valve gain 0.4x")
    pi = tune_pid(wrong, kind="pi", dead_zone=DeadZoneCompensation(dm.dead_zone_V))
    pts = (OperatingPointSpec("hold 2 m", 2.0), OperatingPointSpec("extend 2 m", 2.0, 0.5))
    v = verify_on_plant(pi, params, operating_points=pts, design_model=wrong)
    assert v.design_point.passed and not v.passed
    hold = v.plant_points[0]
    assert not hold.closed_loop_stable and hold.spectral_radius > 1.0
    assert hold.feedback_spectral_radius > 1.0       # the loop itself, not a reference path
    assert any(f.startswith("hold 2 m: closed loop unstable (pole at |z| = 1.0") for f in v.failures)
    # The phase crossover is the plant's; the gain is 2.5x: 6 dB - 20 log10(2.5) = -1.96 dB.
    assert hold.gain_margin_dB == pytest.approx(6.0 - 20 * math.log10(2.5), abs=1e-3)


def test_targets_decide_the_verdict(params, dm):
    pi = build_controller("pi", dm)
    pts = (OperatingPointSpec("hold 2 m", 2.0),)
    assert verify_on_plant(pi, params, operating_points=pts).passed        # exactly 6 dB
    strict = verify_on_plant(pi, params, operating_points=pts,
                             targets=MarginTargets(gain_margin_dB=7.0))
    assert not strict.passed and "gain margin 6.00 dB" in strict.failures[0]


def test_reference_path_modes_are_told_apart_from_the_loop(params, dm):
    """A law whose reference-only state is unstable: the feedback loop is the PI's (stable),
    the whole interconnection is not, and the verdict says which."""
    pi = build_controller("pi", dm)
    k = pi.measurement_law()

    class WithReferenceDrift(Controller):
        def _step(self, reference_m, measurement):
            raise NotImplementedError

        def _reset(self):
            pass

        def measurement_law(self):
            drift = control.ss([[1.01]], [[1.0, 0.0, 0.0, 0.0]], [[1e-3]], [[0.0] * 4], k.dt)
            return control.parallel(k, drift)

    v = verify_on_plant(WithReferenceDrift(1e-3), params,
                        operating_points=(OperatingPointSpec("hold 2 m", 2.0),))
    p = v.plant_points[0]
    assert not p.closed_loop_stable and p.spectral_radius == pytest.approx(1.01, rel=1e-12)
    assert p.feedback_spectral_radius < 1.0
    assert v.failures == ("hold 2 m: reference path unstable (pole at |z| = 1.01 in states of "
                          "the law that the measurements do not reach; the feedback loop is "
                          "stable)",)


def test_controller_without_a_law_is_refused(params):
    class Bang(Controller):
        def _step(self, reference_m, measurement):
            return math.copysign(1.0, reference_m - measurement[0])

        def _reset(self):
            pass

    with pytest.raises(DesignError, match="measurement_law"):
        verify_on_plant(Bang(1e-3), params)
    with pytest.raises(DesignError, match="strokes_m"):
        default_operating_points(params, strokes_m=(3.0,))


# ------------------------------------------------------------------ plots


def test_plots_render_with_named_axes(pi_verification):
    _, v = pi_verification
    fig = plot_loop_views(v)
    assert isinstance(fig, Figure)
    labels = {(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes}
    assert ("", "|L| [dB]") in labels
    assert ("frequency [rad/s]", "phase [deg]") in labels
    assert ("Re L [-]", "Im L [-]") in labels
    assert ("frequency [rad/s]", "|S| [dB]") in labels and ("frequency [rad/s]", "|T| [dB]") in labels
    mag = next(ax for ax in fig.axes if ax.get_ylabel() == "|L| [dB]")
    traces = [ln.get_label() for ln in mag.get_lines() if not ln.get_label().startswith("_")]
    assert len(traces) == len(v.points) and "design model" in traces
    nyq = next(ax for ax in fig.axes if ax.get_ylabel() == "Im L [-]")
    assert any("target disk" in p.get_label() for p in nyq.patches)
    for plot in (plot_loop_bode, plot_nyquist, plot_sensitivities):
        assert isinstance(plot(v), Figure)
    fig.canvas.draw()     # renders (Agg) without error
    # Its margins are fixed: every panel with its tick and axis labels inside the figure, and
    # no two panels' labelled boxes overlapping.
    renderer = FigureCanvasAgg(fig).get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes]
    for box in boxes:
        assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= fig.bbox.x1 and box.y1 <= fig.bbox.y1
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b)


# ------------------------------------------------------------------ batched evaluation


def _reference_disk_margin(loop, omega):
    """The disk margin from python-control's own control.disk_margins (one dense solve per
    frequency), refined as verification.disk_margin refines it."""
    loop = control.ss(loop)

    def inv_alpha(ws):
        dm, _, _ = control.disk_margins(loop, np.asarray(ws, float), skew=0.0, returnall=True)
        return 1.0 / np.asarray(dm, float)

    w = np.asarray(omega, float)
    w_pk, peak = verification._refine(inv_alpha, w, int(np.argmax(inv_alpha(w))))
    return 1.0 / peak, w_pk


def _figures(v):
    return [(p.label, p.spectral_radius, p.feedback_spectral_radius, p.gain_margin_dB,
             p.gain_margin_frequency_rad_per_s, p.phase_margin_deg, p.crossover_frequency_rad_per_s,
             p.delay_margin_s, p.disk.alpha, p.disk.frequency_rad_per_s, p.peak_sensitivity,
             p.peak_sensitivity_frequency_rad_per_s, p.peak_complementary,
             p.peak_complementary_frequency_rad_per_s) for p in v.points]


def test_batched_response_is_python_controls(pi_verification):
    """The batched solve gives python-control's per-frequency response, a pole included."""
    _, v = pi_verification
    loop = v.plant_points[0].loop
    plain = control.StateSpace(loop)
    w = verification.frequency_grid(loop)
    fast = verification.loop_response(loop, w)
    slow = np.asarray(control.frequency_response(plain, w).complex).reshape(-1)
    # 1e-14: the same LAPACK gesv per frequency; only C x may be summed in another order.
    np.testing.assert_allclose(fast, slow, rtol=1e-14, atol=0)
    # z = 1 is a pole (the PI's and the cylinder's integrators): inf, as python-control says.
    with np.errstate(all="ignore"):
        at_pole = loop(np.array([1.0, 1.0]), warn_infinite=False)
    assert np.all(np.isinf(at_pole))


@pytest.mark.parametrize("name", ["pi", "statefb", "deadbeat"])
def test_figures_match_python_controls_path(params, dm, name, monkeypatch):
    """verify_on_plant against the path it replaces: python-control's response (a dense solve
    per frequency), control.disk_margins, and the loop with the whole law (the state
    feedback's reference model, the dead-beat's ~140-state staircase included, the latter
    reduced at each point) rather than the part of the law its measurements reach."""
    pts = (OperatingPointSpec("hold 2 m", 2.0), OperatingPointSpec("extend 2 m", 2.0, 0.5))
    controller = build_controller(name, dm)
    fast = verify_on_plant(controller, params, operating_points=pts, design_model=dm)
    with monkeypatch.context() as mp:
        mp.setattr(verification, "batched_system", lambda sys: control.StateSpace(control.ss(sys)))
        mp.setattr(verification, "_open_loop", lambda g, k_y, _: verification._analysis_loop(
            -control.series(g, k_y)))
        mp.setattr(verification, "_LINEAR_CACHE", OrderedDict())
        slow = verify_on_plant(controller, params, operating_points=pts, design_model=dm)
    assert all(not isinstance(p.loop, verification._BatchedStateSpace) for p in slow.points)
    for p in slow.points:
        alpha, w_pk = _reference_disk_margin(p.loop, verification.frequency_grid(p.loop))
        assert (p.disk.alpha, p.disk.frequency_rad_per_s) == pytest.approx((alpha, w_pk), rel=1e-12)
    # 1e-9: the same arithmetic for the PI; for the others two realisations of one loop,
    # which differ in rounding only (<= 5e-13 measured on all seven plant points).
    for a, b in zip(_figures(fast), _figures(slow)):
        assert a[0] == b[0]
        assert a[1:] == pytest.approx(b[1:], rel=1e-9), a[0]
    assert fast.failures == slow.failures


def test_linearisations_are_shared_between_controllers(params, dm, monkeypatch):
    """Two controllers verified in one process linearise each plant point once; the cache is
    bounded and hands out fresh systems."""
    calls = []
    real = verification.linearise

    def counting(*args, **kwargs):
        calls.append(args[1:3])
        return real(*args, **kwargs)

    monkeypatch.setattr(verification, "linearise", counting)
    monkeypatch.setattr(verification, "_LINEAR_CACHE", OrderedDict())
    pts = (OperatingPointSpec("hold 2 m", 2.0), OperatingPointSpec("extend 2 m", 2.0, 0.5))
    first = verify_on_plant(build_controller("pi", dm), params, operating_points=pts)
    verify_on_plant(build_controller("pid", dm), params, operating_points=pts)
    assert sorted(calls) == [(2.0, 0.0), (2.0, 0.5)]
    g1, _ = verification._plant_model(params, pts[0], "compensated", {})
    a00 = float(g1.A[0, 0])
    g1.A[0, 0] = 1e9                                   # a caller's change stays its own
    g2, _ = verification._plant_model(params, pts[0], "compensated", {})
    assert g2.A[0, 0] == a00 and len(calls) == 2
    # A payload changes the key: linearised anew.
    verify_on_plant(build_controller("pi", dm), params.with_load(payload_kg=5.0),
                    operating_points=pts[:1])
    assert len(calls) == 3
    for k in range(verification._LINEAR_CACHE_SIZE + 5):
        verification._linearised(params, 1.5 + 0.01 * k, 0.0, "compensated")
    assert len(verification._LINEAR_CACHE) == verification._LINEAR_CACHE_SIZE
    assert first.passed == verify_on_plant(build_controller("pi", dm), params,
                                           operating_points=pts).passed

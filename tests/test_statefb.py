"""State feedback with integral action and observers (tlw.design.statefb).

References: Franklin, Powell & Workman, Digital Control of Dynamic Systems, 3rd ed. 1998,
ch. 8 (Ackermann's formula, dead-beat control of the double integrator, integral control,
the current estimator and the separation principle); Kautz, Nichols & Van Dooren, "Robust pole
assignment in linear state feedback", Int. J. Control 41, 1985 (scipy's place_poles);
Anderson & Moore, Optimal Control: Linear Quadratic Methods, 1990, ch. 2-3 (the DARE, the
optimal cost x0' P x0 of the closed loop); Simon, Optimal State Estimation, 2006, ch. 7
(steady-state Kalman filter, its error covariance).
"""

import json

import numpy as np
import pytest
import scipy.linalg

from tlw.design.base import MEASURED, DesignError
from tlw.design.plant_model import design_model_from_plant
from tlw.design.statefb import (KalmanObserver, StateFeedback, ackermann_gain, augment, balance_system,
                                bryson_weights, default_poles, lqr_gains, place_gains)
from tlw.plant import load_params
from tlw.plant.integrate import make_stepper
from tlw.plant.layout import pack
from tlw.plant.operating import steady_state

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)                 # 1 ms, the stand's rate
A, B, C = (np.asarray(m, float) for m in (DM.sys_d.A, DM.sys_d.B, DM.sys_d.C))
TS = DM.sample_time_s
OP = np.array([2.0, 5.0e6, 3.0e6])                   # an operating point: stroke [m], p1, p2 [Pa]


def _closed_loop(ctrl, step_m, n, offset_V=0.0):
    """The controller on the linear model sys_d; measurement = OP + [y, p1, p2] deviations.
    ``offset_V`` is an input disturbance (a valve offset the model does not know)."""
    x = np.zeros(4)
    y, u = np.empty(n), np.empty(n)
    for k in range(n):
        y[k] = C[0] @ x
        u[k] = ctrl.step(OP[0] + step_m, OP + np.r_[y[k], x[2], x[3]])
        x = A @ x + B[:, 0] * (u[k] + offset_V)
    return y, u


def test_ackermann_gives_the_dead_beat_gain_of_the_double_integrator():
    # Double integrator at T = 0.1 s: the dead-beat gain is K = [1/T^2, 3/(2T)] (Franklin et
    # al., ch. 8): det(zI - A + BK) = z^2 + (K1 T^2/2 + K2 T - 2) z + (K1 T^2/2 - K2 T + 1).
    T = 0.1
    a = np.array([[1.0, T], [0.0, 1.0]])
    b = np.array([[T * T / 2], [T]])
    k = ackermann_gain(a, b, [0.0, 0.0])
    np.testing.assert_allclose(k, [1 / T ** 2, 1.5 / T], rtol=1e-12)  # a few float operations
    m = a - b @ k[None, :]
    assert np.abs(m @ m).max() < 1e-12 * np.abs(m).max() ** 2         # nilpotent: round-off


@pytest.mark.parametrize("which", ["default", "random"])
def test_place_puts_the_poles_where_asked(which):
    if which == "default":
        poles = default_poles(DM)
    else:
        rng = np.random.default_rng(7)
        rad, ang = rng.uniform(0.9, 0.99, 2), rng.uniform(0.01, 0.2, 2)
        pair = rad * np.exp(1j * ang)
        # Four random poles; the nearly uncontrollable pressure-sum mode stays on its zero (moving
        # it costs gains of 1e6 V/MPa and leaves an ill-conditioned problem, 5e-6 accuracy).
        poles = np.r_[pair, pair.conj(), default_poles(DM)[-1]]
    g = place_gains(DM, poles)
    aa, ba = augment(A, B, C, TS)
    got = np.linalg.eigvals(aa - ba @ g.augmented[None, :])
    # 1e-8: placement error is round-off times the eigenvector condition (measured ~1e-10);
    # the eigenvalues are computed from the physical (unbalanced) matrices, with LAPACK's own
    # balancing.
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(poles), rtol=0, atol=1e-8)


def test_place_and_ackermann_agree():
    # Two independent placements (scipy's robust method on the balanced system, Ackermann in
    # Hessenberg form): for one input the gain is unique, so they must agree.
    dm = DM.with_sample_time(0.01)
    poles = default_poles(dm)
    g = place_gains(dm, poles)
    a, b, c = (np.asarray(m, float) for m in (dm.sys_d.A, dm.sys_d.B, dm.sys_d.C))
    aa, ba = augment(a, b, c, 0.01)
    t = balance_system(aa, ba, np.hstack([c, [[0.0]]]))
    k = ackermann_gain(aa * t / t[:, None], ba / t[:, None], poles) / t
    np.testing.assert_allclose(k, g.augmented, rtol=1e-6)  # conditioning of the placement problem


def test_default_poles_put_the_pressure_sum_mode_onto_its_zero():
    # The slow mode (about -0.345 rad/s) is nearly cancelled by a zero (design model docstring);
    # the default places it exactly on that zero and leaves everything else to the Bessel pattern.
    poles = default_poles(DM)
    s = np.log(poles.astype(complex)) / TS
    slow = s[np.argmin(np.abs(s))]
    assert abs(slow.real + 0.345) < 0.005 and slow.imag == 0    # design model: ~ -0.345
    fast = np.sort(np.abs(s))[1:]
    assert np.all((fast > 20) & (fast < 60))                    # Bessel at 30 rad/s


def test_lqr_gain_solves_the_riccati_equation_and_is_optimal():
    g = lqr_gains(DM)
    q, r = bryson_weights(DM)
    aa, ba = augment(A, B, C, TS)
    t = balance_system(aa, ba, np.hstack([C, [[0.0]]]))
    a_s, b_s, q_s = aa * t / t[:, None], ba / t[:, None], q * np.outer(t, t)
    k_s = g.augmented * t
    # The closed loop's cost matrix X from an independent algorithm (a Lyapunov equation) is
    # the DARE solution P, and the gain formula holds with it (Anderson & Moore, ch. 2).
    def cost(k):
        acl = a_s - b_s @ k[None, :]
        return scipy.linalg.solve_discrete_lyapunov(acl.T, q_s + r * np.outer(k, k), method="bilinear")
    x = cost(k_s)
    np.testing.assert_allclose(np.linalg.solve(r + b_s.T @ x @ b_s, b_s.T @ x @ a_s).ravel(), k_s,
                               rtol=1e-6)  # two solvers on a 5-state problem with a near-1 pole
    assert np.abs(np.linalg.eigvals(a_s - b_s @ k_s[None, :])).max() < 1.0     # stabilising
    rng = np.random.default_rng(3)
    for _ in range(5):   # any 1 % perturbation costs more (a strict minimum)
        assert np.trace(cost(k_s * (1 + 0.01 * rng.standard_normal(k_s.size)))) > np.trace(x)


@pytest.mark.parametrize("method", ["lqr", "place"])
@pytest.mark.parametrize("reference", ["model", "direct"])
def test_integral_action_tracks_a_step_without_offset(method, reference):
    ctrl = StateFeedback(DM, method=method, reference=reference, dead_zone=False)
    y, u = _closed_loop(ctrl, 1e-3, 4000, offset_V=0.2)
    # 1e-8 m (far below the 0.5 um quantum): the offset is integrated out; what is left after
    # 4 s is the slowest closed-loop transient (observer's pressure-sum mode, e^-1.4).
    assert abs(y[-1] - 1e-3) < 1e-8
    assert abs(np.mean(u[-100:]) + 0.2) < 1e-4     # the integrator holds the -0.2 V
    assert np.all(np.abs(u) <= 10.0)


def test_reference_model_step_has_no_integrator_overshoot():
    # Without disturbance the response is the reference model's (Bessel, 30 rad/s): overshoot
    # ~0.75 % (Bessel step responses overshoot < 1 %), the direct form 18-45 % on a 10 mm step.
    for method in ("lqr", "place"):
        y, _ = _closed_loop(StateFeedback(DM, method=method, dead_zone=False), 0.01, 1500)
        assert (y.max() - 0.01) / 0.01 < 0.01
        y_direct, _ = _closed_loop(StateFeedback(DM, method=method, reference="direct", dead_zone=False),
                                   0.01, 1500)
        assert (y_direct.max() - 0.01) / 0.01 > 0.1


@pytest.mark.parametrize("measured", [MEASURED[:1], MEASURED])
def test_kalman_observer_error_matches_its_covariance(measured):
    obs = KalmanObserver(DM, measured=measured)
    rng = np.random.default_rng(11)
    d = np.sqrt(np.diag(obs.Qw))                      # scaled Cholesky: Qw spans 1e-16 .. 1e8
    w_chol = d[:, None] * np.linalg.cholesky(obs.Qw / np.outer(d, d) + 1e-12 * np.eye(4))
    n = 30000
    w = rng.standard_normal((n, 4)) @ w_chol.T
    v = rng.standard_normal((n, len(measured))) * np.sqrt(np.diag(obs.Rv))
    x, err = np.array([0.0, 0.01, 2e5, -1e5]), np.empty((n, 4))
    for k in range(n):
        err[k] = x - obs.update(obs.C @ x + v[k])
        obs.predict(0.0)
        x = A @ x + w[k]
    p_post = (np.eye(4) - obs.M @ obs.C) @ obs.P
    ratio = err[2000:].std(axis=0) / np.sqrt(np.diag(p_post))
    # Errors that decorrelate within a few samples: 28000 samples give ~1 % sampling error of
    # a standard deviation, 5 % allowed (measured within 1.5 %).
    np.testing.assert_allclose(ratio[:2], 1.0, atol=0.05)
    if len(measured) == 3:   # from the stroke alone the pressure-sum error lives ~3 s: too few samples
        np.testing.assert_allclose(ratio[2:], 1.0, atol=0.05)
    assert np.abs(np.linalg.eigvals(obs.error_matrix())).max() < 1.0


def test_closed_loop_poles_are_regulator_and_observer_poles():
    # Separation principle: plant + current estimator + integrator, built here from the
    # equations, has the regulator's and the observer's poles (Franklin et al., ch. 8).
    ctrl = StateFeedback(DM, method="place", reference="direct", measured=MEASURED, dead_zone=False)
    k, ki, m, cm = ctrl.gains.state_gain, ctrl.gains.integral_gain, ctrl.kalman.M, ctrl.kalman.C
    # state [x, x_prior, x_i]; x_hat = (I - M Cm) x_prior + M Cm x; u = -K x_hat - ki x_i
    i4 = np.eye(4)
    xh = np.hstack([m @ cm, i4 - m @ cm, np.zeros((4, 1))])
    u = -k[None, :] @ xh - ki * np.eye(1, 9, 8)
    big = np.vstack([np.hstack([A, np.zeros((4, 5))]) + B @ u,
                     A @ xh + B @ u,
                     np.hstack([-TS * C, np.zeros((1, 4)), np.ones((1, 1))])])
    t = balance_system(big, np.ones((9, 1)), np.ones((1, 9)))
    got = np.linalg.eigvals(big * t / t[:, None])
    want = ctrl.closed_loop_poles()
    # 1e-7: eigenvalues of a 9x9 matrix with entries from 1e-13 to 1e8, balanced
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(want), rtol=0, atol=1e-7)
    # The controller in the loop is that matrix: a 1 mm step with a 0.2 V input offset, from
    # the equations (reference through N_x, N_u and the integrator) and from StateFeedback.
    r, d, n = 1e-3, 0.2, 300
    ff = (k @ ctrl.N_x + ctrl.N_u) * r
    drive = np.r_[B[:, 0] * (ff + d), B[:, 0] * ff, TS * r]
    z, y_eq = np.zeros(9), np.empty(n)
    for i in range(n):
        y_eq[i] = C[0] @ z[:4]
        z = big @ z + drive
    y_ctrl, _ = _closed_loop(ctrl, r, n, offset_V=d)
    np.testing.assert_allclose(y_ctrl, y_eq, rtol=0, atol=1e-12)  # round-off on a 1e-3 m signal


def test_ukf_observer_closes_the_loop_on_the_nonlinear_plant():
    # The nonlinear plant (asymmetric valve flow, Coulomb friction, dead zone) with a 1 mm step:
    # with either observer the stroke hunts about the target (friction; +-10 % at 0.3 s,
    # decaying, measured) and its mean over the last 0.5 s of 1.5 s is within 3 % (measured 1 %).
    stepper, pv = make_stepper(), pack(PARAMS)
    for observer in ("kalman", "ukf"):
        ctrl = StateFeedback(DM, observer=observer, measured=MEASURED)
        y = steady_state(PARAMS, 2.0, 0.0).state()
        s0, stroke = y[0], np.empty(1500)
        for k in range(stroke.size):
            u = ctrl.step(s0 + 1e-3, np.array([y[0], y[2], y[3]]))
            y, status = stepper(y, u, TS, pv, 1e-7)
            assert status == 0
            stroke[k] = y[0] - s0
        assert abs(stroke[-500:].mean() - 1e-3) < 3e-5, observer
        assert stroke.max() < 1.2e-3, observer


def test_describe_is_json_and_has_the_gains():
    ctrl = StateFeedback(DM, method="place")
    _closed_loop(ctrl, 1e-3, 3)
    d = json.loads(json.dumps(ctrl.describe()))
    assert d["controller"] == "statefb" and len(d["state_gain"]) == 4 and len(d["poles"]) == 5
    assert d["operating_point"] == OP.tolist() or d["operating_point"][0] == OP[0]
    assert len(d["observer_gain"]) == 4 and len(d["observer_poles"]) == 4


@pytest.mark.parametrize("kwargs, message", [
    (dict(method="place", poles=[0.9, 0.9, 0.8, 0.7, 1.01]), "inside the unit circle"),
    (dict(method="place", poles=[0.9, 0.8]), "expected 5 finite z-plane poles"),
    (dict(method="pid"), "method: expected one of"),
    (dict(poles=[0.5] * 5), "given with method='lqr'"),
    (dict(measured=("pressure_1_Pa",)), "measured: expected"),
    (dict(observer="ekf"), "observer: expected one of"),
    (dict(R=-1.0), "R: expected a positive weight"),
])
def test_bad_settings_raise_one_line_design_errors(kwargs, message):
    with pytest.raises(DesignError, match=message) as info:
        StateFeedback(DM, **kwargs)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("method", ["lqr", "place"])
def test_loop_transfer_closes_to_the_designed_poles(method):
    """1 + L(z) at the plant input has exactly the regulator's and the observer's poles
    (separation principle), so the margins reported are those of the designed loop."""
    from tlw.design.metrics import loop_margins
    from tlw.design.plant_model import design_model_from_plant
    from tlw.plant import load_params
    dm = design_model_from_plant(load_params())
    c = StateFeedback(dm, method=method)
    loop = c.loop_transfer()
    closed = np.sort_complex(np.linalg.eigvals(loop.A - loop.B @ loop.C))
    np.testing.assert_allclose(closed, np.sort_complex(c.closed_loop_poles()), atol=1e-9)
    m = loop_margins(loop)
    # The LQG loop (observer driven by its own command): measured PM 32.8 deg (LQR), 35.0 deg
    # (placement), far below the 61.7 deg of the LQ loop, as Doyle (1978) warns.
    assert m.closed_loop_stable and m.phase_margin_deg > 25


# ---- margins of the design's own loop, the held piston, the margin-tuned family ----------

def _loops():
    from tlw.design.margin_tuning import _law_loop, _physical_plant
    q, r = bryson_weights(DM)
    for kwargs in (dict(method="place"), dict(method="lqr", measured=MEASURED),
                   dict(method="lqr", R=r * 1e3)):
        c = StateFeedback(DM, **kwargs)
        yield c.loop_transfer()
        yield _law_loop(c, _physical_plant(DM, mass_factor=0.5))


def test_loop_stability_margins_agree_with_the_metrics_and_the_verification():
    # Two independent implementations: metrics.loop_margins (every crossing of the response)
    # and verification.disk_margin (control.disk_margins' formula) against the dense-grid,
    # bisection-refined figures of the design search.
    from tlw.design.metrics import loop_margins
    from tlw.design.margin_tuning import loop_stability_margins
    from tlw.design.verification import disk_margin
    for loop in _loops():
        mine, ref = loop_stability_margins(loop), loop_margins(loop)
        # 1e-3 dB / deg and 1e-4 in alpha: both refine crossings and peaks between grid
        # points (measured agreement ~1e-5); far below the reserve the search keeps.
        assert abs(mine.gain_margin_dB - ref.gain_margin_dB) < 1e-3
        assert abs(mine.phase_margin_deg - ref.phase_margin_deg) < 1e-3
        assert abs(mine.disk_margin - disk_margin(loop).alpha) < 1e-4
        assert mine.stable == ref.closed_loop_stable


def test_mass_scaled_margins_are_the_plant_verifications():
    # The design-side check with the moving mass halved (the model's rate row over 0.5) is the
    # plant verification's 0.5x-load-mass holding point (its own linearisation of the plant).
    from tlw.design.margin_tuning import design_margins
    from tlw.design.verification import OperatingPointSpec, verify_on_plant
    c = StateFeedback(DM, method="place", measured=MEASURED)
    mine = design_margins(c, 0.5)
    pv = verify_on_plant(c, PARAMS, operating_points=[OperatingPointSpec("half mass", 2.0, 0.0, 0.5)])
    p = pv.plant_points[0]
    # 0.01 dB / deg, 1e-3: at 0.5x only the link inertia changes (no payload, the gravity
    # moment is the same), so the two models agree to the linearisation's round-off (measured
    # 2e-4 dB). At 2x the payload's weight moves the holding pressures (0.07 dB measured).
    assert abs(mine.gain_margin_dB - p.gain_margin_dB) < 0.01
    assert abs(mine.phase_margin_deg - p.phase_margin_deg) < 0.01
    assert abs(mine.disk_margin - p.disk.alpha) < 1e-3


def test_observed_pressures_keep_the_held_piston_loop_stable():
    # Friction holding the piston is a large rate damping. Observing the stroke alone, the
    # loop around the held piston has three integrators and goes unstable above a finite
    # damping (Routh); observing the pressures it stays stable for any damping.
    from tlw.design.margin_tuning import held_piston_radius
    dampings = [0.0, 1e2, 1e3, 1e4, 1e5, 1e6]         # [1/s]; the plant's friction slope at rest ~1e3
    for method in ("lqr", "place"):
        both = StateFeedback(DM, method=method, measured=MEASURED)
        assert max(held_piston_radius(both, d) for d in dampings) < 1.0, method
        stroke_only = StateFeedback(DM, method=method)
        assert held_piston_radius(stroke_only, 0.0) < 1.0
        assert max(held_piston_radius(stroke_only, d) for d in dampings) > 1.0, method


def test_default_measured_observes_pressures_only_with_the_plants_states():
    from dataclasses import replace
    from tlw.design.statefb import default_measured
    assert default_measured(DM) == MEASURED
    assert default_measured(replace(DM, source="model file arx.json")) == MEASURED[:1]


@pytest.mark.parametrize("method", ["place", "lqr"])
def test_margin_tuned_is_the_fastest_member_keeping_the_margins(method):
    from tlw.design.margin_tuning import (LQR_COMMAND_SCALES_V, MARGIN_RESERVE, MARGIN_TARGETS,
                                          PLACE_BANDWIDTHS_RAD_S, design_margins, margin_tuned)
    c = margin_tuned(DM, method)
    t = c.tuning_
    assert t["met"] and c.measured == MEASURED and c.method == method
    assert design_margins(c).meets(MARGIN_RESERVE)
    assert design_margins(c, 0.5).meets(MARGIN_TARGETS) and design_margins(c, 2.0).meets(MARGIN_TARGETS)
    family = PLACE_BANDWIDTHS_RAD_S if method == "place" else LQR_COMMAND_SCALES_V
    i = family.index(t["value"])
    if i > 0:                                  # the next faster member misses somewhere
        q, r = bryson_weights(DM)
        faster = (StateFeedback(DM, method="place", poles=default_poles(DM, family[i - 1]), measured=MEASURED)
                  if method == "place" else
                  StateFeedback(DM, method="lqr", Q=q, R=r * (10.0 / family[i - 1]) ** 2, measured=MEASURED))
        assert not (design_margins(faster).meets(MARGIN_RESERVE)
                    and all(design_margins(faster, f).meets(MARGIN_TARGETS) for f in (0.5, 2.0)))
    assert json.loads(json.dumps(c.describe()))["tuning"]["value"] == t["value"]


@pytest.mark.parametrize("kwargs, message", [
    (dict(method="pid"), "method: expected one of"),
    (dict(poles=[0.5] * 5), "poles: set by margin_tuned"),
    (dict(reserve={"gain_margin_dB": 6.0}), "reserve: expected finite values"),
    (dict(targets={"gain_margin_dB": -1.0, "phase_margin_deg": 30.0, "disk_margin": 0.4}),
     "targets: expected finite values"),
])
def test_margin_tuned_bad_settings_raise_one_line_design_errors(kwargs, message):
    from tlw.design.margin_tuning import margin_tuned
    with pytest.raises(DesignError, match=message) as info:
        margin_tuned(DM, **kwargs)
    assert "\n" not in str(info.value)

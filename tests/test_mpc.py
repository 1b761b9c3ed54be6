"""Linear MPC of the stroke (tlw.design.mpc, tlw.design.mpc_qp).

References: Maciejowski, Predictive Control with Constraints, 2002, sec. 3.1-3.2 (condensed
QP; without active constraints the MPC is the finite-horizon LQ law of the same cost) and
sec. 3.4 (soft constraints, exact L1 penalty); Pannocchia & Rawlings, AIChE J. 49(2), 2003
and Maeder, Borrelli & Morari, Automatica 45(10), 2009 (offset-free MPC with a disturbance
model: zero steady-state error for a constant disturbance); Goldfarb & Idnani, Math.
Programming 27, 1983 (dual active-set QP). Two kinds of check:
independent implementations agreeing (three QP solvers; a backward Riccati recursion written
here in the model's own coordinates) and closed-form truths (offset-free steady state, limits).
The plant is the design model's own discrete linear system unless the test says otherwise.
Tests of the QP, its limits and its linear law run without the move profile
(``move_limits=None``): the reference step reaches the target unshaped and drives the limits.
"""

import json

import control
import numpy as np
import pytest

import tlw.design.mpc as mpc_module
from tlw.design.base import DesignError
from tlw.design.mpc import MPC, KalmanSettings
from tlw.design.mpc_qp import dense_qp, solve_dual_active_set
from tlw.design.plant_model import DesignModel, design_model_from_plant
from tlw.design.sweeps import load_mass_variants
from tlw.plant import load_params

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)
A, B, C = (np.asarray(m, float) for m in (DM.sys_d.A, DM.sys_d.B, DM.sys_d.C))
TS = DM.sample_time_s
Y0 = DM.operating_stroke_m          # 2.0 m


def _run(ctrl, reference, n, *, y0=Y0, bias_V=0.0, output_offset_m=0.0, a=A, b=B, c=C):
    """Closed loop on the linear plant: the controller's command plus ``bias_V`` drives
    ``x+ = A x + B u``; the controller measures ``y0 + C x + output_offset_m``. Returns the
    true strokes and the commands (n,)."""
    x = np.zeros(a.shape[0])
    ys, us = np.empty(n), np.empty(n)
    for k in range(n):
        ys[k] = y0 + c[0] @ x
        r = reference(k) if callable(reference) else reference
        us[k] = ctrl.step(r, np.array([ys[k] + output_offset_m, 0.0, 0.0]))
        x = a @ x + b[:, 0] * (us[k] + bias_V)
    return ys, us


def _step_at(k0, y_from, y_to):
    return lambda k: y_from if k < k0 else y_to


# ----------------------------------------------------------------- LQ law, written independently
def _stage(q, qv, rr, ri):
    """Stage cost of ``z = [x; u_prev]`` and ``u`` in the model's own coordinates:
    ``q (Cx)^2 + qv ((C(A-I)x + CBu)/Ts)^2 + rr (u - u_prev)^2 + ri u^2``."""
    n = A.shape[0]
    ev = np.r_[C[0] @ (A - np.eye(n)), 0.0] / TS
    eu = float(C[0] @ B[:, 0]) / TS
    qz = np.zeros((n + 1, n + 1))
    qz[:n, :n] = q * np.outer(C[0], C[0])
    qz[n, n] = rr
    qz += qv * np.outer(ev, ev)
    sz = np.zeros(n + 1)
    sz[n] = -rr
    sz += qv * eu * ev
    return qz, sz, rr + ri + qv * eu * eu


def _riccati_gain(qz, sz, rz, p_terminal, steps):
    """Backward Riccati recursion (Maciejowski 2002, sec. 3.2); the first-step gain."""
    n = A.shape[0]
    az = np.zeros((n + 1, n + 1))
    az[:n, :n] = A
    bz = np.r_[B[:, 0], 1.0]
    p = p_terminal
    for _ in range(steps):
        g = bz @ p @ az + sz
        k = -g / (rz + bz @ p @ bz)
        p = qz + az.T @ p @ az + np.outer(g, k)
        p = 0.5 * (p + p.T)
    return k


def _target(r, d):
    """[I - A, -B; C, 0] [x_s; u_s] = [B d; r] (input disturbance d)."""
    n = A.shape[0]
    m = np.block([[np.eye(n) - A, -B], [C, np.zeros((1, 1))]])
    sol = np.linalg.solve(m, np.r_[B[:, 0] * d, r])
    return sol[:n], sol[n]


@pytest.mark.parametrize("terminal, steps", [("output", 20), ("dare", 6000)])
def test_unconstrained_mpc_is_the_lq_law(terminal, steps):
    """1 mm step (peak command ~0.4 V, nothing active) and a 0.2 V input bias: every command is
    u_s + K0 [x^ - x_s; u_prev - u_s] with K0 from the recursion above -- over the horizon with
    the stage weight at k = N ("output"), or iterated to convergence (the Riccati terminal
    cost, "dare": the infinite-horizon gain)."""
    w = dict(Q_output=1e4, Q_velocity=10.0, R_rate=1e-2, R_input=1e-2)
    ctrl = MPC(DM, **w, terminal_cost=terminal, dead_zone=False, operating_stroke_m=Y0)
    qz, sz, rz = _stage(1e4, 10.0, 1e-2, 1e-2)
    k0 = _riccati_gain(qz, sz, rz, qz, steps)
    x = np.zeros(4)
    u_prev, worst, peak = 0.0, 0.0, 0.0
    for k in range(600):
        y = Y0 + C[0] @ x
        u = ctrl.step(Y0 + (1e-3 if k >= 10 else 0.0), np.array([y, 0.0, 0.0]))
        est = ctrl.estimate_
        xs, us = _target(est["reference_m"] - Y0, est["disturbance"])
        expected = us + k0 @ np.r_[est["state"] - xs, u_prev - us]
        worst, peak = max(worst, abs(u - expected)), max(peak, abs(u))
        x = A @ x + B[:, 0] * (u + 0.2)
        u_prev = u
    assert set(ctrl.status_log_) == {"unconstrained"}
    assert peak > 0.2                    # the law was exercised
    # 1e-8 V: two double-precision computations in different state coordinates (balanced vs
    # raw, pressures ~1e7) of the same gain; the DARE case also has the value iteration's
    # convergence error (closed-loop poles within |z| < 0.999, 6000 steps).
    assert worst < 1e-8


# ----------------------------------------------------------------- solver paths agree
def test_solver_paths_give_the_same_inputs():
    """A 20 mm step that drives the QP against the voltage limit (9.7 V after the dead zone)
    and a 2 V/sample rate limit: the direct OSQP path, the cvxpy path (the sparse
    formulation, Clarabel) and the dense active-set path apply the same inputs to 1e-5 V."""
    pytest.importorskip("cvxpy")
    kw = dict(rate_limit_V_per_sample=2.0, operating_stroke_m=Y0, move_limits=None)
    ref = _step_at(10, Y0, Y0 + 0.02)
    runs = {s: _run(MPC(DM, solver=s, **kw), ref, 160) for s in ("active-set", "osqp-direct", "cvxpy")}
    u_cvx = runs["cvxpy"][1]
    assert np.abs(u_cvx).max() == pytest.approx(10.0, abs=1e-6)   # the voltage limit is active
    # 1e-5 V: the agreement asked of the solvers; Clarabel's gap tolerance 1e-10 and OSQP's 1e-7 (with
    # polishing) each give ~1e-7 V on this QP, the active-set method is exact to rounding.
    assert np.abs(runs["osqp-direct"][1] - u_cvx).max() < 1e-5
    assert np.abs(runs["active-set"][1] - u_cvx).max() < 1e-5


def test_active_set_matches_cvxpy_with_the_stroke_limit_active():
    """From 2.5 m towards 2.7 m (beyond the 2.6 m stroke end) with an overshooting tuning: the
    soft stroke rows and the slack (up to 5.7 mm predicted) are active; the exact solver and
    cvxpy/Clarabel give the same closed loop."""
    pytest.importorskip("cvxpy")
    kw = dict(Q_velocity=0.0, dead_zone=False, operating_stroke_m=2.5, move_limits=None)
    ref = _step_at(5, 2.5, 2.7)
    y_dense, u_dense = _run(MPC(DM, **kw), ref, 120, y0=2.5)
    ctrl = MPC(DM, solver="cvxpy", **kw)
    y_cvx, u_cvx = _run(ctrl, ref, 120, y0=2.5)
    assert ctrl.fallbacks_ == 0
    # 1e-3 V: with the slack active the cost is flat along some input directions (its
    # curvature there ~1e-2 /V^2), so the interior-point solution's relative gap of 1e-10
    # moves the inputs by up to ~1e-4 V (measured 1.4e-4); the strokes agree to 1e-8 m.
    assert np.abs(u_dense - u_cvx).max() < 1e-3
    assert np.abs(y_dense - y_cvx).max() < 1e-8


def test_integral_action_paths_agree():
    """With the integral of the tracking error in the prediction (offset_free="integral") and
    a 0.3 V input bias, the condensed and the cvxpy statements give the same inputs."""
    pytest.importorskip("cvxpy")
    kw = dict(offset_free="integral", dead_zone=False, operating_stroke_m=Y0, move_limits=None)
    ref = _step_at(5, Y0, Y0 + 0.02)
    _, u_dense = _run(MPC(DM, **kw), ref, 80, bias_V=0.3)
    _, u_cvx = _run(MPC(DM, solver="cvxpy", **kw), ref, 80, bias_V=0.3)
    assert np.abs(u_dense).max() == pytest.approx(10.0, abs=1e-6)
    assert np.abs(u_dense - u_cvx).max() < 1e-5          # as in the test above


def test_dual_active_set_on_random_qps():
    """Goldfarb-Idnani against cvxpy/Clarabel on 50 random strictly convex QPs with two-sided
    and one-sided rows, some with as many active rows as variables."""
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(3)
    for _ in range(50):
        nv, m = 6, 10
        g = rng.standard_normal((nv, nv))
        p = g @ g.T + 0.1 * np.eye(nv)
        q = 3.0 * rng.standard_normal(nv)
        a = rng.standard_normal((m, nv))
        lo, hi = -rng.uniform(0.1, 1.0, m), rng.uniform(0.1, 1.0, m)
        lo[rng.random(m) < 0.3] = -np.inf
        d = dense_qp(p, a)
        x = np.empty(nv)
        assert solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi, 200, x) == 0
        v = cp.Variable(nv)
        cp.Problem(cp.Minimize(0.5 * cp.quad_form(v, p) + q @ v), [a @ v >= lo, a @ v <= hi]).solve(
            solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
        # 1e-6: Clarabel's accuracy at these tolerances on unit-sized data
        assert np.abs(x - v.value).max() < 1e-6


# ----------------------------------------------------------------- constraints
def test_input_and_rate_limits_hold():
    """Steps of +-30 mm with a 0.5 V/sample rate limit and the lightly damped tuning
    (Q_velocity = 10): |u| <= 10 V and |du| <= 0.5 V at every sample, and both limits are
    reached (so the test can fail)."""
    ref = lambda k: Y0 + (0.03 if (k // 300) % 2 == 0 else -0.03)  # noqa: E731
    ctrl = MPC(DM, rate_limit_V_per_sample=0.5, dead_zone=False, move_limits=None,
               Q_velocity=10.0)
    _, u = _run(ctrl, ref, 1200)
    du = np.abs(np.diff(np.r_[0.0, u]))
    assert np.abs(u).max() <= 10.0 + 1e-9          # rounding of the exact active-set solution
    assert du.max() <= 0.5 + 1e-9
    assert np.abs(u).max() > 10.0 - 1e-6 and du.max() > 0.5 - 1e-6
    assert ctrl.fallbacks_ == 0
    # With the dead zone compensated the command also stays within 10 V (the QP's limit is
    # 9.7 V, so that 9.7 + 0.3 <= 10).
    ctrl = MPC(DM, move_limits=None)
    _, u = _run(ctrl, ref, 600)
    assert np.abs(u).max() <= 10.0 and ctrl.input_limit_V == pytest.approx(9.7)


def test_soft_stroke_limit_keeps_the_position_inside():
    """From 2.5 m a reference of 2.7 m is asked (the stroke ends at 2.6 m). The target is
    clipped to 2.6 m; with an overshooting tuning (no velocity weight) the soft stroke rows and
    their 200-sample look-ahead keep the stroke inside; without the look-ahead (the 20-sample
    horizon alone) or without the limits the same tuning overshoots the end."""
    kw = dict(Q_velocity=0.0, dead_zone=False, operating_stroke_m=2.5, move_limits=None)
    y, _ = _run(MPC(DM, **kw), _step_at(20, 2.5, 2.7), 800, y0=2.5)
    # 10 um: what the L1 penalty lets through while braking (measured 2 nm inside)
    assert y.max() <= 2.6 + 1e-5
    assert y[-1] == pytest.approx(2.6, abs=1e-6)           # settles at the stroke end
    y_short, _ = _run(MPC(DM, stroke_lookahead_samples=0, **kw), _step_at(20, 2.5, 2.7), 800, y0=2.5)
    y_free, _ = _run(MPC(DM, stroke_limits_m=(-np.inf, np.inf), **kw), _step_at(20, 2.5, 2.6), 800,
                     y0=2.5)
    assert y_short.max() > 2.6 + 5e-3 and y_free.max() > 2.6 + 5e-3   # measured 17.7 and 7.9 mm


# ----------------------------------------------------------------- offset-free tracking
@pytest.mark.parametrize("offset_free", ["disturbance", "integral"])
def test_offset_free_under_a_constant_input_disturbance(offset_free):
    """A 0.5 V bias on the plant input from the start and a 5 mm step: the stroke reaches the
    reference with zero steady-state error (Pannocchia & Rawlings 2003, Maeder et al. 2009)."""
    ctrl = MPC(DM, offset_free=offset_free, dead_zone=False)
    y, _ = _run(ctrl, _step_at(10, Y0, Y0 + 0.005), 4000, bias_V=0.5)
    # 1 um: the tracking floor (the linear plant is the design model: no model error)
    assert np.abs(y[-200:] - (Y0 + 0.005)).max() < 1e-6
    if offset_free == "disturbance":
        assert ctrl.estimate_["disturbance"] == pytest.approx(0.5, abs=1e-6)   # d = the bias
        assert ctrl.estimate_["target_input_V"] == pytest.approx(-0.5, abs=1e-6)


def test_output_disturbance_on_a_stable_plant():
    """An output disturbance model on a position-stable plant (2nd order, 10 mm/V static gain):
    a constant 1 mm sensor offset is rejected in the measured stroke. On the integrating
    cylinder the same model is refused (not observable, Pannocchia & Rawlings 2003, eq. 7)."""
    wn, zeta = 30.0, 0.7
    sys_c = control.ss(control.tf([0.01 * wn ** 2], [1.0, 2 * zeta * wn, wn ** 2]))
    stable = DesignModel(sys_c, control.c2d(sys_c, TS, "zoh"), TS, PARAMS, Y0, "test plant")
    ctrl = MPC(stable, observer=KalmanSettings(disturbance="output", disturbance_noise=1e-5),
               dead_zone=False, operating_stroke_m=Y0)
    a, b, c = (np.asarray(m, float) for m in (stable.sys_d.A, stable.sys_d.B, stable.sys_d.C))
    y, _ = _run(ctrl, Y0 + 0.005, 3000, output_offset_m=1e-3, a=a, b=b, c=c)
    assert np.abs(y[-200:] + 1e-3 - (Y0 + 0.005)).max() < 1e-6    # measured = reference
    with pytest.raises(DesignError, match="not observable"):
        MPC(DM, observer=KalmanSettings(disturbance="output"))


# ----------------------------------------------------------------- fallbacks
def test_iteration_limit_falls_back_and_is_logged():
    """OSQP limited to one iteration: every constrained sample falls back (shifted plan, then
    the clipped LQ input), is counted and logged, and the command stays within the limit."""
    ctrl = MPC(DM, solver="osqp-direct", solver_settings={"max_iter": 1}, dead_zone=False,
               move_limits=None)
    _, u = _run(ctrl, _step_at(10, Y0, Y0 + 0.02), 200)
    failed = [s for s in ctrl.status_log_ if s.startswith("fallback")]
    assert ctrl.fallbacks_ == len(failed) > 0
    assert all("maximum iterations reached" in s for s in failed)
    assert {s.split(": ")[-1] for s in failed} == {"shifted plan", "clipped LQ"}
    assert np.abs(u).max() <= 10.0
    assert ctrl.describe()["fallbacks"] == ctrl.fallbacks_
    assert len(ctrl.status_log_) == 200


def test_failed_solve_applies_the_shifted_plan(monkeypatch):
    """The solver fails (its iteration bound) from the first constrained sample on: the next
    inputs are those of the last good plan, one per sample, then the unconstrained LQ input
    clipped to the limits."""
    ctrl = MPC(DM, dead_zone=False)
    _run(ctrl, _step_at(2, Y0, Y0 + 0.001), 8)        # a few good (unconstrained) samples
    plan = ctrl._plan.copy()
    assert np.abs(np.diff(plan)).max() > 1e-3         # a plan whose entries differ

    monkeypatch.setattr(mpc_module, "solve_dual_active_set", lambda *args: 2)
    monkeypatch.setattr(ctrl, "unconstrained_shortcut", False)
    y = np.array([Y0, 0.0, 0.0])
    u = [ctrl.step(Y0, y) for _ in range(ctrl.horizon + 2)]
    assert np.array_equal(u[:ctrl.horizon - 1], plan[1:])
    assert ctrl.status_log_[-1] == "fallback (maximum iterations reached): clipped LQ"
    assert ctrl.status_log_[8] == "fallback (maximum iterations reached): shifted plan"
    assert ctrl.fallbacks_ == ctrl.horizon + 2


def test_a_programming_error_in_the_solver_is_not_a_fallback(monkeypatch):
    """Only the solvers' own failures fall back; a bug surfaces."""
    ctrl = MPC(DM, dead_zone=False)

    def broken(*args):
        raise TypeError("a bug")
    monkeypatch.setattr(mpc_module, "solve_dual_active_set", broken)
    monkeypatch.setattr(ctrl, "unconstrained_shortcut", False)
    with pytest.raises(TypeError, match="a bug"):
        ctrl.step(Y0 + 0.001, np.array([Y0, 0.0, 0.0]))


def test_solver_settings_are_read_only():
    ctrl = MPC(DM, dead_zone=False)
    with pytest.raises(TypeError):
        ctrl.solver_settings["max_iter"] = 1
    with pytest.raises(TypeError):
        mpc_module.ACTIVE_SET_SETTINGS["max_iter"] = 1


# ----------------------------------------------------------------- nonlinear plant, settings
def test_reaches_the_position_on_the_nonlinear_plant():
    """The design on the paper's nonlinear plant (dead zone, flow nonlinearity, friction), with
    the dead zone compensated: a 20 mm step is reached within 0.2 mm in 1 s without more than
    0.5 mm overshoot (the paper's aims: fast, no overshoot). Measured: 0.08 mm overshoot, a
    +-0.1 mm friction limit cycle around the reference."""
    from tlw.plant.integrate import make_stepper
    from tlw.plant.layout import pack
    from tlw.plant.operating import steady_state
    step, p = make_stepper(), pack(PARAMS)
    state = steady_state(PARAMS, Y0, 0.0).state()
    ctrl = MPC(DM)
    ys = []
    for k in range(1200):
        u = ctrl.step(Y0 + (0.02 if k >= 100 else 0.0), np.array([state[0], state[2], state[3]]))
        state, status = step(state, u, TS, p, 1e-7)
        assert status == 0
        ys.append(state[0])
    ys = np.array(ys)
    assert ys.max() - (Y0 + 0.02) < 5e-4
    assert abs(ys[-1] - (Y0 + 0.02)) < 2e-4


def test_reset_repeats_the_run_and_describe_is_json():
    ctrl = MPC(DM, rate_limit_V_per_sample=1.0)
    _, u1 = _run(ctrl, _step_at(10, Y0, Y0 + 0.02), 150)
    ctrl.reset()
    _, u2 = _run(ctrl, _step_at(10, Y0, Y0 + 0.02), 150)
    assert np.array_equal(u1, u2)
    info = json.loads(json.dumps(ctrl.describe()))
    assert info["horizon"] == 20 and info["solver"] == "active-set"
    assert info["constraints"]["input_V"] == [-9.7, 9.7]
    assert info["constraints"]["stroke_m_soft"] == [1.4, 2.6]
    assert info["qp_size"] == {"variables": 21, "constraints": 2 * 20 + 2 * (20 + 40) + 1}
    assert sum(info["status_counts"].values()) == 150


@pytest.mark.parametrize("kwargs, message", [
    ({"horizon": 0}, "horizon: expected a positive integer, got 0"),
    ({"solver": "qpoases"}, "solver: expected one of"),
    ({"offset_free": "none"}, "offset_free: expected 'disturbance' or 'integral'"),
    ({"stroke_limits_m": (2.6, 1.4)}, "stroke_limits_m: expected (low, high) with low < high"),
    ({"R_rate": 0.0, "R_input": 0.0, "Q_velocity": 0.0}, "expected at least one positive input"),
    ({"Q_output": -1.0}, "Q_output: expected a positive finite number, got -1.0"),
])
def test_bad_settings_say_what_was_expected(kwargs, message):
    with pytest.raises(DesignError) as err:
        MPC(DM, **kwargs)
    assert message in str(err.value)


def test_controller_realisation_and_margins():
    """While no limit is active the MPC is the linear system controller_ss(): its step()
    outputs equal that system's response to the same measurements (1e-9 V), so the margins of
    loop_transfer() are the MPC's own."""
    import control
    import numpy as np
    from tlw.design.metrics import loop_margins
    from tlw.design.mpc import MPC
    from tlw.design.plant_model import design_model_from_plant
    from tlw.plant import load_params
    dm = design_model_from_plant(load_params())
    mpc = MPC(dm, horizon=20, dead_zone=False, stroke_limits_m=(1.0, 3.0),
              operating_stroke_m=dm.operating_stroke_m, move_limits=None)   # no profile
    y_op = dm.operating_stroke_m
    rng = np.random.default_rng(0)
    y = 2e-6 * rng.standard_normal(300)                 # small: the limits stay inactive
    u = np.array([mpc.step(y_op, np.array([y_op + yk, 0.0, 0.0])) for yk in y])
    assert all(s == "unconstrained" for s in mpc.status_log_)
    ref = control.forced_response(mpc.controller_ss(), U=y).outputs.reshape(-1)
    np.testing.assert_allclose(u, ref, atol=1e-9)
    m = loop_margins(mpc.loop_transfer())
    assert m.closed_loop_stable and m.phase_margin_deg > 15      # measured 20.3 deg, GM 3.9 dB


# ----------------------------------------------------------------- move profile, rate limit
def test_plant_move_limits_from_the_valve_and_the_mechanism():
    """Closed forms of the paper's plant: the retracting speed (eq 23 through two metering
    edges), and the acceleration at the shortest stroke, where the equivalent mass is largest:
    the supply pressure on the rod-side area, helped by the gravity load, less the Coulomb
    friction (the piston side against gravity gives more)."""
    from tlw.design.mpc import plant_move_limits
    v_ret = np.sqrt(10e6 * 0.63e-3 / (2.5e12 * 0.63e-3 ** 3 + 2.5e12 * 1.14e-3 ** 3))
    k3 = 1.0 / 2.4          # l_BC sin(phi) = 2.4 m at the shortest stroke
    acc = (10e6 * 0.63e-3 + 1500.0 * k3 - 920.0) / (150.0 + 6000.0 * k3 ** 2)
    lim = plant_move_limits(PARAMS)
    # 1e-9: the stroke grid contains the stroke end, where the least is (closed form there)
    assert lim.velocity_m_per_s == pytest.approx(0.5 * v_ret, rel=1e-9)
    assert lim.acceleration_m_per_s2 == pytest.approx(0.5 * acc, rel=1e-9)
    # twice the load mass (a 290 kg payload at D): still movable, more slowly
    (_, heavy), = load_mass_variants(PARAMS, [2.0])
    assert 0 < plant_move_limits(heavy).acceleration_m_per_s2 < 0.5 * lim.acceleration_m_per_s2
    with pytest.raises(DesignError, match="fraction: expected a number in"):
        plant_move_limits(PARAMS, 0.0)


def test_the_profile_keeps_its_speed_and_acceleration_and_ends_on_the_goal():
    """A 0.3 m reference step on the linear plant: the target's profile (estimate_) never
    exceeds its speed and acceleration, ends exactly on the reference and is at rest there."""
    from tlw.design.mpc import MoveLimits
    lim = MoveLimits(0.5, 2.0)
    ctrl = MPC(DM, move_limits=lim, operating_stroke_m=Y0)
    prof, speed = [], []
    for k in range(1500):
        ctrl.step(Y0 + (0.3 if k >= 10 else 0.0), np.array([Y0, 0.0, 0.0]))  # held at Y0
        prof.append(ctrl.estimate_["reference_m"])
        speed.append(ctrl.estimate_["reference_m_per_s"])
    prof, speed = np.array(prof), np.array(speed)
    # 1e-12: rounding of the profile's own arithmetic
    assert np.abs(speed).max() <= 0.5 + 1e-12 and np.abs(speed).max() > 0.5 - 1e-12
    acc = np.abs(np.diff(speed)) / TS
    land = int(np.flatnonzero(np.diff(speed) != 0)[-1])       # the sample that lands
    assert np.delete(acc, land).max() <= 2.0 + 1e-9
    assert acc[land] <= 2 * 2.0 + 1e-9          # landing on the goal: at most two steps of dv
    assert np.all(np.diff(prof) >= 0)                       # monotone: no overshoot
    assert prof[-1] == Y0 + 0.3 and speed[-1] == 0.0
    # the time-optimal profile: 0.25 s up, 0.35 s at speed, 0.25 s down (0.85 s)
    arrive = int(np.argmax(prof == Y0 + 0.3)) - 10
    assert 0.84 <= arrive * TS <= 0.87


def test_rate_limit_only_where_the_valve_needs_it():
    """None for the paper's valve (no spool dynamics) and for a model that carries the spool;
    the spool's full-scale slew for a model without the spool of a valve that has one: the
    first-order spool follows a 20 V step by 20 (1 - exp(-Ts / tau)) V in the first sample."""
    from tlw.design.mpc import valve_rate_limit_V_per_sample
    assert valve_rate_limit_V_per_sample(DM) is None and MPC(DM).rate_limit_V is None
    first = PARAMS.replace("valve", spool_model="first")
    assert valve_rate_limit_V_per_sample(design_model_from_plant(first)) is None
    lacking = DesignModel(DM.sys_c, DM.sys_d, TS, first, Y0, "4-state model")
    expected = 20.0 * (1.0 - np.exp(-TS / first.valve.spool_time_constant_s))
    # 1e-9: the ZOH step response of the first-order lag is exact to rounding
    assert valve_rate_limit_V_per_sample(lacking) == pytest.approx(expected, rel=1e-9)
    assert MPC(lacking).rate_limit_V == pytest.approx(expected, rel=1e-9)
    second = DesignModel(DM.sys_c, DM.sys_d, TS, PARAMS.replace("valve", spool_model="second"),
                         Y0, "4-state model")
    # 20 V * Ts * wn exp(-zeta acos(zeta) / sqrt(1 - zeta^2)) = 2.29 V, the peak slope; 2 %:
    # the sampled step response's largest increment against the continuous peak slope
    assert valve_rate_limit_V_per_sample(second) == pytest.approx(2.29, rel=0.02)
    with pytest.raises(DesignError, match="rate_limit_V_per_sample: expected 'valve'"):
        MPC(DM, rate_limit_V_per_sample="spool")


# ----------------------------------------------------------------- margin tuning (linear, design model)
def _third_order_model(k_v=0.2111, wn=25.97, zeta=0.0296):
    """The stroke model ``identify --hold`` gives from the stand's sliding records at the
    centred valve: K_v wn^2 / (s (s^2 + 2 zeta wn s + wn^2)) [m/V] (its printed figures)."""
    import control
    sys_c = control.ss(control.tf([k_v * wn ** 2], [1.0, 2 * zeta * wn, wn ** 2, 0.0]))
    return DesignModel(sys_c, control.c2d(sys_c, TS, "zoh"), TS, PARAMS, Y0,
                       "third-order hold model")


@pytest.mark.parametrize("dm", [DM, _third_order_model()], ids=["linearisation", "third-order"])
def test_margin_tuned_is_the_fastest_input_weight_meeting_the_reserve(dm):
    """The chosen R_input meets the reserve on the design model (the observer in the loop)
    and the step below it does not: the search's rule, on the plant's linearisation and on an
    identified-form model."""
    from tlw.design.mpc import MARGIN_RESERVE, R_INPUT_STEPS, TUNED_OBSERVER, margin_tuned, own_margins
    ctrl = margin_tuned(dm, horizon=20)
    tuning = ctrl.tuning_
    assert tuning["scalar"] == "R_input" and tuning["met"]
    k = R_INPUT_STEPS.index(tuning["value"])
    assert k > 0                                     # the default weights do not meet it
    m = own_margins(ctrl)
    assert m.stable and m.shortfall(MARGIN_RESERVE) >= 1.0
    slower = MPC(dm, horizon=20, R_input=R_INPUT_STEPS[k - 1], observer=TUNED_OBSERVER,
                 Q_velocity=ctrl.weights["Q_velocity"])
    assert own_margins(slower).shortfall(MARGIN_RESERVE) < 1.0
    assert json.loads(json.dumps(ctrl.describe()))["tuning"]["value"] == tuning["value"]


def test_own_margins_agree_with_the_verification_figures():
    """Two implementations: own_margins' grid and bisection against metrics.loop_margins and
    the plant verification's disk margin, for the default and the tuned law. 1e-6 relative:
    both refine the same crossings of the same response to near machine precision (measured
    agreement 1e-9); the grids differ."""
    import control
    from tlw.design.metrics import loop_margins
    from tlw.design.mpc import margin_tuned, own_margins
    from tlw.design.verification import disk_margin
    for ctrl in (MPC(DM, horizon=20), margin_tuned(DM, horizon=20)):
        loop = -control.series(DM.sys_d, ctrl.measurement_law()[:, 1])
        ref = loop_margins(loop)
        own = own_margins(ctrl)
        assert own.gain_margin_dB == pytest.approx(ref.gain_margin_dB, rel=1e-6)
        assert own.phase_margin_deg == pytest.approx(ref.phase_margin_deg, rel=1e-6)
        assert own.disk_margin == pytest.approx(disk_margin(loop).alpha, rel=1e-6)
    # the default law's figures at the holding point (its shortfall is why the catalogue tunes)
    assert own_margins(MPC(DM, horizon=20)).gain_margin_dB == pytest.approx(3.92, abs=0.01)


@pytest.mark.parametrize("kwargs, message", [
    ({"R_input": 0.1}, "R_input: set by margin_tuned's search; expected it not given"),
    ({"reserve": {"gain_margin_dB": 8.0}}, "reserve: expected positive finite values for"),
    ({"reserve": {"gain_margin_dB": 8.0, "phase_margin_deg": -1.0, "disk_margin": 0.6}},
     "reserve: expected positive finite values for"),
])
def test_margin_tuned_bad_settings_say_what_was_expected(kwargs, message):
    from tlw.design.mpc import margin_tuned
    with pytest.raises(DesignError) as err:
        margin_tuned(DM, **kwargs)
    assert message in str(err.value)


def test_margin_tuned_returns_the_nearest_when_the_reserve_is_out_of_reach():
    """No input weight of the family gives 30 dB: the member with the largest worst ratio of
    margin to reserve comes back, marked not met."""
    from tlw.design.mpc import R_INPUT_STEPS, margin_tuned, own_margins
    reserve = {"gain_margin_dB": 30.0, "phase_margin_deg": 35.0, "disk_margin": 0.6}
    ctrl = margin_tuned(DM, horizon=20, reserve=reserve)
    assert not ctrl.tuning_["met"] and ctrl.tuning_["value"] in R_INPUT_STEPS
    assert 0.0 < own_margins(ctrl).shortfall(reserve) < 1.0

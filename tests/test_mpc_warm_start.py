"""The warm-started dual active-set method (tlw.design.mpc_qp.solve_dual_active_set).

Each solve of the online path starts from the previous sample's working set; the optimum of
a strictly convex QP is unique, so a warm start must end where a cold one does. Checked on
the QPs the MPC itself solves -- recorded in closed loop: the catalogue's tuning on the
nonlinear plant under a -6000 N rod-force step (the voltage limit: the active set grows and
shrinks by up to 19 rows from one sample to the next), and on the design model's linear plant
the input and rate limits together and a move onto the soft stroke limit -- each solved again
cold: the same working set and the same solution to
1e-9, which meets the KKT conditions to 1e-9 (checked here from the working set alone);
against DAQP (Arnstrom, Bemporad & Axehill, IEEE TAC 67(8), 2022) to 1e-8; and on random
QPs from guessed working sets that are wrong in every way a guess can be (rows with an
infinite bound, both sides of a row, dependent rows, out of range, repeated).
"""

import numpy as np
import pytest

import tlw.design.mpc as mpc_module
from tlw.design.mpc import MPC, R_INPUT_STEPS, TUNED_OBSERVER
from tlw.design.mpc_qp import active_set_workspace, dense_qp, solve_dual_active_set
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.plant import load_params

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)
A, B, C = (np.asarray(m, float) for m in (DM.sys_d.A, DM.sys_d.B, DM.sys_d.C))
Y0 = DM.operating_stroke_m


def _linear(reference, n: int, y0: float):
    """A run of ``n`` samples on the design model's linear plant from ``y0`` [m]."""
    def run(ctrl):
        x = np.zeros(A.shape[0])
        for k in range(n):
            u = ctrl.step(reference(k), np.array([y0 + C[0] @ x, 0.0, 0.0]))
            x = A @ x + B[:, 0] * u
    return run


def _nonlinear(scenario: Scenario):
    """A run on the nonlinear plant, ``controller.step`` at every sample."""
    return lambda ctrl: run_closed_loop(ctrl, PARAMS, scenario, path="python")


def _record(ctrl: MPC, run, monkeypatch):
    """Run ``ctrl`` with ``run``; return every QP it solved with the warm start it was given:
    (q, l, u, state before, state after, x, code)."""
    solved = []
    warm_solver = mpc_module.solve_dual_active_set

    def recording(p_inv, normals, hn, gram, scale, q, lo, hi, max_iter, x_out, work, state):
        before = state.copy()
        code = warm_solver(p_inv, normals, hn, gram, scale, q, lo, hi, max_iter, x_out, work,
                           state)
        solved.append((q.copy(), lo.copy(), hi.copy(), before, state.copy(), x_out.copy(), code))
        return code

    monkeypatch.setattr(mpc_module, "solve_dual_active_set", recording)
    run(ctrl)
    monkeypatch.undo()
    return solved


def _working_set(state) -> tuple[int, ...]:
    return tuple(sorted(int(j) for j in state[3:3 + state[0]]))


def _active_rows(d, lo, hi, x) -> tuple[int, ...]:
    """The rows within 1e-9 (relative) of their bound at ``x``: the active set of the optimum,
    as ``MPC.active_set_`` reports it. A solver's working set is a subset: with a weakly
    active row (zero multiplier) two working sets describe the same optimum."""
    b = np.concatenate([lo, -hi]) * d.scale
    finite = np.flatnonzero(np.isfinite(b))
    gap = np.abs(d.normals[finite] @ x - b[finite]) / (1.0 + np.abs(b[finite]))
    return tuple(int(j) for j in finite[gap <= 1e-9])


def _kkt_residual(d, q, lo, hi, x, working) -> float:
    """The largest violation of the KKT conditions of ``min 1/2 v'Pv + q'v, n_j'v >= b_j``
    at ``x`` with the multipliers of the rows ``working`` (least squares from stationarity):
    stationarity, primal feasibility, the multipliers' sign, complementarity."""
    p = np.linalg.inv(d.p_inv)
    b = np.concatenate([lo, -hi]) * d.scale
    finite = np.isfinite(b)
    slack = d.normals[finite] @ x - b[finite]
    grad = p @ x + q
    rows = list(working)
    if rows:
        lam = np.linalg.lstsq(d.normals[rows].T, grad, rcond=None)[0]
        stat = grad - d.normals[rows].T @ lam
        compl = np.abs(d.normals[rows] @ x - b[rows])
        bad_sign = max(0.0, -lam.min())
    else:
        stat, compl, bad_sign = grad, np.zeros(1), 0.0
    scale = 1.0 + np.abs(grad).max()
    return max(np.abs(stat).max() / scale, max(0.0, -slack.min()), bad_sign, compl.max())


SCENARIOS = {
    # the catalogue's tuning (margin_tuned picks the third input weight) against a -6000 N
    # force step: the voltage limit, the set changing by up to 19 rows a sample
    "force step, voltage limit": (
        dict(R_input=R_INPUT_STEPS[2], observer=TUNED_OBSERVER),
        _nonlinear(Scenario(duration_s=1.25, step_m=0.0, force_step_N=-6000.0,
                            force_step_time_s=1.0))),
    # the input and the rate limit together, lightly damped
    "input and rate limits": (
        dict(move_limits=None, dead_zone=False, Q_velocity=10.0, rate_limit_V_per_sample=0.5),
        _linear(lambda k: Y0 + (0.03 if (k // 120) % 2 == 0 else -0.03), 240, Y0)),
    # onto the soft stroke limit at 2.6 m from 2.5 m (no velocity weight: it overshoots)
    "stroke limit": (
        dict(Q_velocity=0.0, dead_zone=False, operating_stroke_m=2.5, move_limits=None),
        _linear(lambda k: 2.5 if k < 20 else 2.7, 250, 2.5)),
}


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_warm_start_ends_at_the_cold_optimum_on_the_mpcs_qps(scenario, monkeypatch):
    kwargs, run = SCENARIOS[scenario]
    ctrl = MPC(DM, **kwargs)
    solved = _record(ctrl, run, monkeypatch)
    d = ctrl._dense
    work, state = active_set_workspace(d)
    x = np.empty(d.p_inv.shape[0])
    warm_used, changes, worst_kkt, same_working_set = 0, [], 0.0, 0
    for q, lo, hi, before, after, x_warm, code in solved:
        assert code == 0
        state[0] = 0                                  # cold, in a workspace of its own
        assert solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi, 200,
                                     x, work, state) == 0
        scale = 1.0 + np.abs(x).max()
        assert np.abs(x_warm - x).max() <= 1e-9 * scale
        active = _active_rows(d, lo, hi, x)
        assert _active_rows(d, lo, hi, x_warm) == active
        assert set(_working_set(after)) <= set(active) >= set(_working_set(state))
        same_working_set += _working_set(after) == _working_set(state)
        worst_kkt = max(worst_kkt, _kkt_residual(d, q, lo, hi, x_warm, _working_set(after)))
        if before[0] > 0:
            warm_used += 1
            changes.append(len(set(_working_set(before)) ^ set(_working_set(after))))
    assert worst_kkt <= 1e-9
    assert len(solved) >= 20 and warm_used >= 10          # the warm start was exercised
    assert max(changes) >= 5                    # and on sets that change (measured 6-19)
    assert same_working_set >= 0.5 * len(solved)     # measured 88-100 %: the degenerate rest
                                                     # holds weakly active rows or not
    assert ctrl.fallbacks_ == 0


def test_warm_start_needs_fewer_iterations(monkeypatch):
    """The reason for it: at the voltage limit the warm-started solves take fewer iterations
    than cold ones (measured 5.3 against 16.1 on average)."""
    kwargs, run = SCENARIOS["force step, voltage limit"]
    ctrl = MPC(DM, **kwargs)
    solved = _record(ctrl, run, monkeypatch)
    d = ctrl._dense
    work, state = active_set_workspace(d)
    x = np.empty(d.p_inv.shape[0])
    cold = []
    for q, lo, hi, *_ in solved:
        state[0] = 0
        solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi, 200, x,
                              work, state)
        cold.append(state[1])
    warm = [after[1] for _, _, _, _, after, _, _ in solved]
    assert np.mean(warm) < 0.6 * np.mean(cold)


def test_against_daqp_on_the_mpcs_qps(monkeypatch):
    daqp = pytest.importorskip("daqp")
    kwargs, run = SCENARIOS["stroke limit"]
    ctrl = MPC(DM, **kwargs)
    solved = _record(ctrl, run, monkeypatch)
    nv = ctrl._a_qp.shape[1]
    p = np.zeros((nv, nv))
    p[:ctrl.horizon, :ctrl.horizon] = 2.0 * ctrl.qp_.h
    p[-1, -1] = np.linalg.inv(ctrl._dense.p_inv)[-1, -1]
    a = ctrl._a_qp
    sense = np.zeros(a.shape[0], dtype=np.intc)
    for q, lo, hi, _, _, x_ours, _ in solved[::10]:
        x, _, exitflag, _ = daqp.solve(p, q, a, np.minimum(hi, 1e30), np.maximum(lo, -1e30),
                                       sense.copy())
        assert exitflag == 1
        assert np.abs(np.asarray(x) - x_ours).max() <= 1e-8 * (1.0 + np.abs(x_ours).max())


def _random_qp(rng, nv=6, m=10):
    g = rng.standard_normal((nv, nv))
    p = g @ g.T + 0.1 * np.eye(nv)
    q = 3.0 * rng.standard_normal(nv)
    a = rng.standard_normal((m, nv))
    a[1] = 2.0 * a[0]                                 # a row parallel to another
    lo, hi = -rng.uniform(0.1, 1.0, m), rng.uniform(0.1, 1.0, m)
    lo[rng.random(m) < 0.3] = -np.inf
    return dense_qp(p, a), q, lo, hi


def test_any_guess_ends_at_the_cold_optimum():
    """Random QPs, each from 20 guessed working sets: random rows (some with an infinite
    bound, both sides of a row, parallel ones), out-of-range and repeated indices, the
    solution's own set, everything: the same solution and working set as the cold start,
    and no failure where the cold start succeeds."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        d, q, lo, hi = _random_qp(rng)
        nv, m2 = d.p_inv.shape[0], d.gram.shape[0]
        work, state = active_set_workspace(d)
        x_cold, x = np.empty(nv), np.empty(nv)
        code = solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi, 200,
                                     x_cold, work, state)
        assert code == 0
        cold_set = _working_set(state)
        guesses = [list(cold_set), list(range(m2)), [-1, m2, 3, 3, 3 + m2 // 2]]
        guesses += [list(rng.choice(m2, size=rng.integers(1, nv + 3))) for _ in range(17)]
        for guess in guesses:
            guess = guess[:nv + 1]
            state[0], state[2] = len(guess), 0
            state[3:3 + len(guess)] = guess
            assert solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi,
                                         200, x, work, state) == 0
            assert np.abs(x - x_cold).max() <= 1e-9 * (1.0 + np.abs(x_cold).max())
            assert _working_set(state) == cold_set


def test_the_last_factor_is_reused_only_for_its_own_set():
    """Solved twice from its own working set, once with the factor the solve left and once
    refactored: the same solution; a changed set with the flag left on would be refactored
    (the flag is cleared by every solve that does not end solved)."""
    rng = np.random.default_rng(11)
    d, q, lo, hi = _random_qp(rng)
    nv = d.p_inv.shape[0]
    work, state = active_set_workspace(d)
    x1, x2 = np.empty(nv), np.empty(nv)
    assert solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi, 200,
                                 x1, work, state) == 0
    assert state[2] == 1 and state[0] > 0
    q2 = q + 0.01 * rng.standard_normal(nv)
    saved = state.copy()
    assert solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q2, lo, hi, 200,
                                 x1, work, state) == 0
    state[:] = saved
    state[2] = 0
    assert solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q2, lo, hi, 200,
                                 x2, work, state) == 0
    assert np.abs(x1 - x2).max() <= 1e-12 * (1.0 + np.abs(x2).max())
    # an infeasible QP (a row with l > u): the code is the cold start's, the set emptied
    lo_bad, hi_bad = lo.copy(), hi.copy()
    lo_bad[2], hi_bad[2] = 1.0, -1.0
    state[:] = saved
    assert solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo_bad, hi_bad,
                                 200, x1, work, state) == 1
    assert state[0] == 0 and state[2] == 0


def test_iteration_limit_keeps_its_meaning():
    """A warm start that runs out of iterations is repeated cold: a warm start never fails
    where the cold one succeeds, and a failure is reported with the cold start's code."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        d, q, lo, hi = _random_qp(rng, nv=8, m=14)
        nv, m2 = d.p_inv.shape[0], d.gram.shape[0]
        work, state = active_set_workspace(d)
        x = np.empty(nv)
        for max_iter in range(0, 12):
            state[0] = 0
            cold = solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi,
                                         max_iter, x, work, state)
            guess = list(rng.choice(m2, size=nv, replace=False))
            state[0], state[2] = nv, 0
            state[3:3 + nv] = guess
            warm = solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi,
                                         max_iter, x, work, state)
            assert warm == 0 or warm == cold
            if cold == 0:
                assert warm == 0

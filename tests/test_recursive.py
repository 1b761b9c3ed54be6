"""Recursive least squares and recursive ARX (tlw.identify.recursive).

References: Ljung, System Identification, 2nd ed., 1999, sec. 11.2 (RLS with forgetting and
its equivalence with the regularised batch estimate); Astrom & Wittenmark, Adaptive Control,
2nd ed., 1995, sec. 11.2 (estimator wind-up and the bounded-trace remedy).
"""

from fractions import Fraction as F

import numpy as np
import pytest

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.recursive import RecursiveARX, RecursiveLeastSquares


def _arx_data(n, seed, a=(-1.5, 0.7), b=(0.5, 0.25), nk=1, noise=0.05):
    """y(t) = -a1 y(t-1) - a2 y(t-2) + b1 u(t-nk) + b2 u(t-nk-1) + e(t), white u and e."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = noise * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(n):
        acc = e[t]
        for i, ai in enumerate(a):
            if t - 1 - i >= 0:
                acc -= ai * y[t - 1 - i]
        for j, bj in enumerate(b):
            if t - nk - j >= 0:
                acc += bj * u[t - nk - j]
        y[t] = acc
    return u, y


def _regressors(u, y, na, nb, nk):
    """Phi (n, na+nb) with the zero history the recursive estimator assumes."""
    n = len(y)
    yp = np.r_[np.zeros(na), y]
    up = np.r_[np.zeros(nk + nb), u]
    rows = []
    for t in range(n):
        rows.append([-yp[na + t - 1 - i] for i in range(na)]
                    + [up[nk + nb + t - nk - j] for j in range(nb)])
    return np.array(rows)


def test_two_steps_match_hand_computation():
    # lambda = 0.9, P0 = 10 I, theta0 = 0; phi1 = [1, 2], y1 = 3; phi2 = [1, -1], y2 = 1/2.
    # Step 1: P0 phi1 = [10, 20], phi1' P0 phi1 = 50, denominator 50.9, eps1 = 3:
    #   theta1 = [10, 20] * 3 / 50.9 = [300/509, 600/509]
    #   P1 = (10 I - [[100, 200], [200, 400]] / 50.9) / 0.9 = [[40900, -20000], [-20000, 10900]] / 4581
    # Step 2: P1 phi2 = [60900, -30900] / 4581, phi2' P1 phi2 = 91800 / 4581,
    #   denominator 0.9 + 91800/4581 = 95922.9 / 4581, eps2 = 1/2 - (300 - 600)/509 = 554.5/509
    #   theta2 = theta1 + [60900, -30900] / 95922.9 * 554.5 / 509
    #   P2 = (P1 - (P1 phi2)(P1 phi2)' / (95922.9/4581)) / 0.9
    lam = F(9, 10)
    theta1 = [F(300, 509), F(600, 509)]
    p1 = [[F(40900, 4581), F(-20000, 4581)], [F(-20000, 4581), F(10900, 4581)]]
    pphi = [F(60900, 4581), F(-30900, 4581)]
    den = F(959229, 10) / 4581
    eps2 = F(5545, 10) / 509
    theta2 = [theta1[i] + pphi[i] / den * eps2 for i in range(2)]
    p2 = [[(p1[i][j] - pphi[i] * pphi[j] / den) / lam for j in range(2)] for i in range(2)]

    rls = RecursiveLeastSquares(2, forgetting=0.9, initial_covariance=10.0)
    th1 = rls.update([1.0, 2.0], 3.0)
    np.testing.assert_allclose(th1, [float(v) for v in theta1], rtol=1e-14)  # float round-off
    np.testing.assert_allclose(rls.covariance, [[float(v) for v in r] for r in p1], rtol=1e-13)
    th2 = rls.update([1.0, -1.0], 0.5)
    # Round-off of a few float operations on O(1) numbers.
    np.testing.assert_allclose(th2, [float(v) for v in theta2], rtol=1e-13)
    np.testing.assert_allclose(rls.covariance, [[float(v) for v in r] for r in p2], rtol=1e-12)


def test_forgetting_one_equals_batch_least_squares():
    na, nb, nk = 2, 2, 1
    u, y = _arx_data(600, seed=3)
    est = RecursiveARX(na, nb, nk, forgetting=1.0, initial_covariance=1e4)
    for ut, yt in zip(u, y):
        theta = est.step(ut, yt)
    phi = _regressors(u, y, na, nb, nk)
    # Ljung 1999 eq. 11.16: with lambda = 1 RLS is the LS estimate regularised by P0^-1.
    reg = np.linalg.solve(phi.T @ phi + 1e-4 * np.eye(4), phi.T @ y)
    np.testing.assert_allclose(theta, reg, rtol=1e-9, atol=1e-12)  # same estimate, round-off only
    plain = np.linalg.lstsq(phi, y, rcond=None)[0]
    # The prior's weight 1e-4 against Phi'Phi ~ 600 moves the estimate by ~1e-7 relative.
    np.testing.assert_allclose(theta, plain, rtol=1e-5)
    # And both recover the true system (600 samples, noise 0.05: standard errors ~ 2e-3).
    np.testing.assert_allclose(theta, [-1.5, 0.7, 0.5, 0.25], atol=0.02)


def test_tracks_parameter_jump_with_forgetting():
    # y(t) = 0.8 y(t-1) + b u(t-1) + e, b jumps 0.5 -> 1.0 at t = 2000.
    rng = np.random.default_rng(1)
    n, jump = 4000, 2000
    u = rng.standard_normal(n)
    e = 0.01 * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.8 * y[t - 1] + (0.5 if t < jump else 1.0) * u[t - 1] + e[t]

    def estimates(forgetting):
        est = RecursiveARX(1, 1, 1, forgetting=forgetting)
        return np.array([est.step(a, b) for a, b in zip(u, y)])

    th = estimates(0.98)
    assert abs(th[jump - 1, 1] - 0.5) < 0.01       # converged to the old value before the jump
    # Old data weigh lambda^k: they fall below 5 % after ln(0.05)/ln(0.98) = 148 samples, so
    # from 150 samples after the jump on both parameters stay within 5 % (measured: 108).
    settle = 150
    assert np.all(np.abs(th[jump + settle:, 1] - 1.0) < 0.05)
    assert np.all(np.abs(th[jump + settle:, 0] + 0.8) < 0.04)
    # Without forgetting the old data keep half the weight: still far off.
    th1 = estimates(1.0)
    assert abs(th1[jump + settle, 1] - 1.0) > 0.2


def test_no_windup_under_zero_excitation():
    u, y = _arx_data(500, seed=5)
    est = RecursiveARX(2, 2, 1, forgetting=0.95)
    textbook = RecursiveARX(2, 2, 1, forgetting=0.95, max_trace=np.inf)
    for ut, yt in zip(u, y):
        est.step(ut, yt)
        textbook.step(ut, yt)
    for _ in range(3):                               # flush the regressor history
        est.step(0.0, 0.0)
        textbook.step(0.0, 0.0)
    theta_before = est.theta
    bound = 4 * 1e4                                  # default max_trace = trace(P0)
    for _ in range(20000):                           # a settled loop: u = y = 0, phi = 0
        est.step(0.0, 0.0)
        textbook.step(0.0, 0.0)
    p = est.covariance
    assert np.all(np.isfinite(p)) and np.trace(p) <= bound * (1 + 1e-12)
    assert np.linalg.eigvalsh(p).min() > 0           # still positive definite
    np.testing.assert_array_equal(est.theta, theta_before)   # phi = 0: no information, no change
    # The textbook update divides P by 0.95 every sample: 0.95^-20000 overflows.
    assert not np.all(np.isfinite(textbook.covariance)) or np.trace(textbook.covariance) > 1e100
    # Excitation returns: the guarded estimator re-converges without blowing up.
    u2, y2 = _arx_data(300, seed=6, noise=0.005)
    for ut, yt in zip(u2, y2):
        theta = est.step(ut, yt)
    # A memory of 1/(1 - 0.95) = 20 samples at noise 0.005: errors ~ 1e-2 (measured 1.6e-3).
    np.testing.assert_allclose(theta, [-1.5, 0.7, 0.5, 0.25], atol=0.03)


def test_constant_regressor_keeps_covariance_bounded():
    # A step held for long: phi constant, only one direction excited.
    est = RecursiveARX(2, 2, 1, forgetting=0.98)
    for _ in range(5000):
        est.step(1.0, 2.0)
    p = est.covariance
    assert np.trace(p) <= 4e4 * (1 + 1e-12) and np.linalg.eigvalsh(p).min() > 0
    assert np.all(np.isfinite(est.theta))


def test_observe_then_record_equals_step():
    u, y = _arx_data(200, seed=7, nk=2)
    a = RecursiveARX(2, 2, 2, forgetting=0.99)
    b = RecursiveARX(2, 2, 2, forgetting=0.99)
    for ut, yt in zip(u, y):
        ta = a.step(ut, yt)
        tb = b.observe(yt)
        b.record_input(ut)
        np.testing.assert_array_equal(ta, tb)       # the same arithmetic in the same order
    with pytest.raises(IdentificationError, match="nk >= 1"):
        RecursiveARX(1, 1, 0).observe(1.0)


def test_model_predicts_like_the_arx_predictor():
    u, y = _arx_data(800, seed=8, noise=0.02)
    est = RecursiveARX(2, 2, 1, forgetting=1.0)
    for ut, yt in zip(u, y):
        theta = est.step(ut, yt)
    model = est.model(1e-3, input_name="u_V", output_name="y_m")
    assert model.kind == "arx" and model.parameter_names == ("a1", "a2", "b1", "b2")
    assert model.covariance.shape == (4, 4) and model.noise_variance[0] == pytest.approx(4e-4, rel=0.2)
    exp = Experiment.from_arrays(u=u, y=y, dt_s=1e-3, input_names=("u_V",), output_names=("y_m",))
    phi = _regressors(u, y, 2, 2, 1)
    # One-step prediction of the innovations form = phi' theta (after the 2-sample start).
    np.testing.assert_allclose(model.predict(exp, 1, x0=np.zeros(2))[:, 0], phi @ theta, atol=1e-9)
    # Transfer function poles are the roots of z^2 + a1 z + a2.
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(model.state_space()[0])),
                               np.sort_complex(np.roots([1.0, *theta[:2]])), rtol=1e-10)


def test_direct_feedthrough_model():
    u, y = _arx_data(400, seed=9, a=(-0.5,), b=(0.3, 0.2), nk=0, noise=0.0)
    est = RecursiveARX(1, 2, 0, forgetting=1.0)
    for ut, yt in zip(u, y):
        est.step(ut, yt)
    a, b, c, d, k = est.model(0.01).state_space()
    assert d[0, 0] == pytest.approx(0.3, rel=1e-3)   # b1 is the feed-through (prior bias ~1e-6)


def test_settings_are_validated():
    with pytest.raises(IdentificationError, match=r"forgetting: expected a factor in \(0, 1\]"):
        RecursiveLeastSquares(2, forgetting=1.5)
    with pytest.raises(IdentificationError, match="n_params"):
        RecursiveLeastSquares(0)
    with pytest.raises(IdentificationError, match="initial_covariance"):
        RecursiveLeastSquares(2, initial_covariance=-1.0)
    with pytest.raises(IdentificationError, match="theta0"):
        RecursiveLeastSquares(2, theta0=[1.0, 2.0, 3.0])
    with pytest.raises(IdentificationError, match=r"phi: expected shape \(2,\)"):
        RecursiveLeastSquares(2).update([1.0], 0.0)
    with pytest.raises(IdentificationError, match="nb"):
        RecursiveARX(2, 0)
    with pytest.raises(IdentificationError, match="finite"):
        RecursiveARX(2, 2).step(np.nan, 0.0)


def test_step_runs_the_compiled_kernel():
    """The per-sample update is the compiled kernel (its speed is measured in the benchmarks,
    not judged here): after a step, numba holds a compiled signature of it."""
    from tlw.identify import recursive
    est = RecursiveARX(4, 4, 1, forgetting=0.98)
    est.step(0.0, 0.0)
    est.step(1.0, 0.5)
    assert recursive._arx_kernel.signatures


def test_agrees_with_batch_arx_estimator():
    arx = pytest.importorskip("tlw.identify.arx")    # the batch estimator (Ljung 1999 sec. 4.2)
    u, y = _arx_data(600, seed=3)
    est = RecursiveARX(2, 2, 1, forgetting=1.0)
    for ut, yt in zip(u, y):
        est.step(ut, yt)
    batch = arx.ARX(2, 2, 1).fit(Experiment.from_arrays(u, y, 1e-3)).model_
    rec = est.model(1e-3, input_name=batch.input_names[0], output_name=batch.output_names[0])
    # RLS also uses the two zero-padded start rows and the prior 1/P0: a change of O(1/N)
    # of the estimate (measured 1.1e-4), ten times below its standard error (~2e-3).
    np.testing.assert_allclose(rec.parameters, batch.parameters, atol=1e-3)
    assert rec.parameter_names == batch.parameter_names
    for m_rec, m_batch in zip(rec.state_space(), batch.state_space()):  # same realisation
        np.testing.assert_allclose(m_rec, m_batch, atol=1e-3)

"""Subspace identification (N4SID, PO-MOESP): truth recovery on known discrete systems.

Reference: Van Overschee & De Moor, Subspace Identification for Linear Systems (1996): on
noise-free data from a system of order n with a persistently exciting input, the subspace
estimate is exact (Theorem 2, Sec. 2.3), and with noise it is consistent; Verhaegen,
Automatica 30 (1994) for PO-MOESP. The true systems below are made up for the tests.
"""


import control
import numpy as np
import pytest
import scipy.linalg

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.models import LinearModel
from tlw.identify.subspace import Subspace

# A 4th-order SISO system, eigenvalues 0.9 e^(+-0.3j), 0.7, 0.95, in controllable form.
POLES = np.array([0.9 * np.exp(0.3j), 0.9 * np.exp(-0.3j), 0.7, 0.95])
SISO = control.ss(control.tf([0.5, -0.2, 0.1], np.real(np.poly(POLES)), 1.0))
DT = 0.01


def _arrays(sys):
    return [np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D)]


def _run(sys, n, *, noise=0.0, k=None, e_std=0.0, x0=None, seed=0):
    """Simulate x+ = A x + B u + K e, y = C x + D u + e (+ white measurement noise)."""
    a, b, c, d = _arrays(sys)
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, b.shape[1]))
    e = e_std * rng.standard_normal((n, c.shape[0]))
    k = np.zeros((a.shape[0], c.shape[0])) if k is None else k
    x = np.zeros(a.shape[0]) if x0 is None else np.array(x0, float)
    y = np.empty((n, c.shape[0]))
    for t in range(n):
        y[t] = c @ x + d @ u[t] + e[t]
        x = a @ x + b @ u[t] + k @ e[t]
    y += noise * rng.standard_normal(y.shape)
    names = dict(input_names=[f"u{j}_V" for j in range(u.shape[1])],
                 output_names=[f"y{j}_m" for j in range(y.shape[1])])
    return Experiment.from_arrays(u, y, DT, **names)


def _eig(model):
    return np.sort_complex(np.linalg.eigvals(model.sys.A))


def _freq_error(model, sys, n_points=20):
    """Max relative error of the frequency response on [0.01, pi] rad/sample."""
    z = np.exp(1j * np.linspace(0.01, np.pi, n_points))
    a, b, c, d = _arrays(sys)
    ae, be, ce, de = [np.asarray(m) for m in (model.sys.A, model.sys.B, model.sys.C, model.sys.D)]
    err = 0.0
    for zz in z:
        g = c @ np.linalg.solve(zz * np.eye(len(a)) - a, b) + d
        ge = ce @ np.linalg.solve(zz * np.eye(len(ae)) - ae, be) + de
        err = max(err, np.abs(ge - g).max() / np.abs(g).max())
    return err


@pytest.mark.parametrize("method", ["n4sid", "moesp"])
def test_noise_free_recovers_the_system(method):
    est = Subspace(method=method, bootstrap=None).fit(_run(SISO, 3000, x0=[1, -1, 0.5, 2]))
    # Order from the singular values: 4 significant, the rest at rounding level.
    assert est.order_ == 4
    assert est.singular_values_[4] < 1e-6 * est.singular_values_[3]
    # Noise-free data: exact up to rounding (measured 1e-13); 1e-6 is the floor and
    # leaves room for the 1e-7 relative cut of the pseudo-inverses.
    np.testing.assert_allclose(_eig(est.model_), np.sort_complex(POLES), atol=1e-6)
    assert _freq_error(est.model_, SISO) < 1e-6          # B, D and C too, same reason
    assert est.model_.kind == "ss" and est.model_.sys.dt == DT


@pytest.mark.parametrize("method", ["n4sid", "moesp"])
def test_measurement_noise_within_tolerance(method):
    exp = _run(SISO, 20000, noise=0.1, seed=3)
    est = Subspace(method=method, bootstrap=None).fit(exp)
    assert est.order_ == 4                               # gap criterion finds the true order
    # Spread of the eigenvalues over 8 seeds at this SNR: at most 4.3e-4; 3e-3 is ~7x that.
    np.testing.assert_allclose(_eig(est.model_), np.sort_complex(POLES), atol=3e-3)
    # Measurement noise only: the innovations variance is the noise variance (0.01); 10 %
    # covers the estimate's sampling spread (2/sqrt(N) ~ 1.4 %) and the small K it sees.
    assert est.model_.noise_variance[0] == pytest.approx(0.01, rel=0.1)


def test_methods_agree_on_the_same_data():
    # Two derivations of A (shift invariance vs state regression) on one data set: the
    # robust N4SID and PO-MOESP share the weighted SVD (Van Overschee & De Moor 1995), and
    # their A estimates coincide to rounding here (measured 1e-15).
    exp = _run(SISO, 5000, noise=0.05, seed=5)
    a = Subspace(4, method="n4sid", bootstrap=None).fit(exp)
    b = Subspace(4, method="moesp", bootstrap=None).fit(exp)
    np.testing.assert_allclose(a.singular_values_, b.singular_values_, rtol=1e-12)
    np.testing.assert_allclose(_eig(a.model_), _eig(b.model_), atol=1e-8)


def test_mimo_two_by_two():
    rng = np.random.default_rng(7)
    a = np.diag([0.8, 0.5, -0.6, 0.9]) + 0.05 * rng.standard_normal((4, 4))
    sys = control.ss(a, rng.standard_normal((4, 2)), rng.standard_normal((2, 4)),
                     [[0.3, 0.0], [0.1, -0.2]], 1.0)
    exp = _run(sys, 4000, seed=8)
    for method in ("n4sid", "moesp"):
        est = Subspace(method=method, bootstrap=None).fit(exp)
        assert est.order_ == 4
        # Noise-free: exact up to rounding, as in the SISO case.
        np.testing.assert_allclose(_eig(est.model_), np.sort_complex(np.linalg.eigvals(a)), atol=1e-6)
        assert _freq_error(est.model_, sys) < 1e-6
        assert est.model_.sys.ninputs == 2 and est.model_.sys.noutputs == 2


def test_several_experiments_are_stacked_not_concatenated():
    e1 = _run(SISO, 400, x0=[3, -2, 1, 5], seed=11)
    e2 = _run(SISO, 400, x0=[-4, 1, 2, -3], seed=12)
    est = Subspace(4, method="moesp", bootstrap=None).fit([e1, e2])
    # Noise-free records, each with its own initial state: exact (same reason as above).
    np.testing.assert_allclose(_eig(est.model_), np.sort_complex(POLES), atol=1e-6)
    assert len(est.x0_) == 2
    for exp, x0 in zip((e1, e2), est.x0_):               # the initial states fit each record
        np.testing.assert_allclose(est.model_.simulate(exp, x0=x0), exp.y, atol=1e-6)
    # Joining the two records into one signal puts a state jump at the seam that no
    # 4th-order system explains; the estimate is then visibly off.
    joined = Experiment.from_arrays(np.vstack([e1.u, e2.u]), np.vstack([e1.y, e2.y]), DT)
    bad = Subspace(4, method="moesp", bootstrap=None).fit(joined)
    assert np.abs(_eig(bad.model_) - np.sort_complex(POLES)).max() > 1e-4


def test_innovations_gain_improves_one_step_prediction():
    # Innovations-form data: process noise K e and measurement noise e.
    a = scipy.linalg.block_diag([[0.9 * np.cos(0.3), 0.9 * np.sin(0.3)],
                                 [-0.9 * np.sin(0.3), 0.9 * np.cos(0.3)]], 0.7, 0.95)
    sys = control.ss(a, [[1.0], [0.5], [0.8], [0.3]], [[1.0, 0.0, 0.6, 0.4]], 0.0, 1.0)
    k_true = np.array([[0.5], [0.2], [0.3], [0.4]])
    est = Subspace(4, horizon=20, bootstrap=None).fit(_run(sys, 20000, k=k_true, e_std=0.5, seed=1))
    val = _run(sys, 5000, k=k_true, e_std=0.5, seed=99)
    m = est.model_
    oe = LinearModel(kind="ss", sys=m.sys, dt_s=m.dt_s, input_names=m.input_names,
                     output_names=m.output_names)                       # same model, K = 0
    truth = LinearModel(kind="ss", sys=control.ss(a, sys.B, sys.C, sys.D, DT), dt_s=DT,
                        input_names=m.input_names, output_names=m.output_names, K=k_true)
    mse = lambda model: float(np.mean((val.y - model.predict(val, 1))[50:] ** 2))  # noqa: E731
    assert m.settings["kalman"] == "riccati"
    assert mse(m) < 0.5 * mse(oe)                 # measured 0.243 vs 0.814
    # The optimal predictor's error is the innovations variance 0.25; the fitted one is
    # within 3 % of the true Kalman predictor on fresh data (measured 0.05 %).
    assert mse(m) < 1.03 * mse(truth)


def test_bootstrap_covariance_matches_monte_carlo():
    # D is basis-independent, so its spread over repeated experiments is a reference.
    sys = control.ss([[0.9 * np.cos(0.3), 0.9 * np.sin(0.3)], [-0.9 * np.sin(0.3), 0.9 * np.cos(0.3)]],
                     [[1.0], [0.5]], [[1.0, 0.3]], [[0.5]], 1.0)
    d_hat = [Subspace(2, bootstrap=None).fit(_run(sys, 2000, noise=0.3, seed=s)).model_.parameters[-1]
             for s in range(30)]
    mc = np.std(d_hat, ddof=1)                    # measured 0.0069
    bd = Subspace(2, bootstrap="bd", seed=1).fit(_run(sys, 2000, noise=0.3, seed=100)).model_
    full = Subspace(2, bootstrap="full", seed=1).fit(_run(sys, 2000, noise=0.3, seed=100)).model_
    # 30 Monte Carlo runs give the reference to ~13 %; 200 (bd) and 20 (full) replicates
    # give theirs to 5 % and 16 %: factors 1.5 and 2 cover both.
    assert mc / 1.5 < bd.parameter_std[-1] < 1.5 * mc
    assert mc / 2 < full.parameter_std[-1] < 2 * mc
    n_a = 4
    assert np.all(np.isnan(bd.covariance[:n_a, :n_a]))           # bd holds A, C: not estimated
    assert np.all(np.isfinite(full.covariance))
    assert bd.parameter_names[:2] == ("A[0,0]", "A[0,1]") and bd.parameter_names[-1] == "D[0,0]"


def test_aic_selects_an_order_and_bad_settings_raise():
    exp = _run(SISO, 5000, noise=0.02, seed=4)
    # AIC of the fitted models: at least the true order here (it may overfit by design).
    assert Subspace(criterion="aic", bootstrap=None).fit(exp).order_ >= 4
    with pytest.raises(IdentificationError, match="method"):
        Subspace(method="cva").fit(exp)
    with pytest.raises(IdentificationError, match="horizon"):
        Subspace(6, horizon=3).fit(exp)
    with pytest.raises(IdentificationError, match="data"):
        Subspace(2, horizon=10).fit(exp.window(0, 30))
    sine = Experiment.from_arrays(np.sin(0.3 * np.arange(1000)), exp.y[:1000, 0], DT)
    with pytest.raises(IdentificationError, match="persistent excitation"):
        Subspace(2).fit(sine)                    # one sinusoid excites order 2 < 2i = 20
    other = exp.replace(input_names=("command_V",))
    with pytest.raises(IdentificationError, match="expected signals"):
        Subspace(2).fit([exp, other])

"""The linear algebra of the MPC: prediction model, cost, target, observer and the condensed QP.

Everything here but the solver and :func:`qp_data` is computed once, when the controller is
built; :mod:`tlw.design.mpc` only evaluates the affine maps each sample. Notation (deviations
from the operating point):

- plant ``x+ = A x + B u + Bd d``, stroke ``y = C x + Cd d``, with ``d`` a constant
  disturbance: an input disturbance (``Bd = B, Cd = 0``) or an output one (``Bd = 0, Cd = 1``)
  (Pannocchia & Rawlings, AIChE J. 49(2), 2003; Maeder, Borrelli & Morari, Automatica 45(10),
  2009);
- the controller's state ``z = [x; u_prev]`` (and ``xi``, the integral of the tracking error
  [m s], for integral action), so that the rate of the input is a function of ``(z, u)``;
- the stage cost ``l(z, u) = q (C x - r)^2 + r_rate (u - u_prev)^2 + r_input (u - u_s)^2
  (+ q_int xi^2)``, summed over ``k = 0 .. N-1``, plus a terminal cost ``z_N' P z_N`` in the
  deviations from the target ``(x_s, u_s)`` -- ``P`` the stage weight (the output also counted
  at ``k = N``) or the solution of the discrete algebraic Riccati equation (then the
  unconstrained MPC is the infinite-horizon LQ regulator);
- the condensed QP over the deviations ``U~ = U - u_s`` [V]: ``min U~' H U~ + g(z~0)' U~``, with
  ``g = 2 F z~0`` and the stroke predictions ``y~ = Phi_y z~0 + Gamma_y U~`` for ``k = 1 .. N``
  and a look-ahead past the horizon (:func:`condense`);
- a dense QP solver for it (:func:`solve_dual_active_set`, warm-started from the last
  sample's working set) and the same problem stated for cvxpy (:func:`cvxpy_problem`);
- the one per-sample evaluation kept here, :func:`qp_data`: the QP's bounds, the
  unconstrained check and the linear cost in one compiled call (the online path's).

The model's states are rescaled by a diagonal similarity transform (:func:`balance`): the
linearised plant mixes metres and pascals (entries from 1e-8 to 1e5), which the Riccati
equations and the QP do not like.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numba import njit

__all__ = ["balance", "PredictionModel", "CondensedQP", "prediction_model", "condense",
           "constraint_matrix", "STROKE_UNIT_M", "target_map", "kalman_gain", "dare_terminal",
           "cvxpy_problem", "DenseQP", "dense_qp", "active_set_workspace",
           "solve_dual_active_set", "qp_data"]


def balance(a: np.ndarray, b: np.ndarray, c: np.ndarray, n_samples: int = 1000
            ) -> tuple[np.ndarray, ...]:
    """Diagonal similarity ``x = T x_b`` that gives every state the size of its response to a
    unit input step over ``n_samples`` samples (powers of two, so exact), for the system
    ``a, b, c``; returns ``(A_b, B_b, C_b, t)`` with ``T = diag(t)``."""
    n = a.shape[0]
    x = np.zeros(n)
    peak = np.zeros(n)
    bb = b.reshape(n)
    for _ in range(n_samples):
        x = a @ x + bb
        peak = np.maximum(peak, np.abs(x))
    ok = np.isfinite(peak) & (peak > 0)
    t = np.where(ok, 2.0 ** np.round(np.log2(np.where(ok, peak, 1.0))), 1.0)
    tinv = 1.0 / t
    return (tinv[:, None] * a * t[None, :], tinv[:, None] * b.reshape(n, -1), c * t[None, :], t)


@dataclass(frozen=True, eq=False)
class PredictionModel:
    """The controller's augmented prediction model and its stage cost.

    ``a, b`` : the plant (balanced); ``c`` (1, n); ``bd`` (n,), ``cd`` : the disturbance;
    ``az (nz, nz), bz (nz,)`` : the controller state ``z = [x; u_prev (; xi)]``;
    ``qz (nz, nz), sz (nz,), rz`` : ``l = z' Qz z + 2 z' Sz u + Rz u^2``; ``pz (nz, nz)`` : the
    terminal weight; ``cz (nz,)`` : the stroke from ``z``; ``integral`` : whether ``z`` carries
    the error integral ``xi``.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    bd: np.ndarray
    cd: float
    az: np.ndarray
    bz: np.ndarray
    cz: np.ndarray
    qz: np.ndarray
    sz: np.ndarray
    rz: float
    pz: np.ndarray
    integral: bool


def prediction_model(a, b, c, *, q_output: float, q_velocity: float, r_rate: float,
                     r_input: float, disturbance: str, integral_weight: float | None,
                     sample_time_s: float, terminal: str) -> PredictionModel:
    """Build :class:`PredictionModel` of the plant ``a, b, c`` at ``sample_time_s`` [s] (see the
    module docstring for the meaning of each term): weights ``q_output`` [1/m^2] of the
    stroke, ``r_rate`` and ``r_input`` [1/V^2] of the input's change and distance to the
    target; ``disturbance`` "input" or "output"; ``integral_weight`` [1/(m s)^2] of the error
    integral (None: no integral); ``terminal`` "dare" or "output".

    ``q_velocity`` [s^2/m^2] weights the stroke rate over the next sample,
    ``(y_k+1 - y_k) / Ts = (C (A - I) x_k + C B u_k) / Ts`` (exact in the deviations, since
    the target is a steady state): it damps the approach and removes the overshoot of an
    output-only weight."""
    n = a.shape[0]
    b = b.reshape(n)
    c = c.reshape(1, n)
    bd, cd = (b.copy(), 0.0) if disturbance == "input" else (np.zeros(n), 1.0)
    integral = integral_weight is not None
    nz = n + 1 + int(integral)
    az = np.zeros((nz, nz))
    az[:n, :n] = a
    bz = np.zeros(nz)
    bz[:n] = b
    bz[n] = 1.0
    qz = np.zeros((nz, nz))
    qz[:n, :n] = q_output * (c.T @ c)
    qz[n, n] = r_rate
    sz = np.zeros(nz)
    sz[n] = -r_rate
    rz = r_rate + r_input
    cz = np.zeros(nz)
    cz[:n] = c[0]
    if q_velocity > 0:
        ev = np.zeros(nz)
        ev[:n] = c[0] @ (a - np.eye(n)) / sample_time_s
        eu = float(c[0] @ b) / sample_time_s
        qz += q_velocity * np.outer(ev, ev)
        sz += q_velocity * eu * ev
        rz += q_velocity * eu * eu
    if integral:
        az[n + 1, :n] = -sample_time_s * c[0]     # xi+ = xi + Ts (r - y)
        az[n + 1, n + 1] = 1.0
        qz[n + 1, n + 1] = integral_weight
    pz = dare_terminal(az, bz, qz, sz, rz) if terminal == "dare" else qz.copy()
    return PredictionModel(a, b, c, bd, cd, az, bz, cz, qz, sz, rz, pz, integral)


def dare_terminal(az, bz, qz, sz, rz) -> np.ndarray:
    """The infinite-horizon cost-to-go ``P`` of the stage cost ``z' qz z + 2 z' sz u + rz u^2``
    of the system ``az, bz`` (scipy's DARE with the cross term)."""
    p = sla.solve_discrete_are(az, bz[:, None], qz, np.array([[rz]]), s=sz[:, None])
    return 0.5 * (p + p.T)


@dataclass(frozen=True, eq=False)
class CondensedQP:
    """``J(U~) = U~' H U~ + 2 (F z~0)' U~ + const`` and the predicted stroke deviations
    ``y~ = Phi_y z~0 + Gamma_y U~`` [m] at ``k = 1..N`` and then at every ``stride``-th sample of
    the look-ahead (``tail`` samples after ``N``, under the LQ law); ``k_lq`` (nz,) the first
    row of the unconstrained minimiser ``U~* = -H^-1 F z~0`` (the finite-horizon LQ gain) and
    ``kfull`` (N, nz) all of it; ``tail_map`` the look-ahead's strokes from ``z~_N``. The
    fields ``h``, ``f``, ``phi_y``, ``gamma_y`` are H, F, Phi_y, Gamma_y."""

    h: np.ndarray
    f: np.ndarray
    phi_y: np.ndarray
    gamma_y: np.ndarray
    kfull: np.ndarray
    tail_map: np.ndarray

    @property
    def k_lq(self) -> np.ndarray:
        return self.kfull[0]


def condense(model: PredictionModel, horizon: int, *, tail: int = 0, stride: int = 5
             ) -> CondensedQP:
    """Eliminate the states of ``model``: ``Z = Phi z0 + Gamma U`` stacked over ``k = 0 .. N``
    (``N = horizon``), the look-ahead's strokes every ``stride`` samples.

    The look-ahead extends the stroke predictions past the horizon with the inputs of the
    infinite-horizon LQ law ``u~ = K z~`` ("dual-mode" prediction, Rossiter, Kouvaritakis &
    Rice, Automatica 34(1), 1998): the cost is unchanged (the Riccati terminal cost is that
    law's cost-to-go) but the soft stroke limit is seen ``tail`` samples further, long
    enough for the axis to brake, which a 20-sample horizon at 1 kHz is not."""
    az, bz, nz, n_h = model.az, model.bz, model.az.shape[0], horizon
    phi = np.zeros(((n_h + 1) * nz, nz))
    gam = np.zeros(((n_h + 1) * nz, n_h))
    ak = np.eye(nz)
    for k in range(n_h + 1):
        phi[k * nz:(k + 1) * nz] = ak
        ak = az @ ak
    for k in range(1, n_h + 1):                 # z_k = A z_{k-1} + B u_{k-1}
        prev = gam[(k - 1) * nz:k * nz]
        gam[k * nz:(k + 1) * nz] = az @ prev
        gam[k * nz:(k + 1) * nz, k - 1] += bz
    qbar = sla.block_diag(*([model.qz] * n_h + [model.pz]))
    sbar = np.zeros(((n_h + 1) * nz, n_h))
    for k in range(n_h):
        sbar[k * nz:(k + 1) * nz, k] = model.sz
    h = gam.T @ qbar @ gam + gam.T @ sbar + sbar.T @ gam + model.rz * np.eye(n_h)
    h = 0.5 * (h + h.T)
    f = gam.T @ qbar @ phi + sbar.T @ phi
    cy = sla.block_diag(*([model.cz[None, :]] * (n_h + 1)))[1:, :]   # rows k = 1..N
    phi_y = cy @ phi
    gamma_y = cy @ gam
    tail_map = np.zeros((0, nz))
    if tail > 0:
        p = dare_terminal(az, bz, model.qz, model.sz, model.rz)
        k_inf = -(bz @ p @ az + model.sz) / (model.rz + bz @ p @ bz)
        acl = az + np.outer(bz, k_inf)
        rows, ak = [], np.eye(nz)
        for j in range(1, tail + 1):
            ak = acl @ ak
            if j % stride == 0:
                rows.append(model.cz @ ak)
        tail_map = np.array(rows)                         # y~ at N + j from z~_N
        phi_y = np.vstack([phi_y, tail_map @ phi[n_h * nz:]])
        gamma_y = np.vstack([gamma_y, tail_map @ gam[n_h * nz:]])
    kfull = -np.linalg.solve(h, f)
    return CondensedQP(h, f, phi_y, gamma_y, kfull, tail_map)


def target_map(model: PredictionModel) -> tuple[np.ndarray, np.ndarray]:
    """The steady state ``(x_s, u_s)`` of ``model`` for a stroke reference ``r`` and a
    disturbance ``d`` [m, V]: ``[I - A, -B; C, 0] [x_s; u_s] = [Bd d; r - Cd d]`` (Muske &
    Badgwell, J. Process Control 12, 2002). Returns ``(m_r, m_d)`` with ``[x_s; u_s] = m_r r +
    m_d d``."""
    n = model.a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = np.eye(n) - model.a
    m[:n, n] = -model.b
    m[n, :n] = model.c[0]
    if np.linalg.matrix_rank(m) < n + 1:
        raise ValueError("the model has a zero at z = 1: no steady state gives every stroke")
    minv = np.linalg.inv(m)
    rhs_d = np.r_[model.bd, -model.cd]
    return minv[:, n].copy(), minv @ rhs_d


def kalman_gain(a, b, c, bd, cd, *, input_noise: float, disturbance_noise: float,
                measurement_noise: float, with_disturbance: bool) -> np.ndarray:
    """Steady-state Kalman gain of the (augmented) model in filtered form: the correction
    ``x^_k|k = x^_k|k-1 + L (y_k - y^_k|k-1)``. Process noise enters at the plant input (std
    ``input_noise`` [V]) and, with the disturbance state, as a random walk of ``d``
    (``disturbance_noise`` per sample) [V or m]; ``measurement_noise`` [m] on the stroke. The
    plant is ``a, b, c``, the disturbance enters through ``bd`` and ``cd``, and
    ``with_disturbance`` adds its state."""
    n = a.shape[0]
    if with_disturbance:
        # Pannocchia & Rawlings (2003), eq. 7: rank [I - A, -Bd; C, Cd] = n + 1, numerically:
        # an output disturbance on the cylinder (pole at s = +4e-5 rad/s) gives 3.5e-8, an
        # input disturbance 6e-4, a stable plant's output disturbance ~1e-2.
        pr = np.block([[np.eye(n) - a, -bd[:, None]], [c, np.array([[cd]])]])
        sv = np.linalg.svd(pr, compute_uv=False)
        if sv[-1] <= 1e-6 * sv[0]:
            raise ValueError("the disturbance is not observable from the stroke (an output "
                             "disturbance on a plant with an integrator); use disturbance='input'")
        aa = np.block([[a, bd[:, None]], [np.zeros((1, n)), np.ones((1, 1))]])
        ca = np.r_[c[0], cd][None, :]
        g = np.zeros((n + 1, 2))
        g[:n, 0] = b
        g[n, 1] = 1.0
        w = np.diag([input_noise ** 2, disturbance_noise ** 2])
    else:
        aa, ca = a, c
        g = b.reshape(n, 1)
        w = np.array([[input_noise ** 2]])
    p = sla.solve_discrete_are(aa.T, ca.T, g @ w @ g.T, np.array([[measurement_noise ** 2]]))
    return (p @ ca.T / (ca @ p @ ca.T + measurement_noise ** 2)).reshape(-1)


#: The unit of the stroke rows and of their slack in the QP [m]: a micrometre, so that the
#: rows, the slack's weights and its column are all of order one (OSQP's relative
#: termination test is otherwise dominated by the slack's L1 weight and stops far too early).
STROKE_UNIT_M = 1e-6


def constraint_matrix(qp: CondensedQP, *, rate: bool, stroke: bool) -> np.ndarray:
    """Rows of ``l <= A v <= u`` of the condensed ``qp`` over ``v = [U~; eps]`` (``eps`` [um],
    the stroke slack, only with ``stroke``): the input ``U~`` (N rows); its rate (N rows:
    ``u~_0 - u~_prev``, then ``u~_k - u~_k-1``); the stroke in [um] ``Gamma_y U~ + eps >= lo`` and
    ``Gamma_y U~ - eps <= hi`` (one row each per prediction of ``Gamma_y``); ``eps >= 0``."""
    n_h = qp.h.shape[0]
    nv = n_h + int(stroke)
    rows = [np.eye(n_h, nv)]
    if rate:
        rows.append(np.eye(n_h, nv) - np.eye(n_h, nv, -1))
    if stroke:
        g = np.zeros((qp.gamma_y.shape[0], nv))
        g[:, :n_h] = qp.gamma_y / STROKE_UNIT_M
        g_lo, g_hi = g.copy(), g.copy()
        g_lo[:, n_h], g_hi[:, n_h] = 1.0, -1.0
        rows += [g_lo, g_hi, np.eye(1, nv, n_h)]
    return np.vstack(rows)


_CVX_UNIT_M = 1e-3    # cvxpy's stroke rows and slack in mm (Clarabel is most accurate so)


def cvxpy_problem(model: PredictionModel, horizon: int, m_r: np.ndarray, m_d: np.ndarray, *,
                  input_limit_V: float, rate_limit_V: float | None, stroke: bool,
                  slack_l1: float, slack_l2: float, tail_map: np.ndarray):
    """The same MPC as a sparse cvxpy problem (states as variables), with Parameters for the
    estimate ``x_hat`` (n), the disturbance ``d``, the clipped reference ``r``, the previous
    input ``u_prev``, the integral ``xi`` and the stroke bounds ``lo, hi`` (deviations, [m]).
    Returns ``(problem, parameters dict, u variable)``; DPP, so it is canonicalised once.
    ``model`` over ``horizon`` samples, targets ``m_r``, ``m_d`` of :func:`target_map`, the
    input limit ``input_limit_V`` [V] and rate limit ``rate_limit_V`` [V per sample, None:
    none], the stroke limits (``stroke``) with the slack weights ``slack_l1`` [1/m] and
    ``slack_l2`` [1/m^2], and the look-ahead ``tail_map`` of :class:`CondensedQP`."""
    import cvxpy as cp   # optional dependency: only the solver="cvxpy" path needs it

    n, n_h, nz = model.a.shape[0], horizon, model.az.shape[0]
    par = {"x_hat": cp.Parameter(n, name="x_hat"), "d": cp.Parameter(name="d"),
           "r": cp.Parameter(name="r"), "u_prev": cp.Parameter(name="u_prev"),
           "xi": cp.Parameter(name="xi"), "lo": cp.Parameter(name="lo"),
           "hi": cp.Parameter(name="hi")}
    x = cp.Variable((n_h + 1, n), name="x")
    u = cp.Variable(n_h, name="u")
    xs = m_r[:n] * par["r"] + m_d[:n] * par["d"]
    us = m_r[n] * par["r"] + m_d[n] * par["d"]
    w = np.block([[model.qz, model.sz[:, None]], [model.sz[None, :], np.array([[model.rz]])]])
    lw = _psd_factor(w)
    lp = _psd_factor(model.pz)
    cons = [x[0] == par["x_hat"]]
    cost = 0
    xi = par["xi"]
    for k in range(n_h):
        up = par["u_prev"] if k == 0 else u[k - 1]
        parts = [x[k] - xs, cp.reshape(up - us, (1,), order="C")]
        if model.integral:
            parts.append(cp.reshape(xi, (1,), order="C"))
        zk = cp.hstack(parts)
        cost += cp.sum_squares(lw @ cp.hstack([zk, cp.reshape(u[k] - us, (1,), order="C")]))
        cons.append(x[k + 1] == model.a @ x[k] + model.b * u[k] + model.bd * par["d"])
        if model.integral:
            xi = xi + model.az[nz - 1, :n] @ (x[k] - xs)      # xi+ = xi - Ts C x~
    parts = [x[n_h] - xs, cp.reshape(u[n_h - 1] - us, (1,), order="C")]
    if model.integral:
        parts.append(cp.reshape(xi, (1,), order="C"))
    z_n = cp.hstack(parts)
    cost += cp.sum_squares(lp @ z_n)
    cons += [u <= input_limit_V, u >= -input_limit_V]
    if rate_limit_V is not None:
        du = cp.hstack([cp.reshape(u[0] - par["u_prev"], (1,), order="C"), u[1:] - u[:-1]])
        cons += [du <= rate_limit_V, du >= -rate_limit_V]
    if stroke:
        eps = cp.Variable(nonneg=True, name="eps_mm")
        y = (x[1:] @ model.c[0] + model.cd * par["d"]) / _CVX_UNIT_M
        if tail_map.shape[0]:      # the look-ahead: r + (strokes of the LQ law from z~_N)
            y = cp.hstack([y, (par["r"] + tail_map @ z_n) / _CVX_UNIT_M])
        cons += [y <= par["hi"] / _CVX_UNIT_M + eps, y >= par["lo"] / _CVX_UNIT_M - eps]
        cost += slack_l1 * _CVX_UNIT_M * eps + slack_l2 * _CVX_UNIT_M ** 2 * cp.square(eps)
    return cp.Problem(cp.Minimize(cost), cons), par, u


def _psd_factor(w: np.ndarray) -> np.ndarray:
    """``L`` with ``L' L = W`` for a symmetric positive semi-definite ``W``."""
    vals, vecs = np.linalg.eigh(0.5 * (w + w.T))
    keep = vals > 1e-14 * max(vals.max(), 1e-300)
    return (vecs[:, keep] * np.sqrt(vals[keep])).T


@dataclass(frozen=True, eq=False)
class DenseQP:
    """``min 1/2 v' P v + q' v`` s.t. ``l <= A v <= u`` with the factors that the dual
    active-set method needs, computed once: the one-sided normals ``N = [A; -A]`` scaled to
    unit ``P^-1``-norm (``scale``), ``P^-1 N'`` and the Gram matrix ``N P^-1 N'``: the fields
    ``p_inv``, ``normals``, ``hn`` and ``gram``."""

    p_inv: np.ndarray
    normals: np.ndarray
    hn: np.ndarray
    gram: np.ndarray
    scale: np.ndarray


def dense_qp(p: np.ndarray, a: np.ndarray) -> DenseQP:
    """Precompute :class:`DenseQP` for a positive definite ``P`` (``p``) and the rows ``A``
    (``a``)."""
    p_inv = np.linalg.inv(p)
    p_inv = 0.5 * (p_inv + p_inv.T)
    normals = np.vstack([a, -a])
    scale = 1.0 / np.sqrt(np.einsum("ij,jk,ik->i", normals, p_inv, normals))
    normals = normals * scale[:, None]
    hn = np.ascontiguousarray(p_inv @ normals.T)
    return DenseQP(p_inv, np.ascontiguousarray(normals), hn, np.ascontiguousarray(normals @ hn),
                   scale)


#: Tolerances of the dual active-set method: the violation a row may keep at the solution
#: [sqrt of the cost] (the normals have unit P^-1 norm), the smallest entry of the step
#: direction that limits the dual step, the least curvature (squared distance, in the
#: P^-1 metric, of a row from the span of the active ones) with which a row joins the set.
TOL_VIOLATION, TOL_DIRECTION, TOL_CURVATURE = 1e-10, 1e-14, 1e-10
#: Primal steps after which the solution is computed afresh from its working set: the steps'
#: rounding accumulates in x (1e-7 after three steps, 2e-5 after six, relative, measured on
#: the stroke rows; afresh: within 2e-13 of DAQP's).
REFINE_AFTER_STEPS = 2


def active_set_workspace(dense: DenseQP) -> tuple[np.ndarray, np.ndarray]:
    """The arrays :func:`solve_dual_active_set` works in, allocated once for ``dense``:
    ``work`` (float, ``(nv + 8, max(nv + 1, 2 m))``: the Cholesky factor in its first
    ``nv + 1`` rows, then the scaled bounds, the multipliers, two vectors of the step, the
    rows' slacks, their change along the step and the unconstrained minimiser) and
    ``state`` (int64, ``nv + 4 + 4 m``): ``state[0]`` the size of the working set -- on entry
    that of the warm start (0: a cold start), on return that of the solution (0 after a
    failure) -- ``state[1]`` the iterations of the last solve, ``state[2]`` 1 if ``work``
    holds the Cholesky factor of the working set's Gram block as the last solve left it (set
    it to 0 when changing the set by hand), ``state[3:3 + state[0]]`` the working set itself
    (the one-sided rows ``j`` of ``n_j' v >= b_j``), then scratch."""
    m2, nv = dense.gram.shape[0], dense.p_inv.shape[0]
    work = np.zeros((nv + 8, max(nv + 1, m2)))
    state = np.zeros(nv + 4 + 2 * m2, np.int64)
    return work, state


@njit(cache=True)
def _chol_append(chol, gram, active, n_act, p):
    """Extend the Cholesky factor of ``gram[A, A]`` by the row and column of ``p``; returns the
    new diagonal element squared (<= 0: ``p`` depends on the active constraints)."""
    for i in range(n_act):
        acc = gram[active[i], p]
        for k in range(i):
            acc -= chol[i, k] * chol[n_act, k]
        chol[n_act, i] = acc / chol[i, i]
    d2 = gram[p, p]
    for k in range(n_act):
        d2 -= chol[n_act, k] ** 2
    if d2 > 0:
        chol[n_act, n_act] = np.sqrt(d2)
    return d2


@njit(cache=True)
def _chol_remove(chol, n_act, d):
    """The Cholesky factor of ``gram[A, A]`` without the ``d``-th of its ``n_act`` rows and
    columns, in place and in O(n_act^2): the factor's rows below ``d`` lose their entry in
    column ``d``, which the trailing block takes up as a rank-one update (the rotations of
    Gill, Golub, Murray & Saunders, Math. Comp. 28, 1974), then move up and left by one."""
    for k in range(d + 1, n_act):
        lkk = chol[k, k]
        vk = chol[k, d]
        rkk = np.sqrt(lkk * lkk + vk * vk)
        c = rkk / lkk
        s = vk / lkk
        chol[k, k] = rkk
        for i in range(k + 1, n_act):
            chol[i, k] = (chol[i, k] + s * chol[i, d]) / c
            chol[i, d] = c * chol[i, d] - s * chol[i, k]
    for i in range(d, n_act - 1):
        for j in range(d):
            chol[i, j] = chol[i + 1, j]
        for j in range(d, i + 1):
            chol[i, j] = chol[i + 1, j + 1]


@njit(cache=True)
def _chol_solve(chol, n_act, rhs, out):
    """``out = M^-1 rhs`` with ``M = L L'`` (forward then back substitution)."""
    for i in range(n_act):
        acc = rhs[i]
        for k in range(i):
            acc -= chol[i, k] * out[k]
        out[i] = acc / chol[i, i]
    for i in range(n_act - 1, -1, -1):
        acc = out[i]
        for k in range(i + 1, n_act):
            acc -= chol[k, i] * out[k]
        out[i] = acc / chol[i, i]


@njit(cache=True)
def _drop(chol, active, is_active, mult, n_act, d):
    """Remove the ``d``-th of the ``n_act`` active constraints (factor, set, multipliers)."""
    _chol_remove(chol, n_act, d)
    is_active[active[d]] = 0
    for i in range(d, n_act - 1):
        active[i] = active[i + 1]
        mult[i] = mult[i + 1]
    mult[n_act - 1] = mult[n_act]


@njit(cache=True)
def _slacks(normals, b, x, rows, n_rows, slack):
    """``slack[i] = n_j' x - b_j`` for the rows ``j = rows[i]``, four rows at a time: each
    summed in its own order, but four independent sums keep the pipeline busy."""
    nv = x.shape[0]
    for i in range(0, n_rows - 3, 4):
        j0, j1, j2, j3 = rows[i], rows[i + 1], rows[i + 2], rows[i + 3]
        s0, s1, s2, s3 = -b[j0], -b[j1], -b[j2], -b[j3]
        for k in range(nv):
            xk = x[k]
            s0 += normals[j0, k] * xk
            s1 += normals[j1, k] * xk
            s2 += normals[j2, k] * xk
            s3 += normals[j3, k] * xk
        slack[i], slack[i + 1], slack[i + 2], slack[i + 3] = s0, s1, s2, s3
    for i in range(n_rows - n_rows % 4, n_rows):
        j = rows[i]
        acc = -b[j]
        for k in range(nv):
            acc += normals[j, k] * x[k]
        slack[i] = acc


@njit(cache=True)
def _step_slacks(gram, active, n_act, p, r, t, rows, n_rows, slack, direction):
    """The slacks after the primal step ``t z``, ``z = P^-1 (n_p - N_A' r)``, in
    O(rows n_act): ``N z = G[:, p] - G[:, A] r`` from the Gram matrix ``G``."""
    for i in range(n_rows):
        direction[i] = gram[p, rows[i]]
    for a in range(n_act):
        ra = r[a]
        ja = active[a]
        for i in range(n_rows):
            direction[i] -= gram[ja, rows[i]] * ra
    for i in range(n_rows):
        slack[i] += t * direction[i]


@njit(cache=True)
def _most_violated(slack, rows, n_rows, is_active):
    """The inactive row of ``rows[:n_rows]`` with the most negative slack below
    ``-TOL_VIOLATION`` (-1: none), and that slack."""
    p = -1
    worst = -TOL_VIOLATION
    for i in range(n_rows):
        if slack[i] < worst and is_active[rows[i]] == 0:
            worst = slack[i]
            p = rows[i]
    return p, worst


@njit(cache=True)
def _dual_active_set(p_inv, normals, hn, gram, scale, q, lower, upper, max_iter, x, work, state,
                     n_warm):
    """One attempt of :func:`solve_dual_active_set` from the first ``n_warm`` rows of the
    working set in ``state`` (0: cold); returns the code, the iterations in ``state[1]``."""
    m2 = gram.shape[0]
    m = m2 // 2
    nv = p_inv.shape[0]
    chol = work[:nv + 1, :nv + 1]
    b = work[nv + 1]
    mult = work[nv + 2]
    rhs = work[nv + 3]
    r = work[nv + 4]
    slack = work[nv + 5]                 # n_j' x - b_j of the rows with a finite bound
    direction = work[nv + 6]
    x0 = work[nv + 7]
    active = state[3:nv + 4]
    is_active = state[nv + 4:nv + 4 + m2]
    rows = state[nv + 4 + m2:nv + 4 + 2 * m2]     # the one-sided rows with a finite bound
    n_rows = 0
    for j in range(m2):
        b[j] = (lower[j] if j < m else -upper[j - m]) * scale[j]
        is_active[j] = 0
        if b[j] > -np.inf:
            rows[n_rows] = j
            n_rows += 1
    for k in range(nv):                  # the unconstrained minimiser -P^-1 q
        acc = 0.0
        for i in range(nv):
            acc += p_inv[k, i] * q[i]
        x0[k] = -acc
    n_act = 0
    it = 0
    # Warm start: the guessed rows that are usable (a finite bound, independent of those
    # before them), the minimiser with them as equalities, less the row of the most negative
    # multiplier until none is negative: a dual-feasible start, as the cold one. The last
    # solve's factor serves when the set is its working set, unchanged and all usable.
    reuse = n_warm > 0 and state[2] == 1 and n_warm <= nv
    if reuse:
        for i in range(n_warm):
            j = active[i]
            if j < 0 or j >= m2 or is_active[j] != 0 or not (b[j] > -np.inf):
                reuse = False
                break
            is_active[j] = 1
        if reuse:
            n_act = n_warm
        else:
            for i in range(m2):
                is_active[i] = 0
    state[2] = 0
    for i in range(0 if reuse else n_warm):
        j = active[i]
        if n_act == nv or j < 0 or j >= m2 or is_active[j] != 0 or not (b[j] > -np.inf):
            continue
        if _chol_append(chol, gram, active, n_act, j) <= TOL_CURVATURE:
            continue
        active[n_act] = j
        is_active[j] = 1
        n_act += 1
    # Then the dual iterations. Their primal steps accumulate rounding in x (measured 1e-4 in
    # the inputs after 20 steps on the nearly parallel stroke rows), so once they end after
    # REFINE_AFTER_STEPS or more, x is computed afresh as the minimiser on the final working
    # set (the same warm start, from the factor at hand) and the iterations resume if a row
    # is violated then (once).
    code = 0
    refined = False
    while True:
        if n_act > 0:
            n_act, drops = _equality_start(chol, hn, b, q, x0, x, active, is_active, mult, rhs,
                                           n_act)
            it += drops
        else:
            for k in range(nv):
                x[k] = x0[k]
        _slacks(normals, b, x, rows, n_rows, slack)    # then updated along each step
        code = _dual_iterations(hn, gram, normals, b, x, chol, active, is_active, mult, rhs, r,
                                slack, direction, rows, n_rows, n_act, max_iter - it, state)
        n_act, steps = state[0], state[1]
        it += state[2]
        if code != 0 or refined or steps < REFINE_AFTER_STEPS:
            break
        refined = True
    state[0] = n_act
    state[1] = it
    state[2] = 1 if code == 0 else 0
    return code


@njit(cache=True)
def _equality_start(chol, hn, b, q, x0, x, active, is_active, mult, rhs, n_act):
    """The minimiser with the ``n_act`` active rows as equalities, ``x = x0 + P^-1 N_A' l``
    with ``M l = b_A - N_A x0`` (``x0 = -P^-1 q``), less the row of the most negative
    multiplier until none is negative: a dual-feasible point. Returns the rows left and the
    rows dropped."""
    nv = x.shape[0]
    drops = 0
    while n_act > 0:
        for i in range(n_act):              # b_j - n_j' x0 = b_j + (P^-1 n_j)' q
            j = active[i]
            acc = b[j]
            for k in range(nv):
                acc += hn[k, j] * q[k]
            rhs[i] = acc
        _chol_solve(chol, n_act, rhs, mult)
        worst_i = -1
        least = 0.0
        for i in range(n_act):
            if mult[i] < least:
                least = mult[i]
                worst_i = i
        if worst_i < 0:
            break
        _drop(chol, active, is_active, mult, n_act, worst_i)
        n_act -= 1
        drops += 1
    for k in range(nv):
        acc = 0.0
        for i in range(n_act):
            acc += hn[k, active[i]] * mult[i]
        x[k] = x0[k] + acc
    return n_act, drops


@njit(cache=True)
def _dual_iterations(hn, gram, normals, b, x, chol, active, is_active, mult, rhs, r, slack,
                     direction, rows, n_rows, n_act, budget, out):
    """Goldfarb & Idnani's iterations from the dual-feasible ``x`` with ``n_act`` active rows
    and their multipliers ``mult``: add the most violated row, dropping those whose
    multiplier would turn negative, until none is violated. At most ``budget`` iterations.
    Returns the code (0 solved, 1 infeasible, 2 the iteration limit); ``out[0:3]`` the rows
    active, the primal steps taken and the iterations."""
    nv = x.shape[0]
    it = 0
    steps = 0
    code = 0
    while True:
        p, sp_ = _most_violated(slack, rows, n_rows, is_active)
        if p < 0:
            break
        if n_act > nv:                   # more active rows than variables: dependent
            code = 1
            break
        mult[n_act] = 0.0
        while True:
            it += 1
            if it > budget:
                code = 2
                break
            # dual direction r = M^-1 N_A' P^-1 n_p; z = P^-1 (n_p - N_A r), z' n_p = zn
            for i in range(n_act):
                rhs[i] = gram[active[i], p]
            _chol_solve(chol, n_act, rhs, r)
            zn = gram[p, p]
            for i in range(n_act):
                zn -= rhs[i] * r[i]
            t1 = np.inf
            drop = -1
            for i in range(n_act):
                if r[i] > TOL_DIRECTION and mult[i] / r[i] < t1:
                    t1 = mult[i] / r[i]
                    drop = i
            t2 = -sp_ / zn if zn > TOL_CURVATURE else np.inf     # gram's diagonal is 1
            t = min(t1, t2)
            if t == np.inf:
                code = 1
                break
            for i in range(n_act):
                mult[i] -= t * r[i]
            mult[n_act] += t
            if t2 < np.inf:
                steps += 1
                for k in range(nv):
                    acc = hn[k, p]
                    for i in range(n_act):
                        acc -= hn[k, active[i]] * r[i]
                    x[k] += t * acc
                if 2 * (n_act + 1) < nv:    # the Gram update is the cheaper
                    _step_slacks(gram, active, n_act, p, r, t, rows, n_rows, slack, direction)
                else:
                    _slacks(normals, b, x, rows, n_rows, slack)
                sp_ += t * zn
            if t == t2:                       # full step: p joins the active set
                if _chol_append(chol, gram, active, n_act, p) <= 0:
                    code = 1
                    break
                active[n_act] = p
                is_active[p] = 1
                n_act += 1
                break
            # partial step: the constraint `drop` leaves the active set
            _drop(chol, active, is_active, mult, n_act, drop)
            n_act -= 1
        if code != 0:
            break
    out[0], out[1], out[2] = n_act, steps, it
    return code


@njit(cache=True)
def solve_dual_active_set(p_inv, normals, hn, gram, scale, q, lower, upper, max_iter, x_out,
                          work=None, state=None):
    """Goldfarb & Idnani's dual active-set method (Math. Programming 27, 1983), for the
    constraints ``n_j' v >= b_j`` with ``n = [A; -A]`` (scaled) and ``b = [l; -u]`` (scaled).

    Starts at the unconstrained minimiser ``-P^-1 q`` (cold) or at the minimiser with a
    guessed working set as equalities (warm: ``state[0] > 0``, see
    :func:`active_set_workspace`; rows that are unusable -- an infinite bound, dependent on
    the rows before them -- are skipped, those with a negative multiplier dropped, so the
    start is dual feasible as the cold one), then adds the most violated constraint and drops
    those whose multiplier would turn negative, so that every iterate is dual feasible; it
    ends at the exact minimiser (to rounding), one iteration per change of the active set.
    A warm start that fails (infeasible, iteration limit) is repeated cold, so that the code
    is the cold start's. The steps use the precomputed ``P^-1 N'`` and Gram matrix
    ``N P^-1 N'`` with a Cholesky factor of its active block, extended when a constraint is
    added and downdated when one is dropped (O(n^2) each; a warm start from the last solve's
    own working set reuses its factor); the rows' slacks are computed once and updated along
    each step; after ``REFINE_AFTER_STEPS`` primal steps or more the solution is computed
    afresh from its working set (the steps' rounding accumulates: up to 2e-5, relative, on the
    stroke rows before) and the iterations go on if a row is violated then. ``work`` and
    ``state`` from :func:`active_set_workspace` (None: allocated here, a cold start); on return
    ``state`` holds the working set and the iterations (warm-start drops and a cold repeat
    included). Returns 0 (solved), 1 (infeasible) or 2 (iteration limit); the solution in
    ``x_out``.
    """
    # The cold start's n_warm is an int64 zero, not the literal 0, which numba would compile
    # as a second variant of the whole solver.
    cold = np.int64(0)
    if work is None or state is None:
        m2, nv = gram.shape[0], p_inv.shape[0]
        return _dual_active_set(p_inv, normals, hn, gram, scale, q, lower, upper, max_iter,
                                x_out, np.zeros((nv + 8, max(nv + 1, m2))),
                                np.zeros(nv + 4 + 2 * m2, np.int64), cold)
    n_warm = state[0]
    code = _dual_active_set(p_inv, normals, hn, gram, scale, q, lower, upper, max_iter, x_out,
                            work, state, n_warm)
    if code != 0 and n_warm > 0:
        it = state[1]
        code = _dual_active_set(p_inv, normals, hn, gram, scale, q, lower, upper, max_iter,
                                x_out, work, state, cold)
        state[1] += it
    if code != 0:
        state[0] = 0
    return code


@njit(cache=True)
def qp_data(z0, us, r, lo, hi, u_prev, shortcut, limits, first_stroke_row, phi_y_t, kfull_t,
            a_u_t, f2, lower, upper, q, du, ax, free):
    """One sample's QP data in place, as the compiled closed loop computes them (the same
    loops in the same order): the bounds ``lower, upper`` of the rows (input, rate, stroke)
    for the deviations ``z0`` from the target input ``us`` [V], the target stroke ``r`` and
    the stroke limits ``lo, hi`` [m], the previous input ``u_prev`` [V] and ``limits =
    (input limit, rate limit or 0: none, 1 if the stroke rows exist else 0)``; then, if
    ``shortcut``, the unconstrained minimiser ``du = Kfull z0`` and its rows ``ax``; returns
    True when it meets every row (the QP's solution), else False after writing the linear
    cost ``q[:N] = 2 F z0``. ``phi_y_t``, ``kfull_t``, ``a_u_t`` are transposed (N, nz, N
    rows); ``free`` (stroke predictions) is scratch."""
    nh = kfull_t.shape[1]
    nz = z0.shape[0]
    n_rows = a_u_t.shape[1]
    n_y = phi_y_t.shape[1]
    ilim, rlim, stroke = limits[0], limits[1], limits[2]
    for i in range(nh):
        lower[i] = -ilim - us
        upper[i] = ilim - us
    if rlim > 0.0:
        up = u_prev - us
        lower[nh] = up - rlim
        upper[nh] = up + rlim
    if stroke != 0.0:
        for j in range(n_y):
            free[j] = 0.0
        for i in range(nz):
            zi = z0[i]
            for j in range(n_y):
                free[j] += phi_y_t[i, j] * zi
        for j in range(n_y):
            free[j] = (r + free[j]) / STROKE_UNIT_M
        for j in range(n_y):
            lower[first_stroke_row + j] = lo / STROKE_UNIT_M - free[j]
            upper[first_stroke_row + n_y + j] = hi / STROKE_UNIT_M - free[j]
    if shortcut:
        for j in range(nh):
            du[j] = 0.0
        for i in range(nz):
            zi = z0[i]
            for j in range(nh):
                du[j] += kfull_t[i, j] * zi
        for j in range(n_rows):
            ax[j] = 0.0
        for i in range(nh):
            dui = du[i]
            for j in range(n_rows):
                ax[j] += a_u_t[i, j] * dui
        feasible = True
        for j in range(n_rows):
            if not (ax[j] >= lower[j] and ax[j] <= upper[j]):
                feasible = False
                break
        if feasible:
            return True
    for j in range(nh):
        acc = 0.0
        for i in range(nz):
            acc += f2[j, i] * z0[i]
        q[j] = acc
    return False

"""The compiled closed loop: the runner's per-sample loop in one numba kernel.

:func:`tlw.design.runner.run_closed_loop` calls ``controller.step`` in Python at every sample
(20-70 us a sample, of which the plant's physics is about 1.5 us). For the controllers whose
law is a fixed recursion on arrays, :func:`run_closed_loop_compiled` runs the same loop --
the same measurement chain (noise streams, encoder and ADC quantisation), the same command
clipping and DAC rounding, the same force step and the same plant step
(:func:`tlw.plant.integrate._step_one`, the kernel behind ``make_stepper``) -- with the
controller's law as a compiled kernel parameterised by arrays read from the controller object.
The result equals the Python path's to rounding (the kernels evaluate the same expressions
in the same order; only the summation order of dot products may differ, about 1e-16
relative).

Supported (:func:`supports`): :class:`~tlw.design.pid.PID` (and ``PI``: filtered derivative,
set-point weights, back-calculation or clamping anti-windup or none, dead-zone compensation,
feed-forward, bumpless start); :class:`~tlw.design.statefb.StateFeedback` with the Kalman
observer (``method`` "place" or "lqr", ``reference`` "model" or "direct", stroke or all three
channels measured); :class:`~tlw.design.mpc.MPC` with ``solver="active-set"`` (its online
path whole: observer, move profile, target, the unconstrained minimiser when it meets every
row, otherwise the same compiled dual active-set solver on the same QP, and the fallbacks;
``status_log_``, ``fallbacks_`` and ``estimate_`` are rebuilt after the run). The
controller's state is read before and written back after the run, so the controller ends
where ``controller.step`` would have left it.

Runs with ``Scenario.until_settled`` return to Python at every check of the stopping rule
(every 0.25 s), which is the runner's own :func:`tlw.design.closed_loop.stop_reason`.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from tlw.design.base import MEASURED, Controller, DesignError
from tlw.design.mpc import MPC
from tlw.design.mpc_qp import STROKE_UNIT_M, solve_dual_active_set
from tlw.design.pid import PID
from tlw.design.closed_loop import (SETTLE_RULE, ClosedLoopResult, Scenario, first_index,
                                    mid_stroke, noise_stream, stop_reason)
from tlw.design.statefb import StateFeedback
from tlw.identify.kalman import PlantStateEstimator
from tlw.plant.integrate import METHODS, STATE_SCALE, STATUS_OK, _step_one
from tlw.plant.layout import N_STATES, P_F_EXT, pack
from tlw.plant.operating import steady_state
from tlw.plant.params import PlantParams

__all__ = ["supports", "run_closed_loop_compiled"]

_KIND_PID = 0
_KIND_STATEFB = 1
_KIND_MPC = 2

# Why the kernel returned to Python.
_DONE = 0          # the last sample is measured and commanded
_CHECK = 1         # a sample at which the stopping rule is checked
_FAIL = 2          # the plant step failed (step size underflow or a non-finite state)

_AW = {"back-calculation": 0, "clamping": 1, None: 2}


# --------------------------------------------------------------------- Python's min/max
@njit(cache=True, inline="always")
def _clip(u, lo, hi):
    """min(max(u, lo), hi) with Python's semantics (a NaN u passes through)."""
    if lo > u:
        u = lo
    if hi < u:
        u = hi
    return u


@njit(cache=True, inline="always")
def _dead_zone(u, width, threshold):
    """:class:`tlw.design.base.DeadZoneCompensation` (width 0: none)."""
    if width <= 0.0:
        return u
    if abs(u) >= threshold:
        return u + math.copysign(width, u)
    return u * (1.0 + width / threshold)


# ------------------------------------------------------------------------------ PID law
# fp: kp, ki, b, c, ad, bd, feedforward, limit, h, tracking time (0: none), dz width,
#     dz threshold, has dead zone (1/0).  ip: anti-windup code.
# cs: integral, derivative, yd_old, yd_old set (1/0), pending command, pending set (1/0).
@njit(cache=True)
def _pid_step(fp, ip, cs, r, y):
    kp, ki, b, c, ad, bd, ff, limit, h, tt = (fp[0], fp[1], fp[2], fp[3], fp[4], fp[5], fp[6],
                                             fp[7], fp[8], fp[9])
    dz_w, dz_t, has_dz = fp[10], fp[11], fp[12]
    e = r - y
    yd = c * r - y
    if cs[3] == 0.0:                      # first sample after a reset
        cs[2] = yd
        cs[3] = 1.0
        cs[0] = kp * (1.0 - b) * r
    p = kp * (b * r - y)
    cs[1] = ad * cs[1] + bd * (yd - cs[2])
    if cs[5] != 0.0:                      # bumpless start at a given command
        w0 = cs[4]
        if has_dz != 0.0 and dz_w > 0.0:
            if abs(w0) >= dz_t + dz_w:
                w0 = w0 - math.copysign(dz_w, w0)
            else:
                w0 = w0 / (1.0 + dz_w / dz_t)
        cs[0] = w0 - (p + cs[1] + ff)
        cs[5] = 0.0
    v = p + cs[0] + cs[1] + ff
    w = _dead_zone(v, dz_w, dz_t) if has_dz != 0.0 else v
    u = _clip(w, -limit, limit)
    if ki > 0.0:
        aw = ip[0]
        if aw == 0:
            cs[0] += ki * h * e + h / tt * (u - w)
        elif aw != 1 or not ((w > u and e > 0.0) or (w < u and e < 0.0)):
            cs[0] += ki * h * e
    cs[2] = yd
    return u


def _pid_arrays(ctl: PID):
    dz = ctl.dead_zone
    fp = np.array([ctl.kp, ctl.ki, ctl.setpoint_weight_b, ctl.setpoint_weight_c, ctl._ad, ctl._bd,
                   ctl.feedforward, ctl.command_limit_V, ctl.sample_time_s,
                   ctl.tracking_time_s or 0.0, 0.0 if dz is None else dz.width_V,
                   1.0 if dz is None else dz.threshold_V, 0.0 if dz is None else 1.0])
    ip = np.array([_AW[ctl.anti_windup]], dtype=np.int64)
    cs = np.array([ctl._i, ctl._d, 0.0 if ctl._yd_old is None else ctl._yd_old,
                   0.0 if ctl._yd_old is None else 1.0,
                   0.0 if ctl._pending is None else ctl._pending,
                   0.0 if ctl._pending is None else 1.0])
    return fp, ip, cs


def _pid_write_back(ctl: PID, cs: np.ndarray) -> None:
    ctl._i, ctl._d = float(cs[0]), float(cs[1])
    ctl._yd_old = float(cs[2]) if cs[3] else None
    ctl._pending = float(cs[4]) if cs[5] else None


# ------------------------------------------------------------------ state-feedback law
# ip: n, ny, reference model (1/0), anti-windup (1/0), channels (ny).
# fp: observer A (n n), B (n), C (ny n), M (n ny); model A (n n), B (n), C row (n); K (n),
#     K_0 (n), N_x (n); then k_i, N_u, Ts, v_max, limit, dz width, dz threshold.
# cs: operating point (3), prior (n), estimate (n), reference-model state (n), x_i, u applied.
@njit(cache=True)
def _sf_step(fp, ip, cs, wk, ref, z0, z1, z2):
    n, ny, model, aw = ip[0], ip[1], ip[2], ip[3]
    o_ak = 0
    o_bk = o_ak + n * n
    o_ck = o_bk + n
    o_m = o_ck + ny * n
    o_a = o_m + n * ny
    o_b = o_a + n * n
    o_c = o_b + n
    o_k = o_c + n
    o_k0 = o_k + n
    o_nx = o_k0 + n
    o_s = o_nx + n
    ki, nu, ts, v_max, limit, dz_w, dz_t = (fp[o_s], fp[o_s + 1], fp[o_s + 2], fp[o_s + 3],
                                            fp[o_s + 4], fp[o_s + 5], fp[o_s + 6])
    c_op, c_pr, c_x = 0, 3, 3 + n
    c_xm = c_x + n
    c_xi = c_xm + n
    # Kalman correction on the measured deviations: x = prior + M (y - C prior).
    # wk: measured deviations (3), innovations (ny), next reference-model state (n).
    zd = wk[:3]
    innov = wk[3:3 + ny]
    xm_new = wk[3 + ny:3 + ny + n]
    zd[0] = z0 - cs[c_op]
    zd[1] = z1 - cs[c_op + 1]
    zd[2] = z2 - cs[c_op + 2]
    for j in range(ny):
        acc = 0.0
        for i in range(n):
            acc += fp[o_ck + j * n + i] * cs[c_pr + i]
        innov[j] = zd[ip[4 + j]] - acc
    for i in range(n):
        acc = 0.0
        for j in range(ny):
            acc += fp[o_m + i * ny + j] * innov[j]
        cs[c_x + i] = cs[c_pr + i] + acc
    r = ref - cs[c_op]
    y = zd[0]
    if model != 0:
        acc = 0.0
        for i in range(n):
            acc += -fp[o_k0 + i] * (cs[c_xm + i] - fp[o_nx + i] * r)
        um = _clip(acc + nu * r, -v_max, v_max)
        acc = 0.0
        for i in range(n):
            acc += fp[o_k + i] * (cs[c_x + i] - cs[c_xm + i])
        v = um - acc - ki * cs[c_xi]
        acc = 0.0
        for i in range(n):
            acc += fp[o_c + i] * cs[c_xm + i]
        error = acc - y
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += fp[o_a + i * n + j] * cs[c_xm + j]
            xm_new[i] = acc + fp[o_b + i] * um
        for i in range(n):
            cs[c_xm + i] = xm_new[i]
    else:
        acc = 0.0
        for i in range(n):
            acc += -fp[o_k + i] * (cs[c_x + i] - fp[o_nx + i] * r)
        v = acc + nu * r - ki * cs[c_xi]
        error = r - y
    v_eff = _clip(v, -v_max, v_max)
    if not (aw != 0 and abs(v) > v_max):
        cs[c_xi] += ts * error
    # Kalman prediction with the command the linear model receives.
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += fp[o_ak + i * n + j] * cs[c_x + j]
        cs[c_pr + i] = acc + fp[o_bk + i] * v_eff
    u = _clip(_dead_zone(v_eff, dz_w, dz_t), -limit, limit)
    cs[c_xi + 1] = u
    return u


def _sf_arrays(ctl: StateFeedback):
    kal = ctl.kalman
    n, ny = ctl.A.shape[0], kal.C.shape[0]
    g = ctl.gains
    parts = [kal.A.ravel(), kal.B[:, 0], kal.C.ravel(), kal.M.ravel(), ctl.A.ravel(), ctl.B[:, 0],
             ctl.C[0], np.asarray(g.state_gain, float), np.asarray(ctl.reference_gain, float),
             np.asarray(ctl.N_x, float),
             [g.integral_gain, ctl.N_u, ctl.sample_time_s, ctl._v_max, ctl.command_limit_V,
              ctl.dead_zone.width_V, ctl.dead_zone.threshold_V]]
    fp = np.concatenate([np.asarray(p, float).ravel() for p in parts])
    ip = np.array([n, ny, int(ctl.reference == "model"), int(ctl.anti_windup), *kal.channels],
                  dtype=np.int64)
    op = np.zeros(3) if ctl._op is None else np.asarray(ctl._op, float)
    cs = np.concatenate([op, kal._prior, kal.x_, ctl._xm, [ctl._xi, ctl._u_applied]])
    return fp, ip, cs


def _sf_write_back(ctl: StateFeedback, cs: np.ndarray) -> None:
    n = ctl.A.shape[0]
    ctl._op = cs[:3].copy()
    ctl.kalman._prior = cs[3:3 + n].copy()
    ctl.kalman.x_ = cs[3 + n:3 + 2 * n].copy()
    ctl.x_hat_ = ctl.kalman.x_
    ctl._xm = cs[3 + 2 * n:3 + 3 * n].copy()
    ctl._xi = float(cs[3 + 3 * n])
    ctl._u_applied = float(cs[4 + 3 * n])


def _sf_operating_point(ctl: StateFeedback, z: np.ndarray) -> np.ndarray:
    """The operating point StateFeedback takes from its first measurement ``z``."""
    op = z.copy()
    if ctl.measured != MEASURED:
        op[1:] = PlantStateEstimator(ctl.design_model.params).initial_state(z[0])[2:4]
    return op


# ------------------------------------------------------------------------------ MPC law
# The online path of MPC(solver="active-set"): the unconstrained minimiser when it meets every
# row, otherwise the same compiled dual active-set solver on the same dense QP.
# ip: n, nz, horizon, rows, stroke rows, rate (1/0), stroke (1/0), first stroke row,
#     integral (1/0), disturbance (1/0), shortcut (1/0), max_iter, profile (1/0).
# fp: cd, Ts, input limit, rate limit, stroke limits (2), speed, acceleration, dz width,
#     dz threshold, STROKE_UNIT_M, command limit.
# mats: kfull', a_u', f2, phi_y', p_inv, normals, hn, gram, model A (' : transposed, so that
#       the products run column by column, each row summed in its own order).
# vecs: c, b, bd, gain, m_r, m_d, k_lq, scale, l, u, q, x_out, plan, z0, du, ax, free, x.
# cs: x (n), d, x_i, u_prev, y_op, profile set, profile pos, profile speed, has plan,
#     plan age, then the last sample's x (n), s (n + 1), r, v, goal.
_MPC_STATUS = ("unconstrained", "solved", "primal infeasible", "maximum iterations reached")
_MPC_FALLBACK = ("", "shifted plan", "clipped LQ")


@njit(cache=True)
def _mpc_step(fp, ip, cs, mats, vecs, ref, y):
    n, nz, nh, n_rows, n_y = ip[0], ip[1], ip[2], ip[3], ip[4]
    rate, stroke, k_out, integral, dist, shortcut, max_iter, profile = (
        ip[5], ip[6], ip[7], ip[8], ip[9], ip[10], ip[11], ip[12])
    cd, ts, ilim, rlim, s_lo, s_hi, vmax, amax, unit = (fp[0], fp[1], fp[2], fp[3], fp[4],
                                                        fp[5], fp[6], fp[7], fp[10])
    kfull_t, a_ut, f2, phi_yt, p_inv, normals, hn, gram, am = mats
    (c, b, bd, gain, m_r, m_d, k_lq, scale, lb, ub, q, x_out, plan, z0, du, ax, free,
     xn) = vecs
    c_d, c_xi, c_up, c_op = n, n + 1, n + 2, n + 3
    c_pf = n + 4
    c_hp = n + 7
    c_est = n + 9
    y_op = cs[c_op]
    ydev = y - y_op
    # 1. observer correction
    acc = 0.0
    for i in range(n):
        acc += c[i] * cs[i]
    innov = ydev - (acc + cd * cs[c_d])
    for i in range(n):
        cs[i] = cs[i] + gain[i] * innov
    if dist != 0:
        cs[c_d] += gain[n] * innov
    # 2. target: the reference clipped to the stroke limits, through the move profile
    lo = s_lo - y_op
    hi = s_hi - y_op
    goal = _clip(ref - y_op, lo, hi)
    if profile == 0:
        r, v = goal, 0.0
    else:
        if cs[c_pf] == 0.0:
            cs[c_pf] = 1.0
            cs[c_pf + 1] = ydev
            cs[c_pf + 2] = 0.0
        pos, vel = cs[c_pf + 1], cs[c_pf + 2]
        e = goal - pos
        dv = amax * ts
        v_stop = 0.5 * (math.sqrt(dv * dv + 8.0 * amax * abs(e)) - dv)
        v_want = math.copysign(min(vmax, v_stop), e)
        vel += _clip(v_want - vel, -dv, dv)
        pos += vel * ts
        if abs(vel) <= dv and ((goal - pos) * e <= 0.0 or abs(goal - pos) <= dv * ts):
            pos, vel = goal, 0.0
        cs[c_pf + 1] = pos
        cs[c_pf + 2] = vel
        r, v = pos, vel
    s = cs[c_est + n:c_est + 2 * n + 1]
    for i in range(n + 1):
        s[i] = m_r[i] * r + m_d[i] * cs[c_d]
    us = s[n]
    for i in range(n):
        z0[i] = cs[i] - s[i]
    z0[n] = cs[c_up] - us
    if integral != 0:
        z0[n + 1] = cs[c_xi]
    # 3. QP: bounds, the unconstrained minimiser if feasible, else the dual active set
    for i in range(nh):
        lb[i] = -ilim - us
        ub[i] = ilim - us
    if rate != 0:
        up = cs[c_up] - us
        lb[nh] = up - rlim
        ub[nh] = up + rlim
    if stroke != 0:
        for j in range(n_y):
            free[j] = 0.0
        for i in range(nz):
            zi = z0[i]
            for j in range(n_y):
                free[j] += phi_yt[i, j] * zi
        for j in range(n_y):
            free[j] = (r + free[j]) / unit
        for j in range(n_y):
            lb[k_out + j] = lo / unit - free[j]
            ub[k_out + n_y + j] = hi / unit - free[j]
    status = -1
    if shortcut != 0:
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
                ax[j] += a_ut[i, j] * dui
        feasible = True
        for j in range(n_rows):
            if not (ax[j] >= lb[j] and ax[j] <= ub[j]):
                feasible = False
                break
        if feasible:
            status = 0
            for i in range(nh):
                plan[i] = du[i] + us
    if status < 0:
        for j in range(nh):
            acc = 0.0
            for i in range(nz):
                acc += f2[j, i] * z0[i]
            q[j] = acc
        code = solve_dual_active_set(p_inv, normals, hn, gram, scale, q, lb, ub, max_iter, x_out)
        if code == 0:
            status = 1
            for i in range(nh):
                plan[i] = x_out[i] + us
        else:
            status = 1 + code
    fallback = 0
    if status <= 1:
        cs[c_hp] = 1.0
        cs[c_hp + 1] = 0.0
        u = plan[0]
    else:
        if cs[c_hp] != 0.0 and cs[c_hp + 1] + 1 < nh:
            cs[c_hp + 1] += 1.0
            fallback = 1
            u = plan[int(cs[c_hp + 1])]
        else:
            fallback = 2
            acc = 0.0
            for i in range(nz):
                acc += k_lq[i] * z0[i]
            u = us + acc
            if rate != 0:
                u = _clip(u, cs[c_up] - rlim, cs[c_up] + rlim)
            u = _clip(u, -ilim, ilim)
    # 4. observer prediction, integral
    for i in range(n):
        cs[c_est + i] = cs[i]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += am[i, j] * cs[j]
        xn[i] = acc + b[i] * u + bd[i] * cs[c_d]
    for i in range(n):
        cs[i] = xn[i]
    if integral != 0 and abs(u) < ilim * (1.0 - 1e-6):
        cs[c_xi] -= ts * (ydev - r)
    cs[c_up] = u
    cs[c_est + 2 * n + 1] = r
    cs[c_est + 2 * n + 2] = v
    cs[c_est + 2 * n + 3] = goal
    return _clip(_dead_zone(u, fp[8], fp[9]), -fp[11], fp[11]), status + 10 * fallback


def _mpc_arrays(ctl: MPC):
    mdl, qp, dense = ctl.model_, ctl.qp_, ctl._dense
    n, nz, nh = mdl.a.shape[0], mdl.az.shape[0], ctl.horizon
    ml = ctl.move_limits
    ip = np.array([n, nz, nh, ctl._a_u.shape[0], qp.phi_y.shape[0], int(ctl._rate),
                   int(ctl._stroke), ctl._n_out0, int(bool(mdl.integral)),
                   int(ctl.offset_free == "disturbance"), int(ctl.unconstrained_shortcut),
                   int(ctl.solver_settings["max_iter"]), int(ml is not None)], dtype=np.int64)
    fp = np.array([float(mdl.cd), ctl.sample_time_s, ctl.input_limit_V,
                   ctl.rate_limit_V if ctl._rate else 0.0, *ctl.stroke_limits_m,
                   ml.velocity_m_per_s if ml is not None else 0.0,
                   ml.acceleration_m_per_s2 if ml is not None else 0.0,
                   ctl._dzc.width_V, ctl._dzc.threshold_V, STROKE_UNIT_M,
                   ctl.command_limit_V])
    c2 = np.ascontiguousarray
    mats = tuple(c2(m, dtype=float) for m in (ctl._kfull.T, ctl._a_u.T, ctl._f2, qp.phi_y.T,
                                              dense.p_inv, dense.normals, dense.hn, dense.gram,
                                              mdl.a))
    plan = np.zeros(nh) if ctl._plan is None else np.array(ctl._plan, float)
    vecs = tuple(c2(v, dtype=float).copy() for v in (
        mdl.c[0], mdl.b, mdl.bd, ctl._gain, ctl._m_r, ctl._m_d, qp.k_lq, dense.scale, ctl._l,
        ctl._u, ctl._q_qp, ctl._x_out, plan, np.zeros(nz), np.zeros(nh),
        np.zeros(ctl._a_u.shape[0]), np.zeros(qp.phi_y.shape[0]), np.zeros(n)))
    prof = ctl._profile_m
    cs = np.concatenate([ctl._x, [ctl._d, ctl._xi, ctl._u_prev, ctl._y_op,
                                  0.0 if prof is None else 1.0, prof or 0.0, ctl._profile_m_per_s,
                                  0.0 if ctl._plan is None else 1.0, ctl._plan_age],
                         np.zeros(2 * n + 4)])
    return fp, ip, cs, mats, vecs


def _mpc_write_back(ctl: MPC, cs: np.ndarray, vecs, codes: np.ndarray) -> None:
    n = ctl.model_.a.shape[0]
    ctl._x = cs[:n].copy()
    ctl._d, ctl._xi, ctl._u_prev = float(cs[n]), float(cs[n + 1]), float(cs[n + 2])
    ctl._profile_m = float(cs[n + 5]) if cs[n + 4] else None
    ctl._profile_m_per_s = float(cs[n + 6])
    ctl._plan = vecs[12].copy() if cs[n + 7] else None
    ctl._plan_age = int(cs[n + 8])
    ctl._l[:], ctl._u[:], ctl._q_qp[:], ctl._x_out[:] = vecs[8], vecs[9], vecs[10], vecs[11]
    log = ctl.status_log_
    for code in codes:
        status, fallback = _MPC_STATUS[code % 10], _MPC_FALLBACK[code // 10]
        if fallback:
            ctl.fallbacks_ += 1
            log.append(f"fallback ({status}): {fallback}")
        else:
            log.append(status)
    if codes.size:
        e = cs[n + 9:]
        ctl.estimate_ = {"input_V": float(cs[n + 2]), "state": ctl._t * e[:n],
                         "disturbance": float(cs[n]), "target_state": ctl._t * e[n:2 * n],
                         "target_input_V": float(e[2 * n]),
                         "reference_m": float(e[2 * n + 1]) + ctl._y_op,
                         "reference_m_per_s": float(e[2 * n + 2]),
                         "goal_m": float(e[2 * n + 3]) + ctl._y_op,
                         "integral_m_s": float(cs[n + 1])}


# ---------------------------------------------------------------------------- the loop
@njit(cache=True)
def _run(kind, fp, ip, cs, wk, mats, vecs, codes, k, resume, n, r, n_pos, n_p1, n_p2, q_pos,
         q_p, u_max, sat_level, q_dac, k_dac, watch, k_min, k_step, check_every, k_force, pv,
         pv_after, dt, rtol, ta, tb, te, expo, scale, y, states, stroke, measured, command,
         saturated, out, cmd):
    """Samples k, k+1, ... of the runner's loop; returns (k, reason) at the last sample, at a
    sample where the stopping rule is due, or at a failed plant step. ``resume``: sample k
    is already measured and commanded (continue with its plant step). ``y`` is the state at
    the current sample on entry and is advanced in place."""
    m = y.shape[0]
    while True:
        if not resume:
            for c in range(m):
                states[k, c] = y[c]
            s, p1, p2 = y[0], y[2], y[3]
            stroke[k] = s
            m0, m1, m2 = s + n_pos[k], p1 + n_p1[k], p2 + n_p2[k]
            if q_pos != 0.0:
                m0 = q_pos * np.rint(m0 / q_pos)       # Python's round: half to even
            if q_p != 0.0:
                m1 = q_p * np.rint(m1 / q_p)
                m2 = q_p * np.rint(m2 / q_p)
            measured[k, 0] = m0
            measured[k, 1] = m1
            measured[k, 2] = m2
            if kind == _KIND_PID:
                u = _pid_step(fp, ip, cs, r[k], m0)
            elif kind == _KIND_STATEFB:
                u = _sf_step(fp, ip, cs, wk, r[k], m0, m1, m2)
            else:
                u, code = _mpc_step(fp, ip, cs, mats, vecs, r[k], m0)
                codes[k] = code
            u = _clip(u, -u_max, u_max)
            if q_dac != 0.0:
                u = q_dac * _clip(np.rint(u / q_dac), -k_dac, k_dac)
            command[k] = u
            saturated[k] = abs(u) >= sat_level
            if k == n - 1:
                return k, _DONE
            if watch and k >= k_min and (k - k_step) % check_every == 0:
                return k, _CHECK
        resume = False
        p = pv_after if k >= k_force else pv
        status = _step_one(y, command[k], dt, p, rtol, ta, tb, te, expo, scale, out, cmd)
        finite = True
        for c in range(m):
            y[c] = out[1, c]
            if not np.isfinite(y[c]):
                finite = False
        if status != STATUS_OK or not finite:
            return k, _FAIL
        k += 1


# --------------------------------------------------------------------------- interface
# Placeholders of the MPC's arrays for the other laws (one compiled signature for all).
_NO_MATS = tuple(np.zeros((1, 1)) for _ in range(9))
_NO_VECS = tuple(np.zeros(1) for _ in range(18))


def _kind(controller) -> int | None:
    """The kernel of ``controller``, or None. Exact classes only (a subclass may change the
    law), with the base class's ``step`` and no per-instance override of the law."""
    if not isinstance(controller, Controller) or type(controller).step is not Controller.step:
        return None
    if any(k in vars(controller) for k in ("step", "_step")):
        return None
    if type(controller) is PID:
        return _KIND_PID
    if type(controller) is StateFeedback and controller.observer == "kalman":
        return _KIND_STATEFB
    if type(controller) is MPC and controller.solver == "active-set":
        return _KIND_MPC
    return None


def supports(controller) -> bool:
    """True if :func:`run_closed_loop_compiled` has a compiled law for ``controller``."""
    return _kind(controller) is not None


def _measure0(y0, n_pos, n_p1, n_p2, q_pos, q_p) -> np.ndarray:
    """The first sample's measurement, as the runner computes it."""
    m0, m1, m2 = y0[0] + n_pos[0], y0[2] + n_p1[0], y0[3] + n_p2[0]
    if q_pos:
        m0 = q_pos * round(m0 / q_pos)
    if q_p:
        m1, m2 = q_p * round(m1 / q_p), q_p * round(m2 / q_p)
    return np.array((m0, m1, m2))


def run_closed_loop_compiled(controller: Controller, params: PlantParams, scenario: Scenario, *,
                             rtol: float = 1e-7, reset: bool = True) -> ClosedLoopResult:
    """:func:`tlw.design.runner.run_closed_loop` on the nonlinear plant, compiled.

    Parameters
    ----------
    controller : Controller
        One for which :func:`supports` is true (DesignError otherwise); reset first unless
        ``reset=False``; its state is written back after the run.
    params : PlantParams
        The plant, the measurement chain and the command limit.
    scenario : Scenario
    rtol : float
        Relative tolerance of the plant integrator.

    Returns
    -------
    ClosedLoopResult
        As the runner's, with ``settings["path"] = "compiled"``; ``controller_s`` is the whole
        loop's time [s] (the compiled law is not timed on its own).
    """
    kind = _kind(controller)
    if kind is None:
        what = type(controller).__name__
        if isinstance(controller, StateFeedback):
            what += f" with observer={controller.observer!r}"
        elif isinstance(controller, MPC):
            what += f" with solver={controller.solver!r}"
        raise DesignError(f"controller: expected one with a compiled law (PID, PI, StateFeedback "
                          f"with the Kalman observer, MPC with the active-set solver), got {what}")
    if not isinstance(params, PlantParams):
        raise DesignError(f"params: expected a PlantParams, got {type(params).__name__}")
    if not isinstance(scenario, Scenario):
        raise DesignError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    if not (1e-13 <= rtol <= 1e-2):
        raise DesignError(f"rtol: expected a value in [1e-13, 1e-2], got {rtol}")
    dt = controller.sample_time_s
    s0 = mid_stroke(params) if scenario.initial_stroke_m is None else scenario.initial_stroke_m
    r = np.ascontiguousarray(scenario.reference(dt, s0), dtype=float)
    n = r.size
    op = steady_state(params, s0, 0.0)
    st = params.stand
    seed, on = int(scenario.seed), bool(scenario.noise)
    n_pos = noise_stream(seed, "position encoder", n, st.position_noise_m if on else 0.0)
    n_p1 = noise_stream(seed, "pressure_1_Pa", n, st.pressure_noise_Pa if on else 0.0)
    n_p2 = noise_stream(seed, "pressure_2_Pa", n, st.pressure_noise_Pa if on else 0.0)
    q_pos = st.position_quantum_m if scenario.quantise else 0.0
    q_p = st.pressure_quantum_Pa if scenario.quantise else 0.0
    u_max = float(params.valve.command_max_V)
    sat_level = min(u_max, controller.command_limit_V) * (1.0 - 1e-9)
    q_dac = st.command_quantum_V if scenario.command_dac else 0.0
    k_dac = math.floor(u_max / q_dac * (1 + 1e-12)) if q_dac else 0

    pv = pack(params)
    pv_after = pv.copy()
    pv_after[P_F_EXT] += scenario.force_step_N
    k_force = first_index(scenario.force_step_time_s, dt) if scenario.force_step_N else n
    y = np.array(op.state(), dtype=float)
    if y.size != N_STATES:
        raise DesignError(f"params: expected a plant of {N_STATES} states, got {y.size}")
    ta, tb, te, expo, _ = METHODS["bs23"]          # make_stepper's default method
    states = np.empty((n, y.size))
    measured = np.empty((n, 3))
    stroke = np.empty(n)
    command = np.empty(n)
    saturated = np.zeros(n, dtype=bool)
    out = np.empty((2, N_STATES))
    cmd = np.empty(2)

    if reset:
        controller.reset()
    mats, vecs = _NO_MATS, _NO_VECS
    codes = np.zeros(n, dtype=np.int64)
    wk = np.empty(1)
    if kind == _KIND_PID:
        fp, ip, cs = _pid_arrays(controller)
    elif kind == _KIND_STATEFB:
        if controller._op is None:
            controller._op = _sf_operating_point(
                controller, _measure0(y, n_pos, n_p1, n_p2, q_pos, q_p))
        fp, ip, cs = _sf_arrays(controller)
        wk = np.empty(3 + int(ip[1]) + int(ip[0]))    # the law's scratch
    else:
        if controller._y_op is None:
            controller._y_op = float(_measure0(y, n_pos, n_p1, n_p2, q_pos, q_p)[0])
        fp, ip, cs, mats, vecs = _mpc_arrays(controller)

    watch = bool(scenario.until_settled)
    k_step = first_index(scenario.step_time_s, dt)
    step = float(r[-1] - r[max(k_step - 1, 0)])
    rule = SETTLE_RULE
    k_min = max(first_index(scenario.duration_s, dt), k_step + 1)
    check_every = max(int(round(rule.check_every_s / dt)), 1)
    n_hold = max(int(round(rule.hold_s / dt)), 4)
    s_range = (params.geometry.stroke_min_m, params.geometry.stroke_max_m)
    stopped = failure = None
    clock = time.perf_counter
    t_start = clock()
    k, resume = 0, False
    while True:
        k, why = _run(kind, fp, ip, cs, wk, mats, vecs, codes, k, resume, n, r, n_pos, n_p1,
                      n_p2, float(q_pos), float(q_p), u_max, float(sat_level), float(q_dac),
                      float(k_dac), watch, k_min, k_step, check_every, k_force, pv, pv_after,
                      float(dt), float(rtol), ta, tb, te, float(expo), STATE_SCALE, y, states,
                      stroke, measured, command, saturated, out, cmd)
        if why == _CHECK:
            stopped = stop_reason(stroke, k, r[-1], step, rule, s_range, n_hold)
            if stopped:
                break
            resume = True
            continue
        if why == _FAIL:
            failure = (f"plant integration failed at sample {k} (t = {k * dt:.6g} s): "
                       f"step size underflow at rtol {rtol}")
        break
    elapsed = clock() - t_start
    if kind == _KIND_PID:
        _pid_write_back(controller, cs)
    elif kind == _KIND_STATEFB:
        _sf_write_back(controller, cs)
    else:
        _mpc_write_back(controller, cs, vecs, codes[:k + 1])
    settings = {**scenario.settings(), "initial_stroke_m": s0, "plant": "nonlinear",
                "sample_time_s": dt, "rtol": rtol,
                "command_limit_V": min(u_max, controller.command_limit_V),
                "controller": controller.describe(), "elapsed_s": elapsed, "controller_s": elapsed,
                "stroke_range_m": s_range, "stopped": stopped, "plant_failure": failure,
                "path": "compiled"}
    if k + 1 < n:                      # stopped early: keep what was run
        keep = k + 1
        r, stroke, measured, command = r[:keep], stroke[:keep], measured[:keep], command[:keep]
        states, saturated = states[:keep], saturated[:keep]
        n = keep
    return ClosedLoopResult(np.arange(n) * dt, r, stroke, measured, command, states, saturated,
                            settings)

"""The compiled control laws of :mod:`tlw.design.fastloop`, one numba kernel per controller.

Each kernel reproduces its controller's ``_step`` (and the base class's saturation) with the
same expressions in the same order, on arrays read from the controller object: ``fp`` the
float parameters, ``ip`` the integer ones, ``cs`` the state (read before a run and written
back after it), ``wk`` scratch. Only the summation order of numpy's dot products differs
(OpenBLAS), about 1e-16 relative.

Laws: :class:`~tlw.design.pid.PID`, :class:`~tlw.design.statefb.StateFeedback` with the Kalman
observer, :class:`~tlw.design.deadbeat.DampedDeadBeat`,
:class:`~tlw.design.sequence.SequenceController` (with a StateFeedback fine phase),
:class:`~tlw.design.adaptive.GainScheduledController` (without a ``schedule``) and
:class:`~tlw.design.fuzzy.FuzzyPD` (the bilinear interpolation of its precomputed surface,
which is what its ``_step`` evaluates).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tlw.design.adaptive import GainScheduledController
from tlw.design.base import MEASURED
from tlw.design.deadbeat import DampedDeadBeat
from tlw.design.fuzzy import FuzzyPD
from tlw.design.pid import PID
from tlw.design.sequence import PHASES, SequenceController
from tlw.design.statefb import StateFeedback
from tlw.identify.kalman import PlantStateEstimator

_AW = {"back-calculation": 0, "clamping": 1, None: 2}


# --------------------------------------------------------------------- Python's min/max
@njit(cache=True, inline="always")
def python_clip(u, lo, hi):
    """min(max(u, lo), hi) with Python's semantics (a NaN u passes through)."""
    if lo > u:
        u = lo
    if hi < u:
        u = hi
    return u


@njit(cache=True, inline="always")
def dead_zone_inverse(u, width, threshold):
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
def pid_step(fp, ip, cs, r, y):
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
    w = dead_zone_inverse(v, dz_w, dz_t) if has_dz != 0.0 else v
    u = python_clip(w, -limit, limit)
    if ki > 0.0:
        aw = ip[0]
        if aw == 0:
            cs[0] += ki * h * e + h / tt * (u - w)
        elif aw != 1 or not ((w > u and e > 0.0) or (w < u and e < 0.0)):
            cs[0] += ki * h * e
    cs[2] = yd
    return u


def pid_arrays(ctl: PID):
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


def pid_write_back(ctl: PID, cs: np.ndarray) -> None:
    ctl._i, ctl._d = float(cs[0]), float(cs[1])
    ctl._yd_old = float(cs[2]) if cs[3] else None
    ctl._pending = float(cs[4]) if cs[5] else None


# ------------------------------------------------------------------ state-feedback law
# ip: n, ny, reference model (1/0), anti-windup (1/0), channels (ny).
# fp: observer A (n n), B (n), C (ny n), M (n ny); model A (n n), B (n), C row (n); K (n),
#     K_0 (n), N_x (n); then k_i, N_u, Ts, v_max, limit, dz width, dz threshold.
# cs: operating point (3), prior (n), estimate (n), reference-model state (n), x_i, u applied.
@njit(cache=True)
def sf_step(fp, ip, cs, wk, ref, z0, z1, z2):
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
        um = python_clip(acc + nu * r, -v_max, v_max)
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
    v_eff = python_clip(v, -v_max, v_max)
    if not (aw != 0 and abs(v) > v_max):
        cs[c_xi] += ts * error
    # Kalman prediction with the command the linear model receives.
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += fp[o_ak + i * n + j] * cs[c_x + j]
        cs[c_pr + i] = acc + fp[o_bk + i] * v_eff
    u = python_clip(dead_zone_inverse(v_eff, dz_w, dz_t), -limit, limit)
    cs[c_xi + 1] = u
    return u


def sf_arrays(ctl: StateFeedback):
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


def sf_write_back(ctl: StateFeedback, cs: np.ndarray) -> None:
    n = ctl.A.shape[0]
    ctl._op = cs[:3].copy()
    ctl.kalman._prior = cs[3:3 + n].copy()
    ctl.kalman.x_ = cs[3 + n:3 + 2 * n].copy()
    ctl.x_hat_ = ctl.kalman.x_
    ctl._xm = cs[3 + 2 * n:3 + 3 * n].copy()
    ctl._xi = float(cs[3 + 3 * n])
    ctl._u_applied = float(cs[4 + 3 * n])


def sf_operating_point(ctl: StateFeedback, z: np.ndarray) -> np.ndarray:
    """The operating point StateFeedback takes from its first measurement ``z``."""
    op = z.copy()
    if ctl.measured != MEASURED:
        op[1:] = PlantStateEstimator(ctl.design_model.params).initial_state(z[0])[2:4]
    return op


@njit(cache=True, inline="always")
def _matvec_sparse(vals, ptr, cols, x, out):
    """out = M x for M in compressed rows (each row summed in column order)."""
    for i in range(ptr.size - 1):
        acc = 0.0
        for q in range(ptr[i], ptr[i + 1]):
            acc += vals[q] * x[cols[q]]
        out[i] = acc


# ------------------------------------------------------------------- damped dead-beat law
# ip: n, ny, ng, nnz(A_g), channels (ny), A_g row pointers (ng + 1), A_g columns (nnz).
# fp: observer A (n n), B (n), C (ny n), M (n ny); K (n), C row (n), C_um (ng), X_g (n ng),
#     B_g (ng), A_s (n n), B_s (n), A_g values (nnz); then k_i, D_um, Ts, v_max, limit,
#     dz width, dz threshold.
# cs: operating point (3), operating point set (1/0), prior (n), estimate (n), g (ng), x_s (n),
#     x_i.   wk: deviations (3), innovations (ny), next g (ng), x_m (n), next x_s (n).
@njit(cache=True)
def db_step(fp, ip, cs, wk, ref, z0, z1, z2):
    n, ny, ng, nnz = ip[0], ip[1], ip[2], ip[3]
    o_ptr = 4 + ny
    o_col = o_ptr + ng + 1
    o_ak = 0
    o_bk = o_ak + n * n
    o_ck = o_bk + n
    o_m = o_ck + ny * n
    o_k = o_m + n * ny
    o_c = o_k + n
    o_cum = o_c + n
    o_xg = o_cum + ng
    o_bg = o_xg + n * ng
    o_as = o_bg + ng
    o_bs = o_as + n * n
    o_ag = o_bs + n
    o_s = o_ag + nnz
    ki, d_um, ts, v_max, limit, dz_w, dz_t = (fp[o_s], fp[o_s + 1], fp[o_s + 2], fp[o_s + 3],
                                             fp[o_s + 4], fp[o_s + 5], fp[o_s + 6])
    c_pr = 4
    c_x = c_pr + n
    c_g = c_x + n
    c_xs = c_g + ng
    c_xi = c_xs + n
    if cs[3] == 0.0:                        # the operating point: the first measurement
        cs[0], cs[1], cs[2], cs[3] = z0, z1, z2, 1.0
    zd = wk[:3]
    innov = wk[3:3 + ny]
    g_new = wk[3 + ny:3 + ny + ng]
    xm = wk[3 + ny + ng:3 + ny + ng + n]
    xs_new = wk[3 + ny + ng + n:3 + ny + ng + 2 * n]
    zd[0] = z0 - cs[0]
    zd[1] = z1 - cs[1]
    zd[2] = z2 - cs[2]
    r = ref - cs[0]
    acc = 0.0
    for i in range(ng):
        acc += fp[o_cum + i] * cs[c_g + i]
    um = acc + d_um * r
    for i in range(n):
        acc = 0.0
        for j in range(ng):
            acc += fp[o_xg + i * ng + j] * cs[c_g + j]
        xm[i] = cs[c_xs + i] + acc
    # Kalman correction: x = prior + M (z[channels] - C prior)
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
    acc = 0.0
    for i in range(n):
        acc += fp[o_k + i] * (cs[c_x + i] - xm[i])
    v = um - acc - ki * cs[c_xi]
    v_eff = python_clip(v, -v_max, v_max)
    if abs(v) <= v_max:                    # anti-windup: hold the integral
        acc = 0.0
        for i in range(n):
            acc += fp[o_c + i] * xm[i]
        cs[c_xi] += ts * (acc - zd[0])
    _matvec_sparse(fp[o_ag:o_ag + nnz], ip[o_ptr:o_ptr + ng + 1], ip[o_col:o_col + nnz],
                   cs[c_g:c_g + ng], g_new)
    for i in range(ng):
        cs[c_g + i] = g_new[i] + fp[o_bg + i] * r
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += fp[o_as + i * n + j] * cs[c_xs + j]
        xs_new[i] = acc + fp[o_bs + i] * um
    for i in range(n):
        cs[c_xs + i] = xs_new[i]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += fp[o_ak + i * n + j] * cs[c_x + j]
        cs[c_pr + i] = acc + fp[o_bk + i] * v_eff
    return python_clip(dead_zone_inverse(v_eff, dz_w, dz_t), -limit, limit)


def _csr(a: np.ndarray):
    ptr, cols, vals = [0], [], []
    for row in a:
        nz = np.flatnonzero(row)
        cols.extend(nz.tolist())
        vals.extend(row[nz].tolist())
        ptr.append(len(cols))
    return np.array(vals, float), np.array(ptr, np.int64), np.array(cols, np.int64)


def db_arrays(ctl: DampedDeadBeat):
    kal, ref, g = ctl.kalman, ctl._reference, ctl.gains
    n, ny, ng = ctl.A.shape[0], kal.C.shape[0], ref["A_g"].shape[0]
    vals, ptr, cols = _csr(np.asarray(ref["A_g"], float))
    parts = [kal.A.ravel(), kal.B[:, 0], kal.C.ravel(), kal.M.ravel(),
             np.asarray(g.state_gain, float), ctl.C[0], ref["C_um"], ref["X_g"].ravel(),
             ref["B_g"], ref["A_s"].ravel(), ref["B_s"], vals,
             [g.integral_gain, ref["D_um"], ctl.sample_time_s, ctl._v_max, ctl.command_limit_V,
              ctl.dead_zone.width_V, ctl.dead_zone.threshold_V]]
    fp = np.concatenate([np.asarray(p, float).ravel() for p in parts])
    ip = np.concatenate([np.array([n, ny, ng, vals.size, *kal.channels], np.int64), ptr, cols])
    op = np.zeros(3) if ctl._op is None else np.asarray(ctl._op, float)
    cs = np.concatenate([op, [0.0 if ctl._op is None else 1.0], kal._prior, kal.x_, ctl._g,
                         ctl._xs, [ctl._xi]])
    wk = np.empty(3 + ny + ng + 2 * n)
    return fp, ip, cs, wk


def db_write_back(ctl: DampedDeadBeat, cs: np.ndarray) -> None:
    n, ng = ctl.A.shape[0], ctl._g.size
    ctl._op = cs[:3].copy() if cs[3] else None
    ctl.kalman._prior = cs[4:4 + n].copy()
    ctl.kalman.x_ = cs[4 + n:4 + 2 * n].copy()
    ctl._g = cs[4 + 2 * n:4 + 2 * n + ng].copy()
    ctl._xs = cs[4 + 2 * n + ng:4 + 3 * n + ng].copy()
    ctl._xi = float(cs[4 + 3 * n + ng])


# ------------------------------------------------------------------------ sequence law
# The traverse / brake / fine phases with a StateFeedback (Kalman) fine phase, whose arrays
# (:func:`sf_arrays`) follow the sequence's own in fp, ip and cs.
# fp: alpha, beta, A_1, A_2, traverse command, deceleration, look-ahead, speed gain extend,
#     retract, brake speed gain, pressure gain, fine entry, traverse entry, limit, dz width,
#     dz threshold (width 0: none), Ts, fine's operating point given (1/0), that point (3),
#     fine's limit.   ip: offsets of the fine's fp, ip, cs.
# cs: phase (-1 none, else the index into PHASES), k, y_old set (1/0), y_old, v, f1, f2,
#     F_hp, direction, r_seq, fine's operating point set (1/0).
_SEQ_NF, _SEQ_NI, _SEQ_NC = 22, 3, 11


@njit(cache=True, inline="always")
def _profile(a, t, d):
    d = max(d, 0.0)
    return a * (math.sqrt(t * t + 2.0 * d / a) - t)


@njit(cache=True)
def seq_step(fp, ip, cs, wk, ref, z0, z1, z2):
    """Returns (command, 1 + index of the phase entered at this sample, or 0)."""
    alpha, beta, a1, a2, u_trav, dec, t_la = fp[0], fp[1], fp[2], fp[3], fp[4], fp[5], fp[6]
    kv_ext, kv_ret, k_v, k_f, fine_in, trav_in = fp[7], fp[8], fp[9], fp[10], fp[11], fp[12]
    limit, dz_w, dz_t, h = fp[13], fp[14], fp[15], fp[16]
    o_f, o_i, o_c = ip[0], ip[1], ip[2]
    fpf, ipf, csf = fp[o_f:], ip[o_i:], cs[o_c:]
    y = z0
    force = a1 * z1 - a2 * z2
    if cs[2] == 0.0:
        cs[2] = 1.0
        cs[3] = y
        cs[5] = force
    cs[4] += alpha * ((y - cs[3]) / h - cs[4])
    cs[3] = y
    cs[5] += beta * (force - cs[5])
    cs[6] += beta * (force - cs[5] - cs[6])
    cs[7] = force - cs[5] - cs[6]
    e = ref - y
    d = abs(e)
    sigma = math.copysign(1.0, e)
    phase = int(cs[0])
    enter = -1
    if phase == -1:
        enter = 0 if d > trav_in else 2
    elif phase == 0:
        if sigma != cs[8] or d <= fine_in or sigma * cs[4] >= _profile(dec, t_la, d):
            enter = 1
    elif phase == 1:
        if d <= fine_in or sigma != cs[8]:
            enter = 2
        elif d > trav_in and abs(ref - cs[9]) > trav_in:
            enter = 0
    elif d > trav_in:
        enter = 0
    if enter == 0:
        cs[8] = math.copysign(1.0, e)
        cs[9] = ref
    elif enter == 2:                         # the fine controller's reset
        n = ipf[0]
        for i in range(3, 3 + 3 * n + 2):
            csf[i] = 0.0
        if fp[17] != 0.0:
            csf[0], csf[1], csf[2] = fp[18], fp[19], fp[20]
            cs[10] = 1.0
        else:
            cs[10] = 0.0
    if enter >= 0:
        cs[0] = float(enter)
    cs[1] += 1.0
    phase = int(cs[0])
    if phase == 0:
        u = cs[8] * u_trav
    elif phase == 1:
        kv = kv_ext if cs[8] > 0 else kv_ret
        v_ref = cs[8] * _profile(dec, t_la, d)
        w = v_ref / kv + k_v * (v_ref - cs[4]) - k_f * cs[7]
        u = python_clip(dead_zone_inverse(w, dz_w, dz_t), -limit, limit)
    else:
        if cs[10] == 0.0:                    # the fine controller's first measurement
            csf[0], csf[1], csf[2] = z0, z1, z2
            cs[10] = 1.0
        u = sf_step(fpf, ipf, csf, wk, ref, z0, z1, z2)
        u = python_clip(u, -fp[21], fp[21])
    return python_clip(u, -limit, limit), enter + 1


def seq_supported(ctl: SequenceController) -> bool:
    """The fine phase is an exact StateFeedback with the Kalman observer whose operating point
    needs no state estimator (given, or all three channels measured)."""
    f = ctl.fine
    return (type(f) is StateFeedback and f.observer == "kalman"
            and not any(k in vars(f) for k in ("step", "_step"))
            and (f.measured == MEASURED or f._op_given is not None))


def seq_arrays(ctl: SequenceController):
    f = ctl.fine
    ffp, fip, fcs = sf_arrays(f)
    dz = ctl.dead_zone
    given = f._op_given
    fp_s = np.array([ctl._alpha, ctl._beta, ctl.area_1_m2, ctl.area_2_m2, ctl.traverse_command_V,
                     ctl.deceleration_m_per_s2, ctl.look_ahead_s, ctl.speed_gain_extend_m_per_s_V,
                     ctl.speed_gain_retract_m_per_s_V, ctl.brake_speed_gain_V_s_per_m,
                     ctl.pressure_gain_V_per_N, ctl.fine_entry_m, ctl.traverse_entry_m,
                     ctl.command_limit_V, 0.0 if dz is None else dz.width_V,
                     1.0 if dz is None else dz.threshold_V, ctl.sample_time_s,
                     0.0 if given is None else 1.0, *(np.zeros(3) if given is None else given),
                     f.command_limit_V])
    ip_s = np.array([_SEQ_NF, _SEQ_NI, _SEQ_NC], np.int64)
    phase = -1.0 if ctl.phase_ is None else float(PHASES.index(ctl.phase_))
    cs_s = np.array([phase, ctl._k, 0.0 if ctl._y_old is None else 1.0,
                     0.0 if ctl._y_old is None else ctl._y_old, ctl._v, ctl._f1, ctl._f2,
                     ctl._force_hp, ctl._direction, ctl._r_seq, 0.0 if f._op is None else 1.0])
    n, ny = int(fip[0]), int(fip[1])
    wk = np.empty(3 + ny + n)
    return (np.concatenate([fp_s, ffp]), np.concatenate([ip_s, fip]), np.concatenate([cs_s, fcs]),
            wk)


def seq_write_back(ctl: SequenceController, cs: np.ndarray, codes: np.ndarray) -> None:
    k0 = ctl._k
    for i in np.flatnonzero(codes):
        ctl.phase_log_.append((k0 + int(i), PHASES[int(codes[i]) - 1]))
    ctl.phase_ = None if cs[0] < 0 else PHASES[int(cs[0])]
    ctl._k = int(cs[1])
    ctl._y_old = float(cs[3]) if cs[2] else None
    ctl._v, ctl._f1, ctl._f2, ctl._force_hp = (float(c) for c in cs[4:8])
    ctl._direction, ctl._r_seq = float(cs[8]), float(cs[9])
    f = ctl.fine
    sf_write_back(f, cs[_SEQ_NC:])
    if not cs[10]:                          # reset and not stepped since
        f._op = None


# ------------------------------------------------------------------- gain-scheduled PI
# fp: kp, ki (at the payload, fixed without a schedule), Ts, u limit, dz width, dz threshold.
# cs: integral [V], last command.
@njit(cache=True)
def gs_step(fp, cs, r, y):
    kp, ki, h, ulim = fp[0], fp[1], fp[2], fp[3]
    e = r - y
    u = kp * e + cs[0]
    if abs(u) < ulim or u * e < 0:
        cs[0] += ki * h * e
    cs[1] = dead_zone_inverse(python_clip(u, -ulim, ulim), fp[4], fp[5])
    return cs[1]


def gs_arrays(ctl: GainScheduledController):
    kp, ki = ctl.gains_at(ctl.payload_kg)
    fp = np.array([kp, ki, ctl.sample_time_s, ctl._u_limit, ctl._dzc.width_V,
                   ctl._dzc.threshold_V])
    return fp, np.array([ctl._integral_V, ctl._last])


def gs_write_back(ctl: GainScheduledController, cs: np.ndarray) -> None:
    ctl._integral_V, ctl._last = float(cs[0]), float(cs[1])


# ------------------------------------------------------------------------ fuzzy PD law
# fp: Ts, alpha, error scale, rate scale, output scale, limit (before the dead-zone inverse),
#     integral (1/0), integral gain, dz width, dz threshold.  ip: grid points - 1.
# cs: y_prev (NaN: none), rate, integral [V].  surface: the normalised surface (g + 1, g + 1).
@njit(cache=True)
def fz_step(fp, ip, cs, surface, r, y):
    h, alpha, es, rs, os, limit = fp[0], fp[1], fp[2], fp[3], fp[4], fp[5]
    if math.isfinite(cs[0]):
        raw = -(y - cs[0]) / h
        cs[1] = alpha * cs[1] + (1.0 - alpha) * raw
    cs[0] = y
    e = r - y
    g = ip[0]
    x = (python_clip(e / es, -1.0, 1.0) + 1.0) * 0.5 * g
    yy = (python_clip(cs[1] / rs, -1.0, 1.0) + 1.0) * 0.5 * g
    i, j = min(int(x), g - 1), min(int(yy), g - 1)
    fx, fy = x - i, yy - j
    s = surface
    u = os * ((1 - fx) * ((1 - fy) * s[i, j] + fy * s[i, j + 1])
              + fx * ((1 - fy) * s[i + 1, j] + fy * s[i + 1, j + 1])) + cs[2]
    if fp[6] != 0.0 and (abs(u) < limit or u * e < 0):
        cs[2] += fp[7] * h * e
    return dead_zone_inverse(python_clip(u, -limit, limit), fp[8], fp[9])


def fz_arrays(ctl: FuzzyPD):
    fp = np.array([ctl.sample_time_s, ctl._alpha, ctl.error_scale_m, ctl.rate_scale_m_per_s,
                   ctl.output_scale_V, ctl.command_limit_V - ctl._dzc.width_V,
                   1.0 if ctl.integral else 0.0, ctl.integral_gain_V_per_m_s, ctl._dzc.width_V,
                   ctl._dzc.threshold_V])
    ip = np.array([ctl.grid_points - 1], np.int64)
    cs = np.array([ctl._y_prev, ctl._rate, ctl._integral_V])
    return fp, ip, cs, np.array(ctl._surface, dtype=float)     # writeable: one compiled type


def fz_write_back(ctl: FuzzyPD, cs: np.ndarray) -> None:
    ctl._y_prev, ctl._rate, ctl._integral_V = float(cs[0]), float(cs[1]), float(cs[2])

"""The workbench's fixed-recursion controllers as dependency-free C99 for the stand's target.

Each law is the one of :mod:`tlw.design.fastlaws` (``_pid_step``, ``_sf_step``, ``_db_step``,
``_seq_step`` with ``_clip``, ``_dead_zone``, ``_matvec_sparse``, ``_profile``), translated
line by line: the same expressions in the same order, on the same packed arrays (``fp`` float
parameters, ``ip`` integer ones, ``cs`` the state), written into the source as fixed-size
``static const`` arrays, followed by the base class's saturation
(:meth:`tlw.design.base.Controller.step`). The state ``cs`` lives in a struct, so one
translation unit serves any number of axes; the scratch ``wk`` is on the stack.

Supported: :class:`~tlw.design.pid.PID` (and ``PI``), :class:`~tlw.design.statefb.StateFeedback`
with the Kalman observer (``place`` or ``lqr``), :class:`~tlw.design.deadbeat.DampedDeadBeat`
and :class:`~tlw.design.sequence.SequenceController` with a StateFeedback fine phase (exact
classes; the MPC has its own exporter, :mod:`tlw.export.c_mpc`).
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from tlw.design import fastloop
from tlw.design.base import MEASURED, DesignError
from tlw.design.deadbeat import DampedDeadBeat
from tlw.design.fastlaws import db_arrays, pid_arrays, seq_arrays, sf_arrays
from tlw.design.pid import PID
from tlw.design.sequence import SequenceController
from tlw.design.statefb import StateFeedback
from tlw.export.provenance import PRECISIONS, Provenance, check_c_target
from tlw.plant.atomic import atomic_write_group

__all__ = ["ExportError", "PRECISIONS", "FLOAT_ERROR_V", "write_controller_c", "packed_law",
           "delay_line_start"]


#: The float variant's largest command difference from the double one [V], rounded up, on the
#: catalogue designs at 1 ms over the recorded scenarios of benchmarks/bench_c_export.py
#: (nominal step, mass x2, saturating step, force step): pi 0.20, pid 0.32, statefb 0.63,
#: lqr 0.65, deadbeat 0.57, sequence 0.47. Single precision resolves the stroke (about 2 m)
#: to 0.1-0.2 um and the pressures (1e7 Pa) to 1 Pa, and the inverse dead zone's ramp
#: (slope 1 + width / threshold: 31 to 30,001) magnifies any difference near zero command.
FLOAT_ERROR_V = {"pid": 0.4, "statefb": 0.7, "deadbeat": 0.6, "sequence": 0.5}



class ExportError(DesignError):
    """A controller (or a configuration of one) that has no C translation: one line, says which."""


# ------------------------------------------------------------------------ the packed law
def _kind(controller) -> str:
    if not fastloop.supports(controller):
        raise ExportError(_unsupported(controller))
    if type(controller) is PID:
        return "pid"
    if type(controller) is StateFeedback:
        return "statefb"
    if type(controller) is DampedDeadBeat:
        return "deadbeat"
    if type(controller) is SequenceController:
        return "sequence"
    raise ExportError(_unsupported(controller))


def _unsupported(controller) -> str:
    what = type(controller).__name__
    if isinstance(controller, StateFeedback):
        what += f" with observer={controller.observer!r}"
    elif isinstance(controller, SequenceController):
        what += f" with a {type(controller.fine).__name__} fine phase"
    elif type(controller).__name__ == "MPC":
        what += " (export it with tlw.export.c_mpc.write_mpc_c)"
    return (f"controller: no C translation for {what}; expected PID, PI, StateFeedback with the "
            f"Kalman observer, DampedDeadBeat or SequenceController with a StateFeedback fine "
            f"phase")


def packed_law(controller):
    """``(kind, fp, ip, cs0)``: the law's packed arrays at the controller's reset state.

    ``kind`` is "pid", "statefb", "deadbeat" or "sequence". The controller itself is not
    changed (a copy is reset). For a StateFeedback, ``cs0`` has one slot more than
    :func:`tlw.design.fastlaws.sf_arrays`'s: 1 once the operating point is known (given, or
    taken from the first measurement), which the compiled loop does in Python before its run.
    """
    kind = _kind(controller)
    ctl = copy.deepcopy(controller)
    ctl.reset()
    if kind == "pid":
        fp, ip, cs = pid_arrays(ctl)
    elif kind == "statefb":
        if ctl._op_given is None and ctl.measured != MEASURED and \
                any(ch != 0 for ch in ctl.kalman.channels):
            raise ExportError(f"controller: no C translation for a StateFeedback measuring "
                              f"{list(ctl.measured)} without an operating point (its pressures "
                              f"would come from the plant's steady state); give operating_point")
        fp, ip, cs = sf_arrays(ctl)
        cs = np.append(cs, 0.0 if ctl._op is None else 1.0)
    elif kind == "deadbeat":
        fp, ip, cs, _ = db_arrays(ctl)
    else:
        fp, ip, cs, _ = seq_arrays(ctl)
    fp, cs = np.asarray(fp, float), np.asarray(cs, float)
    for label, a in (("parameters", fp), ("initial state", cs)):
        if not np.all(np.isfinite(a)):
            raise ExportError(f"controller: its {label} hold non-finite values "
                              f"({int(np.sum(~np.isfinite(a)))} of {a.size}); no C translation")
    return kind, fp, np.asarray(ip, np.int64), cs


# ----------------------------------------------------------------------------- literals
def _literal(x: float, precision: str) -> str:
    if precision == "float":
        f = np.float32(x)
        if not np.isfinite(f):
            raise ExportError(f"precision='float': the parameter {x!r} overflows a float")
        text = np.format_float_scientific(f, unique=True, trim="k") if f != 0 else "0.0"
        return text + "f"
    text = repr(float(x))
    return text if any(c in text for c in ".en") else text + ".0"


def _array(ctype: str, name: str, values, fmt) -> str:
    items = [fmt(v) for v in values]
    lines, line = [], "    "
    for item in items:
        if len(line) + len(item) + 2 > 96:
            lines.append(line.rstrip())
            line = "    "
        line += item + ", "
    lines.append(line.rstrip().rstrip(","))
    return f"static const {ctype} {name}[{len(items)}] = {{\n" + "\n".join(lines) + "\n};\n"


# --------------------------------------------------------------------------- C templates
_HELPERS = r"""
/* min(max(u, lo), hi) with Python's semantics (a NaN u passes through). */
static real clip(real u, real lo, real hi)
{
    if (lo > u) u = lo;
    if (hi < u) u = hi;
    return u;
}

/* The inverse of the amplifier's dead zone (width 0: none). */
static real dead_zone(real u, real width, real threshold)
{
    if (width <= LIT(0.0)) return u;
    if (FABS(u) >= threshold) return u + COPYSIGN(width, u);
    return u * (LIT(1.0) + width / threshold);
}
"""

# fp: kp, ki, b, c, ad, bd, feedforward, limit, h, tracking time, dz width, dz threshold,
# has dead zone (1/0).  ip: anti-windup code.  cs: integral, derivative, yd_old, yd_old set,
# pending command, pending set.
_PID = r"""
static real law_pid(const real *fp, const int *ip, real *cs, real r, real y)
{
    const real kp = fp[0], ki = fp[1], b = fp[2], c = fp[3], ad = fp[4], bd = fp[5];
    const real ff = fp[6], limit = fp[7], h = fp[8], tt = fp[9];
    const real dz_w = fp[10], dz_t = fp[11], has_dz = fp[12];
    const real e = r - y;
    const real yd = c * r - y;
    real p, v, w, u;
    if (cs[3] == LIT(0.0)) {                 /* first sample after a reset */
        cs[2] = yd;
        cs[3] = LIT(1.0);
        cs[0] = kp * (LIT(1.0) - b) * r;
    }
    p = kp * (b * r - y);
    cs[1] = ad * cs[1] + bd * (yd - cs[2]);
    if (cs[5] != LIT(0.0)) {                 /* bumpless start at a given command */
        real w0 = cs[4];
        if (has_dz != LIT(0.0) && dz_w > LIT(0.0)) {
            if (FABS(w0) >= dz_t + dz_w)
                w0 = w0 - COPYSIGN(dz_w, w0);
            else
                w0 = w0 / (LIT(1.0) + dz_w / dz_t);
        }
        cs[0] = w0 - (p + cs[1] + ff);
        cs[5] = LIT(0.0);
    }
    v = p + cs[0] + cs[1] + ff;
    w = has_dz != LIT(0.0) ? dead_zone(v, dz_w, dz_t) : v;
    u = clip(w, -limit, limit);
    if (ki > LIT(0.0)) {
        const int aw = ip[0];
        if (aw == 0)
            cs[0] += ki * h * e + h / tt * (u - w);
        else if (aw != 1 || !((w > u && e > LIT(0.0)) || (w < u && e < LIT(0.0))))
            cs[0] += ki * h * e;
    }
    cs[2] = yd;
    return u;
}
"""

# ip: n, ny, reference model (1/0), anti-windup (1/0), channels (ny).
# fp: observer A (n n), B (n), C (ny n), M (n ny); model A (n n), B (n), C row (n); K (n),
#     K_0 (n), N_x (n); then k_i, N_u, Ts, v_max, limit, dz width, dz threshold.
# cs: operating point (3), prior (n), estimate (n), reference-model state (n), x_i, u applied.
_SF = r"""
static real law_sf(const real *restrict fp, const int *restrict ip, real *restrict cs,
                    real *restrict wk, real ref, real z0,
                    real z1, real z2)
{
    const int n = SF_N, ny = SF_NY, model = SF_MODEL, aw = SF_AW;   /* ip[0:4] */
    const int o_ak = 0;
    const int o_bk = o_ak + n * n;
    const int o_ck = o_bk + n;
    const int o_m = o_ck + ny * n;
    const int o_a = o_m + n * ny;
    const int o_b = o_a + n * n;
    const int o_c = o_b + n;
    const int o_k = o_c + n;
    const int o_k0 = o_k + n;
    const int o_nx = o_k0 + n;
    const int o_s = o_nx + n;
    const real ki = fp[o_s], nu = fp[o_s + 1], ts = fp[o_s + 2], v_max = fp[o_s + 3];
    const real limit = fp[o_s + 4], dz_w = fp[o_s + 5], dz_t = fp[o_s + 6];
    const int c_op = 0, c_pr = 3, c_x = 3 + n;
    const int c_xm = c_x + n;
    const int c_xi = c_xm + n;
    /* wk: measured deviations (3), innovations (ny), next reference-model state (n). */
    real *zd = wk;
    real *innov = wk + 3;
    real *xm_new = wk + 3 + ny;
    real acc, r, y, v, error, v_eff, u, um;
    int i, j;
    /* Kalman correction on the measured deviations: x = prior + M (y - C prior). */
    zd[0] = z0 - cs[c_op];
    zd[1] = z1 - cs[c_op + 1];
    zd[2] = z2 - cs[c_op + 2];
    for (j = 0; j < ny; j++) {
        acc = LIT(0.0);
        for (i = 0; i < n; i++)
            acc += fp[o_ck + j * n + i] * cs[c_pr + i];
        innov[j] = zd[ip[4 + j]] - acc;
    }
    for (i = 0; i < n; i++) {
        acc = LIT(0.0);
        for (j = 0; j < ny; j++)
            acc += fp[o_m + i * ny + j] * innov[j];
        cs[c_x + i] = cs[c_pr + i] + acc;
    }
    r = ref - cs[c_op];
    y = zd[0];
    if (model != 0) {
        acc = LIT(0.0);
        for (i = 0; i < n; i++)
            acc += -fp[o_k0 + i] * (cs[c_xm + i] - fp[o_nx + i] * r);
        um = clip(acc + nu * r, -v_max, v_max);
        acc = LIT(0.0);
        for (i = 0; i < n; i++)
            acc += fp[o_k + i] * (cs[c_x + i] - cs[c_xm + i]);
        v = um - acc - ki * cs[c_xi];
        acc = LIT(0.0);
        for (i = 0; i < n; i++)
            acc += fp[o_c + i] * cs[c_xm + i];
        error = acc - y;
        for (i = 0; i < n; i++) {
            acc = LIT(0.0);
            for (j = 0; j < n; j++)
                acc += fp[o_a + i * n + j] * cs[c_xm + j];
            xm_new[i] = acc + fp[o_b + i] * um;
        }
        for (i = 0; i < n; i++)
            cs[c_xm + i] = xm_new[i];
    } else {
        acc = LIT(0.0);
        for (i = 0; i < n; i++)
            acc += -fp[o_k + i] * (cs[c_x + i] - fp[o_nx + i] * r);
        v = acc + nu * r - ki * cs[c_xi];
        error = r - y;
    }
    v_eff = clip(v, -v_max, v_max);
    if (!(aw != 0 && FABS(v) > v_max))
        cs[c_xi] += ts * error;
    /* Kalman prediction with the command the linear model receives. */
    for (i = 0; i < n; i++) {
        acc = LIT(0.0);
        for (j = 0; j < n; j++)
            acc += fp[o_ak + i * n + j] * cs[c_x + j];
        cs[c_pr + i] = acc + fp[o_bk + i] * v_eff;
    }
    u = clip(dead_zone(v_eff, dz_w, dz_t), -limit, limit);
    cs[c_xi + 1] = u;
    return u;
}
"""

# ip: n, ny, ng, nnz(A_g), channels (ny), A_g row pointers (ng + 1), A_g columns (nnz).
# fp: observer A (n n), B (n), C (ny n), M (n ny); K (n), C row (n), C_um (ng), X_g (n ng),
#     B_g (ng), A_s (n n), B_s (n), A_g values (nnz); then k_i, D_um, Ts, v_max, limit,
#     dz width, dz threshold.
# cs: operating point (3), operating point set (1/0), prior (n), estimate (n), g (ng),
#     x_s (n), x_i.
_DB = r"""
/* out = M x for M in compressed rows (each row summed in column order). */
static void matvec_sparse(const real *restrict vals, const int *restrict ptr,
                          const int *restrict cols, int rows, const real *restrict x,
                          real *restrict out)
{
    int i, q = ptr[0];
    for (i = 0; i < rows; i++) {
        const int end = ptr[i + 1];
        real acc = LIT(0.0);
        for (; q < end; q++)
            acc += vals[q] * x[cols[q]];
        out[i] = acc;
    }
}

static real law_db(const real *restrict fp, const int *restrict ip, real *restrict cs,
                    real *restrict wk, real ref, real z0,
                    real z1, real z2)
{
    const int n = DB_N, ny = DB_NY, ng = DB_NG, nnz = DB_NNZ;       /* ip[0:4] */
    const int o_ptr = 4 + ny;
    const int o_col = o_ptr + ng + 1;
    const int o_ak = 0;
    const int o_bk = o_ak + n * n;
    const int o_ck = o_bk + n;
    const int o_m = o_ck + ny * n;
    const int o_k = o_m + n * ny;
    const int o_c = o_k + n;
    const int o_cum = o_c + n;
    const int o_xg = o_cum + ng;
    const int o_bg = o_xg + n * ng;
    const int o_as = o_bg + ng;
    const int o_bs = o_as + n * n;
    const int o_ag = o_bs + n;
    const int o_s = o_ag + nnz;
    const real ki = fp[o_s], d_um = fp[o_s + 1], ts = fp[o_s + 2], v_max = fp[o_s + 3];
    const real limit = fp[o_s + 4], dz_w = fp[o_s + 5], dz_t = fp[o_s + 6];
    const int c_pr = 4;
    const int c_x = c_pr + n;
    const int c_g = c_x + n;
    const int c_xs = c_g + ng;
    const int c_xi = c_xs + n;
    /* wk: deviations (3), innovations (ny), next g (ng), x_m (n), next x_s (n). */
    real *zd = wk;
    real *innov = wk + 3;
    real *g_new = wk + 3 + ny;
    real *xm = wk + 3 + ny + ng;
    real *xs_new = wk + 3 + ny + ng + n;
    real acc, r, um, v, v_eff;
    int i, j;
    if (cs[3] == LIT(0.0)) {                  /* the operating point: the first measurement */
        cs[0] = z0;
        cs[1] = z1;
        cs[2] = z2;
        cs[3] = LIT(1.0);
    }
    zd[0] = z0 - cs[0];
    zd[1] = z1 - cs[1];
    zd[2] = z2 - cs[2];
    r = ref - cs[0];
    /* u_m = C_um g + D_um r and x_m = x_s + X_g g, each sum in column order as the kernel's;
       the n + 1 sums run side by side (independent chains, the same roundings). */
    acc = LIT(0.0);
    for (i = 0; i < n; i++)
        xm[i] = LIT(0.0);
    for (j = 0; j < ng; j++) {
        const real gj = cs[c_g + j];
        acc += fp[o_cum + j] * gj;
        for (i = 0; i < n; i++)
            xm[i] += fp[o_xg + i * ng + j] * gj;
    }
    um = acc + d_um * r;
    for (i = 0; i < n; i++)
        xm[i] = cs[c_xs + i] + xm[i];
    /* Kalman correction: x = prior + M (z[channels] - C prior) */
    for (j = 0; j < ny; j++) {
        acc = LIT(0.0);
        for (i = 0; i < n; i++)
            acc += fp[o_ck + j * n + i] * cs[c_pr + i];
        innov[j] = zd[ip[4 + j]] - acc;
    }
    for (i = 0; i < n; i++) {
        acc = LIT(0.0);
        for (j = 0; j < ny; j++)
            acc += fp[o_m + i * ny + j] * innov[j];
        cs[c_x + i] = cs[c_pr + i] + acc;
    }
    acc = LIT(0.0);
    for (i = 0; i < n; i++)
        acc += fp[o_k + i] * (cs[c_x + i] - xm[i]);
    v = um - acc - ki * cs[c_xi];
    v_eff = clip(v, -v_max, v_max);
    if (FABS(v) <= v_max) {                   /* anti-windup: hold the integral */
        acc = LIT(0.0);
        for (i = 0; i < n; i++)
            acc += fp[o_c + i] * xm[i];
        cs[c_xi] += ts * (acc - zd[0]);
    }
    /* The reference path g+ = A_g g + B_g r. Its rows from DB_SHIFT on are a delay line
       (one entry 1 at the column before, no B_g): shifted in place, which gives the same
       numbers as the product (1 * g + 0 * r = g) without its indexing. */
    matvec_sparse(fp + o_ag, ip + o_ptr, ip + o_col, DB_SHIFT, cs + c_g, g_new);
    for (i = ng - 1; i >= DB_SHIFT; i--)
        cs[c_g + i] = cs[c_g + i - 1];
    for (i = 0; i < DB_SHIFT; i++)
        cs[c_g + i] = g_new[i] + fp[o_bg + i] * r;
    for (i = 0; i < n; i++) {
        acc = LIT(0.0);
        for (j = 0; j < n; j++)
            acc += fp[o_as + i * n + j] * cs[c_xs + j];
        xs_new[i] = acc + fp[o_bs + i] * um;
    }
    for (i = 0; i < n; i++)
        cs[c_xs + i] = xs_new[i];
    for (i = 0; i < n; i++) {
        acc = LIT(0.0);
        for (j = 0; j < n; j++)
            acc += fp[o_ak + i * n + j] * cs[c_x + j];
        cs[c_pr + i] = acc + fp[o_bk + i] * v_eff;
    }
    return clip(dead_zone(v_eff, dz_w, dz_t), -limit, limit);
}
"""

# fp: alpha, beta, A_1, A_2, traverse command, deceleration, look-ahead, speed gain extend,
#     retract, brake speed gain, pressure gain, fine entry, traverse entry, limit, dz width,
#     dz threshold (width 0: none), Ts, fine's operating point given (1/0), that point (3),
#     fine's limit; then the fine StateFeedback's fp.  ip: offsets of the fine's fp, ip, cs;
#     then the fine's ip.  cs: phase (-1 none, 0 traverse, 1 brake, 2 fine), k, y_old set
#     (1/0), y_old, v, f1, f2, F_hp, direction, r_seq, fine's operating point set (1/0);
#     then the fine's cs.
_SEQ = r"""
static real profile(real a, real t, real d)
{
    if (LIT(0.0) > d) d = LIT(0.0);           /* max(d, 0) */
    return a * (SQRT(t * t + LIT(2.0) * d / a) - t);
}

static real law_seq(const real *restrict fp, const int *restrict ip, real *restrict cs,
                    real *restrict wk, real ref, real z0,
                     real z1, real z2)
{
    const real alpha = fp[0], beta = fp[1], a1 = fp[2], a2 = fp[3], u_trav = fp[4];
    const real dec = fp[5], t_la = fp[6];
    const real kv_ext = fp[7], kv_ret = fp[8], k_v = fp[9], k_f = fp[10], fine_in = fp[11];
    const real trav_in = fp[12];
    const real limit = fp[13], dz_w = fp[14], dz_t = fp[15], h = fp[16];
    const int o_f = ip[0], o_i = ip[1], o_c = ip[2];
    const real *fpf = fp + o_f;
    const int *ipf = ip + o_i;
    real *csf = cs + o_c;
    const real y = z0;
    const real force = a1 * z1 - a2 * z2;
    real e, d, sigma, u;
    int phase, enter;
    if (cs[2] == LIT(0.0)) {
        cs[2] = LIT(1.0);
        cs[3] = y;
        cs[5] = force;
    }
    cs[4] += alpha * ((y - cs[3]) / h - cs[4]);
    cs[3] = y;
    cs[5] += beta * (force - cs[5]);
    cs[6] += beta * (force - cs[5] - cs[6]);
    cs[7] = force - cs[5] - cs[6];
    e = ref - y;
    d = FABS(e);
    sigma = COPYSIGN(LIT(1.0), e);
    phase = (int)cs[0];
    enter = -1;
    if (phase == -1) {
        enter = d > trav_in ? 0 : 2;
    } else if (phase == 0) {
        if (sigma != cs[8] || d <= fine_in || sigma * cs[4] >= profile(dec, t_la, d))
            enter = 1;
    } else if (phase == 1) {
        if (d <= fine_in || sigma != cs[8])
            enter = 2;
        else if (d > trav_in && FABS(ref - cs[9]) > trav_in)
            enter = 0;
    } else if (d > trav_in) {
        enter = 0;
    }
    if (enter == 0) {
        cs[8] = COPYSIGN(LIT(1.0), e);
        cs[9] = ref;
    } else if (enter == 2) {                  /* the fine controller's reset */
        const int n = ipf[0];
        int i;
        for (i = 3; i < 3 + 3 * n + 2; i++)
            csf[i] = LIT(0.0);
        if (fp[17] != LIT(0.0)) {
            csf[0] = fp[18];
            csf[1] = fp[19];
            csf[2] = fp[20];
            cs[10] = LIT(1.0);
        } else {
            cs[10] = LIT(0.0);
        }
    }
    if (enter >= 0)
        cs[0] = (real)enter;
    cs[1] += LIT(1.0);
    phase = (int)cs[0];
    if (phase == 0) {
        u = cs[8] * u_trav;
    } else if (phase == 1) {
        const real kv = cs[8] > LIT(0.0) ? kv_ext : kv_ret;
        const real v_ref = cs[8] * profile(dec, t_la, d);
        const real w = v_ref / kv + k_v * (v_ref - cs[4]) - k_f * cs[7];
        u = clip(dead_zone(w, dz_w, dz_t), -limit, limit);
    } else {
        if (cs[10] == LIT(0.0)) {             /* the fine controller's first measurement */
            csf[0] = z0;
            csf[1] = z1;
            csf[2] = z2;
            cs[10] = LIT(1.0);
        }
        u = law_sf(fpf, ipf, csf, wk, ref, z0, z1, z2);
        u = clip(u, -fp[21], fp[21]);
    }
    return clip(u, -limit, limit);
}
"""

_DESCRIPTION = {
    "pid": "PID (set-point weights, filtered derivative, anti-windup, inverse dead zone)",
    "statefb": "state feedback with integral action and a steady-state Kalman observer",
    "deadbeat": "damped dead-beat (reference path, state feedback, Kalman observer)",
    "sequence": "traverse / brake / fine sequence with a state-feedback fine phase",
}


def delay_line_start(fp: np.ndarray, ip: np.ndarray) -> int:
    """The first row of the dead-beat's reference path from which every row only delays the
    row before (A_g's one entry 1 at the column before, B_g 0); the number of rows if the last
    is not such a row. The C shifts those rows in place instead of multiplying them.

    Parameters
    ----------
    fp, ip : ndarray
        The law's packed float and integer arrays (:func:`packed_law`, the layout of
        :func:`tlw.design.fastlaws.db_arrays`).
    """
    n, ny, ng, nnz = (int(v) for v in ip[:4])
    ptr = ip[4 + ny:4 + ny + ng + 1]
    cols = ip[4 + ny + ng + 1:4 + ny + ng + 1 + nnz]
    o_bg = n * n + n + ny * n + n * ny + n + n + ng + n * ng
    o_ag = o_bg + ng + n * n + n
    start = ng
    for i in range(ng - 1, 0, -1):
        q = int(ptr[i])
        if not (ptr[i + 1] - q == 1 and cols[q] == i - 1 and fp[o_ag + q] == 1.0
                and fp[o_bg + i] == 0.0):
            break
        start = i
    return start


def _work_size(kind: str, ip: np.ndarray) -> int:
    if kind == "statefb":
        return 3 + int(ip[1]) + int(ip[0])
    if kind == "deadbeat":
        n, ny, ng = int(ip[0]), int(ip[1]), int(ip[2])
        return 3 + ny + ng + 2 * n
    n, ny = int(ip[3]), int(ip[4])                 # the sequence's fine StateFeedback
    return 3 + ny + n


def _uses_pressures(kind: str, ip: np.ndarray) -> bool:
    if kind == "pid":
        return False
    if kind == "sequence":
        return True                                # the braking phase's force feedback
    channels = ip[4:4 + int(ip[1])]
    return any(int(c) != 0 for c in channels)


def _step_body(kind: str) -> str:
    if kind == "pid":
        return ("    (void)pressure_1_Pa;\n    (void)pressure_2_Pa;\n"
                "    u = law_pid(FP, IP, state->cs, reference_m, stroke_m);\n")
    wk = "    real wk[WK];\n"
    if kind == "statefb":
        return (wk +
                "    if (state->cs[NC - 1] == LIT(0.0)) {   /* the operating point: the first\n"
                "                                             measurement */\n"
                "        state->cs[0] = stroke_m;\n"
                "        state->cs[1] = pressure_1_Pa;\n"
                "        state->cs[2] = pressure_2_Pa;\n"
                "        state->cs[NC - 1] = LIT(1.0);\n"
                "    }\n"
                "    u = law_sf(FP, IP, state->cs, wk, reference_m, stroke_m, pressure_1_Pa,\n"
                "                pressure_2_Pa);\n")
    fn = "law_db" if kind == "deadbeat" else "law_seq"
    return (wk + f"    u = {fn}(FP, IP, state->cs, wk, reference_m, stroke_m, pressure_1_Pa,\n"
                 f"                pressure_2_Pa);\n")


def _header(name: str, kind: str, ip, provenance: Provenance, precision: str, sample_time_s: float,
            limit_V: float, n_state: int) -> str:
    real = f"{name}_real"
    uses = _uses_pressures(kind, ip)
    pressures = ("uses the measured chamber pressures" if uses else
                 "ignores the pressure arguments (its law reads the stroke only)")
    if precision == "float":
        prec = (f" * Real type: float. Commands differ from the double variant's by up to "
                f"{FLOAT_ERROR_V[kind]:.1g} V on the\n"
                f" * workbench's recorded scenarios (nominal step, mass x2, saturating step, "
                f"force step):\n"
                f" * prefer double wherever the target computes it.\n")
    else:
        prec = (" * Real type: double. Commands agree with the workbench's Python controller to "
                "1e-9 V when\n"
                " * compiled without contraction into fused multiply-adds (-ffp-contract=off: "
                "GCC's default\n * under -std=c99, not clang's).\n")
    guard = name.upper() + "_H"
    return (provenance.c_comment() +
            f"/* {name}: {_DESCRIPTION[kind]},\n"
            f" * generated from the workbench's controller object.\n"
            f" *\n"
            f" * Call {name}_init once, then {name}_step at every sample (every "
            f"{sample_time_s:.6g} s) with the\n"
            f" * reference [m], the measured stroke [m] and the chamber pressures [Pa]; it "
            f"returns the valve\n"
            f" * command [V], saturated to +-{limit_V:.6g} V.\n"
            f" * This controller {pressures}.\n"
            f" * {name}_reset returns the state to the initial one (as after {name}_init).\n"
            f" * One {name}_state per axis; no heap, no library beyond <math.h>, C99.\n"
            + prec +
            f" */\n#ifndef {guard}\n#define {guard}\n\n"
            f"#ifdef __cplusplus\nextern \"C\" {{\n#endif\n\n"
            f"typedef {precision} {real};\n\n"
            f"/* The law's state (integrators, observer, reference model, phase). */\n"
            f"typedef struct {{\n    {real} cs[{n_state}];\n}} {name}_state;\n\n"
            f"/* What this file was generated from (the comment above, as a string). */\n"
            f"extern const char {name}_provenance[];\n\n"
            f"void {name}_init({name}_state *state);\n"
            f"void {name}_reset({name}_state *state);\n"
            f"{real} {name}_step({name}_state *state, {real} reference_m, {real} stroke_m,\n"
            f"    {real} pressure_1_Pa, {real} pressure_2_Pa);\n\n"
            f"#ifdef __cplusplus\n}}\n#endif\n\n#endif /* {guard} */\n")


def _source(name: str, kind: str, fp, ip, cs0, provenance: Provenance, precision: str,
            limit_V: float) -> str:
    lit = lambda x: _literal(x, precision)  # noqa: E731
    if precision == "float":
        math = "#define FABS fabsf\n#define COPYSIGN copysignf\n#define SQRT sqrtf\n"
    else:
        math = "#define FABS fabs\n#define COPYSIGN copysign\n#define SQRT sqrt\n"
    laws = {"pid": _PID, "statefb": _SF, "deadbeat": _DB, "sequence": _SF + _SEQ}[kind]
    enums = [f"NF = {fp.size}", f"NI = {ip.size}", f"NC = {cs0.size}"]
    if kind != "pid":
        enums.append(f"WK = {_work_size(kind, ip)}")
    # The dimensions and switches of ip[0:4] as constants too, so that the compiler sizes
    # and unrolls the loops (the values are those of the array).
    if kind in ("statefb", "sequence"):
        sf = ip if kind == "statefb" else ip[3:]
        enums += [f"SF_{k} = {int(v)}" for k, v in zip(("N", "NY", "MODEL", "AW"), sf[:4])]
    elif kind == "deadbeat":
        enums += [f"DB_{k} = {int(v)}" for k, v in zip(("N", "NY", "NG", "NNZ"), ip[:4])]
        enums.append(f"DB_SHIFT = {delay_line_start(fp, ip)}")
    return (provenance.c_comment() +
            f"/* {name}: {_DESCRIPTION[kind]} (see {name}.h). */\n"
            f"#include <math.h>\n\n#include \"{name}.h\"\n\n"
            f"typedef {name}_real real;\n#define LIT(x) ((real)(x))\n" + math + "\n"
            + provenance.c_constant(name) + "\n"
            f"enum {{ {', '.join(enums)} }};\n\n"
            "/* The law's packed parameters: float ones, integer ones, the initial state. */\n"
            + _array("real", "FP", fp, lit)
            + _array("int", "IP", ip, lambda v: str(int(v)))
            + _array("real", "CS0", cs0, lit)
            + f"static const real COMMAND_LIMIT_V = {lit(limit_V)};\n"
            + _HELPERS + laws +
            f"\nvoid {name}_reset({name}_state *state)\n{{\n    int i;\n"
            f"    for (i = 0; i < NC; i++)\n        state->cs[i] = CS0[i];\n}}\n\n"
            f"void {name}_init({name}_state *state)\n{{\n    {name}_reset(state);\n}}\n\n"
            f"real {name}_step({name}_state *state, real reference_m, real stroke_m, "
            f"real pressure_1_Pa,\n    real pressure_2_Pa)\n{{\n    real u;\n"
            + _step_body(kind) +
            "    /* Controller.step's saturation (idempotent after the law's own) */\n"
            "    return clip(u, -COMMAND_LIMIT_V, COMMAND_LIMIT_V);\n}\n")


# --------------------------------------------------------------------------- the writer
def write_controller_c(controller, out_dir, *, name: str, provenance: Provenance,
                       precision: str = "double", force: bool = False) -> list[Path]:
    """Write ``<name>.h`` and ``<name>.c``: the controller's law as dependency-free C99.

    Parameters
    ----------
    controller : Controller
        A PID/PI, StateFeedback (Kalman observer), DampedDeadBeat or SequenceController with a
        StateFeedback fine phase (exact classes); others raise :class:`ExportError`. It is
        exported from its reset state and not changed.
    out_dir : path
        An existing directory.
    name : str
        The C prefix and the files' stem: a letter, then letters, digits or underscores.
    provenance : Provenance
        Written as the files' first comment and as ``const char <name>_provenance[]``.
    precision : {"double", "float"}
        The real type of the generated code (the step's arguments and result too).
    force : bool
        Replace existing files.

    Returns
    -------
    list of Path
        The header and the source.
    """
    check_c_target(name, precision, provenance, ExportError)
    kind, fp, ip, cs0 = packed_law(controller)
    limit = float(controller.command_limit_V)
    out = Path(out_dir)
    files = {out / f"{name}.h": _header(name, kind, ip, provenance, precision,
                                        controller.sample_time_s, limit, cs0.size),
             out / f"{name}.c": _source(name, kind, fp, ip, cs0, provenance, precision, limit)}
    return atomic_write_group(files, force=force)

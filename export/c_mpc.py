"""The constrained MPC (:class:`tlw.design.mpc.MPC`, ``solver="active-set"``) as dependency-free
C99 for the stand's target, its QP solver included.

The translation is of the compiled online path, line by line: ``_mpc_step`` of
:mod:`tlw.design.fastloop` (observer correction, move profile, offset-free target, the QP's
bounds, the exact unconstrained shortcut, the fallbacks -- the next input of the last plan,
then the LQ input clipped to the limits -- and the observer prediction) and
:func:`tlw.design.mpc_qp.solve_dual_active_set` (Goldfarb & Idnani's dual active-set method,
warm-started from the last sample's working set and its Cholesky factor, the factor extended
and downdated in O(n^2), the slacks updated along each step, the solution computed afresh
from its working set after two primal steps or more, the iteration bound and the cold
repeat of a failed warm start), the same expressions in the same order: on the recorded
scenarios the commands, statuses, active sets and iteration counts are those of the Python
path, the commands bit for bit. The matrices are those ``mpc_arrays`` packs -- the
unconstrained gain, the constraint rows, the linear cost's map, the stroke predictions,
``P^-1``, the scaled normals, ``P^-1 N'`` and the Gram matrix ``N P^-1 N'`` (its rows and
columns whose bound can be finite: the only ones the solver reads) -- written as
fixed-size ``static const`` arrays, ``P^-1``, the normals and ``P^-1 N'`` transposed: the
solver's products then run over all rows at once (a dot product summed term by term is a
chain of dependent additions; many rows side by side are not), each row still summed in its
own order, so the results are bit-identical; the row-wise loops run over a count padded to a
multiple of four (zero columns), which gcc vectorises at ``-O2`` (what the tests compile
with: ``-std=c99 -O2``). The scan for the most violated row covers only the rows whose bound
can be finite (fixed by the design), the per-step test ``b_j > -inf`` kept; the shortcut's
rows ``A_u du`` skip what the design makes exact: a unit row is ``du_k``, the stroke rows'
lower and upper sides share one product.

The generated pair ``<name>.h`` / ``<name>.c`` needs only ``<math.h>``: no heap (the state and
the solver's workspace are one struct, so one translation unit serves any number of axes),
every helper ``static``. ``<name>_step`` takes the reference and the measurements [m, Pa] and
returns the command [V] after the dead-zone inverse and the command limit, as
:meth:`tlw.design.base.Controller.step`; the last step's status, fallback, active-set
iterations and active set (the dense solver's numbering: ``j < M`` row ``j`` at its lower bound,
``j >= M`` row ``j - M`` at its upper one; none after a failed solve) have accessors. A
non-finite reference or stroke, which the Python controller refuses with an error, leaves the
state unchanged and returns 0 V (the valve centred) with status ``<NAME>_STATUS_BAD_INPUT``.

``precision="float"`` writes every array and all arithmetic in ``float`` (the interface stays
``double``; the operating stroke, which the deviations are taken from, stays double); the
solver's tolerances become :data:`FLOAT_TOLERANCES`. Its command error against the double
translation is :data:`FLOAT_ERROR` (see there).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tlw.design.base import DesignError
from tlw.design.fastloop import mpc_arrays
from tlw.design.mpc import MPC
from tlw.design.mpc_qp import REFINE_AFTER_STEPS
from tlw.export.provenance import PRECISIONS, Provenance, check_c_target
from tlw.plant.atomic import atomic_write_group

__all__ = ["MPCExportError", "PRECISIONS", "DOUBLE_TOLERANCES", "FLOAT_TOLERANCES", "FLOAT_ERROR",
           "write_mpc_c"]

#: The dual active-set method's tolerances (violation [sqrt of the cost], step direction,
#: curvature): the double ones are the Python solver's; the float ones are set above float's
#: rounding of the scaled rows (the stroke rows' bounds are 1e5-1e6 um), chosen, not tuned:
#: the float variant's error (FLOAT_ERROR) is measured with them.
DOUBLE_TOLERANCES = {"violation": 1e-10, "direction": 1e-14, "curvature": 1e-10}
FLOAT_TOLERANCES = {"violation": 1e-3, "direction": 1e-6, "curvature": 1e-6}
#: The float variant against the double one, measured on the catalogue MPC (1 ms, horizon 20)
#: over the four 10 s scenarios of tests/test_c_export_mpc.py: on the recorded inputs its
#: commands drift by up to 2.7 V (0.15-0.8 V within 2 s: the observer's rounding accumulates
#: in float), yet in the closed loop the feedback corrects it and the stroke stays within
#: 86 um of the double run (5 um on the 10 mm step; IAE within 1 %). Bounds with reserve.
FLOAT_ERROR = {"replay_command_V": 3.0, "closed_loop_stroke_m": 1e-4}



class MPCExportError(DesignError):
    """An MPC configuration (or an export setting) without a C translation: one line, says why."""


def _check(controller, name: str, precision: str, provenance) -> None:
    if type(controller) is not MPC:
        raise MPCExportError(f"controller: expected a tlw.design.mpc.MPC (exact class), got "
                             f"{type(controller).__name__}")
    if controller.solver != "active-set":
        raise MPCExportError(f"controller: the C translation has the dense dual active-set "
                             f"solver only; expected solver='active-set', got "
                             f"{controller.solver!r}")
    if any(k in vars(controller) for k in ("step", "_step")):
        raise MPCExportError("controller: its step is overridden on the instance; expected the "
                             "MPC's own law")
    check_c_target(name, precision, provenance, MPCExportError)


# ------------------------------------------------------------------------------- the arrays
def _spec(ctl: MPC) -> dict:
    """Dimensions, flags, scalars and matrices of the controller's packed law (at its reset
    state: only the constants of ``mpc_arrays`` are read)."""
    fp, ip, _cs, mats, vecs = mpc_arrays(ctl)
    n, nz, nh, m, n_y = (int(v) for v in ip[:5])
    rate, stroke, k_out, integral, dist, shortcut, max_iter, profile = (int(v) for v in ip[5:13])
    kfull_t, a_ut, f2, phi_yt, p_inv, normals, hn, gram, am = mats[:9]
    c, b, bd, gain, m_r, m_d, k_lq, scale, l0, u0, q0 = vecs[:11]
    l0, u0 = l0.copy(), u0.copy()
    # the entries each step overwrites, as _build leaves them
    l0[:nh], u0[:nh] = -fp[2], fp[2]
    if rate:
        l0[nh], u0[nh] = -fp[3], fp[3]
    if stroke:
        l0[k_out:k_out + n_y] = -np.inf
        u0[k_out + n_y:k_out + 2 * n_y] = np.inf
    q0 = q0.copy()
    q0[:nh] = 0.0
    # The one-sided rows whose bound can be finite (the solver's b_j > -inf): the constant
    # bounds as _build leaves them, the input and rate rows always, the stroke rows where
    # their limit is finite. The solver still tests b_j each step; it scans only these.
    lo_fin, hi_fin = np.isfinite(l0), np.isfinite(u0)
    lo_fin[:nh] = hi_fin[:nh] = True
    if rate:
        lo_fin[nh] = hi_fin[nh] = True
    if stroke:
        lo_fin[k_out:k_out + n_y] = math.isfinite(fp[4])
        hi_fin[k_out + n_y:k_out + 2 * n_y] = math.isfinite(fp[5])
    finite_rows = np.flatnonzero(np.concatenate([lo_fin, hi_fin]))
    ax_rows, ax_src = _row_sources(a_ut)
    y_op = ctl.operating_stroke_m
    return {"n": n, "nz": nz, "nh": nh, "nv": p_inv.shape[0], "m": m, "n_y": n_y,
            "rate": rate, "stroke": stroke, "k_out": k_out, "integral": integral, "dist": dist,
            "shortcut": shortcut, "max_iter": max_iter, "profile": profile,
            "cd": fp[0], "ts": fp[1], "ilim": fp[2], "rlim": fp[3], "s_lo": fp[4], "s_hi": fp[5],
            "vmax": fp[6], "amax": fp[7], "dz_width": fp[8], "dz_threshold": fp[9],
            "unit": fp[10], "cmd_limit": fp[11],
            "y_op": None if y_op is None else float(y_op),
            # P^-1, the normals and P^-1 N' transposed: the products then run over many rows
            # at once, each row's dot product still summed in its own order (bit-identical)
            "mats": {"KFULL_T": kfull_t, "A_UQT": _pad_columns(a_ut[:, ax_rows]), "F2": f2,
                     "PHI_YT": phi_yt,
                     "P_INV_T": _pad_columns(p_inv.T),
                     "NORMALS_FT": _pad_columns(normals[finite_rows].T),
                     "HN_T": _pad_columns(hn.T),
                     "GRAM_FF": _pad_columns(gram[np.ix_(finite_rows, finite_rows)]),
                     "AM": am},
            "finite_rows": finite_rows, "ax_src": ax_src,
            "finite_index": _finite_index(finite_rows, 2 * m),
            "vecs": {"C": c, "B": b, "BD": bd, "GAIN": gain, "M_R": m_r, "M_D": m_d,
                     "K_LQ": k_lq, "SCALE": scale, "L0": l0, "U0": u0, "Q0": q0}}


def _finite_index(finite_rows: np.ndarray, m2: int) -> np.ndarray:
    """Each one-sided row's position among ``finite_rows`` (-1: its bound is never finite)."""
    index = np.full(m2, -1, np.int64)
    index[finite_rows] = np.arange(finite_rows.size)
    return index


def _row_sources(a_ut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shortcut's rows ``ax = A_u du`` from the columns of ``a_ut = A_u'`` without the
    repeated work: a unit row is ``du_k``, a zero row 0, a row equal to an earlier one that
    row (the stroke rows' lower and upper sides share theirs) -- the same numbers, since
    the other terms of its sum are exact zeros. Returns the distinct other rows (indices into
    the columns) and each row's source in ``[du (N), their products, 0]``."""
    nh, m = a_ut.shape
    dense, src, seen = [], np.empty(m, np.int64), {}
    for j in range(m):
        col = a_ut[:, j]
        nz = np.flatnonzero(col)
        if nz.size == 0:
            src[j] = -1
        elif nz.size == 1 and col[nz[0]] == 1.0:
            src[j] = nz[0]
        else:
            key = col.tobytes()
            if key not in seen:
                seen[key] = len(dense)
                dense.append(j)
            src[j] = nh + seen[key]
    zero = nh + len(dense)
    src[src < 0] = zero
    return np.array(dense, np.int64), src


def _pad_columns(a: np.ndarray, multiple: int = 4) -> np.ndarray:
    """``a`` with zero columns appended up to a multiple of ``multiple``: a loop over a fixed
    count that is a multiple of the vector width is vectorised at -O2 (gcc's cheap cost
    model, no remainder loop)."""
    extra = -a.shape[1] % multiple
    return np.hstack([a, np.zeros((a.shape[0], extra))]) if extra else a


def _num(v: float, single: bool) -> str:
    v = float(v)
    if math.isnan(v):
        raise MPCExportError("controller: a NaN in its packed arrays; expected finite numbers")
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    if single:
        text = f"{np.float32(v).item():.9g}"
        return text + ("f" if any(ch in text for ch in ".e") else ".0f")
    text = repr(v)
    return text if any(ch in text for ch in ".e") else text + ".0"


def _array(name: str, a: np.ndarray, single: bool) -> str:
    a = np.asarray(a, float)
    if a.size == 0:
        return ""
    dims = "".join(f"[{d}]" for d in a.shape)
    if a.ndim == 1:
        body = _rows(a, single)
    else:
        body = ",\n".join("    {" + _rows(row, single).strip() + "}" for row in a)
        body = body + "\n"
    return f"static const real {name}{dims} = {{\n{body}}};\n"


def _rows(vec: np.ndarray, single: bool, per_line: int = 6) -> str:
    items = [_num(v, single) for v in vec]
    return "".join("    " + ", ".join(items[i:i + per_line]) + (",\n" if i + per_line < len(items)
                                                                 else "\n")
                   for i in range(0, len(items), per_line))


# -------------------------------------------------------------------------------- the header
_HEADER = """\
#ifndef {G}_H
#define {G}_H

/* Linear MPC of the stroke from the valve command, with its QP solver (dense dual active set).
   {q_size}
   The state and the solver's workspace are one struct: no heap, one per axis. */

#define {U}_N {n}
#define {U}_NZ {nz}
#define {U}_NH {nh}          /* horizon [samples] */
#define {U}_NV {nv}          /* QP variables (inputs, stroke slack) */
#define {U}_M {m}            /* QP rows: l <= A v <= u */
#define {U}_NY {n_y_arr}            /* stroke predictions (at least 1 for the array) */

/* <name>_last_status */
#define {U}_STATUS_UNCONSTRAINED 0   /* the unconstrained minimiser meets every row */
#define {U}_STATUS_SOLVED 1
#define {U}_STATUS_INFEASIBLE 2      /* "primal infeasible" */
#define {U}_STATUS_MAX_ITER 3        /* "maximum iterations reached" */
#define {U}_STATUS_BAD_INPUT 4       /* a non-finite reference or stroke: state unchanged, 0 V */
/* <name>_last_fallback */
#define {U}_FALLBACK_NONE 0
#define {U}_FALLBACK_SHIFTED_PLAN 1
#define {U}_FALLBACK_CLIPPED_LQ 2

typedef {real} {name}_real;

typedef struct {{
    /* controller state */
    {name}_real x[{U}_N];        /* x^_k|k-1 (balanced coordinates, deviations) */
    {name}_real d;                /* disturbance estimate */
    {name}_real xi;               /* integral of the tracking error [m s] */
    {name}_real u_prev;           /* last input [V], before the dead-zone inverse */
    double y_op;                  /* operating stroke [m] */
    int y_op_set;
    int profile_set;
    {name}_real profile_m;        /* move profile: stroke deviation [m], speed [m/s] */
    {name}_real profile_m_per_s;
    int has_plan;
    int plan_age;
    {name}_real plan[{U}_NH];     /* the last good plan [V] */
    /* the QP */
    {name}_real lb[{U}_M];
    {name}_real ub[{U}_M];
    {name}_real q[{U}_NV];
    {name}_real x_out[{U}_NV];    /* the last solution (deviations from the target input) */
    /* the last step */
    int last_status;
    int last_fallback;
    int last_iterations;
    int n_active;
    int active_sorted[{U}_NV + 1];
    int warm_n;                   /* the next solve starts from active[0 .. warm_n) */
    int factor_valid;             /* chol: the factor of that set's Gram block */
    /* workspace */
    {name}_real z0[{U}_NZ];
    {name}_real du[{U}_NH];
    {name}_real ax[{U}_NH + {U}_M + 4];   /* du, then the shortcut's distinct rows */
    {name}_real free_y[{U}_NY];
    {name}_real xn[{U}_N];
    {name}_real b[2 * {U}_M];
    {name}_real slack[2 * {U}_M + 4];
    {name}_real direction[2 * {U}_M + 4];
    unsigned char is_active[2 * {U}_M];
    int active[{U}_NV + 1];
    {name}_real mult[{U}_NV + 1];
    {name}_real chol[{U}_NV + 1][{U}_NV + 1];
    {name}_real rhs[{U}_NV + 1];
    {name}_real r[{U}_NV + 1];
}} {name}_state;

extern const char {name}_provenance[];

/* Set the state to the controller's reset (call once before the first step). */
void {name}_init({name}_state* s);
/* Back to the initial state: estimate, disturbance, integral, plan, move profile{op_note}. */
void {name}_reset({name}_state* s);
/* One sample: the command [V] (dead-zone inverse and command limit applied). */
double {name}_step({name}_state* s, double reference_m, double stroke_m,
                   double pressure_1_Pa, double pressure_2_Pa);
/* The last step's solver status ({U}_STATUS_*) and fallback ({U}_FALLBACK_*). */
int {name}_last_status(const {name}_state* s);
int {name}_last_fallback(const {name}_state* s);
/* Iterations of the dual active-set method in the last step (0: unconstrained). */
int {name}_last_iterations(const {name}_state* s);
/* The last step's active set, ascending: j < {U}_M row j at its lower bound, j >= {U}_M
   row j - {U}_M at its upper bound. Writes at most max indices; returns how many there are. */
int {name}_active_set(const {name}_state* s, int* out, int max);
/* The last step's QP input before the dead-zone inverse [V]. */
double {name}_last_input_V(const {name}_state* s);
/* sizeof({name}_state), for a caller that allocates it by size (ctypes, a scripting host). */
int {name}_state_bytes(void);

#endif
"""


# -------------------------------------------------------------------------------- the source
def _source(sp: dict, name: str, single: bool) -> str:
    U = name.upper()
    tol = FLOAT_TOLERANCES if single else DOUBLE_TOLERANCES
    f = (lambda v: _num(v, single))
    fn = {"sqrt": "sqrtf" if single else "sqrt", "fabs": "fabsf" if single else "fabs",
          "copysign": "copysignf" if single else "copysign"}
    n_y = sp["n_y"]
    out = [f"#include \"{name}.h\"\n#include <math.h>\n\n",
           f"typedef {name}_real real;\n\n",
           f"#define N {U}_N\n#define NZ {U}_NZ\n#define NH {U}_NH\n#define NV {U}_NV\n"
           f"#define M {U}_M\n#define M2 (2 * {U}_M)\n#define NY {n_y}\n"
           f"#define NVP {sp['mats']['P_INV_T'].shape[1]}\n"
           f"#define K_OUT {sp['k_out']}\n"
           f"#define MAX_ITER {sp['max_iter']}\n"
           f"#define REFINE_AFTER_STEPS {REFINE_AFTER_STEPS}\n\n"]
    unused = {"PHI_YT": not sp["stroke"], "KFULL_T": not sp["shortcut"],
              "A_UQT": not sp["shortcut"]}
    for key, a in sp["mats"].items():
        if a.size and not unused.get(key, False):
            out.append(_array(key, a, single))
    for key, a in sp["vecs"].items():
        if a.size:
            out.append(_array(key, a, single))
    if sp["shortcut"]:
        src = [str(int(j)) for j in sp["ax_src"]]
        lines = [", ".join(src[i:i + 16]) for i in range(0, len(src), 16)]
        n_u = int(sp["ax_src"].max()) - sp["nh"]
        out.append(f"#define NU {n_u}\n#define NUP {sp['mats']['A_UQT'].shape[1]}\n"
                   "/* each row's shortcut value in [du, A_UQT' du, 0] */\n"
                   "static const int AX_SRC[M] = {\n    " + ",\n    ".join(lines) + "\n};\n")
    rows = [str(int(j)) for j in sp["finite_rows"]]
    lines = [", ".join(rows[i:i + 16]) for i in range(0, len(rows), 16)]
    out.append(f"#define NF {len(rows)}\n#define NFP {sp['mats']['NORMALS_FT'].shape[1]}\n"
               "/* the rows of NORMALS_FT and GRAM_FF: the one-sided rows whose bound can be "
               "finite */\n"
               "static const int FROW[NF] = {\n    " + ",\n    ".join(lines) + "\n};\n")
    items = [str(int(v)) for v in sp["finite_index"]]
    lines = [", ".join(items[i:i + 16]) for i in range(0, len(items), 16)]
    out.append("/* each one-sided row's position in FROW (-1: never finite) */\n"
               "static const int FIDX[M2] = {\n    " + ",\n    ".join(lines) + "\n};\n")
    scalars = {"CD": sp["cd"], "TS": sp["ts"], "ILIM": sp["ilim"], "RLIM": sp["rlim"],
               "VMAX": sp["vmax"], "AMAX": sp["amax"], "DZ_WIDTH": sp["dz_width"],
               "DZ_THRESHOLD": sp["dz_threshold"], "UNIT": sp["unit"], "CMD_LIMIT": sp["cmd_limit"],
               "TOL_VIOLATION": tol["violation"], "TOL_DIRECTION": tol["direction"],
               "TOL_CURVATURE": tol["curvature"]}
    unused = {"RLIM": not sp["rate"], "VMAX": not sp["profile"], "AMAX": not sp["profile"],
              "UNIT": not sp["stroke"]}
    for key, v in scalars.items():
        if not unused.get(key, False):
            out.append(f"static const real {key} = {f(v)};\n")
    # the stroke limits and the operating point stay double (deviations of a 2 m stroke)
    out.append(f"static const double S_LO = {_num(sp['s_lo'], False)};\n"
               f"static const double S_HI = {_num(sp['s_hi'], False)};\n")
    if sp["y_op"] is not None:
        out.append(f"static const double Y_OP = {_num(sp['y_op'], False)};\n")
    out.append("\n")
    out.append(_C_HELPERS.replace("SQRT", fn["sqrt"]).replace("FABS", fn["fabs"])
               .replace("COPYSIGN", fn["copysign"]))
    out.append(_solver_c(fn))
    out.append(_step_c(sp, name, fn, f))
    out.append(_api_c(sp, name))
    return "".join(out)


_C_HELPERS = """\
/* min(max(u, lo), hi) with Python's semantics (a NaN u passes through) */
static real clip(real u, real lo, real hi)
{
    if (lo > u) {
        u = lo;
    }
    if (hi < u) {
        u = hi;
    }
    return u;
}

static double clip_d(double u, double lo, double hi)
{
    if (lo > u) {
        u = lo;
    }
    if (hi < u) {
        u = hi;
    }
    return u;
}

/* the inverse of the amplifier's dead zone (width 0: none) */
static real dead_zone(real u, real width, real threshold)
{
    if (width <= 0) {
        return u;
    }
    if (FABS(u) >= threshold) {
        return u + COPYSIGN(width, u);
    }
    return u * (1 + width / threshold);
}

/* Extend the Cholesky factor of G[A, A] by the row and column of p; returns the new
   diagonal element squared (<= 0: p depends on the active constraints). */
static real chol_append(real chol[][NV + 1], const int* restrict active, int n_act, int p)
{
    int i, k;
    real acc, d2;
    for (i = 0; i < n_act; ++i) {
        acc = GRAM_FF[FIDX[active[i]]][FIDX[p]];
        for (k = 0; k < i; ++k) {
            acc -= chol[i][k] * chol[n_act][k];
        }
        chol[n_act][i] = acc / chol[i][i];
    }
    d2 = GRAM_FF[FIDX[p]][FIDX[p]];
    for (k = 0; k < n_act; ++k) {
        d2 -= chol[n_act][k] * chol[n_act][k];
    }
    if (d2 > 0) {
        chol[n_act][n_act] = SQRT(d2);
    }
    return d2;
}

/* The factor without the d-th of its n_act rows and columns, in O(n_act^2): the rows below d
   lose their entry in column d, which the trailing block takes up as a rank-one update
   (rotations), then move up and left by one. */
static void chol_remove(real chol[][NV + 1], int n_act, int d)
{
    int i, j, k;
    real lkk, vk, rkk, c, sn;
    for (k = d + 1; k < n_act; ++k) {
        lkk = chol[k][k];
        vk = chol[k][d];
        rkk = SQRT(lkk * lkk + vk * vk);
        c = rkk / lkk;
        sn = vk / lkk;
        chol[k][k] = rkk;
        for (i = k + 1; i < n_act; ++i) {
            chol[i][k] = (chol[i][k] + sn * chol[i][d]) / c;
            chol[i][d] = c * chol[i][d] - sn * chol[i][k];
        }
    }
    for (i = d; i < n_act - 1; ++i) {
        for (j = 0; j < d; ++j) {
            chol[i][j] = chol[i + 1][j];
        }
        for (j = d; j <= i; ++j) {
            chol[i][j] = chol[i + 1][j + 1];
        }
    }
}

/* out = M^-1 rhs with M = L L' (forward then back substitution) */
static void chol_solve(real chol[][NV + 1], int n_act, const real* restrict rhs,
                       real* restrict out)
{
    int i, k;
    real acc;
    for (i = 0; i < n_act; ++i) {
        acc = rhs[i];
        for (k = 0; k < i; ++k) {
            acc -= chol[i][k] * out[k];
        }
        out[i] = acc / chol[i][i];
    }
    for (i = n_act - 1; i >= 0; --i) {
        acc = out[i];
        for (k = i + 1; k < n_act; ++k) {
            acc -= chol[k][i] * out[k];
        }
        out[i] = acc / chol[i][i];
    }
}

/* Remove the d-th of the n_act active constraints: factor, set, multipliers. */
static void drop_active(STATE* s, int n_act, int d)
{
    int i;
    chol_remove(s->chol, n_act, d);
    s->is_active[s->active[d]] = 0;
    for (i = d; i < n_act - 1; ++i) {
        s->active[i] = s->active[i + 1];
        s->mult[i] = s->mult[i + 1];
    }
    s->mult[n_act - 1] = s->mult[n_act];
}

/* slack[i] = n_j' x - b_j for the rows j = FROW[i], all rows side by side (the transposed
   normals, padded to NFP columns, so that the loop is vectorised): each summed in its own
   order. */
static void slacks(STATE* s, const real* restrict x)
{
    const real* restrict b = s->b;
    real* restrict slack = s->slack;
    int i, k;
    real acc;
    for (i = 0; i < NF; ++i) {
        slack[i] = -b[FROW[i]];
    }
    for (i = NF; i < NFP; ++i) {
        slack[i] = 0;
    }
    for (k = 0; k < NV; ++k) {
        const real* restrict nk = NORMALS_FT[k];
        acc = x[k];
        for (i = 0; i < NFP; ++i) {
            slack[i] += nk[i] * acc;
        }
    }
}

/* The slacks after the primal step t z, z = P^-1 (n_p - N_A' r), in O(NF n_act):
   N z = G[:, p] - G[:, A] r from the Gram matrix (its finite rows and columns, padded to
   NFP columns: the loops are vectorised). */
static void step_slacks(STATE* s, int n_act, int p, real t)
{
    real* restrict slack = s->slack;
    real* restrict dir = s->direction;
    const real* restrict g = GRAM_FF[FIDX[p]];
    int i, a;
    real ra;
    for (i = 0; i < NFP; ++i) {
        dir[i] = g[i];
    }
    for (a = 0; a < n_act; ++a) {
        const real* restrict ga = GRAM_FF[FIDX[s->active[a]]];
        ra = s->r[a];
        for (i = 0; i < NFP; ++i) {
            dir[i] -= ga[i] * ra;
        }
    }
    for (i = 0; i < NFP; ++i) {
        slack[i] += t * dir[i];
    }
}

/* The inactive row with a finite bound and the most negative slack below -TOL_VIOLATION
   (-1: none), its slack in *worst_out. */
static int most_violated(const STATE* s, real* worst_out)
{
    int i, j, p = -1;
    real worst = -TOL_VIOLATION;
    for (i = 0; i < NF; ++i) {
        j = FROW[i];
        if (s->slack[i] < worst && !s->is_active[j] && s->b[j] > -INFINITY) {
            worst = s->slack[i];
            p = j;
        }
    }
    *worst_out = worst;
    return p;
}

"""


def _solver_c(fn) -> str:
    return """\
/* The minimiser with the n_act active rows as equalities, x = x0 + P^-1 N_A' l with
   M l = b_A - N_A x0, less the row of the most negative multiplier until none is negative:
   a dual-feasible point. Returns the rows left; the rows dropped are added to *drops. */
static int equality_start(STATE* s, const real* restrict q, const real* restrict x0,
                          real* restrict x, int n_act, int* drops)
{
    const real* restrict b = s->b;
    int* restrict active = s->active;
    real* restrict mult = s->mult;
    real* restrict rhs = s->rhs;
    real dz[NVP];
    int i, k, worst_i;
    real acc, least;
    while (n_act > 0) {
        for (i = 0; i < n_act; ++i) {          /* b_j - n_j' x0 = b_j + (P^-1 n_j)' q */
            const real* restrict h = HN_T[active[i]];
            acc = b[active[i]];
            for (k = 0; k < NV; ++k) {
                acc += h[k] * q[k];
            }
            rhs[i] = acc;
        }
        chol_solve(s->chol, n_act, rhs, mult);
        worst_i = -1;
        least = 0;
        for (i = 0; i < n_act; ++i) {
            if (mult[i] < least) {
                least = mult[i];
                worst_i = i;
            }
        }
        if (worst_i < 0) {
            break;
        }
        drop_active(s, n_act, worst_i);
        n_act -= 1;
        *drops += 1;
    }
    for (k = 0; k < NVP; ++k) {
        dz[k] = 0;
    }
    for (i = 0; i < n_act; ++i) {
        const real* restrict h = HN_T[active[i]];
        acc = mult[i];
        for (k = 0; k < NVP; ++k) {         /* HN_T's rows padded to NVP */
            dz[k] += h[k] * acc;
        }
    }
    for (k = 0; k < NV; ++k) {
        x[k] = x0[k] + dz[k];
    }
    return n_act;
}

/* Goldfarb & Idnani's iterations from the dual-feasible x with *n_active rows and their
   multipliers: add the most violated row, dropping those whose multiplier would turn
   negative, until none is violated; at most budget iterations. Returns the code; the rows
   active in *n_active, the primal steps in *steps, the iterations in *iterations. */
static int dual_iterations(STATE* s, real* restrict x, int budget, int* n_active, int* steps,
                           int* iterations)
{
    unsigned char* restrict is_active = s->is_active;
    int* restrict active = s->active;
    real* restrict mult = s->mult;
    real* restrict rhs = s->rhs;
    real* restrict r = s->r;
    real dz[NVP];
    int n_act = *n_active, it = 0, code = 0;
    int i, k, p, drop;
    real acc, sp_, zn, t1, t2, t;
    *steps = 0;
    for (;;) {
        p = most_violated(s, &sp_);
        if (p < 0) {
            break;
        }
        if (n_act > NV) {       /* more active rows than variables: dependent */
            code = 1;
            break;
        }
        mult[n_act] = 0;
        for (;;) {
            it += 1;
            if (it > budget) {
                code = 2;
                break;
            }
            /* dual direction r = M^-1 N_A' P^-1 n_p; z = P^-1 (n_p - N_A r), z' n_p = zn */
            for (i = 0; i < n_act; ++i) {
                rhs[i] = GRAM_FF[FIDX[active[i]]][FIDX[p]];
            }
            chol_solve(s->chol, n_act, rhs, r);
            zn = GRAM_FF[FIDX[p]][FIDX[p]];
            for (i = 0; i < n_act; ++i) {
                zn -= rhs[i] * r[i];
            }
            t1 = INFINITY;
            drop = -1;
            for (i = 0; i < n_act; ++i) {
                if (r[i] > TOL_DIRECTION && mult[i] / r[i] < t1) {
                    t1 = mult[i] / r[i];
                    drop = i;
                }
            }
            t2 = zn > TOL_CURVATURE ? -sp_ / zn : INFINITY;
            t = t2 < t1 ? t2 : t1;
            if (t == INFINITY) {
                code = 1;
                break;
            }
            for (i = 0; i < n_act; ++i) {
                mult[i] -= t * r[i];
            }
            mult[n_act] += t;
            if (t2 < INFINITY) {        /* primal step along z = P^-1 (n_p - N_A r) */
                const real* restrict hp = HN_T[p];
                *steps += 1;
                for (k = 0; k < NVP; ++k) {
                    dz[k] = hp[k];
                }
                for (i = 0; i < n_act; ++i) {
                    const real* restrict h = HN_T[active[i]];
                    acc = r[i];
                    for (k = 0; k < NVP; ++k) {
                        dz[k] -= h[k] * acc;
                    }
                }
                for (k = 0; k < NV; ++k) {
                    x[k] += t * dz[k];
                }
                if (2 * (n_act + 1) < NV) {     /* the Gram update is the cheaper */
                    step_slacks(s, n_act, p, t);
                } else {
                    slacks(s, x);
                }
                sp_ += t * zn;
            }
            if (t == t2) {              /* full step: p joins the active set */
                if (chol_append(s->chol, active, n_act, p) <= 0) {
                    code = 1;
                    break;
                }
                active[n_act] = p;
                is_active[p] = 1;
                n_act += 1;
                break;
            }
            /* partial step: the constraint `drop` leaves the active set */
            drop_active(s, n_act, drop);
            n_act -= 1;
        }
        if (code != 0) {
            break;
        }
    }
    *n_active = n_act;
    *iterations = it;
    return code;
}

/* One attempt of solve_dual_active_set from the first n_warm rows of s->active (0: cold).
   Goldfarb & Idnani's dual active-set method (Math. Programming 27, 1983) for n_j' v >= b_j,
   n = [A; -A] (scaled), b = [l; -u] (scaled): tlw.design.mpc_qp.solve_dual_active_set. */
static int dual_active_set(STATE* s, const real* restrict q, const real* restrict lower,
                           const real* restrict upper, real* restrict x, int n_warm,
                           int* n_active, int* iterations)
{
    real* restrict b = s->b;
    unsigned char* restrict is_active = s->is_active;
    int* restrict active = s->active;
    real x0[NVP];
    int n_act = 0, it = 0, code = 0, reuse, refined = 0, drops, steps, it_dual;
    int i, j, k;
    real acc;
    for (j = 0; j < M; ++j) {
        b[j] = lower[j] * SCALE[j];
    }
    for (j = 0; j < M; ++j) {
        b[M + j] = -upper[j] * SCALE[M + j];
    }
    for (j = 0; j < M2; ++j) {
        is_active[j] = 0;
    }
    /* the unconstrained minimiser x0 = -(P^-1 q) (P_INV_T's rows padded to NVP) */
    for (k = 0; k < NVP; ++k) {
        x0[k] = 0;
    }
    for (i = 0; i < NV; ++i) {
        const real* restrict pi = P_INV_T[i];
        acc = q[i];
        for (k = 0; k < NVP; ++k) {
            x0[k] += pi[k] * acc;
        }
    }
    for (k = 0; k < NV; ++k) {
        x0[k] = -x0[k];
    }
    /* warm start: the usable guessed rows (a finite bound, independent of those before
       them), the minimiser with them as equalities, less the most negative multiplier's row
       until none is negative: a dual-feasible start, as the cold one. The last solve's
       factor serves when the set is its working set, unchanged and all usable. */
    reuse = n_warm > 0 && s->factor_valid && n_warm <= NV;
    if (reuse) {
        for (i = 0; i < n_warm; ++i) {
            j = active[i];
            if (j < 0 || j >= M2 || is_active[j] || !(b[j] > -INFINITY) || FIDX[j] < 0) {
                reuse = 0;
                break;
            }
            is_active[j] = 1;
        }
        if (reuse) {
            n_act = n_warm;
        } else {
            for (j = 0; j < M2; ++j) {
                is_active[j] = 0;
            }
        }
    }
    s->factor_valid = 0;
    for (i = 0; i < (reuse ? 0 : n_warm); ++i) {
        j = active[i];
        if (n_act == NV || j < 0 || j >= M2 || is_active[j] || !(b[j] > -INFINITY)
            || FIDX[j] < 0) {
            continue;
        }
        if (chol_append(s->chol, active, n_act, j) <= TOL_CURVATURE) {
            continue;
        }
        active[n_act] = j;
        is_active[j] = 1;
        n_act += 1;
    }
    /* then the dual iterations; once they end after REFINE_AFTER_STEPS primal steps or more,
       x afresh as the minimiser on the final working set (the steps accumulate rounding),
       and on (once) if a row is violated then */
    for (;;) {
        drops = 0;
        if (n_act > 0) {
            n_act = equality_start(s, q, x0, x, n_act, &drops);
            it += drops;
        } else {
            for (k = 0; k < NV; ++k) {
                x[k] = x0[k];
            }
        }
        slacks(s, x);           /* then updated along each primal step */
        code = dual_iterations(s, x, MAX_ITER - it, &n_act, &steps, &it_dual);
        it += it_dual;
        if (code != 0 || refined || steps < REFINE_AFTER_STEPS) {
            break;
        }
        refined = 1;
    }
    *n_active = n_act;
    *iterations = it;
    s->factor_valid = code == 0;
    return code;
}

/* Warm-started from the last solve's working set (s->active[0 .. n_warm)), repeated cold if
   that fails, so that the code is the cold start's. Returns 0 (solved), 1 (infeasible) or 2
   (iteration limit); the solution in x_out, the working set in s->active[0 .. *n_active)
   (none after a failure), the iterations of both attempts in *iterations. */
static int solve_dual_active_set(STATE* s, const real* q, const real* lower,
                                 const real* upper, real* x_out, int n_warm, int* n_active,
                                 int* iterations)
{
    int it_warm = 0;
    int code = dual_active_set(s, q, lower, upper, x_out, n_warm, n_active, iterations);
    if (code != 0 && n_warm > 0) {
        it_warm = *iterations;
        code = dual_active_set(s, q, lower, upper, x_out, 0, n_active, iterations);
        *iterations += it_warm;
    }
    if (code != 0) {
        *n_active = 0;
    }
    return code;
}

"""


def _step_c(sp: dict, name: str, fn, f) -> str:
    """``_mpc_step`` of :mod:`tlw.design.fastloop`, with the configuration's branches chosen
    here (the flags are constants of the design)."""
    c = []
    a = c.append
    a(f"double {name}_step({name}_state* s, double reference_m, double stroke_m,\n"
      f"                   double pressure_1_Pa, double pressure_2_Pa)\n{{\n")
    a("    real* z0 = s->z0;\n    real* lb = s->lb;\n    real* ub = s->ub;\n"
      "    real innov, acc, r, v, us, goal, lo, hi, u, ydev;\n"
      "    real sv[N + 1];\n    int i, j, status, code, fallback, n_act = 0, iterations = 0;\n"
      "    double goal_d, lo_d, hi_d;\n")
    if sp["profile"]:
        a("    real pos, vel, e, dv, v_stop, v_want;\n")
    if sp["stroke"] or sp["shortcut"]:
        pass
    a("    (void)pressure_1_Pa;\n    (void)pressure_2_Pa;\n")
    a("    if (!(isfinite(stroke_m) && isfinite(reference_m))) {\n"
      f"        s->last_status = {name.upper()}_STATUS_BAD_INPUT;\n"
      f"        s->last_fallback = {name.upper()}_FALLBACK_NONE;\n"
      "        s->last_iterations = 0;\n        s->n_active = 0;\n        return 0.0;\n    }\n")
    a("    if (!s->y_op_set) {\n        s->y_op = stroke_m;\n        s->y_op_set = 1;\n    }\n")
    a("    ydev = (real)(stroke_m - s->y_op);\n")
    a("    /* 1. observer correction */\n    acc = 0;\n"
      "    for (i = 0; i < N; ++i) {\n        acc += C[i] * s->x[i];\n    }\n"
      "    innov = ydev - (acc + CD * s->d);\n"
      "    for (i = 0; i < N; ++i) {\n        s->x[i] = s->x[i] + GAIN[i] * innov;\n    }\n")
    if sp["dist"]:
        a("    s->d += GAIN[N] * innov;\n")
    a("    /* 2. target: the reference clipped to the stroke limits, through the move profile */\n"
      "    lo_d = S_LO - s->y_op;\n    hi_d = S_HI - s->y_op;\n"
      "    goal_d = clip_d(reference_m - s->y_op, lo_d, hi_d);\n"
      "    lo = (real)lo_d;\n    hi = (real)hi_d;\n    goal = (real)goal_d;\n")
    if not sp["profile"]:
        a("    r = goal;\n    v = 0;\n")
    else:
        a(f"""\
    if (!s->profile_set) {{
        s->profile_set = 1;
        s->profile_m = ydev;
        s->profile_m_per_s = 0;
    }}
    pos = s->profile_m;
    vel = s->profile_m_per_s;
    e = goal - pos;
    dv = AMAX * TS;
    v_stop = {f(0.5)} * ({fn['sqrt']}(dv * dv + {f(8.0)} * AMAX * {fn['fabs']}(e)) - dv);
    v_want = {fn['copysign']}(v_stop < VMAX ? v_stop : VMAX, e);
    vel += clip(v_want - vel, -dv, dv);
    pos += vel * TS;
    if ({fn['fabs']}(vel) <= dv
        && ((goal - pos) * e <= 0 || {fn['fabs']}(goal - pos) <= dv * TS)) {{
        pos = goal;
        vel = 0;
    }}
    s->profile_m = pos;
    s->profile_m_per_s = vel;
    r = pos;
    v = vel;
""")
    a("    (void)v;\n    (void)lo;\n    (void)hi;\n")
    a("    for (i = 0; i < N + 1; ++i) {\n        sv[i] = M_R[i] * r + M_D[i] * s->d;\n    }\n"
      "    us = sv[N];\n"
      "    for (i = 0; i < N; ++i) {\n        z0[i] = s->x[i] - sv[i];\n    }\n"
      "    z0[N] = s->u_prev - us;\n")
    if sp["integral"]:
        a("    z0[N + 1] = s->xi;\n")
    a("    /* 3. QP: bounds, the unconstrained minimiser if feasible, else the dual active "
      "set */\n    for (i = 0; i < NH; ++i) {\n        lb[i] = -ILIM - us;\n"
      "        ub[i] = ILIM - us;\n    }\n")
    if sp["rate"]:
        a("    {\n        real up = s->u_prev - us;\n        lb[NH] = up - RLIM;\n"
          "        ub[NH] = up + RLIM;\n    }\n")
    if sp["stroke"]:
        a("""\
    for (j = 0; j < NY; ++j) {
        s->free_y[j] = 0;
    }
    for (i = 0; i < NZ; ++i) {
        real zi = z0[i];
        for (j = 0; j < NY; ++j) {
            s->free_y[j] += PHI_YT[i][j] * zi;
        }
    }
    for (j = 0; j < NY; ++j) {
        s->free_y[j] = (r + s->free_y[j]) / UNIT;
    }
    for (j = 0; j < NY; ++j) {
        lb[K_OUT + j] = lo / UNIT - s->free_y[j];
        ub[K_OUT + NY + j] = hi / UNIT - s->free_y[j];
    }
""")
    a("    status = -1;\n")
    if sp["shortcut"]:
        a("""\
    {
        int feasible = 1;
        real* restrict ext = s->ax;
        for (j = 0; j < NH; ++j) {
            s->du[j] = 0;
        }
        for (i = 0; i < NZ; ++i) {
            real zi = z0[i];
            for (j = 0; j < NH; ++j) {
                s->du[j] += KFULL_T[i][j] * zi;
            }
        }
        for (j = 0; j < NH; ++j) {
            ext[j] = s->du[j];
        }
""")
        if sp["mats"]["A_UQT"].size:
            a("""\
        for (j = 0; j < NUP; ++j) {        /* the distinct dense rows, padded: vectorised */
            ext[NH + j] = 0;
        }
        for (i = 0; i < NH; ++i) {
            const real* restrict a_i = A_UQT[i];
            real dui = s->du[i];
            for (j = 0; j < NUP; ++j) {
                ext[NH + j] += a_i[j] * dui;
            }
        }
""")
        a("""\
        ext[NH + NU] = 0;
        for (j = 0; j < M; ++j) {         /* ax_j = ext[AX_SRC[j]] */
            real ax_j = ext[AX_SRC[j]];
            if (!(ax_j >= lb[j] && ax_j <= ub[j])) {
                feasible = 0;
                break;
            }
        }
        if (feasible) {
            status = 0;
            for (i = 0; i < NH; ++i) {
                s->plan[i] = s->du[i] + us;
            }
        }
    }
""")
    a("""\
    if (status < 0) {
        for (j = 0; j < NH; ++j) {
            acc = 0;
            for (i = 0; i < NZ; ++i) {
                acc += F2[j][i] * z0[i];
            }
            s->q[j] = acc;
        }
        code = solve_dual_active_set(s, s->q, lb, ub, s->x_out, s->warm_n, &n_act,
                                     &iterations);
        if (code == 0) {
            status = 1;
            for (i = 0; i < NH; ++i) {
                s->plan[i] = s->x_out[i] + us;
            }
        } else {
            status = 1 + code;
        }
    }
    s->warm_n = n_act;          /* none after the shortcut or a failure: a cold start next */
    fallback = 0;
    if (status <= 1) {
        s->has_plan = 1;
        s->plan_age = 0;
        u = s->plan[0];
    } else if (s->has_plan && s->plan_age + 1 < NH) {
        s->plan_age += 1;
        fallback = 1;
        u = s->plan[s->plan_age];
    } else {
        fallback = 2;
        acc = 0;
        for (i = 0; i < NZ; ++i) {
            acc += K_LQ[i] * z0[i];
        }
        u = us + acc;
""")
    if sp["rate"]:
        a("        u = clip(u, s->u_prev - RLIM, s->u_prev + RLIM);\n")
    a("""\
        u = clip(u, -ILIM, ILIM);
    }
    /* 4. observer prediction, integral */
    for (i = 0; i < N; ++i) {
        acc = 0;
        for (j = 0; j < N; ++j) {
            acc += AM[i][j] * s->x[j];
        }
        s->xn[i] = acc + B[i] * u + BD[i] * s->d;
    }
    for (i = 0; i < N; ++i) {
        s->x[i] = s->xn[i];
    }
""")
    if sp["integral"]:
        a(f"    if ({fn['fabs']}(u) < ILIM * (1 - {f(1e-6)})) {{\n"
          "        s->xi -= TS * (ydev - r);\n    }\n")
    a("""\
    s->u_prev = u;
    /* the step's record: status, fallback, iterations, the active set in ascending order */
    s->last_status = status;
    s->last_fallback = fallback;
    s->last_iterations = iterations;
    s->n_active = n_act;
    for (i = 0; i < n_act; ++i) {
        int a_i = s->active[i];
        for (j = i; j > 0 && s->active_sorted[j - 1] > a_i; --j) {
            s->active_sorted[j] = s->active_sorted[j - 1];
        }
        s->active_sorted[j] = a_i;
    }
    return (double)clip(dead_zone(u, DZ_WIDTH, DZ_THRESHOLD), -CMD_LIMIT, CMD_LIMIT);
}

""")
    return "".join(c)


def _api_c(sp: dict, name: str) -> str:
    y_op = ("    s->y_op = Y_OP;\n    s->y_op_set = 1;\n" if sp["y_op"] is not None
            else "    s->y_op = 0.0;\n    s->y_op_set = 0;           /* the first measurement */\n")
    return f"""\
void {name}_reset({name}_state* s)
{{
    int i;
    for (i = 0; i < N; ++i) {{
        s->x[i] = 0;
    }}
    s->d = 0;
    s->xi = 0;
    s->u_prev = 0;
{y_op}    s->profile_set = 0;
    s->profile_m = 0;
    s->profile_m_per_s = 0;
    s->has_plan = 0;
    s->plan_age = 0;
    for (i = 0; i < NH; ++i) {{
        s->plan[i] = 0;
    }}
    for (i = 0; i < M; ++i) {{
        s->lb[i] = L0[i];
        s->ub[i] = U0[i];
    }}
    for (i = 0; i < NV; ++i) {{
        s->q[i] = Q0[i];
        s->x_out[i] = 0;
    }}
    s->last_status = {name.upper()}_STATUS_UNCONSTRAINED;
    s->last_fallback = {name.upper()}_FALLBACK_NONE;
    s->last_iterations = 0;
    s->n_active = 0;
    s->warm_n = 0;
    s->factor_valid = 0;
}}

void {name}_init({name}_state* s)
{{
    {name}_reset(s);
}}

int {name}_last_status(const {name}_state* s)
{{
    return s->last_status;
}}

int {name}_last_fallback(const {name}_state* s)
{{
    return s->last_fallback;
}}

int {name}_last_iterations(const {name}_state* s)
{{
    return s->last_iterations;
}}

int {name}_active_set(const {name}_state* s, int* out, int max)
{{
    int i;
    for (i = 0; i < s->n_active && i < max; ++i) {{
        out[i] = s->active_sorted[i];
    }}
    return s->n_active;
}}

double {name}_last_input_V(const {name}_state* s)
{{
    return (double)s->u_prev;
}}

int {name}_state_bytes(void)
{{
    return (int)sizeof({name}_state);
}}
"""


# --------------------------------------------------------------------------------- the writer
def write_mpc_c(controller: MPC, out_dir, *, name: str, provenance: Provenance,
                precision: str = "double", force: bool = False) -> list[Path]:
    """Write ``<name>.h`` and ``<name>.c``: the MPC's online law and its QP solver in C99.

    Parameters
    ----------
    controller : MPC
        With ``solver="active-set"`` (exact class); read, not changed.
    out_dir : str or path-like
        An existing directory.
    name : str
        The C prefix of every exported symbol and the files' stem.
    provenance : Provenance
        Written as the files' first comment and as ``<name>_provenance``.
    precision : {"double", "float"}
        The arithmetic and the arrays' type (see the module docstring).
    force : bool
        Replace existing files.

    Returns
    -------
    list of Path
        The header and the source.

    Raises
    ------
    MPCExportError
        An unsupported controller or setting (a :class:`DesignError`).
    OutputExistsError, OutputPathError
        From :func:`tlw.plant.atomic.atomic_write_group` (nothing is written).
    """
    _check(controller, name, precision, provenance)
    sp = _spec(controller)
    single = precision == "float"
    U = name.upper()
    q_size = (f"QP: {sp['nv']} variables, {sp['m']} rows; horizon {sp['nh']}; sample time "
              f"{float(sp['ts'])!r} s; arithmetic {precision}.")
    op_note = ("" if sp["y_op"] is not None
               else " (the operating stroke: the next first measurement)")
    header = provenance.c_comment() + _HEADER.format(
        G=U, U=U, name=name, n=sp["n"], nz=sp["nz"], nh=sp["nh"], nv=sp["nv"], m=sp["m"],
        n_y_arr=max(sp["n_y"], 1), real="float" if single else "double", q_size=q_size,
        op_note=op_note)
    source = (provenance.c_comment() + provenance.c_constant(name)
              + _source(sp, name, single).replace("STATE*", f"{name}_state*"))
    out = Path(out_dir)
    return atomic_write_group({out / f"{name}.h": header, out / f"{name}.c": source}, force=force)

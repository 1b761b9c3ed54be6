/* Valve bridge, lines and chambers (eqs 23-28), piston and link (eqs 14, 29-31) and the
 * plant's right-hand side: tlw.plant.hydraulics, .mechanics and .model in C, with the same
 * expressions in the same order (see those modules for the physics and its deviations from
 * the paper "Position modelling of planar two-link manipulator with electrohydraulic control
 * system"). */
#include <math.h>
#include <stdio.h>

#include "plant_model.h"

#define NEWTON_ITERATIONS 60
#define GRAVITY_M_PER_S2 9.80665

/* Python's min/max of two floats: the first argument unless the second is smaller/larger. */
static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

/* ---- hydraulics.py ---------------------------------------------------------------- */

static double reg_root(double dp, double dp_t)
{
    return dp / sqrt(sqrt(dp * dp + dp_t * dp_t));
}

static void root_and_slope(double dp, double dp_t, double *q, double *dq)
{
    double s = dp * dp + dp_t * dp_t;
    double r4 = sqrt(sqrt(s));
    *q = dp / r4;
    *dq = (0.5 * dp * dp + dp_t * dp_t) / (s * r4);
}

double plant_spool_target(double u, const double *p)
{
    double u_max = p[P_U_MAX];
    double u_dead = p[P_U_DEAD];
    double us = py_min(py_max(u, -u_max), u_max);
    double excess = fabs(us) - u_dead;
    if (excess <= 0.0)
        return 0.0;
    return copysign(excess / (u_max - u_dead), us);
}

static double edge_flow(double g, double dp, double dp_t, double g_leak)
{
    if (g == 0.0)
        return g_leak * dp;
    return g * reg_root(dp, dp_t) + g_leak * dp;
}

static double port_guess(double g_in, double g_out, double g_pipe, double p_ch, double p_s,
                         double p_t, double g_leak)
{
    if (g_in > g_out) {
        double d = p_s - p_ch;
        if (d > 0.0) {
            double w = 2.0 * g_pipe * d / (g_in + sqrt(g_in * g_in + 4.0 * g_pipe * g_pipe * d));
            return p_s - w * w;
        }
    } else if (g_out > g_in) {
        double d = p_ch - p_t;
        if (d > 0.0) {
            double w = 2.0 * g_pipe * d / (g_out + sqrt(g_out * g_out + 4.0 * g_pipe * g_pipe * d));
            return p_t + w * w;
        }
    }
    return (g_leak * (p_s + p_t) + g_pipe * p_ch) / (2.0 * g_leak + g_pipe);
}

static double port_pressure(double g_in, double g_out, double g_pipe, double p_chamber,
                            double p_s, double p_t, double dp_t, double g_leak)
{
    double lo = py_min(p_t, p_chamber);
    double hi = py_max(p_s, p_chamber);
    double x = port_guess(g_in, g_out, g_pipe, p_chamber, p_s, p_t, g_leak);
    double tol = 1e-10 * (hi - lo) + 1e-9;
    double g_fixed = 2.0 * g_leak + g_pipe;
    for (int it = 0; it < NEWTON_ITERATIONS; it++) {
        double r = g_leak * (p_s + p_t) + g_pipe * p_chamber - g_fixed * x;
        double slope = g_fixed;
        double q, dq;
        if (g_in > 0.0) {
            root_and_slope(p_s - x, dp_t, &q, &dq);
            r += g_in * q;
            slope += g_in * dq;
        }
        if (g_out > 0.0) {
            root_and_slope(x - p_t, dp_t, &q, &dq);
            r -= g_out * q;
            slope += g_out * dq;
        }
        if (r > 0.0)
            lo = x;
        else
            hi = x;
        double step = r / slope;
        if (fabs(step) <= tol)
            return x + step;
        double x_new = x + step;
        if (!(lo < x_new && x_new < hi))
            x_new = 0.5 * (lo + hi);
        x = x_new;
    }
    return x;
}

/* Flows into chambers 1 and 2 [m^3/s] for opening xs and chamber pressures p1, p2. */
static void valve_flows(double xs, double p1, double p2, const double *p, double *q1_in,
                        double *q2_in)
{
    double x = py_min(py_max(xs, -1.0), 1.0);
    double open_ext = py_max(x, 0.0);
    double open_ret = py_max(-x, 0.0);
    double g1 = 0.0, g2 = 0.0, g3 = 0.0, g4 = 0.0;
    if (open_ext > 0.0) {
        g1 = open_ext / sqrt(p[P_R_OPEN1]);   /* P->A */
        g4 = open_ext / sqrt(p[P_R_OPEN4]);   /* B->T */
    }
    if (open_ret > 0.0) {
        g2 = open_ret / sqrt(p[P_R_OPEN2]);   /* A->T */
        g3 = open_ret / sqrt(p[P_R_OPEN3]);   /* P->B */
    }
    double g_leak = 1.0 / p[P_R_LEAK_VALVE];
    double dp_t = p[P_DP_TRANSITION];
    double p_s = p[P_P_SUPPLY];
    double p_t = p[P_P_TANK];
    double p_a, p_b;
    if (p[P_R_P1] > 0.0)
        p_a = port_pressure(g1, g2, 1.0 / p[P_R_P1], p1, p_s, p_t, dp_t, g_leak);
    else
        p_a = p1;
    if (p[P_R_P2] > 0.0)
        p_b = port_pressure(g3, g4, 1.0 / p[P_R_P2], p2, p_s, p_t, dp_t, g_leak);
    else
        p_b = p2;
    double q_pa = edge_flow(g1, p_s - p_a, dp_t, g_leak);
    double q_at = edge_flow(g2, p_a - p_t, dp_t, g_leak);
    double q_pb = edge_flow(g3, p_s - p_b, dp_t, g_leak);
    double q_bt = edge_flow(g4, p_b - p_t, dp_t, g_leak);
    *q1_in = q_pa - q_at;
    *q2_in = q_pb - q_bt;
}

static void chamber_capacities(double stroke, const double *p, double *c1, double *c2)
{
    if (p[P_CAP_MODEL] == 0.0) {
        *c1 = p[P_C1];
        *c2 = p[P_C2];
        return;
    }
    double beta = p[P_BETA];
    double len1 = py_min(py_max(stroke - p[P_S_MIN], 0.0), p[P_S_MAX] - p[P_S_MIN]);
    double len2 = (p[P_S_MAX] - p[P_S_MIN]) - len1;
    *c1 = (p[P_V_DEAD1] + p[P_A1] * len1) / beta;
    *c2 = (p[P_V_DEAD2] + p[P_A2] * len2) / beta;
}

static double cavitation_factor(double p_gauge, double net_inflow, const double *p)
{
    if (net_inflow >= 0.0)
        return 1.0;
    double x = (p_gauge + p[P_P_ATM]) / p[P_P_GAS];
    if (x >= 1.0)
        return 1.0;
    if (x <= 0.0)
        return 0.0;
    return x * x * (3.0 - 2.0 * x);
}

static void chamber_rates(double stroke, double rate, double p1, double p2, double q1_in,
                          double q2_in, const double *p, double *dp1, double *dp2)
{
    double c1, c2;
    chamber_capacities(stroke, p, &c1, &c2);
    double q_leak = (p1 - p2) / p[P_R_L];
    double net1 = q1_in - q_leak - p[P_A1] * rate;
    double net2 = q2_in + q_leak + p[P_A2] * rate;
    *dp1 = cavitation_factor(p1, net1, p) * net1 / c1;
    *dp2 = cavitation_factor(p2, net2, p) * net2 / c2;
}

/* ---- mechanics.py ----------------------------------------------------------------- */

static void stroke_geometry(double stroke, const double *p, double *k1_out, double *k3_out,
                            double *dk3_out, double *cos_a3_out)
{
    double l_ac = p[P_L_AC];
    double l_bc = p[P_L_BC];
    double s = py_min(py_max(stroke, fabs(l_ac - l_bc) * (1.0 + 1e-9)), (l_ac + l_bc) * (1.0 - 1e-9));
    double cos_phi = (s * s + l_bc * l_bc - l_ac * l_ac) / (2.0 * l_bc * s);    /* eq 9 */
    double cos_beta = (s * s + l_ac * l_ac - l_bc * l_bc) / (2.0 * l_ac * s);   /* eq 8 */
    double sin_phi = sqrt(py_max(1.0 - cos_phi * cos_phi, 1e-300));
    double k3 = 1.0 / (l_bc * sin_phi);
    double k1 = cos_phi / (s * sin_phi);
    double dk3 = cos_phi * (k3 - k1) / (l_bc * sin_phi * sin_phi);
    double sin_beta = sqrt(py_max(1.0 - cos_beta * cos_beta, 0.0));
    double cos_bp = cos_beta * cos_phi - sin_beta * sin_phi;
    double sin_bp = sin_beta * cos_phi + cos_beta * sin_phi;
    *cos_a3_out = -(cos(p[P_TAU]) * cos_bp + sin(p[P_TAU]) * sin_bp);
    *k1_out = k1;
    *k3_out = k3;
    *dk3_out = dk3;
}

static double end_stop_force(double stroke, double rate, const double *p)
{
    double k = p[P_K_STOP];
    double c = p[P_C_STOP];
    if (stroke < p[P_S_MIN])
        return py_max(k * (p[P_S_MIN] - stroke) - c * rate, 0.0);
    if (stroke > p[P_S_MAX])
        return -py_max(k * (stroke - p[P_S_MAX]) + c * rate, 0.0);
    return 0.0;
}

typedef struct {
    double mass, centripetal, f_cyl, f_fric, f_load, f_stop;
} Forces;

static Forces generalised_forces(double stroke, double rate, double p1, double p2, const double *p)
{
    Forces f;
    double k1, k3, dk3, cos_a3;
    stroke_geometry(stroke, p, &k1, &k3, &dk3, &cos_a3);
    double inertia = p[P_I_LINK] + p[P_M_PAYLOAD] * p[P_L_CD] * p[P_L_CD];
    f.mass = p[P_M_PISTON] + inertia * k3 * k3;
    f.centripetal = inertia * k3 * dk3 * rate * rate;           /* 1/2 M'(S) Sdot^2 */
    f.f_cyl = p[P_A1] * p1 - p[P_A2] * p2;
    double rel = k3 - k1;
    f.f_fric = (p[P_R_S] * rate + p[P_F_COULOMB] * tanh(rate / p[P_V_COULOMB])
                + p[P_R_B] * rel * rel * rate);
    double torque = -p[P_SE_G] + p[P_M_PAYLOAD] * GRAVITY_M_PER_S2 * p[P_L_CD] * cos_a3;
    f.f_load = k3 * torque - p[P_F_EXT];
    f.f_stop = end_stop_force(stroke, rate, p);
    return f;
}

double plant_stroke_acceleration(double stroke, double rate, double p1, double p2, const double *p)
{
    Forces f = generalised_forces(stroke, rate, p1, p2, p);
    return (f.f_cyl - f.f_fric + f.f_load + f.f_stop - f.centripetal) / f.mass;
}

/* ---- model.py --------------------------------------------------------------------- */

static void rhs_opening(const double *y, double target, const double *p, double *dy)
{
    double stroke = y[0];
    double rate = y[1];
    double p1 = y[2];
    double p2 = y[3];
    double model = p[P_SPOOL_MODEL];
    double xs;
    if (model == 0.0) {
        xs = target;
        dy[4] = 0.0;
        dy[5] = 0.0;
    } else if (model == 1.0) {
        xs = y[4];
        dy[4] = (target - xs) / p[P_T_SPOOL];
        dy[5] = 0.0;
    } else {
        xs = y[4];
        double w = p[P_W_SPOOL];
        dy[4] = y[5];
        dy[5] = w * w * (target - xs) - 2.0 * p[P_Z_SPOOL] * w * y[5];
    }
    double q1, q2, dp1, dp2;
    valve_flows(xs, p1, p2, p, &q1, &q2);
    chamber_rates(stroke, rate, p1, p2, q1, q2, p, &dp1, &dp2);
    dy[0] = rate;
    dy[1] = plant_stroke_acceleration(stroke, rate, p1, p2, p);
    dy[2] = dp1;
    dy[3] = dp2;
}

void plant_rhs(const double *y, double u, const double *p, double *dy)
{
    rhs_opening(y, plant_spool_target(u, p), p, dy);
}

/* ---- operating.py: the holding steady state --------------------------------------- */

#define V_SCALE 0.1      /* m/s */
#define P_SCALE 1.0e6    /* Pa */
#define Q_SCALE 1.0e-4   /* m^3/s */
#define F_SCALE 1.0e3    /* N */

static void steady_residuals(const double *z, double stroke, double xs, const double *p, double *r)
{
    double rate = z[0] * V_SCALE;
    double p1 = z[1] * P_SCALE;
    double p2 = z[2] * P_SCALE;
    double q1, q2;
    valve_flows(xs, p1, p2, p, &q1, &q2);
    double q_leak = (p1 - p2) / p[P_R_L];
    Forces f = generalised_forces(stroke, rate, p1, p2, p);
    r[0] = (q1 - q_leak - p[P_A1] * rate) / Q_SCALE;
    r[1] = (q2 + q_leak + p[P_A2] * rate) / Q_SCALE;
    r[2] = (f.f_cyl - f.f_fric + f.f_load + f.f_stop - f.centripetal) / F_SCALE;
}

static int solve3(double a[3][3], double *b)
{
    for (int c = 0; c < 3; c++) {
        int piv = c;
        for (int r = c + 1; r < 3; r++)
            if (fabs(a[r][c]) > fabs(a[piv][c]))
                piv = r;
        if (a[piv][c] == 0.0)
            return 1;
        for (int k = 0; k < 3; k++) {
            double t = a[c][k]; a[c][k] = a[piv][k]; a[piv][k] = t;
        }
        double t = b[c]; b[c] = b[piv]; b[piv] = t;
        for (int r = c + 1; r < 3; r++) {
            double f = a[r][c] / a[c][c];
            for (int k = c; k < 3; k++)
                a[r][k] -= f * a[c][k];
            b[r] -= f * b[c];
        }
    }
    for (int c = 2; c >= 0; c--) {
        for (int k = c + 1; k < 3; k++)
            b[c] -= a[c][k] * b[k];
        b[c] /= a[c][c];
    }
    return 0;
}

static double norm_inf3(const double *r)
{
    return py_max(py_max(fabs(r[0]), fabs(r[1])), fabs(r[2]));
}

int plant_steady_state(const double *p, double stroke, double *y, char *why, size_t why_size)
{
    if (!(p[P_S_MIN] <= stroke && stroke <= p[P_S_MAX])) {
        snprintf(why, why_size, "initial_stroke_m: expected a value in [%.10g, %.10g] m, got %.10g",
                 p[P_S_MIN], p[P_S_MAX], stroke);
        return 1;
    }
    double xs = plant_spool_target(0.0, p);
    /* operating._guess at a centred valve: at rest, p2 at half supply, p1 holds the load. */
    double f_load = generalised_forces(stroke, 0.0, 0.0, 0.0, p).f_load;
    double p2_guess = 0.5 * p[P_P_SUPPLY];
    double z[3] = {0.0, ((p[P_A2] * p2_guess - f_load) / p[P_A1]) / P_SCALE, p2_guess / P_SCALE};
    double r[3];
    steady_residuals(z, stroke, xs, p, r);
    double best = norm_inf3(r);
    /* Damped Newton with a forward-difference Jacobian on the scaled unknowns, down to
     * rounding (operating.py solves the same residuals with MINPACK's hybrid method). */
    for (int it = 0; it < 100 && best > 0.0; it++) {
        double jac[3][3], step[3];
        for (int c = 0; c < 3; c++) {
            double zc = z[c];
            double d = 1e-7 * py_max(fabs(zc), 1.0);
            double rd[3];
            z[c] = zc + d;
            steady_residuals(z, stroke, xs, p, rd);
            z[c] = zc;
            for (int k = 0; k < 3; k++)
                jac[k][c] = (rd[k] - r[k]) / d;
        }
        for (int k = 0; k < 3; k++)
            step[k] = -r[k];
        if (solve3(jac, step))
            break;
        double lam = 1.0, trial[3], rt[3], nt = INFINITY;
        for (int ls = 0; ls < 30; ls++, lam *= 0.5) {
            for (int k = 0; k < 3; k++)
                trial[k] = z[k] + lam * step[k];
            steady_residuals(trial, stroke, xs, p, rt);
            nt = norm_inf3(rt);
            if (nt < best)
                break;
        }
        if (!(nt < best))
            break;             /* no further decrease: converged to rounding */
        for (int k = 0; k < 3; k++) {
            z[k] = trial[k];
            r[k] = rt[k];
        }
        best = nt;
    }
    if (!(best <= 1e-9)) {
        snprintf(why, why_size, "no steady state at stroke %.17g m and command 0 V "
                 "(residual %.3g)", stroke, best);
        return 2;
    }
    double rate = z[0] * V_SCALE, p1 = z[1] * P_SCALE, p2 = z[2] * P_SCALE;
    double p_abs_min = py_min(p1, p2) + p[P_P_ATM];
    if (p_abs_min < 0.0) {
        snprintf(why, why_size, "no physical steady state at stroke %.17g m and command 0 V: the "
                 "load needs a chamber below zero absolute pressure (%.3g Pa)", stroke, p_abs_min);
        return 3;
    }
    y[0] = stroke;
    y[1] = rate;
    y[2] = p1;
    y[3] = p2;
    y[4] = xs;
    y[5] = 0.0;
    return 0;
}

/* Bogacki-Shampine 3(2) with first-same-as-last reuse and the step-size control of
 * tlw.plant.integrate._integrate_one (Hairer, Norsett & Wanner, Solving ODEs I, sec. II.4),
 * driven one sample at a time.
 *
 * tlw simulate integrates a run of equal commands as one: steps cross the samples inside the
 * run, which are read off each step's cubic Hermite interpolant, and the step that reaches the
 * run's end is cut short to end exactly there. A co-simulation step does not know the next
 * command, so the run is emulated causally: an attempted step whose outcome cannot depend on
 * where the run ends (it ends before the current sample) is committed; the first one that
 * could is held back, and the sample is read from it as if the run went on. When the next
 * command differs, the held-back step is redone as tlw simulate does at a run's end. The
 * committed trajectory is then the one tlw simulate computes; a sample where the command
 * changes is reported from the run's continuation (within the step's local error of the
 * value tlw simulate records there). */
#include <math.h>
#include <string.h>

#include "plant_model.h"

#define N_STAGES 4
#define EXPONENT (1.0 / 3.0)    /* 1 / (low order + 1) */

static const double A[N_STAGES][N_STAGES] = {
    {0.0, 0.0, 0.0, 0.0},
    {1.0 / 2.0, 0.0, 0.0, 0.0},
    {0.0, 3.0 / 4.0, 0.0, 0.0},
    {2.0 / 9.0, 1.0 / 3.0, 4.0 / 9.0, 0.0},
};
/* b - b_low */
static const double E[N_STAGES] = {
    2.0 / 9.0 - 7.0 / 24.0, 1.0 / 3.0 - 1.0 / 4.0, 4.0 / 9.0 - 1.0 / 3.0, 0.0 - 1.0 / 8.0,
};
/* STATE_SCALE of integrate.py: the absolute tolerance of each state is rtol times its scale. */
static const double SCALE[N_STATES] = {1.0, 1.0, 1.0e7, 1.0e7, 1.0, 100.0};

static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

/* One attempted step of size hs from (y, k[0]); fills k[1..3] and y_new, returns the error
 * norm (<= 1 accepts). */
static double attempt(const PlantRun *run, const double *y, double k[N_STAGES][N_STATES],
                      double hs, double *y_new)
{
    double tmp[N_STATES];
    for (int st = 1; st < N_STAGES; st++) {
        for (int c = 0; c < N_STATES; c++) {
            double acc = y[c];
            for (int q = 0; q < st; q++)
                acc += hs * A[st][q] * k[q][c];
            tmp[c] = acc;
        }
        plant_rhs(tmp, run->u, run->p, k[st]);
    }
    double err = 0.0;
    for (int c = 0; c < N_STATES; c++) {
        double ec = 0.0;
        for (int q = 0; q < N_STAGES; q++)
            ec += E[q] * k[q][c];
        double sc = run->rtol * (SCALE[c] + py_max(fabs(y[c]), fabs(tmp[c])));
        double r = hs * ec / sc;
        err += r * r;
    }
    memcpy(y_new, tmp, sizeof tmp);
    return sqrt(err / N_STATES);
}

static double eps(const PlantRun *run) { return 1e-12 * run->dt; }

/* The step-size update after an accepted step (last: the step was cut short at a run's end). */
static void grow(PlantRun *run, double err, double hs, int last)
{
    double factor = err == 0.0 ? 5.0 : py_min(5.0, 0.9 * pow(err, -EXPONENT));
    if (!last || factor < 1.0 || hs * factor > run->h)
        run->h = hs * factor;
}

/* After a rejected step; returns 1 when the step size underflows. */
static int shrink(PlantRun *run, double err, double hs)
{
    run->h = hs * py_max(0.2, 0.9 * pow(err, -EXPONENT));
    return run->h < run->dt * 1e-9;
}

static void accept(PlantRun *run, double k[N_STAGES][N_STATES], const double *y_new, double t_new)
{
    run->t = t_new;
    memcpy(run->y, y_new, sizeof run->y);
    memcpy(run->k0, k[N_STAGES - 1], sizeof run->k0);
    run->accepted++;
}

/* Commit the attempts that end before t_sure (less the sample tolerance): the run lasts at
 * least to t_sure, so none of them is cut short whatever the run's end. */
static int commit_until(PlantRun *run, double t_sure)
{
    double k[N_STAGES][N_STATES], y_new[N_STATES];
    while (run->t + run->h < t_sure - eps(run)) {
        double hs = run->h;
        memcpy(k[0], run->k0, sizeof run->k0);
        double err = attempt(run, run->y, k, hs, y_new);
        if (err <= 1.0) {
            accept(run, k, y_new, run->t + hs);
            grow(run, err, hs, 0);
        } else {
            run->rejected++;
            if (shrink(run, err, hs))
                return 1;
        }
    }
    return 0;
}

/* The state at t_sample if the run goes on, from a copy of the run (nothing is committed). */
static int peek(const PlantRun *run_in, double t_sample, double *y_out)
{
    PlantRun run = *run_in;
    double k[N_STAGES][N_STATES], y_new[N_STATES];
    for (;;) {
        double hs = run.h;
        memcpy(k[0], run.k0, sizeof run.k0);
        double err = attempt(&run, run.y, k, hs, y_new);
        if (err > 1.0) {
            if (shrink(&run, err, hs))
                return 1;
            continue;
        }
        double t_new = run.t + hs;
        if (t_sample < t_new - eps(&run)) {      /* inside the step: the Hermite interpolant */
            double th = (t_sample - run.t) / hs;
            double h00 = (1.0 + 2.0 * th) * ((1.0 - th) * (1.0 - th));
            double h10 = th * ((1.0 - th) * (1.0 - th));
            double h01 = th * th * (3.0 - 2.0 * th);
            double h11 = th * th * (th - 1.0);
            for (int c = 0; c < N_STATES; c++)
                y_out[c] = (h00 * run.y[c] + h01 * y_new[c]
                            + hs * (h10 * k[0][c] + h11 * k[N_STAGES - 1][c]));
            return 0;
        }
        if (fabs(t_sample - t_new) <= eps(&run)) {
            memcpy(y_out, y_new, sizeof run.y);
            return 0;
        }
        accept(&run, k, y_new, t_new);
        grow(&run, err, hs, 0);
    }
}

/* End the run at t_end, as _integrate_one's inner loop does with the run's end known. */
static int finish(PlantRun *run, double t_end)
{
    double k[N_STAGES][N_STATES], y_new[N_STATES];
    while (run->t < t_end) {
        int last = run->t + run->h >= t_end - eps(run);
        double hs = last ? t_end - run->t : run->h;
        memcpy(k[0], run->k0, sizeof run->k0);
        double err = attempt(run, run->y, k, hs, y_new);
        if (err <= 1.0) {
            accept(run, k, y_new, last ? t_end : run->t + hs);
            grow(run, err, hs, last);
        } else {
            run->rejected++;
            if (shrink(run, err, hs))
                return 1;
        }
    }
    return 0;
}

static void begin(PlantRun *run, double u, const double *p)
{
    run->u = u;
    memcpy(run->p, p, sizeof run->p);
    run->t = 0.0;
    run->samples = 0;
    plant_rhs(run->y, run->u, run->p, run->k0);
}

void plant_run_start(PlantRun *run, const double *y0, double dt, double u, const double *p,
                     double rtol)
{
    memset(run, 0, sizeof *run);
    memcpy(run->y, y0, sizeof run->y);
    run->dt = dt;
    run->h = dt;
    run->rtol = rtol;
    begin(run, u, p);
    run->started = 1;
}

int plant_run_sample(PlantRun *run, double dt, double u, const double *p, double *y_out)
{
    /* A sample interval that is not the run's (beyond rounding of the host's clock) starts a
     * new grid; equal commands (and parameters) continue the run. */
    int same_grid = fabs(dt - run->dt) <= 1e-9 * run->dt;
    int same_input = u == run->u && memcmp(p, run->p, sizeof run->p) == 0;
    if (!same_grid || !same_input) {
        if (run->samples > 0 && finish(run, (double)run->samples * run->dt))
            return 1;
        if (!same_grid)
            run->dt = dt;
        begin(run, u, p);
    }
    double t_sample = (double)(run->samples + 1) * run->dt;
    if (commit_until(run, t_sample) || peek(run, t_sample, y_out))
        return 1;
    run->samples++;
    return 0;
}

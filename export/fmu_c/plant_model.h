/* The workbench's nonlinear plant in C: right-hand side, operating point, integrator.
 *
 * A line-by-line translation of tlw.plant (hydraulics.py, mechanics.py, model.py,
 * operating.py, integrate.py): the same expressions in the same order, so that the FMU
 * reproduces `tlw simulate`. Parameter slots P_* and N_PARAMS come from plant_layout.h,
 * which the exporter generates from tlw.plant.layout.
 */
#ifndef TLW_PLANT_MODEL_H
#define TLW_PLANT_MODEL_H

#include <stddef.h>

#include "plant_layout.h"

#define N_STATES 6   /* stroke [m], rate [m/s], p1, p2 [Pa gauge], spool opening, its rate [1/s] */

double plant_spool_target(double u, const double *p);
void plant_rhs(const double *y, double u, const double *p, double *dy);
double plant_stroke_acceleration(double stroke, double rate, double p1, double p2, const double *p);

/* Holding steady state (valve command 0 V) at `stroke`; 0 on success, else a nonzero code
 * with a one-line reason in `why`. */
int plant_steady_state(const double *p, double stroke, double *y, char *why, size_t why_size);

/* bs23 integration over a sampled, held command, emulating tlw.plant.integrate's run of equal
 * commands: a run steps across its samples; a change of the command ends the run exactly at
 * the sample where it changes. */
typedef struct {
    double y[N_STATES];      /* committed state at the run-local time t */
    double k0[N_STATES];     /* its derivative under the run's command (first same as last) */
    double t;                /* run-local time of y [s] */
    double h;                /* next step size [s] */
    double dt;               /* sample interval [s] */
    long samples;            /* sample instants of the run passed so far */
    double u;                /* the run's command [V] */
    double p[N_PARAMS];      /* the run's parameter vector (with its external force) */
    double rtol;
    long accepted, rejected;
    int started;
} PlantRun;

/* Start the integration at state y0 with the first sample interval dt. */
void plant_run_start(PlantRun *run, const double *y0, double dt, double u, const double *p,
                     double rtol);
/* Advance one sample interval with the command u and parameters p held over it (a new run if
 * they differ from the run's, or if dt is not the run's sample interval); the state at the
 * end of the interval goes to y_out. Returns 0, or 1 when the step size underflows. */
int plant_run_sample(PlantRun *run, double dt, double u, const double *p, double *y_out);

#endif

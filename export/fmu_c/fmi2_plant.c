/* FMI 2.0 co-simulation interface of the workbench's nonlinear plant.
 *
 * Value references, start values and the GUID come from plant_config.h, which the exporter
 * (tlw.export.fmu) writes together with modelDescription.xml. Parameters are "fixed": they
 * are set before fmi2ExitInitializationMode, where the initial state is solved for (the
 * holding steady state at initial_stroke_m, valve command 0 V, as tlw simulate starts). The
 * inputs (valve command, external force) are held over each communication step. The
 * integrator runs at the parameter integrator_rtol (tlw simulate's default); a host tolerance
 * given to fmi2SetupExperiment is not used, so that the FMU reproduces tlw simulate.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "plant_config.h"
#include "plant_model.h"

typedef enum { INSTANTIATED, INITIALISING, STEPPING, TERMINATED, FAILED } Phase;

/* Everything an FMU state holds (fmi2GetFMUstate copies it). */
typedef struct {
    double par[N_PARAMS];   /* parameter vector; the input F_ext sits in its slot P_F_EXT */
    double u;               /* valve command [V] */
    double initial_stroke;  /* [m] */
    double rtol;
    double y[N_STATES];     /* state at the current communication point */
    int y_valid;
    double time;
    PlantRun run;
    Phase phase;
} PlantData;

typedef struct {
    PlantData d;
    fmi2CallbackFunctions cb;
    char *name;
    int logging;
} Instance;

static void say(Instance *in, fmi2Status status, const char *category, const char *fmt, ...)
{
    char msg[512];
    va_list ap;
    if (!in->cb.logger || (status == fmi2OK && !in->logging))
        return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    in->cb.logger(in->cb.componentEnvironment, in->name, status, category, "%s", msg);
}

static fmi2Status fail(Instance *in, const char *fmt, ...)
{
    char msg[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (in->cb.logger)
        in->cb.logger(in->cb.componentEnvironment, in->name, fmi2Error, "logStatusError", "%s", msg);
    return fmi2Error;
}

static void defaults(PlantData *d)
{
    memset(d, 0, sizeof *d);
    memcpy(d->par, PARAM_START, sizeof d->par);
    d->u = U_START;
    d->initial_stroke = INITIAL_STROKE_START;
    d->rtol = RTOL_START;
    d->phase = INSTANTIATED;
}

static fmi2Status ensure_state(Instance *in)
{
    char why[300];
    if (in->d.y_valid)
        return fmi2OK;
    if (!(in->d.rtol >= 1e-13 && in->d.rtol <= 1e-2))
        return fail(in, "integrator_rtol: expected a value in [1e-13, 1e-2], got %.17g", in->d.rtol);
    if (plant_steady_state(in->d.par, in->d.initial_stroke, in->d.y, why, sizeof why))
        return fail(in, "%s", why);
    in->d.y_valid = 1;
    return fmi2OK;
}

/* ---- outputs ---------------------------------------------------------------------- */

static double output(const PlantData *d, fmi2ValueReference vr)
{
    const double *p = d->par, *y = d->y;
    double hydraulic = p[P_A1] * y[2] - p[P_A2] * y[3];
    switch (vr) {
    case VR_STROKE: return y[0];
    case VR_STROKE_RATE: return y[1];
    case VR_P1: return y[2];
    case VR_P2: return y[3];
    case VR_F_CYL: return hydraulic;
    default: {  /* VR_F_ROD: hydraulic force less the piston's friction and inertia */
        double rate = y[1];
        double friction = p[P_R_S] * rate + p[P_F_COULOMB] * tanh(rate / p[P_V_COULOMB]);
        double accel = plant_stroke_acceleration(y[0], rate, y[2], y[3], p);
        return hydraulic - friction - p[P_M_PISTON] * accel;
    }
    }
}

/* ---- the FMI functions ------------------------------------------------------------ */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    ((Instance *)c)->logging = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory)
        return NULL;
    const char *name = instanceName ? instanceName : "tlw_plant";
    if (fmuType != fmi2CoSimulation || !fmuGUID || strcmp(fmuGUID, TLW_GUID) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                              fmuType != fmi2CoSimulation
                                  ? "only co-simulation is supported"
                                  : "GUID %s does not match this binary's %s",
                              fmuGUID ? fmuGUID : "(null)", TLW_GUID);
        return NULL;
    }
    Instance *in = functions->allocateMemory(1, sizeof *in);
    if (!in)
        return NULL;
    in->name = functions->allocateMemory(strlen(name) + 1, 1);
    if (!in->name) {
        functions->freeMemory(in);
        return NULL;
    }
    strcpy(in->name, name);
    in->cb = *functions;
    in->logging = loggingOn;
    defaults(&in->d);
    return in;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *in = c;
    if (!in)
        return;
    fmi2CallbackFreeMemory release = in->cb.freeMemory;
    release(in->name);
    release(in);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *in = c;
    (void)stopTimeDefined;
    (void)stopTime;
    if (in->d.phase != INSTANTIATED)
        return fail(in, "fmi2SetupExperiment: only after fmi2Instantiate");
    if (toleranceDefined)
        say(in, fmi2OK, "logAll", "host tolerance %g not used: integrator_rtol = %g", tolerance,
            in->d.rtol);
    in->d.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *in = c;
    if (in->d.phase != INSTANTIATED)
        return fail(in, "fmi2EnterInitializationMode: only after fmi2Instantiate");
    in->d.phase = INITIALISING;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *in = c;
    if (in->d.phase != INITIALISING)
        return fail(in, "fmi2ExitInitializationMode: not in initialisation mode");
    if (ensure_state(in) != fmi2OK) {
        in->d.phase = FAILED;
        return fmi2Error;
    }
    in->d.phase = STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ((Instance *)c)->d.phase = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    defaults(&((Instance *)c)->d);
    return fmi2OK;
}

static int is_param_slot(fmi2ValueReference vr) { return vr < N_PARAMS && vr != P_F_EXT; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *in = c;
    for (size_t i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        if (r < N_PARAMS && !SLOT_IS_ENUM[r])
            value[i] = in->d.par[r];
        else if (r == VR_U)
            value[i] = in->d.u;
        else if (r == VR_INITIAL_STROKE)
            value[i] = in->d.initial_stroke;
        else if (r == VR_RTOL)
            value[i] = in->d.rtol;
        else if (r >= VR_STROKE && r <= VR_F_ROD) {
            if (ensure_state(in) != fmi2OK)
                return fmi2Error;
            value[i] = output(&in->d, r);
        } else
            return fail(in, "fmi2GetReal: no Real variable has value reference %u", r);
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    Instance *in = c;
    int before_stepping = in->d.phase == INSTANTIATED || in->d.phase == INITIALISING;
    if (in->d.phase == TERMINATED || in->d.phase == FAILED)
        return fail(in, "fmi2SetReal: the instance is terminated or failed");
    for (size_t i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        int fixed = (r < N_PARAMS && is_param_slot(r) && !SLOT_IS_ENUM[r]) || r == VR_INITIAL_STROKE
                    || r == VR_RTOL;
        if (fixed && !before_stepping)
            return fail(in, "fmi2SetReal: value reference %u is a fixed parameter: set it before "
                        "fmi2ExitInitializationMode", r);
        if (r < N_PARAMS && !SLOT_IS_ENUM[r])
            in->d.par[r] = value[i];          /* a parameter, or the input F_ext */
        else if (r == VR_U)
            in->d.u = value[i];
        else if (r == VR_INITIAL_STROKE)
            in->d.initial_stroke = value[i];
        else if (r == VR_RTOL)
            in->d.rtol = value[i];
        else
            return fail(in, "fmi2SetReal: value reference %u is not a settable Real", r);
        if (before_stepping)
            in->d.y_valid = 0;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    Instance *in = c;
    for (size_t i = 0; i < nvr; i++) {
        if (!(vr[i] < N_PARAMS && SLOT_IS_ENUM[vr[i]]))
            return fail(in, "fmi2GetInteger: no Integer variable has value reference %u", vr[i]);
        value[i] = (fmi2Integer)in->d.par[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    Instance *in = c;
    if (!(in->d.phase == INSTANTIATED || in->d.phase == INITIALISING) && nvr > 0)
        return fail(in, "fmi2SetInteger: the model choices are fixed after initialisation");
    for (size_t i = 0; i < nvr; i++) {
        if (!(vr[i] < N_PARAMS && SLOT_IS_ENUM[vr[i]]))
            return fail(in, "fmi2SetInteger: no Integer variable has value reference %u", vr[i]);
        if (value[i] < 0 || value[i] > SLOT_ENUM_MAX[vr[i]])
            return fail(in, "fmi2SetInteger: value reference %u: expected 0..%d, got %d", vr[i],
                        SLOT_ENUM_MAX[vr[i]], value[i]);
        in->d.par[vr[i]] = (double)value[i];
        in->d.y_valid = 0;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    (void)vr; (void)value;
    return nvr ? fail(c, "fmi2GetBoolean: the plant has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    (void)vr; (void)value;
    return nvr ? fail(c, "fmi2SetBoolean: the plant has no Boolean variables") : fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    (void)vr; (void)value;
    return nvr ? fail(c, "fmi2GetString: the plant has no String variables") : fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    (void)vr; (void)value;
    return nvr ? fail(c, "fmi2SetString: the plant has no String variables") : fmi2OK;
}

/* ---- FMU state -------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    Instance *in = c;
    if (!*state) {
        *state = in->cb.allocateMemory(1, sizeof(PlantData));
        if (!*state)
            return fail(in, "fmi2GetFMUstate: out of memory");
    }
    memcpy(*state, &in->d, sizeof(PlantData));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    if (!state)
        return fail(c, "fmi2SetFMUstate: no state given");
    memcpy(&((Instance *)c)->d, state, sizeof(PlantData));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    if (state && *state) {
        ((Instance *)c)->cb.freeMemory(*state);
        *state = NULL;
    }
    return fmi2OK;
}

#define SERIAL_MAGIC "tlw-plant-state-1"

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    (void)c;
    (void)state;
    *size = sizeof SERIAL_MAGIC + sizeof(PlantData);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size)
{
    if (size < sizeof SERIAL_MAGIC + sizeof(PlantData))
        return fail(c, "fmi2SerializeFMUstate: buffer of %zu bytes is too small", size);
    memcpy(bytes, SERIAL_MAGIC, sizeof SERIAL_MAGIC);
    memcpy(bytes + sizeof SERIAL_MAGIC, state, sizeof(PlantData));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state)
{
    Instance *in = c;
    if (size != sizeof SERIAL_MAGIC + sizeof(PlantData) || memcmp(bytes, SERIAL_MAGIC, sizeof SERIAL_MAGIC))
        return fail(in, "fmi2DeSerializeFMUstate: not a state of this FMU's binary");
    if (!*state) {
        *state = in->cb.allocateMemory(1, sizeof(PlantData));
        if (!*state)
            return fail(in, "fmi2DeSerializeFMUstate: out of memory");
    }
    memcpy(*state, bytes + sizeof SERIAL_MAGIC, sizeof(PlantData));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return fail(c, "fmi2GetDirectionalDerivative: not provided");
}

/* ---- co-simulation ---------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(c, "fmi2SetRealInputDerivatives: inputs are held over each step, not interpolated");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return fail(c, "fmi2GetRealOutputDerivatives: not provided");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *in = c;
    PlantData *d = &in->d;
    double y_next[N_STATES];
    (void)noSetFMUStatePriorToCurrentPoint;
    if (d->phase != STEPPING)
        return fail(in, "fmi2DoStep: not in step mode (call fmi2ExitInitializationMode first)");
    if (!(communicationStepSize > 0.0))
        return fail(in, "fmi2DoStep: communication step size must be positive, got %.17g",
                    communicationStepSize);
    if (!d->run.started)
        plant_run_start(&d->run, d->y, communicationStepSize, d->u, d->par, d->rtol);
    if (plant_run_sample(&d->run, communicationStepSize, d->u, d->par, y_next)) {
        d->phase = FAILED;
        return fail(in, "fmi2DoStep: integration failed at t = %.17g s: step size underflow "
                    "(integrator_rtol %g)", currentCommunicationPoint, d->rtol);
    }
    memcpy(d->y, y_next, sizeof d->y);
    d->time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return fail(c, "fmi2CancelStep: fmi2DoStep always completes before it returns");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    (void)value;
    return fail(c, "fmi2GetStatus: fmi2DoStep is synchronous");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (s != fmi2LastSuccessfulTime)
        return fail(c, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is provided");
    *value = ((Instance *)c)->d.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    (void)value;
    return fail(c, "fmi2GetIntegerStatus: not provided");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (s != fmi2Terminated)
        return fail(c, "fmi2GetBooleanStatus: only fmi2Terminated is provided");
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    (void)value;
    return fail(c, "fmi2GetStringStatus: not provided");
}

/* Event-mode functions of model exchange are not part of a co-simulation FMU. */

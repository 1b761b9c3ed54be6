/* A position servo for FMI 2.0 model exchange: the model of the co-simulation servo of
 * tests/test_fmu_plant.py, with the derivatives offered instead of a solver.
 *
 *   spool fraction  y' = (g cmd/100 - y)/Tv     (cmd in % of full command, g the gate)
 *   rod speed       v' = (vmax (p_supply/100) y - v)/T   [mm/s]  (vmax [mm/s] at 100 bar)
 *   position        x' = v                      [mm]
 *   pressures       p1 = p_supply (1 + y)/2, p2 = p_supply (1 - y)/2   [bar]
 *
 * Two events, off unless their times/positions are set at compile time:
 *   a time event at t_off [s] (-DT_OFF_S=...) closes the gate (g = 0: the command no longer
 *   reaches the spool), and a state event where x crosses x_mark [mm] (-DX_MARK_MM=...)
 *   records its time in t_cross [s] and counts it in n_cross.
 */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#ifndef T_OFF_S
#define T_OFF_S 1e30
#endif
#ifndef X_MARK_MM
#define X_MARK_MM 1e30
#endif

enum { VR_CMD, VR_X, VR_V, VR_VMAX, VR_T, VR_TV, VR_X0, VR_PS, VR_P1, VR_P2, VR_TOFF, VR_XMARK,
       VR_TCROSS, VR_Y, VR_DY, VR_DV, VR_DX, VR_NCROSS, N_VR };
static const double START[N_VR] = {0.0, 0.0, 0.0, 200.0, 0.05, 0.01, 2000.0, 100.0, 0.0, 0.0,
                                   T_OFF_S, X_MARK_MM, -1.0};
typedef struct { double r[N_VR]; double time, gate, side; } Servo;
#define UNUSED(x) (void)(x)

static void derive(Servo *s) {
    double *r = s->r;
    r[VR_DY] = (s->gate * r[VR_CMD] / 100.0 - r[VR_Y]) / r[VR_TV];
    r[VR_DV] = (r[VR_VMAX] * r[VR_PS] / 100.0 * r[VR_Y] - r[VR_V]) / r[VR_T];
    r[VR_DX] = r[VR_V];
    r[VR_P1] = 0.5 * r[VR_PS] * (1.0 + r[VR_Y]);
    r[VR_P2] = 0.5 * r[VR_PS] * (1.0 - r[VR_Y]); }
static double indicator(const Servo *s) { return s->r[VR_X] - s->r[VR_XMARK]; }

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean l, size_t n, const fmi2String k[]) {
    UNUSED(c); UNUSED(l); UNUSED(n); UNUSED(k); return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions* f, fmi2Boolean vis, fmi2Boolean log) {
    UNUSED(name); UNUSED(res); UNUSED(f); UNUSED(vis); UNUSED(log);
    if (type != fmi2ModelExchange || strcmp(guid, "{servo-me-0001}") != 0) return NULL;
    Servo *s = calloc(1, sizeof *s); memcpy(s->r, START, sizeof START); s->gate = 1.0;
    return s; }
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real d,
                               fmi2Boolean e, fmi2Real f) {
    UNUSED(a); UNUSED(b); UNUSED(e); UNUSED(f); ((Servo*)c)->time = d; return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { UNUSED(c); return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Servo *s = c; s->r[VR_X] = s->r[VR_X0]; s->r[VR_V] = 0.0; s->r[VR_Y] = 0.0;
    s->gate = s->time >= s->r[VR_TOFF] ? 0.0 : 1.0; s->side = indicator(s) >= 0 ? 1.0 : -1.0;
    derive(s); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { UNUSED(c); return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) {
    Servo *s = c; memcpy(s->r, START, sizeof START); s->time = 0.0; s->gate = 1.0;
    return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Servo *s = c; derive(s);
    for (size_t i = 0; i < n; i++) { if (vr[i] >= N_VR) return fmi2Error; v[i] = s->r[vr[i]]; }
    return fmi2OK; }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Servo *s = c; for (size_t i = 0; i < n; i++) {
    if (vr[i] > VR_XMARK || vr[i] == VR_X || vr[i] == VR_V || vr[i] == VR_P1 || vr[i] == VR_P2)
        return fmi2Error;
    s->r[vr[i]] = v[i]; } return fmi2OK; }

/* model exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) { UNUSED(c); return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo* e) {
    Servo *s = c; double side = indicator(s) >= 0 ? 1.0 : -1.0;
    if (side != s->side) { s->r[VR_TCROSS] = s->time; s->r[VR_NCROSS] += 1.0; s->side = side; }
    if (s->time >= s->r[VR_TOFF]) s->gate = 0.0;
    e->newDiscreteStatesNeeded = fmi2False; e->terminateSimulation = fmi2False;
    e->nominalsOfContinuousStatesChanged = fmi2False;
    e->valuesOfContinuousStatesChanged = fmi2False;
    e->nextEventTimeDefined = s->time < s->r[VR_TOFF] && s->r[VR_TOFF] < 1e29;
    e->nextEventTime = s->r[VR_TOFF]; return fmi2OK; }
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { UNUSED(c); return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean nos, fmi2Boolean* event,
                                       fmi2Boolean* term) {
    UNUSED(c); UNUSED(nos); *event = fmi2False; *term = fmi2False; return fmi2OK; }
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Servo*)c)->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    Servo *s = c; if (n != 3) return fmi2Error;
    s->r[VR_Y] = x[0]; s->r[VR_V] = x[1]; s->r[VR_X] = x[2]; return fmi2OK; }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    Servo *s = c; if (n != 3) return fmi2Error;
    x[0] = s->r[VR_Y]; x[1] = s->r[VR_V]; x[2] = s->r[VR_X]; return fmi2OK; }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    Servo *s = c; if (n != 3) return fmi2Error; derive(s);
    dx[0] = s->r[VR_DY]; dx[1] = s->r[VR_DV]; dx[2] = s->r[VR_DX]; return fmi2OK; }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) {
    if (n != 1) return fmi2Error; z[0] = indicator(c); return fmi2OK; }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    UNUSED(c); for (size_t i = 0; i < n; i++) x[i] = 1.0; return fmi2OK; }

#define STUB(sig) sig { return fmi2Error; }
STUB(fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]))
STUB(fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]))
STUB(fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]))
STUB(fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]))
STUB(fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]))
STUB(fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]))
STUB(fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* s))
STUB(fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s))
STUB(fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* s))
STUB(fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t* n))
STUB(fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n))
STUB(fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate* s))
STUB(fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference a[], size_t na,
     const fmi2ValueReference b[], size_t nb, const fmi2Real dv[], fmi2Real df[]))

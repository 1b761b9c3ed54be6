"""The closed loop on a user's FMU (tlw.plant.fmu_plant): the workbench's own plant FMU agrees
with the built-in plant, an independent linear servo FMU agrees with its closed form and with
python-control, and the map's errors name what could not be mapped."""

from __future__ import annotations

import shutil
import subprocess
import zipfile

import control
import numpy as np
import pytest

from tlw.design.base import DesignError
from tlw.design.catalogue import build_controller
from tlw.design.pid import PID
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.plant import load_params
from tlw.plant.errors import TlwError
from tlw.plant.fmu_plant import FmuPlant, FmuPlantError, load_fmu_map

fmpy = pytest.importorskip("fmpy")
pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")


# ------------------------------------------------------------------ the workbench's own FMU
@pytest.fixture(scope="module")
def plant_fmu(tmp_path_factory):
    from tlw.export.fmu import write_plant_fmu
    path = tmp_path_factory.mktemp("fmu") / "plant.fmu"
    return write_plant_fmu(load_params(), path)


@pytest.fixture(scope="module")
def design():
    return design_model_from_plant(load_params())


def test_closed_loop_on_the_plant_fmu_agrees_with_the_built_in_plant(plant_fmu, design):
    params = design.params
    scenario = Scenario(duration_s=1.5, step_m=0.01, step_time_s=0.1, force_step_N=1000.0,
                        force_step_time_s=1.0)        # noise, quantisation and a force step
    controller = build_controller("lqr", design)
    builtin = run_closed_loop(controller, params, scenario, path="python")
    fmu = FmuPlant(plant_fmu)
    assert fmu.describe()["units"] == []            # it declares every unit in SI
    on_fmu = run_closed_loop(controller, params, scenario, plant_fmu=fmu)
    assert on_fmu.settings["plant"] == "fmu" and on_fmu.settings["fmu"]["guid"] == fmu.guid
    assert on_fmu.time_s.size == builtin.time_s.size
    # the FMU's integrator keeps its step size from sample to sample, the built-in stepper
    # starts each sample afresh: the two agree to the tolerance, not bit for bit
    assert np.max(np.abs(on_fmu.stroke_m - builtin.stroke_m)) < 2e-7
    assert np.max(np.abs(on_fmu.pressures_Pa - builtin.pressures_Pa)) < 1e4     # the noise's sigma
    a, b = builtin.step_metrics(), on_fmu.step_metrics()
    assert abs(a.offset_m - b.offset_m) < 1e-7
    dt = builtin.settings["sample_time_s"]
    assert abs(a.rise_time_s - b.rise_time_s) <= dt and abs(a.settling_time_s - b.settling_time_s) <= dt
    assert np.isfinite(a.settling_time_s)
    assert abs(a.iae_m_s - b.iae_m_s) < 1e-8
    # a second run on the same instance (reset, new parameters) agrees as well
    heavy = params.with_load(payload_kg=200.0)
    again = run_closed_loop(controller, heavy, scenario, plant_fmu=fmu)
    ref = run_closed_loop(controller, heavy, scenario, path="python")
    assert np.max(np.abs(again.stroke_m - ref.stroke_m)) < 2e-7
    assert np.max(np.abs(again.stroke_m - on_fmu.stroke_m)) > 1e-6     # the payload arrived


def test_a_study_on_the_plant_fmu_gives_the_built_in_plant_s_table(plant_fmu, tmp_path):
    from tlw.report.study import StudyDefinition, run_study
    definition = StudyDefinition(controllers=("lqr",), grid={}, n_montecarlo=1, seed=3,
                                 ranges={"mass_factor": (0.5, 2.0), "supply_factor": (0.8, 1.0)},
                                 scenario=Scenario(duration_s=0.6, step_m=0.01, step_time_s=0.1))
    a = run_study(definition, n_workers=1, progress=False, keep_worst=False)
    b = run_study(definition, n_workers=2, progress=False, keep_worst=False,
                  plant_fmu=FmuPlant(plant_fmu), workdir=tmp_path / "runs")
    assert list(a.runs["scenario_id"]) == list(b.runs["scenario_id"]) and len(a.runs) == 6
    assert list(a.runs["status"]) == list(b.runs["status"])
    assert a.runs["settling_time_s"].notna().all()
    # the command's energy follows the encoder counts, a few of which flip between the two
    for col, rtol, atol in (("iae_m_s", 1e-4, 0), ("control_energy_V2_s", 3e-3, 0),
                            ("abs_offset_m", 0, 1e-7), ("overshoot_percent", 0, 1e-2),
                            ("settling_time_s", 0, 1e-3)):     # within one sample
        assert np.allclose(a.runs[col], b.runs[col], rtol=rtol, atol=atol), col
    assert b.settings["plant"]["fmu"]["guid"] and "FMU is used" in b.settings["assumptions"][-1]
    assert a.settings["plant"] == "built-in"


# ------------------------------------------------------------------ an independent linear FMU
# A position servo: spool fraction y' = (cmd/100 - y)/Tv (cmd in % of full command), rod speed
# v' = (vmax y - v)/T [mm/s], position x' = v [mm]; RK4 with 100 sub-steps per communication step.
_SERVO_C = r"""
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
enum { VR_CMD, VR_X, VR_V, VR_VMAX, VR_T, VR_TV, VR_X0, N_VR };
typedef struct { double r[N_VR]; double y; int init; } Servo;
static const double START[N_VR] = {0.0, 0.0, 0.0, 200.0, 0.05, 0.01, 2000.0};
#define UNUSED(x) (void)(x)
const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean l, size_t n, const fmi2String k[]) {
    UNUSED(c); UNUSED(l); UNUSED(n); UNUSED(k); return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions* f, fmi2Boolean vis, fmi2Boolean log) {
    UNUSED(name); UNUSED(res); UNUSED(f); UNUSED(vis); UNUSED(log);
    if (type != fmi2CoSimulation || strcmp(guid, "{servo-0001}") != 0) return NULL;
    Servo *s = calloc(1, sizeof *s); memcpy(s->r, START, sizeof START); return s; }
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real d,
                               fmi2Boolean e, fmi2Real f) {
    UNUSED(c); UNUSED(a); UNUSED(b); UNUSED(d); UNUSED(e); UNUSED(f); return fmi2OK; }
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { ((Servo*)c)->init = 1; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Servo *s = c; s->r[VR_X] = s->r[VR_X0]; s->r[VR_V] = 0.0; s->y = 0.0; s->init = 0;
    return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { UNUSED(c); return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) {
    Servo *s = c; memcpy(s->r, START, sizeof START); s->y = 0.0; return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Servo *s = c; for (size_t i = 0; i < n; i++) { if (vr[i] >= N_VR) return fmi2Error;
    v[i] = s->r[vr[i]]; } return fmi2OK; }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Servo *s = c; for (size_t i = 0; i < n; i++) {
    if (vr[i] >= N_VR || vr[i] == VR_X || vr[i] == VR_V) return fmi2Error;
    s->r[vr[i]] = v[i]; } return fmi2OK; }
static void rhs(const Servo *s, const double z[3], double dz[3]) {
    dz[0] = (s->r[VR_CMD] / 100.0 - z[0]) / s->r[VR_TV];
    dz[1] = (s->r[VR_VMAX] * z[0] - z[1]) / s->r[VR_T];
    dz[2] = z[1]; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real dt, fmi2Boolean nos) {
    Servo *s = c; double z[3] = {s->y, s->r[VR_V], s->r[VR_X]}, k[4][3], w[3];
    UNUSED(t); UNUSED(nos);
    const int n = 100; const double h = dt / n;
    for (int j = 0; j < n; j++) {
        rhs(s, z, k[0]); for (int i = 0; i < 3; i++) w[i] = z[i] + 0.5 * h * k[0][i];
        rhs(s, w, k[1]); for (int i = 0; i < 3; i++) w[i] = z[i] + 0.5 * h * k[1][i];
        rhs(s, w, k[2]); for (int i = 0; i < 3; i++) w[i] = z[i] + h * k[2][i];
        rhs(s, w, k[3]);
        for (int i = 0; i < 3; i++) z[i] += h / 6.0 * (k[0][i] + 2 * k[1][i] + 2 * k[2][i] + k[3][i]); }
    s->y = z[0]; s->r[VR_V] = z[1]; s->r[VR_X] = z[2]; return fmi2OK; }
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
STUB(fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
     const fmi2Integer o[], const fmi2Real v[]))
STUB(fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
     const fmi2Integer o[], fmi2Real v[]))
STUB(fmi2Status fmi2CancelStep(fmi2Component c))
STUB(fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* v))
STUB(fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v))
STUB(fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* v))
STUB(fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v))
STUB(fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* v))
"""

_SERVO_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="servo" guid="{servo-0001}"
    variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="servo" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="cmd" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="x_mm" valueReference="1" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="v_mm_per_s" valueReference="2" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="vmax" valueReference="3" causality="parameter" variability="fixed"><Real start="200"/></ScalarVariable>
    <ScalarVariable name="T" valueReference="4" causality="parameter" variability="fixed"><Real start="0.05"/></ScalarVariable>
    <ScalarVariable name="Tv" valueReference="5" causality="parameter" variability="fixed"><Real start="0.01"/></ScalarVariable>
    <ScalarVariable name="x0_mm" valueReference="6" causality="parameter" variability="fixed"><Real start="2000"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"/><Unknown index="3"/></Outputs>
    <InitialUnknowns><Unknown index="2"/><Unknown index="3"/></InitialUnknowns></ModelStructure>
</fmiModelDescription>
"""

# 10 % of full command per volt; vmax [mm/s] follows the supply pressure (200 mm/s at 10 MPa).
_SERVO_MAP = """
[inputs]
command_V = { name = "cmd", scale = 10.0 }
[outputs]
stroke_m = { name = "x_mm", scale = 0.001 }
stroke_rate_m_per_s = { name = "v_mm_per_s", scale = 0.001 }
[parameters]
"supply.supply_pressure_Pa" = { name = "vmax", scale = 2e-5 }
[initial]
stroke = "x0_mm"
"""
GAIN_M_PER_S_PER_V, T_S, TV_S = 200.0 * 10.0 / 100.0 * 1e-3, 0.05, 0.01


@pytest.fixture(scope="module")
def servo(tmp_path_factory):
    from tlw.export.fmu import fmi2_headers_dir
    root = tmp_path_factory.mktemp("servo")
    (root / "servo.c").write_text(_SERVO_C)
    lib = root / "servo.so"
    subprocess.run(["cc", "-O2", "-shared", "-fPIC", f"-I{fmi2_headers_dir()}", "-o", str(lib),
                    str(root / "servo.c")], check=True, capture_output=True)
    fmu = root / "servo.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", _SERVO_XML)
        zf.write(lib, "binaries/linux64/servo.so")
    (root / "servo.toml").write_text(_SERVO_MAP)
    return fmu, root / "servo.toml"


def _closed_form_step(t, u_V):
    """x(t) - x0 [m] of K / (s (T s + 1) (Tv s + 1)) after a command step of u_V at t = 0."""
    return GAIN_M_PER_S_PER_V * u_V * (t - (T_S + TV_S) + (T_S**2 * np.exp(-t / T_S)
                                       - TV_S**2 * np.exp(-t / TV_S)) / (T_S - TV_S))


def _servo_system():
    return control.ss([[-1 / TV_S, 0, 0], [GAIN_M_PER_S_PER_V / T_S, -1 / T_S, 0], [0, 1, 0]],
                      [[1 / TV_S], [0], [0]], [[0, 0, 1]], [[0]])


def test_the_servo_fmu_step_response_is_its_closed_form(servo):
    fmu_file, map_file = servo
    plant = FmuPlant(fmu_file, map_file)
    params = load_params()
    plant.instantiate(params, 1.9)
    assert plant.outputs()[0] == pytest.approx(1.9, abs=1e-12)
    dt, n = 1e-3, 300
    stroke = np.empty(n + 1)
    stroke[0] = plant.outputs()[0]
    for k in range(n):
        assert plant.step(2.0, dt) is None
        stroke[k + 1] = plant.outputs()[0]
    t = np.arange(n + 1) * dt
    assert np.max(np.abs(stroke - 1.9 - _closed_form_step(t, 2.0))) < 1e-10
    rate = GAIN_M_PER_S_PER_V * 2.0 * (1 - (T_S * np.exp(-t[-1] / T_S) - TV_S * np.exp(-t[-1] / TV_S))
                                       / (T_S - TV_S))
    assert plant.outputs()[1] == pytest.approx(rate, abs=1e-12)
    plant.terminate()
    plant.instantiate(params.replace("supply", supply_pressure_Pa=5e6), 1.9)  # half the speed
    plant.step(2.0, dt)
    assert plant.outputs()[0] - 1.9 == pytest.approx(0.5 * _closed_form_step(dt, 2.0), rel=1e-6)
    plant.close()


def test_p_control_of_the_servo_fmu_matches_python_control(servo):
    fmu_file, map_file = servo
    params = load_params()
    dt, kp = 1e-3, 400.0
    scenario = Scenario(duration_s=1.5, step_m=0.05, step_time_s=0.1, noise=False, quantise=False)
    result = run_closed_loop(PID(kp, sample_time_s=dt, command_limit_V=10.0), params, scenario,
                             plant_fmu=FmuPlant(fmu_file, map_file))
    # the same loop on python-control's zero-order-hold model of the servo
    sys_d = control.c2d(_servo_system(), dt, "zoh")
    a, b, c = (np.asarray(m) for m in (sys_d.A, sys_d.B, sys_d.C))
    x, s0 = np.zeros(3), params.geometry.mid_stroke_m
    r = result.reference_m
    stroke, command = np.empty(r.size), np.empty(r.size)
    for k in range(r.size):
        stroke[k] = s0 + float((c @ x)[0])
        command[k] = min(max(kp * (r[k] - stroke[k]), -10.0), 10.0)
        x = a @ x + b[:, 0] * command[k]
    assert np.max(np.abs(result.stroke_m - stroke)) < 1e-9
    assert np.max(np.abs(result.command_V - command)) < 1e-6
    assert result.saturated.any()                   # the 50 mm step saturates at first
    assert abs(result.stroke_m[-1] - r[-1]) < 1e-5  # a type-1 loop: no offset
    assert np.allclose(result.pressures_Pa[0], result.measured[0, 1:])   # holding pressures


# ------------------------------------------------------------------ errors
def test_map_errors_name_the_variable(servo, plant_fmu, tmp_path):
    fmu_file, map_file = servo
    with pytest.raises(FmuPlantError, match="'u'"):            # the default map's names
        FmuPlant(fmu_file)
    bad = tmp_path / "bad.toml"
    bad.write_text(_SERVO_MAP.replace('"v_mm_per_s"', '"speed"'))
    with pytest.raises(FmuPlantError, match="stroke_rate_m_per_s is mapped to 'speed'"):
        FmuPlant(fmu_file, bad)
    bad.write_text(_SERVO_MAP.replace('"supply.supply_pressure_Pa"', '"supply.pressure_Pa"'))
    with pytest.raises(FmuPlantError, match="'supply.pressure_Pa': not a key"):
        FmuPlant(fmu_file, bad)
    bad.write_text(_SERVO_MAP.replace('name = "cmd"', 'name = "x_mm"'))
    with pytest.raises(FmuPlantError, match="command_V is mapped to 'x_mm', whose causality is 'output'"):
        FmuPlant(fmu_file, bad)
    bad.write_text(_SERVO_MAP.replace("stroke_m = ", "position_m = "))
    with pytest.raises(FmuPlantError, match="'position_m'"):
        load_fmu_map(bad)
    servo_plant = FmuPlant(fmu_file, map_file)
    params = load_params()
    with pytest.raises(FmuPlantError, match="cylinder.coulomb_friction_N"):
        servo_plant.check_params(params.replace("cylinder", coulomb_friction_N=500.0), params)
    with pytest.raises(DesignError, match="external_force_N"):
        run_closed_loop(PID(40.0, sample_time_s=1e-3), params,
                        Scenario(duration_s=0.2, force_step_N=100.0), plant_fmu=servo_plant)
    me = tmp_path / "me.fmu"                       # model exchange, but no binary in it
    with zipfile.ZipFile(me, "w") as zf:
        zf.writestr("modelDescription.xml", _SERVO_XML.replace("<CoSimulation", "<ModelExchange"))
    me_plant = FmuPlant(me, map_file)
    assert me_plant.describe()["interface"] == "model exchange"
    with pytest.raises(FmuPlantError, match="cannot load its model exchange binary"):
        me_plant.instantiate(params, 1.9)
    with pytest.raises(FmuPlantError, match="offers model exchange only"):
        FmuPlant(me, map_file, interface="co-simulation")
    assert issubclass(FmuPlantError, TlwError)


def test_the_cli_flags_reach_the_design(plant_fmu, servo, tmp_path, capsys):
    from tlw.cli import main
    code = main(["design", "--controller", "pi", "--fmu-map", str(servo[1]), "--out", str(tmp_path)])
    assert code == 2 and "--fmu-map: expected --plant-fmu" in capsys.readouterr().err
    code = main(["report", "--plant-fmu", str(tmp_path / "none.fmu"), "--out", str(tmp_path)])
    assert code == 2 and "none.fmu" in capsys.readouterr().err

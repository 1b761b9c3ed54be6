"""A model-exchange FMU as the plant (tlw.plant.fmu_plant with tlw.plant.fmu_me), and the units
an FMU declares (tlw.plant.fmu_units): the servo of test_fmu_plant.py for model exchange
(tests/fmu_sources/servo_me.c) agrees with its closed form, with python-control and with its
co-simulation twin; declared in mm and bar it is converted on its own; a unit that does not fit
is refused."""

from __future__ import annotations

import math
import shutil
import subprocess
import zipfile
from pathlib import Path

import control
import numpy as np
import pytest
from scipy.optimize import brentq

from tlw.design.pid import PID
from tlw.design.runner import Scenario, run_closed_loop
from tlw.plant import load_params
from tlw.plant.fmu_me import RK4_SUBSTEPS, cvode_available
from tlw.plant.fmu_plant import FmuPlant, FmuPlantError
from tlw.plant.fmu_units import resolve_unit

from test_fmu_plant import (GAIN_M_PER_S_PER_V, T_S, TV_S, _SERVO_MAP, _closed_form_step,
                            _servo_system, servo)  # noqa: F401  (servo: the co-simulation twin)

fmpy = pytest.importorskip("fmpy")
pytestmark = [pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler"),
              pytest.mark.slow]                  # closed loops, as test_fmu_plant.py

SOURCE = Path(__file__).parent / "fmu_sources" / "servo_me.c"
DT_S, KP_V_PER_M = 1e-3, 400.0
# CVode's local error test allows rtol |x| per step on the stroke state (about 2 m, nominal
# 1 mm): the runs below stay within one such unit over the whole record (measured: 0.1 unit).
STROKE_M = 2.0
# the P-control run of test_fmu_plant.py: a 50 mm step that saturates the command at first
SCENARIO = Scenario(duration_s=1.5, step_m=0.05, step_time_s=0.1, noise=False, quantise=False)

_VARIABLES = [  # name, vr, causality, variability, unit key, extra attributes
    ("cmd", 0, "input", "continuous", None, 'start="0"'),
    ("x_mm", 1, "output", "continuous", "length", ""),
    ("v_mm_per_s", 2, "output", "continuous", "speed", ""),
    ("vmax", 3, "parameter", "fixed", None, 'start="200"'),
    ("T", 4, "parameter", "fixed", None, 'start="0.05"'),
    ("Tv", 5, "parameter", "fixed", None, 'start="0.01"'),
    ("x0_mm", 6, "parameter", "fixed", "length", 'start="2000"'),
    ("p_supply", 7, "parameter", "fixed", "pressure", 'start="100"'),
    ("p1", 8, "output", "continuous", "pressure", ""),
    ("p2", 9, "output", "continuous", "pressure", ""),
    ("t_off", 10, "parameter", "fixed", None, 'start="1e30"'),
    ("x_mark_mm", 11, "parameter", "fixed", "length", 'start="1e30"'),
    ("t_cross", 12, "output", "discrete", None, ""),
    ("y", 13, "local", "continuous", None, ""),
    ("der_y", 14, "local", "continuous", None, 'derivative="14"'),
    ("der_v", 15, "local", "continuous", None, 'derivative="3"'),
    ("der_x", 16, "local", "continuous", None, 'derivative="2"'),
    ("n_cross", 17, "output", "discrete", None, ""),
]


def _xml(units: dict[str, str], discrete_input: bool = False) -> str:
    """The model description, the variables of ``units`` ("length", "speed", "pressure") in
    those units (none declared otherwise); ``discrete_input``: the command is discrete."""
    rows = []
    for name, vr, causality, variability, unit_key, extra in _VARIABLES:
        if discrete_input and name == "cmd":
            variability = "discrete"
        unit = f' unit="{units[unit_key]}"' if unit_key in units else ""
        initial = ' initial="calculated"' if causality in ("output", "local") else ""
        rows.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="{causality}" '
                    f'variability="{variability}"{initial}><Real{unit} {extra}/></ScalarVariable>')
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="servo_me" guid="{{servo-me-0001}}"
    variableNamingConvention="flat" numberOfEventIndicators="1">
  <ModelExchange modelIdentifier="servo_me"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="2"/><Unknown index="3"/><Unknown index="9"/><Unknown index="10"/>
      <Unknown index="13"/><Unknown index="18"/></Outputs>
    <Derivatives><Unknown index="15"/><Unknown index="16"/><Unknown index="17"/></Derivatives>
  </ModelStructure>
</fmiModelDescription>
"""


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    """build(name, units, defines, discrete_input) -> the FMU file, compiled as the
    co-simulation servo is."""
    from tlw.export.fmu import fmi2_headers_dir
    root = tmp_path_factory.mktemp("servo_me")
    libs = {}

    def make(name: str, units: dict[str, str] | None = None, defines: tuple[str, ...] = (),
             discrete_input: bool = False) -> Path:
        if defines not in libs:
            lib = root / f"servo_me_{len(libs)}.so"
            subprocess.run(["cc", "-O2", "-shared", "-fPIC", f"-I{fmi2_headers_dir()}",
                            *(f"-D{d}" for d in defines), "-o", str(lib), str(SOURCE)],
                           check=True, capture_output=True)
            libs[defines] = lib
        fmu = root / f"{name}.fmu"
        with zipfile.ZipFile(fmu, "w") as zf:
            zf.writestr("modelDescription.xml", _xml(units or {}, discrete_input))
            zf.write(libs[defines], "binaries/linux64/servo_me.so")
        return fmu
    return make


@pytest.fixture(scope="module")
def twin(build, tmp_path_factory):
    """The model-exchange servo with the co-simulation servo's variables and map."""
    root = tmp_path_factory.mktemp("twin")
    (root / "servo.toml").write_text(_SERVO_MAP)
    return build("servo_me"), root / "servo.toml"


# the map of the servo declared in mm, mm/s and bar: no scale but the command's (% per volt)
_UNITS_MAP = """
[inputs]
command_V = { name = "cmd", scale = 10.0 }
[outputs]
stroke_m = "x_mm"
stroke_rate_m_per_s = "v_mm_per_s"
pressure_1_Pa = "p1"
pressure_2_Pa = "p2"
[parameters]
"supply.supply_pressure_Pa" = "p_supply"
[initial]
stroke = "x0_mm"
"""
MM_BAR = {"length": "mm", "speed": "mm/s", "pressure": "bar"}


def _step(plant: FmuPlant, u_V: float, n: int, s0_m: float = 1.9, tolerance=None) -> np.ndarray:
    plant.instantiate(load_params(), s0_m, tolerance=tolerance)
    out = [plant.outputs()]
    for _ in range(n):
        assert plant.step(u_V, DT_S) is None
        out.append(plant.outputs())
    plant.terminate()
    return np.array(out)


def _python_control_loop(r: np.ndarray, s0: float) -> tuple[np.ndarray, np.ndarray]:
    """The P loop on python-control's zero-order-hold model of the servo (as test_fmu_plant.py)."""
    sys_d = control.c2d(_servo_system(), DT_S, "zoh")
    a, b, c = (np.asarray(m) for m in (sys_d.A, sys_d.B, sys_d.C))
    x = np.zeros(3)
    stroke, command = np.empty(r.size), np.empty(r.size)
    for k in range(r.size):
        stroke[k] = s0 + float((c @ x)[0])
        command[k] = min(max(KP_V_PER_M * (r[k] - stroke[k]), -10.0), 10.0)
        x = a @ x + b[:, 0] * command[k]
    return stroke, command


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _p_loop(plant: FmuPlant, rtol: float):
    return run_closed_loop(PID(KP_V_PER_M, sample_time_s=DT_S, command_limit_V=10.0), load_params(),
                           SCENARIO, plant_fmu=plant, rtol=rtol)


# ------------------------------------------------------------------ model exchange
@pytest.mark.skipif(not cvode_available(), reason="fmpy's CVode does not load here")
def test_the_model_exchange_step_response_is_its_closed_form(twin, build):
    plant = FmuPlant(*twin)
    d = plant.describe()
    assert d["interface"] == "model exchange" and d["solver"].startswith("CVode")
    assert "x_mm: the map's scale 0.001 (the FMU declares no unit; expected m)" in " ".join(d["units"])
    t = np.arange(301) * DT_S
    exact = 1.9 + _closed_form_step(t, 2.0)
    errors = {}
    for rtol in (1e-6, 1e-9):
        y = _step(plant, 2.0, 300, tolerance=rtol)
        errors[rtol] = np.max(np.abs(y[:, 0] - exact))
        assert errors[rtol] < rtol * STROKE_M, (rtol, errors[rtol])
    assert errors[1e-9] < errors[1e-6] / 10           # the run's tolerance reaches CVode
    # a discrete command input is set at an event (fmi2EnterEventMode), to the same response
    discrete = FmuPlant(build("servo_me_discrete", discrete_input=True), twin[1])
    assert np.max(np.abs(_step(discrete, 2.0, 300, tolerance=1e-9)[:, 0] - y[:, 0])) < 1e-9 * STROKE_M
    discrete.close()
    rate = GAIN_M_PER_S_PER_V * 2.0 * (1 - (T_S * math.exp(-t[-1] / T_S) - TV_S * math.exp(-t[-1] / TV_S))
                                       / (T_S - TV_S))
    assert y[-1, 1] == pytest.approx(rate, rel=1e-6)
    # a new parameter set on the same instance: half the supply pressure, half the speed
    plant.instantiate(load_params().replace("supply", supply_pressure_Pa=5e6), 1.9, tolerance=1e-9)
    plant.step(2.0, DT_S)
    assert plant.outputs()[0] - 1.9 == pytest.approx(0.5 * _closed_form_step(DT_S, 2.0), rel=1e-5)
    plant.close()


# the event outputs read through spare output slots: the crossing time, the number of crossings
_EVENTS_MAP = """
[inputs]
command_V = { name = "cmd", scale = 10.0 }
[outputs]
stroke_m = { name = "x_mm", scale = 0.001 }
stroke_rate_m_per_s = "t_cross"
pressure_1_Pa = "n_cross"
pressure_2_Pa = "n_cross"
[initial]
stroke = "x0_mm"
"""


def test_time_and_state_events_are_handled(build):
    """A time event at t_off (between two samples) closes the command's way to the spool, a
    state event marks where x crosses x_mark: the response is the closed form of a pulse, and
    the crossing time its root."""
    t_off, mark_mm = 0.2005, 2005.0
    fmu = build("servo_events", defines=(f"T_OFF_S={t_off}", f"X_MARK_MM={mark_mm}"))
    map_file = fmu.with_suffix(".toml")
    map_file.write_text(_EVENTS_MAP)
    t = np.arange(251) * DT_S
    pulse = _closed_form_step(t, 2.0) - _closed_form_step(np.maximum(t - t_off, 0.0), 2.0)
    x0 = 2.0                            # the FMU's own x0_mm (2000 mm): the map sets it
    t_cross = brentq(lambda s: _closed_form_step(s, 2.0) - (mark_mm / 1000 - x0), 0.01, t_off)
    solvers = (["cvode"] if cvode_available() else []) + ["rk4"]
    for solver in solvers:
        plant = FmuPlant(fmu, map_file, solver=solver)
        y = _step(plant, 2.0, 250, s0_m=x0, tolerance=1e-9)
        # CVode: to its tolerance; RK4: 50 sub-steps a sample, h / min(T, Tv) = 2e-3, whose
        # error (h / Tv)^4 of the 5 mm travelled is below 1e-12 m
        assert np.max(np.abs(y[:, 0] - x0 - pulse)) < (1e-9 * STROKE_M if solver == "cvode"
                                                       else 1e-12), solver
        assert y[-1, 2] == 1.0, solver                 # one state event
        # the crossing: CVode's root to its tolerance over the speed (0.06 m/s there), RK4's
        # at the end of the sub-step it falls in
        h = DT_S / RK4_SUBSTEPS
        assert abs(y[-1, 1] - t_cross) < (1e-9 * STROKE_M / 0.06 if solver == "cvode" else h), solver
        assert y[-1, 1] >= t_cross or solver == "cvode"
        plant.close()
    # the time event matters: without it the stroke would go on rising
    assert y[-1, 0] - x0 == pytest.approx(pulse[-1], rel=1e-6)
    assert _closed_form_step(t[-1], 2.0) - pulse[-1] > 1e-4         # 0.5 mm


@pytest.mark.skipif(not cvode_available(), reason="fmpy's CVode does not load here")
def test_p_control_of_the_model_exchange_servo_matches_python_control_and_its_twin(twin, servo):
    rtol = 1e-9
    me = _p_loop(FmuPlant(*twin), rtol)
    stroke, command = _python_control_loop(me.reference_m, load_params().geometry.mid_stroke_m)
    tol_m = rtol * STROKE_M
    assert np.max(np.abs(me.stroke_m - stroke)) < tol_m
    assert np.max(np.abs(me.command_V - command)) < KP_V_PER_M * tol_m
    assert me.saturated.any() and abs(me.stroke_m[-1] - me.reference_m[-1]) < 1e-5
    assert me.settings["fmu"]["interface"] == "model exchange"
    # the co-simulation twin (RK4 inside the FMU, 100 sub-steps) gives the same figures
    cs = _p_loop(FmuPlant(*servo), rtol)
    assert cs.settings["fmu"]["interface"] == "co-simulation"
    a, b = cs.step_metrics(), me.step_metrics()
    assert np.max(np.abs(me.stroke_m - cs.stroke_m)) < tol_m
    # each figure to what tol_m makes of it: over the 50 mm step, over the slope where a time
    # is interpolated (settling: the 2 % band, crossed at > 2 mm/s), over the 1.5 s of the IAE
    step = SCENARIO.step_m
    for name, atol in (("overshoot_percent", 100 * tol_m / step), ("rise_time_s", tol_m / 0.1),
                       ("settling_time_s", tol_m / 2e-3), ("iae_m_s", 1.5 * tol_m),
                       ("abs_offset_m", tol_m)):
        assert abs(getattr(a, name) - getattr(b, name)) <= atol, name


# ------------------------------------------------------------------ units
def test_a_servo_declared_in_mm_and_bar_is_converted_and_gives_the_same_loop(build, tmp_path):
    fmu = build("servo_mm_bar", MM_BAR)
    map_file = tmp_path / "units.toml"
    map_file.write_text(_UNITS_MAP)
    plant = FmuPlant(fmu, map_file)
    notes = plant.describe()["units"]
    assert "stroke_m <- x_mm: converted from mm to m (x 0.001)" in notes
    assert "supply.supply_pressure_Pa <- p_supply: converted from bar to Pa (x 100000)" in notes
    assert any(n == "command_V <- cmd: the map's scale 10 (the FMU declares no unit; expected V)" for n in notes)
    rtol = 1e-9
    result = _p_loop(plant, rtol)
    stroke, command = _python_control_loop(result.reference_m, load_params().geometry.mid_stroke_m)
    assert np.max(np.abs(result.stroke_m - stroke)) < rtol * STROKE_M
    # the pressures arrive in Pa: they add up to the supply pressure of the parameter set
    total = result.pressures_Pa.sum(axis=1)
    assert np.allclose(total, load_params().supply.supply_pressure_Pa, rtol=1e-12)
    assert np.ptp(result.pressures_Pa[:, 0]) > 1e5          # and follow the spool
    # the same FMU without units, mapped with the twin's explicit scales: the same loop (the
    # scales' rounding, 2e-5 * 1e7 Pa for vmax, may move CVode's steps within its tolerance)
    ref = _p_loop(FmuPlant(build("servo_me_scales"), _write(tmp_path / "scales.toml", _SERVO_MAP)), rtol)
    assert np.max(np.abs(result.stroke_m - ref.stroke_m)) < rtol * STROKE_M


def test_units_without_a_declaration_or_a_fit(build, tmp_path, capsys):
    from tlw.cli import main
    assert resolve_unit("kN", "N") == 1e3 and resolve_unit("MPa", "Pa") == 1e6
    assert resolve_unit(None, "m") == 1.0 and resolve_unit("g", "kg") == 1e-3
    # stroke in rad: refused, naming the variable, its unit, the expected one and the way out
    map_file = tmp_path / "units.toml"
    map_file.write_text(_UNITS_MAP)
    bad = build("servo_rad", {**MM_BAR, "length": "rad"})
    with pytest.raises(FmuPlantError) as info:
        FmuPlant(bad, map_file)
    msg = str(info.value)
    assert "\n" not in msg and "stroke_m is mapped to 'x_mm', declared in 'rad'; expected m" in msg
    assert 'explicit scale in the map: [outputs] stroke_m = { name = "x_mm", scale = ... }' in msg
    code = main(["design", "--plant-fmu", str(bad), "--fmu-map", str(map_file),
                 "--controller", "pi", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "declared in 'rad'; expected m" in err and "Traceback" not in err
    # a pressure in N is no pressure
    with pytest.raises(FmuPlantError, match="pressure_1_Pa is mapped to 'p1', declared in 'N'; "
                                            "expected Pa or one of hPa, mbar, kPa, bar"):
        FmuPlant(build("servo_force", {**MM_BAR, "pressure": "N"}), map_file)
    # the explicit scale overrides the unit the FMU declares, and the description says so
    map_file.write_text(_UNITS_MAP.replace('stroke_m = "x_mm"', 'stroke_m = { name = "x_mm", scale = 1e-3 }'))
    notes = FmuPlant(bad, map_file).describe()["units"]
    assert "stroke_m <- x_mm: the map's scale 0.001 (the FMU declares 'rad'; expected m)" in notes
    # no unit declared: taken as SI, and said
    map_file.write_text(_UNITS_MAP)
    notes = FmuPlant(build("servo_no_units"), map_file).describe()["units"]
    assert "stroke_m <- x_mm: no unit declared, taken as m" in notes
    assert "pressure_1_Pa <- p1: no unit declared, taken as Pa" in notes


def test_an_fmu_offering_both_interfaces_runs_as_co_simulation(servo, twin, tmp_path):
    """Co-simulation is the default; model exchange is there when asked for."""
    cs_fmu, cs_map = servo
    both = tmp_path / "both.fmu"
    with zipfile.ZipFile(cs_fmu) as a, zipfile.ZipFile(twin[0]) as b, zipfile.ZipFile(both, "w") as z:
        xml = a.read("modelDescription.xml").decode().replace(
            "<CoSimulation", '<ModelExchange modelIdentifier="servo_me"/>\n  <CoSimulation')
        z.writestr("modelDescription.xml", xml)
        z.writestr("binaries/linux64/servo.so", a.read("binaries/linux64/servo.so"))
        z.writestr("binaries/linux64/servo_me.so", b.read("binaries/linux64/servo_me.so"))
    assert FmuPlant(both, cs_map).describe()["interface"] == "co-simulation"
    plant = FmuPlant(both, cs_map, interface="model exchange")
    assert plant.describe()["interface"] == "model exchange"
    with pytest.raises(FmuPlantError, match="interface: expected one of"):
        FmuPlant(both, cs_map, interface="me")
    import pickle
    again = pickle.loads(pickle.dumps(plant))            # a study's worker gets the same choice
    assert again.interface == "model exchange" and again.solver == plant.solver

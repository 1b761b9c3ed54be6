"""The plant as an FMI 2.0 co-simulation FMU: valid, and stepped by fmpy at the stand's sample
time it reproduces tlw.plant.simulate (two independent implementations agreeing: the numba
plant and its C translation run by a foreign master)."""

import shutil
import zipfile

import numpy as np
import pytest

from tlw.plant import load_params
from tlw.plant.atomic import OutputExistsError, OutputPathError
from tlw.plant.signals import prbs, step
from tlw.plant.simulate import simulate

fmpy = pytest.importorskip("fmpy", reason="fmpy (the FMI 2.0 headers and the test master) is not installed")
from fmpy import simulate_fmu  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from tlw.export.fmu import run_plant_export, write_plant_fmu  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("cc") is None,
                                reason="no C compiler 'cc' on PATH to build the FMU's binary")

OUTPUTS = ("S_AB", "S_AB_rate", "p1", "p2", "F_cyl", "F_rod")
# The criterion of the export: 1e-6 of each signal's range. The FMU and simulate take the same
# steps and agree to rounding (1e-14), except on the last step of a run of equal commands,
# which simulate cuts short at the run's end, known to it beforehand and to the FMU only a step
# later: there they differ by the integrator's local error (rtol 1e-7; measured <= 2.2e-7 of
# range for the states and F_cyl, and <= 2.2e-6 for F_rod, which carries the steep regularised
# Coulomb friction: 920 N per mm/s).
TOL = 1e-6
TOL_ROD_RUN_END = 5e-6


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def fmu(params, tmp_path_factory):
    return write_plant_fmu(params, tmp_path_factory.mktemp("fmu") / "plant.fmu")


def _run_fmu(path, u, dt, f_ext_N=0.0, **start_values):
    n = len(u)
    t = np.arange(n) * dt
    table = np.array(list(zip(t, u, np.full(n, f_ext_N))),
                     dtype=[("time", float), ("u", float), ("F_ext", float)])
    res = simulate_fmu(str(path), start_time=0.0, stop_time=t[-1], step_size=dt,
                       output_interval=dt, input=table, output=list(OUTPUTS),
                       start_values=start_values)
    assert len(res) == n
    return res


def _reference(params, u):
    r = simulate(params, u)          # noise-free states; default start as tlw simulate
    c = params.cylinder
    return {"S_AB": r.stroke_m, "S_AB_rate": r.stroke_rate_m_per_s, "p1": r.pressure_1_Pa,
            "p2": r.pressure_2_Pa,
            "F_cyl": c.area_1_m2 * r.pressure_1_Pa - c.area_2_m2 * r.pressure_2_Pa,
            "F_rod": r.rod_force_N}


def _errors(res, ref):
    return {k: np.abs(res[k] - v) / np.ptp(v) for k, v in ref.items()}


def test_fmu_passes_fmpy_validation(fmu):
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as zf:
        names = set(zf.namelist())
    assert {"modelDescription.xml", "binaries/linux64/tlw_plant.so", "sources/fmi2_plant.c",
            "sources/plant_layout.h", "sources/plant_config.h"} <= names


@pytest.mark.parametrize("signal", ["prbs", "step"])
def test_fmu_reproduces_simulate(fmu, params, signal):
    rate = params.stand.sample_rate_Hz
    exc = (prbs(1.0, rate, 3.0, seed=1) if signal == "prbs"
           else step(0.6, rate, 5.0, step_time_s=0.1))
    u = exc.command_V
    ref = _reference(params, u)
    err = _errors(_run_fmu(fmu, u, 1.0 / rate), ref)
    for name in ("S_AB", "S_AB_rate", "p1", "p2", "F_cyl"):
        assert err[name].max() < TOL, name
    assert err["F_rod"].max() < TOL_ROD_RUN_END
    # Away from the runs' ends the two agree to rounding: the same steps in the same order.
    inside = np.ones(len(u), bool)
    inside[np.flatnonzero(np.diff(u)) + 1] = False
    inside[-30:] = False             # the last run's last step (at most 30 samples here)
    for name in OUTPUTS:
        assert err[name][inside].max() < 1e-11, name


def test_parameters_set_in_the_host_act_as_in_the_python_plant(fmu, params):
    rate = params.stand.sample_rate_Hz
    u = step(0.4, rate, 6.0, step_time_s=0.05).command_V
    nominal = _run_fmu(fmu, u, 1.0 / rate)
    heavier = params.with_load(payload_kg=300.0).replace("valve", open_resistance_1_Pa_s2_per_m6=1.5e12)
    res = _run_fmu(fmu, u, 1.0 / rate, **{"load.payload_kg": 300.0,
                                        "valve.open_resistance_1_Pa_s2_per_m6": 1.5e12})
    ref = _reference(heavier, u)
    err = _errors(res, ref)
    for name in ("S_AB", "S_AB_rate", "p1", "p2", "F_cyl"):
        assert err[name].max() < TOL, name
    # ... and the change is far larger than the agreement.
    assert np.max(np.abs(nominal["S_AB"] - res["S_AB"])) / np.ptp(ref["S_AB"]) > 1e-2


def test_external_force_input_acts_as_the_parameter_set_s_force(fmu, params):
    rate = params.stand.sample_rate_Hz
    u = step(0.3, rate, 4.0, step_time_s=0.05).command_V
    pushed = params.with_load(external_force_N=3000.0)
    res = _run_fmu(fmu, u, 1.0 / rate, f_ext_N=3000.0)   # the initial state holds it too
    ref = _reference(pushed, u)
    err = _errors(res, ref)
    for name in ("S_AB", "S_AB_rate", "p1", "p2", "F_cyl"):
        assert err[name].max() < TOL, name
    assert abs(res["p1"][0] - _reference(params, u)["p1"][0]) > 1e5     # it moved the start


def test_spool_model_is_an_enumeration_the_host_can_choose(fmu, params):
    rate = params.stand.sample_rate_Hz
    u = step(0.3, rate, 4.0, step_time_s=0.05).command_V
    first = params.replace("valve", spool_model="first")
    res = _run_fmu(fmu, u, 1.0 / rate, **{"valve.spool_model": 1})
    err = _errors(res, _reference(first, u))
    for name in ("S_AB", "S_AB_rate", "p1", "p2"):
        assert err[name].max() < TOL, name


def test_initial_stroke_outside_the_cylinder_is_refused(fmu, capsys):
    with pytest.raises(Exception, match="fmi2ExitInitializationMode failed"):
        _run_fmu(fmu, np.zeros(3), 1e-3, initial_stroke_m=9.0)
    # fmpy's logger prints the FMU's one-line reason
    assert "initial_stroke_m: expected a value in [1.4, 2.6] m, got 9" in capsys.readouterr().out


def test_output_path_rules(params, tmp_path, fmu):
    with pytest.raises(OutputPathError, match=r"\.fmu"):
        write_plant_fmu(params, tmp_path / "plant.zip")
    with pytest.raises(OutputExistsError, match="--force"):
        write_plant_fmu(params, fmu)


def test_run_plant_export_summary(tmp_path):
    summary = run_plant_export(None, tmp_path / "p.fmu", False)
    assert summary["binaries"] == ["binaries/linux64/tlw_plant.so"]   # this machine
    assert summary["guid"].startswith("{") and (tmp_path / "p.fmu").is_file()

"""Per-sample cost of the plant FMU stepped through fmpy in a closed loop, against the
built-in plant's step (:func:`tlw.plant.integrate.make_stepper`), in one run.

Closed loop at the stand's 1 kHz: a proportional position loop u = 40 V/m (r - S_AB), clipped
to +-10 V, with the reference alternating between 1.9 m and 2.1 m every 500 samples, 5,000
samples from the holding state at mid-stroke. Timed per loop (perf_counter around the whole
loop, divided by the samples): the built-in stepper; the FMU through fmpy's ``FMU2Slave``
(``setReal`` of u, ``doStep``, ``getReal`` of the four states), which is what a Python host
pays; and the FMU's ``fmi2DoStep`` alone through ctypes, which is close to what a C host
pays. The two loops' strokes are compared as well (they are the same plant, but the FMU
emulates tlw simulate's runs of equal commands and the stepper resets its step size every
sample, so they differ at the integrator's tolerance).

Then the same through the workbench's runner (:func:`tlw.design.runner.run_closed_loop`): the
LQR of the catalogue on a 10 mm step with the stand's noise and quantisation, 3 s (3,000
samples), on the built-in plant (Python path and compiled path) and on the FMU
(:class:`tlw.plant.fmu_plant.FmuPlant`, Python path). Per sample: the runner's loop time
(``elapsed_s``) and that time less the controller's (``controller_s``): the plant step plus
the measurement chain and bookkeeping, which is what the FMU changes.

``python benchmarks/bench_fmu.py`` prints the JSON record.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from tlw.export.fmu import write_plant_fmu
from tlw.plant import load_params
from tlw.plant.integrate import make_stepper
from tlw.plant.layout import pack
from tlw.plant.operating import steady_state
from tlw.plant.simulate import DEFAULT_RTOL

N, PERIOD, GAIN_V_PER_M, U_MAX_V = 5000, 500, 40.0, 10.0


def _reference(k: int) -> float:
    return 2.1 if (k // PERIOD) % 2 == 0 else 1.9


def _command(r: float, s: float) -> float:
    return min(max(GAIN_V_PER_M * (r - s), -U_MAX_V), U_MAX_V)


def _builtin(params, dt: float) -> tuple[float, np.ndarray]:
    step = make_stepper()
    p = pack(params)
    y = steady_state(params, 2.0).state()
    step(y, 0.0, dt, p, DEFAULT_RTOL)               # load the compiled code
    strokes = np.empty(N)
    t0 = time.perf_counter()
    for k in range(N):
        strokes[k] = y[0]
        y, _ = step(y, _command(_reference(k), y[0]), dt, p, DEFAULT_RTOL)
    return (time.perf_counter() - t0) / N, strokes


def _fmu(path: Path, dt: float, raw: bool) -> tuple[float, np.ndarray]:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = extract(str(path))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plant")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    strokes = np.empty(N)
    out_vrs = [vr["S_AB"], vr["S_AB_rate"], vr["p1"], vr["p2"]]
    if raw:   # ctypes straight into the library, no fmpy wrapper per call
        import ctypes
        lib, comp = slave.dll, slave.component
        u_vr = (ctypes.c_uint32 * 1)(vr["u"])
        s_vr = (ctypes.c_uint32 * 1)(vr["S_AB"])
        val = (ctypes.c_double * 1)()
        lib.fmi2GetReal(comp, s_vr, 1, val)
        t0 = time.perf_counter()
        for k in range(N):
            s = val[0]
            strokes[k] = s
            val[0] = _command(_reference(k), s)
            lib.fmi2SetReal(comp, u_vr, 1, val)
            lib.fmi2DoStep(comp, ctypes.c_double(k * dt), ctypes.c_double(dt), 1)
            lib.fmi2GetReal(comp, s_vr, 1, val)
        elapsed = time.perf_counter() - t0
    else:
        s = slave.getReal([vr["S_AB"]])[0]
        t0 = time.perf_counter()
        for k in range(N):
            strokes[k] = s
            slave.setReal([vr["u"]], [_command(_reference(k), s)])
            slave.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
            s = slave.getReal(out_vrs)[0]
        elapsed = time.perf_counter() - t0
    slave.terminate()
    slave.freeInstance()
    shutil.rmtree(unzipped, ignore_errors=True)
    return elapsed / N, strokes


def _runner_loops(path: Path, params) -> dict:
    from tlw.design.catalogue import build_controller
    from tlw.design.plant_model import design_model_from_plant
    from tlw.design.runner import Scenario, run_closed_loop
    from tlw.plant.fmu_plant import FmuPlant
    controller = build_controller("lqr", design_model_from_plant(params))
    scenario = Scenario(duration_s=3.0, step_m=0.01, step_time_s=0.1)
    fmu = FmuPlant(path)
    runs = {"builtin_python": dict(path="python"), "builtin_compiled": dict(path="compiled"),
            "fmu_python": dict(plant_fmu=fmu)}
    out, strokes = {}, {}
    for name, kwargs in runs.items():
        run_closed_loop(controller, params, scenario, **kwargs)          # warm up
        res = run_closed_loop(controller, params, scenario, **kwargs)
        n = res.time_s.size
        out[f"{name}_us_per_sample"] = round(res.settings["elapsed_s"] / n * 1e6, 2)
        if name != "builtin_compiled":      # the compiled loop does not time the controller
            out[f"{name}_plant_us_per_sample"] = round(
                (res.settings["elapsed_s"] - res.settings["controller_s"]) / n * 1e6, 2)
        strokes[name] = res.stroke_m
    fmu.close()
    out["fmu_overhead_us_per_sample"] = round(out["fmu_python_plant_us_per_sample"]
                                              - out["builtin_python_plant_us_per_sample"], 2)
    out["max_stroke_difference_fmu_vs_builtin_m"] = float(
        np.max(np.abs(strokes["fmu_python"] - strokes["builtin_python"])))
    return out


def main() -> dict:
    params = load_params()
    dt = 1.0 / params.stand.sample_rate_Hz
    with tempfile.TemporaryDirectory() as tmp:
        path = write_plant_fmu(params, Path(tmp) / "plant.fmu")
        builtin_s, s_builtin = _builtin(params, dt)
        fmpy_s, s_fmu = _fmu(path, dt, raw=False)
        raw_s, s_raw = _fmu(path, dt, raw=True)
        runner = _runner_loops(path, params)
    return {"samples": N, "sample_time_s": dt,
            "builtin_step_us": round(builtin_s * 1e6, 2),
            "fmu_via_fmpy_us": round(fmpy_s * 1e6, 2),
            "fmu_ctypes_dostep_us": round(raw_s * 1e6, 2),
            "fmpy_over_builtin": round(fmpy_s / builtin_s, 2),
            "max_stroke_difference_m": float(np.max(np.abs(s_fmu - s_builtin))),
            "fmpy_vs_ctypes_same_strokes": bool(np.array_equal(s_fmu, s_raw)),
            "closed_loop_runner": runner}


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))

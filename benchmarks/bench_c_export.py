"""The exported C controllers: time per step on the host, beside the Python controller's step,
and the float variant's command error against the double one.

For each of pi, pid, statefb, lqr, deadbeat and sequence (the catalogue designs at 1 ms on the
plant's linearisation), the Python controller runs on the nonlinear plant through the
closed-loop runner over four scenarios of 2.5 s (nominal 10 mm step, mass x2, a saturating
0.2 m step with the DAC, a 2 kN force step). The C (double) is timed by a generated harness
that replays the nominal run's recorded inputs (reference, stroke, pressures), resetting at
the end of the record, N = 1e6 calls per repeat, clock_gettime around the loop: the thread's
CPU time (``c_ns_per_step``, what the step costs a core of its own; on a shared machine the
wall time, ``c_wall_ns_per_step``, also counts the other processes' turns); 7 repeats, median
and spread (min, max). The Python controller's ``step`` is timed
(perf_counter around the loop, 1,000 samples of the same record, 7 repeats) in the same run.
The float error is the largest |u_float - u_double| over the four recorded scenarios, both
replayed through ctypes.

``python benchmarks/bench_c_export.py [NAME ...]`` prints one JSON line per controller.
Compiled with ``cc -std=c99 -O2`` (no -march: the host's baseline instruction set).
"""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tlw.design.catalogue import build_controller
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sweeps import load_mass_variants
from tlw.export.c_controllers import write_controller_c
from tlw.export.provenance import Provenance
from tlw.plant import load_params

NAMES = ("pi", "pid", "statefb", "lqr", "deadbeat", "sequence")
N_CALLS, REPEATS, N_PYTHON = 1_000_000, 7, 1000
TARGET_NS = 1000.0
NOMINAL = Scenario(duration_s=2.5, step_m=0.01, step_time_s=0.1, seed=3)
SCENARIOS = {"nominal": (NOMINAL, 1.0), "mass x2": (NOMINAL, 2.0),
             "saturating": (Scenario(duration_s=2.5, step_m=0.2, step_time_s=0.1, seed=5,
                                     command_dac=True), 1.0),
             "force step": (Scenario(duration_s=2.5, step_m=0.0, force_step_N=2000.0,
                                     force_step_time_s=0.3, seed=7), 1.0)}
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]

_HARNESS = r"""#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "%(name)s.h"

static const double IN[%(n)d][4] = {
%(rows)s
};

int main(void)
{
    %(name)s_state s;
    volatile double sink = 0.0;
    int rep;
    %(name)s_init(&s);
    for (rep = 0; rep < %(repeats)d; rep++) {
        struct timespec t0, t1;
        long k;
        int i = 0;
        double sum = 0.0;
        struct timespec c0, c1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
        for (k = 0; k < %(calls)dL; k++) {
            sum += %(name)s_step(&s, IN[i][0], IN[i][1], IN[i][2], IN[i][3]);
            if (++i == %(n)d) {
                i = 0;
                %(name)s_reset(&s);
            }
        }
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        sink += sum;
        printf("%%.3f %%.3f\n",
               ((c1.tv_sec - c0.tv_sec) * 1e9 + (c1.tv_nsec - c0.tv_nsec)) / %(calls)d.0,
               ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / %(calls)d.0);
    }
    return sink != sink;
}
"""


def _compile(args: list[str]) -> None:
    done = subprocess.run(["cc", *args], capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"cc {' '.join(args)}:\n{done.stderr}")


def _c_ns_per_call(d: Path, name: str, res) -> list[float]:
    rows = ",\n".join("    {%r, %r, %r, %r}" % (float(r), *map(float, m))
                      for r, m in zip(res.reference_m, res.measured))
    (d / "harness.c").write_text(_HARNESS % {"name": name, "n": res.time_s.size, "rows": rows,
                                             "repeats": REPEATS, "calls": N_CALLS})
    exe = d / "harness"
    _compile([*CFLAGS, "-o", str(exe), str(d / "harness.c"), str(d / f"{name}.c"), "-lm"])
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    pairs = [line.split() for line in out.splitlines()]
    return [float(c) for c, _ in pairs], [float(w) for _, w in pairs]


def _ctypes_replay(d: Path, name: str, real, runs) -> list[np.ndarray]:
    so = d / f"{name}.so"
    _compile([*CFLAGS, "-shared", "-fPIC", "-o", str(so), str(d / f"{name}.c"), "-lm"])
    lib = ctypes.CDLL(str(so))
    step = getattr(lib, f"{name}_step")
    step.restype, step.argtypes = real, [ctypes.c_void_p, real, real, real, real]
    state = ctypes.create_string_buffer(8 * 1024)
    out = []
    for res in runs:
        getattr(lib, f"{name}_init")(state)
        out.append(np.array([step(state, r, *m) for r, m in
                             zip(res.reference_m.tolist(), res.measured.tolist())]))
    return out


def _python_us_per_call(controller, res) -> list[float]:
    times = []
    ref, meas = res.reference_m[:N_PYTHON], res.measured[:N_PYTHON]
    for _ in range(REPEATS):
        controller.reset()
        t0 = time.perf_counter()
        for r, m in zip(ref, meas):
            controller.step(r, m)
        times.append((time.perf_counter() - t0) / ref.size * 1e6)
    return times


def _spread(values) -> dict:
    return {"min": min(values), "max": max(values)}


def main() -> int:
    if shutil.which("cc") is None:
        print("bench_c_export: no C compiler (cc) on PATH", file=sys.stderr)
        return 2
    params = load_params()
    heavy = dict(load_mass_variants(params, [2.0]))[2.0]
    dm = design_model_from_plant(params)
    names = sys.argv[1:] or NAMES
    unknown = sorted(set(names) - set(NAMES))
    if unknown:
        print(f"bench_c_export: expected names among {list(NAMES)}, got {unknown}", file=sys.stderr)
        return 2
    for name in names:
        ctl = build_controller(name, dm)
        runs = {case: run_closed_loop(ctl, heavy if f == 2.0 else params, sc)
                for case, (sc, f) in SCENARIOS.items()}
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            prov = Provenance(f"controller {name}", ctl.sample_time_s)
            write_controller_c(ctl, d, name=f"{name}_d", provenance=prov)
            write_controller_c(ctl, d, name=f"{name}_f", provenance=prov, precision="float")
            c_ns, c_wall_ns = _c_ns_per_call(d, f"{name}_d", runs["nominal"])
            u_d = _ctypes_replay(d, f"{name}_d", ctypes.c_double, runs.values())
            u_f = _ctypes_replay(d, f"{name}_f", ctypes.c_float, runs.values())
        u_py = []
        for res in runs.values():
            ctl.reset()
            u_py.append(np.array([ctl.step(r, m) for r, m in zip(res.reference_m, res.measured)]))
        py_us = _python_us_per_call(ctl, runs["nominal"])
        med = float(np.median(c_ns))
        record = {
            "benchmark": f"c_export_{name}", "samples_replayed": int(sum(r.time_s.size
                                                                      for r in runs.values())),
            "c_ns_per_step": med, "c_spread": _spread(c_ns),
            "c_wall_ns_per_step": float(np.median(c_wall_ns)), "c_wall_spread": _spread(c_wall_ns),
            "python_us_per_step": float(np.median(py_us)), "python_spread": _spread(py_us),
            "ratio_python_to_c": float(np.median(py_us)) * 1e3 / med,
            "target_ns": TARGET_NS, "meets_target": med <= TARGET_NS,
            "double_vs_python_max_V": max(float(np.max(np.abs(a - b))) for a, b in zip(u_d, u_py)),
            "float_vs_double_max_V": {case: float(np.max(np.abs(a - b)))
                                      for case, a, b in zip(runs, u_f, u_d)},
        }
        print(json.dumps(record), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

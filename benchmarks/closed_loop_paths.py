"""The closed loop through the Python runner and through the compiled loop, per controller.

Each controller of the catalogue that :func:`tlw.design.fastloop.supports` (designed from the
paper's plant linearised at mid-stroke, 1 kHz) runs 10 s of a 10 mm step (at 0.1 s, noise on,
seed 3, encoder and ADC quantisation) on the nonlinear plant through
:func:`tlw.design.runner.run_closed_loop` and :func:`tlw.design.fastloop.run_closed_loop_compiled`.
CPU time (``time.process_time``, the whole call) of ``--repeat`` runs after one warm-up run of
each path (the first compiled call compiles or loads the cache), the paths taking turns;
median, min and max. The
floor is the plant alone: the compiled loop's plant step (``step_into``, allocation-free)
driven by the run's commands in a compiled loop, and beside it the allocating ``_step_one``
it replaced (the same bits). Also the largest command and stroke differences between the
paths. A controller without a compiled law (the catalogue's "adaptive") gets the Python path
only.

    python benchmarks/closed_loop_paths.py [--repeat 5] [--controllers pi lqr]

One JSON line per controller on stdout.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
from numba import njit

from tlw.design.catalogue import build_controller
from tlw.design.fastloop import run_closed_loop_compiled, supports
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.plant.integrate import METHODS, STATE_SCALE, step_into, _step_one
from tlw.plant.layout import N_STATES, pack
from tlw.plant.params import load_params

SCENARIO = Scenario(duration_s=10.0, step_m=0.01, step_time_s=0.1, noise=True, seed=3)
DEFAULT_CONTROLLERS = ("pi", "pid", "statefb", "lqr", "mpc", "deadbeat", "sequence",
                       "gainsched", "fuzzy", "adaptive")


@njit(cache=True)
def _plant_only_allocating(y0, u, dt, p, rtol, a, b, e, expo, scale):
    out = np.empty((2, y0.size))
    cmd = np.empty(2)
    y = y0.copy()
    for k in range(u.size - 1):
        _step_one(y, u[k], dt, p, rtol, a, b, e, expo, scale, out, cmd)
        y[:] = out[1]
    return y


@njit(cache=True)
def _plant_only(y0, u, dt, p, rtol, a, b, e, expo, scale):
    out = np.empty((2, y0.size))
    k_buf = np.empty((b.shape[0], N_STATES))
    tmp = np.empty(N_STATES)
    y = y0.copy()
    for k in range(u.size - 1):
        step_into(y, u[k], dt, p, rtol, a, b, e, expo, scale, out, k_buf, tmp)
        y[:] = out[1]
    return y


def _cpu(fns: dict, repeat: int) -> dict:
    """CPU time of each function, median / min / max of ``repeat`` calls after a warm-up call
    (compile or load the cache); the functions take turns, so that a change of the machine's
    load (shared cores) hits all of them alike."""
    for fn in fns.values():
        fn()
    times = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.process_time()
            fn()
            times[name].append(time.process_time() - t0)
    return {name: {"median_s": statistics.median(t), "min_s": min(t), "max_s": max(t)}
            for name, t in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--controllers", nargs="+", default=list(DEFAULT_CONTROLLERS))
    args = ap.parse_args()
    params = load_params()
    dm = design_model_from_plant(params)
    a, b, e, expo, _ = METHODS["bs23"]
    pv = pack(params)
    for name in args.controllers:
        ctl = build_controller(name, dm)
        py = run_closed_loop(ctl, params, SCENARIO, path="python")
        rec = {"benchmark": "closed_loop_paths", "controller": name,
               "samples": int(py.time_s.size), "duration_s": SCENARIO.duration_s}
        fns = {"python": lambda: run_closed_loop(ctl, params, SCENARIO, path="python")}
        if supports(ctl):
            cc = run_closed_loop_compiled(ctl, params, SCENARIO)
            u = np.ascontiguousarray(cc.command_V)
            y0 = np.ascontiguousarray(cc.states[0])
            fns["compiled"] = lambda: run_closed_loop_compiled(ctl, params, SCENARIO)
            fns["plant_only"] = lambda: _plant_only(y0, u, ctl.sample_time_s, pv, 1e-7, a, b, e,
                                                    expo, STATE_SCALE)
            fns["plant_only_allocating"] = lambda: _plant_only_allocating(
                y0, u, ctl.sample_time_s, pv, 1e-7, a, b, e, expo, STATE_SCALE)
            rec.update(_cpu(fns, args.repeat))
            rec["speedup"] = rec["python"]["median_s"] / rec["compiled"]["median_s"]
            rec["max_command_diff_V"] = float(np.max(np.abs(cc.command_V - py.command_V)))
            rec["max_stroke_diff_m"] = float(np.max(np.abs(cc.stroke_m - py.stroke_m)))
        else:
            rec.update(_cpu(fns, args.repeat))
            rec["compiled"] = None
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()

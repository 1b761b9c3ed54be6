"""Long positioning strokes: the sequence controller against PI and MPC, time to position.

Steps of 0.3 m (from 2.0 m) and 1.0 m (from 1.5 m), both directions, inside the stroke range
1.4-2.6 m, on the nominal nonlinear plant with the stand's noise and encoder quantisation
(seed 0), for the catalogue's "sequence", "pi" and "mpc", each designed from
``design_model_from_plant(params)``. Per run:

- ``time_to_position_s``: time from the step until the true stroke stays within
  ``TOLERANCE_M`` (0.1 mm) of the target to the end of the run; None: never settled there;
- ``time_to_1mm_s``: the same within 1 mm;
- ``overshoot_mm``: the largest excursion past the reference, in the step's direction [mm];
- ``final_error_mm``: reference - stroke at the end [mm], ``tail_pp_mm``: peak to peak of the
  stroke over the last second [mm]; ``end_stop``: the stroke reached an end of its range;
- ``cpu_s``: process time of the run.

``python benchmarks/long_strokes.py [--duration 8] [--out FILE]`` prints a table on stderr
and one JSON line per run on stdout (or into FILE).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from tlw.design.catalogue import build_controller
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.plant import load_params

TOLERANCE_M = 1e-4
STEP_TIME_S = 0.1
CASES = ((0.3, 2.0), (-0.3, 2.0), (1.0, 1.5), (-1.0, 2.5))
CONTROLLERS = ("sequence", "pi", "mpc")


def time_within(time_s: np.ndarray, error_m: np.ndarray, tol_m: float, step_time_s: float):
    """Time [s] from the step until |error| stays <= tol_m to the end, or None."""
    outside = np.flatnonzero(np.abs(error_m) > tol_m)
    if outside.size == 0:
        return 0.0
    k = outside[-1] + 1
    return None if k >= error_m.size else float(time_s[k] - step_time_s)


def measure(name: str, step_m: float, start_m: float, duration_s: float, params, dm) -> dict:
    ctrl = build_controller(name, dm)
    t0 = time.process_time()
    res = run_closed_loop(ctrl, params, Scenario(duration_s=duration_s, step_m=step_m,
                                                 initial_stroke_m=start_m, step_time_s=STEP_TIME_S,
                                                 seed=0))
    cpu = time.process_time() - t0
    e = res.reference_m - res.stroke_m
    g = params.geometry
    tail = res.stroke_m[res.time_s >= res.time_s[-1] - 1.0]
    return {"controller": name, "step_m": step_m, "start_m": start_m, "duration_s": duration_s,
            "time_to_position_s": time_within(res.time_s, e, TOLERANCE_M, STEP_TIME_S),
            "time_to_1mm_s": time_within(res.time_s, e, 1e-3, STEP_TIME_S),
            "overshoot_mm": float(1e3 * max(np.max(-np.sign(step_m) * e), 0.0)),
            "final_error_mm": float(1e3 * e[-1]), "tail_pp_mm": float(1e3 * np.ptp(tail)),
            "end_stop": bool(res.stroke_m.min() <= g.stroke_min_m or res.stroke_m.max() >= g.stroke_max_m),
            "saturated_fraction": float(np.mean(res.saturated)), "cpu_s": cpu}


def _fmt(x) -> str:
    return "never" if x is None else f"{x:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=8.0, help="run length [s] (default 8)")
    ap.add_argument("--out", help="write the JSON lines here instead of stdout")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    args = ap.parse_args(argv)
    params = load_params()
    dm = design_model_from_plant(params)
    rows = [measure(name, step, start, args.duration, params, dm)
            for step, start in CASES for name in args.controllers.split(",")]
    lines = [json.dumps(r) for r in rows]
    if args.out:
        with open(args.out, "w") as fh:
            fh.write("\n".join(lines) + "\n")
    else:
        print("\n".join(lines))
    head = f"{'controller':<10} {'step [m]':>8} {'from [m]':>8} {'t_0.1mm [s]':>11} {'t_1mm [s]':>9} " \
           f"{'overshoot [mm]':>14} {'final e [mm]':>12} {'tail pp [mm]':>12} {'cpu [s]':>7}"
    print(head, file=sys.stderr)
    for r in rows:
        print(f"{r['controller']:<10} {r['step_m']:>8.2f} {r['start_m']:>8.2f} "
              f"{_fmt(r['time_to_position_s']):>11} {_fmt(r['time_to_1mm_s']):>9} "
              f"{r['overshoot_mm']:>14.2f} {r['final_error_mm']:>12.3f} {r['tail_pp_mm']:>12.3f} "
              f"{r['cpu_s']:>7.2f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

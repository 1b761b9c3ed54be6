"""Benchmark: grey-box fit of nine physical parameters from three 20 s stand records at 1 kHz.

    python benchmarks/bench_greybox.py          # prints one JSON line

The records (a step, a multisine and a PRBS, made by :func:`tlw.plant.experiments.run_experiment`
with the stand's noise and quantisation) come from a plant whose valve resistances,
capacities, frictions and link inertia are the paper's values perturbed by -20..+30 %; the fit
starts from the paper's values. Only the fit is timed, as a user gets it: nothing pinned here
(numba runs each batch of simulations on every core; the fit itself limits BLAS to one thread,
:mod:`tlw.identify.threads`, since least_squares's factorisations of the tall Jacobian are too
small to share and idle OpenBLAS workers spin against the simulations). The compiled code is
loaded by a short warm-up before the timing; the fit runs ``repeat`` times (median, spread).
"""

from __future__ import annotations

import json
import time

import numba
import numpy as np

from bench_identify import spread
from tlw.identify.greybox import GreyBoxFit
from tlw.identify.greybox_params import apply_to_params, resolve_free
from tlw.plant import load_params
from tlw.plant.experiments import default_excitation, run_experiment
from tlw.plant.integrate import integrate_batch
from tlw.plant.layout import pack
from tlw.plant.operating import steady_state

__all__ = ["bench_greybox", "FREE", "perturbed_truth", "records"]

FREE = ("open_resistance_1", "open_resistance_2", "open_resistance_3", "open_resistance_4",
        "capacity_1", "capacity_2", "viscous_friction", "coulomb_friction", "link_inertia")
# Factor of the true plant on each paper value (the mass on the stroke is dominated by the
# link: I_0 k3^2 is 82-87 % of it over the stroke, so I_0 is free and I_s is fixed).
FACTORS = {"open_resistance_1": 1.2, "open_resistance_2": 0.85, "open_resistance_3": 1.1,
           "open_resistance_4": 0.8, "capacity_1": 1.25, "capacity_2": 0.8,
           "viscous_friction": 1.3, "coulomb_friction": 0.9, "link_inertia": 1.15}


def perturbed_truth(paper, factors=FACTORS):
    """The paper's parameters with the free ones multiplied by ``factors``."""
    free = resolve_free(tuple(factors), paper)
    return apply_to_params(paper, free, [f.initial * factors[f.name] for f in free])


def records(truth, duration_s: float, *, noise: bool = True):
    """A step (0.45 V, so that 20 s stays inside the stroke), a multisine and a PRBS."""
    plan = [("step", 1.6, {"amplitude_V": 0.45}), ("multisine", 2.0, {}), ("prbs", 2.0, {})]
    out = []
    for j, (kind, s0, extra) in enumerate(plan):
        exc = default_excitation(kind, duration_s, seed=j + 1, **extra)
        data, _ = run_experiment(truth, exc, seed=100 + j, initial_stroke_m=s0, noise=noise)
        out.append(data)
    return out


def bench_greybox(duration_s: float = 20.0, repeat: int = 3) -> dict:
    """Time the fit ``repeat`` times; returns the benchmark record (figure: the median [s])."""
    paper = load_params()
    truth = perturbed_truth(paper)
    recs = records(truth, duration_s)
    y0 = steady_state(paper, 2.0).state()
    integrate_batch(y0[None], np.zeros((1, 10)), 1e-3, pack(paper)[None], 1e-7)  # warm-up
    times, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fit = GreyBoxFit(FREE).fit(recs, paper)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    stats = spread(times, cpus)
    true = {f: fit.initial_values_[f] * FACTORS[f] for f in FREE}
    errors = {f: 100.0 * (fit.estimates_[f] / true[f] - 1.0) for f in FREE}
    z = {f: (fit.estimates_[f] - true[f]) / fit.std_errors_[f] for f in FREE}
    return {"benchmark": "greybox_3x20s_1kHz", "unit": "s", "figure": stats["median"],
            "spread": stats, "target": "<= 20 s", "cpu_s": stats["cpu_median"],
            "numba_threads": numba.get_num_threads(), "n_free": len(FREE),
            "n_samples": int(sum(len(r) for r in recs)),
            "record_simulations": fit.n_evaluations_, "batch_calls": fit.n_batch_calls_,
            "converged": fit.converged_, "residual_variance": fit.residual_variance_,
            "error_percent": errors,
            "max_abs_error_percent": max(abs(e) for e in errors.values()),
            "max_abs_error_over_std": max(abs(v) for v in z.values()),
            "warnings": fit.warnings_}


if __name__ == "__main__":
    print(json.dumps(bench_greybox(), allow_nan=False))

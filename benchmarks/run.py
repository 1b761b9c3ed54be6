"""Benchmarks of the workbench: one JSON line per benchmark on stdout.

    python benchmarks/run.py            # all
    python benchmarks/run.py --only simulate

Each line has the figure, the peer's figure measured in the same run, their ratio, and the
target. Times are wall-clock seconds, the median of several repetitions (after a warm-up run
that loads the compiled code) with min, max and interquartile range in ``spread``; the long
jobs run fewer times (batch and grey-box 3, design and report once). Nothing here pins threads: every
figure is what a user gets with the library's own thread choices (numba on every core for the
batches, one BLAS thread inside the identification fits). ``--only startup`` times short
``tlw`` commands as fresh processes (CPU time) beside bare Python and numpy's import.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reference_model import simulate_reference  # noqa: E402

from tlw.plant import load_params  # noqa: E402
from tlw.plant.experiments import default_excitation  # noqa: E402
from tlw.plant.operating import steady_state  # noqa: E402
from tlw.plant.simulate import DEFAULT_RTOL, simulate, simulate_batch  # noqa: E402


def _median(fn, repeat: int) -> tuple[dict, object]:
    """(spread of the wall times [s] of ``repeat`` calls, the last call's output)."""
    from bench_identify import spread
    times, cpu, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return spread(times, cpu), out


def _emit(record: dict) -> None:
    print(json.dumps(record, allow_nan=False), flush=True)


def _scenarios(params):
    """10 s at 1 kHz: a 0.5 V step from the holding state, and the stand's PRBS."""
    n = 10001
    step = np.zeros(n)
    step[500:] = 0.5
    prbs = default_excitation("prbs", 10.0, seed=1).command_V
    return {"step": (step, 1.6), "prbs": (np.asarray(prbs), 2.0)}


def bench_simulate(params) -> None:
    """Simulator vs solve_ivp(LSODA) with a Python right-hand side of the same model."""
    for name, (u, s0) in _scenarios(params).items():
        y0 = steady_state(params, s0, 0.0).state()
        simulate(params, u, initial=y0)  # warm-up: load the compiled code
        s_ours, ours = _median(lambda: simulate(params, u, initial=y0), 7)
        s_peer, peer = _median(lambda: simulate_reference(params, u, 1000.0, y0[:4], rtol=DEFAULT_RTOL), 3)
        t_ours, t_peer = s_ours["median"], s_peer["median"]
        ref = np.asarray(peer)
        diff = np.abs(np.asarray(ours.states[:, :4]) - ref) / np.ptp(ref, axis=0)
        _emit({"benchmark": f"simulate_10s_1kHz_{name}", "unit": "s", "figure": t_ours,
               "spread": s_ours, "peer_spread": s_peer,
               "peer": f"scipy solve_ivp LSODA, Python RHS (benchmarks/reference_model.py), "
                       f"same rtol {DEFAULT_RTOL:g}",
               "peer_figure": t_peer, "ratio_peer_over_ours": t_peer / t_ours,
               "max_rel_difference": float(diff.max()), "target": "<= 0.020 s, ratio >= 15, difference <= 1e-4",
               "steps": ours.settings["steps"]})


def bench_batch(params) -> None:
    """1,000 variants of load mass, friction and supply pressure, 10 s each, both cores."""
    rng = np.random.default_rng(0)
    n_var = 1000
    variants = []
    for _ in range(n_var):
        p = params.with_load(payload_kg=float(rng.uniform(0.0, 300.0)))
        p = p.replace("cylinder", coulomb_friction_N=float(rng.uniform(500.0, 1500.0)),
                      viscous_friction_N_s_per_m=float(rng.uniform(500.0, 2000.0)))
        p = p.replace("supply", supply_pressure_Pa=float(rng.uniform(8e6, 12e6)))
        variants.append(p)
    u = _scenarios(params)["prbs"][0]
    simulate_batch(variants[:4], u, initial_stroke_m=2.0)  # warm-up
    s_batch, states = _median(lambda: simulate_batch(variants, u, initial_stroke_m=2.0), 3)
    sub = variants[:50]
    s_serial, _ = _median(lambda: [simulate(v, u, initial_stroke_m=2.0) for v in sub], 3)
    t_batch, t_serial = s_batch["median"], s_serial["median"] * n_var / len(sub)
    _emit({"benchmark": "batch_1000_variants_10s", "unit": "s", "figure": t_batch,
           "spread": s_batch, "peer_spread_50_variants": s_serial,
           "peer": "the same variants one after another with simulate() (50 timed, scaled to 1000)",
           "peer_figure": t_serial, "ratio_peer_over_ours": t_serial / t_batch,
           "threads": int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1)),
           "finite": bool(np.isfinite(states).all()), "target": "<= 10 s on 2 cores"})


def bench_identification(params) -> None:
    """ARX and subspace on 100,000 samples beside SIPPY / nfoursid, and at the library's
    thread default beside the machine's; the grey-box fit."""
    import bench_identify
    from bench_greybox import bench_greybox
    _emit(bench_identify.bench_arx())
    _emit(bench_identify.bench_subspace())
    for record in bench_identify.bench_threads():
        _emit(record)
    _emit(bench_greybox())


def bench_start_up(params) -> None:
    """CPU time of `tlw --help`, `--version`, `kinematics --json` beside python and numpy."""
    from bench_startup import bench_startup
    for record in bench_startup(7):
        _emit(record)


def _timed_cli(argv, env_extra=None) -> tuple[float, float, int]:
    """(wall s, CPU s of the command and its children, exit status) of ``tlw ARGV``."""
    import resource
    import subprocess
    env = {**os.environ, **(env_extra or {})}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "tlw.cli", *argv], capture_output=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.returncode


def bench_design(params) -> None:
    """MPC per-step time beside cvxpy and python-control; tlw design --controller all as a
    user gets it (compiled closed loop, 2 processes) beside the same job with every run on the
    Python path (TLW_CLOSED_LOOP=python), in one run."""
    import tempfile

    from bench_mpc import bench_mpc
    _emit(bench_mpc())
    figures = {}
    for label, env in (("compiled", None), ("python", {"TLW_CLOSED_LOOP": "python"})):
        with tempfile.TemporaryDirectory() as out:
            figures[label] = _timed_cli(["design", "--controller", "all", "--out", out], env)
    (wall, cpu, status), (p_wall, p_cpu, _) = figures["compiled"], figures["python"]
    _emit({"benchmark": "design_all_controllers", "unit": "s", "figure": wall, "cpu_s": cpu,
           "exit_status": status, "peer": "the same job, every closed loop on the Python path",
           "peer_figure": p_wall, "peer_cpu_s": p_cpu, "ratio_peer_over_ours": p_wall / wall,
           "target": "<= 20 s: 10 designs, each verified on the plant's linearisations and on "
                     "the nonlinear plant (nominal, 11 masses, 4 force cases, runs until settled)"})


def bench_robustness(params) -> None:
    """6 controllers x 50 scenarios (10 s each): 2 local processes vs a 2-worker Dask cluster."""
    from bench_report import bench_report
    _emit(bench_report())


BENCHMARKS = {"simulate": bench_simulate, "batch": bench_batch, "identify": bench_identification,
              "design": bench_design, "report": bench_robustness, "startup": bench_start_up}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=sorted(BENCHMARKS), action="append")
    args = parser.parse_args(argv)
    params = load_params()
    for name in args.only or list(BENCHMARKS):
        BENCHMARKS[name](params)
    return 0


if __name__ == "__main__":
    sys.exit(main())

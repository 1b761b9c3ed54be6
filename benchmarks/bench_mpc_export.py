"""The MPC exported as C (tlw.export.c_mpc) against the online Python path and DAQP, on the
workbench's own QPs.

The catalogue's MPC (``tlw design --controller mpc``: margin-tuned, horizon 20, 21 variables
and 141 rows) runs 10 s at 1 kHz on the nonlinear plant in two scenarios whose constraints are
active: a -6000 N rod-force step at 1 s (the voltage limit) and a 0.7 m step onto the lower
stroke limit (the soft stroke rows); the catalogue's move profile keeps an ordinary step clear
of the voltage limit. The recorded references and measurements are replayed through

(a) the online Python path, ``MPC.step`` (``solver="active-set"``, each solve warm-started
    from the last sample's working set), timed with perf_counter around each call; the QP
    ``(P, q, A, l, u)`` of each step that solves one is recorded with its iterations;
(b) the C export, compiled with ``cc -std=c99 -O2`` (what the tests use; and ``-O3
    -march=native``) into a small harness that calls ``<name>_step`` on the recorded inputs,
    each call timed with ``clock_gettime(CLOCK_MONOTONIC)``, the sequence repeated from reset;
    its iterations per step are read back (``<name>_last_iterations``);
(c) DAQP (Arnstrom, Bemporad & Axehill, IEEE TAC 67(8), 2022; ``pip install daqp``, a
    benchmark peer, not a dependency) on the same QPs, called from Python: the call's wall
    time and DAQP's own ``solve_time`` and iterations, cold and warm-started from our last
    sample's active set; the input rows and the slack's sign are given to it as simple
    bounds, the stroke rows as general ones. Its solutions are compared with ours.

Also timed: the compiled solver alone (:func:`tlw.design.mpc_qp.solve_dual_active_set`)
called from Python on the same QPs in their order, warm-started as the controller does (and
cold, for the iteration counts), the peer of (c) on equal terms; and the float variant's
command difference from the double one on the same inputs.

``python benchmarks/bench_mpc_export.py`` prints the JSON record (about a minute).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tlw.design.catalogue import build_controller
from tlw.design.mpc_qp import STROKE_UNIT_M, active_set_workspace, solve_dual_active_set
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.export.c_mpc import write_mpc_c
from tlw.export.provenance import Provenance
from tlw.plant import load_params

REPEATS_C = 30          # the C harness runs each 10,000-sample sequence this many times
REPEATS_QP = 20         # each recorded QP is solved this many times by DAQP and by ours
SCENARIOS = {
    "force step -6000 N (voltage limit)": Scenario(duration_s=10.0, step_m=0.0,
                                                   force_step_N=-6000.0, force_step_time_s=1.0),
    "step onto the stroke limit (stroke rows)": Scenario(duration_s=10.0, step_m=-0.7,
                                                          step_time_s=0.2),
}
TARGETS = {"c_median_us_constrained": 20.0, "c_vs_daqp": 1.0, "online_vs_daqp": 1.5}

_HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "NAME.h"

/* argv: inputs (n, then n x 4 doubles), repeats, times out (n x repeats ns), commands,
   statuses and iterations out */
int main(int argc, char** argv)
{
    FILE* f = fopen(argv[1], "rb");
    int n, rep, k, j;
    double* in;
    static NAME_state s;
    struct timespec t0, t1;
    long long* ns;
    double* cmd;
    int* st;
    int* its;
    if (argc < 5 || !f || fread(&n, sizeof n, 1, f) != 1) return 1;
    in = malloc(sizeof(double) * 4 * (size_t)n);
    if (fread(in, sizeof(double), 4 * (size_t)n, f) != 4 * (size_t)n) return 1;
    fclose(f);
    rep = atoi(argv[2]);
    ns = malloc(sizeof(long long) * (size_t)n * (size_t)rep);
    cmd = malloc(sizeof(double) * (size_t)n);
    st = malloc(sizeof(int) * (size_t)n);
    its = malloc(sizeof(int) * (size_t)n);
    NAME_init(&s);
    for (j = 0; j < rep; ++j) {
        NAME_reset(&s);
        for (k = 0; k < n; ++k) {
            const double* x = in + 4 * k;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            cmd[k] = NAME_step(&s, x[0], x[1], x[2], x[3]);
            clock_gettime(CLOCK_MONOTONIC, &t1);
            ns[(size_t)j * n + k] = (t1.tv_sec - t0.tv_sec) * 1000000000LL
                                    + (t1.tv_nsec - t0.tv_nsec);
            st[k] = NAME_last_status(&s) + 10 * NAME_last_fallback(&s);
            its[k] = NAME_last_iterations(&s);
        }
    }
    f = fopen(argv[3], "wb");
    fwrite(ns, sizeof(long long), (size_t)n * rep, f);
    fclose(f);
    f = fopen(argv[4], "wb");
    fwrite(cmd, sizeof(double), (size_t)n, f);
    fwrite(st, sizeof(int), (size_t)n, f);
    fwrite(its, sizeof(int), (size_t)n, f);
    fclose(f);
    return 0;
}
"""


def _stats_us(seconds) -> dict:
    t = np.asarray(seconds, float) * 1e6
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "max_us": float(t.max()), "n": int(t.size)}


def _full_p(ctl) -> np.ndarray:
    nh = ctl.horizon
    nv = ctl._a_qp.shape[1]
    p = np.zeros((nv, nv))
    p[:nh, :nh] = 2.0 * ctl.qp_.h
    if nv > nh:
        p[nh, nh] = 2.0 * ctl.slack_weights[1] * STROKE_UNIT_M ** 2
    return p


def _replay_python(ctl, res):
    """Per-step times [s], commands, statuses and the QPs of the solved steps: (q, l, u, our
    solution, active set, sample, iterations)."""
    ctl.reset()
    times, cmds, qps = [], [], []
    for k, (r, y) in enumerate(zip(res.reference_m.tolist(), res.measured.tolist())):
        t0 = time.perf_counter()
        u = ctl.step(r, y)
        times.append(time.perf_counter() - t0)
        cmds.append(u)
        if ctl.status_log_[-1] == "solved":
            qps.append((ctl._q_qp.copy(), ctl._l.copy(), ctl._u.copy(), ctl._x_out.copy(),
                        ctl.active_set_, k, int(ctl._qp_state[1])))
    return np.array(times), np.array(cmds), list(ctl.status_log_), qps


def _build_harness(ctl, work: Path, name: str, precision: str,
                   flags: tuple[str, ...] = ("-O2",)) -> Path:
    prov = Provenance("controller mpc", ctl.sample_time_s)
    source = work / f"{name}.c"
    if not source.exists():
        _, source = write_mpc_c(ctl, work, name=name, provenance=prov, precision=precision)
    harness = work / f"{name}_harness.c"
    harness.write_text(_HARNESS.replace("NAME", name))
    exe = work / f"{name}_bench{''.join(flags).replace('=', '_')}"
    subprocess.run(["cc", "-std=c99", *flags, "-Wall", "-Wextra", "-Werror", "-pedantic", "-o",
                    str(exe), str(harness), str(source), "-lm"], check=True)
    return exe


def _run_harness(exe: Path, work: Path, res, repeats: int):
    n = res.time_s.size
    inputs = np.column_stack([res.reference_m, res.measured]).astype(float)
    path_in, path_t, path_u = work / "in.bin", work / "t.bin", work / "u.bin"
    with open(path_in, "wb") as f:
        f.write(np.int32(n).tobytes())
        f.write(np.ascontiguousarray(inputs).tobytes())
    subprocess.run([str(exe), str(path_in), str(repeats), str(path_t), str(path_u)], check=True)
    ns = np.fromfile(path_t, dtype=np.int64).reshape(repeats, n)
    raw = path_u.read_bytes()
    cmds = np.frombuffer(raw[:8 * n], dtype=np.float64)
    status = np.frombuffer(raw[8 * n:12 * n], dtype=np.int32)
    iterations = np.frombuffer(raw[12 * n:], dtype=np.int32)
    return ns * 1e-9, cmds, status, iterations


def _daqp_form(a: np.ndarray):
    """Split the rows into simple bounds (a unit row per variable) and general rows."""
    nv = a.shape[1]
    bound_row = np.full(nv, -1)
    for i, row in enumerate(a):
        nz = np.flatnonzero(row)
        if nz.size == 1 and row[nz[0]] == 1.0 and bound_row[nz[0]] < 0:
            bound_row[nz[0]] = i
    general = np.setdiff1d(np.arange(a.shape[0]), bound_row[bound_row >= 0])
    return bound_row, general


def _daqp_peer(p, a, qps):
    import daqp
    bound_row, general = _daqp_form(a)
    a_gen = np.ascontiguousarray(a[general])
    sense = np.zeros(a.shape[1] + general.size, dtype=np.intc)
    wall, own, diffs, exits, iters, least = [], [], [], [], [], []
    for q, lo, hi, x_ours, *_ in qps:
        bl = np.concatenate([np.where(bound_row >= 0, lo[np.maximum(bound_row, 0)], -np.inf),
                             lo[general]])
        bu = np.concatenate([np.where(bound_row >= 0, hi[np.maximum(bound_row, 0)], np.inf),
                             hi[general]])
        for _ in range(REPEATS_QP):
            t0 = time.perf_counter()
            x, _fval, exitflag, info = daqp.solve(p, q, a_gen, bu, bl, sense)
            wall.append(time.perf_counter() - t0)
            own.append(info["solve_time"])
        exits.append(int(exitflag))
        iters.append(int(info["iterations"]))
        least.append(min(own[-REPEATS_QP:]))
        diffs.append(float(np.max(np.abs(np.asarray(x) - x_ours))))
    # warm-started with the previous step's active set (sense: 1 active at the upper bound,
    # 3 at the lower one), as an online solver keeping its working set would run
    index = np.full(a.shape[0], -1)
    index[bound_row[bound_row >= 0]] = np.flatnonzero(bound_row >= 0)
    index[general] = a.shape[1] + np.arange(general.size)
    m = a.shape[0]
    warm, warm_wall, warm_diffs, warm_iters, warm_least, previous = [], [], [], [], [], ()
    for q, lo, hi, x_ours, active, *_ in qps:
        bl = np.concatenate([np.where(bound_row >= 0, lo[np.maximum(bound_row, 0)], -np.inf),
                             lo[general]])
        bu = np.concatenate([np.where(bound_row >= 0, hi[np.maximum(bound_row, 0)], np.inf),
                             hi[general]])
        start = np.zeros_like(sense)
        for j in previous:
            start[index[j % m]] = 3 if j < m else 1
        for _ in range(REPEATS_QP):
            s = start.copy()
            t0 = time.perf_counter()
            x, _fval, exitflag, info = daqp.solve(p, q, a_gen, bu, bl, s)
            warm_wall.append(time.perf_counter() - t0)
            warm.append(info["solve_time"])
        warm_diffs.append(float(np.max(np.abs(np.asarray(x) - x_ours))))
        warm_iters.append(int(info["iterations"]))
        warm_least.append(min(warm[-REPEATS_QP:]))
        previous = active
    return {"wall": _stats_us(wall), "solve_time": _stats_us(own),
            "wall_warm_started": _stats_us(warm_wall),
            "solve_time_warm_started": _stats_us(warm),
            # the least of the repeats per QP: the peer of the C step's least of repeats
            "solve_time_least_of_repeats_median_us": float(np.median(least) * 1e6),
            "solve_time_warm_started_least_of_repeats_median_us":
                float(np.median(warm_least) * 1e6),
            "iterations": _iteration_stats(iters),
            "iterations_warm_started": _iteration_stats(warm_iters),
            "max_abs_solution_difference_warm_started": float(max(warm_diffs)),
            "max_abs_solution_difference": float(max(diffs)),
            "solutions_within_1e-9": int(sum(d <= 1e-9 for d in diffs)), "qps": len(qps),
            "exitflags": sorted(set(exits)),
            "simple_bounds": int((bound_row >= 0).sum()), "general_rows": int(general.size)}


def _iteration_stats(iterations) -> dict:
    it = np.asarray(iterations, float)
    return {"median": float(np.median(it)), "mean": float(it.mean()),
            "p99": float(np.percentile(it, 99)), "max": int(it.max())}


def _ours_on_qps(ctl, qps):
    """Our solver called from Python on the QPs in their order, warm-started as the controller
    does (from the last solve's working set and factor when the QP before was the previous
    sample's, else cold): the times of ``REPEATS_QP`` passes; the iterations, warm and cold."""
    d = ctl._dense
    x = np.empty(d.p_inv.shape[0])
    max_iter = int(ctl.solver_settings["max_iter"])
    work, state = active_set_workspace(d)
    times, warm_iters, cold_iters = [], [], []
    for rep in range(REPEATS_QP):
        state[0], previous = 0, None
        for q, lo, hi, _, _, k, _ in qps:
            if previous != k - 1:
                state[0] = 0                      # a shortcut step between: a cold start
            t0 = time.perf_counter()
            solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi, max_iter,
                                  x, work, state)
            times.append(time.perf_counter() - t0)
            previous = k
            if rep == 0:
                warm_iters.append(int(state[1]))
    cold_work, cold_state = active_set_workspace(d)
    for q, lo, hi, *_ in qps:
        cold_state[0] = 0
        solve_dual_active_set(d.p_inv, d.normals, d.hn, d.gram, d.scale, q, lo, hi, max_iter, x,
                              cold_work, cold_state)
        cold_iters.append(int(cold_state[1]))
    return {**_stats_us(times), "iterations_warm_started": _iteration_stats(warm_iters),
            "iterations_cold": _iteration_stats(cold_iters)}


def bench_mpc_export() -> dict:
    if shutil.which("cc") is None:
        raise SystemExit("bench_mpc_export: no C compiler (cc) on PATH")
    params = load_params()
    dm = design_model_from_plant(params)
    ctl = build_controller("mpc", dm)
    p = _full_p(ctl)
    out = {"controller": "mpc (catalogue: margin-tuned, horizon 20)",
           "load_average_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
           "qp_size": ctl.describe()["qp_size"], "targets": TARGETS,
           "c_compile": "cc -std=c99 -O2 -Wall -Wextra -Werror -pedantic (and -O3 -march=native)",
           "scenarios": {}}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        exe = _build_harness(ctl, work, "bench_mpc", "double")
        exe_o3 = _build_harness(ctl, work, "bench_mpc", "double", ("-O3", "-march=native"))
        exe_f = _build_harness(ctl, work, "bench_mpc_f", "float")
        for key, scenario in SCENARIOS.items():
            res = run_closed_loop(ctl, params, scenario)
            _replay_python(ctl, res)                                    # warm-up
            t_py, u_py, log, qps = _replay_python(ctl, res)
            solved = np.array([s == "solved" for s in log])
            t_c, u_c, status_c, iters_c = _run_harness(exe, work, res, REPEATS_C)
            t_o3, _, _, _ = _run_harness(exe_o3, work, res, REPEATS_C)
            _, u_f, _, _ = _run_harness(exe_f, work, res, 1)
            iters_py = np.array([qp[6] for qp in qps])
            daqp = _daqp_peer(p, ctl._a_qp, qps)
            ours_qp = _ours_on_qps(ctl, qps)
            c_con = _stats_us(t_c[:, solved].ravel())
            online = _stats_us(t_py[solved])
            out["scenarios"][key] = {
                "steps": int(res.time_s.size), "qp_steps": int(solved.sum()),
                "status_agreement": bool(np.all((status_c == 1) == solved)),
                "iterations_agreement_c_vs_python": bool(np.array_equal(iters_c[solved],
                                                                        iters_py)),
                "online_iterations_warm_started": _iteration_stats(iters_py) if qps else None,
                "c_iterations_on_qp_steps": _iteration_stats(iters_c[solved]) if qps else None,
                "max_abs_du_c_vs_python_V": float(np.max(np.abs(u_c - u_py))),
                "max_abs_du_float_vs_double_V": float(np.max(np.abs(u_f - u_c))),
                "online_python_step_on_qp_steps": online,
                "online_python_step_all": _stats_us(t_py),
                "c_step_on_qp_steps": c_con,
                # the least of the repeats per step: what the step costs without the other
                # processes on the machine
                "c_step_on_qp_steps_least_of_repeats_median_us":
                    float(np.median(t_c[:, solved].min(axis=0)) * 1e6),
                "c_step_all": _stats_us(t_c.ravel()),
                "c_step_on_qp_steps_O3_march_native": _stats_us(t_o3[:, solved].ravel()),
                "our_solver_from_python": ours_qp,
                "daqp": daqp,
                "ratios": {
                    "c_median_vs_daqp_solve_time":
                        c_con["median_us"] / daqp["solve_time"]["median_us"],
                    "c_median_vs_daqp_warm_solve_time":
                        c_con["median_us"] / daqp["solve_time_warm_started"]["median_us"],
                    "c_vs_daqp_solve_time_least_of_repeats":
                        float(np.median(t_c[:, solved].min(axis=0)) * 1e6)
                        / daqp["solve_time_least_of_repeats_median_us"],
                    "c_vs_daqp_warm_solve_time_least_of_repeats":
                        float(np.median(t_c[:, solved].min(axis=0)) * 1e6)
                        / daqp["solve_time_warm_started_least_of_repeats_median_us"],
                    "online_median_vs_daqp_wall": online["median_us"] / daqp["wall"]["median_us"],
                    "online_median_vs_daqp_warm_wall":
                        online["median_us"] / daqp["wall_warm_started"]["median_us"],
                    "our_solver_vs_daqp_wall": ours_qp["median_us"] / daqp["wall"]["median_us"],
                    "our_solver_vs_daqp_warm_wall":
                        ours_qp["median_us"] / daqp["wall_warm_started"]["median_us"]},
                "active_set_size_max": max(len(q[4]) for q in qps) if qps else 0}
    return out


if __name__ == "__main__":
    record = bench_mpc_export()
    json.dump(record, sys.stdout, indent=1, allow_nan=False)
    print()

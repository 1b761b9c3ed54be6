"""A robustness study of 6 controllers x 50 scenarios (10 s each): local processes vs Dask.

The study: the first six controllers of the catalogue (pi, pid, statefb, lqr, deadbeat, mpc),
the nominal 10 mm step at 0.2 s over 10 s at 1 kHz on the nonlinear plant, and 50 scenarios:
nominal, the 32 corners of mass factor [0.5, 2], external force [-1000, 1000] N, supply
[0.9, 1.1]x, friction [0.5, 2]x and noise [0.5, 2]x, a 3-point mass grid and 14 Monte-Carlo
draws (seed 0): 300 closed-loop runs of 10,000 samples.

- figure: ``run_study(..., n_workers=2)`` on local processes, from a fresh pool (each worker
  designs its controllers once), into an empty work directory;
- peer: the same call with ``scheduler=`` a ``LocalCluster(n_workers=2, processes=True,
  threads_per_worker=1)`` that is already up (its start-up time is reported apart), also into
  an empty directory; the two runs tables must be identical.

``python benchmarks/bench_report.py`` prints the JSON record.
"""

from __future__ import annotations

import json
import os
import tempfile
import time

import pandas as pd

from tlw.design.runner import Scenario
from tlw.report.study import StudyDefinition, run_study

CONTROLLERS = ("pi", "pid", "statefb", "lqr", "deadbeat", "mpc")


def study_definition(duration_s: float = 10.0, n_montecarlo: int = 14) -> StudyDefinition:
    """The benchmark's study: 1 + 32 + 3 + ``n_montecarlo`` scenarios."""
    return StudyDefinition(
        controllers=CONTROLLERS,
        scenario=Scenario(duration_s=duration_s, step_m=0.01, step_time_s=0.2),
        ranges={"mass_factor": (0.5, 2.0), "external_force_N": (-1000.0, 1000.0),
                "supply_factor": (0.9, 1.1), "friction_factor": (0.5, 2.0),
                "noise_scale": (0.5, 2.0)},
        grid={"mass_factor": 3}, n_montecarlo=n_montecarlo, seed=0)


def bench_report(duration_s: float = 10.0, n_montecarlo: int = 14, with_dask: bool = True) -> dict:
    """Time the study on 2 local processes and on a 2-worker local Dask cluster."""
    d = study_definition(duration_s, n_montecarlo)
    with tempfile.TemporaryDirectory() as work:
        t0 = time.perf_counter()
        local = run_study(d, workdir=os.path.join(work, "local"), n_workers=2, progress=False)
        t_local = time.perf_counter() - t0
        os.environ["TLW_CLOSED_LOOP"] = "python"
        try:
            t0 = time.perf_counter()
            run_study(d, workdir=os.path.join(work, "python"), n_workers=2, progress=False)
            t_python = time.perf_counter() - t0
        finally:
            del os.environ["TLW_CLOSED_LOOP"]
        record = {"benchmark": "report_6_controllers_x_50_scenarios_10s", "unit": "s",
                  "figure": t_local, "python_path_figure": t_python, "runs": len(local.runs),
                  "scenarios": int(local.runs["scenario_id"].nunique()),
                  "diverged": int(local.runs["diverged"].sum()),
                  "cpu_count": os.cpu_count(),
                  "target": "local <= 10 s on 2 cores (python_path_figure: the same study "
                            "with every closed loop on the Python path); Dask 2 workers within "
                            "1.3x of local"}
        if with_dask:
            from dask.distributed import Client, LocalCluster
            t0 = time.perf_counter()
            with LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                              dashboard_address=None) as cluster, Client(cluster) as client:
                t_start = time.perf_counter() - t0
                t0 = time.perf_counter()
                remote = run_study(d, workdir=os.path.join(work, "dask"), scheduler=client,
                                   progress=False)
                t_dask = time.perf_counter() - t0
            try:
                pd.testing.assert_frame_equal(remote.runs, local.runs, check_exact=True)
                identical = True
            except AssertionError:
                identical = False
            record.update({"peer": "dask.distributed LocalCluster, 2 worker processes",
                           "peer_figure": t_dask, "ratio_peer_over_ours": t_dask / t_local,
                           "peer_cluster_startup_s": t_start, "identical_tables": identical})
    return record


if __name__ == "__main__":
    print(json.dumps(bench_report(), indent=1, allow_nan=False))

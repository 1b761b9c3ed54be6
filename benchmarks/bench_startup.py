"""Start-up cost of the command line: CPU time of short ``tlw`` commands beside bare Python.

    python benchmarks/bench_startup.py [--repeat 7]     # prints one JSON line per command

Each command runs ``repeat`` times as a fresh process (after one untimed run that compiles
the bytecode and fills the file cache); its CPU time is user + system of the child process
(``resource.getrusage(RUSAGE_CHILDREN)`` before and after), which depends less than the wall
time on what else the machine runs. Beside the ``tlw`` commands: ``python -c pass`` (the
interpreter) and ``python -c "import numpy"`` (the floor of any command that computes), so
that each record carries tlw's own share beyond numpy's import.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["bench_startup", "BEFORE_KINEMATICS_CPU_S", "TARGET_CPU_S"]

# CPU time [s] of `tlw kinematics --json` on this machine before the command line imported its
# dependencies lazily (every subcommand loaded control, scipy, pandas, matplotlib, numba ...).
BEFORE_KINEMATICS_CPU_S = (2.5, 2.9)
# What `tlw --help`, `--version` and `kinematics` may cost: at most 0.3 s of CPU each.
TARGET_CPU_S = 0.3

COMMANDS = {"python_pass": ["-c", "pass"],
            "python_import_numpy": ["-c", "import numpy"],
            "tlw_help": ["--help"],
            "tlw_version": ["--version"],
            "tlw_kinematics_json": ["kinematics", "--stroke", "2.0", "--json"]}


def _argv(name: str) -> list[str]:
    """The command as a user runs it: the installed ``tlw`` script beside this interpreter."""
    if name.startswith("python_"):
        return [sys.executable, *COMMANDS[name]]
    script = Path(sys.executable).with_name("tlw")
    head = [str(script)] if script.exists() else [sys.executable, "-m", "tlw.cli"]
    return head + COMMANDS[name]


def _run(argv: list[str]) -> tuple[float, float, int]:
    """(CPU s = user + sys of the child, wall s, exit status) of one run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall, proc.returncode


def _spread(x) -> dict:
    x = np.asarray(x, float)
    q1, q3 = np.percentile(x, [25, 75])
    return {"median": float(np.median(x)), "min": float(x.min()), "max": float(x.max()),
            "iqr": float(q3 - q1)}


def bench_startup(repeat: int = 7) -> list[dict]:
    """One record per command: CPU and wall time [s], median and spread of ``repeat`` runs,
    the commands interleaved so that each sees the same load."""
    cpu = {name: [] for name in COMMANDS}
    wall = {name: [] for name in COMMANDS}
    status = {}
    for name in COMMANDS:
        status[name] = _run(_argv(name))[2]                     # warm-up: bytecode, file cache
    for _ in range(repeat):
        for name in COMMANDS:
            c, w, rc = _run(_argv(name))
            cpu[name].append(c)
            wall[name].append(w)
            status[name] = max(status[name], rc)
    numpy_cpu = float(np.median(cpu["python_import_numpy"]))
    records = []
    for name in COMMANDS:
        c = _spread(cpu[name])
        rec = {"benchmark": f"startup_{name}", "unit": "s CPU (user + sys)", "figure": c["median"],
               "spread": c, "wall": _spread(wall[name]), "repeats": repeat,
               "command": " ".join([name.split("_")[0], *COMMANDS[name]]),
               "exit_status": status[name], "cores": os.cpu_count(),
               "load_average_1min": os.getloadavg()[0]}
        if name.startswith("tlw_"):
            rec["beyond_numpy_import"] = c["median"] - numpy_cpu
            rec["numpy_import"] = numpy_cpu
            rec["target_cpu_s"] = TARGET_CPU_S
            rec["meets_target"] = bool(c["median"] <= TARGET_CPU_S)
        if name == "tlw_kinematics_json":
            rec["before"] = {"figure_range": list(BEFORE_KINEMATICS_CPU_S),
                             "note": "before lazy imports, same machine (constant, not measured here)"}
            rec["ratio_before_over_now"] = float(np.mean(BEFORE_KINEMATICS_CPU_S)) / c["median"]
        records.append(rec)
    return records


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=7, help="timed runs per command (default 7)")
    args = ap.parse_args(argv)
    for rec in bench_startup(args.repeat):
        print(json.dumps(rec, allow_nan=False), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

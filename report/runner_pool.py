"""Running the (controller, scenario) tasks of a study: in process, on local processes, on Dask.

Each task designs its controller from the nominal design model (once per worker process,
cached; the design is deterministic, so every worker holds the same controller), runs a fresh
copy of it on the scenario's plant and writes one JSON file, atomically, into the work
directory: ``{controller}__{scenario_id}.json`` with the study's fingerprint, the runs-table
row (with the verdict of :func:`tlw.design.verdict.judge`: ``status``, ``verdict_passed``,
``verdict_failures``), the whole verdict and the trace of the run (at most
:data:`TRACE_POINTS` samples, every k-th; a run whose plant integration failed keeps the part
it ran, a non-finite stroke is null). A task whose file exists with the same fingerprint is
skipped, so that a study started again resumes; a file of another study (another
fingerprint) is an error.
The numbers go through the files in every mode (JSON keeps a float's repr exactly), so the
in-process, pool and Dask runs give identical tables.

With a plant FMU (:class:`tlw.plant.fmu_plant.FmuPlant`) its path and map travel in the
context and each worker process loads its own instance (cached for the study), which every
task of that worker steps in place of the built-in plant.

The design model travels to the workers as a cloudpickle blob (python-control's systems hold
lambdas that plain pickle refuses).

Local worker processes die with the process that started them: on Linux the kernel sends them
SIGKILL when it exits (``prctl(PR_SET_PDEATHSIG)``), elsewhere a watchdog thread in each
worker notices that its parent has gone. An interrupted study (Ctrl-C, SIGTERM) stops its
workers at once and removes their temporary files; the finished runs stay for a resume.
A Dask scheduler address is checked (``tcp://host:port``) and connected to with a short
timeout (:data:`CONNECT_TIMEOUT_S`), so that a wrong address fails in one line.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import re
import socket
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence, TextIO

import cloudpickle
import numpy as np

from tlw.design.base import Controller, DesignError
from tlw.design.catalogue import build_controller
from tlw.design.plant_model import DesignModel
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sweeps import inflated_mass_kg
from tlw.design.verdict import judge
from tlw.identify.greybox_params import unit_key
from tlw.plant.fmu_plant import FmuPlant
from tlw.plant.jsonio import dumps
from tlw.plant.atomic import atomic_write, remove_stale_temporaries
from tlw.plant.params import params_to_dict
from tlw.plant.validate import finite_or_none

from .scenarios import ScenarioSpec, StudyError, plant_for
from .verdicts import diverged_row, verdict_row
from .workers import die_with_parent

__all__ = ["FORMAT", "TRACE_POINTS", "METRIC_COLUMNS", "TaskContext", "Task", "Simulated",
           "ProgressBar", "model_token", "simulate", "run_task", "execute", "read_record",
           "design_controller", "CONNECT_TIMEOUT_S", "check_scheduler_address", "connect_scheduler"]

FORMAT = "tlw-study-run"
#: Most samples kept of a trace (every k-th sample; plots need no more).
TRACE_POINTS = 2000
#: runs-table metric column -> StepMetrics attribute
METRIC_COLUMNS = {"abs_offset_m": "abs_offset_m", "overshoot_percent": "overshoot_percent",
                  "rise_time_s": "rise_time_s", "settling_time_s": "settling_time_s",
                  "iae_m_s": "iae_m_s", "itae_m_s2": "itae_m_s2", "control_energy_V2_s": "control_energy_V2_s",
                  "saturation_time_s": "saturation_time_s"}

_MODELS: dict[str, DesignModel] = {}
_CONTROLLERS: dict[tuple[str, str], Controller] = {}
_FMUS: list[tuple[FmuPlant, FmuPlant]] = []     # (as sent, this process's loaded instance)


@dataclass(frozen=True, eq=False)
class TaskContext:
    """What every task of a study shares: the design model (cloudpickle, ``model_blob``), its
    ``token``, the nominal ``scenario``'s settings, the integrator tolerance ``rtol``, the
    study ``fingerprint`` and the plant FMU ``plant_fmu`` (None: the built-in plant)."""

    model_blob: bytes
    token: str
    scenario: dict
    rtol: float
    fingerprint: str
    plant_fmu: FmuPlant | None = None


@dataclass(frozen=True, eq=False)
class Task:
    controller: str
    spec: ScenarioSpec
    path: str


def model_token(dm: DesignModel) -> str:
    """A digest of what the design from ``dm`` depends on: the discrete system, sample time,
    operating stroke and the plant parameters."""
    h = hashlib.sha256()
    for m in (dm.sys_d.A, dm.sys_d.B, dm.sys_d.C, dm.sys_d.D):
        h.update(np.ascontiguousarray(m, dtype=float).tobytes())
    h.update(repr((dm.sample_time_s, dm.operating_stroke_m)).encode())
    h.update(json.dumps(params_to_dict(dm.params), sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def _model(ctx: TaskContext) -> DesignModel:
    if ctx.token not in _MODELS:
        # One study's model and controllers at a time: a worker that moves on to another
        # study drops the last one's, so the cache stays the size of one study's catalogue.
        _MODELS.clear()
        _CONTROLLERS.clear()
        _MODELS[ctx.token] = cloudpickle.loads(ctx.model_blob)
    return _MODELS[ctx.token]


def design_controller(ctx: TaskContext, name: str) -> Controller:
    """The controller ``name`` designed from the model of the context ``ctx``, cached in this
    process for the current study only (callers run a deep copy: the cached design is never
    stepped)."""
    key = (ctx.token, name)
    model = _model(ctx)
    if key not in _CONTROLLERS:
        _CONTROLLERS[key] = build_controller(name, model)
    return _CONTROLLERS[key]


def _plant_fmu(ctx: TaskContext) -> FmuPlant | None:
    """This process's instance of the context's FMU (one at a time, like the models)."""
    sent = ctx.plant_fmu
    if sent is None:
        return None
    for key, loaded in _FMUS:
        if key is sent or (key.path == sent.path and key.map == sent.map and key.guid == sent.guid):
            return loaded
    for _, loaded in _FMUS:
        loaded.close()
    _FMUS.clear()
    _FMUS.append((sent, sent))
    return sent


def _clean_verdict(verdict) -> dict[str, Any] | None:
    if verdict is None:
        return None
    out = verdict.to_dict()
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


@dataclass(frozen=True, eq=False)
class Simulated:
    """One (controller, scenario) run: the plant and scenario it ran on, the closed-loop result
    (None when the runner raised) and the plant failure message (None if there was none)."""

    plant: Any
    scenario: Scenario
    result: Any
    failure: str | None


def simulate(ctx: TaskContext, controller_name: str, spec: ScenarioSpec) -> Simulated:
    """Run a fresh copy of the controller ``controller_name`` designed from the model of
    ``ctx`` on the nonlinear plant of ``spec``: the same
    run, bit for bit, whenever and wherever it is repeated (seeded noise, fixed design)."""
    dm = _model(ctx)
    controller = copy.deepcopy(design_controller(ctx, controller_name))
    plant = plant_for(spec, dm.params)
    scenario = Scenario(**{**ctx.scenario, "seed": int(spec.seed)})
    fmu = _plant_fmu(ctx)
    try:
        result = run_closed_loop(controller, plant, scenario, rtol=ctx.rtol, plant_fmu=fmu)
        failure = result.settings.get("plant_failure")
    except DesignError as exc:      # a runner that raises when the integrator gives up
        result, failure = None, str(exc)
    return Simulated(plant, scenario, result, failure)


def run_task(task: Task, ctx: TaskContext) -> dict[str, Any]:
    """Run one (controller, scenario) ``task`` in the context ``ctx``, write its record file,
    return the record."""
    dm = _model(ctx)
    spec = task.spec
    t0 = time.perf_counter()
    sim = simulate(ctx, task.controller, spec)
    plant, scenario, result, failure = sim.plant, sim.scenario, sim.result, sim.failure
    cyl = plant.cylinder
    row: dict[str, Any] = {
        "controller": task.controller, "scenario_id": spec.scenario_id, "kind": spec.kind,
        "payload_kg": plant.load.payload_kg,
        "mass_factor": float(spec.values.get("mass_factor",
                                             inflated_mass_kg(plant) / inflated_mass_kg(dm.params))),
        "external_force_N": plant.load.external_force_N,
        "supply_pressure_Pa": plant.supply.supply_pressure_Pa,
        "coulomb_friction_N": cyl.coulomb_friction_N,
        "viscous_friction_N_s_per_m": cyl.viscous_friction_N_s_per_m,
        "noise_scale": float(spec.values.get("noise_scale", 1.0)), "seed": int(spec.seed)}
    has_run = result is not None and result.time_s.size >= 3
    verdict = judge(result) if has_run else None
    row.update(verdict_row(verdict) if verdict is not None
               else diverged_row(failure or "the run ended before it began"))
    complete = has_run and not failure and bool(np.all(np.isfinite(result.stroke_m)))
    if complete:
        m = result.step_metrics(step_time_s=scenario.step_time_s)
        row.update({c: finite_or_none(getattr(m, a)) for c, a in METRIC_COLUMNS.items()})
    else:
        row.update({c: None for c in METRIC_COLUMNS})
    trace = None
    if has_run:
        k = max(1, math.ceil(result.time_s.size / TRACE_POINTS))
        trace = {"time_s": result.time_s[::k].tolist(),
                 "stroke_m": [finite_or_none(v) for v in result.stroke_m[::k]],
                 "reference_m": result.reference_m[::k].tolist()}
    row["diverged"] = row["status"] == "diverged"
    row.update({f"identified_{unit_key(k)}": float(v) for k, v in spec.identified.items()})
    record = {"format": FORMAT, "fingerprint": ctx.fingerprint, "row": row, "trace": trace,
              "verdict": _clean_verdict(verdict), "elapsed_s": time.perf_counter() - t0}
    atomic_write(task.path, dumps(record), force=True)
    return record


def read_record(path: str | Path, fingerprint: str) -> dict[str, Any] | None:
    """The record of a finished task in the file ``path``, None if there is no (complete) file;
    StudyError for the file of another study (a ``fingerprint`` other than this one)."""
    try:
        record = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise StudyError(f"{path}: unreadable study result ({exc}); delete it to recompute") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise StudyError(f"{path}: expected a {FORMAT!r} file, got something else")
    if record.get("fingerprint") != fingerprint:
        raise StudyError(f"{path}: a result of another study (fingerprint "
                         f"{record.get('fingerprint')!r}, expected {fingerprint!r}); use an "
                         f"empty work directory")
    return record


class ProgressBar:
    """A text progress bar on a stream (default stderr): bar, done/total, percent, ETA.

    Redraws in place on a terminal (at most every 0.2 s); elsewhere writes a line per 10 %.
    ``total`` tasks; ``enabled=False`` draws nothing; ``label`` heads the bar, ``width`` is
    its length in characters.
    """

    def __init__(self, total: int, *, enabled: bool = True, stream: TextIO | None = None,
                 label: str = "study", width: int = 30) -> None:
        self.total, self.enabled, self.label, self.width = int(total), bool(enabled), label, width
        self.stream = sys.stderr if stream is None else stream
        self.done = 0
        self._t0 = time.perf_counter()
        self._last = -1.0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._decile = -1

    def _text(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(self.width * frac))
        elapsed = time.perf_counter() - self._t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        eta_s = "--:--" if not math.isfinite(eta) else f"{int(eta) // 60:02d}:{int(eta) % 60:02d}"
        return (f"{self.label} [{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} "
                f"{100 * frac:3.0f}% ETA {eta_s}")

    def update(self, n: int = 1) -> None:
        """Count ``n`` more tasks done and redraw."""
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if self._tty:
            if now - self._last >= 0.2 or self.done >= self.total:
                self.stream.write("\r" + self._text())
                self.stream.flush()
                self._last = now
        else:
            decile = int(10 * self.done / self.total) if self.total else 10
            if decile != self._decile:
                self.stream.write(self._text() + "\n")
                self.stream.flush()
                self._decile = decile

    def close(self) -> None:
        if self.enabled and self._tty:
            self.stream.write("\r" + self._text() + "\n")
            self.stream.flush()


def _run_local(tasks, ctx, bar):
    for task in tasks:
        run_task(task, ctx)
        bar.update()


def _stop_workers(pool: ProcessPoolExecutor, directories) -> None:
    """Kill the pool's workers now and remove the temporary files they leave."""
    processes = list(getattr(pool, "_processes", {}).values())
    for proc in processes:
        try:
            proc.kill()
        except (OSError, ValueError, AttributeError):
            pass
    for proc in processes:
        try:
            proc.join(5)
        except (OSError, ValueError, AttributeError):
            pass
    # Wait for the pool's own thread: with the workers dead it marks the pool broken and ends
    # at once; left running (wait=False) it may touch the closed pipes as the interpreter
    # exits (CPython gh-132969).
    pool.shutdown(wait=True, cancel_futures=True)
    pids = frozenset(p.pid for p in processes if p.pid is not None)
    for directory in directories:
        remove_stale_temporaries(directory, include_alive=pids)


def _run_pool(tasks, ctx, bar, n_workers):
    directories = sorted({str(Path(t.path).parent) for t in tasks})
    pool = ProcessPoolExecutor(max_workers=n_workers, initializer=die_with_parent,
                               initargs=(os.getpid(),))
    try:
        futures = [pool.submit(run_task, task, ctx) for task in tasks]
        for fut in as_completed(futures):
            fut.result()
            bar.update()
    except KeyboardInterrupt:
        # Ctrl-C or SIGTERM: stop at once; the finished runs stay on disk (a rerun resumes)
        _stop_workers(pool, directories)
        raise
    except BaseException:
        # a failed task: let the running ones finish (their runs are kept), drop the queued ones
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


#: Seconds to reach a Dask scheduler and to get its greeting.
CONNECT_TIMEOUT_S = 5.0
_ADDRESS = re.compile(r"(?P<scheme>tcp|tls)://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>\d{1,5})")


def check_scheduler_address(address: str) -> tuple[str, int]:
    """(host, port) of a ``tcp://host:port`` (or ``tls://``) scheduler address; StudyError
    otherwise."""
    match = _ADDRESS.fullmatch(str(address).strip())
    if match is None or not 0 < int(match.group("port")) < 65536:
        raise StudyError(f"--scheduler: expected an address tcp://HOST:PORT (e.g. "
                         f"tcp://127.0.0.1:8786), got {address!r}")
    return match.group("host").strip("[]"), int(match.group("port"))


def _probe(address: str, timeout_s: float) -> None:
    """Reach the scheduler and wait for the first bytes of its handshake (a Dask server
    speaks first), so that a closed port or another service fails within `timeout_s`."""
    host, port = check_scheduler_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            if address.startswith("tls://"):
                return                        # encrypted: the client's own timeout applies
            sock.settimeout(timeout_s)
            if not sock.recv(1):
                raise StudyError(f"--scheduler: {address} closed the connection; not a Dask "
                                 f"scheduler?")
    except socket.timeout:
        raise StudyError(f"--scheduler: {address} did not answer as a Dask scheduler within "
                         f"{timeout_s:g} s") from None
    except OSError as exc:
        raise StudyError(f"--scheduler: cannot connect to {address}: "
                         f"{exc.strerror or exc}") from None


def connect_scheduler(address: str, timeout_s: float = CONNECT_TIMEOUT_S):
    """A dask.distributed Client of the scheduler at `address`, or StudyError in one line
    within about `timeout_s` (bad address, nothing listening, not a scheduler)."""
    _probe(address, timeout_s)
    from dask.distributed import Client
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise StudyError(f"--scheduler: cannot connect to {address}: "
                         f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


def _run_dask(tasks, ctx, bar, scheduler):
    # dask.distributed is imported only for a study on a cluster (its import takes ~1 s).
    from dask.distributed import Client
    from dask.distributed import as_completed as dask_completed
    client = scheduler if isinstance(scheduler, Client) else connect_scheduler(scheduler)
    try:
        shared = client.scatter(ctx, broadcast=True)
        futures = client.map(run_task, tasks, ctx=shared, pure=False)
        for fut in dask_completed(futures):
            fut.result()
            bar.update()
    finally:
        if client is not scheduler:
            client.close()


def execute(tasks: Sequence[Task], ctx: TaskContext, *, n_workers: int | None = None,
            scheduler: Any = None, progress: bool = True,
            on_start: Callable[[int, int], None] | None = None) -> int:
    """Run the ``tasks`` whose record file is missing, in the context ``ctx``; return how many
    ran. ``progress`` draws a :class:`ProgressBar`; ``on_start(n_to_run, n_tasks)`` is called
    before the first task.

    ``scheduler``: a dask.distributed address or Client (then ``n_workers`` is ignored);
    otherwise ``n_workers`` local processes (default ``os.cpu_count()``; 1: in this process).
    """
    todo = [t for t in tasks if read_record(t.path, ctx.fingerprint) is None]
    bar = ProgressBar(len(tasks), enabled=progress)
    bar.done = len(tasks) - len(todo)
    if on_start is not None:
        on_start(len(todo), len(tasks))
    if todo:
        workers = (os.cpu_count() or 1) if n_workers is None else int(n_workers)
        if workers < 1:
            raise StudyError(f"n_workers: expected a positive number of processes, got {n_workers}")
        if scheduler is not None:
            _run_dask(todo, ctx, bar, scheduler)
        elif workers == 1 or len(todo) == 1:
            _run_local(todo, ctx, bar)
        else:
            _run_pool(todo, ctx, bar, min(workers, len(todo)))
    bar.close()
    return len(todo)

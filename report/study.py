"""A robustness study: every controller, designed once at the nominal model, over many plants.

>>> d = StudyDefinition(controllers=("pi",), ranges={"mass_factor": (0.5, 2.0)},
...                     grid={}, n_montecarlo=2, seed=1)
>>> [s.scenario_id for s in scenarios(d)]
['nominal', 'corner-00', 'corner-01', 'mc-000', 'mc-001']

:func:`run_study` designs the controllers from the design model (the nominal plant by
default), runs each unchanged on each scenario's nonlinear plant (:mod:`tlw.report.scenarios`)
in parallel (:mod:`tlw.report.runner_pool`: local processes, or a Dask cluster), keeps one
result file per run in ``workdir`` (a rerun resumes) and returns a :class:`StudyResult`: the
runs table with the verdict of every run (:func:`tlw.design.verdict.judge`), traces of the
nominal and corner runs and of each controller's worst runs over the whole study
(:mod:`tlw.report.verdicts`), the worst run of each controller repeated and recorded as
stand data (:mod:`tlw.report.worst`), the nominal loops' margins, and the settings
(definition, seeds, parameter values, the identified-parameter distribution and its
rejections, software versions, assumptions). The same definition and model give the same
numbers, in every execution mode.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import cloudpickle
import control
import numpy as np
import pandas as pd
import scipy

import tlw
from tlw.design.evaluate import controller_margins
from tlw.design.verification import verify_on_plant
from tlw.design.plant_model import DesignModel, design_model_from_plant
from tlw.design.verdict import judge
from tlw.plant.frozen_mapping import FrozenMapping
from tlw.plant.fmu_plant import MARGINS_NOTE as FMU_MARGINS_NOTE, FmuPlant
from tlw.plant.jsonio import dumps
from tlw.plant.atomic import remove_stale_temporaries
from tlw.plant.params import load_params, params_to_dict

from .runner_pool import (METRIC_COLUMNS, Task, TaskContext, design_controller, execute,
                          model_token, read_record, simulate)
from .scenarios import (DEFAULT_RANGES, MAX_VARIED, RANGE_KEYS, ScenarioSpec, StudyDefinition,
                        StudyError, identified_distribution, plant_for, scenarios)
from .verdicts import VERDICT_COLUMNS, failed_runs, verdict_counts, worst_runs
from .worst import stand_record

__all__ = ["RUN_COLUMNS", "N_WORST_TRACES", "StudyResult", "run_study", "StudyDefinition", "ScenarioSpec",
           "StudyError", "scenarios", "plant_for", "RANGE_KEYS", "MAX_VARIED", "DEFAULT_RANGES"]

#: The columns of ``StudyResult.runs`` (identified draws follow as ``identified_<name>_<unit>``).
RUN_COLUMNS = ("controller", "scenario_id", "kind", "payload_kg", "mass_factor",
               "external_force_N", "supply_pressure_Pa", "coulomb_friction_N",
               "viscous_friction_N_s_per_m", "noise_scale", "seed", *METRIC_COLUMNS, "diverged",
               *VERDICT_COLUMNS)
#: How many worst runs of each controller keep their trace in ``StudyResult.traces``.
N_WORST_TRACES = 3

ASSUMPTIONS = (
    "Each controller is designed once from the nominal design model and runs unchanged on "
    "every scenario's nonlinear plant (no redesign per scenario).",
    "The load mass varies the inflated mass on the stroke at mid-stroke (payload at D, or the "
    "link inertia below the nominal mass); the external force is a static rod force.",
    "Scenarios: the nominal plant, all corners of the box of varied quantities, a grid, and "
    "Monte-Carlo draws uniform in the box (plus the identified parameters of a grey-box model "
    "file drawn from their estimated distribution in the log scale the fit estimated it in, "
    "draws the plant refuses rejected and drawn again, a bounded number of times).",
    "Each scenario has its own measurement-noise seed; the noise sigmas scale with noise_scale.",
    "Every run gets the verdict of tlw.design.verdict.judge on its trajectory (settled, "
    "limit_cycle, end_stop, diverged, not_settled; passed only when settled without command "
    "chatter or end-stop contact); 'diverged' is that verdict, and a run whose plant "
    "integration failed has NaN metrics.",
    "The worst runs of a controller are taken over every run (nominal, corners, grid, Monte "
    "Carlo): the most severe verdict first, then failed before passed, then the largest IAE.",
    "Margins are those of the nominal linear loop broken at the plant input, for controllers "
    "with a linear law; None otherwise.",
)


def _clean(obj):
    """JSON-safe: NaN -> None, +-inf -> "inf"/"-inf", numpy scalars and arrays -> Python."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else (None if math.isnan(x) else ("inf" if x > 0 else "-inf"))
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def _unclean(obj):
    if isinstance(obj, dict):
        return {k: _unclean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unclean(v) for v in obj]
    if obj in ("inf", "-inf"):
        return float(obj)
    return obj


@dataclass(frozen=True, eq=False)
class StudyResult:
    """The outcome of a study (the shared schema of the report helpers).

    Attributes
    ----------
    runs : DataFrame
        One row per (controller, scenario), columns :data:`RUN_COLUMNS` (SI units in the
        names; metrics NaN for a diverged run), controllers in the definition's order, then
        the scenarios in :func:`scenarios` order.
    traces : mapping controller -> list of (scenario_id, time_s, stroke_m, reference_m)
        The nominal and corner runs and the controller's :data:`N_WORST_TRACES` worst runs
        of the whole study (arrays (n,), every k-th sample, [s] and [m]), in study order.
    margins : mapping controller -> dict or None
        :meth:`tlw.design.metrics.Margins.to_dict` of the nominal loop, None without a linear law.
    settings : mapping
        ``definition``, ``seeds``, ``params``, ``design_model``, ``rtol``, ``versions``,
        ``assumptions``, ``controllers`` (their ``describe()``), ``identified`` (the drawn
        distribution and its rejections, None without a model file), ``worst_runs`` and
        ``execution`` (timing).
    worst : mapping controller -> list of scenario ids
        The worst runs of each controller over every run, worst first
        (:func:`tlw.report.verdicts.worst_runs`).
    worst_records : mapping controller -> StandData
        The worst run of each controller repeated and recorded as the stand would have
        (:func:`tlw.report.worst.stand_record`); not part of the JSON (empty after
        :meth:`from_json`).
    plant_verification : mapping controller -> PlantVerification
        The controller's linear law on the plant's linearisations
        (:func:`tlw.design.verification.verify_on_plant`), for the report's loop views;
        controllers without a linear law are absent. In the JSON as ``to_dict()``; empty after
        :meth:`from_json`.
    """

    runs: pd.DataFrame
    traces: Mapping[str, list]
    margins: Mapping[str, dict | None]
    settings: Mapping[str, Any]
    worst: Mapping[str, list] = field(default_factory=dict)
    worst_records: Mapping[str, Any] = field(default_factory=dict)
    plant_verification: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.runs, pd.DataFrame):
            raise StudyError(f"runs: expected a DataFrame, got {type(self.runs).__name__}")
        missing = [c for c in ("controller", "scenario_id") if c not in self.runs]
        if missing:
            raise StudyError(f"runs: expected the columns {missing}")
        for name in ("traces", "margins", "settings", "worst", "worst_records",
                     "plant_verification"):
            object.__setattr__(self, name, FrozenMapping(dict(getattr(self, name))))

    @property
    def controllers(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.runs["controller"].astype(str)))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (NaN -> null, inf -> "inf")."""
        runs = self.runs.astype(object).where(self.runs.notna(), None)
        return {"format": "tlw-study", "version": 1,
                "runs": _clean(runs.to_dict(orient="records")),
                "traces": {c: [{"scenario_id": sid, "time_s": _clean(t), "stroke_m": _clean(y),
                                "reference_m": _clean(r)} for sid, t, y, r in tr]
                           for c, tr in self.traces.items()},
                "margins": _clean(dict(self.margins)), "settings": _clean(dict(self.settings)),
                "worst": {c: list(v) for c, v in self.worst.items()},
                "plant_verification": _clean({c: v.to_dict()
                                              for c, v in self.plant_verification.items()}),
                "verdicts": _clean(verdict_counts(self.runs).to_dict(orient="records")),
                "failures": _clean(failed_runs(self.runs).to_dict(orient="records"))}

    def to_json(self, indent: int | None = None) -> str:
        """The whole result as JSON text (see :meth:`to_dict`), indented by ``indent`` spaces
        (default one line)."""
        return dumps(self.to_dict(), indent=indent)

    def to_csv(self) -> str:
        """The runs table as CSV text (floats at full precision, NaN as an empty field)."""
        return self.runs.to_csv(index=False, float_format="%.17g", lineterminator="\n")

    @classmethod
    def from_json(cls, text: str) -> "StudyResult":
        """The inverse of :meth:`to_json`: the result from the JSON ``text``."""
        data = json.loads(text)
        if not isinstance(data, dict) or data.get("format") != "tlw-study":
            raise StudyError("study JSON: expected a 'tlw-study' document")
        runs = pd.DataFrame(data["runs"])
        for col in METRIC_COLUMNS:
            if col in runs:
                runs[col] = pd.to_numeric(runs[col]).astype(float)
        traces = {c: [(d["scenario_id"], np.array(d["time_s"], float), np.array(d["stroke_m"], float),
                       np.array(d["reference_m"], float)) for d in tr]
                  for c, tr in data["traces"].items()}
        for col in ("diverged", "verdict_passed"):
            if col in runs:
                runs[col] = runs[col].astype(bool)
        return cls(runs, traces, _unclean(data["margins"]), data["settings"],
                   data.get("worst") or {})


def _same(a, b) -> bool:
    a, b = (math.nan if v is None else float(v) for v in (a, b))
    return a == b or (math.isnan(a) and math.isnan(b))


def _repeat_worst(ctx: TaskContext, name: str, candidates: list[ScenarioSpec],
                  runs: pd.DataFrame) -> tuple[dict, Any]:
    """Repeat the worst run of a controller that leaves a trajectory (the first candidate
    unless the runner raised on it) and record it; (info, StandData or None)."""
    info: dict[str, Any] = {"scenario_id": None, "without_trajectory": []}
    for spec in candidates:
        row = runs.loc[(runs["controller"] == name) & (runs["scenario_id"] == spec.scenario_id)].iloc[0]
        sim = simulate(ctx, name, spec)
        if sim.result is None or sim.result.time_s.size < 3:
            info["without_trajectory"].append(spec.scenario_id)
            continue
        verdict = judge(sim.result)
        complete = not sim.failure and bool(np.all(np.isfinite(sim.result.stroke_m)))
        iae = sim.result.step_metrics(step_time_s=sim.scenario.step_time_s).iae_m_s if complete else None
        reproduced = verdict.status == row["status"] and _same(iae, row["iae_m_s"])
        meta = {"controller": name, "scenario_id": spec.scenario_id, "kind": spec.kind,
                "scenario_values": dict(spec.values), "identified": dict(spec.identified),
                "status": verdict.status, "verdict": verdict.to_dict(),
                "reproduced": bool(reproduced), "study_fingerprint": ctx.fingerprint}
        info.update({"scenario_id": spec.scenario_id, "status": verdict.status,
                     "reproduced": bool(reproduced)})
        return info, stand_record(sim.result, sim.plant, meta)
    return info, None


def _margins(controller, dm: DesignModel) -> dict | None:
    m = controller_margins(controller, dm)
    return None if m is None else _unclean(_clean(m))


def _versions() -> dict[str, str]:
    return {"python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "control": control.__version__,
            "pandas": pd.__version__, "tlw": tlw.__version__}


def _fingerprint(definition: StudyDefinition, token: str, rtol: float,
                 plant: dict | None = None) -> str:
    fields = {"definition": definition.to_dict(), "model": token, "rtol": rtol, "format": 2}
    if plant is not None:              # the built-in plant's studies keep their fingerprints
        fields["plant_fmu"] = plant
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_study(definition: StudyDefinition, *, design_model: DesignModel | None = None,
              workdir: str | Path | None = None, n_workers: int | None = None,
              scheduler: Any = None, progress: bool = True, rtol: float = 1e-7,
              keep_worst: bool = True, plant_fmu: FmuPlant | None = None) -> StudyResult:
    """Run a robustness study (see the module docstring).

    Parameters
    ----------
    definition : StudyDefinition
    design_model : DesignModel or None
        The nominal model the controllers are designed from, whose ``params`` are the base
        plant of the scenarios; default the bundled plant's linearisation.
    workdir : path or None
        Directory of the per-run result files (created); a rerun skips the runs whose file
        exists (resume). None: a temporary directory, removed afterwards.
    n_workers : int or None
        Local worker processes (default ``os.cpu_count()``; 1 runs in this process).
    scheduler : str, dask.distributed.Client or None
        Run the tasks on that Dask cluster instead (identical results).
    progress : bool
        A progress bar on stderr.
    rtol : float
        Relative tolerance of the plant integrator.
    keep_worst : bool
        Repeat the worst run of each controller here and keep it as a stand-data record
        (``StudyResult.worst_records``); one more run per controller.
    plant_fmu : FmuPlant or None
        Run every scenario on this FMU (at the scenario's parameters, through its map; each
        worker loads its own instance) instead of the built-in plant. A scenario that varies
        a parameter the map does not carry is refused before any run. The margins and the
        plant verification stay on the built-in plant's linearisation.
    """
    if not isinstance(definition, StudyDefinition):
        raise StudyError(f"definition: expected a StudyDefinition, got {type(definition).__name__}")
    t_start = time.perf_counter()
    dm = design_model_from_plant(load_params()) if design_model is None else design_model
    if not isinstance(dm, DesignModel):
        raise StudyError(f"design_model: expected a DesignModel, got {type(dm).__name__}")
    dist = identified_distribution(definition) if definition.n_montecarlo else None
    specs = scenarios(definition, distribution=dist)
    token = model_token(dm)
    scenario = definition.scenario.settings()
    scenario.pop("reference")
    fmu_info = None
    if plant_fmu is not None:
        if not isinstance(plant_fmu, FmuPlant):
            raise StudyError(f"plant_fmu: expected an FmuPlant, got {type(plant_fmu).__name__}")
        for spec in specs:
            plant_fmu.check_params(plant_for(spec, dm.params), dm.params)
        fmu_info = {k: v for k, v in plant_fmu.describe().items() if k != "file"}
    ctx = TaskContext(cloudpickle.dumps(dm), token, scenario, float(rtol),
                      _fingerprint(definition, token, float(rtol), fmu_info), plant_fmu)
    # Designed here once: for the margins, and cached for in-process (and forked) workers.
    designed = {name: design_controller(ctx, name) for name in definition.controllers}
    margins = {name: _margins(c, dm) for name, c in designed.items()}
    verified = {name: verify_on_plant(c, dm.params, design_model=dm, name=name)
                for name, c in designed.items() if c.measurement_law() is not None}
    tmp = tempfile.TemporaryDirectory(prefix="tlw-study-") if workdir is None else None
    try:
        root = Path(tmp.name if tmp else workdir)
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StudyError(f"workdir: cannot create {root} ({exc.strerror})") from None
        remove_stale_temporaries(root)          # of a run that was killed: never read, removed
        tasks = [Task(name, spec, str(root / f"{name}__{spec.scenario_id}.json"))
                 for spec in specs for name in definition.controllers]
        n_run = execute(tasks, ctx, n_workers=n_workers, scheduler=scheduler, progress=progress)
        records = {(t.controller, t.spec.scenario_id): read_record(t.path, ctx.fingerprint)
                   for t in tasks}
    finally:
        if tmp is not None:
            tmp.cleanup()
    rows, all_traces = [], {}
    for name in definition.controllers:
        for spec in specs:
            rec = records[(name, spec.scenario_id)]
            if rec is None:
                raise StudyError(f"{name} on {spec.scenario_id}: no result file after the run")
            rows.append(rec["row"])
            if rec["trace"] is not None:
                tr = rec["trace"]
                all_traces[(name, spec.scenario_id)] = (
                    spec.scenario_id, np.array(tr["time_s"], dtype=float),
                    np.array([math.nan if v is None else v for v in tr["stroke_m"]], dtype=float),
                    np.array(tr["reference_m"], dtype=float))
    runs = pd.DataFrame(rows)
    for col in METRIC_COLUMNS:
        runs[col] = pd.to_numeric(runs[col]).astype(float)
    for col in ("diverged", "verdict_passed"):
        runs[col] = runs[col].astype(bool)
    runs["seed"] = runs["seed"].astype(np.int64)
    extra = [c for c in runs.columns if c not in RUN_COLUMNS]
    runs = runs[[*RUN_COLUMNS, *extra]]
    worst = worst_runs(runs, N_WORST_TRACES)
    traces = {name: [all_traces[(name, s.scenario_id)] for s in specs
                     if (name, s.scenario_id) in all_traces
                     and (s.kind in ("nominal", "corner") or s.scenario_id in worst[name])]
              for name in definition.controllers}
    by_id = {s.scenario_id: s for s in specs}
    worst_records, worst_info = {}, {}
    if keep_worst:
        for name in definition.controllers:
            info, data = _repeat_worst(ctx, name, [by_id[sid] for sid in worst[name]], runs)
            worst_info[name] = info
            if data is not None:
                worst_records[name] = data
    settings = {
        "definition": definition.to_dict(),
        "seeds": {"study": definition.seed, "nominal_noise": int(definition.scenario.seed),
                  "scenarios": {s.scenario_id: s.seed for s in specs}},
        "scenarios": [s.to_dict() for s in specs],
        "params": params_to_dict(dm.params), "design_model": dm.source,
        "sample_time_s": dm.sample_time_s, "rtol": float(rtol), "versions": _versions(),
        "assumptions": list(ASSUMPTIONS) + ([FMU_MARGINS_NOTE] if plant_fmu is not None else []),
        "plant": "built-in" if fmu_info is None else {"fmu": plant_fmu.describe()},
        "controllers": {n: _clean(c.describe()) for n, c in designed.items()},
        "identified": None if dist is None else dist.describe(),
        "worst_runs": worst_info,
        "execution": {"mode": "dask" if scheduler is not None else
                      ("in-process" if n_workers == 1 else "processes"),
                      "n_runs": len(tasks), "n_computed": n_run, "n_reused": len(tasks) - n_run,
                      "elapsed_s": time.perf_counter() - t_start, "fingerprint": ctx.fingerprint},
    }
    return StudyResult(runs, traces, margins, settings, worst, worst_records, verified)

"""``tlw design``: design controllers, run them on the nonlinear plant, sweep the load, write
the controllers (JSON), the metrics (JSON, CSV) and the plots."""

from __future__ import annotations

import copyreg
import io
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import control
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from tlw.design.base import DesignError
from tlw.design.catalogue import CONTROLLER_NAMES
from tlw.design.evaluate import (evaluate_controller, matched_deadbeat_sweep, paper_findings,
                                 warm_start_sweep)
from tlw.design.plant_model import design_model_from_file, design_model_from_plant
from tlw.design.loopplots import plot_loop_views
from tlw.design.matfile import controller_mat_bytes, controller_mat_variables
from tlw.design.stepplots import plot_closed_loop, plot_step_overview
from tlw.identify.matfile import file_sha256
from tlw.plant.fmu_plant import MARGINS_NOTE as FMU_MARGINS_NOTE, FmuPlant
from tlw.plant.jsonio import dumps
from tlw.plant.atomic import atomic_write_group, check_output_path
from tlw.plant.params import load_params
from tlw.plant.plots import figure_png
from tlw.plant.standdata import write_stand_csv

__all__ = ["run_design"]

def _plot_sweep(evaluations) -> Figure:
    """IAE and overshoot against the load-mass factor, at most five controllers to a panel;
    a run that failed its verdict is marked with a cross."""
    names = list(evaluations)
    groups = [names[k:k + 5] for k in range(0, len(names), 5)]
    fig = Figure(figsize=(10.0, 3.4 * len(groups)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(groups), 2, squeeze=False))
    for row, group in zip(axes, groups):
        for i, name in enumerate(group):
            sweep = evaluations[name].mass_sweep
            failed = ~sweep["passed"].astype(bool).to_numpy()
            x = sweep["mass_factor"].to_numpy(float)
            for ax, key in zip(row, ("iae_m_s", "overshoot_percent")):
                y = pd.to_numeric(sweep[key], errors="coerce").to_numpy(float)
                ax.plot(x, y, "o-", color=f"C{i}", ms=3, lw=1.0, label=name)
                if failed.any():
                    ax.plot(x[failed], y[failed], "x", color="red", ms=8, mew=1.5,
                            label="failed run" if i == 0 else None)
        row[0].set_ylabel("IAE [m s]")
        row[1].set_ylabel("overshoot of the reference [%]")
        for ax in row:
            ax.set_xlabel("inflated mass / nominal [-]")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="x-small")
    return fig


def _csv(frame: pd.DataFrame) -> str:
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.8g")
    return buf.getvalue()


def _clean(obj):
    """JSON-able: numpy scalars and arrays to Python, NaN/inf to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _fmt(value, scale=1.0, spec=".3f", none="-") -> str:
    return none if value is None else format(scale * value, spec)


def _nominal_line(name: str, ev) -> str:
    m, v = ev.nominal_metrics, ev.nominal_verdict
    verdict = "PASS" if ev.passed else "FAIL"
    return (f"  {name:9s} {verdict}  nominal: {v.summary()}  (IAE {m['iae_m_s']:.3e} m s; "
            f"{sum(~ev.mass_sweep['passed'].astype(bool))}/{len(ev.mass_sweep)} mass-sweep and "
            f"{sum(~ev.force_sweep['passed'].astype(bool))}/{len(ev.force_sweep)} force runs failed)")


def _plant_line(ev) -> str | None:
    """The plant verification in one line: the worst margins over the plant's points."""
    pv = ev.plant_verification
    if pv is None:
        return None
    w = pv.worst()
    thin = sum(1 for p in pv.plant_points if p.failures)
    return (f"      on the plant ({len(pv.plant_points)} linearisations): worst |GM| "
            f"{w['gain_margin_dB']:.1f} dB, PM {w['phase_margin_deg']:.1f} deg, disk "
            f"{w['disk_margin']:.2f}, max |S| {w['peak_sensitivity']:.2f}; "
            + ("all meet the targets" if not thin else
               f"{thin} below the targets (design.json)"))


def _state_space(a, b, c, d, dt):
    return control.ss(a, b, c, d, dt)


def _transfer_function(num, den, dt):
    return control.tf(num, den, dt)


def _picklable_systems() -> None:
    """python-control's systems keep lambdas and do not pickle; the evaluations that come
    back from the worker processes carry them (loop transfers for the plots): send them by
    their matrices, for every StateSpace and TransferFunction class there is (subclasses
    included: copyreg matches exact types)."""
    def classes(base):
        out = [base]
        for sub in base.__subclasses__():
            out += classes(sub)
        return out
    for cls in classes(control.StateSpace):
        copyreg.pickle(cls, lambda s: (_state_space, (s.A, s.B, s.C, s.D, s.dt)))
    for cls in classes(control.TransferFunction):
        copyreg.pickle(cls, lambda s: (_transfer_function, (s.num, s.den, s.dt)))


def controller_figures(name: str, ev) -> dict[str, bytes]:
    """A design's own figures as PNG (drawn where it was evaluated, in parallel): the nominal
    run beside the mass with the largest IAE, and the loop views of the plant verification."""
    out = {}
    if ev.plant_verification is not None:
        out[f"{name}_loop_views.png"] = figure_png(plot_loop_views(ev.plant_verification))
    worst = max(ev.mass_results, key=lambda fr: fr[1].step_metrics().iae_m_s)
    out[f"{name}_nominal.png"] = figure_png(plot_closed_loop(
        [ev.nominal, worst[1]], ["nominal", f"mass x{worst[0]:g} (largest IAE)"],
        title=f"{name}: {ev.nominal_verdict.summary()}"))
    return out


def _evaluate_one(name: str, dm, plant_fmu=None):
    try:
        mat = {}                  # the MATLAB export of the design, taken before its first run
        ev = evaluate_controller(name, dm, on_design=lambda c: mat.update(
            controller_mat_variables(c, name=name)), plant_fmu=plant_fmu)
        outcome = (ev, controller_figures(name, ev), mat)
    except DesignError as exc:
        outcome = exc
    _picklable_systems()
    return name, outcome


def _warm_adaptive(name: str, dm, plant_fmu=None):
    try:
        return name, warm_start_sweep("adaptive", dm, plant_fmu=plant_fmu)
    except DesignError as exc:
        return name, exc


#: The task that adds the adaptive controller's warm start to the paper's finding (b).
WARM_ADAPTIVE = "adaptive (warm start)"


def _evaluate_all(names, dm, workers: int | None, progress, *, warm_adaptive: bool = False,
                  plant_fmu=None):
    """(name, ControllerEvaluation or DesignError) for each name, as they finish, and with
    ``warm_adaptive`` (WARM_ADAPTIVE, DataFrame or DesignError) too: in this process for one
    task or one worker, else on local worker processes (each task is seeded and independent,
    so the results do not depend on the number of workers)."""
    tasks = [(_evaluate_one, name) for name in names]
    if warm_adaptive:
        tasks.append((_warm_adaptive, WARM_ADAPTIVE))
    n = min(len(tasks), workers or os.cpu_count() or 1)
    if n <= 1:
        for fn, name in tasks:
            if progress:
                progress(f"designing and verifying {name} ..." if fn is _evaluate_one
                         else f"{name} over the mass sweep ...")
            yield fn(name, dm, plant_fmu)
        return
    if progress:
        progress(f"designing and verifying {', '.join(names)} on {n} processes ...")
    ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods()
                                      else "spawn")
    _picklable_systems()                       # the design model goes to the workers
    with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
        futures = [pool.submit(fn, name, dm, plant_fmu) for fn, name in tasks]
        for fut in as_completed(futures):
            name, outcome = fut.result()
            if progress:
                state = ("failed: " + str(outcome) if isinstance(outcome, DesignError)
                         else "done" if name == WARM_ADAPTIVE
                         else "passed" if outcome[0].passed else "FAILED its verification")
                progress(f"  {name} {state}")
            yield name, outcome


def gate_model(path: str, accept_risk: bool) -> list[str]:
    """The model gate (design/model_gate.py) for a linear model file; grey-box files pass."""
    from tlw.design.model_gate import check_model
    from tlw.identify.modelfile import load_model
    from tlw.identify.models import LinearModel
    loaded = load_model(path)
    if isinstance(loaded, LinearModel):
        return check_model(path, loaded, accept_risk=accept_risk)
    if loaded.settings.get("converged") is False:
        reason = f"{Path(path).name}: the grey-box fit did not converge (its estimates are not an optimum)"
        if not accept_risk:
            raise DesignError(f"model refused: {reason}; --accept-model-risk designs from it anyway")
        return [f"accepted at risk: {reason}"]
    return []


#: Bounds of ``--sample-time``: the stand samples at 1 kHz; the hydraulic poles reach about
#: 150 rad/s, which a controller slower than 10 Hz cannot follow.
MIN_SAMPLE_TIME_S = 1e-5
MAX_SAMPLE_TIME_S = 0.1


def run_design(controller: str, *, model: str | None, params_file: str | None,
               sample_time_s: float | None, out: Path, force: bool, gate: bool = True,
               progress=None, workers: int | None = None, accept_model_risk: bool = False,
               plant_fmu: str | None = None, fmu_map: str | None = None) -> dict:
    """Design, evaluate and write; ``summary["passed"]`` is False when a requested design
    failed its verification (the CLI then exits 1 unless ``gate`` is False). ``workers``:
    local processes for several designs (default: the machine's cores).

    Parameters
    ----------
    controller : str
        A controller of the catalogue, or "all".
    model : str or None
        Model file to design from; None: the plant's linearisation.
    params_file : str or None
        Plant parameter file; None: the paper's set.
    sample_time_s : float or None
        Controller sample time [s]; None: the stand's (or the model's).
    out : Path
        Output directory.
    force : bool
        Replace existing output files.
    gate : bool
        A failed verification makes the CLI exit 1.
    progress : callable or None
        ``progress(text)`` is told what is being done.
    workers : int or None
        Local processes for several designs.
    accept_model_risk : bool
        Design from a model the model gate would refuse (its warnings are kept).
    plant_fmu, fmu_map : str or None
        Run the closed loops on this FMU (through the map's TOML file; default the names of
        the workbench's own FMU) instead of the built-in plant; the plant verification's
        margins stay on the built-in plant's linearisation.
    """
    names = list(CONTROLLER_NAMES) if controller == "all" else [controller]
    unknown = [n for n in names if n not in CONTROLLER_NAMES]
    if unknown:
        raise DesignError(f"--controller: expected one of {[*CONTROLLER_NAMES, 'all']}, got {controller!r}")
    if sample_time_s is not None and not (np.isfinite(sample_time_s) and sample_time_s > 0):
        raise DesignError(f"--sample-time: expected a positive time [s], got {sample_time_s}")
    if sample_time_s is not None and not MIN_SAMPLE_TIME_S <= sample_time_s <= MAX_SAMPLE_TIME_S:
        raise DesignError(f"--sample-time: expected {MIN_SAMPLE_TIME_S:g} s to {MAX_SAMPLE_TIME_S:g} s "
                          f"(slower cannot follow the valve and pressure dynamics, faster would "
                          f"not fit the closed-loop runs in memory), got {sample_time_s:g} s")
    if workers is not None and workers < 1:
        raise DesignError(f"--workers: expected a positive number of processes, got {workers}")
    if fmu_map and not plant_fmu:
        raise DesignError("--fmu-map: expected --plant-fmu FILE with it")
    fmu = FmuPlant(plant_fmu, fmu_map) if plant_fmu else None      # checked before any design
    params = load_params(params_file)
    model_warnings = []
    if model:
        model_warnings = gate_model(model, accept_model_risk)
    dm = (design_model_from_file(model, params, sample_time_s=sample_time_s) if model
          else design_model_from_plant(params, sample_time_s=sample_time_s))
    targets = ([out / f"{n}.json" for n in names] + [out / f"{n}_nominal.csv" for n in names]
               + [out / f"{n}_nominal.png" for n in names]
               + [out / f"{n}_loop_views.png" for n in names] + [out / f"{n}.mat" for n in names]
               + [out / "design.json", out / "metrics.csv", out / "step_responses.png",
                  out / "load_mass.png"])
    out.mkdir(parents=True, exist_ok=True)
    for t in targets:
        check_output_path(t, force=force)
    t0 = time.perf_counter()
    evaluations, figures, warnings, design_failures = {}, {}, list(model_warnings), {}
    mat_variables = {}
    warm = None
    for name, outcome in _evaluate_all(names, dm, workers, progress,
                                       warm_adaptive=controller == "all" and "adaptive" in names,
                                       plant_fmu=fmu):
        if name == WARM_ADAPTIVE:
            warm = None if isinstance(outcome, DesignError) else outcome
            if warm is None:
                warnings.append(f"{WARM_ADAPTIVE}: {outcome}")
        elif isinstance(outcome, DesignError):
            if controller != "all":
                raise outcome
            design_failures[name] = str(outcome)   # one design failing does not stop the others
            warnings.append(f"{name}: design failed: {outcome}")
        else:
            evaluations[name], figures[name], mat_variables[name] = outcome
    evaluations = {n: evaluations[n] for n in names if n in evaluations}
    rows = []
    for name, ev in evaluations.items():
        rows.append({"controller": name, "case": "nominal", "mass_factor": 1.0, **ev.nominal_metrics})
        for _, r in ev.mass_sweep.iterrows():
            rows.append({"controller": name, "case": "load_mass", **{k: r[k] for k in r.index if not k.endswith("_change_percent")}})
        for _, r in ev.force_sweep.iterrows():
            rows.append({"controller": name, "case": "external_force", **{k: r[k] for k in r.index if not k.endswith("_change_percent")}})
        warnings += list(ev.warnings)
    findings = []
    if controller == "all":
        warm = warm if "adaptive" in evaluations else None
        matched = None
        if "deadbeat" in evaluations and "pi" in evaluations:
            if progress:
                progress("dead-beat slowed to the PI's speed over the mass sweep ...")
            matched = matched_deadbeat_sweep(evaluations["pi"], evaluations["deadbeat"], dm,
                                             plant_fmu=fmu)
        findings = paper_findings(evaluations, adaptive_warm=warm, deadbeat_matched=matched)
    elapsed = time.perf_counter() - t0
    passed = not design_failures and all(ev.passed for ev in evaluations.values())
    summary = {"design_model": dm.source, "design_model_notes": list(dm.notes),
               "sample_time_s": dm.sample_time_s, "elapsed_s": elapsed,
               "passed": passed, "gate": gate,
               "plant": "built-in" if fmu is None else {"fmu": fmu.describe(),
                                                        "margins": FMU_MARGINS_NOTE},
               "controllers": {n: {"description": ev.description, "passed": ev.passed,
                                   "failures": list(ev.failures),
                                   "nominal": ev.nominal_metrics,
                                   "nominal_verdict": ev.nominal_verdict.to_dict(),
                                   "design_model_margins": ev.margins,
                                   "plant_verification": (None if ev.plant_verification is None
                                                          else ev.plant_verification.to_dict()),
                                   "margins_over_draws": ev.robust_margins,
                                   "mass_sweep": ev.mass_sweep.to_dict(orient="list"),
                                   "force_sweep": ev.force_sweep.to_dict(orient="list"),
                                   "timings_s": ev.timings_s}
                               for n, ev in evaluations.items()},
               "design_failures": design_failures,
               "paper_findings": findings, "warnings": warnings}
    summary = _clean(summary)
    files = {}
    for name in evaluations:
        files[out / f"{name}.json"] = dumps({"format": "tlw-controller", "version": 1,
                                             **summary["controllers"][name], "name": name}, indent=1) + "\n"
        files[out / f"{name}.mat"] = controller_mat_bytes(
            mat_variables[name], source_model_sha256=file_sha256(model) if model else None)
    files[out / "design.json"] = dumps(summary, indent=1) + "\n"
    files[out / "metrics.csv"] = _csv(pd.DataFrame(rows))
    if evaluations:
        short = {n: ev.nominal_verdict.status.replace("_", " ") for n, ev in evaluations.items()}
        files[out / "step_responses.png"] = figure_png(plot_step_overview(
            {n: ev.nominal for n, ev in evaluations.items()}, verdicts=short))
        files[out / "load_mass.png"] = figure_png(_plot_sweep(evaluations))
        for name in evaluations:
            for fname, png in figures[name].items():
                files[out / fname] = png
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_group(files, force=force)
    csvs = []
    for name, ev in evaluations.items():
        csvs.append(write_stand_csv(out / f"{name}_nominal.csv", ev.nominal.to_stand_data(),
                                    force=force))
    lines = [f"designed from {dm.source}; sample time {dm.sample_time_s:g} s; {elapsed:.1f} s"]
    lines += [f"  model: {note}" for note in dm.notes]
    if fmu is not None:
        lines += [f"  plant: the FMU {fmu.path} ({fmu.model_name}; map {fmu.map.source})",
                  f"  {FMU_MARGINS_NOTE}"]
    for name, ev in evaluations.items():
        lines.append(_nominal_line(name, ev))
        if (plant := _plant_line(ev)) is not None:
            lines.append(plant)
        if ev.robust_margins:
            lines.append(f"      {ev.robust_margins.get('summary') or ev.robust_margins.get('error')}")
        for f in ev.failures[:3]:
            lines.append(f"      {f}")
        if len(ev.failures) > 3:
            lines.append(f"      ... and {len(ev.failures) - 3} more failures (design.json)")
    for name, why in design_failures.items():
        lines.append(f"  {name:9s} FAIL  design: {why}")
    for f in findings:
        verdict = {True: "holds", False: "does not hold", None: "undecided"}[f["holds"]]
        lines.append(f"  finding {f['claim']}: {verdict}")
    for w in warnings:
        if ": plant verification: " not in w:       # those are summarised per controller
            lines.append(f"  warning: {w}")
    if not passed:
        failed = [n for n, ev in evaluations.items() if not ev.passed] + list(design_failures)
        lines.append(f"verification FAILED for {', '.join(failed)}"
                     + ("" if gate else " (gate off: exit 0)"))
    lines.append(f"written to {out}")
    summary["text"] = "\n".join(lines)
    summary["files"] = [str(p) for p in files] + [str(p) for p in csvs]
    return summary

"""``tlw report``: a robustness study of the chosen controllers on the nonlinear plant, checked
against a specification, written as a self-contained HTML report with the JSON and CSV of
every run. Exit status 1 when the specification fails (a pipeline gate)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Sequence

from tlw.design.catalogue import CONTROLLER_NAMES
from tlw.design.plant_model import design_model_from_file, design_model_from_plant
from tlw.plant.fmu_plant import MARGINS_NOTE as FMU_MARGINS_NOTE, FmuPlant
from tlw.plant.jsonio import dumps
from tlw.plant.atomic import (atomic_write_group, check_output_path, ensure_directory,
                             remove_stale_temporaries)
from tlw.plant.params import load_params
from tlw.report.html import write_report
from tlw.report.runner_pool import check_scheduler_address, connect_scheduler
from tlw.report.scenarios import StudyDefinition, StudyError
from tlw.report.spec import Specification
from tlw.report.study import run_study
from tlw.report.worst import worst_file_name

__all__ = ["run_report", "DEFAULT_SPEC"]

DEFAULT_SPEC = "default_spec.toml"


def _spec(path: str | None) -> Specification:
    if path:
        return Specification.from_toml(path)
    import tomllib
    text = resources.files("tlw.report").joinpath(DEFAULT_SPEC).read_text("utf-8")
    return Specification.from_toml(tomllib.loads(text))


def run_report(*, study_file: str | None, spec_file: str | None, controllers: Sequence[str] | None,
               model: str | None, params_file: str | None, workdir: str | None, scheduler: str | None,
               workers: int | None, montecarlo: int | None, out: Path, force: bool,
               plant_fmu: str | None = None, fmu_map: str | None = None) -> dict:
    """``tlw report``: run a robustness study, check it against a specification, write the report.

    Parameters
    ----------
    study_file, spec_file : str or None
        Study definition and specification (TOML); None: the defaults.
    controllers : sequence of str or None
        Controllers to study, overriding the definition's.
    model : str or None
        Model file to design from (and, for a grey-box model, to draw from); None: the plant.
    params_file : str or None
        Plant parameter file; None: the paper's set.
    workdir : str or None
        Per-run results, kept for resuming; None: ``out/runs``.
    scheduler : str or None
        Address of a Dask distributed scheduler; None: local processes.
    workers : int or None
        Local processes; None: all cores.
    montecarlo : int or None
        Number of Monte-Carlo plants, overriding the definition's.
    out : Path
        Output directory.
    force : bool
        Replace existing output files.
    plant_fmu, fmu_map : str or None
        Run the study on this FMU (through the map's TOML file; default the names of the
        workbench's own FMU) instead of the built-in plant; margins stay on the built-in
        plant's linearisation.

    Returns
    -------
    dict
        Whether the specification passed, the report, the number of runs, the written files
        and the text for the terminal.
    """
    definition = StudyDefinition.from_toml(study_file) if study_file else StudyDefinition()
    changes = {}
    if controllers:
        unknown = [c for c in controllers if c not in CONTROLLER_NAMES]
        if unknown:
            raise StudyError(f"--controllers: unknown {unknown}; expected some of {list(CONTROLLER_NAMES)}")
        changes["controllers"] = tuple(controllers)
    if montecarlo is not None:
        changes["n_montecarlo"] = int(montecarlo)
    if model:
        changes["model_file"] = str(model)
    if changes:
        definition = StudyDefinition.from_dict({**definition.to_dict(), **changes})
    spec = _spec(spec_file)
    if workers is not None and workers < 1:
        raise StudyError(f"--workers: expected a positive number of processes, got {workers}")
    if scheduler is not None:
        check_scheduler_address(scheduler)
    if fmu_map and not plant_fmu:
        raise StudyError("--fmu-map: expected --plant-fmu FILE with it")
    fmu = FmuPlant(plant_fmu, fmu_map) if plant_fmu else None      # checked before any run
    params = load_params(params_file)
    ensure_directory(out)
    remove_stale_temporaries(out)           # of a run that was killed
    targets = [out / "report.html", out / "runs.csv", out / "runs.json", out / "spec.json"]
    for t in targets:
        check_output_path(t, force=force)
    client = connect_scheduler(scheduler) if scheduler is not None else None   # fail fast
    try:
        dm = design_model_from_file(model, params) if model else design_model_from_plant(params)
        study = run_study(definition, design_model=dm, workdir=workdir or (out / "runs"),
                          n_workers=workers, scheduler=client, progress=True, plant_fmu=fmu)
    finally:
        if client is not None:
            client.close()
    result = spec.check(study)
    write_report(out / "report.html", study, result, force=force)
    atomic_write_group({out / "runs.csv": study.to_csv(), out / "runs.json": study.to_json(),
                        out / "spec.json": dumps(result.to_dict(), indent=1) + "\n"},
                       force=force)
    worst = [str(out / worst_file_name(c)) for c in definition.controllers
             if (out / worst_file_name(c)).exists()]
    lines = [f"robustness report: {out / 'report.html'} ({len(study.runs)} runs); specification "
             f"{spec.name}: {'PASSED' if result.passed else 'FAILED'}"]
    if fmu is not None:
        lines += [f"  plant: the FMU {fmu.path} ({fmu.model_name}; map {fmu.map.source})",
                  f"  {FMU_MARGINS_NOTE}"]
    lines += result.summary().splitlines()[1:]
    lines.append(f"  worst run of each controller as stand data: {', '.join(worst)}")
    return {"passed": bool(result.passed), "report": str(out / "report.html"), "runs": len(study.runs),
            "files": [str(t) for t in targets] + worst, "text": "\n".join(lines)}

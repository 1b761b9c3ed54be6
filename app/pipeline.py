"""The main job, end to end on the bundled default: what ``tlw pipeline`` runs.

Reproduce the paper's Figs. 3, 5 and 6; simulate the stand's four identification experiments
(step, multisine, PRBS, APRBS) as stand data with plots; identify the plant from them (ARX and
the grey-box physical parameters, model files with covariance); design every controller from
the grey-box model and evaluate it on the nonlinear plant with the load sweep; and write the
robustness report (HTML, JSON, CSV) against the bundled specification.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from tlw.design_job import run_design
from tlw.identify_job import run_identify
from tlw.plant.jsonio import dumps
from tlw.plant.atomic import atomic_write
from tlw.plant.linearise import linearise
from tlw.plant.outputs import write_experiment, write_fig3, write_fig56
from tlw.plant.params import PlantParams
from tlw.report_job import run_report

__all__ = ["run_pipeline"]

EXPERIMENT_DURATION_S = 10.0


def _progress_printer():
    """``say(text)``: one line on stderr with the seconds since the job started (stdout is
    kept for the summary, or the JSON with ``--json``)."""
    start = time.monotonic()

    def say(text: str) -> None:
        print(f"tlw pipeline: [{time.monotonic() - start:5.0f} s] {text}", file=sys.stderr, flush=True)
    return say


def run_pipeline(params: PlantParams, out_dir: Path, *, force: bool = False, progress=None) -> dict:
    """Run the whole job for the plant ``params`` into ``out_dir``; returns a summary (also
    written as summary.json). Existing files are replaced only with ``force``.

    ``progress``: a ``callable(text)`` told what is being done, or None for the default, a line
    on stderr per stage with the elapsed time; ``False`` for silence.
    """
    say = _progress_printer() if progress is None else progress or (lambda text: None)
    out_dir.mkdir(parents=True, exist_ok=True)
    say("Fig. 3 (kinematics) and Figs. 5-6 (valve-voltage step) ...")
    summary = {"fig3": write_fig3(params, out_dir / "fig3", force=force),
               "fig56": write_fig56(params, out_dir / "fig56", force=force),
               "experiments": []}
    say("simulating the four stand experiments (step, multisine, PRBS, APRBS) ...")
    stand = out_dir / "stand"
    stand.mkdir(exist_ok=True)
    for seed, signal in enumerate(("step", "multisine", "prbs", "aprbs"), start=1):
        summary["experiments"].append(write_experiment(
            params, signal, EXPERIMENT_DURATION_S, stand / f"{signal}.csv", seed=seed, force=force))
    g = params.geometry
    mid = g.mid_stroke_m
    lm = linearise(params, mid, 1.0)
    summary["linearised_at"] = {"stroke_m": mid, "command_V": 1.0,
                                "poles_rad_per_s": [[float(p.real), float(p.imag)] for p in lm.ss.poles()]}
    csv = {e["signal"]: e["files"][0] for e in summary["experiments"]}
    models = out_dir / "models"
    models.mkdir(exist_ok=True)
    say("identifying ARX(4,4,1) from the PRBS record ...")
    summary["identify_arx"] = run_identify(
        [csv["prbs"]], structure="arx", order="4,4,1", validation=None, split=0.7,
        inputs=["command_V"], outputs=["stroke_m"], integrator=False, mapping=None, free=None,
        params_file=None, out=models / "arx.json", force=force, decimate=10)
    say("identifying the grey-box physical parameters from the step and PRBS records ...")
    summary["identify_greybox"] = run_identify(
        [csv["step"], csv["prbs"]], structure="greybox", order=None, validation=None, split=0.7,
        inputs=["command_V"], outputs=["stroke_m"], integrator=False, mapping=None,
        free="extend,retract,capacity,viscous_friction,coulomb_friction", params_file=None,
        out=models / "plant_greybox.json", force=force)
    model_file = str(models / "plant_greybox.json")
    say("designing every controller from the grey-box model and verifying it on the plant ...")
    summary["design"] = run_design("all", model=model_file, params_file=None, sample_time_s=None,
                                   out=out_dir / "design", force=force, progress=say)
    say("robustness report: PI, PID, LQR, MPC over the study and 10 Monte-Carlo draws ...")
    summary["report"] = run_report(study_file=None, spec_file=None, controllers=["pi", "pid", "lqr", "mpc"],
                                   model=model_file, params_file=None, workdir=None, scheduler=None,
                                   workers=None, montecarlo=10, out=out_dir / "report", force=force)
    path = out_dir / "summary.json"
    texts = {k: summary[k].pop("text", "") for k in ("identify_arx", "identify_greybox", "design", "report")}
    atomic_write(path, dumps(summary, indent=2) + "\n", force=force)
    lines = [f"pipeline finished; summary in {path}",
             f"  Fig. 3: {out_dir / 'fig3' / 'fig3.png'}",
             f"  Figs. 5-6: {out_dir / 'fig56' / 'fig5.png'}, {out_dir / 'fig56' / 'fig6.png'}",
             f"  stand data: {', '.join(e['files'][0] for e in summary['experiments'])}",
             f"  models: {models / 'arx.json'}, {model_file}",
             f"  controllers: {out_dir / 'design' / 'design.json'}",
             f"  robustness report: {summary['report']['report']} "
             f"({'specification passed' if summary['report']['passed'] else 'specification failed'})",
             "", texts["design"]]
    summary["text"] = "\n".join(lines)
    say("done")
    return summary

"""From stand data to verified controllers: every identified model, every controller.

    python -m tlw.identified_designs --out DIR [--workers N] [--force]

For each linear structure (ARX, OE, tf, ss, FRF fit) the model at the centred valve is
identified from the bundled sliding records (``data/sliding_*_payload0kg.csv``, two openings
per direction; ``tlw identify --hold``), and a grey-box model is fitted to the bundled large
records (step, multisine, PRBS at 0 kg) from parameters off by a factor 2-2.5 (valve edges,
capacities). Each of PI, PID, state feedback, LQR, dead-beat and MPC is designed from each
model and from the plant's own linearisation, and verified on the plant
(:func:`tlw.design.evaluate.evaluate_controller`: the plant's linearisations, the nominal
step, the 0.5x-2x load-mass sweep and the force disturbances). The figure of merit is the
worst IAE over the mass sweep against the same controller designed from the plant's
linearisation (at most 1.5x to pass).

Writes ``DIR/identified_designs.md`` (the table), ``DIR/identified_designs.json`` and the
model files; exits 1 if any design fails. The README's table is this command's output.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tlw.identify.greybox_params import unit_keyed
from tlw.plant.jsonio import dumps

__all__ = ["STRUCTURES", "CONTROLLERS", "identify_models", "evaluate_grid", "markdown_table", "main"]

DATA = Path(__file__).resolve().parents[1] / "data"
# structure -> tlw identify options (the small-signal orders: integrator, flow-pressure pole,
# hydraulic resonance; time-domain fits at 100 Hz)
STRUCTURES = {
    "arx": {"order": "4,4,1", "decimate": 10},
    "oe": {"order": "3,4,1", "integrator": True, "decimate": 10},
    "tf": {"order": "3,1", "integrator": True, "decimate": 10},
    "ss": {"order": "4", "decimate": 10, "feedthrough": False},
    "frf": {"order": "3,0", "integrator": True},
}
CONTROLLERS = ("pi", "pid", "statefb", "lqr", "deadbeat", "mpc")
IAE_RATIO_LIMIT = 1.5
# The grey-box start: the valve edges' resistances 2.5x off (extension up, retraction down)
# and the capacities doubled; free: both edge pairs and the (tied) capacity.
GREYBOX_FREE = ("extend", "retract", "capacity")


def _greybox_start(params):
    v, c = params.valve, params.chambers
    off = params.replace("valve", open_resistance_1_Pa_s2_per_m6=2.5 * v.open_resistance_1_Pa_s2_per_m6,
                         open_resistance_4_Pa_s2_per_m6=2.5 * v.open_resistance_4_Pa_s2_per_m6,
                         open_resistance_2_Pa_s2_per_m6=v.open_resistance_2_Pa_s2_per_m6 / 2.5,
                         open_resistance_3_Pa_s2_per_m6=v.open_resistance_3_Pa_s2_per_m6 / 2.5)
    return off.replace("chambers", capacity_1_m3_per_Pa=2.0 * c.capacity_1_m3_per_Pa,
                       capacity_2_m3_per_Pa=2.0 * c.capacity_2_m3_per_Pa)


def identify_models(out: Path, *, force: bool = False, greybox: bool = True, progress=print) -> dict[str, Path]:
    """The model files in ``out``: one hold model per linear structure, and (with ``greybox``)
    the grey-box model; existing files are replaced only with ``force``; ``progress(text)``
    is told what is being done."""
    from tlw.identify.modelfile import save_model
    from tlw.identify.workflow import fit_greybox_files
    from tlw.identify_job import run_identify
    from tlw.plant.params import load_params
    from tlw.plant.standdata import read_stand_csv
    files = [str(f) for f in sorted(DATA.glob("sliding_*_payload0kg.csv"))]
    models = {}
    for name, opts in STRUCTURES.items():
        path = out / f"{name}_hold.json"
        progress(f"identifying {name} at the centred valve from {len(files)} sliding records ...")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run_identify(files, structure=name, order=opts["order"], validation=None, split=0.7,
                         inputs=["command_V"], outputs=["stroke_m"], integrator=opts.get("integrator", False),
                         mapping=None, free=None, params_file=None, out=path, force=force,
                         decimate=opts.get("decimate", 1), feedthrough=opts.get("feedthrough", True),
                         hold=True)
        models[name] = path
    if greybox:
        progress("fitting the grey-box model from a start 2-2.5x off ...")
        records = [read_stand_csv(DATA / f"{s}_payload0kg.csv") for s in ("step", "multisine", "prbs")]
        model, fit = fit_greybox_files(records, _greybox_start(load_params()), GREYBOX_FREE)
        path = out / "greybox.json"
        save_model(path, model, figures={"estimates": unit_keyed(model.estimates),
                                         "std_errors": unit_keyed(model.std_errors),
                                         "converged": bool(fit.converged_),
                                         "warnings": list(fit.warnings_)}, force=force)
        models["greybox"] = path
    return models


def _evaluate(task):
    source, path, controller = task
    from tlw.design.base import DesignError
    from tlw.design.evaluate import evaluate_controller
    from tlw.design.plant_model import design_model_from_file, design_model_from_plant
    from tlw.plant.params import load_params
    params = load_params()
    try:
        dm = design_model_from_file(path, params) if path else design_model_from_plant(params)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ev = evaluate_controller(controller, dm)
    except DesignError as exc:
        return source, controller, {"passed": False, "error": str(exc)}
    iae = np.asarray(ev.mass_sweep["iae_m_s"], dtype=float)
    return source, controller, {
        "passed": bool(ev.passed), "failures": list(ev.failures)[:5], "n_failures": len(ev.failures),
        "worst_mass_sweep_iae_m_s": float(np.nanmax(iae)) if np.any(np.isfinite(iae)) else None,
        "nominal_status": ev.nominal_verdict.status if hasattr(ev, "nominal_verdict") else None}


def evaluate_grid(models: dict[str, Path], *, workers: int | None = None) -> dict:
    """{source: {controller: result}} for the plant's linearisation ("plant") and each model;
    with each result's IAE ratio against the plant's design and the pass/fail of the row.
    ``models`` are the model files by name; ``workers`` local processes (default all cores)."""
    tasks = [("plant", None, c) for c in CONTROLLERS]
    tasks += [(name, str(path), c) for name, path in models.items() for c in CONTROLLERS]
    n = min(len(tasks), workers or os.cpu_count() or 1)
    ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    grid: dict = {}
    if n <= 1:
        results = map(_evaluate, tasks)
    else:
        pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx)
        results = pool.map(_evaluate, tasks)
    for source, controller, result in results:
        grid.setdefault(source, {})[controller] = result
    for source, row in grid.items():
        for controller, result in row.items():
            base = grid["plant"][controller].get("worst_mass_sweep_iae_m_s")
            mine = result.get("worst_mass_sweep_iae_m_s")
            ratio = mine / base if (base and mine is not None) else None
            result["iae_ratio_to_plant_design"] = ratio
            result["accepted"] = bool(result["passed"] and ratio is not None and ratio <= IAE_RATIO_LIMIT)
    return grid


def markdown_table(grid: dict) -> str:
    """The ``grid`` of :func:`evaluate_grid` as a Markdown table: a row per model, a column per
    controller."""
    head = "| model | " + " | ".join(CONTROLLERS) + " |\n|---|" + "---|" * len(CONTROLLERS)
    rows = []
    for source, row in grid.items():
        cells = []
        for c in CONTROLLERS:
            r = row[c]
            if "error" in r:
                cells.append("design refused")
            else:
                ratio = r["iae_ratio_to_plant_design"]
                verdict = "PASS" if r["passed"] else "FAIL"
                cells.append(f"{verdict}, IAE x{ratio:.2f}" if ratio is not None and source != "plant"
                             else f"{verdict}, IAE {1e3 * r['worst_mass_sweep_iae_m_s']:.2f} mm s"
                             if r.get("worst_mass_sweep_iae_m_s") is not None else verdict)
        rows.append(f"| {source} | " + " | ".join(cells) + " |")
    return "\n".join([head, *rows])


def main(argv: list[str] | None = None) -> int:
    """Run the script with the arguments ``argv`` (default ``sys.argv[1:]``); returns the exit
    status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--workers", type=int, help="local processes (default: all cores)")
    ap.add_argument("--force", action="store_true", help="overwrite existing files")
    ap.add_argument("--no-greybox", dest="greybox", action="store_false", help="leave out the grey-box fit")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    log = lambda text: print(text, file=sys.stderr, flush=True)   # noqa: E731
    models = identify_models(out, force=args.force, greybox=args.greybox, progress=log)
    log(f"designing {len(CONTROLLERS)} controllers from {len(models)} models and the plant ...")
    grid = evaluate_grid(models, workers=args.workers)
    table = markdown_table(grid)
    accepted = all(r["accepted"] for s, row in grid.items() if s != "plant" for r in row.values())
    payload = {"grid": grid, "iae_ratio_limit": IAE_RATIO_LIMIT, "all_accepted": accepted,
               "elapsed_s": time.perf_counter() - t0, "models": {k: str(v) for k, v in models.items()}}
    (out / "identified_designs.json").write_text(dumps(payload, indent=1) + "\n")
    (out / "identified_designs.md").write_text(table + "\n")
    print(table)
    print(f"{'every' if accepted else 'NOT every'} design from an identified model passes the plant "
          f"verification within {IAE_RATIO_LIMIT}x the plant design's worst IAE "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0 if accepted else 1


if __name__ == "__main__":
    sys.exit(main())

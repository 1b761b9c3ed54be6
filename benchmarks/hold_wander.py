"""How still the designs from identified models hold: the stroke's peak-to-peak in the tail of
every run of the load-mass sweep, over several noise seeds.

The verdict calls a tail swinging more than 10 um peak-to-peak a limit cycle; one seed of the
sweep (what ``python -m tlw.identified_designs`` runs) is a sample of the noise, so this runs
``--seeds`` of them for each model file in ``--models DIR`` (that command's ``--out``) and each
controller, and gives the median, 90th percentile and largest tail peak-to-peak and the runs
that fail their verdict. ``--ramp-V`` replaces the laws' inverse dead-zone ramp (e.g. 0.01
for the state feedbacks' earlier 10 mV); ``--no-noise`` runs without the stand's noise (one
seed: the runs are deterministic).

    python -m tlw.identified_designs --out models
    python benchmarks/hold_wander.py --models models [--controllers lqr statefb] [--seeds 4]

One JSON line per model and controller on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np

from tlw.design.base import DeadZoneCompensation
from tlw.design.catalogue import build_controller
from tlw.design.evaluate import DEFAULT_SCENARIO, MASS_FACTORS, judged_run
from tlw.design.plant_model import design_model_from_file
from tlw.design.sweeps import load_mass_variants
from tlw.plant.params import load_params

STRUCTURES = ("arx", "oe", "tf", "ss", "frf")


def _inverse_dead_zone_attribute(ctl) -> str:
    """The attribute that holds the law's inverse dead zone (the laws name it differently)."""
    for name in ("dead_zone", "_dzc"):
        if isinstance(getattr(ctl, name, None), DeadZoneCompensation):
            return name
    raise SystemExit(f"hold_wander: the {ctl.name} law has no inverse dead zone to read or replace")


def wander(path: Path, controller: str, seeds: int, noise: bool, ramp_V: float | None) -> dict:
    """The tail peak-to-peak figures of ``controller`` designed from the model file ``path``
    over the mass sweep and ``seeds`` noise seeds."""
    params = load_params()
    dm = design_model_from_file(path, params)
    ctl = build_controller(controller, dm)
    attribute = _inverse_dead_zone_attribute(ctl)
    if ramp_V is not None:
        setattr(ctl, attribute, DeadZoneCompensation(getattr(ctl, attribute).width_V, threshold_V=ramp_V))
    pp, failed = [], 0
    for seed in range(seeds if noise else 1):
        scenario = dataclasses.replace(DEFAULT_SCENARIO, noise=noise, seed=seed)
        for _, variant in load_mass_variants(dm.params, MASS_FACTORS):
            _, verdict = judged_run(ctl, variant, scenario)
            pp.append(verdict.tail_peak_to_peak_m if verdict.tail_peak_to_peak_m is not None else np.nan)
            failed += not verdict.passed
    um = 1e6 * np.asarray(pp, float)
    return {"runs": int(um.size), "failed_runs": int(failed),
            "tail_peak_to_peak_um": {"median": float(np.nanmedian(um)), "p90": float(np.nanpercentile(um, 90)),
                                     "max": float(np.nanmax(um))},
            "inverse_dead_zone_ramp_V": float(getattr(ctl, attribute).threshold_V)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, required=True, help="the model files' directory")
    ap.add_argument("--controllers", nargs="+", default=["lqr", "statefb"])
    ap.add_argument("--structures", nargs="+", default=list(STRUCTURES))
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--no-noise", action="store_true")
    ap.add_argument("--ramp-V", type=float, default=None)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    for name in args.structures:
        for controller in args.controllers:
            rec = {"benchmark": "hold_wander", "model": name, "controller": controller,
                   "noise": not args.no_noise,
                   **wander(args.models / f"{name}_hold.json", controller, args.seeds,
                            not args.no_noise, args.ramp_V)}
            print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()

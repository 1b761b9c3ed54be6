"""The main job, end to end on the bundled default: what ``tlw pipeline`` runs.

Today (the plant issue): reproduce the paper's Figs. 3, 5 and 6, simulate the stand's four
identification experiments (step, multisine, PRBS, APRBS) and write their stand data and plots,
and linearise the plant at mid-stroke. Identification, design and the robustness report join
here as their issues land.
"""

from __future__ import annotations

import json
from pathlib import Path

from tlw.plant.atomic import atomic_write
from tlw.plant.linearise import linearise
from tlw.plant.outputs import write_experiment, write_fig3, write_fig56
from tlw.plant.params import PlantParams

__all__ = ["run_pipeline"]

EXPERIMENT_DURATION_S = 10.0


def run_pipeline(params: PlantParams, out_dir: Path, *, force: bool = False) -> dict:
    """Run the whole job into ``out_dir``; returns a summary (also written as summary.json)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"fig3": write_fig3(params, out_dir / "fig3", force=force),
               "fig56": write_fig56(params, out_dir / "fig56", force=force),
               "experiments": []}
    stand = out_dir / "stand"
    stand.mkdir(exist_ok=True)
    for seed, signal in enumerate(("step", "multisine", "prbs", "aprbs"), start=1):
        summary["experiments"].append(write_experiment(
            params, signal, EXPERIMENT_DURATION_S, stand / f"{signal}.csv", seed=seed, force=force))
    g = params.geometry
    mid = 0.5 * (g.stroke_min_m + g.stroke_max_m)
    lm = linearise(params, mid, 1.0)
    summary["linearised_at"] = {"stroke_m": mid, "command_V": 1.0,
                                "poles": [[float(p.real), float(p.imag)] for p in lm.ss.poles()]}
    path = out_dir / "summary.json"
    atomic_write(path, json.dumps(summary, indent=2, allow_nan=False) + "\n", force=force)
    lines = [f"pipeline finished; summary in {path}",
             f"  Fig. 3: {out_dir / 'fig3' / 'fig3.png'}",
             f"  Figs. 5-6: {out_dir / 'fig56' / 'fig5.png'}, {out_dir / 'fig56' / 'fig6.png'}",
             f"  stand data: {', '.join(e['files'][0] for e in summary['experiments'])}"]
    summary["text"] = "\n".join(lines)
    return summary

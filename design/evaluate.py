"""Design a controller, run it on the nonlinear plant, sweep the load: what ``tlw design`` does.

For each controller: design from the :class:`DesignModel` (nominal plant), run the nominal
step scenario on the nonlinear plant with the stand's measurement chain, then the same
controller unchanged over the load-mass sweep (0.5x to 2x the inflated mass, 11 points) and
an external-force sweep; the step metrics of every run, their change against nominal, and the
linear robustness figures where the controller has a linear loop transfer. Then the paper's
four findings (Sec. 4) are checked against the numbers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import pandas as pd

from .base import DesignError
from .catalogue import STEP_M, build_controller
from .metrics import loop_margins
from .plant_model import DesignModel
from .runner import ClosedLoopResult, Scenario, run_closed_loop
from .sweeps import load_mass_variants, sweep_external_force

__all__ = ["DEFAULT_SCENARIO", "ControllerEvaluation", "evaluate_controller", "paper_findings",
           "controller_margins",
           "MASS_FACTORS", "FORCES_N"]

#: The nominal task: a 10 mm step from mid-stroke at 0.2 s, 6 s at the stand's rate, with
#: the stand's noise and quantisation.
DEFAULT_SCENARIO = Scenario(duration_s=6.0, step_m=STEP_M, step_time_s=0.2, noise=True, seed=0)
MASS_FACTORS = tuple(np.round(np.linspace(0.5, 2.0, 11), 10))
FORCES_N = (-2000.0, -1000.0, 1000.0, 2000.0)
_METRICS = ("abs_offset", "overshoot_pct", "rise_time_s", "settling_time_s", "iae", "itae",
            "control_energy_V2_s", "saturation_time_s")


@dataclass(frozen=True, eq=False)
class ControllerEvaluation:
    """One controller: its description, the nominal run and the sweeps."""

    name: str
    description: dict
    nominal: ClosedLoopResult
    nominal_metrics: dict
    mass_sweep: pd.DataFrame
    force_sweep: pd.DataFrame
    margins: dict | None
    warnings: tuple[str, ...] = ()
    timings_s: dict = field(default_factory=dict)
    mass_results: tuple = ()


def _metrics(result: ClosedLoopResult, scenario: Scenario) -> dict:
    m = result.step_metrics(step_time_s=scenario.step_time_s)
    out = {}
    for key in _METRICS:
        value = getattr(m, key, None)
        out[key] = None if value is None else float(value)
    out["offset_m"] = float(m.offset)
    return out


def controller_margins(controller, dm: DesignModel) -> dict | None:
    """Margins of the loop broken at the plant input, for controllers with a linear law
    (``loop_transfer(dm)``, or a PID's ``to_tf()``), as a JSON-able dict; None otherwise."""
    if hasattr(controller, "loop_transfer"):
        loop = controller.loop_transfer(dm)
    elif hasattr(controller, "to_tf") and np.isclose(controller.sample_time_s, dm.sample_time_s):
        loop = controller.to_tf() * dm.sys_d
    else:
        return None
    try:
        return _jsonable(loop_margins(loop).to_dict())
    except Exception as exc:  # noqa: BLE001 - margins are a report, not a reason to fail
        return {"error": f"{type(exc).__name__}: {exc}"}


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, (tuple, list)):
            out[k] = [float(x) for x in v]
        elif isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, float, np.floating, np.integer)):
            out[k] = float(v)
        else:
            out[k] = v
    return out


def evaluate_controller(name: str, dm: DesignModel, *, scenario: Scenario = DEFAULT_SCENARIO,
                        mass_factors: Sequence[float] = MASS_FACTORS,
                        forces_N: Sequence[float] = FORCES_N) -> ControllerEvaluation:
    """Design ``name`` from ``dm`` and evaluate it (see the module docstring)."""
    t0 = time.perf_counter()
    controller = build_controller(name, dm)
    t_design = time.perf_counter() - t0
    warnings = []
    nominal = run_closed_loop(controller, dm.params, scenario)
    nominal_metrics = _metrics(nominal, scenario)
    if not np.all(np.isfinite(nominal.stroke_m)):
        raise DesignError(f"{name}: the nominal closed loop diverged")
    rows, mass_results = [], []
    for factor, variant in load_mass_variants(dm.params, mass_factors):
        res = run_closed_loop(controller, variant, scenario)
        rows.append({"mass_factor": float(factor), **_metrics(res, scenario)})
        mass_results.append((float(factor), res))
    mass = pd.DataFrame(rows)
    force_rows = []
    for value, res in sweep_external_force(controller, dm.params, scenario, forces_N=forces_N):
        force_rows.append({"external_force_N": float(value), **_metrics(res, scenario)})
    force = pd.DataFrame(force_rows)
    for frame in (mass, force):
        for key in _METRICS:
            nominal_value = nominal_metrics[key]
            if nominal_value:
                frame[f"{key}_change_percent"] = 100.0 * (frame[key] - nominal_value) / abs(nominal_value)
    if nominal_metrics["overshoot_pct"] and nominal_metrics["overshoot_pct"] > 20:
        warnings.append(f"{name}: nominal overshoot {nominal_metrics['overshoot_pct']:.1f} %")
    fallbacks = getattr(controller, "fallbacks_", 0)
    if fallbacks:
        warnings.append(f"{name}: the solver failed {fallbacks} times; the fallback input was applied")
    return ControllerEvaluation(name, controller.describe(), nominal, nominal_metrics, mass, force,
                                controller_margins(controller, dm), tuple(warnings),
                                {"design_s": t_design, "total_s": time.perf_counter() - t0},
                                tuple(mass_results))


def _spread(frame: pd.DataFrame, key: str) -> float:
    values = frame[key].to_numpy(dtype=float)
    return float(np.nanmax(values) - np.nanmin(values))


def paper_findings(evaluations: dict[str, ControllerEvaluation]) -> list[dict[str, Any]]:
    """The seed paper's four findings (Sec. 4), each with the numbers that decide it here."""
    ev = evaluations
    out = []

    def add(claim, holds, evidence):
        out.append({"claim": claim, "holds": None if holds is None else bool(holds), "evidence": evidence})

    offsets = {n: e.nominal_metrics["abs_offset"] for n, e in ev.items()}
    if offsets:
        best = min(offsets, key=offsets.get)
        add("(a) the smallest offset with conventional PI/PID", best in ("pi", "pid"),
            {"abs_offset_m": offsets, "smallest": best})
    iae_spread = {n: _spread(e.mass_sweep, "iae") / max(e.nominal_metrics["iae"], 1e-12) for n, e in ev.items()}
    worst_iae = {n: float(np.nanmax(e.mass_sweep["iae"])) for n, e in ev.items()}
    if "adaptive" in ev and "pi" in ev:
        # Quality under the changes: the worst IAE over the 0.5x-2x mass sweep, against fixed PI.
        add("(b) adaptive control keeps good quality under considerable parameter changes",
            worst_iae["adaptive"] <= worst_iae["pi"],
            {"worst_iae_over_mass_sweep_m_s": worst_iae,
             "iae_spread_over_mass_sweep_relative": iae_spread,
             "worst_overshoot_percent": {n: float(np.nanmax(e.mass_sweep["overshoot_pct"])) for n, e in ev.items()}})
    if "fuzzy" in ev:
        ranked = sorted(offsets, key=offsets.get)
        add("(c) fuzzy control is simple, but high accuracy is hard to obtain",
            ranked.index("fuzzy") >= len(ranked) // 2,
            {"fuzzy_abs_offset_m": offsets["fuzzy"], "rank_of_fuzzy_by_offset": ranked.index("fuzzy") + 1,
             "of": len(ranked)})
    if "deadbeat" in ev and "pi" in ev:
        add("(d) dead-beat is less sensitive to parameter changes than PI",
            iae_spread["deadbeat"] < iae_spread["pi"],
            {"iae_spread_relative": {"deadbeat": iae_spread["deadbeat"], "pi": iae_spread["pi"]},
             "settling_spread_s": {"deadbeat": _spread(ev["deadbeat"].mass_sweep, "settling_time_s"),
                                   "pi": _spread(ev["pi"].mass_sweep, "settling_time_s")}})
    return out

"""Design a controller, run it on the nonlinear plant, sweep the load: what ``tlw design`` does.

For each controller: design from the :class:`DesignModel` (nominal plant), run the nominal
step scenario on the nonlinear plant with the stand's measurement chain until the stroke has
come to rest (or 40 s), then the same controller unchanged over the load-mass sweep (0.5x to
2x the inflated mass, 11 points), static external forces and force steps after the
reference step; every run is judged from its
trajectory (:mod:`tlw.design.verdict`: settled, limit cycle, end stop, diverged, not
settled, chatter), and a design passes only when every run does. The figures are against the
reference; the design model's margins sit beside the plant verification. Then the paper's
four findings (Sec. 4) are checked against the verdicts and figures.

With ``plant_fmu`` (a :class:`tlw.plant.fmu_plant.FmuPlant`) every closed-loop run steps that
FMU instead of the built-in plant, at each case's parameter set (a case that changes a
parameter the FMU's map does not carry is refused, naming it); the plant verification's
margins stay on the built-in plant's linearisation (an FMU has none to offer).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import control
import numpy as np
import pandas as pd

from tlw.identify.experiment import IdentificationError
from tlw.identify.model_draws import DRAWABLE_KINDS
from tlw.plant.fmu_plant import FmuPlant

from .base import DesignError
from .catalogue import STEP_M, build_controller
from .metrics import loop_margins
from .plant_model import DesignModel
from .runner import ClosedLoopResult, Scenario, run_closed_loop
from .robust_margins import margins_over_draws
from .sweeps import load_mass_variants
from .verdict import Verdict, judge
from .verification import PlantVerification, verify_on_plant

__all__ = ["DEFAULT_SCENARIO", "ControllerEvaluation", "evaluate_controller", "paper_findings",
           "controller_margins", "run_row", "judged_run", "relative_spread", "warm_start_sweep",
           "gating_failures", "matched_deadbeat_sweep",
           "MASS_FACTORS", "FORCES_N", "DISTURBANCES_N", "DISTURBANCE_TIME_S"]

#: The nominal task: a 10 mm step from mid-stroke at 0.2 s at the stand's rate, with the
#: stand's noise and quantisation, run until the stroke has come to rest at the reference (at
#: least 2 s, at most 40 s: a slow integral transient is followed to its end).
DEFAULT_SCENARIO = Scenario(duration_s=2.0, step_m=STEP_M, step_time_s=0.2, noise=True, seed=0,
                            until_settled=True, max_duration_s=40.0)
MASS_FACTORS = tuple(np.round(np.linspace(0.5, 2.0, 11), 10))
#: Static external rod forces [N] (each run starts from the holding state under its force).
FORCES_N = (-2000.0, 2000.0)
#: Force disturbances [N]: a step of the external force at DISTURBANCE_TIME_S, after the
#: reference step, that the loop must reject.
DISTURBANCES_N = (-1000.0, 1000.0)
DISTURBANCE_TIME_S = 1.5
_METRICS = ("abs_offset_m", "overshoot_percent", "rise_time_s", "settling_time_s", "iae_m_s", "itae_m_s2",
            "control_energy_V2_s", "saturation_time_s")


@dataclass(frozen=True, eq=False)
class ControllerEvaluation:
    """One controller: its description, the nominal run and the sweeps, each with its verdict.

    ``nominal_metrics`` and the rows of ``mass_sweep`` / ``force_sweep`` hold :func:`run_row`;
    ``failures`` lists every failed run as ``"<case>: <failure>"`` and every failure of the
    plant verification that gates (:func:`gating_failures`); ``passed`` is True without any.
    ``plant_verification`` is the linear law on the plant's linearisations
    (:func:`tlw.design.verification.verify_on_plant`), None for a controller without one.
    ``name`` is the controller's, ``margins`` its :func:`controller_margins`, ``warnings``
    the design's warnings, ``timings_s`` the design time and the whole evaluation's
    (``design_s``, ``total_s``) [s], ``mass_results`` the (factor, result) runs of the mass sweep and ``nominal_verdict`` the verdict of the nominal run.
    ``robust_margins`` holds the margins over draws of an identified model's parameters
    (:func:`tlw.design.robust_margins.margins_over_draws`), None for a design from the plant.
    """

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
    nominal_verdict: Verdict | None = None
    failures: tuple[str, ...] = ()
    plant_verification: PlantVerification | None = None
    robust_margins: dict | None = None

    @property
    def passed(self) -> bool:
        return not self.failures


def run_row(result: ClosedLoopResult, verdict: Verdict) -> dict:
    """The figures of one run ``result``: the ``verdict``'s (against the reference; settling
    time and offset only for a settled run) and the effort and error integrals, plus the
    stepinfo figures against the output's own final value under names that say so."""
    m = result.step_metrics()
    row = {"status": verdict.status, "passed": verdict.passed,
           "overshoot_percent": verdict.overshoot_percent, "rise_time_s": verdict.rise_time_s,
           "settling_time_s": verdict.settling_time_s, "offset_m": verdict.offset_m,
           "abs_offset_m": None if verdict.offset_m is None else abs(verdict.offset_m),
           "offset_below_resolution": verdict.offset_below_resolution,
           "tail_peak_to_peak_m": verdict.tail_peak_to_peak_m,
           "tail_frequency_Hz": verdict.tail_frequency_Hz,
           "saturated_fraction": verdict.saturated_fraction,
           "chatter_per_s": verdict.tail_chatter_per_s,
           "end_stop_contact": verdict.end_stop_contact,
           "duration_s": float(result.time_s[-1]),
           "iae_m_s": m.iae_m_s, "itae_m_s2": m.itae_m_s2, "control_energy_V2_s": m.control_energy_V2_s,
           "saturation_time_s": m.saturation_time_s,
           "overshoot_own_final_percent": m.overshoot_own_final_percent,
           "settling_time_own_final_s": m.settling_time_own_final_s,
           "end_error_m": m.offset_m}
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}


def judged_run(controller, params, scenario: Scenario, *, plant_fmu: FmuPlant | None = None,
               nominal=None) -> tuple[ClosedLoopResult, Verdict]:
    """Run ``controller`` on the plant ``params`` through ``scenario`` and judge:
    :func:`run_closed_loop` then :func:`tlw.design.verdict.judge`. With ``plant_fmu`` the
    run steps the FMU at ``params``, after checking that the map carries every parameter in
    which ``params`` differs from ``nominal`` (when given)."""
    if plant_fmu is not None and nominal is not None:
        plant_fmu.check_params(params, nominal)
    result = run_closed_loop(controller, params, scenario, plant_fmu=plant_fmu)
    return result, judge(result)


def gating_failures(pv: PlantVerification, params) -> tuple[list[str], list[str]]:
    """Which failures of the plant verification ``pv`` of the plant ``params`` fail the design,
    and which are warnings.

    Fails: a closed loop unstable at ANY plant point (the feedback loop's poles; an unstable
    reference path of the law too), and margins below the targets at the design's own task
    point, holding at mid-stroke with the nominal load. Warnings: margins below the targets at
    the other points (other strokes, 0.5x / 2x load mass, valve moving): those loads and
    strokes are checked on the nonlinear plant by the sweep runs, where the Coulomb friction
    the holding linearisation leaves out sticks and damps, so a thin linear margin there is a
    risk to state, not a verdict.
    """
    g = params.geometry
    mid = g.mid_stroke_m
    hard, soft = [], []
    for p in pv.plant_points:
        nominal = (p.command_V == 0.0 and p.mass_factor == 1.0 and abs(p.stroke_m - mid) < 1e-9)
        for f in p.failures:
            unstable = p.spectral_radius >= 1.0 or p.feedback_spectral_radius >= 1.0
            (hard if unstable or nominal else soft).append(f)
    return hard, soft


def controller_margins(controller, dm: DesignModel) -> dict | None:
    """Margins of the loop of ``controller`` broken at the plant input of ``dm``, for
    controllers with a linear law (``loop_transfer(dm)``, or a PID's ``to_tf()``), as a
    JSON-able dict; None otherwise. These are the DESIGN MODEL's margins; the plant's are in the
    plant verification."""
    law = controller.measurement_law()
    stroke_only = (law is not None and np.isclose(float(law.dt), dm.sample_time_s, rtol=1e-9)
                   and not np.any(np.asarray(law.B)[:, 2:]) and not np.any(np.asarray(law.D)[:, 2:]))
    if stroke_only:
        # The loop in state space (the law's stroke input in series with the model): a
        # transfer-function product loses accuracy at low frequency.
        loop = -control.series(dm.sys_d, law[:, 1])
    elif hasattr(controller, "loop_transfer"):
        loop = controller.loop_transfer(dm)
    else:
        return None
    try:
        return _jsonable(loop_margins(loop).to_dict())
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:   # a report, not a failure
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
                        forces_N: Sequence[float] = FORCES_N,
                        disturbances_N: Sequence[float] = DISTURBANCES_N,
                        on_design=None, plant_fmu: FmuPlant | None = None) -> ControllerEvaluation:
    """Design ``name`` from ``dm`` and evaluate it (see the module docstring).

    ``on_design``: None, or ``callable(controller)`` called with the designed controller before
    its first run (an export of the design as designed, without designing it twice).
    ``scenario`` is the nominal run; ``mass_factors`` scale the load mass of the mass sweep,
    ``forces_N`` [N] are the external forces of the force sweep and ``disturbances_N`` [N]
    the force steps of the disturbance runs. ``plant_fmu``: run every case on that FMU instead
    of the built-in plant (module docstring).
    """
    t0 = time.perf_counter()
    fmu = {"plant_fmu": plant_fmu, "nominal": dm.params}
    controller = build_controller(name, dm)
    t_design = time.perf_counter() - t0
    if on_design is not None:
        on_design(controller)
    warnings, failures = [], []
    nominal, verdict = judged_run(controller, dm.params, scenario, **fmu)
    nominal_metrics = run_row(nominal, verdict)
    failures += [f"nominal: {f}" for f in verdict.failures]
    rows, mass_results = [], []
    for factor, variant in load_mass_variants(dm.params, mass_factors):
        res, v = judged_run(controller, variant, scenario, **fmu)
        rows.append({"mass_factor": float(factor), **run_row(res, v)})
        mass_results.append((float(factor), res))
        failures += [f"mass x{factor:g}: {f}" for f in v.failures]
    mass = pd.DataFrame(rows)
    force_rows = []
    for value in forces_N:
        res, v = judged_run(controller, dm.params.with_load(external_force_N=float(value)),
                            scenario, **fmu)
        force_rows.append({"external_force_N": float(value), "kind": "static", **run_row(res, v)})
        failures += [f"force {value:+g} N: {f}" for f in v.failures]
    disturbed = replace(scenario, force_step_time_s=DISTURBANCE_TIME_S,
                        duration_s=max(scenario.duration_s, DISTURBANCE_TIME_S + 1.0))
    for value in disturbances_N:
        res, v = judged_run(controller, dm.params, replace(disturbed, force_step_N=float(value)),
                            **fmu)
        force_rows.append({"external_force_N": float(value),
                           "kind": f"step at {DISTURBANCE_TIME_S:g} s", **run_row(res, v)})
        failures += [f"force step {value:+g} N at {DISTURBANCE_TIME_S:g} s: {f}" for f in v.failures]
    force = pd.DataFrame(force_rows)
    for frame in (mass, force):
        if frame.empty:
            continue
        for key in ("overshoot_percent", "settling_time_s", "iae_m_s", "abs_offset_m"):
            nominal_value = nominal_metrics[key]
            values = pd.to_numeric(frame[key], errors="coerce")
            frame[f"{key}_change_percent"] = (100.0 * (values - nominal_value) / abs(nominal_value)
                                              if nominal_value else np.nan)
    pv = None
    if controller.measurement_law() is not None:
        pv = verify_on_plant(controller, dm.params, design_model=dm, name=name)
        hard, soft = gating_failures(pv, dm.params)
        failures += [f"plant verification: {f}" for f in hard]
        warnings += [f"{name}: plant verification: {f}" for f in soft]
    fallbacks = getattr(controller, "fallbacks_", 0)
    if fallbacks:
        warnings.append(f"{name}: the solver failed {fallbacks} times; the fallback input was applied")
    robust = _robust_margins(controller, dm)
    if robust is not None and robust.get("flagged"):
        warnings.append(f"{name}: {robust['summary']}")
    return ControllerEvaluation(name, controller.describe(), nominal, nominal_metrics, mass, force,
                                controller_margins(controller, dm), tuple(warnings),
                                {"design_s": t_design, "total_s": time.perf_counter() - t0},
                                tuple(mass_results), verdict, tuple(failures), pv, robust)


def _robust_margins(controller, dm: DesignModel) -> dict | None:
    """The margins over draws of an identified model's parameters (JSON-able, with its
    ``summary`` line), for a linear stroke-only law designed from a model with a covariance;
    None where there is nothing to draw or no such law."""
    model = dm.identified
    if model is None or model.covariance is None or model.kind not in DRAWABLE_KINDS:
        return None
    try:
        result = margins_over_draws(controller, model, dm)
    except (DesignError, IdentificationError) as exc:
        return {"error": str(exc)}
    return {**_jsonable(result.to_dict()), "summary": result.summary()}


def warm_start_sweep(name: str, dm: DesignModel, *, scenario: Scenario = DEFAULT_SCENARIO,
                     mass_factors: Sequence[float] = MASS_FACTORS,
                     plant_fmu: FmuPlant | None = None) -> pd.DataFrame:
    """An adaptive controller over the mass sweep from a WARM start: at each mass it first
    runs the step once to learn, then ``restart()`` (histories cleared, estimate kept) and the
    judged run. The evaluation's own sweep is the cold start (reset before each run).
    ``name`` is the controller designed from ``dm``, ``scenario`` the run and ``mass_factors``
    the load-mass factors; ``plant_fmu`` the FMU to run on instead of the built-in plant."""
    controller = build_controller(name, dm)
    if not hasattr(controller, "restart"):
        raise DesignError(f"{name}: expected an adaptive controller with restart(), got "
                          f"{type(controller).__name__}")
    rows = []
    for factor, variant in load_mass_variants(dm.params, mass_factors):
        if plant_fmu is not None:
            plant_fmu.check_params(variant, dm.params)
        run_closed_loop(controller, variant, scenario, plant_fmu=plant_fmu)   # learning run
        controller.restart()
        res = run_closed_loop(controller, variant, scenario, reset=False, plant_fmu=plant_fmu)
        rows.append({"mass_factor": float(factor), **run_row(res, judge(res))})
    return pd.DataFrame(rows)


def matched_deadbeat_sweep(pi: ControllerEvaluation, deadbeat: ControllerEvaluation,
                           dm: DesignModel, *, scenario: Scenario = DEFAULT_SCENARIO,
                           mass_factors: Sequence[float] = MASS_FACTORS,
                           plant_fmu: FmuPlant | None = None) -> tuple[float, pd.DataFrame]:
    """The dead-beat slowed to the PI's speed, over the mass sweep: its period scaled by the
    ratio of the two nominal rise times (a finite-settling response's rise time is
    proportional to its period), so that the comparison of sensitivities is at comparable
    bandwidth, not a fast dead-beat against a slow PI. Returns (period [s], sweep).
    ``pi`` and ``deadbeat`` are the two evaluations, ``dm`` the design model, ``scenario``
    the run, ``mass_factors`` the load-mass factors and ``plant_fmu`` the FMU to run on
    instead of the built-in plant."""
    from .deadbeat import DampedDeadBeat
    rise_pi, rise_db = pi.nominal_metrics["rise_time_s"], deadbeat.nominal_metrics["rise_time_s"]
    period = deadbeat.description.get("control_sample_time_s")
    if not (rise_pi and rise_db and period):
        raise DesignError("deadbeat, pi: expected nominal rise times and the dead-beat period")
    ts = dm.sample_time_s
    period = max(ts, round(period * rise_pi / rise_db / ts) * ts)
    controller = DampedDeadBeat(dm, sample_time_s=period, design_step_m=STEP_M)
    rows = []
    for factor, variant in load_mass_variants(dm.params, mass_factors):
        res, v = judged_run(controller, variant, scenario, plant_fmu=plant_fmu, nominal=dm.params)
        rows.append({"mass_factor": float(factor), **run_row(res, v)})
    return float(period), pd.DataFrame(rows)


def relative_spread(frame: pd.DataFrame, key: str, nominal: float | None) -> float | None:
    """(max - min) / |nominal| of the metric ``key`` over the sweep ``frame``; None if any run
    lacks the figure (a run that did not settle has no settling time: the sweep is not
    comparable) or the nominal is zero or missing."""
    values = pd.to_numeric(frame[key], errors="coerce").to_numpy(dtype=float)
    if values.size == 0 or not np.all(np.isfinite(values)) or not nominal:
        return None
    return float((values.max() - values.min()) / abs(nominal))


def _offset_class(ev: ControllerEvaluation) -> float | None:
    """|offset| of the settled nominal run, 0 below the resolution; None if not settled."""
    m = ev.nominal_metrics
    if m["status"] != "settled":
        return None
    return 0.0 if m["offset_below_resolution"] else float(m["abs_offset_m"])


def paper_findings(evaluations: dict[str, ControllerEvaluation], *,
                   resolution_m: float = 0.5e-6,
                   adaptive_warm: pd.DataFrame | None = None,
                   deadbeat_matched: tuple[float, pd.DataFrame] | None = None
                   ) -> list[dict[str, Any]]:
    """The paper's four findings (Sec. 4), each judged on the verdicts and figures here.

    ``holds`` is True, False, or None where the runs cannot decide (for example every
    offset below the encoder's resolution). Offsets are steady-state offsets of settled
    runs; sensitivity is the relative spread (max - min) / nominal of a metric over the
    0.5x-2x load-mass sweep, computed only when every run of the sweep settled.
    ``adaptive_warm`` (:func:`warm_start_sweep`) adds the adaptive controller's warm start
    to finding (b) beside its cold start; ``deadbeat_matched`` (:func:`matched_deadbeat_sweep`)
    the dead-beat at the PI's speed to finding (d). ``evaluations`` are the controllers'
    :class:`ControllerEvaluation` by name; ``resolution_m`` [m] is the encoder's resolution.
    """
    ev = evaluations
    out = []

    def add(claim, holds, how, evidence):
        out.append({"claim": claim, "holds": None if holds is None else bool(holds),
                    "judged_by": how, "evidence": evidence})

    offsets = {n: _offset_class(e) for n, e in ev.items()}
    settled = {n: v for n, v in offsets.items() if v is not None}
    if settled and ({"pi", "pid"} & set(ev)):
        best = min(settled.values())
        conventional = [settled[n] for n in ("pi", "pid") if n in settled]
        ties = sorted(n for n, v in settled.items() if v == best)
        if not conventional:
            holds = False
        elif best == 0.0 and len(ties) > 1:
            holds = None if min(conventional) == 0.0 else False
        else:
            holds = min(conventional) <= best
        add("(a) the smallest offset with conventional PI/PID", holds,
            f"steady-state offset of the settled nominal runs, 0 below the {resolution_m:g} m "
            f"resolution; undecided when several reach below it",
            {"abs_offset_m": offsets, "smallest": ties,
             "not_settled": sorted(n for n, v in offsets.items() if v is None)})
    sweep = {n: {k: relative_spread(e.mass_sweep, k, e.nominal_metrics[k])
                 for k in ("settling_time_s", "overshoot_percent", "iae_m_s")} for n, e in ev.items()}
    failed = {n: int((~e.mass_sweep["passed"].astype(bool)).sum()) for n, e in ev.items()}
    worst_iae = {n: float(np.nanmax(pd.to_numeric(e.mass_sweep["iae_m_s"]))) for n, e in ev.items()}
    if "adaptive" in ev and "pi" in ev:
        holds = failed["adaptive"] <= failed["pi"] and worst_iae["adaptive"] <= worst_iae["pi"]
        evidence = {"failed_runs_over_mass_sweep": failed,
                    "worst_iae_over_mass_sweep_m_s": worst_iae,
                    "relative_spread_over_mass_sweep": sweep}
        how = "failed runs and worst IAE over the 0.5x-2x mass sweep, against fixed PI; cold start"
        if adaptive_warm is not None:
            warm_failed = int((~adaptive_warm["passed"].astype(bool)).sum())
            warm_iae = float(np.nanmax(pd.to_numeric(adaptive_warm["iae_m_s"])))
            evidence["adaptive_warm_start"] = {"failed_runs": warm_failed, "worst_iae_m_s": warm_iae}
            holds_warm = warm_failed <= failed["pi"] and warm_iae <= worst_iae["pi"]
            evidence["holds_cold"], evidence["holds_warm"] = bool(holds), bool(holds_warm)
            holds = holds and holds_warm
            how += " and warm start (learned on one run at each mass); holds if both do"
        add("(b) adaptive control keeps good quality under considerable parameter changes",
            holds, how, evidence)
    if "fuzzy" in ev:
        f = offsets["fuzzy"]
        ranked = sorted(settled, key=settled.get)
        holds = True if f is None else ranked.index("fuzzy") >= len(ranked) // 2
        add("(c) fuzzy control is simple, but high accuracy is hard to obtain", holds,
            "fuzzy's steady-state offset against the others' (not settled counts as inaccurate)",
            {"fuzzy_abs_offset_m": f, "rank_by_offset": ranked})
    if "deadbeat" in ev and "pi" in ev:
        comparisons = {"deadbeat_own_tuning": ev["deadbeat"].mass_sweep}
        if deadbeat_matched is not None:
            period, frame = deadbeat_matched
            comparisons["deadbeat_slowed_to_pi_rise_time"] = frame
        verdicts, evidence = [], {"pi": {"relative_spread": sweep["pi"], "failed_runs": failed["pi"]}}
        if deadbeat_matched is not None:
            evidence["deadbeat_slowed_period_s"] = float(deadbeat_matched[0])
        for label, frame in comparisons.items():
            nominal = frame.loc[(frame["mass_factor"] - 1.0).abs().idxmin()]
            spread = {k: relative_spread(frame, k, nominal[k]) for k in ("settling_time_s",
                                                                         "overshoot_percent", "iae_m_s")}
            keys = [k for k in spread if spread[k] is not None and sweep["pi"][k] is not None]
            verdicts.append(None if not keys else all(spread[k] < sweep["pi"][k] for k in keys))
            evidence[label] = {
                "relative_spread": spread, "compared": keys,
                "failed_runs": int((~frame["passed"].astype(bool)).sum())}
        # Judged at comparable speed when the slowed dead-beat is there: a dead-beat seven
        # times faster than the PI is a different task, reported beside it.
        holds = verdicts[-1]
        add("(d) dead-beat is less sensitive to parameter changes than PI", holds,
            "relative spread (max - min) / nominal over the 0.5x-2x mass sweep of every figure "
            "both sweeps have for every run (settling time only if all settled; IAE and "
            "overshoot always); holds if the dead-beat's is smaller in every compared figure, "
            "judged on the dead-beat slowed to the PI's rise time (comparable bandwidth) where "
            "it was run, the dead-beat at its own tuning reported beside it",
            evidence)
    return out

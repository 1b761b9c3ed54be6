"""From stand-data files to a validated model file: what ``tlw identify`` runs.

Steps: read the files (tlw format, or foreign through a column mapping) as experiments; split
each into estimation and validation parts (or take separate validation files); remove each
record's operating point (mean of each signal; the estimation data's is recorded in the model's
settings so the design layer can add it back); fit the chosen structure on all estimation parts together;
then validate on every validation part: fit % in free-run simulation and in 1- and 10-step
prediction (the mode named with each figure), residual whiteness and input-residual
independence.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from tlw.plant.params import PlantParams

from .experiment import Experiment, IdentificationError
from tlw.plant.frozen_mapping import FrozenMapping

__all__ = ["STRUCTURES", "IdentificationReport", "identify_experiments", "parse_order", "greybox_plots"]

# structure -> (order fields, default order)
STRUCTURES = {
    "arx": (("na", "nb", "nk"), (4, 4, 1)),
    "oe": (("nb", "nf", "nk"), (2, 3, 1)),
    "tf": (("n_poles", "n_zeros"), (3, 0)),
    "ss": (("order",), (4,)),
    "frf": (("n_poles", "n_zeros"), (3, 0)),
    "greybox": ((), ()),
}


def parse_order(structure: str, text: str | None) -> tuple[int, ...]:
    """``text`` '4,4,1' -> (4, 4, 1) for the order fields of ``structure``; None gives the
    default."""
    if structure not in STRUCTURES:
        raise IdentificationError(f"model: expected one of {list(STRUCTURES)}, got {structure!r}")
    names, default = STRUCTURES[structure]
    if text is None:
        return default
    try:
        values = tuple(int(v) for v in str(text).split(","))
    except ValueError:
        raise IdentificationError(f"order: expected {len(names)} comma-separated integers "
                                  f"({','.join(names)}) for {structure}, got {text!r}") from None
    if len(values) != len(names) or any(v < 0 for v in values):
        raise IdentificationError(f"order: expected {len(names)} non-negative integers "
                                  f"({','.join(names)}) for {structure}, got {text!r}")
    return values


@dataclass(frozen=True, eq=False)
class IdentificationReport:
    """The fitted model, its validation figures and the experiments behind them.

    Attributes
    ----------
    model : LinearModel
        The fitted model.
    figures : mapping
        Fit figures, model summary and data warnings (read-only).
    estimation, validation : tuple of Experiment
        The experiments fitted on and validated on.
    comparisons : mapping
        The comparisons (free run, k-step predictions) of each validation experiment, by its
        name.
    residual_tests : mapping
        The residual test of each validation experiment, by its name.
    """

    model: Any
    figures: Mapping[str, Any]
    estimation: tuple[Experiment, ...]
    validation: tuple[Experiment, ...]
    comparisons: Mapping[str, Any] = field(default_factory=dict)
    residual_tests: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Read-only all the way down (dicts as mapping proxies, lists as tuples): the figures
        # are what the model file records, and nothing may change them afterwards.
        for name in ("figures", "comparisons", "residual_tests"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))


def _frozen(value):
    if isinstance(value, Mapping):
        return FrozenMapping({k: _frozen(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_frozen(v) for v in value)
    return value


def _fit_key(mode: str) -> str:
    """The JSON key of a fit figure: ``fit_percent_simulation``, ``fit_percent_1_step_prediction``."""
    return "fit_percent_" + re.sub(r"[^0-9A-Za-z]+", "_", mode).strip("_")


def _center(exps: Sequence[Experiment], offsets_u: np.ndarray, offsets_y: np.ndarray) -> list[Experiment]:
    return [e.replace(u=e.u - offsets_u, y=e.y - offsets_y) for e in exps]


def _linear_estimator(structure: str, order: tuple[int, ...], integrator: bool,
                      delay_s: float = 0.0, feedthrough: bool = True):
    if integrator and structure in ("arx", "ss"):
        raise IdentificationError(f"integrator: the {structure} structure places every pole freely; "
                                  f"--integrator goes with oe, tf and frf")
    if structure == "arx":
        from .arx import ARX
        return ARX(*order)
    if structure == "oe":
        from .oe import OutputError
        return OutputError(*order, integrator=integrator)
    if structure == "tf":
        from .tfest import TransferFunctionEstimator
        return TransferFunctionEstimator(order[0], order[1], integrator=integrator,
                                         input_delay_s=delay_s)
    if structure == "ss":
        from .subspace import Subspace
        return Subspace(order[0] if order[0] > 0 else None, feedthrough=feedthrough)
    raise IdentificationError(f"model: {structure!r} is not a time-domain linear structure")


def _fit_frf(est: Sequence[Experiment], order: tuple[int, ...], integrator: bool, delay_s: float = 0.0,
             lines_Hz=None):
    import dataclasses

    from .frf import estimate_frf
    from .frf_fit import FRFFit
    frf = estimate_frf(est[0], frequencies_Hz=lines_Hz)
    if delay_s > 0:
        # A known delay is taken out of the response (H e^{+j w tau}) and kept beside the
        # rational fit, exactly: the model is the fit times e^{-s tau}.
        w = 2 * np.pi * np.asarray(frf.frequencies_Hz)
        shift = np.exp(1j * w * delay_s).reshape((-1,) + (1,) * (np.ndim(frf.H) - 1))
        frf = dataclasses.replace(frf, H=np.asarray(frf.H) * shift)
    # One period gives no spread to weight by: then the fit is unweighted.
    weighting = "coherence" if frf.n_averages >= 2 else None
    model = FRFFit(order[0], order[1], integrator=integrator, weighting=weighting).fit(frf).model_
    if delay_s > 0:
        if not model.is_continuous:
            raise IdentificationError("--delay: a delay goes with a continuous FRF fit")
        model = dataclasses.replace(model, settings={**model.settings, "input_delay_s": float(delay_s)})
    return model


def identify_experiments(estimation: Sequence[Experiment], validation: Sequence[Experiment], *,
                         structure: str, order: tuple[int, ...] | None = None,
                         integrator: bool = False, remove_means: bool = True,
                         decimate: int = 1, horizons: tuple[int, ...] = (1, 10),
                         delay_s: float = 0.0, feedthrough: bool = True,
                         frf_lines_Hz=None) -> IdentificationReport:
    """Fit a linear structure on the estimation experiments and validate it.

    ``decimate`` > 1 low-passes (zero phase) and keeps every n-th sample first: the stand's
    1 kHz is far above the hydraulic modes (4 Hz), and least squares at 1 kHz weights the
    high frequencies where the plant has no gain (measured on the bundled PRBS data: ARX(4,4,1)
    55 % fit at 1 kHz, 87 % at 100 Hz). ``delay_s``: a known input delay of the tf and frf
    fits [s]; ``feedthrough``: whether a subspace model has a D term; ``frf_lines_Hz``: the
    excited lines the FRF is estimated at [Hz] (default: from the record's excitation
    metadata, else Welch's method). ``validation``: the
    experiments validated on; ``structure`` and ``order``: the model structure and its orders
    (default :func:`parse_order`'s); ``integrator``: fit with an integrator in the model;
    ``remove_means``: fit about the data's mean; ``horizons``: the k-step predictions
    validated [samples].

    Records already about their own drift (:func:`~tlw.identify.summary.remove_drift`, which
    ``tlw identify`` applies to whole sliding records before splitting them) are fitted as
    they are; others about the estimation data's mean. The
    model's settings carry the operating point, whether the valve's dead zone is inside the
    data, and the drift removed; the report's figures the model summary and the data warnings.
    """
    from .preprocess import decimate as _decimate
    if not estimation:
        raise IdentificationError("estimation: expected at least one experiment")
    if int(decimate) != decimate or decimate < 1:
        raise IdentificationError(f"decimate: expected an integer >= 1, got {decimate}")
    delay_note = None
    if isinstance(delay_s, str):
        if delay_s != "auto":
            raise IdentificationError(f"delay: expected a delay >= 0 s or 'auto', got {delay_s!r}")
        if structure not in ("tf", "frf"):
            raise IdentificationError(f"delay: the {structure} structure carries its delay in its orders "
                                      f"(e.g. ARX and OE's nk); --delay goes with tf and frf")
        delay_s, delay_note = _estimated_delay(estimation[0])
    if not (np.isfinite(delay_s) and delay_s >= 0):
        raise IdentificationError(f"delay: expected a delay >= 0 s, got {delay_s}")
    if delay_s > 0 and structure not in ("tf", "frf"):
        raise IdentificationError(f"delay: the {structure} structure carries its delay in its orders "
                                  f"(e.g. ARX and OE's nk); --delay goes with tf and frf")
    fit_options = {"delay_s": float(delay_s), "feedthrough": bool(feedthrough), "delay_note": delay_note,
                   "frf_lines_Hz": frf_lines_Hz}
    if decimate > 1:
        estimation = [_decimate(e, int(decimate)) for e in estimation]
        validation = [_decimate(e, int(decimate)) for e in validation]
    order = parse_order(structure, None) if order is None else tuple(order)
    raw_estimation = list(estimation)
    if all(e.metadata.get("drift_removed") for e in [*estimation, *validation]):
        # Records already about their own drift (sliding, whole records; see
        # summary.remove_drift): no further offsets, they would integrate into drift.
        off_u = np.mean([e.metadata["drift_removed"]["input_means"] for e in estimation], axis=0)
        off_y = np.mean([np.asarray(e.metadata["drift_removed"]["output_coefficients"])[-1]
                         for e in estimation], axis=0)
        degree = estimation[0].metadata["drift_removed"]["degree"]
        return _fit_and_validate(list(estimation), list(validation), structure, order, integrator,
                                 decimate, horizons, off_u, off_y, raw_estimation,
                                 drift=f"polynomial of degree {degree} per record", **fit_options)
    if remove_means:
        u = np.concatenate([e.u for e in estimation])
        y = np.concatenate([e.y for e in estimation])
        off_u, off_y = u.mean(axis=0), y.mean(axis=0)
    else:
        off_u, off_y = np.zeros(estimation[0].u.shape[1]), np.zeros(estimation[0].y.shape[1])
    est = _center(estimation, off_u, off_y)
    # Each validation record about its own operating point (as MATLAB's detrend on each data
    # set): for an integrating plant the estimation mean leaves a small input bias that the
    # free run integrates into drift.
    val = [_center([e], e.u.mean(axis=0), e.y.mean(axis=0))[0] for e in validation] if remove_means else list(validation)
    return _fit_and_validate(est, val, structure, order, integrator, decimate, horizons, off_u, off_y,
                             raw_estimation, drift="mean" if remove_means else "none", **fit_options)


def _operating_point(exps: Sequence[Experiment]) -> dict | None:
    """The operating point the records declare (sliding experiments), if they agree."""
    points = [(e.metadata.get("small_signal") or {}).get("operating_point") for e in exps]
    if not points or any(p is None for p in points):
        return None
    return dict(points[0]) if all(p == points[0] for p in points) else None


def _dead_zone_V(exps: Sequence[Experiment]) -> float | None:
    """The valve's dead zone from the records' parameter sets (simulated records carry them)."""
    for e in exps:
        params = e.metadata.get("parameters") or {}
        dz = (params.get("valve") or {}).get("dead_zone_V")
        if dz is not None:
            return float(dz)
    return None


def _stroke_range(exps: Sequence[Experiment]) -> tuple[float, float] | None:
    for e in exps:
        g = (e.metadata.get("parameters") or {}).get("geometry") or {}
        if "stroke_min_m" in g and "stroke_max_m" in g:
            return float(g["stroke_min_m"]), float(g["stroke_max_m"])
    return None


def _estimated_delay(exp: Experiment) -> tuple[float, dict]:
    """The dead time of the first estimation record: the first lag of the prewhitened
    input-output correlation beyond its 1 % bound (:func:`~tlw.identify.preprocess.estimate_input_delay`,
    up to 50 ms), one sample before the response's first significant sample (a ZOH input moves
    the sampled output one sample after a delay of whole samples)."""
    from .preprocess import estimate_input_delay
    est = estimate_input_delay(exp, min(0.05, 0.2 * exp.n_samples * exp.dt_s))
    first = est.first_significant_samples
    delay = 0.0 if first is None else max(first - 1, 0) * exp.dt_s
    return delay, {"estimated_input_delay_s": delay, "first_significant_lag_samples": first,
                   "correlation_bound": float(est.bound)}


def _fit_and_validate(est, val, structure, order, integrator, decimate, horizons, off_u, off_y,
                      raw_estimation, drift, delay_s=0.0, feedthrough=True, delay_note=None,
                      frf_lines_Hz=None):
    from .summary import data_warnings, model_summary, raw_inputs
    from .validation import compare, residual_analysis
    if structure == "frf":
        model = _fit_frf(est, order, integrator, delay_s, frf_lines_Hz)
    else:
        model = _linear_estimator(structure, order, integrator, delay_s, feedthrough).fit(
            est if len(est) > 1 else est[0]).model_
    settings = dict(model.settings)
    dead_zone = _dead_zone_V(raw_estimation)
    operating = _operating_point(raw_estimation)
    # "outside": the valve never entered its dead zone, so the model's gain is the valve's own
    # slope and the controllers' inverse dead zone compensates it once; "inside": the model
    # already carries an averaged loss of gain.
    dead_zone_state = "unknown"
    if dead_zone is not None:
        inside = any(np.mean(np.abs(raw_inputs(e)[:, 0]) <= dead_zone) > 0.01 for e in raw_estimation
                     if e.input_names[:1] == ("command_V",))
        dead_zone_state = "inside" if inside else "outside"
    settings.update(structure=structure, order=list(order), integrator=integrator,
                    decimate=int(decimate), input_offsets=off_u.tolist(), output_offsets=off_y.tolist(),
                    drift_removed=drift, operating_point=operating, dead_zone=dead_zone_state,
                    dead_zone_V=dead_zone, **({"delay_estimate": delay_note} if delay_note else {}))
    model = type(model)(**{**{f: getattr(model, f) for f in model.__dataclass_fields__}, "settings": settings})
    summary = model_summary(model)
    figures: dict[str, Any] = {"validation": [], "model": summary, "operating_point": operating,
                               "dead_zone": dead_zone_state, "drift_removed": drift,
                               "warnings": data_warnings(raw_estimation, dead_zone_V=dead_zone,
                                                         stroke_range_m=_stroke_range(raw_estimation),
                                                         summary=summary)}
    comparisons, residuals = {}, {}
    for e in val:
        entry = {"experiment": e.name, "samples": e.n_samples}
        sim = compare(model, e, mode="simulation")
        entry[_fit_key(sim.mode)] = [float(v) for v in sim.fit_percent]
        comparisons[e.name] = [sim]
        for k in horizons:
            c = compare(model, e, mode="prediction", horizon=k)
            entry[_fit_key(c.mode)] = [float(v) for v in c.fit_percent]
            comparisons[e.name].append(c)
        test = residual_analysis(model, e)
        residuals[e.name] = test
        entry["residuals_white"] = bool(test.white)
        entry["residuals_independent_of_input"] = bool(test.independent)
        figures["validation"].append(entry)
    return IdentificationReport(model, figures, tuple(est), tuple(val), comparisons, residuals)


def fit_greybox_files(records, params0: PlantParams, free: Sequence[str], *, max_evaluations: int = 60,
                      starts: int = 1):
    """The grey-box fit on stand records; returns (GreyBoxModel, fit object). ``max_evaluations``:
    residual evaluations per start and horizon stage; ``starts``: the first at ``params0``, the
    others seeded perturbations of it. The model's settings say whether the fit converged."""
    from .greybox import GreyBoxFit
    from .modelfile import GreyBoxModel
    fit = GreyBoxFit(free=tuple(free), n_starts=int(starts), max_nfev=int(max_evaluations)).fit(records, params0)
    corr = np.asarray(fit.correlation_)
    # The fit estimates log(v / v0) (greybox_stats.py): its covariance, and so the draws of a
    # robustness study, live in that scale; the standard errors are the absolute ones.
    return GreyBoxModel(fit.params_, dict(fit.estimates_), dict(fit.std_errors_), corr,
                        {"free": list(free), "warnings": list(fit.warnings_),
                         "parameter_scale": "log", "converged": bool(fit.converged_),
                         "max_evaluations": int(max_evaluations), "starts": int(starts)}), fit


def greybox_plots(fit, records, out: Path) -> dict[Path, bytes]:
    """The comparison (measured against the fitted plant's free-run simulation, every fitted
    output) and residual plots (stroke simulation error) of a grey-box fit, one pair per
    record, named as :func:`write_identification` names a linear model's.

    Parameters
    ----------
    fit : GreyBoxFit
        A finished fit (its ``params_``, ``outputs`` and ``start_states_``).
    records : sequence of StandData
        The records it was fitted to, in the same order.
    out : Path
        The model file the plots go beside.
    """
    from tlw.plant.plots import figure_png
    from tlw.plant.simulate import simulate

    from .validation import Comparison, fit_percent, plot_compare, plot_residuals, residual_test
    stem = Path(out).with_suffix("")
    outputs = tuple(o for o in fit.outputs if o in ("stroke_m", "pressure_1_Pa", "pressure_2_Pa"))
    plots = {}
    for k, record in enumerate(records):
        exp = Experiment.from_stand(record, inputs=("command_V",), outputs=outputs)
        sim = simulate(fit.params_, exp.u[:, 0], sample_rate_Hz=1.0 / exp.dt_s,
                       initial=fit.start_states_[k])
        yhat = np.column_stack([getattr(sim, o) for o in outputs])
        rmse = np.sqrt(np.mean((exp.y - yhat) ** 2, axis=0))
        comparison = Comparison(yhat, fit_percent(exp.y, yhat), rmse, "simulation", None,
                                "grey-box", outputs)
        tag = f".{k + 1}" if len(records) > 1 else ""
        plots[Path(f"{stem}.compare{tag}.png")] = figure_png(plot_compare(exp, comparison))
        stroke = Experiment.from_stand(record, inputs=("command_V",), outputs=("stroke_m",))
        test = residual_test(exp.y[:, 0] - yhat[:, 0], stroke, max_lag=min(25, exp.n_samples // 2 - 1))
        plots[Path(f"{stem}.residuals{tag}.png")] = figure_png(plot_residuals(test))
    return plots


def validation_plots(report: IdentificationReport, out: Path) -> dict[Path, bytes]:
    """The comparison and residual plots (PNG) of each validation record, named after the
    model file ``out`` (``<stem>.compare[.k].png``, ``<stem>.residuals[.k].png``).

    Parameters
    ----------
    report : IdentificationReport
        The fitted model with its comparisons and residual tests.
    out : Path
        The model file the plots go beside.
    """
    from tlw.plant.plots import figure_png

    from .validation import plot_compare, plot_residuals
    stem = Path(out).with_suffix("")
    plots = {}
    for i, e in enumerate(report.validation):
        tag = f".{i + 1}" if len(report.validation) > 1 else ""
        plots[Path(f"{stem}.compare{tag}.png")] = figure_png(plot_compare(e, report.comparisons[e.name]))
        plots[Path(f"{stem}.residuals{tag}.png")] = figure_png(plot_residuals(report.residual_tests[e.name]))
    return plots


def write_identification(report: IdentificationReport, out: Path, *, force: bool = False) -> list[str]:
    """The model file and, beside it, the comparison and residual plots (PNG)."""
    from tlw.plant.atomic import atomic_write_group, check_output_path

    from .modelfile import save_model
    out = Path(out)
    plots = validation_plots(report, out)
    for path in (out, *plots):
        check_output_path(path, force=force)
    save_model(out, report.model, experiments=report.estimation, figures=report.figures, force=force)
    atomic_write_group(plots, force=force)
    return [str(out), *map(str, plots)]

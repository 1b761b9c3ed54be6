"""``tlw identify``: files in, a validated model file and its plots out."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from tlw.identify.experiment import IdentificationError, read_experiments
from tlw.identify.greybox_params import unit_keyed
from tlw.identify.summary import is_sliding, remove_drift
from tlw.identify.workflow import (STRUCTURES, fit_greybox_files, identify_experiments, parse_order,
                                   write_identification)
from tlw.plant.errors import StandDataError
from tlw.plant.limits import read_toml
from tlw.plant.params import load_params
from tlw.plant.standdata import read_stand_csv
from tlw.plant.units import ColumnMapping

__all__ = ["run_identify", "MAX_ORDER"]

#: Largest order (each of na, nb, nk, poles, zeros, n) ``tlw identify`` fits.
MAX_ORDER = 100


def _record_line(entry: dict) -> str:
    """One sliding or held record of a centred-valve fit: its bias, speed and the model's mode."""
    op, m = entry["operating_point"], entry["model"]
    return (f"  {entry['record']}: {op['command_bias_V']:+.3g} V ({op['stroke_rate_m_per_s'] * 1e3:+.3g} mm/s): "
            f"resonance {m['resonance_rad_per_s']:.4g} rad/s, damping {m['damping']:.3g}")


def _model_lines(figures: dict, settings: dict | None) -> list[str]:
    """The fitted model as an engineer reads it: structure and order, operating point,
    resonance and damping, gain, delay, poles."""
    m = figures.get("model")
    if not m:
        return []
    lines = []
    if settings:
        order = ",".join(str(v) for v in settings.get("order", []))
        lines.append(f"  structure {settings.get('structure')} ({order}"
                     f"{', integrator' if settings.get('integrator') else ''}), sample time "
                     f"{settings.get('dt_s', float('nan')):g} s; drift removed: {figures.get('drift_removed')}; "
                     f"dead zone: {figures.get('dead_zone')} the data")
    op = figures.get("operating_point")
    if op:
        lines.append(f"  operating point: stroke {op['stroke_m']:.4g} m, command bias {op['command_bias_V']:+.3g} V, "
                     f"rate {op['stroke_rate_m_per_s'] * 1e3:+.2f} mm/s, p1 {op['pressure_1_Pa'] / 1e6:.3g} MPa, "
                     f"p2 {op['pressure_2_Pa'] / 1e6:.3g} MPa, payload {op['payload_kg']:g} kg")
    if m.get("resonance_rad_per_s"):
        lines.append(f"  resonance {m['resonance_rad_per_s']:.4g} rad/s ({m['resonance_rad_per_s'] / 6.283185307179586:.3g} Hz), "
                     f"damping {m['damping']:.3g}")
    lines.append(f"  gain at {m['low_frequency_rad_per_s']:.3g} rad/s: {m['low_frequency_gain_m_per_V']:.4g} m/V "
                 f"(velocity gain {m['low_frequency_velocity_gain_m_per_s_per_V']:.4g} m/s per V); input delay "
                 f"{m['input_delay_s'] * 1e3:.3g} ms; {'stable' if m['stable'] else 'UNSTABLE'}"
                 f"{', with feedthrough' if m['feedthrough'] else ''}")
    poles = ", ".join(f"{re:.4g}{im:+.4g}j" if abs(im) > 1e-9 else f"{re:.4g}" for re, im in m["poles_rad_per_s"]
                      if im >= 0)
    lines.append(f"  poles (continuous) [rad/s]: {poles}")
    return lines


#: Coefficients printed with their standard errors (the rest are in the model file).
SHOWN_COEFFICIENTS = 12


def _coefficient_lines(model) -> list[str]:
    """The estimated coefficients with their standard errors, as ``name estimate +- std``."""
    if model is None or model.parameters is None or not len(model.parameter_names):
        return []
    std = model.parameter_std
    items = [f"{n} {v:.5g}" + (f" +- {s:.2g}" if std is not None else "")
             for n, v, s in zip(model.parameter_names, model.parameters,
                                std if std is not None else [None] * len(model.parameters))]
    more = len(items) - SHOWN_COEFFICIENTS
    shown = ", ".join(items[:SHOWN_COEFFICIENTS]) + (f", ... {more} more in the model file" if more > 0 else "")
    return [f"  coefficients (estimate +- standard error): {shown}"]


def _text(structure: str, out: Path, figures: dict, settings: dict | None = None,
          model=None) -> str:
    lines = [f"{structure} model written to {out}", *_model_lines(figures, settings),
             *_coefficient_lines(model)]
    for entry in figures.get("validation", []):
        fits = ", ".join(f"{k.removeprefix('fit_percent_').replace('_', ' ')}: {v[0]:.2f} %"
                         for k, v in entry.items() if k.startswith("fit_percent_"))
        lines.append(f"  validation {entry['experiment']}: fit {fits}; residuals "
                     f"{'white' if entry['residuals_white'] else 'NOT white'}, "
                     f"{'independent of' if entry['residuals_independent_of_input'] else 'correlated with'} the input")
    for w in figures.get("warnings", []):
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def _about_drift(exps):
    """Sliding records about their own drift, whole, before any split (summary.remove_drift)."""
    if not any(is_sliding(e) for e in exps):
        return exps
    if not all(is_sliding(e) for e in exps):
        raise IdentificationError("files: expected all or none to be sliding small-signal records "
                                  "(their operating points are removed differently)")
    return [remove_drift(e) for e in exps]


def _run_hold(exps, structure, order_values, split, integrator, decimate, delay_s, feedthrough,
              out: Path, force: bool) -> dict:
    """One model per sliding record, extrapolated to the centred valve (identify/hold.py)."""
    from tlw.identify.hold import hold_model
    from tlw.identify.modelfile import save_model
    from tlw.identify.summary import model_summary
    if not all(is_sliding(e) for e in exps):
        raise IdentificationError("--hold: expected sliding small-signal records (tlw experiment), "
                                  "two or more openings per direction")
    models, records, estimation = [], [], []
    for e in exps:
        est, val = (e, e) if structure == "frf" else e.split(split)
        report = identify_experiments([est], [val], structure=structure, order=order_values,
                                      integrator=integrator, decimate=decimate, delay_s=delay_s,
                                      feedthrough=feedthrough)
        models.append(report.model)
        estimation += list(report.estimation)
        records.append({"record": e.name, "operating_point": report.figures["operating_point"],
                        "model": report.figures["model"], "validation": report.figures["validation"],
                        "warnings": report.figures["warnings"]})
    model = hold_model(models)
    figures = {"model": model_summary(model), "operating_point": model.settings["operating_point"],
               "dead_zone": "outside", "drift_removed": "polynomial of degree 3 per record",
               "directions": model.settings["directions"], "records": records,
               "warnings": [w for r in records for w in r["warnings"]]}
    if out.suffix.lower() == ".mat":
        from tlw.identify.matfile import write_model_mat
        write_model_mat(model, out, force, experiments=estimation)
    else:
        save_model(out, model, experiments=estimation, figures=figures, force=force)
    lines = [f"{structure} models of {len(models)} sliding records, extrapolated to the centred valve, "
             f"written to {out}"]
    lines += [_record_line(r) for r in records]
    for name, d in model.settings["directions"].items():
        lines.append(f"  {name}, at the centred valve: resonance {d['resonance_rad_per_s']:.4g} rad/s, damping "
                     f"{d['damping']:.3g}, velocity gain {d['velocity_gain_m_per_s_per_V']:.4g} m/s per V")
    m = figures["model"]
    lines.append(f"  the model at the centred valve (both directions' mean): K_v wn^2 / (s (s^2 + 2 zeta wn s "
                 f"+ wn^2)), resonance {m['resonance_rad_per_s']:.4g} rad/s, damping {m['damping']:.3g}, "
                 f"velocity gain {m['low_frequency_velocity_gain_m_per_s_per_V']:.4g} m/s per V at "
                 f"{m['low_frequency_rad_per_s']:.3g} rad/s")
    lines += [f"  warning: {w}" for w in figures["warnings"]]
    return {"model": str(out), "figures": figures, "files": [str(out)], "text": "\n".join(lines)}


def _run_closed_loop(files, method, structure, order_values, split, integrator, decimate,
                     feedthrough, out: Path, force: bool, *, hold, validation, mapping) -> dict:
    """Closed-loop records through identify/closed_loop.py (the excitation column named in
    each record's metadata)."""
    from tlw.identify.closed_loop import identify_closed_loop, is_held
    for flag, given in (("--validation", validation), ("--mapping", mapping)):
        if given:
            raise IdentificationError(f"--closed-loop: {flag} does not apply (each tlw record is split "
                                      f"into estimation and validation parts)")
    records = [read_stand_csv(f) for f in files]
    bad = [str(f) for f, r in zip(files, records) if not is_held(r)]
    if bad:
        raise IdentificationError(f"--closed-loop: expected closed-loop records (tlw experiment --kind held), "
                                  f"got {', '.join(bad)}")
    options = dict(structure=structure, order=order_values, method=method, integrator=integrator,
                   decimate=decimate, split=split, feedthrough=feedthrough)
    if hold:
        return _closed_loop_hold(records, files, options, out, force)
    report = identify_closed_loop(records, **options)
    if Path(out).suffix.lower() == ".mat":
        from tlw.identify.matfile import write_identification_mat
        written = write_identification_mat(report, out, force=force)
    else:
        written = write_identification(report, out, force=force)
    settings = {**dict(report.model.settings), "dt_s": report.model.dt_s}
    lines = [_text(structure, out, report.figures, settings, report.model)]
    for stage in report.figures["closed_loop"]["stage_one"]:
        if method == "two-stage":
            lines.append(f"  {method}, stage 1 on {stage['record']}: FIR of {stage['fir_taps']} taps from "
                         f"{stage['excitation_column']} to the command beyond the dead zone explains "
                         f"{stage['explained_input_variance_percent']:.1f} % of its variance")
        else:
            lines.append(f"  direct method on {stage['record']} (biased under feedback: the input carries "
                         f"the loop's response to the noise)")
    return {"model": str(out), "figures": report.figures, "files": written, "text": "\n".join(lines)}


def _closed_loop_hold(records, files, options: dict, out: Path, force: bool) -> dict:
    """One closed-loop model per creeping record, extrapolated to the centred valve
    (identify/hold.py), as ``--hold`` does with sliding records."""
    from tlw.identify.closed_loop import identify_closed_loop
    from tlw.identify.hold import hold_model
    from tlw.identify.modelfile import save_model
    from tlw.identify.summary import model_summary
    reports = [identify_closed_loop([r], **options) for r in records]
    model = hold_model([r.model for r in reports])
    entries = [{"record": str(f), "operating_point": r.figures["operating_point"], "model": r.figures["model"],
                "validation": r.figures["validation"], "closed_loop": r.figures["closed_loop"],
                "warnings": r.figures["warnings"]} for f, r in zip(files, reports)]
    figures = {"model": model_summary(model), "operating_point": model.settings["operating_point"],
               "dead_zone": "outside", "drift_removed": "polynomial of degree 3 per record",
               "directions": model.settings["directions"], "records": entries,
               "closed_loop": {"method": options["method"]},
               "warnings": [w for e in entries for w in e["warnings"]]}
    estimation = [e for r in reports for e in r.estimation]
    save_model(out, model, experiments=estimation, figures=figures, force=force)
    lines = [f"{options['structure']} models of {len(reports)} closed-loop records ({options['method']}), "
             f"extrapolated to the centred valve, written to {out}"]
    lines += [_record_line(e) for e in entries]
    m = figures["model"]
    lines.append(f"  the model at the centred valve (both directions' mean): resonance {m['resonance_rad_per_s']:.4g} "
                 f"rad/s, damping {m['damping']:.3g}, velocity gain {m['low_frequency_velocity_gain_m_per_s_per_V']:.4g} "
                 f"m/s per V at {m['low_frequency_rad_per_s']:.3g} rad/s")
    return {"model": str(out), "figures": figures, "files": [str(out)], "text": "\n".join(lines)}


def run_identify(files: Sequence[str], *, structure: str, order: str | None, validation, split: float,
                 inputs: Sequence[str], outputs: Sequence[str], integrator: bool, mapping: str | None,
                 free: str | None, params_file: str | None, out: Path, force: bool,
                 decimate: int = 1, delay_s: float | str = 0.0, feedthrough: bool = True,
                 hold: bool = False, max_evaluations: int = 60, starts: int = 1,
                 closed_loop: str | None = None) -> dict:
    """``tlw identify``: fit a model to stand records, validate it and write the model file.

    Parameters
    ----------
    files : sequence of str
        The records (stand CSVs, or foreign files with ``mapping``).
    structure : str
        Model structure, a key of :data:`~tlw.identify.workflow.STRUCTURES`.
    order : str or None
        Orders as "4,4,1"; None: the structure's default.
    validation : sequence of str or None
        Validation records; None: each file is split at ``split``.
    split : float
        Fraction of each record used for estimation, in (0, 1).
    inputs, outputs : sequence of str
        Input and output columns.
    integrator : bool
        Fit with an integrator in the model.
    mapping : str or None
        TOML column mapping of foreign files.
    free : str or None
        Grey-box: the parameters to estimate, comma-separated.
    params_file : str or None
        Plant parameter file (grey-box start); None: the paper's set.
    out : Path
        The model file (.json, or .mat for a linear model).
    force : bool
        Replace existing output files.
    decimate : int
        Keep every n-th sample after a zero-phase low-pass.
    delay_s : float or "auto"
        Input delay of the tf and frf fits [s], or "auto" to estimate it.
    feedthrough : bool
        A subspace model has a D term.
    hold : bool
        One model per sliding record, extrapolated to the centred valve.
    max_evaluations : int
        Grey-box: residual evaluations per start and horizon stage.
    starts : int
        Grey-box: number of starts.
    closed_loop : str or None
        Closed-loop records (``tlw experiment --kind held``) identified by this method of
        :mod:`tlw.identify.closed_loop` ("two-stage" or "direct"); None: open loop.

    Returns
    -------
    dict
        The model file, its figures, the written files and the text for the terminal.
    """
    if structure not in STRUCTURES:
        raise IdentificationError(f"--model: expected one of {list(STRUCTURES)}, got {structure!r}")
    if not 0.0 < split < 1.0:
        raise IdentificationError(f"--split: expected a fraction in (0, 1), got {split}")
    if closed_loop and structure == "greybox":
        raise IdentificationError("--closed-loop: expected a linear structure (arx, oe, tf, ss, frf), "
                                  "got 'greybox'")
    col_map = (ColumnMapping.from_dict(read_toml(mapping, what="column mapping", error=StandDataError))
               if mapping else None)
    to_mat = Path(out).suffix.lower() == ".mat"
    if to_mat and structure == "greybox":
        raise IdentificationError(f"--out {out}: a grey-box model is written as JSON only (it has "
                                  f"no linear system for MATLAB)")
    if structure == "greybox":
        if not free:
            raise IdentificationError("--free: the grey-box fit needs the parameters to estimate")
        from tlw.identify.modelfile import save_model
        for name, value in (("--max-evaluations", max_evaluations), ("--starts", starts)):
            if int(value) != value or value < 1:
                raise IdentificationError(f"{name}: expected an integer >= 1, got {value}")
        records = [read_stand_csv(f) for f in files]
        model, fit = fit_greybox_files(records, load_params(params_file), free.split(","),
                                       max_evaluations=max_evaluations, starts=starts)
        converged = bool(fit.converged_)
        figures = {"converged": converged, "estimates": unit_keyed(model.estimates),
                   "std_errors": unit_keyed(model.std_errors) if converged else None,
                   "std_errors_if_converged": unit_keyed(model.std_errors), "warnings": list(fit.warnings_)}
        from tlw.identify.workflow import greybox_plots
        from tlw.plant.atomic import atomic_write_group, check_output_path
        plots = greybox_plots(fit, records, out)
        for path in (out, *plots):
            check_output_path(path, force=force)
        save_model(out, model, figures=figures, force=force)
        atomic_write_group(plots, force=force)
        if converged:
            text = _text(structure, out, figures) + "\n" + fit.summary().to_string()
        else:
            # Standard errors of an unfinished search describe no optimum: not reported as such.
            text = (f"NOT CONVERGED within {max_evaluations} evaluations per stage and {starts} start(s): "
                    f"the model file {out} is marked unconverged and its standard errors are not valid "
                    f"(raise --max-evaluations or --starts)\n" + _text(structure, out, figures)
                    + "\n" + fit.summary().drop(columns=["std error", "relative std error %"]).to_string())
        return {"model": str(out), "figures": figures, "files": [str(out), *map(str, plots)],
                "converged": converged, "text": text + "\n" + "plots: " + ", ".join(map(str, plots))}
    order_values = parse_order(structure, order)
    if max(order_values, default=0) > MAX_ORDER:
        raise IdentificationError(f"--order: expected orders of at most {MAX_ORDER} (a hydraulic "
                                  f"axis needs a handful; larger fits do not fit in memory or "
                                  f"time), got {order}")
    if closed_loop:
        return _run_closed_loop(files, closed_loop, structure, order_values, split, integrator,
                                decimate, feedthrough, out, force, hold=hold, validation=validation,
                                mapping=mapping)
    exps = _about_drift(read_experiments(files, inputs=inputs, outputs=outputs, mapping=col_map))
    if hold:
        if validation:
            raise IdentificationError("--hold: each file is split into estimation and validation parts; "
                                      "--validation does not apply")
        return _run_hold(exps, structure, order_values, split, integrator, decimate, delay_s,
                         feedthrough, out, force)
    note = None
    if validation:
        est, val = exps, _about_drift(read_experiments(validation, inputs=inputs, outputs=outputs,
                                                       mapping=col_map))
    elif structure == "frf":
        # An FRF needs whole periods of the multisine (often the whole record): fit on the
        # whole files and say that the figures are on the estimation data.
        est, val = exps, exps
        note = "frf: no --validation files given; figures are on the estimation data"
    else:
        pairs = [e.split(split) for e in exps]
        est, val = [p[0] for p in pairs], [p[1] for p in pairs]
    report = identify_experiments(est, val, structure=structure, order=order_values, integrator=integrator,
                                  decimate=decimate, delay_s=delay_s, feedthrough=feedthrough)
    if note:
        from dataclasses import replace     # the report is frozen: a new one with the note
        report = replace(report, figures={**report.figures,
                                          "warnings": (*report.figures.get("warnings", ()), note)})
    if to_mat:
        from tlw.identify.matfile import write_identification_mat
        written = write_identification_mat(report, out, force=force)
    else:
        written = write_identification(report, out, force=force)
    settings = {**dict(report.model.settings), "dt_s": report.model.dt_s}
    return {"model": str(out), "figures": report.figures, "files": written,
            "text": _text(structure, out, report.figures, settings, report.model)}

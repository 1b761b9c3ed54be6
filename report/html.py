"""The robustness report as one self-contained HTML file.

:func:`render_report` turns a ``StudyResult`` (and optionally a ``SpecResult``) into a single
HTML page that opens offline: no external CSS, scripts, fonts or images (the plots are PNG
``data:`` URIs), a few lines of inline CSS, every string from the study HTML-escaped, and a
Content-Security-Policy (:data:`CSP`) that forbids any other load and any script. The page
holds, in order: a header with the verdict against the specification (green pass, red fail,
grey when no specification was given), the ranking of the controllers, the plots, the
pass/fail table per controller and scenario with the failing limits named, the margins
table, and an appendix with the assumptions, parameter values, seeds and software versions
taken from ``study.settings``. :func:`write_report` writes it atomically.

Ranking score (:func:`rank_controllers`): controllers are sorted, lexicographically, by

1. the number of diverged runs (fewer is better),
2. the number of runs whose verdict failed (:func:`tlw.design.verdict.judge`: limit cycle,
   end stop, not settled, command chatter, diverged; fewer is better),
3. the worst-case IAE over the converged runs [m s] (smaller is better),
4. the worst-case overshoot [%] (smaller is better),

over EVERY run of the study (nominal, corners, grid, Monte Carlo), so the rank rewards the
guaranteed tracking performance across the whole sweep, not the nominal one; a missing value
(no converged run) sorts last. The page also counts the verdicts of each controller, lists
every failed run, draws the worst runs' step responses (:mod:`tlw.report.verdicts`), and
:func:`write_report` writes the worst run of each controller beside the page as a stand-data
CSV, ``<controller>_worst.csv`` (:mod:`tlw.report.worst`).
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tlw.plant.atomic import atomic_write, check_output_path
from tlw.design.loopplots import plot_loop_views
from tlw.plant.plots import figure_png
from tlw.plant.standdata import write_stand_csv
from tlw.report import plots
from tlw.report.verdicts import STATUSES, failed_runs, verdict_counts, worst_runs
from tlw.report.worst import worst_file_name

__all__ = ["CSP", "RANKING_METRICS", "rank_controllers", "render_report", "write_report"]

#: Metrics in the ranking table: runs column, heading, scale to the shown unit, and whether a
#: NaN in a converged run means "worst" (a settling time of NaN is a response never settled).
RANKING_METRICS: tuple[tuple[str, str, float, bool], ...] = (
    ("iae_m_s", "IAE [mm s]", 1e3, False),
    ("overshoot_percent", "overshoot [%]", 1.0, False),
    ("settling_time_s", "settling time [s]", 1.0, True),
    ("abs_offset_m", "|offset| [mm]", 1e3, False),
)

#: The page's Content-Security-Policy: nothing may load but the inline style and the data:
#: images, and no script runs, so the page is offline by construction and an unescaped
#: string could not execute.
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'none'"

_PASS_COLUMNS = ("passed", "pass", "ok")
_FAIL_COLUMNS = ("failed_limits", "failing_limits", "failing", "failures", "violations")

_CSS = """
body{font-family:"DejaVu Sans","Liberation Sans",Arial,sans-serif;margin:1.5em auto;
max-width:1250px;color:#222;font-size:14px;line-height:1.35}
h1{margin:.2em 0}h2{border-bottom:2px solid #ddd;padding-bottom:.15em;margin-top:1.6em}
.verdict{padding:.7em 1em;border-radius:6px;font-size:1.2em;font-weight:bold;color:#fff}
.pass{background:#1e8449}.fail{background:#c0392b}.none{background:#7f8c8d}
table{border-collapse:collapse;margin:.5em 0 1em}th,td{border:1px solid #ccc;
padding:.25em .55em;text-align:right}th{background:#f2f4f4}td.t,th.t{text-align:left}
tr.bad td{background:#fdedec}tr.good td{background:#eafaf1}
figure{margin:1em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{color:#555;font-size:.9em}pre{white-space:pre-wrap;background:#f8f9f9;
padding:.6em;border:1px solid #eee}nav a{margin-right:1em}.muted{color:#777}
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _fmt(value: Any) -> str:
    """A cell value as escaped text: 4 significant digits, dashes for missing values."""
    if value is None:
        return "&mdash;"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "&mdash;"
        if math.isinf(v):
            return "&infin;" if v > 0 else "&minus;&infin;"
        return _e(f"{v:.4g}")
    if isinstance(value, (list, tuple, set, frozenset, np.ndarray)):
        return _e(", ".join(str(v) for v in value))
    return _e(value)


def _exact(value: Any) -> str:
    """A value at full precision (shortest round-trip repr for floats), escaped."""
    if isinstance(value, (float, np.floating)) and math.isfinite(value):
        return _e(repr(float(value)))
    return _fmt(value)


def _table(header: Sequence[str], rows: Iterable[Sequence[Any]], *, text_columns: int = 1,
           row_classes: Sequence[str] | None = None, table_id: str = "",
           exact: bool = False) -> str:
    """An HTML table; the first `text_columns` columns left-aligned; every cell formatted
    and escaped by :func:`_fmt` (:func:`_exact` if `exact`)."""
    fmt = _exact if exact else _fmt
    tid = f' id="{_e(table_id)}"' if table_id else ""
    cls = lambda j: ' class="t"' if j < text_columns else ""  # noqa: E731
    out = [f"<table{tid}><thead><tr>"]
    out += [f"<th{cls(j)}>{_e(h)}</th>" for j, h in enumerate(header)]
    out.append("</tr></thead><tbody>")
    for i, row in enumerate(rows):
        rc = f' class="{row_classes[i]}"' if row_classes and row_classes[i] else ""
        cells = [f"<td{cls(j)}>{fmt(c)}</td>"
                 for j, c in enumerate(row)]
        out.append(f"<tr{rc}>{''.join(cells)}</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _pass_column(frame: pd.DataFrame) -> str | None:
    return next((c for c in _PASS_COLUMNS if c in frame.columns), None)


def _spec_frame(spec_result: Any) -> pd.DataFrame | None:
    """The spec table in long form (one row per controller and scenario), or None."""
    table = getattr(spec_result, "table", None)
    if table is None:
        return None
    frame = pd.DataFrame(table)
    if "controller" not in frame.columns:
        frame = frame.reset_index()
    return frame


def _spec_by_controller(spec_result: Any) -> dict[str, bool]:
    """Controller -> passes every scenario, from ``by_controller`` or else from ``table``."""
    if spec_result is None:
        return {}
    by = getattr(spec_result, "by_controller", None)
    if isinstance(by, Mapping):
        return {str(k): bool(v.get("passed", v.get("pass")) if isinstance(v, Mapping) else v)
                for k, v in by.items()}
    if isinstance(by, pd.DataFrame):
        f = by if "controller" in by.columns else by.reset_index()
        col = _pass_column(f)
        if col is not None and "controller" in f.columns:
            return dict(zip(f["controller"].astype(str), f[col].astype(bool)))
    frame = _spec_frame(spec_result)
    if frame is not None and (col := _pass_column(frame)) and "controller" in frame.columns:
        return frame.groupby(frame["controller"].astype(str))[col].all().astype(bool).to_dict()
    return {}


def rank_controllers(runs: pd.DataFrame, spec_result: Any = None) -> pd.DataFrame:
    """Rank the controllers of a study by the score in the module docstring.

    Parameters
    ----------
    runs : DataFrame
        ``StudyResult.runs`` (columns ``controller``, ``kind``, ``diverged`` and the metrics).
    spec_result : SpecResult, optional
        Adds ``spec_passed`` per controller.

    Returns
    -------
    DataFrame
        One row per controller, best first: ``rank``, ``controller``, ``n_runs``,
        ``n_failed`` (failed verdicts; the diverged runs without verdict columns),
        ``n_diverged``, ``worst_scenario`` (the id of the worst run,
        :func:`tlw.report.verdicts.worst_runs`), then ``worst_<metric>`` and ``nominal_<metric>`` for each metric of
        :data:`RANKING_METRICS` in the runs' SI units (worst over the converged runs; a
        never-settled response makes the worst settling time inf; nominal from the first
        ``kind == "nominal"`` run, NaN if there is none), and ``spec_passed`` if given.
    """
    rows = []
    worst_ids = worst_runs(runs, 1)
    for name, sub in runs.groupby(runs["controller"].astype(str), sort=False):
        div = sub["diverged"].astype(bool) if "diverged" in sub else pd.Series(False, sub.index)
        failed = (~sub["verdict_passed"].astype(bool) if "verdict_passed" in sub else div)
        ok = sub.loc[~div]
        nominal = sub.loc[(sub["kind"] == "nominal") & ~div] if "kind" in sub else sub.iloc[:0]
        row: dict[str, Any] = {"controller": name, "n_runs": len(sub),
                               "n_failed": int(failed.sum()), "n_diverged": int(div.sum()),
                               "worst_scenario": (worst_ids.get(name) or [None])[0]}
        for column, _, _, nan_is_worst in RANKING_METRICS:
            v = ok[column].astype(float) if column in ok else pd.Series(dtype=float)
            worst = float(v.max()) if v.notna().any() else math.nan
            if nan_is_worst and v.isna().any():
                worst = math.inf
            row[f"worst_{column}"] = worst
            row[f"nominal_{column}"] = (float(nominal[column].iloc[0])
                                        if len(nominal) and column in nominal else math.nan)
        rows.append(row)
    frame = pd.DataFrame(rows)
    if frame.empty:
        return pd.DataFrame(columns=["rank", "controller", "n_runs", "n_failed", "n_diverged"])
    frame = frame.sort_values(["n_diverged", "n_failed", "worst_iae_m_s", "worst_overshoot_percent",
                               "controller"],
                              na_position="last", kind="mergesort").reset_index(drop=True)
    frame.insert(0, "rank", np.arange(1, len(frame) + 1))
    if spec_result is not None:
        passed = _spec_by_controller(spec_result)
        frame["spec_passed"] = [passed.get(c, False) for c in frame["controller"]]
    return frame


def _img(fig, alt: str, caption: str) -> str:
    data = base64.b64encode(figure_png(fig)).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{data}" alt="{_e(alt)}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def _verdict(spec_result: Any, frame: pd.DataFrame | None) -> str:
    if spec_result is None:
        return '<div class="verdict none" id="verdict">No specification given: not checked</div>'
    ok = bool(spec_result.passed)
    detail = ""
    if frame is not None and (col := _pass_column(frame)):
        n_fail = int((~frame[col].astype(bool)).sum())
        detail = f": {len(frame) - n_fail} of {len(frame)} controller-scenario runs pass"
    word = "PASS" if ok else "FAIL"
    return (f'<div class="verdict {"pass" if ok else "fail"}" id="verdict">{word} against the '
            f"specification{_e(detail)}</div>")


def _ranking_html(ranking: pd.DataFrame, margins: Mapping[str, Any]) -> str:
    header = ["rank", "controller", "runs", "failed verdicts", "diverged", "worst run"]
    for _, label, _, _ in RANKING_METRICS:
        header += [f"worst {label}", f"nominal {label}"]
    header.append("phase margin [deg]")
    has_spec = "spec_passed" in ranking
    if has_spec:
        header.append("specification")
    rows, classes = [], []
    for r in ranking.to_dict("records"):
        row: list[Any] = [int(r["rank"]), r["controller"], int(r["n_runs"]), int(r["n_failed"]),
                          int(r["n_diverged"]), r["worst_scenario"]]
        for column, _, scale, _ in RANKING_METRICS:
            row += [r[f"worst_{column}"] * scale, r[f"nominal_{column}"] * scale]
        m = margins.get(r["controller"]) or {}
        row.append(m.get("phase_margin_deg", math.nan) if m else "n/a")
        if has_spec:
            row.append("pass" if r["spec_passed"] else "FAIL")
            classes.append("good" if r["spec_passed"] else "bad")
        rows.append(row)
    return _table(header, rows, text_columns=2, row_classes=classes or None,
                  table_id="ranking-table")


def _verdicts_html(runs: pd.DataFrame, worst: Mapping[str, Sequence[str]],
                   files: Mapping[str, str]) -> str:
    """The verdict counts per controller, the worst runs and every failed run."""
    counts = verdict_counts(runs)
    if counts.empty:
        return '<p class="muted">The runs carry no verdicts.</p>'
    header = ["controller", "runs", *STATUSES, "settled with chatter", "failed",
              "failed scenarios"]
    rows = [[r["controller"], r["n_runs"], *[r[s] for s in STATUSES], r["command_chatter"],
             r["n_failed"], r["failed_scenarios"] or "none"] for r in counts.to_dict("records")]
    classes = ["bad" if r["n_failed"] else "good" for r in counts.to_dict("records")]
    out = ["<p>Verdict of every run on its trajectory (tlw.design.verdict.judge): settled, "
           "limit cycle, end stop, diverged or not settled; a run passes when it settled "
           "without command chatter or end-stop contact.</p>",
           _table(header, rows, row_classes=classes, table_id="verdict-table")]
    status = {(str(c), str(s)): str(v) for c, s, v in
              zip(runs["controller"], runs["scenario_id"], runs["status"])}
    wrows = [[c, i + 1, sid, status.get((c, sid), ""), files.get(c, "") if i == 0 else ""]
             for c, ids in worst.items() for i, sid in enumerate(ids)]
    out += ["<h3>Worst runs of each controller</h3>",
            _table(["controller", "rank", "scenario", "status", "trajectory file"], wrows,
                   text_columns=5, table_id="worst-table")]
    fails = failed_runs(runs)
    out.append(f"<h3>Failed runs ({len(fails)} of {len(runs)})</h3>")
    if len(fails):
        out.append(_table(list(fails.columns), fails.itertuples(index=False),
                          text_columns=len(fails.columns), table_id="failures-table",
                          row_classes=["bad"] * len(fails)))
    else:
        out.append('<p id="failures-table">No run failed its verdict.</p>')
    return "".join(out)


def _spec_html(frame: pd.DataFrame | None, spec_result: Any) -> str:
    if frame is None:
        return '<p class="muted">No specification given.</p>'
    col = _pass_column(frame)
    fail_col = next((c for c in _FAIL_COLUMNS if c in frame.columns), None)
    first = [c for c in ("controller", "scenario_id", "kind") if c in frame.columns]
    rest = [c for c in frame.columns if c not in first and c not in (col, fail_col)]
    header = first + ["result", "failing limits"] + rest
    rows, classes = [], []
    for r in frame.to_dict("records"):
        ok = bool(r[col]) if col else True
        fails = r[fail_col] if fail_col else ""
        fails = "" if fails is None or (isinstance(fails, float) and math.isnan(fails)) else fails
        rows.append([r[c] for c in first] + ["pass" if ok else "FAIL", fails]
                    + [r[c] for c in rest])
        classes.append("good" if ok else "bad")
    spec = getattr(spec_result, "spec", None)
    limits = getattr(spec_result, "limits", None) or getattr(spec, "limits", None)
    pre = f"<p>Specification: {_e(spec.name)}</p>" if getattr(spec, "name", None) else ""
    if isinstance(limits, Mapping) and limits:
        pre += "<p>Limits: " + _e(", ".join(f"{k} = {v}" for k, v in limits.items())) + "</p>"
    by = getattr(spec_result, "by_controller", None)
    if isinstance(by, pd.DataFrame) and not by.empty:
        bcol = _pass_column(by)
        pre += "<h3>Per controller</h3>" + _table(
            list(by.columns), by.itertuples(index=False), table_id="spec-summary",
            row_classes=(["good" if v else "bad" for v in by[bcol]] if bcol else None))
    return pre + "<h3>Per controller and scenario</h3>" + _table(
        header, rows, text_columns=len(first) + 2, row_classes=classes, table_id="spec-table")


_MARGIN_COLUMNS = (("phase_margin_deg", "phase margin [deg]"),
                   ("crossover_frequency_rad_per_s", "crossover [rad/s]"),
                   ("gain_margin_dB", "gain margin [dB]"),
                   ("gain_margin_frequency_rad_per_s", "phase crossover [rad/s]"),
                   ("delay_margin_s", "delay margin [s]"), ("peak_sensitivity", "Ms [-]"),
                   ("bandwidth_rad_per_s", "bandwidth [rad/s]"),
                   ("closed_loop_stable", "closed loop stable"))


def _margins_html(margins: Mapping[str, Any]) -> str:
    header = ["controller"] + [label for _, label in _MARGIN_COLUMNS]
    rows = []
    for name, m in margins.items():
        if m:
            rows.append([name] + [m.get(k) for k, _ in _MARGIN_COLUMNS])
        else:
            rows.append([name] + ["n/a (no linear loop)"] + [None] * (len(_MARGIN_COLUMNS) - 1))
    return _table(header, rows, table_id="margins-table")


def _flatten(value: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(value, Mapping):
        out: list[tuple[str, Any]] = []
        for k, v in value.items():
            out += _flatten(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    return [(prefix, value)]


def _settings_html(settings: Mapping[str, Any]) -> str:
    """Assumptions first, then the scalar settings, then one key/value table per section
    (a list of mappings, e.g. the scenarios, as one table with a row per item)."""
    first, scalars, rest = [], [], []
    for key, value in settings.items():
        target = first if "assumption" in str(key).lower() else rest
        if isinstance(value, str) and (target is first or "\n" in value):
            target.append(f"<h3>{_e(key)}</h3><pre>{_e(value)}</pre>")
        elif isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            target.append(f"<h3>{_e(key)}</h3><ul>"
                          + "".join(f"<li>{_e(v)}</li>" for v in value) + "</ul>")
        elif (isinstance(value, (list, tuple)) and value
              and all(isinstance(v, Mapping) for v in value)):
            flat = [dict(_flatten(v)) for v in value]
            header = list(dict.fromkeys(k for row in flat for k in row))
            target.append(f"<h3>{_e(key)}</h3>" + _table(
                header, [[row.get(k) for k in header] for row in flat], exact=True))
        elif isinstance(value, Mapping):
            target.append(f"<h3>{_e(key)}</h3>" + _table(
                ["name", "value"], _flatten(value), text_columns=2, exact=True))
        else:
            scalars.append((key, value))
    if scalars:
        first.append("<h3>study</h3>"
                     + _table(["name", "value"], scalars, text_columns=2, exact=True))
    return "".join(first + rest) or '<p class="muted">No settings recorded.</p>'


def render_report(study: Any, spec_result: Any = None, *,
                  title: str = "tlw robustness report") -> str:
    """The report of a robustness study as one self-contained HTML document.

    Parameters
    ----------
    study : StudyResult
        Needs ``runs`` (DataFrame), ``traces``, ``margins`` and ``settings`` as described in
        :mod:`tlw.report.study`.
    spec_result : SpecResult, optional
        The check against a specification (``passed``, ``table``, ``by_controller``); without
        it the verdict reads "not checked" and the pass/fail section is empty.
    title : str, optional
        Page title and heading.

    Returns
    -------
    str
        The HTML text (UTF-8, no external references).
    """
    runs: pd.DataFrame = study.runs
    margins = dict(study.margins or {})
    ranking = rank_controllers(runs, spec_result)
    frame = _spec_frame(spec_result)
    n_scen = runs["scenario_id"].nunique() if "scenario_id" in runs else 0
    kinds = runs["kind"].value_counts().to_dict() if "kind" in runs else {}
    summary = (f"{len(ranking)} controllers, {n_scen} scenarios, {len(runs)} runs ("
               + ", ".join(f"{v} {k}" for k, v in kinds.items()) + ")")
    judged = "verdict_passed" in runs
    if judged:
        n_bad = int((~runs["verdict_passed"].astype(bool)).sum())
        summary += f"; {n_bad} of {len(runs)} runs failed their verdict"
    worst = dict(getattr(study, "worst", None) or {}) or (worst_runs(runs) if judged else {})
    files = {c: worst_file_name(c) for c in (getattr(study, "worst_records", None) or {})}
    status = ({(str(c), str(sid)): str(v) for c, sid, v in
               zip(runs["controller"], runs["scenario_id"], runs["status"])} if judged else {})
    steps_caption = ("Step responses per controller: its worst runs over the whole study "
                     "(nominal, corners, grid and Monte Carlo; worst verdict first, then "
                     "largest IAE) in colour, the nominal run black, the corner runs grey."
                     if worst else "Step responses of the nominal and corner scenarios, per "
                     "controller.")
    figures = [
        _img(plots.plot_ranking(ranking), "ranking bar chart",
             "Worst-case IAE per controller over every run, in ranking order."),
        _img(plots.plot_step_responses(study.traces, worst=worst or None, status=status),
             "step responses", steps_caption),
        _img(plots.plot_metric_vs_mass(runs), "metrics against load mass",
             "Overshoot, settling time, IAE and offset against the load-mass factor: every "
             "run a marker; the line the worst case of every run, Monte Carlo included, "
             "grouped by the nearest mass level."),
        _img(plots.plot_margins(margins), "stability margins",
             "Margins of each controller's nominal linear loop (n/a: no linear loop)."),
    ]
    score = ("fewest diverged runs, then fewest failed verdicts" if judged
             else "fewest diverged runs")
    body = [
        f"<header><h1>{_e(title)}</h1><p>{_e(summary)}</p>",
        _verdict(spec_result, frame), "</header>",
        '<nav><a href="#ranking">Ranking</a><a href="#verdicts">Verdicts</a>'
        '<a href="#plots">Plots</a>'
        '<a href="#specification">Pass/fail</a><a href="#margins">Margins</a>'
        '<a href="#appendix">Appendix</a></nav>',
        f'<section id="ranking"><h2>Ranking</h2><p>Score, compared in order: {score}, then '
        "smallest worst-case IAE, then smallest worst-case overshoot (worst over the "
        "converged runs of the whole study: nominal, corners, grid and Monte Carlo; a "
        "never-settled response has an infinite settling time).</p>",
        _ranking_html(ranking, margins), "</section>",
        '<section id="verdicts"><h2>Verdicts of every run</h2>',
        _verdicts_html(runs, worst, files), "</section>",
        '<section id="plots"><h2>Plots</h2>', *figures, "</section>",
        '<section id="specification"><h2>Pass/fail against the specification</h2>',
        _spec_html(frame, spec_result), "</section>",
        '<section id="margins"><h2>Stability margins</h2>', _margins_html(margins),
        *_plant_views(study), "</section>",
        '<section id="appendix"><h2>Appendix: assumptions, parameters, seeds, versions</h2>',
        _settings_html(dict(study.settings or {})), "</section>",
    ]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
            f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")


def _plant_views(study: Any) -> list[str]:
    """The loop views of each controller's linear law on the plant's linearisations: the
    worst margins in a line and the Bode / Nyquist / |S|, |T| figure."""
    out = []
    for name, pv in dict(getattr(study, "plant_verification", None) or {}).items():
        w = pv.worst()
        verdict = "meets the targets at every point" if pv.passed else \
            f"below the targets at {sum(1 for p in pv.plant_points if p.failures)} points"
        out.append(f"<h3>{_e(name)} on the plant</h3><p>Worst over {len(pv.plant_points)} "
                   f"plant linearisations: |GM| {w['gain_margin_dB']:.2f} dB, PM "
                   f"{w['phase_margin_deg']:.1f} deg, disk margin {w['disk_margin']:.2f}, "
                   f"max |S| {w['peak_sensitivity']:.2f}; {_e(verdict)}.</p>")
        out.append(_img(plot_loop_views(pv), f"{name} loop views",
                        f"{name}: loop broken at the plant input, design model (dashed) and the "
                        f"plant's linearisations: Bode with the margins, Nyquist with the disk "
                        f"margin, |S| and |T|."))
    return out


def write_report(path: str | os.PathLike[str], study: Any, spec_result: Any = None, *,
                 force: bool = False, title: str = "tlw robustness report") -> Path:
    """Render the report and write it atomically to `path`, and beside it the worst run of
    each controller that the study kept (``study.worst_records``) as a stand-data CSV,
    ``<controller>_worst.csv`` (:mod:`tlw.report.worst`). ``study``, ``spec_result`` and
    ``title`` are as for :func:`render_report`.

    Raises :class:`tlw.plant.atomic.OutputExistsError` before rendering or writing anything
    when `path` or one of the CSVs exists and `force` is False,
    :class:`tlw.plant.atomic.OutputPathError` for an unwritable directory. Returns the written
    path of the page.
    """
    records = dict(getattr(study, "worst_records", None) or {})
    csvs = {Path(path).with_name(worst_file_name(c)): data for c, data in records.items()}
    for target in (path, *csvs):
        check_output_path(target, force=force)
    text = render_report(study, spec_result, title=title)
    for target, data in csvs.items():
        write_stand_csv(target, data, force=force)
    return atomic_write(path, text, force=force)

"""Figures of a robustness study (they only draw; the numbers come from :mod:`tlw.report.study`).

Every function takes parts of a ``StudyResult`` (``runs``, ``traces``, ``margins``) or the
ranking table of :func:`tlw.report.html.rank_controllers` and returns a
:class:`matplotlib.figure.Figure` built without pyplot (no global figure state, safe in
worker processes and under any backend); :func:`tlw.plant.plots.figure_png` turns it into
PNG bytes. An empty input gives a figure that says so instead of raising, so that a report
of a partial study still renders.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from tlw.plant.axis_labels import TIME_LABEL, deviation_label

__all__ = ["METRICS_VS_MASS", "MAX_COLOURED_RUNS", "plot_step_responses", "plot_metric_vs_mass", "plot_margins",
           "plot_ranking"]

#: The metrics drawn against the load mass: runs column, axis label, scale to the shown unit.
METRICS_VS_MASS: tuple[tuple[str, str, float], ...] = (
    ("overshoot_percent", "overshoot of the reference [%]", 1.0),
    ("settling_time_s", "settling time (2 % band) [s]", 1.0),
    ("iae_m_s", "integral of the absolute\nerror IAE [mm s]", 1e3),
    ("abs_offset_m", "steady-state offset |e| [mm]", 1e3),
)

#: At most this many scenarios get a colour and a legend entry each in
#: :func:`plot_step_responses` without ``worst``; beyond it the runs other than the nominal
#: one are drawn grey, as context, under one legend entry per panel.
MAX_COLOURED_RUNS = 12

_MARKERS = "osD^vP*X<>"


def _empty(fig: Figure, text: str) -> Figure:
    ax = fig.add_subplot()
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)
    ax.set_axis_off()
    return fig


def _style(i: int) -> dict[str, Any]:
    return {"color": f"C{i % 10}", "marker": _MARKERS[i % len(_MARKERS)]}


def plot_step_responses(traces: Mapping[str, Sequence[tuple]], *, max_columns: int = 3,
                        worst: Mapping[str, Sequence[str]] | None = None,
                        status: Mapping[tuple[str, str], str] | None = None) -> Figure:
    """Step responses across the sweep, one panel per controller, its worst runs highlighted.

    Parameters
    ----------
    traces : mapping controller -> list of (scenario_id, time_s, stroke_m, reference_m)
        Times [s], stroke and reference [m] as 1-D arrays of equal length (NaN where a run
        diverged); the stroke is shown as its deviation from the operating point (the
        reference's initial value), in mm, the reference dashed black (from the first trace).
    max_columns : int, optional
        Panels per row (default 3).
    worst : mapping controller -> scenario ids, optional
        The controller's worst runs, worst first: drawn in colour (C0 the worst) with their id
        and status in the panel's legend; the other traces (nominal black, the rest grey) are
        context. Without it every trace has its own colour, named in one legend below the
        panels (with more than :data:`MAX_COLOURED_RUNS` scenarios only the nominal run is
        coloured, and each panel has its own legend).
    status : mapping (controller, scenario_id) -> verdict status, optional
        Shown in the legend next to each highlighted run.

    Returns
    -------
    Figure
    """
    names = [c for c in traces if len(traces[c])]
    if not names:
        return _empty(Figure(figsize=(8.0, 2.5), layout="constrained"), "no step traces")
    ncol = min(max_columns, len(names))
    nrow = math.ceil(len(names) / ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.3 * nrow + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, sharex=True, squeeze=False)).ravel()
    ids = sorted({str(tr[0]) for c in names for tr in traces[c]})
    colour = {sid: f"C{i % 10}" for i, sid in enumerate(ids)}
    status = status or {}
    many = worst is None and len(ids) > MAX_COLOURED_RUNS
    for ax, name in zip(axes, names):
        highlight = [str(s) for s in (worst or {}).get(name, [])]
        first, grey_named = True, False
        drawn = sorted(traces[name], key=lambda tr: str(tr[0]) in highlight)   # worst on top
        for sid, t, y, r in drawn:
            sid = str(sid)
            t, y, r = (np.asarray(a, dtype=float) for a in (t, y, r))
            base = r[0] if r.size else 0.0
            if first:
                ax.plot(t, (r - base) * 1e3, "k--", lw=0.9, label="reference")
                first = False
            if worst is None and not many:
                ax.plot(t, (y - base) * 1e3, lw=0.9, color=colour[sid], label=sid)
            elif sid in highlight:
                j = highlight.index(sid)
                st = status.get((name, sid))
                ax.plot(t, (y - base) * 1e3, lw=1.3, color=f"C{j % 10}", zorder=3,
                        label=f"worst {j + 1}: {sid}" + (f" ({st})" if st else ""))
            elif sid == "nominal":
                ax.plot(t, (y - base) * 1e3, lw=1.0, color="k", alpha=0.7, label="nominal")
            else:
                ax.plot(t, (y - base) * 1e3, lw=0.6, color="0.7", zorder=1,
                        label=None if grey_named else "other runs")
                grey_named = True
        ax.set_title(str(name))
        ax.set_xlabel(TIME_LABEL)
        ax.set_ylabel(deviation_label("stroke_m", "mm", width=28))
        ax.grid(True, alpha=0.3)
        if worst is not None or many:
            ax.legend(fontsize="x-small", loc="upper right")
    for ax in axes[len(names):]:
        ax.set_axis_off()
    if worst is None and not many:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=min(6, len(labels)),
                   fontsize="small")
    fig.suptitle("Step responses: the worst runs of each controller over the whole study "
                 "(colour), the nominal run (black), the corner runs (grey)"
                 if worst is not None else "Step responses across the sweep")
    return fig


def plot_metric_vs_mass(runs: pd.DataFrame,
                        metrics: Sequence[tuple[str, str, float]] = METRICS_VS_MASS) -> Figure:
    """Metrics against the load-mass factor, one marker set per controller.

    Every run is a marker (diverged runs have no metrics and are left out; a run whose verdict
    failed is drawn as a filled red-edged marker when ``verdict_passed`` is a column). The
    line is each controller's worst case over EVERY run, the Monte-Carlo draws included: the
    runs are grouped by the nearest mass level of the structured runs (``kind`` nominal,
    corner, grid), or by their own mass factor when there are fewer than two such levels, and
    the line joins the worst value of each group at the level.

    Parameters
    ----------
    runs : DataFrame
        The study's runs: columns ``controller``, ``mass_factor`` [-], ``diverged`` and the
        metric columns named in `metrics`.
    metrics : sequence of (column, label, scale)
        Which columns to draw, their axis labels and the factor to the shown unit.

    Returns
    -------
    Figure
    """
    ok = runs.loc[~runs["diverged"].astype(bool)] if "diverged" in runs else runs
    if ok.empty:
        return _empty(Figure(figsize=(8.0, 2.5), layout="constrained"), "no converged runs")
    ncol = 2 if len(metrics) > 1 else 1
    nrow = math.ceil(len(metrics) / ncol)
    fig = Figure(figsize=(5.0 * ncol, 3.2 * nrow + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, sharex=True, squeeze=False)).ravel()
    names = list(dict.fromkeys(runs["controller"].astype(str)))
    structured = (ok.loc[ok["kind"] != "montecarlo", "mass_factor"] if "kind" in ok
                  else ok["mass_factor"])
    levels = np.unique(structured.astype(float).dropna().to_numpy())
    failed = (~ok["verdict_passed"].astype(bool) if "verdict_passed" in ok
              else pd.Series(False, index=ok.index))
    for ax, (column, label, scale) in zip(axes, metrics):
        for i, name in enumerate(names):
            sub = ok.loc[ok["controller"].astype(str) == name, ["mass_factor", column]]
            sub = sub.astype(float).replace([np.inf, -np.inf], np.nan).dropna()
            if sub.empty:
                continue
            st = _style(i)
            bad = failed.reindex(sub.index, fill_value=False).to_numpy()
            ax.plot(sub["mass_factor"][~bad], sub[column][~bad] * scale, ls="none",
                    marker=st["marker"], color=st["color"], alpha=0.45, ms=4)
            if bad.any():
                ax.plot(sub["mass_factor"][bad], sub[column][bad] * scale, ls="none",
                        marker=st["marker"], mfc=st["color"], mec="#c0392b", mew=1.2, ms=5,
                        alpha=0.8)
            mass = sub["mass_factor"].to_numpy()
            if levels.size >= 2:
                level = levels[np.argmin(np.abs(mass[:, None] - levels[None, :]), axis=1)]
            else:
                level = mass
            worst = sub[column].groupby(level).max().sort_index()
            ax.plot(worst.index, worst.to_numpy() * scale, color=st["color"],
                    marker=st["marker"], ms=5, lw=1.2, label=name)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[max(0, len(metrics) - ncol):len(metrics)]:
        ax.set_xlabel("load-mass factor [-]")
        ax.xaxis.set_tick_params(labelbottom=True)
    for ax in axes[len(metrics):]:
        ax.set_axis_off()
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=min(8, len(labels)),
                   fontsize="small")
    fig.suptitle("Metrics against load mass (markers: runs, red edge: failed verdict; "
                 "line: worst of every run nearest each mass level)")
    return fig


def _finite(value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return math.nan
    return v


def plot_margins(margins: Mapping[str, Mapping[str, Any] | None]) -> Figure:
    """Bar charts of the phase margin [deg], gain margin [dB] and peak sensitivity Ms.

    Parameters
    ----------
    margins : mapping controller -> margins dict (``Margins.to_dict()``) or None
        None (no linear loop, e.g. MPC or fuzzy) is drawn as "n/a"; an infinite margin is
        drawn clipped to the axis top and labelled "inf".

    Returns
    -------
    Figure
    """
    names = list(margins)
    if not names:
        return _empty(Figure(figsize=(8.0, 2.5), layout="constrained"), "no margins")
    keys = (("phase_margin_deg", "phase margin [deg]"), ("gain_margin_dB", "gain margin [dB]"),
            ("peak_sensitivity", "peak sensitivity Ms [-]"))
    fig = Figure(figsize=(max(8.0, 1.1 * len(names) * 3), 3.4), layout="constrained")
    axes = fig.subplots(1, len(keys))
    x = np.arange(len(names))
    for ax, (key, label) in zip(axes, keys):
        vals = np.array([_finite((margins[n] or {}).get(key)) for n in names])
        finite = vals[np.isfinite(vals)]
        top = float(np.max(np.abs(finite))) * 1.15 if finite.size else 1.0
        shown = np.where(np.isinf(vals), np.sign(vals) * top, np.nan_to_num(vals, nan=0.0))
        ax.bar(x, shown, color=[f"C{i % 10}" for i in range(len(names))])
        for xi, v in zip(x, vals):
            text = "n/a" if math.isnan(v) else ("inf" if math.isinf(v) else f"{v:.3g}")
            ax.annotate(text, (xi, 0.0 if math.isnan(v) else float(np.clip(v, -top, top))),
                        ha="center", va="bottom", fontsize="small",
                        xytext=(0, 2), textcoords="offset points")
        ax.set_xticks(x, names, rotation=30, ha="right")
        ax.set_xlabel("controller (nominal loop)")
        ax.set_ylabel(label)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.grid(True, axis="y", alpha=0.3)
        ax.set_axisbelow(True)
    fig.suptitle("Stability margins of the nominal linear loop")
    return fig


def plot_ranking(ranking: pd.DataFrame, *, column: str = "worst_iae_m_s",
                 label: str = "worst-case IAE [mm s]", scale: float = 1e3) -> Figure:
    """Horizontal bars of the ranking criterion, best controller on top.

    Parameters
    ----------
    ranking : DataFrame
        :func:`tlw.report.html.rank_controllers` output: columns ``rank``, ``controller``,
        `column`, and optionally ``n_diverged``, ``n_failed`` and ``spec_passed`` (bars of
        controllers failing the specification hatched, of controllers with a diverged run
        red, with another failed verdict orange; the counts are written beside the bar).
    column, label, scale : the drawn column, its axis label and the factor to its unit.

    Returns
    -------
    Figure
    """
    if ranking.empty:
        return _empty(Figure(figsize=(8.0, 2.5), layout="constrained"), "no controllers")
    r = ranking.sort_values("rank")
    fig = Figure(figsize=(7.5, 0.45 * len(r) + 1.4), layout="constrained")
    ax = fig.add_subplot()
    ax.set_axisbelow(True)
    y = np.arange(len(r))[::-1]
    vals = r[column].astype(float).to_numpy() * scale
    finite = vals[np.isfinite(vals)]
    top = float(finite.max()) * 1.1 if finite.size else 1.0
    diverged = (r["n_diverged"].astype(int).to_numpy() if "n_diverged" in r
                else np.zeros(len(r), dtype=int))
    failed = ((~r["spec_passed"].astype(bool)).to_numpy() if "spec_passed" in r
              else np.zeros(len(r), dtype=bool))
    n_bad = (r["n_failed"].astype(int).to_numpy() if "n_failed" in r else diverged)
    for yi, v, d, nb, f in zip(y, vals, diverged, n_bad, failed):
        ax.barh(yi, v if np.isfinite(v) else top,
                color="#c0392b" if d > 0 else ("#e67e22" if nb > 0 else "#2e86c1"),
                hatch="//" if f else None, edgecolor="white")
        notes = ([f"{int(nb)} failed"] if "n_failed" in r and nb else []) + \
            ([f"{int(d)} diverged"] if d else [])
        ax.annotate(f"{v:.3g}" + (f" ({', '.join(notes)})" if notes else ""),
                    (v if np.isfinite(v) else top, yi),
                    xytext=(3, 0), textcoords="offset points", va="center", fontsize="small")
    ax.set_yticks(y, [f"{int(k)}. {c}" for k, c in zip(r["rank"], r["controller"].astype(str))])
    ax.set_ylabel("controller, by rank")
    ax.set_xlabel(label)
    ax.set_xlim(0.0, top * 1.15)
    ax.grid(True, axis="x", alpha=0.3)
    ax.set_title("Ranking over every run (hatched: fails the specification)")
    return fig

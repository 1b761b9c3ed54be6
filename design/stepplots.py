"""Closed-loop step responses drawn to be read: one panel per quantity, the reference drawn,
a handful of labelled traces per panel, axes named with quantity and unit.

Object-oriented matplotlib (no pyplot state); save with ``fig.savefig`` or
:func:`tlw.plant.plots.figure_png`. The functions take closed-loop results
(:class:`tlw.design.runner.ClosedLoopResult`: ``time_s``, ``reference_m``, ``stroke_m``,
``command_V``, ``pressures_Pa``, ``settings``).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from tlw.design.base import DesignError
from tlw.plant.axis_labels import TIME_LABEL, axis_label, deviation_label, quantity

__all__ = ["MAX_TRACES", "MAX_POINTS", "plot_closed_loop", "plot_step_overview"]

#: At most this many runs share a panel; more are split over panels.
MAX_TRACES = 5


def _check(results, labels):
    results = list(results)
    if not results:
        raise DesignError("results: expected at least one closed-loop result")
    if labels is None:
        labels = [f"run {i}" if len(results) > 1 else "" for i in range(len(results))]
    labels = list(labels)
    if len(labels) != len(results):
        raise DesignError(f"labels: expected {len(results)} labels, got {len(labels)}")
    return results, labels


#: A drawn trace keeps at most about this many points: the minimum and maximum of each of
#: half as many buckets, so that an oscillation's envelope survives (a 40 s run has 40,000
#: samples, far more than a panel has pixels, and drawing them all costs seconds).
MAX_POINTS = 4000


def _thin(t, y):
    """(t, y) with at most :data:`MAX_POINTS` points, the envelope of every bucket kept."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    n_buckets = MAX_POINTS // 2
    if t.size <= MAX_POINTS:
        return t, y
    edges = np.linspace(0, t.size, n_buckets + 1).astype(int)
    i_lo = np.array([a + int(np.argmin(y[a:b])) for a, b in zip(edges[:-1], edges[1:])])
    i_hi = np.array([a + int(np.argmax(y[a:b])) for a, b in zip(edges[:-1], edges[1:])])
    first = i_lo <= i_hi
    idx = np.empty(2 * n_buckets, dtype=int)
    idx[0::2] = np.where(first, i_lo, i_hi)
    idx[1::2] = np.where(first, i_hi, i_lo)
    return t[idx], y[idx]


def _origin(res) -> float:
    """The stroke the run started from [m]: deviations are drawn from it."""
    return float(res.stroke_m[0])


def plot_closed_loop(results, labels: Sequence[str] | None = None, *,
                     title: str | None = None, t_max_s: float | None = None) -> Figure:
    """Stroke change and reference, command and the two chamber pressures of up to
    :data:`MAX_TRACES` runs, one panel each, against time from the start of the run.

    The stroke is drawn as its deviation from the operating point the run starts at, in mm
    (a 10 mm step on a 2 m stroke is invisible otherwise); the reference likewise, dashed.
    ``t_max_s`` [s] limits the time axis (default: the longest run). ``results`` are the
    :class:`~tlw.design.runner.ClosedLoopResult` runs, ``labels`` their legend names, ``title``
    the figure's title.
    """
    if hasattr(results, "time_s"):
        results = [results]
    results, labels = _check(results, labels)
    if len(results) > MAX_TRACES:
        raise DesignError(f"results: expected at most {MAX_TRACES} runs in one figure (one "
                          f"panel per quantity stays readable), got {len(results)}; use "
                          f"plot_step_overview")
    fig = Figure(figsize=(8.0, 8.5), layout="constrained")
    ax_s, ax_u, ax_p1, ax_p2 = fig.subplots(4, 1, sharex=True)
    drawn_refs: list[np.ndarray] = []
    for i, (res, lab) in enumerate(zip(results, labels)):
        color = f"C{i}"
        s0 = _origin(res)
        ref = 1e3 * (np.asarray(res.reference_m) - s0)
        if not any(r.shape == ref.shape and np.allclose(r, ref) for r in drawn_refs):
            ax_s.plot(*_thin(res.time_s, ref), color="k", lw=0.9, ls="--",
                      label="reference" if not drawn_refs else None)
            drawn_refs.append(ref)
        ax_s.plot(*_thin(res.time_s, 1e3 * (res.stroke_m - s0)), color=color, lw=1.1,
                  label=lab or "stroke")
        ax_u.plot(*_thin(res.time_s, res.command_V), color=color, lw=0.8, label=lab or None)
        p = quantity("pressure_1_Pa").drawn(res.pressures_Pa)     # both chambers [MPa]
        ax_p1.plot(*_thin(res.time_s, p[:, 0]), color=color, lw=0.8, label=lab or None)
        ax_p2.plot(*_thin(res.time_s, p[:, 1]), color=color, lw=0.8, label=lab or None)
    limit = results[0].settings.get("command_limit_V")
    if limit:
        for sign in (1, -1):
            ax_u.axhline(sign * limit, color="k", lw=0.6, ls=":")
    ax_s.set_ylabel(deviation_label("stroke_m", "mm", width=24))
    ax_u.set_ylabel(axis_label("command_V"))
    ax_p1.set_ylabel(axis_label("pressure_1_Pa", width=20))
    ax_p2.set_ylabel(axis_label("pressure_2_Pa", width=20))
    ax_p2.set_xlabel(TIME_LABEL)
    t_end = max(float(r.time_s[-1]) for r in results) if t_max_s is None else float(t_max_s)
    for ax in (ax_s, ax_u, ax_p1, ax_p2):
        ax.grid(True, alpha=0.3)
        ax.set_xlim(0.0, t_end)
        ax.tick_params(labelbottom=True)
    ax_s.legend(loc="upper right", fontsize="small")
    if any(labels):
        for ax in (ax_u, ax_p1, ax_p2):
            ax.legend(loc="upper right", fontsize="small")
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig


def plot_step_overview(results: Mapping[str, object], *, t_max_s: float = 3.0,
                       verdicts: Mapping[str, str] | None = None) -> Figure:
    """The stroke deviation from the operating point of many controllers' runs ``results``
    (name -> ClosedLoopResult) against the
    reference, at most four to a panel; ``verdicts`` (name -> short text) are added to the
    legend labels.

    ``t_max_s`` [s] limits the time axis to the transient (a run that lasts until settled may
    be 40 s long; its tail is in its verdict).
    """
    names = list(results)
    if not names:
        raise DesignError("results: expected at least one closed-loop result")
    per = 4
    n_panels = math.ceil(len(names) / per)
    cols = 1 if n_panels == 1 else 2
    rows = math.ceil(n_panels / cols)
    fig = Figure(figsize=(6.0 * cols, 3.2 * rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for j, ax in enumerate(axes):
        group = names[j * per:(j + 1) * per]
        if not group:
            ax.set_visible(False)
            continue
        first = results[group[0]]
        s0 = _origin(first)
        ax.plot(first.time_s, 1e3 * (np.asarray(first.reference_m) - s0), color="k", lw=0.9,
                ls="--", label="reference")
        for i, name in enumerate(group):
            res = results[name]
            k = np.asarray(res.time_s) <= t_max_s
            label = name if not verdicts else f"{name}: {verdicts.get(name, '')}"
            ax.plot(*_thin(np.asarray(res.time_s)[k],
                           1e3 * (np.asarray(res.stroke_m)[k] - _origin(res))),
                    color=f"C{i}", lw=1.0, label=label)
        ax.set_xlim(0.0, t_max_s)
        ax.set_xlabel(TIME_LABEL)
        ax.set_ylabel(deviation_label("stroke_m", "mm", width=28))
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="x-small")
    return fig

"""Frequency-domain views of a verified design: Bode of L, Nyquist with the disk, |S| and |T|.

Each draws the loop broken at the plant input, L = -K_y G, of every point of a
:class:`~tlw.design.verification.PlantVerification`: the design model (black, thick) and the
plant linearisations (one coloured, labelled trace each). Computing stays in
:mod:`tlw.design.verification`; these only evaluate the stored loops' frequency responses
(:func:`tlw.design.verification.loop_response`: python-control's numbers, in one batched
solve) and draw them (object-oriented matplotlib, no pyplot).

- :func:`plot_loop_bode`: |L| [dB] and phase [deg] against frequency [rad/s], each point's
  gain margin (a vertical bar from |L| up to 0 dB at its phase crossover) and phase margin (a
  bar from the phase to -180 deg at its gain crossover) marked in its colour;
- :func:`plot_nyquist`: L in the complex plane near -1, the exclusion disk of the target disk
  margin (shaded) and of the worst plant point (dashed): the disk margin alpha says that L
  stays outside the disk with real-axis intercepts -(1 + alpha/2)/(1 - alpha/2) and
  -(1 - alpha/2)/(1 + alpha/2) (Seiler, Packard & Gahinet, IEEE CSM 40(5), 2020);
- :func:`plot_sensitivities`: |S| [dB] and |T| [dB] with their peaks marked (meaningless for
  a point whose closed loop is unstable: labelled "(unstable)");
- :func:`plot_loop_views`: the three in one 2 x 2 figure.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from tlw.design.base import DesignError
from tlw.design.verification import (PlantVerification, PointVerification, frequency_grid,
                                     loop_response)

__all__ = ["plot_loop_bode", "plot_nyquist", "plot_sensitivities", "plot_loop_views"]

FREQUENCY_LABEL = "frequency [rad/s]"


def _check(verification) -> PlantVerification:
    if not isinstance(verification, PlantVerification):
        raise DesignError(f"verification: expected a PlantVerification, got "
                          f"{type(verification).__name__}")
    return verification


def _styles(verification: PlantVerification):
    """(point, colour, line width, label) per point, the plant points first; the design model
    last (drawn on top, black dashed: it often coincides with the plant's own point)."""
    colours = iter([f"C{i}" for i in range(10)] * 3)
    out = [(p, next(colours), 1.1, p.label + ("" if p.passed else " (fails)" if p.closed_loop_stable
                                               else " (unstable)"))
           for p in verification.plant_points]
    d = verification.design_point
    if d is not None:
        out.append((d, "black", 1.8, "design model"))
    return out


def _line(p: PointVerification) -> dict:
    return {"ls": "--", "zorder": 5} if p.kind == "design_model" else {}


#: Points per decade of the plotted responses: the margins and peaks marked on them come from
#: the verification's finer grid; drawn curves need fewer points (rendering is the cost).
PLOT_POINTS_PER_DECADE = 60


def _response(p: PointVerification) -> tuple[np.ndarray, np.ndarray]:
    w = frequency_grid(p.loop, n_per_decade=PLOT_POINTS_PER_DECADE)
    return w, loop_response(p.loop, w)


def _responses(verification: PlantVerification):
    return [(p, c, lw, label, *_response(p)) for p, c, lw, label in _styles(verification)]


def _title(fig: Figure, verification: PlantVerification, what: str) -> None:
    verdict = "passes" if verification.passed else "FAILS"
    fig.suptitle(f"{verification.controller}: {what} (plant verification {verdict})")


def _draw_bode(ax_mag: Axes, ax_ph: Axes, data) -> None:
    for p, c, lw, label, w, lw_ in data:
        mag_db = 20.0 * np.log10(np.abs(lw_))
        # Unwrapped, then shifted so that the phase starts within (-360, 0] deg.
        phase = np.degrees(np.unwrap(np.angle(lw_)))
        phase -= 360.0 * math.ceil(phase[0] / 360.0)
        ax_mag.semilogx(w, mag_db, color=c, lw=lw, label=label, **_line(p))
        ax_ph.semilogx(w, phase, color=c, lw=lw, label=label, **_line(p))
        if math.isfinite(p.gain_margin_dB) and p.gain_margin_frequency_rad_per_s > 0:
            ax_mag.vlines(p.gain_margin_frequency_rad_per_s, -p.gain_margin_dB, 0.0, colors=c, lw=2.0,
                          alpha=0.8)
        if math.isfinite(p.phase_margin_deg) and math.isfinite(p.crossover_frequency_rad_per_s):
            wc = p.crossover_frequency_rad_per_s
            ph_c = float(np.interp(math.log(wc), np.log(w), phase))
            ref = -180.0 + 360.0 * round((ph_c + 180.0 - p.phase_margin_deg) / 360.0)
            ax_ph.vlines(wc, ref, ref + p.phase_margin_deg, colors=c, lw=2.0, alpha=0.8)
    ax_mag.axhline(0.0, color="grey", lw=0.8)
    ax_ph.axhline(-180.0, color="grey", lw=0.8)
    ax_mag.set_ylabel("|L| [dB]")
    ax_ph.set_ylabel("phase [deg]")
    ax_ph.set_xlabel(FREQUENCY_LABEL)
    for ax in (ax_mag, ax_ph):
        ax.grid(True, which="both", alpha=0.3)
    for ax in (ax_mag, ax_ph):
        ax.legend(loc="lower left", fontsize="x-small")


def plot_loop_bode(verification: PlantVerification) -> Figure:
    """Bode of L at every point of ``verification``, gain and phase margins marked (module
    docstring)."""
    v = _check(verification)
    fig = Figure(figsize=(8.0, 7.0), layout="constrained")
    ax_mag, ax_ph = fig.subplots(2, 1, sharex=True)
    _draw_bode(ax_mag, ax_ph, _responses(v))
    _title(fig, v, "loop L at the plant input")
    return fig


def _disk(alpha: float) -> tuple[float, float] | None:
    """Centre and radius of L's exclusion disk for the balanced disk margin alpha."""
    half = alpha / 2.0
    if not (math.isfinite(alpha) and 0.0 < half < 1.0):
        return None
    lo, hi = (1.0 - half) / (1.0 + half), (1.0 + half) / (1.0 - half)
    return -(lo + hi) / 2.0, (hi - lo) / 2.0


def _draw_nyquist(ax: Axes, data, verification: PlantVerification) -> None:
    target = _disk(verification.targets.disk_margin)
    if target is not None:
        ax.add_patch(Circle((target[0], 0.0), target[1], color="tab:red", alpha=0.15, lw=0,
                            label=f"target disk (alpha = {verification.targets.disk_margin:g})"))
    plant = verification.plant_points
    if plant:
        worst = min(plant, key=lambda q: q.disk.alpha)
        disk = _disk(worst.disk.alpha)
        if disk is not None:
            ax.add_patch(Circle((disk[0], 0.0), disk[1], fill=False, ls="--", color="tab:red",
                                label=f"worst plant disk (alpha = {worst.disk.alpha:.2f}, "
                                      f"{worst.label})"))
    for p, c, lw, label, w, lw_ in data:
        ax.plot(lw_.real, lw_.imag, color=c, lw=lw, label=label, **_line(p))
        ax.plot(lw_.real, -lw_.imag, color=c, lw=0.5 * lw, alpha=0.25)   # negative frequencies
    ax.plot([-1.0], [0.0], "r+", ms=12, mew=2)
    ax.set_xlim(-3.5, 1.5)
    ax.set_ylim(-2.5, 2.5)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("Re L [-]")
    ax.set_ylabel("Im L [-]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize="x-small")


def plot_nyquist(verification: PlantVerification) -> Figure:
    """Nyquist of L near -1 with the disk-margin disks, at every point of ``verification``
    (module docstring)."""
    v = _check(verification)
    fig = Figure(figsize=(7.0, 7.0), layout="constrained")
    _draw_nyquist(fig.subplots(), _responses(v), v)
    _title(fig, v, "Nyquist of L")
    return fig


def _draw_sensitivities(ax_s: Axes, ax_t: Axes, data) -> None:
    top = 0.0
    for p, c, lw, label, w, lw_ in data:
        top = max(top, 20.0 * math.log10(max(p.peak_sensitivity, p.peak_complementary, 1e-300)))
        for ax, part, peak, w_pk in ((ax_s, 1.0 / (1.0 + lw_), p.peak_sensitivity,
                                      p.peak_sensitivity_frequency_rad_per_s),
                                     (ax_t, lw_ / (1.0 + lw_), p.peak_complementary,
                                      p.peak_complementary_frequency_rad_per_s)):
            ax.semilogx(w, 20.0 * np.log10(np.abs(part)), color=c, lw=lw,
                        label=f"{label}: peak {peak:.2f}", **_line(p))
            ax.plot([w_pk], [20.0 * math.log10(peak)], "o", color=c, ms=4)
    ax_s.set_ylabel("|S| [dB]")
    ax_t.set_ylabel("|T| [dB]")
    # Legends where the curves are not: |S| is small at low frequency, |T| is 0 dB there.
    for ax, where in ((ax_s, "upper left"), (ax_t, "lower left")):
        ax.axhline(6.0, color="grey", lw=0.8, ls=":")      # |S| = 2, the usual upper limit
        ax.set_ylim(-40.0, max(top, 6.0) + 4.0)            # the peaks, not the -150 dB tails
        ax.set_xlabel(FREQUENCY_LABEL)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc=where, fontsize="x-small")


def plot_sensitivities(verification: PlantVerification) -> Figure:
    """|S| and |T| at the plant input at every point of ``verification``, peaks marked (module
    docstring)."""
    v = _check(verification)
    fig = Figure(figsize=(11.0, 4.5), layout="constrained")
    ax_s, ax_t = fig.subplots(1, 2, sharex=True)
    _draw_sensitivities(ax_s, ax_t, _responses(v))
    _title(fig, v, "sensitivity S and complementary sensitivity T at the plant input")
    return fig


#: Subplot margins of :func:`plot_loop_views` (figure fractions, 13 x 9 in).
LOOP_VIEWS_MARGINS = {"left": 0.06, "right": 0.985, "bottom": 0.06, "top": 0.93,
                      "wspace": 0.18, "hspace": 0.45}


def plot_loop_views(verification: PlantVerification) -> Figure:
    """Bode of L (left column), Nyquist (top right), |S| and |T| (bottom right, two axes) of
    ``verification``."""
    v = _check(verification)
    data = _responses(v)
    # Fixed margins (the labels of this figure are fixed): constrained layout would measure
    # every tick label of five axes first, nearly half of the figure's 3 s of rendering.
    fig = Figure(figsize=(13.0, 9.0))
    grid = fig.add_gridspec(4, 2, **LOOP_VIEWS_MARGINS)
    ax_mag = fig.add_subplot(grid[0:2, 0])
    ax_ph = fig.add_subplot(grid[2:4, 0], sharex=ax_mag)
    ax_ny = fig.add_subplot(grid[0:2, 1])
    ax_s = fig.add_subplot(grid[2, 1], sharex=ax_mag)
    ax_t = fig.add_subplot(grid[3, 1], sharex=ax_mag)
    _draw_bode(ax_mag, ax_ph, data)
    _draw_nyquist(ax_ny, data, v)
    _draw_sensitivities(ax_s, ax_t, data)
    _title(fig, v, "loop views")
    return fig

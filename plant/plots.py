"""Plots of stand data (computing stays elsewhere: these only draw).

Axis labels come from :mod:`tlw.plant.axis_labels` (re-exported here), the one vocabulary of
quantities and units that every figure of the workbench uses.
"""

from __future__ import annotations

import io

import pandas as pd
from matplotlib.figure import Figure

from .axis_labels import (QUANTITIES, TIME_LABEL, axis_label, deviation_label,  # noqa: F401
                          quantity)

__all__ = ["plot_stand_frame", "figure_png", "QUANTITIES", "TIME_LABEL", "axis_label",
           "deviation_label", "quantity"]

#: The pressure columns of a stand record and their legend entries.
_PRESSURES = (("supply_pressure_Pa", "supply p_s"), ("pressure_1_Pa", "p1 (piston side)"),
              ("pressure_2_Pa", "p2 (rod side)"))


def plot_stand_frame(frame: pd.DataFrame, title: str = "") -> Figure:
    """Command, position, pressures and force of one stand record ``frame`` against time, under
    ``title``."""
    fig = Figure(figsize=(8.0, 8.0), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    t = frame["time_s"]
    axes[0].step(t, frame["command_V"], where="post", lw=0.8)
    axes[0].set_ylabel(axis_label("command_V"))
    axes[1].plot(t, frame["stroke_m"], lw=0.8)
    axes[1].set_ylabel(axis_label("stroke_m"))
    for name, label in _PRESSURES:
        if name in frame:
            axes[2].plot(t, quantity(name).drawn(frame[name]), lw=0.8, label=label)
    axes[2].set_ylabel("pressure [MPa]")
    if axes[2].lines:
        axes[2].legend(loc="upper right", fontsize="small")
    if "force_N" in frame:
        axes[3].plot(t, quantity("force_N").drawn(frame["force_N"]), lw=0.8)
    axes[3].set_ylabel(axis_label("force_N"))
    axes[3].set_xlabel(TIME_LABEL)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """The figure ``fig`` as PNG bytes at ``dpi`` dots per inch (for atomic writing)."""
    buf = io.BytesIO()
    # zlib level 1: a third of the encoding time for files about a fifth larger (plots are
    # written by every design and embedded in every report).
    fig.savefig(buf, format="png", dpi=dpi, pil_kwargs={"compress_level": 1})
    return buf.getvalue()

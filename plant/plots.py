"""Plots of stand data (computing stays elsewhere: these only draw)."""

from __future__ import annotations

import io

import pandas as pd
from matplotlib.figure import Figure

__all__ = ["plot_stand_frame", "figure_png"]


def plot_stand_frame(frame: pd.DataFrame, title: str = "") -> Figure:
    """Command, position, pressures and force of one stand record against time."""
    fig = Figure(figsize=(8.0, 8.0), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    t = frame["time_s"]
    axes[0].step(t, frame["command_V"], where="post", lw=0.8)
    axes[0].set_ylabel("command [V]")
    axes[1].plot(t, frame["stroke_m"], lw=0.8)
    axes[1].set_ylabel("stroke S_AB [m]")
    for name, label in (("supply_pressure_Pa", "supply"), ("pressure_1_Pa", "p1"), ("pressure_2_Pa", "p2")):
        if name in frame:
            axes[2].plot(t, frame[name] / 1e6, lw=0.8, label=label)
    axes[2].set_ylabel("pressure [MPa]")
    axes[2].legend(loc="upper right", fontsize="small")
    if "force_N" in frame:
        axes[3].plot(t, frame["force_N"] / 1e3, lw=0.8)
    axes[3].set_ylabel("rod force [kN]")
    axes[3].set_xlabel("time t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """The figure as PNG bytes (for atomic writing)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()

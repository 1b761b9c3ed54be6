"""Figs. 5 and 6 of the paper: the response to a step of the valve voltage.

Fig. 5 shows the chamber pressure p_1 and the piston velocity v_s, Fig. 6 the end point's
velocity v_D and placement x_D, for the parameter values listed in Section 3 (the default
parameter file). The paper gives neither the step's size and instant nor the starting stroke:
here the valve is held centred at the retracted end (the holding steady state), and at
``step_time_s`` the command jumps to ``command_V`` (default the full 10 V, at which the edge
resistances are the listed R_1 = R_4 = 7.27e11 and R_2 = R_3 = 2.5e12 N s^2/m^8). The run ends
when the piston reaches the far end stop.

Eq 32 integrates v_D = omega3 l_CD (eq 31), so the paper's "placement" x_D is the distance D
has travelled along its arc, l_CD (alpha3 - alpha3(0)); the table gives it beside the
Cartesian x_D of eq 17.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from .axis_labels import TIME_LABEL, axis_label, quantity
from .params import PlantParams
from .simulate import simulate

__all__ = ["step_response_table", "plot_fig5", "plot_fig6", "step_response_summary"]


def step_response_table(params: PlantParams, *, command_V: float = 10.0, step_time_s: float = 0.05,
                        duration_s: float = 0.8, sample_rate_Hz: float = 10000.0) -> pd.DataFrame:
    """Simulate the step and tabulate the signals of Figs. 5-6 (SI units, one row a sample).

    The plant ``params`` starts at rest at the shortest stroke; the command steps from 0 to
    ``command_V`` [V] at ``step_time_s`` [s]; the record lasts ``duration_s`` [s] sampled at
    ``sample_rate_Hz`` [Hz]."""
    n = int(round(duration_s * sample_rate_Hz))
    k_step = int(round(step_time_s * sample_rate_Hz))
    u = np.zeros(n)
    u[k_step:] = command_V
    r = simulate(params, u, sample_rate_Hz=sample_rate_Hz, initial_stroke_m=params.geometry.stroke_min_m)
    k = r.kinematics
    alpha3 = np.asarray(k.alpha3)
    table = pd.DataFrame({
        "time_s": r.time_s,
        "command_V": r.command_V,
        "pressure_1_Pa": r.pressure_1_Pa,
        "pressure_2_Pa": r.pressure_2_Pa,
        "piston_velocity_m_per_s": r.stroke_rate_m_per_s,
        "stroke_m": r.stroke_m,
        "v_D_m_per_s": k.v_D,
        "omega3_rad_per_s": k.omega3,
        "x_D_m": k.x_D,
        "y_D_m": k.y_D,
        "placement_D_m": params.geometry.l_cd_m * (alpha3 - alpha3[0]),
    })
    table.attrs.update(command_V=command_V, step_time_s=step_time_s, sample_rate_Hz=sample_rate_Hz)
    return table


def step_response_summary(table: pd.DataFrame) -> dict:
    """Figures of the step response ``table`` of :func:`step_response_table`: peaks, the speed
    plateau, time to the end stop."""
    t = table["time_s"].to_numpy()
    v = table["piston_velocity_m_per_s"].to_numpy()
    after = t >= table.attrs.get("step_time_s", 0.0)
    k_peak = int(np.argmax(v))
    return {
        "peak_pressure_1_Pa": float(table["pressure_1_Pa"].max()),
        "min_pressure_2_Pa": float(table["pressure_2_Pa"][after].min()),
        "peak_piston_velocity_m_per_s": float(v[k_peak]),
        "time_of_peak_velocity_s": float(t[k_peak]),
        "peak_v_D_m_per_s": float(table["v_D_m_per_s"].max()),
        "final_placement_D_m": float(table["placement_D_m"].iloc[-1]),
        "final_stroke_m": float(table["stroke_m"].iloc[-1]),
    }


def _axes_pair(title: str) -> tuple[Figure, tuple]:
    fig = Figure(figsize=(7.0, 6.0), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    fig.suptitle(title)
    axes[-1].set_xlabel(TIME_LABEL)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def plot_fig5(table: pd.DataFrame) -> Figure:
    """Fig. 5: chamber pressures and piston velocity after the valve step, from ``table`` of
    :func:`step_response_table`."""
    fig, (ax_p, ax_v) = _axes_pair("Fig. 5: pressure p1 and velocity v_s of the cylinder")
    t = table["time_s"]
    for column, style, label in (("pressure_1_Pa", "-", "p1 (piston side)"),
                                 ("pressure_2_Pa", "--", "p2 (rod side)")):
        ax_p.plot(t, quantity(column).drawn(table[column]), style, label=label)
    ax_p.set_ylabel("chamber pressure [MPa]")
    ax_p.legend(loc="upper right")
    ax_v.plot(t, table["piston_velocity_m_per_s"])
    ax_v.set_ylabel(axis_label("piston_velocity_m_per_s"))
    return fig


def plot_fig6(table: pd.DataFrame) -> Figure:
    """Fig. 6: end-point velocity v_D and placement x_D after the valve step, from ``table``
    of :func:`step_response_table`."""
    fig, (ax_v, ax_x) = _axes_pair("Fig. 6: velocity v_D and placement x_D of the end point")
    t = table["time_s"]
    ax_v.plot(t, table["v_D_m_per_s"])
    ax_v.set_ylabel(axis_label("v_D_m_per_s"))
    ax_x.plot(t, table["placement_D_m"], label="placement along the arc (eq 32)")
    ax_x.plot(t, table["x_D_m"] - table["x_D_m"].iloc[0], "--", label="x_D - x_D(0) (eq 17)")
    ax_x.set_ylabel("end-point placement from the start x_D [m]")
    ax_x.legend(loc="upper right")
    return fig

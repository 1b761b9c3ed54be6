"""Fig. 3 of the paper: radius, speed and acceleration of the end point D against alpha1.

The paper's parameters are ``l_AC = 4 m``, ``tau = 70 deg``, ``Delta S = 1.2 m``,
``l_CB = 3 m``, ``l_CD = 5 m``, ``A_1 = 1.14e-3 m^2``, ``Q_1 = 0.33e-3 m^3/s``, ``t = 10 s``;
the default parameter file carries that geometry with ``stroke_min_m = 1.40`` (the paper
does not print S_ABmin; see ``paper.toml`` for the choice).

Inconsistency of the printed data
---------------------------------
Eq 4 gives the lifting speed ``S' = Q_1 / A_1 = 0.2895 m/s``, constant, so ``S'' = 0`` by
eq 5, and the stroke ``Delta S = 1.2 m`` is covered in ``Delta S A_1 / Q_1 = 4.15 s``, not in
the printed ``t = 10 s`` (covering 1.2 m in 10 s would need 0.12 m/s, i.e. Q_1 = 0.137e-3
m^3/s). The table takes the constant-speed reading of eq 4 and stops at the stroke end;
:func:`fig3_traverse_time_s` gives the time it takes, and the table carries it in
``table.attrs["traverse_time_s"]``.

``d alpha1 / dS = cot(phi) / S`` changes sign where the transmission angle phi passes 90 deg
(S = sqrt(l_AC^2 - l_BC^2) = 2.6458 m): a stroke across that point would make the curves
against alpha1 fold back. The default stroke (1.40..2.60 m) lies below it, so alpha1 falls
monotonically, from 33.1 deg to 21.4 deg, and each curve is single-valued. The table is
ordered by time.

>>> from tlw.plant.params import load_params
>>> table = fig3_table(load_params().geometry)
>>> table.shape, round(table.attrs["traverse_time_s"], 3)
((201, 7), 4.145)
>>> len(plot_fig3(table).axes)
3
"""

from __future__ import annotations

import numbers

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from .errors import ParameterError
from .kinematics import solve_kinematics
from .params import Geometry
from .validate import positive

__all__ = ["FIG3_COLUMNS", "fig3_stroke_rate_m_per_s", "fig3_traverse_time_s", "fig3_table",
           "plot_fig3"]

FIG3_COLUMNS = ("time_s", "stroke_m", "alpha1_rad", "alpha1_deg", "r_D_m", "v_D_m_per_s",
                "a_D_m_per_s2")


def fig3_stroke_rate_m_per_s(flow_m3_per_s: float = 0.33e-3, area_m2: float = 1.14e-3) -> float:
    """Piston speed for lifting, eq 4: ``S' = Q_1 / A_1`` [m/s], with the flow
    ``flow_m3_per_s`` Q_1 [m^3/s] into the piston-side area ``area_m2`` A_1 [m^2].

    >>> round(fig3_stroke_rate_m_per_s(), 4)
    0.2895
    """
    return positive("flow_m3_per_s", flow_m3_per_s) / positive("area_m2", area_m2)


def fig3_traverse_time_s(geometry: Geometry, flow_m3_per_s: float = 0.33e-3,
                         area_m2: float = 1.14e-3) -> float:
    """Time to cover the stroke ``Delta S`` (eq 1) of ``geometry`` at the constant speed of
    eq 4 [s] (``flow_m3_per_s`` and ``area_m2`` as for :func:`fig3_stroke_rate_m_per_s`).

    >>> from tlw.plant.params import load_params
    >>> round(fig3_traverse_time_s(load_params().geometry), 3)
    4.145
    """
    return geometry.delta_stroke_m / fig3_stroke_rate_m_per_s(flow_m3_per_s, area_m2)


def fig3_table(geometry: Geometry, flow_m3_per_s: float = 0.33e-3, area_m2: float = 1.14e-3,
               n_points: int = 201) -> pd.DataFrame:
    """The data of Fig. 3: end point D over the whole stroke at constant lifting speed.

    The piston extends from ``stroke_min_m`` to ``stroke_max_m`` at ``S' = Q_1 / A_1`` (eq 4)
    with ``S'' = 0`` (eq 5); the traverse takes ``Delta S A_1 / Q_1`` (4.15 s for the paper's
    data, not the printed 10 s: see the module docstring).

    Parameters
    ----------
    geometry : Geometry
        Link lengths [m], tau [rad] and stroke range [m].
    flow_m3_per_s : float, optional
        Flow into the piston chamber Q_1 [m^3/s]. Default 0.33e-3 (the paper).
    area_m2 : float, optional
        Piston area A_1 [m^2]. Default 1.14e-3 (the paper).
    n_points : int, optional
        Number of samples, equally spaced in time (and stroke), >= 2. Default 201.

    Returns
    -------
    pandas.DataFrame
        ``n_points`` rows ordered by time, columns :data:`FIG3_COLUMNS`: ``time_s`` [s],
        ``stroke_m`` [m], ``alpha1_rad`` [rad], ``alpha1_deg`` [deg], ``r_D_m`` [m] (eq 18),
        ``v_D_m_per_s`` [m/s] (eq 20, a speed), ``a_D_m_per_s2`` [m/s^2] (eq 22).
        ``attrs`` holds ``traverse_time_s`` [s] and ``stroke_rate_m_per_s`` [m/s].

    Raises
    ------
    ParameterError
        For a non-positive flow or area, or fewer than 2 points.

    Examples
    --------
    >>> from tlw.plant.params import load_params
    >>> t = fig3_table(load_params().geometry, n_points=3)
    >>> t["stroke_m"].round(4).tolist(), t["v_D_m_per_s"].round(4).tolist()
    ([1.4, 2.0, 2.6], [0.6031, 0.4983, 0.4825])
    """
    if isinstance(n_points, bool) or not isinstance(n_points, numbers.Integral) or n_points < 2:
        raise ParameterError(f"n_points: expected an integer >= 2, got {n_points!r}")
    rate = fig3_stroke_rate_m_per_s(flow_m3_per_s, area_m2)
    t_end = geometry.delta_stroke_m / rate
    time = np.linspace(0.0, t_end, int(n_points))
    stroke = geometry.stroke_min_m + rate * time
    stroke[-1] = geometry.stroke_max_m        # exact end despite rounding of rate * t_end
    state = solve_kinematics(geometry, stroke, rate, 0.0)
    table = pd.DataFrame({
        "time_s": time,
        "stroke_m": stroke,
        "alpha1_rad": state.alpha1,
        "alpha1_deg": np.degrees(state.alpha1),
        "r_D_m": state.r_D,
        "v_D_m_per_s": state.v_D,
        "a_D_m_per_s2": state.a_D,
    })
    table.attrs["traverse_time_s"] = float(t_end)
    table.attrs["stroke_rate_m_per_s"] = float(rate)
    return table


def plot_fig3(table: pd.DataFrame) -> Figure:
    """Fig. 3: r_D, v_D, a_D against alpha1 [deg] on three stacked axes.

    Parameters
    ----------
    table : pandas.DataFrame
        As returned by :func:`fig3_table` (at least the columns ``alpha1_deg``, ``r_D_m``,
        ``v_D_m_per_s``, ``a_D_m_per_s2``).

    Returns
    -------
    matplotlib.figure.Figure
        A figure built without pyplot (no global state; works headless). The stroke's start
        and end are marked, since alpha1 need not be monotone over the stroke.
    """
    needed = ["alpha1_deg", "r_D_m", "v_D_m_per_s", "a_D_m_per_s2"]
    missing = [c for c in needed if c not in getattr(table, "columns", ())]
    if missing:
        raise ValueError(f"plot_fig3: expected a table with columns {needed}, missing {missing}")
    if len(table) < 2:
        raise ValueError(f"plot_fig3: expected at least 2 rows, got {len(table)}")
    fig = Figure(figsize=(6.0, 7.5), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    x = table["alpha1_deg"].to_numpy()
    rows = (("r_D_m", "radius $r_D$ [m]"), ("v_D_m_per_s", "speed $v_D$ [m/s]"),
            ("a_D_m_per_s2", "acceleration $a_D$ [m/s$^2$]"))
    for ax, (column, label) in zip(axes, rows):
        y = table[column].to_numpy()
        ax.plot(x, y, color="C0")
        ax.plot(x[0], y[0], "o", color="C2", label="stroke start $S_{AB,min}$")
        ax.plot(x[-1], y[-1], "s", color="C3", label="stroke end $S_{AB,max}$")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    axes[-1].set_xlabel(r"cylinder angle $\alpha_1$ [deg]")
    title = "End point D (Fig. 3 of the paper)"
    if "traverse_time_s" in table.attrs:
        title += f": stroke traversed in {table.attrs['traverse_time_s']:.2f} s"
    fig.suptitle(title)
    return fig

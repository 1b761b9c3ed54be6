"""Every figure the workbench writes names its axes with a quantity and a unit, never with a raw
column name, has tick labels on every panel, and a legend wherever a panel has more than one
trace. Each figure function is rendered on small synthetic inputs (the loop views on one
operating point) and inspected through matplotlib's object API, without drawing.
"""

from __future__ import annotations

import re
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import control  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
from matplotlib.axis import XAxis  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from tlw.design.fuzzy import FuzzyPD  # noqa: E402
from tlw.design.sequence import PHASES, plot_sequence_transient  # noqa: E402
from tlw.design.stepplots import plot_closed_loop, plot_step_overview  # noqa: E402
from tlw.identify import preprocess as pp  # noqa: E402
from tlw.identify.arx import ARX  # noqa: E402
from tlw.identify.experiment import Experiment  # noqa: E402
from tlw.identify.frf import estimate_frf  # noqa: E402
from tlw.identify.frf_fit import plot_bode  # noqa: E402
from tlw.identify.validation import compare, plot_compare, plot_residuals, residual_analysis  # noqa: E402
from tlw.plant.axis_labels import QUANTITIES, axis_label, deviation_label, quantity  # noqa: E402
from tlw.plant.fig3 import fig3_table, plot_fig3  # noqa: E402
from tlw.plant.paper_figures import plot_fig5, plot_fig6  # noqa: E402
from tlw.plant.params import load_params  # noqa: E402
from tlw.plant.plots import plot_stand_frame  # noqa: E402
from tlw.plant.signals import multisine  # noqa: E402
from tlw.report import plots as report_plots  # noqa: E402

RAW_NAME = re.compile(r"^[a-z0-9_]+$")
UNIT = re.compile(r"\[[^\[\]]+\]")

T = np.linspace(0.0, 1.0, 201)
STEP = np.where(T >= 0.2, 0.01, 0.0)


# ------------------------------------------------------------------ the checks
def _data_lines(ax) -> list[Line2D]:
    """Traces: lines of more than two points (not reference lines, limits or single markers)."""
    return [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]


def _axis_label(ax, which: str) -> str:
    return ax.get_xlabel() if which == "x" else ax.get_ylabel()


def _categorical(axis) -> bool:
    """Ticks that name categories (controllers), where a unit does not apply."""
    fmt = axis.get_major_formatter()
    texts = [fmt(v, i) for i, v in enumerate(axis.get_majorticklocs())]
    return bool(texts) and all(re.search("[A-Za-z]", t) and not re.search(r"[$\\]", t)
                               for t in texts)


def _tick_labels_visible(axis) -> bool:
    ticks = axis.get_major_ticks()
    return bool(ticks) and any(t.label1.get_visible() or t.label2.get_visible() for t in ticks)


def _covered_by_neighbour(ax, which: str, test) -> bool:
    """A sibling sharing this axis, below it (x) or left of it (y), passes ``test``."""
    shared = ax.get_shared_x_axes() if which == "x" else ax.get_shared_y_axes()
    here = ax.get_position()
    for other in shared.get_siblings(ax):
        there = other.get_position()
        beside = there.y0 < here.y0 if which == "x" else there.x0 < here.x0
        if other is not ax and other.get_visible() and other.axison and beside and test(other):
            return True
    return False


def _problems(fig: Figure) -> list[str]:
    out = []
    for k, ax in enumerate(fig.axes):
        if not (ax.get_visible() and ax.axison):
            continue
        where = f"axes {k} ({ax.get_title() or _axis_label(ax, 'y')!r})"
        colorbar = hasattr(ax, "_colorbar")
        for which in ("x", "y"):
            axis = ax.xaxis if which == "x" else ax.yaxis
            if colorbar and (isinstance(axis, XAxis) != (ax._colorbar.orientation == "horizontal")):
                continue                    # a colorbar's long side carries its label
            label = _axis_label(ax, which).strip()
            if not label:
                if not _covered_by_neighbour(ax, which, lambda o: _axis_label(o, which).strip()):
                    out.append(f"{where}: no {which} label")
            elif RAW_NAME.match(label) or any(name in label for name in QUANTITIES):
                out.append(f"{where}: {which} label {label!r} is a raw column name")
            elif not UNIT.search(label) and not _categorical(axis):
                out.append(f"{where}: {which} label {label!r} has no unit in brackets")
            if not _tick_labels_visible(axis) and not _covered_by_neighbour(
                    ax, which, lambda o: _tick_labels_visible(o.xaxis if which == "x" else o.yaxis)):
                out.append(f"{where}: {which} tick labels hidden")
        traces = _data_lines(ax)
        if len(traces) > 1 and ax.get_legend() is None:
            named = {ln.get_label() for ln in traces if not ln.get_label().startswith("_")}
            in_figure_legend = {t.get_text() for leg in fig.legends for t in leg.get_texts()}
            if not named or not named <= in_figure_legend:
                out.append(f"{where}: {len(traces)} traces and no legend")
    return out


def _assert_well_labelled(fig: Figure) -> None:
    assert isinstance(fig, Figure)
    problems = _problems(fig)
    assert not problems, "\n".join(problems)


# ------------------------------------------------------------------ the vocabulary
def test_the_vocabulary_names_quantity_and_unit():
    assert axis_label("stroke_m") == "stroke S_AB [m]"
    assert axis_label("command_V") == "valve command u [V]"
    assert axis_label("pressure_1_Pa") == "chamber pressure p1 [MPa]"
    assert axis_label("time_s") == "time t [s]"
    assert deviation_label("stroke_m", "mm") == "stroke deviation from the operating point [mm]"
    assert quantity("pressure_2_Pa").drawn([2e6]).tolist() == [2.0]
    # Unknown columns: the words from the name, the unit from its suffix, else arbitrary.
    assert axis_label("rod_velocity_m_per_s") == "rod velocity [m/s]"
    assert axis_label("y") == "y [a.u.]"
    assert "\n" in axis_label("supply_pressure_Pa", width=12)
    for name, q in QUANTITIES.items():
        assert UNIT.search(q.label) and not RAW_NAME.match(q.label), name


def test_the_check_catches_raw_names_missing_legends_and_hidden_ticks():
    """The inspection itself fails on the faults it is there to catch."""
    fig = Figure()
    ax = fig.subplots()
    ax.plot(T, T)
    ax.plot(T, 2 * T)
    ax.set_xlabel("time_s")
    ax.set_ylabel("stroke [m]")
    ax.tick_params(labelleft=False)
    problems = "\n".join(_problems(fig))
    assert "raw column name" in problems and "no legend" in problems and "y tick labels hidden" in problems
    fig = Figure()
    ax = fig.subplots()
    ax.set_ylabel("stroke S_AB")
    assert "no x label" in "\n".join(_problems(fig))
    ax.set_xscale("log")
    ax.set_xlabel("signal frequency")
    problems = _problems(fig)
    assert len(problems) == 2 and all("no unit" in p for p in problems)


# ------------------------------------------------------------------ plant figures
def _stand_frame() -> pd.DataFrame:
    return pd.DataFrame({"time_s": T, "command_V": 2.0 * (T > 0.2), "stroke_m": 2.0 + STEP,
                         "supply_pressure_Pa": np.full(T.size, 10e6), "pressure_1_Pa": 4e6 + 1e6 * T,
                         "pressure_2_Pa": 3e6 - 1e6 * T, "force_N": 1e3 * T})


def _step_table() -> pd.DataFrame:
    return pd.DataFrame({"time_s": T, "pressure_1_Pa": 4e6 + 1e6 * T, "pressure_2_Pa": 3e6 - 1e6 * T,
                         "piston_velocity_m_per_s": 0.1 * T, "v_D_m_per_s": 0.2 * T,
                         "x_D_m": 3.0 + 0.1 * T ** 2, "placement_D_m": 0.1 * T ** 2})


@pytest.mark.parametrize("make", [
    lambda: plot_stand_frame(_stand_frame(), "synthetic record"),
    lambda: plot_fig3(fig3_table(load_params().geometry, n_points=21)),
    lambda: plot_fig5(_step_table()),
    lambda: plot_fig6(_step_table()),
], ids=["stand_frame", "fig3", "fig5", "fig6"])
def test_plant_figures(make):
    _assert_well_labelled(make())


# ------------------------------------------------------------------ identification figures
def _identification_experiment() -> Experiment:
    rng = np.random.default_rng(3)
    u = rng.standard_normal(400)
    y = 2.0 + 0.01 * np.cumsum(np.convolve(u, [0.0, 0.5, 0.3])[:400]) * 0.1
    return Experiment.from_arrays(u, y, 0.01, input_names=("command_V",), output_names=("stroke_m",))


def test_identification_figures_name_deviations_from_the_operating_point():
    exp = pp.detrend(_identification_experiment())
    model = ARX(2, 2, 1).fit(exp).model_
    fig = plot_compare(exp, [compare(model, exp), compare(model, exp, "prediction", 1)])
    _assert_well_labelled(fig)
    assert fig.axes[0].get_ylabel().replace("\n", " ") == deviation_label("stroke_m")
    _assert_well_labelled(plot_residuals(residual_analysis(model, exp, max_lag=10)))
    raw = _identification_experiment()
    fig = plot_compare(raw, compare(ARX(2, 2, 1).fit(raw).model_, raw))
    assert fig.axes[0].get_ylabel() == "stroke S_AB [m]"


def test_bode_figure():
    exc = multisine(4.0, 100.0, 1.0, 0.5, 20.0, grid="linear", period_s=1.0)
    sys = control.c2d(control.tf([400.0], [1.0, 30.0, 400.0]), 0.01)
    y = control.forced_response(sys, U=exc.command_V).outputs
    y = y + np.random.default_rng(0).normal(0.0, 1e-3, y.shape)
    frf = estimate_frf(Experiment.from_arrays(exc.command_V, y, 0.01, input_names=("command_V",),
                                              output_names=("stroke_m",)), frequencies_Hz=exc)
    fig = plot_bode(frf, [sys], labels=["truth"])
    _assert_well_labelled(fig)
    assert "stroke S_AB / valve command u" in fig.axes[0].get_ylabel().replace("\n", " ")


# ------------------------------------------------------------------ design figures
def _run(step_m: float = 0.01, lag_s: float = 0.05) -> SimpleNamespace:
    reference = 2.0 + np.where(T >= 0.2, step_m, 0.0)
    stroke = 2.0 + np.where(T >= 0.2, step_m * (1 - np.exp(-(T - 0.2) / lag_s)), 0.0)
    return SimpleNamespace(time_s=T, reference_m=reference, stroke_m=stroke,
                           command_V=np.gradient(stroke, T), settings={"command_limit_V": 10.0},
                           pressures_Pa=np.column_stack([4e6 + 1e6 * T, 3e6 - 1e6 * T]))


@pytest.mark.parametrize("make", [
    lambda: plot_closed_loop(_run()),
    lambda: plot_closed_loop([_run(), _run(lag_s=0.1)], ["pi", "lqr"]),
    lambda: plot_step_overview({f"c{i}": _run(lag_s=0.02 * (i + 1)) for i in range(5)}, t_max_s=1.0),
], ids=["one_run", "two_runs", "overview"])
def test_step_figures(make):
    fig = make()
    _assert_well_labelled(fig)
    assert "deviation from the operating point" in fig.axes[0].get_ylabel().replace("\n", " ")


def test_sequence_and_fuzzy_figures():
    run = _run(step_m=0.5)
    run.settings = {"controller": {"phase_transitions": [(0.2, PHASES[0]), (0.6, PHASES[1]),
                                                         (0.8, PHASES[2])]}}
    _assert_well_labelled(plot_sequence_transient(run))
    fuzzy = FuzzyPD(error_scale_m=0.01, rate_scale_m_per_s=0.1, output_scale_V=5.0,
                    sample_time_s=0.001, grid_points=21)
    _assert_well_labelled(fuzzy.plot_surface())


def test_loop_figures():
    from tlw.design.catalogue import build_controller
    from tlw.design.loopplots import plot_loop_bode, plot_loop_views, plot_nyquist, plot_sensitivities
    from tlw.design.plant_model import design_model_from_plant
    from tlw.design.verification import default_operating_points, verify_on_plant

    params = load_params()
    dm = design_model_from_plant(params)
    v = verify_on_plant(build_controller("pi", dm), params, design_model=dm, name="pi",
                        operating_points=default_operating_points(params, strokes_m=(2.0,)))
    for plot in (plot_loop_bode, plot_nyquist, plot_sensitivities, plot_loop_views):
        _assert_well_labelled(plot(v))


def test_design_job_sweep_figure():
    from tlw.design_job import _plot_sweep

    sweep = pd.DataFrame({"mass_factor": [0.5, 1.0, 2.0], "iae_m_s": [1e-3, 2e-3, 4e-3],
                          "overshoot_percent": [1.0, 2.0, 5.0], "passed": [True, True, False]})
    _assert_well_labelled(_plot_sweep({"pi": SimpleNamespace(mass_sweep=sweep),
                                       "lqr": SimpleNamespace(mass_sweep=sweep * 1.1)}))


# ------------------------------------------------------------------ report figures
def _traces(n_scenarios: int) -> dict:
    ids = ["nominal"] + [f"corner_{i}" for i in range(n_scenarios - 1)]
    return {c: [(sid, T, _run(lag_s=0.02 * (i + 1)).stroke_m, _run().reference_m)
                for i, sid in enumerate(ids)] for c in ("pi", "lqr")}


def _runs() -> pd.DataFrame:
    rows = [{"controller": c, "kind": k, "mass_factor": m, "diverged": False, "verdict_passed": m < 2,
             "overshoot_percent": 2.0 * m, "settling_time_s": 0.3 * m, "iae_m_s": 1e-3 * m, "abs_offset_m": 1e-4}
            for c in ("pi", "lqr") for k, m in (("nominal", 1.0), ("grid", 0.5), ("grid", 2.0))]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("make", [
    lambda: report_plots.plot_step_responses(_traces(3)),
    lambda: report_plots.plot_step_responses(_traces(report_plots.MAX_COLOURED_RUNS + 2)),
    lambda: report_plots.plot_step_responses(_traces(3), worst={"pi": ["corner_0"], "lqr": ["corner_1"]}),
    lambda: report_plots.plot_metric_vs_mass(_runs()),
    lambda: report_plots.plot_margins({"pi": {"phase_margin_deg": 60.0, "gain_margin_dB": 12.0,
                                              "peak_sensitivity": 1.4}, "mpc": None}),
    lambda: report_plots.plot_ranking(pd.DataFrame({"rank": [1, 2], "controller": ["lqr", "pi"],
                                                    "worst_iae_m_s": [1e-3, 2e-3]})),
], ids=["steps", "steps_many", "steps_worst", "metrics_vs_mass", "margins", "ranking"])
def test_report_figures(make):
    _assert_well_labelled(make())

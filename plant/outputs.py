"""Files the plant layer writes for people: figure reproductions and stand experiments.

Every writer checks all its targets first (no overwrite without ``force``), writes each file
atomically, and returns a JSON-able summary naming the files.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .jsonio import dumps
from .atomic import OutputPathError, atomic_write_group, check_output_path, ensure_directory
from .errors import SignalError
from .limits import check_samples
from .experiments import default_excitation, run_experiment
from .fig3 import fig3_stroke_rate_m_per_s, fig3_table, fig3_traverse_time_s, plot_fig3
from .paper_figures import plot_fig5, plot_fig6, step_response_summary, step_response_table
from .params import PlantParams
from .plots import figure_png, plot_stand_frame
from .standdata import stand_csv_content

__all__ = ["write_fig3", "write_fig56", "write_experiment", "write_sliding_experiment", "write_held_experiment",
           "write_examples", "EXAMPLE_SET", "SMALL_SIGNAL_SET", "HELD_SET"]


def _csv_text(frame) -> str:
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.10g")
    return buf.getvalue()


def _json_text(payload: dict) -> str:
    return dumps(payload, indent=2, seed=payload.get("seed")) + "\n"


def write_fig3(params: PlantParams, out_dir: Path, *, force: bool = False) -> dict:
    """fig3.png, fig3.csv (the table) and fig3.json (summary) of the geometry of ``params`` in
    ``out_dir``; existing files are replaced only with ``force``."""
    table = fig3_table(params.geometry)
    files = {out_dir / "fig3.png": None, out_dir / "fig3.csv": None, out_dir / "fig3.json": None}
    summary = {
        "figure": "Fig. 3",
        "stroke_rate_m_per_s": fig3_stroke_rate_m_per_s(),
        "traverse_time_s": fig3_traverse_time_s(params.geometry),
        "alpha1_deg_range": [float(table["alpha1_deg"].min()), float(table["alpha1_deg"].max())],
        "r_D_m_range": [float(table["r_D_m"].min()), float(table["r_D_m"].max())],
        "v_D_m_per_s_range": [float(table["v_D_m_per_s"].min()), float(table["v_D_m_per_s"].max())],
        "a_D_m_per_s2_range": [float(table["a_D_m_per_s2"].min()), float(table["a_D_m_per_s2"].max())],
        "files": [str(p) for p in files],
    }
    contents = [figure_png(plot_fig3(table)), _csv_text(table), _json_text(summary)]
    ensure_directory(out_dir)
    atomic_write_group(dict(zip(files, contents)), force=force)
    return summary


def write_fig56(params: PlantParams, out_dir: Path, *, command_V: float = 10.0,
                force: bool = False) -> dict:
    """fig5.png, fig6.png, fig56.csv and fig56.json in ``out_dir``: the response of ``params``
    to a valve step to ``command_V`` [V]; existing files are replaced only with ``force``."""
    table = step_response_table(params, command_V=command_V)
    names = ("fig5.png", "fig6.png", "fig56.csv", "fig56.json")
    paths = [out_dir / n for n in names]
    summary = {"figure": "Figs. 5-6", "command_V": command_V,
               "step_time_s": table.attrs["step_time_s"], "figures": step_response_summary(table),
               "files": [str(p) for p in paths]}
    contents = [figure_png(plot_fig5(table)), figure_png(plot_fig6(table)), _csv_text(table),
                _json_text(summary)]
    ensure_directory(out_dir)
    atomic_write_group(dict(zip(paths, contents)), force=force)
    return summary


def _record_paths(csv_path, plot: bool, force: bool) -> tuple[Path, Path | None]:
    """The CSV target and the plot beside it; refused before any work when the CSV does not
    end in .csv (the plot would share a path with it) or a target may not be written."""
    csv_path = Path(csv_path)
    if csv_path.suffix.lower() != ".csv":
        raise OutputPathError(f"cannot write {csv_path}: stand data is written as CSV; expected "
                              f"a file name ending in .csv (the plot goes beside it, .png)")
    png_path = csv_path.with_suffix(".png") if plot else None
    for path in (csv_path, png_path) if plot else (csv_path,):
        check_output_path(path, force=force)
    return csv_path, png_path


def _write_record(data, csv_path: Path, png_path: Path | None, title: str, force: bool) -> list[str]:
    """The CSV and its plot as one group: both or neither."""
    outputs = {csv_path: stand_csv_content(data)}
    if png_path is not None:
        outputs[png_path] = figure_png(plot_stand_frame(data.frame, title))
    return [str(p) for p in atomic_write_group(outputs, force=force)]


def write_experiment(params: PlantParams, signal: str, duration_s: float, csv_path: Path, *,
                     seed: int = 0, initial_stroke_m: float | None = None,
                     sample_rate_Hz: float | None = None, noise: bool = True, force: bool = False,
                     plot: bool = True, **overrides) -> dict:
    """Simulate one stand experiment; write its stand-data CSV and a plot beside it (.png).

    Parameters
    ----------
    params : PlantParams
        The plant.
    signal : str
        Kind of excitation (see :func:`~tlw.plant.experiments.default_excitation`).
    duration_s : float
        Length of the record [s].
    csv_path : Path
        The stand-data CSV to write.
    seed : int
        Seed of the excitation and the measurement noise.
    initial_stroke_m : float, optional
        Holding stroke at the start [m]; default mid-stroke.
    sample_rate_Hz : float, optional
        Sample rate [Hz]; default the stand's.
    noise : bool
        Record measured (noisy, quantised) channels; False records the truth.
    force : bool
        Replace existing files.
    plot : bool
        Write the plot beside the CSV.
    **overrides
        Settings of the excitation.
    """
    csv_path, png_path = _record_paths(csv_path, plot, force)
    rate = params.stand.sample_rate_Hz if sample_rate_Hz is None else sample_rate_Hz
    if rate > 0 and duration_s > 0:
        check_samples(duration_s, rate, error=SignalError, where="--duration/--sample-rate")
    excitation = default_excitation(signal, duration_s, seed=seed, sample_rate_Hz=rate,
                                    command_max_V=params.valve.command_max_V, **overrides)
    data, result = run_experiment(params, excitation, seed=seed, initial_stroke_m=initial_stroke_m,
                                  noise=noise)
    title = f"{signal}, seed {seed}, payload {params.load.payload_kg:g} kg"
    files = _write_record(data, csv_path, png_path, title, force)
    return {"signal": signal, "seed": seed, "samples": int(len(data.frame)),
            "sample_rate_Hz": rate, "payload_kg": params.load.payload_kg,
            "stroke_min_m": float(np.min(result.stroke_m)), "stroke_max_m": float(np.max(result.stroke_m)),
            "min_pressure_Pa": float(np.min(result.states[:, 2:4])),
            "files": files}


def write_sliding_experiment(params: PlantParams, settings, csv_path: Path, *, seed: int = 0,
                             noise: bool = True, force: bool = False, plot: bool = True) -> dict:
    """Simulate a small-signal experiment about a constant speed
    (:func:`~tlw.plant.small_signal.sliding_experiment` of ``params`` with ``settings``,
    ``seed`` and ``noise``); write its stand-data CSV ``csv_path`` and, with ``plot``, a plot
    beside it; existing files are replaced only with ``force``."""
    from .small_signal import sliding_experiment
    csv_path, png_path = _record_paths(csv_path, plot, force)
    duration_s = float(settings.period_s) * (int(settings.periods) + 1)   # with the run-in
    if duration_s > 0:
        check_samples(duration_s, params.stand.sample_rate_Hz, error=SignalError,
                      where="--period/--periods")
    data = sliding_experiment(params, settings, seed=seed, noise=noise)
    op = data.metadata["small_signal"]["operating_point"]
    title = (f"sliding at {op['command_bias_V']:+.2f} V ({op['stroke_rate_m_per_s'] * 1e3:+.1f} mm/s), "
             f"payload {params.load.payload_kg:g} kg")
    files = _write_record(data, csv_path, png_path, title, force)
    stroke = data.frame["stroke_m"].to_numpy()
    return {"signal": "sliding multisine", "seed": seed, "samples": int(len(data.frame)),
            "operating_point": op, "excitation": data.metadata["small_signal"]["excitation"],
            "stroke_min_m": float(stroke.min()), "stroke_max_m": float(stroke.max()), "files": files}


def write_held_experiment(params: PlantParams, settings, csv_path: Path, *, seed: int = 0,
                          noise: bool = True, force: bool = False, plot: bool = True) -> dict:
    """Simulate a closed-loop experiment about a held (creeping) set point
    (:func:`~tlw.plant.held_experiment.held_experiment` of ``params`` with ``settings``,
    ``seed`` and ``noise``); write its stand-data CSV ``csv_path`` and, with ``plot``, a plot
    beside it; existing files are replaced only with ``force``."""
    from .held_experiment import excitation_warning, held_experiment
    csv_path, png_path = _record_paths(csv_path, plot, force)
    duration_s = float(settings.period_s) * (int(settings.periods) + 1)   # with the run-in
    check_samples(duration_s, params.stand.sample_rate_Hz, error=SignalError, where="--period/--periods")
    data = held_experiment(params, settings, seed=seed, noise=noise)
    small = data.metadata["small_signal"]
    op, loop = small["operating_point"], small["loop"]
    title = (f"held, Kp {loop['kp_V_per_m']:.3g} V/m, creep {loop['creep_rate_m_per_s'] * 1e3:+.1f} mm/s, "
             f"payload {params.load.payload_kg:g} kg")
    files = _write_record(data, csv_path, png_path, title, force)
    stroke = data.frame["stroke_m"].to_numpy()
    return {"signal": "held multisine", "seed": seed, "samples": int(len(data.frame)),
            "operating_point": op, "loop": loop, "excitation": small["excitation"],
            "stuck_fraction": small["stuck_fraction"], "stroke_min_m": float(stroke.min()),
            "stroke_max_m": float(stroke.max()), "files": files,
            "warnings": [w for w in [excitation_warning(small, params.stand.command_quantum_V)] if w]}


# The bundled small-signal experiments: sliding about mid-stroke, extending and retracting, at
# 0.1 V and 0.2 V beyond the dead zone (two openings per direction give the centred valve,
# tlw.identify.hold), at 0 and 300 kg: (direction, bias excess [V], payload [kg], period [s],
# recorded periods, seed). The faster runs get shorter records, to stay about mid-stroke.
SMALL_SIGNAL_SET = [(1, 0.1, 0.0, 4.0, 3, 101), (-1, 0.1, 0.0, 4.0, 5, 102), (1, 0.1, 300.0, 4.0, 3, 103),
                    (1, 0.2, 0.0, 2.0, 3, 104), (-1, 0.2, 0.0, 4.0, 3, 105), (1, 0.2, 300.0, 2.0, 3, 106),
                    (-1, 0.1, 300.0, 4.0, 5, 107), (-1, 0.2, 300.0, 4.0, 3, 108)]


def small_signal_name(direction: int, excess_V: float, payload_kg: float) -> str:
    return f"sliding_{'extend' if direction > 0 else 'retract'}_{excess_V:g}V_payload{int(payload_kg)}kg.csv"


# The bundled closed-loop experiments: the stand's position loop about mid-stroke with the set
# point creeping at two rates per direction (the centred valve by extrapolation, as for the
# sliding records), a multisine on the command, 0.25-10 Hz, 3 periods of 4 s, at 0 and 300 kg:
# (creep rate [m/s], payload [kg], multisine peak [V], seed). 5 mV, except 10 mV on the
# retracting records at 300 kg: there 5 mV, about one step of the 12-bit DAC (4.9 mV), read the
# gain of the 20 mm/s record 17 % low (tf, two seeds; 10 mV: +2.9 %, 20 mV: -1.9 %; measured),
# and the extending ones at 300 kg stall at 10 mV (the rate falls below a quarter of the creep).
HELD_SET = [(0.012, 0.0, 0.005, 201), (0.024, 0.0, 0.005, 202), (-0.010, 0.0, 0.005, 203),
            (-0.020, 0.0, 0.005, 204), (0.012, 300.0, 0.005, 205), (0.024, 300.0, 0.005, 206),
            (-0.010, 300.0, 0.01, 207), (-0.020, 300.0, 0.01, 208)]


def held_name(creep_m_per_s: float, payload_kg: float) -> str:
    return (f"held_{'extend' if creep_m_per_s > 0 else 'retract'}_{abs(creep_m_per_s) * 1e3:g}mm_per_s"
            f"_payload{int(payload_kg)}kg.csv")


# The bundled experiments: every signal at three payloads (0, 150, 300 kg at D), 10 s at 1 kHz,
# without plots (``tlw simulate`` draws one for any of them).
EXAMPLE_SET = [(signal, payload) for payload in (0.0, 150.0, 300.0)
               for signal in ("step", "multisine", "prbs", "aprbs")]
EXAMPLE_DURATION_S = 10.0


def write_examples(params: PlantParams, out_dir: Path, *, force: bool = False) -> list[str]:
    """Regenerate the example experiments of ``data/`` (the command is ``tlw examples``) with
    the plant ``params`` in ``out_dir``; existing files are replaced only with ``force``."""
    ensure_directory(out_dir)
    targets = [out_dir / f"{signal}_payload{int(m)}kg.csv" for signal, m in EXAMPLE_SET]
    for path in targets:
        check_output_path(path, force=force)
    from .small_signal import SlidingSettings
    small = [out_dir / small_signal_name(d, e, m) for d, e, m, _, _, _ in SMALL_SIGNAL_SET]
    for path in small:
        check_output_path(path, force=force)
    from .held_experiment import HeldSettings
    held = [out_dir / held_name(c, m) for c, m, _, _ in HELD_SET]
    for path in held:
        check_output_path(path, force=force)
    files = []
    for seed, ((signal, payload), path) in enumerate(zip(EXAMPLE_SET, targets), start=1):
        summary = write_experiment(params.with_load(payload_kg=payload), signal, EXAMPLE_DURATION_S,
                                   path, seed=seed, force=force, plot=False)
        files += summary["files"]
    for (direction, excess, payload, period, periods, seed), path in zip(SMALL_SIGNAL_SET, small):
        settings = SlidingSettings(direction=direction, bias_excess_V=excess, period_s=period,
                                   periods=periods)
        summary = write_sliding_experiment(params.with_load(payload_kg=payload), settings, path,
                                           seed=seed, force=force, plot=False)
        files += summary["files"]
    for (creep, payload, amplitude, seed), path in zip(HELD_SET, held):
        settings = HeldSettings(creep_rate_m_per_s=creep, command_amplitude_V=amplitude)
        summary = write_held_experiment(params.with_load(payload_kg=payload), settings, path,
                                        seed=seed, force=force, plot=False)
        files += summary["files"]
    return files

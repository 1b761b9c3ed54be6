"""Large moves: steps far beyond the 10 mm design step, and moves to near the stroke ends.

The designs are sized and judged on a 10 mm step from mid-stroke, where the linear design
model holds. A large move leaves that region: the valve opens fully, the chamber pressures
approach the supply pressure and cavitation, the lever arm ``l_BC sin phi`` and with it the
stroke-equivalent mass change along the stroke (eq 14), and the axis needs room to brake
before the penalty end stops at ``stroke_min_m`` / ``stroke_max_m``. :data:`LARGE_MOVES` names
the moves, and :func:`run_large_moves` runs each controller of the catalogue on each, on the
nonlinear plant with the stand's noise, and tabulates what happened.

Run ``python -m tlw.design.large_moves`` for the table of the MPC, LQR and PI designs.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np
import pandas as pd

from tlw.design.base import DesignError
from tlw.design.catalogue import CONTROLLER_NAMES, build_controller
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import ClosedLoopResult, Scenario, run_closed_loop
from tlw.design.verdict import judge
from tlw.plant.params import PlantParams, load_params
from tlw.plant.frozen_mapping import FrozenMapping

__all__ = ["LARGE_MOVES", "POSITION_BAND_M", "STEP_TIME_S", "DURATION_S", "COLUMNS",
           "move_figures", "run_large_moves"]

#: The moves by name: (start, target) strokes [m] on the paper's 1.4-2.6 m stroke, from
#: mid-stroke: two large steps, and moves to 20 mm from either end.
LARGE_MOVES: Mapping[str, tuple[float, float]] = FrozenMapping({
    "step 0.3 m": (2.0, 2.3),
    "step 0.55 m": (2.0, 2.55),
    "to 20 mm from the top end": (2.0, 2.58),
    "to 20 mm from the bottom end": (2.0, 1.42),
})
#: A move has reached its target when the stroke stays within this band of it [m].
POSITION_BAND_M = 1e-4
#: Time of the reference step [s] and length of each run [s].
STEP_TIME_S = 0.2
DURATION_S = 3.0
#: The table's columns, in order.
COLUMNS = ("controller", "move", "start_m", "target_m", "reached", "time_to_position_s",
           "overshoot_percent", "stroke_min_m", "stroke_max_m", "end_clearance_m", "end_stop_contact",
           "saturated_fraction", "status", "tail_peak_to_peak_m")


def move_figures(result: ClosedLoopResult, target_m: float, stroke_range_m: tuple[float, float]
                 ) -> dict:
    """The figures of one move from its run (the TRUE stroke).

    Parameters
    ----------
    result : ClosedLoopResult
        The run; its step is at ``settings["step_time_s"]``.
    target_m : float
        The move's target stroke [m].
    stroke_range_m : (float, float)
        The stroke range [m]; the end stops are at its ends.

    Returns
    -------
    dict
        ``reached`` (the stroke within :data:`POSITION_BAND_M` of the target from some time to
        the end of the run), ``time_to_position_s`` (that time after the step [s], None if not
        reached), ``overshoot_percent``, ``saturated_fraction`` and ``status`` of
        :func:`tlw.design.verdict.judge` (the overshoot against the reference step),
        ``stroke_min_m``, ``stroke_max_m``, ``end_clearance_m`` (the closest approach to an end
        [m], negative inside the stop), ``end_stop_contact`` and ``tail_peak_to_peak_m``.
    """
    t, y = result.time_s, result.stroke_m
    t_step = float(result.settings.get("step_time_s", STEP_TIME_S))
    outside = np.flatnonzero(np.abs(y - target_m) > POSITION_BAND_M)
    if outside.size == 0:
        ttp: float | None = 0.0
    elif outside[-1] == y.size - 1:
        ttp = None
    else:
        ttp = max(float(t[outside[-1] + 1]) - t_step, 0.0)
    lo, hi = stroke_range_m
    verdict = judge(result)
    return {"reached": ttp is not None, "time_to_position_s": ttp,
            "overshoot_percent": verdict.overshoot_percent,
            "stroke_min_m": float(np.min(y)), "stroke_max_m": float(np.max(y)),
            "end_clearance_m": float(min(np.min(y) - lo, hi - np.max(y))),
            "end_stop_contact": bool(np.min(y) <= lo or np.max(y) >= hi),
            "saturated_fraction": verdict.saturated_fraction, "status": verdict.status,
            "tail_peak_to_peak_m": verdict.tail_peak_to_peak_m}


def run_large_moves(names: Iterable[str] = ("mpc", "lqr", "pi"),
                    params: PlantParams | None = None, *,
                    moves: Iterable[str] | None = None,
                    duration_s: float = DURATION_S, seed: int = 0) -> pd.DataFrame:
    """Each controller on each large move, on the nonlinear plant with the stand's noise.

    Every design comes from the plant linearised at mid-stroke
    (:func:`~tlw.design.plant_model.design_model_from_plant`) through
    :func:`~tlw.design.catalogue.build_controller`; each run starts at rest at the move's
    start and steps the reference to its target at :data:`STEP_TIME_S`.

    Parameters
    ----------
    names : iterable of str
        Controllers of :data:`tlw.design.catalogue.CONTROLLERS`.
    params : PlantParams or None
        The plant; None: the paper's (:func:`tlw.plant.params.load_params`).
    moves : iterable of str or None
        Names of :data:`LARGE_MOVES`; None: all of them.
    duration_s : float
        Length of each run [s].
    seed : int
        Seed of the measurement noise.

    Returns
    -------
    pandas.DataFrame
        One row per controller and move, columns :data:`COLUMNS` (strokes [m], times [s]; see
        :func:`move_figures`).
    """
    names = list(names)
    unknown = [n for n in names if n not in CONTROLLER_NAMES]
    if not names or unknown:
        raise DesignError(f"names: expected controllers from {list(CONTROLLER_NAMES)}, got "
                          f"{names}")
    moves = list(LARGE_MOVES) if moves is None else list(moves)
    missing = [m for m in moves if m not in LARGE_MOVES]
    if not moves or missing:
        raise DesignError(f"moves: expected names from {list(LARGE_MOVES)}, got {moves}")
    if not (math.isfinite(duration_s) and duration_s > STEP_TIME_S):
        raise DesignError(f"duration_s: expected a run longer than the step time "
                          f"{STEP_TIME_S} s, got {duration_s}")
    params = load_params() if params is None else params
    g = params.geometry
    stroke_range = (g.stroke_min_m, g.stroke_max_m)
    dm = design_model_from_plant(params)
    rows = []
    for name in names:
        for move in moves:
            start, target = LARGE_MOVES[move]
            if not (g.stroke_min_m < start < g.stroke_max_m and
                    g.stroke_min_m < target < g.stroke_max_m):
                raise DesignError(f"move {move!r}: expected start and target inside the stroke "
                                  f"range {stroke_range} m, got {start} -> {target} m")
            scenario = Scenario(duration_s=duration_s, step_m=target - start,
                                initial_stroke_m=start, step_time_s=STEP_TIME_S, noise=True,
                                seed=seed)
            result = run_closed_loop(build_controller(name, dm), params, scenario)
            rows.append({"controller": name, "move": move, "start_m": start, "target_m": target,
                         **move_figures(result, target, stroke_range)})
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    # None, not NaN, for a move that never reached its target
    frame["time_to_position_s"] = pd.Series([r["time_to_position_s"] for r in rows], dtype=object)
    return frame


if __name__ == "__main__":
    with pd.option_context("display.width", 200, "display.max_columns", None):
        print(run_large_moves().to_string(index=False))

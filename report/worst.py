"""The worst run of each controller as a stand-data record (``<controller>_worst.csv``).

The run is repeated (:func:`tlw.report.runner_pool.simulate`: the same design, plant and
noise seed, so the same numbers) and written in the tlw stand-data format
(:mod:`tlw.plant.standdata`, ``data/README.md``) with what the stand would have recorded:
``time_s``, ``command_V``, ``supply_pressure_Pa`` (the scenario's supply, constant),
``pressure_1_Pa``, ``pressure_2_Pa`` and ``stroke_m`` as measured (noise and quantisation,
what the controller received), ``piston_position_m`` (measured stroke - stroke_min), plus
``reference_m``. There is no ``force_N``: the closed-loop runner has no rod-force sensor. The
metadata names the controller, the scenario and its plant values, the verdict and whether the
repeated run reproduced the study's row exactly (``reproduced``).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np
import pandas as pd

import tlw
from tlw.plant.params import params_to_dict
from tlw.plant.standdata import StandData

__all__ = ["WORST_COLUMNS", "stand_record", "worst_file_name"]

#: The columns of a worst-run record, in order.
WORST_COLUMNS = ("time_s", "command_V", "supply_pressure_Pa", "pressure_1_Pa", "pressure_2_Pa",
                 "stroke_m", "piston_position_m", "reference_m")


def worst_file_name(controller: str) -> str:
    """The file name of a controller's worst run."""
    return f"{controller}_worst.csv"


def _json(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value if value is None or isinstance(value, str) else str(value)


def stand_record(result, plant, metadata: Mapping[str, Any]) -> StandData:
    """A closed-loop result as the stand would have recorded it (see the module docstring).

    Parameters
    ----------
    result : ClosedLoopResult
        The run (``time_s`` [s], ``measured`` (n, 3) [m, Pa, Pa], ``command_V`` [V],
        ``reference_m`` [m]); samples with a non-finite measurement (a run that diverged) are
        cut off at the first one, since the format holds finite numbers only.
    plant : PlantParams
        The scenario's plant (supply pressure, stroke range).
    metadata : mapping
        JSON values added to the record's metadata.
    """
    m = np.asarray(result.measured, dtype=float)
    cols = {"time_s": np.asarray(result.time_s, float), "command_V": np.asarray(result.command_V, float),
            "supply_pressure_Pa": np.full(m.shape[0], float(plant.supply.supply_pressure_Pa)),
            "pressure_1_Pa": m[:, 1], "pressure_2_Pa": m[:, 2], "stroke_m": m[:, 0],
            "piston_position_m": m[:, 0] - float(plant.geometry.stroke_min_m),
            "reference_m": np.asarray(result.reference_m, float)}
    frame = pd.DataFrame(cols, columns=list(WORST_COLUMNS))
    finite = np.all(np.isfinite(frame.to_numpy()), axis=1)
    n = int(np.argmin(finite)) if not finite.all() else len(frame)
    dt = float(result.settings.get("sample_time_s", result.time_s[1] - result.time_s[0]))
    meta = {"sample_rate_Hz": 1.0 / dt, "created_by": f"tlw {tlw.__version__} robustness study",
            "measurement_seed": int(result.settings.get("seed", 0)),
            "measurement_noise": bool(result.settings.get("noise", True)),
            "parameters": params_to_dict(plant), "samples_cut_non_finite": int(len(frame) - n),
            **_json(dict(metadata))}
    return StandData.from_frame(frame.iloc[:n], _json(meta))

"""Stand experiments made by the simulator: excitation -> DAC -> plant -> measurement chain.

One experiment is what the paper's stand records (Sec. 4, Fig. 7): the valve command as the
DAC sent it, the supply and chamber pressures, the position of B from the photo-optical
converter (0.5 um quantum) and the rod force, sampled at the stand's rate. The result is a
:class:`~tlw.plant.standdata.StandData`, the one record type the identification layer reads.

The default excitations are sized for open-loop runs of about 10 s from mid-stroke on the
paper's plant: the axis integrates, and a differential cylinder extends faster than it retracts
at the same opening, so the random binary signals carry a small negative offset that keeps the
piston inside its stroke; amplitudes stay well outside the 0.3 V dead zone without driving the
chambers into cavitation on reversals.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from importlib.metadata import PackageNotFoundError, version

import numpy as np
import pandas as pd

from .measurement import MeasurementChain, quantise_command
from .params import PlantParams, params_to_dict
from .signals import Excitation, make_excitation
from .simulate import SimulationResult, simulate
from .standdata import StandData

try:
    _VERSION = version("tlw-workbench")
except PackageNotFoundError:  # running from a source tree that is not installed
    _VERSION = "unknown"

__all__ = ["DEFAULT_SETTINGS", "default_excitation", "run_experiment", "stand_data_from_result"]

DEFAULT_SETTINGS: dict[str, dict] = {
    "step": {"amplitude_V": 0.5, "step_time_s": 0.5},
    "multisine": {"amplitude_V": 0.8, "f_min_Hz": 0.5, "f_max_Hz": 20.0, "grid": "log"},
    "prbs": {"amplitude_V": 0.8, "band_Hz": 10.0, "offset_V": -0.2},
    "aprbs": {"amplitude_min_V": 0.35, "amplitude_max_V": 1.0, "min_hold_s": 0.05,
              "max_hold_s": 0.4, "offset_V": -0.2},
}


def default_excitation(kind: str, duration_s: float, *, seed: int = 0,
                       sample_rate_Hz: float = 1000.0, command_max_V: float = 10.0,
                       **overrides) -> Excitation:
    """The default excitation of one kind, with any setting overridden by keyword.

    ``duration_s`` [s] and ``sample_rate_Hz`` [Hz] set the record, ``command_max_V`` [V] the
    command range; ``seed`` seeds the random signals (not the step)."""
    settings = dict(DEFAULT_SETTINGS.get(kind, {}))
    settings.update(overrides)
    if kind != "step":
        settings["seed"] = seed
    return make_excitation(kind, duration_s=duration_s, sample_rate_Hz=sample_rate_Hz,
                           command_max_V=command_max_V, **settings)


def stand_data_from_result(result: SimulationResult, *, seed: int, noise: bool = True,
                           metadata: dict | None = None) -> StandData:
    """What the stand records of a simulated run: the measurement chain applied to its
    channels (``noise=False`` gives the noise-free, unquantised truth) of ``result``, the noise
    seeded by ``seed``; ``metadata`` is added to the record's metadata."""
    truth = result.truth_channels()
    if noise:
        channels = MeasurementChain.from_stand(result.params.stand).measure(truth, seed)
    else:
        channels = truth
    frame = pd.DataFrame({name: np.asarray(values, dtype=float) for name, values in channels.items()})
    meta = {
        "sample_rate_Hz": result.settings["sample_rate_Hz"],
        "created_by": f"tlw {_VERSION} simulator",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
        "measurement_seed": seed,
        "measurement_noise": noise,
        "parameter_set": result.params.source,
        "parameters": params_to_dict(result.params),
        "load": dataclasses.asdict(result.params.load),
        "integrator": {k: result.settings[k] for k in ("method", "rtol")},
        "initial_stroke_m": float(result.stroke_m[0]),
    }
    meta.update(metadata or {})
    return StandData.from_frame(frame, meta)


def run_experiment(params: PlantParams, excitation: Excitation, *, seed: int = 0,
                   initial_stroke_m: float | None = None, noise: bool = True) -> tuple[StandData, SimulationResult]:
    """Run one stand experiment: the command is quantised by the DAC, the plant simulated, the
    channels measured. Returns the stand record and the noise-free simulation.

    ``params`` is the plant, ``excitation`` the command, ``seed`` seeds the measurement noise,
    ``initial_stroke_m`` [m] is the holding start (default mid-stroke) and ``noise=False``
    records the noise-free channels."""
    stand, valve = params.stand, params.valve
    command = quantise_command(excitation.command_V, stand.command_quantum_V, valve.command_max_V)
    result = simulate(params, command, sample_rate_Hz=excitation.sample_rate_Hz,
                      initial_stroke_m=initial_stroke_m)
    data = stand_data_from_result(result, seed=seed, noise=noise,
                                  metadata={"signal": excitation.kind, "signal_settings": excitation.settings})
    return data, result

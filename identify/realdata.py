"""The measured data sets in ``shared/data/real`` as experiments, on their standard splits.

They enter through the same public path as stand data: a
:class:`~tlw.plant.units.ColumnMapping` read by :func:`tlw.plant.foreign.read_foreign_file`,
then :meth:`Experiment.from_stand`. Nothing is copied into the project.

- ``hydraulic_actuator``: valve opening -> oil pressure of a hydraulic robot-arm actuator
  (Sjoberg et al. 1995), 1024 samples, no sample time or units given; estimation samples
  1-512, validation 513-1024, metric: free-run RMSE on the validation half.
- ``robot_arm``: reaction torque -> arm acceleration of a flexible robot arm (DaISy 96-009),
  1024 samples, no sample time given; first half / second half, simulation fit %.
- ``emps``: electro-mechanical positioning system (Janot et al. 2019), 1 kHz, closed loop:
  DATA_EMPS.mat for estimation, DATA_EMPS_PULSES.mat (extra force pulses) for validation.

Where a data set states no sample time the time axis is the sample index (dt = 1 "s"): the
figures of merit do not depend on it.
"""

from __future__ import annotations

import os
from pathlib import Path

from tlw.plant.foreign import read_foreign_file
from tlw.plant.units import ColumnMapping

from .experiment import Experiment, IdentificationError

__all__ = ["real_data_root", "hydraulic_actuator", "robot_arm", "emps", "MAPPINGS"]

MAPPINGS = {
    "hydraulic_actuator": ColumnMapping.from_dict({"columns": {
        "@sample": ["time_s", "s"], "u": ["valve_opening_au", "au"], "p": ["oil_pressure_au", "au"]}}),
    "robot_arm": ColumnMapping.from_dict({"columns": {
        "@sample": ["time_s", "s"], "1": ["reaction_torque_au", "au"], "2": ["arm_acceleration_au", "au"]}}),
    # EMPS: t is stored with float32-like jitter (1e-5 relative); Ts = 1 ms per its README.
    "emps": ColumnMapping.from_dict({"columns": {
        "@sample": ["time_s", "ms"], "vir": ["command_V", "V"], "qm": ["position_m", "m"],
        "qg": ["reference_position_m", "m"]}}),
}


def real_data_root() -> Path:
    """``$TLW_REAL_DATA`` or ``shared/data/real`` beside the project's folder."""
    env = os.environ.get("TLW_REAL_DATA")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "shared" / "data" / "real"
        if candidate.is_dir():
            return candidate
    raise IdentificationError("real data not found: set TLW_REAL_DATA to the folder with "
                              "hydraulic_actuator/, daisy_robot_arm/ and emps/")


def _load(name: str, relative: str, inputs, outputs, root: Path | None) -> Experiment:
    data = read_foreign_file((root or real_data_root()) / relative, MAPPINGS[name])
    return Experiment.from_stand(data, inputs=inputs, outputs=outputs, name=Path(relative).name)


def hydraulic_actuator(root: Path | None = None) -> tuple[Experiment, Experiment]:
    """(estimation 1-512, validation 513-1024): valve opening -> oil pressure."""
    exp = _load("hydraulic_actuator", "hydraulic_actuator/actuator.mat",
                ("valve_opening_au",), ("oil_pressure_au",), root)
    return exp.split(512)


def robot_arm(root: Path | None = None) -> tuple[Experiment, Experiment]:
    """(estimation 1-512, validation 513-1024): reaction torque -> arm acceleration."""
    exp = _load("robot_arm", "daisy_robot_arm/robot_arm.dat",
                ("reaction_torque_au",), ("arm_acceleration_au",), root)
    return exp.split(512)


def emps(root: Path | None = None, *, inputs=("reference_position_m",),
         outputs=("position_m",)) -> tuple[Experiment, Experiment]:
    """(DATA_EMPS, DATA_EMPS_PULSES). Default signals: the closed loop from the reference to
    the measured position; ``inputs=("command_V",)`` gives the drive command instead."""
    return (_load("emps", "emps/DATA_EMPS.mat", inputs, outputs, root),
            _load("emps", "emps/DATA_EMPS_PULSES.mat", inputs, outputs, root))

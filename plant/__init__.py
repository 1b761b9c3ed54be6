"""The plant of the paper: parameters, kinematics (eqs 1-22), electrohydraulic dynamics
(eqs 23-32), excitation signals, the stand's measurement chain and stand-data files."""

from .errors import ParameterError, SignalError, StandDataError
from .params import PlantParams, load_params

__all__ = ["ParameterError", "SignalError", "StandDataError", "PlantParams", "load_params"]

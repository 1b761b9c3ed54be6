"""The plant of the paper: parameters, kinematics (eqs 1-22), electrohydraulic dynamics
(eqs 23-32), excitation signals, the stand's measurement chain and stand-data files.

The parameter classes are imported on first use, so that importing the package's errors (as
the command line does before it knows what it will run) costs no numpy.
"""

from .errors import ParameterError, SignalError, StandDataError, TlwError

__all__ = ["TlwError", "ParameterError", "SignalError", "StandDataError", "PlantParams",
           "load_params"]


def __getattr__(name):
    if name in ("PlantParams", "load_params"):
        from . import params
        return getattr(params, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

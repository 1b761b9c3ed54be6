"""Exceptions of the plant layer: each says what was expected and what was received."""

__all__ = ["ParameterError", "SignalError", "StandDataError"]


class ParameterError(ValueError):
    """A parameter set is physically impossible or malformed."""


class SignalError(ValueError):
    """An excitation-signal specification is invalid."""


class StandDataError(ValueError):
    """A stand-data file or frame is malformed."""

"""The package's exceptions start here: every error tlw raises for bad input derives from
:class:`TlwError`, so a caller (the command line among them) catches one type. Each layer
defines its own subclasses beside its code; these are the plant layer's. Each message says what
was expected and what was received, in one line."""

__all__ = ["TlwError", "ParameterError", "SignalError", "StandDataError"]


class TlwError(Exception):
    """Base of every error tlw raises for bad input, files or settings."""


class ParameterError(TlwError, ValueError):
    """A parameter set is physically impossible or malformed."""


class SignalError(TlwError, ValueError):
    """An excitation-signal specification is invalid."""


class StandDataError(TlwError, ValueError):
    """A stand-data file or frame is malformed."""

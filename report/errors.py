"""The error type of the report layer's studies (a small module so that every study module
can raise it without importing the others)."""

from tlw.plant.errors import TlwError

__all__ = ["StudyError"]


class StudyError(TlwError, ValueError):
    """A study definition or a study run that cannot be used; the message names the key."""

"""tlw: identification and control design for electrohydraulic positioning systems."""

__version__ = "0.1.0"

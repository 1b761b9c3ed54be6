"""Identification layer: from stand data to linear and physical models."""

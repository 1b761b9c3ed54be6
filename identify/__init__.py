"""Identification layer (issue 3)."""

"""Robustness studies and reports (issue 5): imported as tlw.report."""

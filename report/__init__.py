"""Robustness studies and reports: imported as tlw.report."""

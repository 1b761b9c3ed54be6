"""Designs and the plant taken out of the workbench: controllers as dependency-free C for the
stand's real-time target, the nonlinear plant as an FMI 2.0 co-simulation FMU.

Imports flow one way: ``plant`` <- ``identify`` <- ``design`` <- ``export`` <- the command line.
"""

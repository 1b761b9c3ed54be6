"""Shared helpers of the tests: the command line run in-process, and the identification
recipes of the small-signal records."""

import warnings

import pytest

from tlw.cli import main
from tlw.identified_designs import STRUCTURES


@pytest.fixture
def cli(capsys):
    """``cli(*argv) -> (exit status, stdout, stderr)`` of ``tlw`` run in this process."""
    def run(*argv):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            code = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return code, out, err
    return run


def recipe(structure: str) -> list[str]:
    """``tlw identify`` options of a structure's small-signal recipe (identified_designs)."""
    opts = STRUCTURES[structure]
    args = ["--order", opts["order"]]
    if opts.get("integrator"):
        args.append("--integrator")
    if opts.get("feedthrough") is False:
        args.append("--no-feedthrough")
    if opts.get("decimate", 1) > 1:
        args += ["--decimate", str(opts["decimate"])]
    return args


#: The modules whose tests run the nonlinear plant in closed loop, reports, notebooks, installs
#: or long fits: marked ``slow``, so that ``pytest -m "not slow"`` (the rest, about a minute on
#: 2 cores) is the quick check while editing; the full suite is the README's command.
SLOW_MODULES = frozenset({
    "test_adaptive", "test_bad_input", "test_c_export", "test_c_export_mpc", "test_closed_loop_identification", "test_design_cli",
    "test_fastloop", "test_fmu_plant", "test_fmu_plant_me", "test_frf", "test_fuzzy", "test_greybox",
    "test_greybox_cli", "test_hold_model", "test_identified_designs", "test_kalman", "test_mpc",
    "test_notebooks", "test_oe", "test_packaging", "test_pid", "test_report_cli",
    "test_report_html", "test_report_model", "test_robust_margins", "test_small_signal",
    "test_statefb", "test_study", "test_subspace", "test_verification",
})


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: closed loops, reports, notebooks, installs, long fits")


def pytest_collection_modifyitems(items):
    for item in items:
        if item.module is not None and item.module.__name__.rsplit(".", 1)[-1] in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)


def pytest_terminal_summary(terminalreporter):
    """One line per reason for the checks that did not run, so a green run cannot hide them."""
    reasons: dict[str, int] = {}
    for report in terminalreporter.stats.get("skipped", []):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        reason = reason.removeprefix("Skipped: ")
        reasons[reason] = reasons.get(reason, 0) + 1
    if reasons:
        terminalreporter.write_sep("-", f"{sum(reasons.values())} checks did not run")
        for reason, count in sorted(reasons.items(), key=lambda kv: -kv[1]):
            terminalreporter.write_line(f"  {count:4d} skipped: {reason}")

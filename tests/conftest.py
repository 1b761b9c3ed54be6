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

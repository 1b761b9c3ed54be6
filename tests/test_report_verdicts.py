"""Verdicts in the robustness report (tlw.report.verdicts, the specification and the page), on
a hand-made runs table: the counts, the worst runs and the pass/fail rows are worked out by
hand from the table below, no tolerance involved."""

import math

import pandas as pd
import pytest

from tlw.report.html import rank_controllers, render_report
from tlw.report.spec import SpecError, Specification
from tlw.report.study import StudyResult
from tlw.report.verdicts import failed_runs, verdict_counts, worst_runs

ROWS = [
    # controller, scenario, kind, status, passed, iae, overshoot, settling, diverged
    ("pi", "nominal", "nominal", "settled", True, 1.0e-3, 1.0, 0.5, False),
    ("pi", "corner-00", "corner", "settled", True, 1.5e-3, 2.0, 0.6, False),
    ("pi", "mc-000", "montecarlo", "limit_cycle", False, 1.2e-3, 1.0, math.nan, False),
    ("pi", "mc-001", "montecarlo", "settled", False, 0.9e-3, 0.5, 0.4, False),   # chatter
    ("lqr", "nominal", "nominal", "settled", True, 0.5e-3, 0.5, 0.3, False),
    ("lqr", "corner-00", "corner", "settled", True, 0.6e-3, 0.7, 0.3, False),
    ("lqr", "mc-000", "montecarlo", "settled", True, 2.0e-3, 0.9, 0.4, False),
    ("lqr", "mc-001", "montecarlo", "diverged", False, math.nan, math.nan, math.nan, True),
]


def _study():
    runs = pd.DataFrame(ROWS, columns=["controller", "scenario_id", "kind", "status",
                                       "verdict_passed", "iae_m_s", "overshoot_percent",
                                       "settling_time_s", "diverged"])
    runs["mass_factor"] = 1.0
    runs["abs_offset_m"] = 1e-6
    runs["verdict_failures"] = ["", "", "limit cycle: 20 um", "command chatter: 9/s", "", "",
                                "", "diverged: error reached 40 mm"]
    return StudyResult(runs, {}, {"pi": None, "lqr": None}, {})


def test_counts_and_failed_runs_cover_every_run():
    study = _study()
    c = verdict_counts(study.runs).set_index("controller")
    assert c.loc["pi", "settled"] == 3 and c.loc["pi", "limit_cycle"] == 1
    assert c.loc["pi", "command_chatter"] == 1 and c.loc["pi", "n_failed"] == 2
    assert c.loc["pi", "failed_scenarios"] == "mc-000, mc-001"
    assert c.loc["lqr", "diverged"] == 1 and c.loc["lqr", "failed_scenarios"] == "mc-001"
    f = failed_runs(study.runs)
    assert list(zip(f["controller"], f["scenario_id"], f["failure_kind"])) == [
        ("pi", "mc-000", "limit_cycle"), ("pi", "mc-001", "command_chatter"),
        ("lqr", "mc-001", "diverged")]


def test_worst_runs_severity_then_failed_then_iae():
    # pi: the limit cycle, then the settled run that failed (chatter), then the largest IAE
    # of the passed ones; lqr: the diverged Monte-Carlo run, then IAE 2.0 (mc) before 0.6.
    assert worst_runs(_study().runs, 3) == {"pi": ["mc-000", "mc-001", "corner-00"],
                                            "lqr": ["mc-001", "mc-000", "corner-00"]}


def test_a_failed_verdict_fails_the_controller_unless_allowed():
    study = _study()
    res = Specification({"max_overshoot_percent": 50.0}).check(study)
    assert not res.passed
    t = res.table.set_index(["controller", "scenario_id"])
    assert t.loc[("pi", "mc-000"), "failed_limits"] == "verdict limit_cycle"
    assert t.loc[("pi", "mc-001"), "failed_limits"] == "verdict command_chatter"
    assert t.loc[("lqr", "mc-001"), "failed_limits"] == "verdict diverged"
    assert t.loc[("pi", "nominal"), "passed"]
    by = res.by_controller.set_index("controller")
    assert by.loc["pi", "n_failed"] == 2 and by.loc["pi", "limit_cycle"] == 1
    assert by.loc["lqr", "failed_scenarios"] == "mc-001"
    allowed = Specification({"max_overshoot_percent": 50.0},
                            allowed_verdicts=("limit_cycle", "command_chatter")).check(study)
    by = allowed.by_controller.set_index("controller")
    assert by.loc["pi", "passed"] and not by.loc["lqr", "passed"]
    # diverged allowed too: its NaN overshoot still fails the limit
    every = Specification.from_toml({"allowed_verdicts": ["limit_cycle", "command_chatter",
                                                          "diverged"],
                                     "limits": {"max_overshoot_percent": 50.0}}).check(study)
    t = every.table.set_index(["controller", "scenario_id"])
    assert t.loc[("lqr", "mc-001"), "failed_limits"] == "max_overshoot_percent (NaN > 50 %)"


def test_unknown_allowed_verdict_is_an_error():
    with pytest.raises(SpecError, match="allowed_verdicts: unknown failure kind 'wobbly'"):
        Specification.from_toml({"allowed_verdicts": ["wobbly"], "limits": {"max_iae_m_s": 1.0}})


def test_ranking_counts_diverged_then_failed_verdicts():
    rk = rank_controllers(_study().runs)
    # lqr has a diverged run: last, although pi has more failed verdicts (2 against 1)
    assert list(rk["controller"]) == ["pi", "lqr"]
    assert list(rk["n_failed"]) == [2, 1] and list(rk["worst_scenario"]) == ["mc-000", "mc-001"]
    runs = _study().runs
    runs.loc[runs["scenario_id"] == "mc-001", ["status", "verdict_passed", "diverged"]] = \
        ["not_settled", False, False]
    # no divergence left: fewer failed verdicts first (lqr 1, pi 2), IAE does not matter
    assert list(rank_controllers(runs)["controller"]) == ["lqr", "pi"]


def test_page_lists_every_failed_run():
    study = _study()
    page = render_report(study, Specification({"max_overshoot_percent": 50.0}).check(study))
    assert 'id="verdict-table"' in page and 'id="failures-table"' in page
    assert "Failed runs (3 of 8)" in page
    for text in ("limit cycle: 20 um", "command chatter: 9/s", "diverged: error reached 40 mm"):
        assert text in page

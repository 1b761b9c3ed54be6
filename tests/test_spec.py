"""Specifications and their check (tlw.report.spec), on hand-made study tables.

The expected verdicts are worked out by hand from the table below; no tolerance is involved
(every comparison is a strict inequality on exact values).
"""

import math

import pandas as pd
import pytest

from tlw.report.spec import MARGIN_LIMITS, RUN_LIMITS, SpecError, Specification, SpecResult
from tlw.report.study import StudyResult


def _study(margins=None):
    rows = [
        # controller, scenario, kind, overshoot, offset, settling, diverged
        ("pi", "nominal", "nominal", 2.0, 1e-5, 0.8, False),
        ("pi", "corner-00", "corner", 12.0, 1e-5, 0.9, False),       # overshoot fails
        ("pi", "corner-01", "corner", 3.0, 1e-5, math.nan, False),    # never settled: fails
        ("lqr", "nominal", "nominal", 1.0, 1e-6, 0.2, False),
        ("lqr", "corner-00", "corner", 1.5, 2e-6, 0.3, False),
        ("lqr", "corner-01", "corner", math.nan, math.nan, math.nan, True),  # diverged
    ]
    runs = pd.DataFrame(rows, columns=["controller", "scenario_id", "kind", "overshoot_percent",
                                       "abs_offset_m", "settling_time_s", "diverged"])
    if margins is None:
        margins = {"pi": {"phase_margin_deg": 60.0, "gain_margin_dB": 6.0},
                   "lqr": {"phase_margin_deg": 25.0, "gain_margin_dB": 9.0}}
    return StudyResult(runs, {}, margins, {})


LIMITS = {"max_overshoot_percent": 10.0, "max_abs_offset_m": 1e-4, "max_settling_time_s": 1.0}


def test_rows_pass_and_fail_with_the_failing_limit_named():
    res = Specification.from_toml({"name": "acceptance", "limits": LIMITS}).check(_study())
    assert isinstance(res, SpecResult) and res.passed is False
    t = res.table.set_index(["controller", "scenario_id"])
    assert t.loc[("pi", "nominal"), "passed"]
    assert not t.loc[("pi", "corner-00"), "passed"]
    assert t.loc[("pi", "corner-00"), "failed_limits"] == "max_overshoot_percent (12 > 10 %)"
    assert t.loc[("pi", "corner-01"), "failed_limits"] == "max_settling_time_s (NaN > 1 s)"
    assert t.loc[("lqr", "corner-01"), "failed_limits"] == "diverged"
    assert t.loc[("lqr", "corner-00"), "passed"]
    by = res.by_controller.set_index("controller")
    assert by.loc["pi", "n_failed"] == 2 and not by.loc["pi", "passed"]
    assert by.loc["pi", "failed_limits"] == "max_overshoot_percent, max_settling_time_s"
    assert by.loc["lqr", "failed_limits"] == "diverged"
    text = res.summary()
    assert text.splitlines()[0] == "acceptance: FAIL"
    assert "max_overshoot_percent" in text


def test_everything_passes_under_loose_limits():
    study = _study()
    study.runs.loc[study.runs["diverged"], "diverged"] = False
    study.runs.loc[5, ["overshoot_percent", "settling_time_s"]] = [1.0, 0.5]
    res = Specification({"max_overshoot_percent": 50.0, "max_settling_time_s": 5.0}).check(
        StudyResult(study.runs.drop(index=2), {}, study.margins, {}))
    assert res.passed
    assert res.by_controller["passed"].all()
    assert (res.by_controller["margins"] == "none").all()


def test_margin_limits_apply_per_controller():
    res = Specification({"min_phase_margin_deg": 30.0}).check(_study())
    by = res.by_controller.set_index("controller")
    assert by.loc["pi", "margins"] == "pass" and by.loc["lqr", "margins"] == "fail"
    t = res.table.set_index(["controller", "scenario_id"])
    # every lqr row fails by its margins (the diverged one by divergence first)
    assert t.loc[("lqr", "nominal"), "failed_limits"] == "min_phase_margin_deg (25 < 30 deg)"
    assert t.loc[("pi", "corner-00"), "passed"]


def test_controller_without_margins_is_not_applicable():
    res = Specification({"min_gain_margin_dB": 3.0}).check(
        _study(margins={"pi": None, "lqr": {"error": "no loop"}}))
    assert list(res.by_controller["margins"]) == ["n/a", "n/a"]
    assert res.table.set_index(["controller", "scenario_id"]).loc[("pi", "corner-00"), "passed"]


def test_spec_from_toml_file(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text('name = "gate"\n[limits]\nmax_overshoot_percent = 5\nmin_phase_margin_deg = 45\n')
    spec = Specification.from_toml(path)
    assert spec.name == "gate" and dict(spec.limits) == {"max_overshoot_percent": 5.0,
                                                         "min_phase_margin_deg": 45.0}
    assert set(spec.to_dict()["limits"]) <= set(RUN_LIMITS) | set(MARGIN_LIMITS)


@pytest.mark.parametrize("data, message", [
    ({"limits": {"max_overshot_percent": 5}}, "unknown key 'max_overshot_percent'"),
    ({"limit": {"max_overshoot_percent": 5}}, "specification: unknown key 'limit'"),
    ({"name": "x"}, "expected a \\[limits\\] table"),
    ({"limits": {}}, "at least one limit"),
    ({"limits": {"max_iae_m_s": "small"}}, "limits.max_iae_m_s: expected a finite number"),
    ({"limits": {"max_iae_m_s": True}}, "limits.max_iae_m_s: expected a finite number"),
    ({"limits": 3}, "limits: expected a table"),
])
def test_spec_errors_are_one_line_and_name_the_key(data, message):
    with pytest.raises(SpecError, match=message) as info:
        Specification.from_toml(data)
    assert "\n" not in str(info.value)


def test_spec_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[limits\n")
    with pytest.raises(SpecError, match="not valid TOML"):
        Specification.from_toml(bad)
    with pytest.raises(SpecError, match="cannot read"):
        Specification.from_toml(tmp_path / "missing.toml")


def test_limit_on_a_missing_column():
    with pytest.raises(SpecError, match="no column 'iae_m_s'"):
        Specification({"max_iae_m_s": 1.0}).check(_study())

"""The paper's findings judged on verdicts (tlw.design.evaluate.paper_findings): the rules on
hand-made evaluations whose answer is known."""

import pandas as pd
import pytest

from tlw.design.evaluate import ControllerEvaluation, paper_findings, relative_spread


def _ev(name, *, status="settled", offset=1e-6, below=False, sweep_settling=(0.5, 0.5, 0.5),
        sweep_passed=(True, True, True), iae=(1e-3, 1e-3, 1e-3), overshoot=(1.0, 1.0, 1.0)):
    nominal = {"status": status, "offset_below_resolution": below if status == "settled" else None,
               "abs_offset": offset if status == "settled" else None,
               "settling_time_s": sweep_settling[1], "overshoot_pct": overshoot[1], "iae": iae[1]}
    sweep = pd.DataFrame({"mass_factor": [0.5, 1.0, 2.0], "passed": list(sweep_passed),
                          "settling_time_s": list(sweep_settling), "overshoot_pct": list(overshoot),
                          "iae": list(iae)})
    return ControllerEvaluation(name, {}, None, nominal, sweep, pd.DataFrame(), None)


def _finding(found, letter):
    return next(f for f in found if f["claim"].startswith(f"({letter})"))


def test_a_is_undecided_when_several_offsets_are_below_the_resolution():
    evs = {"pi": _ev("pi", below=True, offset=0.1e-6), "lqr": _ev("lqr", below=True, offset=0.2e-6)}
    assert _finding(paper_findings(evs), "a")["holds"] is None


def test_a_holds_or_not_by_the_settled_offsets():
    evs = {"pi": _ev("pi", offset=2e-6), "lqr": _ev("lqr", offset=5e-6)}
    assert _finding(paper_findings(evs), "a")["holds"] is True
    evs = {"pi": _ev("pi", status="limit_cycle"), "lqr": _ev("lqr", offset=5e-6)}
    found = _finding(paper_findings(evs), "a")
    assert found["holds"] is False and found["evidence"]["not_settled"] == ["pi"]


def test_d_compares_relative_spreads_and_refuses_failed_sweeps():
    flat = _ev("deadbeat", sweep_settling=(0.30, 0.30, 0.33))
    steep = _ev("pi", sweep_settling=(0.4, 0.5, 0.9), iae=(1e-3, 1.2e-3, 2e-3),
                overshoot=(1.0, 2.0, 4.0))
    found = _finding(paper_findings({"pi": steep, "deadbeat": flat}), "d")
    assert found["holds"] is True
    # (0.33 - 0.30) / 0.30 = 0.1 and (0.9 - 0.4) / 0.5 = 1.0
    assert found["evidence"]["relative_spread"]["deadbeat"]["settling_time_s"] == pytest.approx(0.1)
    assert found["evidence"]["relative_spread"]["pi"]["settling_time_s"] == pytest.approx(1.0)
    failing = _ev("deadbeat", sweep_passed=(True, True, False))
    assert _finding(paper_findings({"pi": steep, "deadbeat": failing}), "d")["holds"] is None


def test_relative_spread_needs_every_run():
    frame = pd.DataFrame({"x": [1.0, None, 3.0]})
    assert relative_spread(frame, "x", 2.0) is None
    assert relative_spread(pd.DataFrame({"x": [1.0, 3.0]}), "x", 2.0) == pytest.approx(1.0)
